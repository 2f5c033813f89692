"""Unoccluded pixels of instanced copies, by casting the pixel centres within each copy's bounds at the copy alone.

An object's ``unoccluded_pixels`` is the number of pixel centres it would cover
if it were alone in the frame: the pixel centres whose camera ray, between the
near and the far plane, meets one of its triangles. :mod:`.raster` finds them
by rasterising the object's world-space triangles, which for an instanced copy
means flattening it: a million copies of a 1,560-triangle ball are 1.56 billion
triangles (hundreds of gigabytes). Here a copy costs what it covers on screen
instead:

1. the copy's screen rectangle comes from its prototype's local bounds box
   (eight corners through the copy's transform and the camera);
2. every pixel centre in that rectangle is one (copy, pixel) ray, carried into
   the copy's local space by the inverse of its transform (the ray's parameter
   ``t`` is unchanged by an affine map, so the near/far extent is too);
3. the rays are traced, as occlusion queries, through one accelerator of the
   prototype's local triangles (built once per prototype, shared by all its
   copies), in batches of :data:`RAY_BUDGET`;
4. the rays that meet it are united with the copy's visible pixels (as the
   rasteriser unites its spans with them) and counted per object.

A copy whose bounds box reaches the near plane (its projection is unbounded) or
covers more pixels than its prototype has triangles (rasterising it is then the
cheaper way) is left to :mod:`.raster`, flattened on its own. The two methods
agree on every pixel centre that is not exactly on a projected triangle edge:
the rasteriser counts such a centre, Embree's watertight test may not (a
tie measured as zero pixels on the test scenes).
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene

__all__ = ["RAY_BUDGET", "InstancedCounts", "instanced_unoccluded"]

#: (copy, pixel) rays traced at once (about 200 bytes each while a batch is prepared).
RAY_BUDGET = 1 << 21
_CORNERS = np.array([[i & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], dtype=np.float64)


class InstancedCounts:
    """What :func:`instanced_unoccluded` found: the frame objects it counted and their counts.

    Attributes
    ----------
    handled : (frame.num_objects,) bool
        Frame objects counted here (the others are left to the rasteriser).
    counts : (k,) int64
        Per output-table entry: the counts of the handled objects (0 elsewhere).
    table_handled : (k,) bool
        The output-table entries of the handled objects.
    rays : int
        (copy, pixel) rays traced.
    """

    def __init__(self, handled: np.ndarray, counts: np.ndarray, table_handled: np.ndarray, rays: int) -> None:
        self.handled = handled
        self.counts = counts
        self.table_handled = table_handled
        self.rays = rays


def _screen_boxes(mats: np.ndarray, lo: np.ndarray, hi: np.ndarray, camera: Camera):
    """Per copy: pixel-centre index box ``x0, x1, y0, y1`` (inclusive) of its bounds box, and whether the box lies
    wholly beyond the near plane (its projection is then the box of the projected corners)."""
    corners = lo + _CORNERS * (hi - lo)  # (8, 3) local
    cam = np.asarray(camera.cam_from_world, dtype=np.float64)
    m = np.einsum("ij,cjk->cik", cam, mats)  # camera from local, per copy
    p = np.einsum("cij,kj->cki", m[:, :3, :3], corners) + m[:, None, :3, 3]  # (c, 8, 3) camera space
    depth = -p[..., 2]
    ahead = (depth > camera.near).all(axis=1)
    ndc, _ = camera.ndc_from_cam_points(np.where(ahead[:, None, None], p, -1.0).reshape(-1, 3))
    pix = camera.pixels_from_ndc(ndc).reshape(-1, 8, 2)
    pmin, pmax = pix.min(axis=1), pix.max(axis=1)
    x0 = np.clip(np.ceil(pmin[:, 0] - 0.5), 0, camera.width).astype(np.int64)
    x1 = np.clip(np.floor(pmax[:, 0] - 0.5), -1, camera.width - 1).astype(np.int64)
    y0 = np.clip(np.ceil(pmin[:, 1] - 0.5), 0, camera.height).astype(np.int64)
    y1 = np.clip(np.floor(pmax[:, 1] - 0.5), -1, camera.height - 1).astype(np.int64)
    beyond = (depth >= camera.far).all(axis=1)  # wholly past the far plane: covers nothing
    return x0, x1, y0, y1, ahead & np.isfinite(pix).all(axis=(1, 2)), beyond


def _prototype_accelerator(frame: FrameScene, mesh):
    """An accelerator of the prototype's local triangles alone (one object, no materials)."""
    from dataclasses import replace

    from semantics_cli.render.accel import make_accelerator

    t = mesh.triangles.shape[0]
    local = replace(
        frame, vertices=np.asarray(mesh.vertices, dtype=np.float64), triangles=np.asarray(mesh.triangles),
        normals=np.asarray(mesh.normals, dtype=np.float64), tri_object=np.zeros(t, dtype=np.int32), materials=(),
        dynamic=None, edges=None, edge_object=None, curves=(), curve_tris=None, primvars={}, tri_material=None,
        instances=(), warnings=[],
    )  # fmt: skip
    return make_accelerator(local, "embree" if _has_embree() else "numpy")


