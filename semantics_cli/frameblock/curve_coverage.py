"""Exact coverage of BasisCurves traced as Embree's native curves: the mask pass's own rays, cast per object.

The renderer traces ``FrameScene.curves`` as Embree's native curves when the
own binding is available (``render/embree/``), and their shapes differ from
the tessellation's triangles along the silhouette (round ends of linear tubes,
open joints of cubic ones, ribbons up to a fifth narrower where they bend), so
the triangles' exact overlap alone could miss a block the mask AOV shows a
curve in. :func:`cover_native_curves` adds, for each curve object, the blocks
of the pixel centres whose camera ray hits that object's native curves: the
render's own pixel-centre rays (``render.camera.generate_camera_rays`` at
offset 0.5, as the mask pass), through the frame re-centred as the render
traces it (``render.recentre``), against an Embree scene of that object's curves
alone (so a curve hidden behind another object still covers, as triangles do),
restricted to the pixels of the object's conservative screen rectangle (the
control hull of every segment, Catmull-Rom segments through their Bezier
handles, padded by the largest radius; one pixel of margin). A ray's hit on a
curve does not depend on the other geometry in the scene, so the blocks are a
superset of the ones the mask AOV shows each curve in, pixel for pixel; the
tessellation's triangles stay in the exact test too (what embreex traces), so
exact coverage is the union of both.

Without the binding (no numba) the curves are traced as their tessellation
everywhere and nothing is added.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene

#: Pixels of pixel-centre rays cast at once.
RAY_BATCH = 1 << 20


def native_curves_traced() -> bool:
    """Whether the renderer traces BasisCurves as native curves here (the own Embree binding is usable)."""
    from semantics_cli.render import embree

    return embree.choice() != "embreex" and embree.binding_problem() is None


def curve_bounds(frame: FrameScene) -> np.ndarray:
    """(k, 2, 3) float64 conservative world bounds of each object's native curves (inf/-inf: none)."""
    from semantics_cli.render.embree.curves import buffers

    k = frame.num_objects
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    for cs in frame.curves:  # loop over curve sets (a few per frame)
        b = buffers(cs)
        pts = b.points.astype(np.float64)
        seg_obj = np.asarray(b.segment_object, dtype=np.int64)
        order = 2 if b.flags is not None else 4
        idx = b.index.astype(np.int64)[:, None] + np.arange(order)[None, :]
        idx = np.minimum(idx, pts.shape[0] - 1)
        hull = pts[idx]  # (s, order, 4)
        if order == 4 and cs.basis == "catmullRom":  # the segment lies in the hull of its Bezier points
            p0, p1, p2, p3 = hull[:, 0], hull[:, 1], hull[:, 2], hull[:, 3]
            hull = np.concatenate([hull, np.stack([p1 + (p2 - p0) / 6.0, p2 - (p3 - p1) / 6.0], axis=1)], axis=1)
        r = np.abs(hull[..., 3]).max(axis=1)
        slo = hull[..., :3].min(axis=1) - r[:, None]
        shi = hull[..., :3].max(axis=1) + r[:, None]
        np.minimum.at(lo, seg_obj, slo)
        np.maximum.at(hi, seg_obj, shi)
    return np.stack([lo, hi], axis=1)


def cover_native_curves(frame: FrameScene, camera: Camera, grid: BlockGrid, covered: np.ndarray) -> np.ndarray:
    """Mark into ``covered`` (k, blocks) the blocks where each object's native curves meet a pixel-centre ray."""
    if not frame.curves or not native_curves_traced():
        return covered
    from semantics_cli.frameblock.coverage import object_screen_rects
    from semantics_cli.render.camera import generate_camera_rays
    from semantics_cli.render.embree.curves import CurveScene
    from semantics_cli.render.embree.sources import curves_of
    from semantics_cli.render.recentre import recentre, trace_origin

    frame_t, cam = recentre(frame, camera, trace_origin(frame))
    bounds = curve_bounds(frame_t)
    has = np.isfinite(bounds).all(axis=(1, 2))
    rects, valid = object_screen_rects(replace(frame_t, bounds=np.where(has[:, None, None], bounds, 0.0),
                                               present=has), cam)
    block_of_pixel = grid.pixel_block_image.reshape(-1)
    for obj in np.flatnonzero(valid & has):  # loop over curve objects on screen
        keep = np.zeros(frame.num_objects, dtype=bool)
        keep[obj] = True
        x0, y0, x1, y1 = rects[obj]
        xs = np.arange(max(int(np.floor(x0)) - 1, 0), min(int(np.ceil(x1)) + 1, cam.width))
        ys = np.arange(max(int(np.floor(y0)) - 1, 0), min(int(np.ceil(y1)) + 1, cam.height))
        if xs.size == 0 or ys.size == 0:
            continue
        scene = CurveScene(curves_of(frame_t.curves, keep))
        pixels = (ys[:, None] * cam.width + xs[None, :]).reshape(-1).astype(np.int64)
        for start in range(0, pixels.size, RAY_BATCH):  # batches of pixel centres
            pix = pixels[start:start + RAY_BATCH]
            rays = generate_camera_rays(cam, pix, np.array([0.5, 0.5]))
            got, _, _ = scene.closest(rays.origins, rays.directions, rays.tmax)
            covered[obj, block_of_pixel[pix[got == obj]]] = True
    return covered