def _has_embree() -> bool:
    from semantics_cli.render import accel

    return bool(accel.has_embree)


def instanced_unoccluded(frame: FrameScene, camera: Camera, table_of_frame: np.ndarray, k: int,
                         object_of_pixel: np.ndarray) -> InstancedCounts:
    """Unoccluded pixel counts of the frame's instanced copies (see the module docstring).

    Parameters
    ----------
    frame : FrameScene
        With ``instances`` (a frame without them returns nothing handled).
    camera : Camera
    table_of_frame : (frame.num_objects,) int64
        Output-table index of each frame object (-1: ignored).
    k : int
        Size of the output table.
    object_of_pixel : (height * width,) int
        Output-table index of the object seen in each pixel (negative: none).
    """
    n_obj = frame.num_objects
    handled = np.zeros(n_obj, dtype=bool)
    counts = np.zeros(k, dtype=np.int64)
    if not frame.instances:
        return InstancedCounts(handled, counts, np.zeros(k, dtype=bool), 0)
    w, h = camera.width, camera.height
    table_of_frame = np.asarray(table_of_frame, dtype=np.int64)
    world = np.asarray(frame.world_from_object, dtype=np.float64)
    present = np.asarray(frame.present, dtype=bool)
    keys: list[np.ndarray] = []  # output object * (w * h) + pixel of every covered pixel centre
    traced = 0
    for mesh in frame.instances:  # loop over prototypes
        copies = np.asarray(mesh.copy_object, dtype=np.int64)
        tab = table_of_frame[copies]
        copies, tab = copies[tab >= 0], tab[tab >= 0]
        if copies.size == 0 or mesh.triangles.shape[0] == 0:
            continue
        verts = np.asarray(mesh.vertices, dtype=np.float64)
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        mats = world[copies]
        x0, x1, y0, y1, ahead, beyond = _screen_boxes(mats, lo, hi, camera)
        nx, ny = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
        area = nx * ny
        # rasterising is cheaper past one pixel per triangle; a box through the near plane has no finite projection
        cast = ahead & (area <= mesh.triangles.shape[0]) & present[copies]
        handled[copies[cast | beyond | ~present[copies]]] = True
        sel = np.flatnonzero(cast & ~beyond & (area > 0))
        if sel.size == 0:
            continue
        accel = _prototype_accelerator(frame, mesh)
        inv = np.linalg.inv(mats[sel])  # local from world, per cast copy
        a = area[sel]
        cum = np.cumsum(a)
        start = 0
        while start < sel.size:  # batches of (copy, pixel) rays
            prev = int(cum[start - 1]) if start else 0
            stop = max(int(np.searchsorted(cum, prev + RAY_BUDGET, side="right")), start + 1)
            c = a[start:stop]
            ray_copy = np.repeat(np.arange(start, stop), c)
            j = np.arange(ray_copy.size, dtype=np.int64) - np.repeat(np.cumsum(c) - c, c)  # ray within its box
            s = sel[ray_copy]
            dy, dx = np.divmod(j, nx[s])
            px, py = x0[s] + dx, y0[s] + dy
            o, d, tmax = camera.rays(px + 0.5, py + 0.5)
            m = inv[ray_copy]
            o_l = np.einsum("nij,nj->ni", m[:, :3, :3], o) + m[:, :3, 3]
            d_l = np.einsum("nij,nj->ni", m[:, :3, :3], d)  # not renormalised: t (and tmax) stays the world's
            hit = accel.occluded(o_l.T.astype(np.float32), d_l.T.astype(np.float32), tmax)
            traced += ray_copy.size
            got = np.flatnonzero(hit)
            keys.append(tab[s[got]] * (w * h) + py[got] * w + px[got])
            start = stop
    # the handled objects' visible pixels count too (the rasteriser's union with the visible runs)
    obj_px = np.asarray(object_of_pixel, dtype=np.int64).reshape(-1)
    handled_tab = np.zeros(k, dtype=bool)
    ht = table_of_frame[handled]
    handled_tab[ht[ht >= 0]] = True
    seen = np.flatnonzero((obj_px >= 0) & (obj_px < k))
    seen = seen[handled_tab[obj_px[seen]]]
    keys.append(obj_px[seen] * (w * h) + seen)
    every = np.unique(np.concatenate(keys))
    counts += np.bincount(every // (w * h), minlength=k)[:k]
    return InstancedCounts(handled, counts, handled_tab, traced)
