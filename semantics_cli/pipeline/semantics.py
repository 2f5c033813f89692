"""The per-frame semantics model of ``scenesem decode`` and its JSON form.

One JSON document per decoded frame (``schemas/semantics.schema.json``,
:data:`SCHEMA_VERSION`) says, for every frameblock, which objects lie in it and
how far they are, and for every object where it is, how it is placed, how much of
it is seen and what is near it: the paper's section IV.C semantics (``d``, ``t``,
``r``, ``s`` and neighbours within a cutoff), plus the verification of the mask.

Everything here is numpy over arrays of objects, blocks, pixels or (object,
block) pairs; Python loops run over objects only (building their JSON records)
and over chunks of objects (bounded memory). The block table and the
(block, object) pair table are written **column-wise** (one JSON array per field)
so no Python code ever loops over blocks.

Conventions (the JSON schema repeats them)
------------------------------------------
* Matrices are 4x4, row-major nested lists, acting on **column** vectors
  (``p_world = world_from_object @ p_object``, translation in the last column):
  the transpose of USD's row-vector ``GfMatrix4d``.
* Pixels: x right, y down from the top-left corner; pixel (x, y) covers
  ``[x, x+1) x [y, y+1)``. Integer boxes ``[x0, y0, x1, y1]`` have exclusive
  upper bounds; continuous boxes are in pixel units.
* Lengths and distances are in scene units; angles in degrees; depth is the
  camera-space distance along the view axis (the ``Z`` AOV).
* Decomposition: ``world_from_object = T @ R @ S`` with ``R`` a rotation
  (det +1), ``S = diag(scale)``, shear discarded. ``rotate_xyz`` are USD
  ``xformOp:rotateXYZ`` angles (X applied first, then Y, then Z: ``R = Rz @ Ry @ Rx``);
  ``orientation`` is the same rotation as a unit quaternion ``[w, x, y, z]``
  with ``w >= 0``. A mirrored transform (negative determinant) gets one negative
  scale (the axis whose flip leaves the rotation closest to identity). A zero
  scale axis gets scale 0 and the rotation is completed from the other two axes
  (or is the identity when fewer than two axes are non-degenerate): never NaN.
* Occlusion: ``1 - visible_pixels / unoccluded_pixels``, where
  ``unoccluded_pixels`` counts the pixel centres covered by the object's own
  projected, near/far-clipped triangles (what a render of the object alone
  would show at one sample per pixel, the mask AOV's sampling), united with the
  object's visible pixels so the ratio always lies in [0, 1]; null when
  ``unoccluded_pixels`` is 0.
* ``d`` (the paper's "distance to centre of frameblock"): from the object's
  world position (its ``world_from_object`` translation) to the world point of
  the block centre on the camera's near plane (the origin of the primary ray
  through the block's centre pixel coordinate). ``ray_distance``: from the
  object's position to that ray (a half line starting on the near plane).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semantics_cli.errors import DecodeError
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.frameblock.coverage import clip_to_frustum_depth, object_screen_rects
from semantics_cli.model.scene import Camera, FrameScene

SCHEMA_VERSION = "scenesem.semantics/1"

#: Longest list written for any verification category (the full count is always given).
LIST_CAP = 20

#: Ghost kinds of a (block, object) pair, as stored in ``BlockPairs.ghost``.
GHOST_NONE, GHOST_OCCLUDED, GHOST_AMBIGUITY = 0, 1, 2
GHOST_NAMES = (None, "occluded", "ambiguity")

#: Cells of the per-object raster buffers processed at once by :func:`unoccluded_pixels`.
RASTER_BUDGET = 1 << 24
#: (triangle, pixel) pairs tested at once by :func:`unoccluded_pixels`.
PAIR_BUDGET = 1 << 22


# ------------------------------------------------------------------ transforms
@dataclass(frozen=True)
class Transforms:
    """Decomposed world transforms of k objects.

    Attributes
    ----------
    translate : (k, 3) float64
        World position (scene units).
    rotate_xyz : (k, 3) float64
        Euler angles in degrees, ``R = Rz @ Ry @ Rx``.
    orientation : (k, 4) float64
        Unit quaternion ``[w, x, y, z]``, ``w >= 0``.
    scale : (k, 3) float64
        Per-axis scale (one may be negative for a mirror; 0 for a flat axis).
    rotation : (k, 3, 3) float64
        The rotation matrices (det +1).
    """

    translate: np.ndarray
    rotate_xyz: np.ndarray
    orientation: np.ndarray
    scale: np.ndarray
    rotation: np.ndarray


def decompose_transforms(world_from_object: np.ndarray) -> Transforms:
    """Split 4x4 column-vector transforms into translate, rotation and scale.

    Parameters
    ----------
    world_from_object : (k, 4, 4) float64
        Affine object-to-world matrices (column vectors).

    Returns
    -------
    Transforms
        ``world_from_object[:, :3, :3] ~= rotation @ diag(scale)`` exactly when the
        matrix has no shear; with shear, the nearest rotation (polar
        decomposition) and the scale along its axes.
    """
    m = np.asarray(world_from_object, dtype=np.float64).reshape(-1, 4, 4)
    k = m.shape[0]
    translate = m[:, :3, 3].copy()
    a = m[:, :3, :3]
    norms = np.linalg.norm(a, axis=1)  # (k, 3) column norms
    zero = norms <= 1e-12 * norms.max(axis=1, keepdims=True)
    cols = np.where(zero[:, None, :], 0.0, a / np.where(zero, 1.0, norms)[:, None, :])
    live = (~zero).sum(axis=1)
    identity = np.broadcast_to(np.eye(3), (k, 3, 3))

    # one flat axis: complete the basis with the cross product of the other two
    flat = np.flatnonzero(live == 2)
    if flat.size:
        axis = np.argmax(zero[flat], axis=1)
        c1 = cols[flat, :, (axis + 1) % 3]
        c2 = cols[flat, :, (axis + 2) % 3]
        cross = np.cross(c1, c2)
        length = np.linalg.norm(cross, axis=1)
        ok = length > 1e-12
        cols[flat[ok], :, axis[ok]] = cross[ok] / length[ok, None]
        live[flat[~ok]] = 1  # the two axes are parallel: rank 1
    degenerate = live < 2
    cols = np.where(degenerate[:, None, None], identity, cols)

    # nearest orthogonal matrix (polar decomposition through the SVD)
    u, _, vt = np.linalg.svd(cols)
    rot = u @ vt
    mirrored = np.linalg.det(rot) < 0
    if mirrored.any():
        rows = np.flatnonzero(mirrored)
        axis = np.argmin(np.diagonal(rot[rows], axis1=1, axis2=2), axis=1)
        rot[rows, :, axis] *= -1.0
    scale = np.einsum("kij,kij->kj", rot, a)  # diag(R^T A): signed scale along R's axes
    scale = np.where(zero, 0.0, np.where(degenerate[:, None], norms, scale)) + 0.0
    return Transforms(translate, euler_xyz_degrees(rot), quaternion_wxyz(rot), scale, rot)


def euler_xyz_degrees(rotation: np.ndarray) -> np.ndarray:
    """USD ``rotateXYZ`` angles of rotation matrices.

    Parameters
    ----------
    rotation : (k, 3, 3) float64
        Rotations acting on column vectors, ``R = Rz(z) @ Ry(y) @ Rx(x)``.

    Returns
    -------
    angles : (k, 3) float64
        ``x, y, z`` in degrees; ``y`` in [-90, 90]. At gimbal lock (``|y| = 90``)
        ``z`` is 0 and ``x`` carries the whole remaining rotation.
    """
    r = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
    sy = np.clip(-r[:, 2, 0], -1.0, 1.0)
    y = np.arcsin(sy)
    locked = np.abs(sy) > 1.0 - 1e-12
    x = np.where(locked, np.arctan2(-r[:, 1, 2], r[:, 1, 1]), np.arctan2(r[:, 2, 1], r[:, 2, 2]))
    z = np.where(locked, 0.0, np.arctan2(r[:, 1, 0], r[:, 0, 0]))
    return np.degrees(np.stack([x, y, z], axis=1)) + 0.0  # + 0.0: no -0.0 in the JSON


def quaternion_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation matrices (Shepperd's method).

    Parameters
    ----------
    rotation : (k, 3, 3) float64

    Returns
    -------
    q : (k, 4) float64
        ``[w, x, y, z]`` with ``w >= 0``.
    """
    r = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    trace = m00 + m11 + m22
    cands = np.stack([trace, m00, m11, m22], axis=1)
    pick = np.argmax(cands, axis=1)
    # each candidate's 4*component^2 = 1 + 2*cand - trace (for w: 1 + trace)
    s = 2.0 * np.sqrt(np.maximum(1.0 + 2.0 * cands[np.arange(r.shape[0]), pick] - trace, 1e-300))
    q = np.zeros((r.shape[0], 4))
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s21, s02, s10 = r[:, 2, 1] + r[:, 1, 2], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 0] + r[:, 0, 1]
    options = [
        np.stack([0.25 * s, d21 / s, d02 / s, d10 / s], axis=1),
        np.stack([d21 / s, 0.25 * s, s10 / s, s02 / s], axis=1),
        np.stack([d02 / s, s10 / s, 0.25 * s, s21 / s], axis=1),
        np.stack([d10 / s, s02 / s, s21 / s, 0.25 * s], axis=1),
    ]
    for case, value in enumerate(options):  # four formulas, not a loop over data
        q = np.where((pick == case)[:, None], value, q)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q + 0.0


# ---------------------------------------------------------------- image space
def pixel_bboxes(object_of_pixel: np.ndarray, k: int, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Tight pixel boxes of each object's pixels, with bincounts only (no sort).

    Parameters
    ----------
    object_of_pixel : (height * width,) int
        Row-major object index per pixel, negative for none.
    k : int
        Number of objects.
    width, height : int

    Returns
    -------
    boxes : (k, 4) int64
        ``x0, y0, x1, y1`` with exclusive upper bounds (0 where ``has`` is False).
    has : (k,) bool
        The object owns at least one pixel.
    """
    obj = np.asarray(object_of_pixel).reshape(-1)
    sel = np.flatnonzero(obj >= 0)
    boxes = np.zeros((k, 4), dtype=np.int64)
    counts = np.bincount(obj[sel], minlength=k)[:k] if sel.size else np.zeros(k, np.int64)
    has = counts > 0
    if not sel.size:
        return boxes, has
    vis = np.flatnonzero(has)
    compact = np.zeros(k, dtype=np.int64)
    compact[vis] = np.arange(vis.size)
    cobj = compact[obj[sel]]
    ys, xs = np.divmod(sel, width)
    rows = np.bincount(cobj * height + ys, minlength=vis.size * height).reshape(vis.size, height) > 0
    cols = np.bincount(cobj * width + xs, minlength=vis.size * width).reshape(vis.size, width) > 0
    boxes[vis, 0] = np.argmax(cols, axis=1)
    boxes[vis, 2] = width - np.argmax(cols[:, ::-1], axis=1)
    boxes[vis, 1] = np.argmax(rows, axis=1)
    boxes[vis, 3] = height - np.argmax(rows[:, ::-1], axis=1)
    return boxes, has


def loose_bboxes(frame: FrameScene, camera: Camera, table_of_frame: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Projected world bounds of each object, clamped to the image.

    Parameters
    ----------
    frame : FrameScene
    camera : Camera
    table_of_frame : (frame.num_objects,) int64
        Index in the output object table of each frame object (-1: not listed).
    k : int
        Size of the output table.

    Returns
    -------
    rects : (k, 4) float64
        ``x0, y0, x1, y1`` in continuous pixels, clamped to ``[0, width] x [0, height]``.
    valid : (k,) bool
        The depth-clipped bounds box touches the image.
    """
    rects_f, valid_f = object_screen_rects(frame, camera)
    rects = np.zeros((k, 4))
    valid = np.zeros(k, dtype=bool)
    keep = np.flatnonzero((table_of_frame >= 0) & valid_f)
    lim = np.array([camera.width, camera.height, camera.width, camera.height], dtype=np.float64)
    rects[table_of_frame[keep]] = np.clip(rects_f[keep], 0.0, lim)
    valid[table_of_frame[keep]] = True
    return rects, valid


def unoccluded_pixels(
    frame: FrameScene,
    camera: Camera,
    table_of_frame: np.ndarray,
    k: int,
    object_of_pixel: np.ndarray,
    visible_boxes: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Pixel centres each object would cover if it were alone, united with its visible pixels.

    Every triangle is clipped to the near/far range and projected; for each pixel
    row it spans, the run of pixel centres inside it (edges included) is found
    analytically and added to a per-object difference buffer over the object's
    screen box; a cumulative sum turns the runs into coverage. The object's own
    visible pixels (``object_of_pixel``) are marked too, so the result is never
    smaller than its visible pixel count.

    Parameters
    ----------
    frame : FrameScene
    camera : Camera
    table_of_frame : (frame.num_objects,) int64
        Output-table index of each frame object (-1: ignored).
    k : int
        Size of the output table.
    object_of_pixel : (height * width,) int
        Output-table index of the object seen in each pixel (negative: none).
    visible_boxes : ((k, 4) int64, (k,) bool), optional
        :func:`pixel_bboxes` of ``object_of_pixel`` when already computed.

    Returns
    -------
    counts : (k,) int64
    """
    w, h = camera.width, camera.height
    obj_px = np.asarray(object_of_pixel).reshape(-1)
    counts = np.zeros(k, dtype=np.int64)
    tri_obj = table_of_frame[frame.tri_object] if frame.tri_object.size else np.zeros(0, np.int64)
    keep = tri_obj >= 0
    pix = np.zeros((0, 3, 2))
    tobj = np.zeros(0, dtype=np.int64)
    if keep.any():
        tris_cam = camera.to_camera(frame.vertices)[frame.triangles[keep]]
        clipped, src = clip_to_frustum_depth(tris_cam, camera)
        if clipped.shape[0]:
            ndc, _ = camera.ndc_from_cam_points(clipped.reshape(-1, 3))
            pix = camera.pixels_from_ndc(ndc).reshape(-1, 3, 2)
            tobj = tri_obj[keep][src]
    finite = np.all(np.isfinite(pix), axis=(1, 2))
    pix, tobj = pix[finite], tobj[finite]
    # pixel-centre ranges (inclusive) of every triangle, clamped to the image
    lo, hi = pix.min(axis=1), pix.max(axis=1)
    x0 = np.clip(np.ceil(lo[:, 0] - 0.5), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(hi[:, 0] - 0.5), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(lo[:, 1] - 0.5), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(hi[:, 1] - 0.5), -1, h - 1).astype(np.int64)
    area2 = _cross2(pix[:, 1] - pix[:, 0], pix[:, 2] - pix[:, 0])
    ok = (x1 >= x0) & (y1 >= y0) & (np.abs(area2) > 0)
    pix, tobj, x0, x1, y0, y1 = pix[ok], tobj[ok], x0[ok], x1[ok], y0[ok], y1[ok]

    # per-object screen boxes: the union of its triangles' and its visible pixels' boxes
    big = np.iinfo(np.int64).max
    bx0 = np.full(k, big)
    by0 = np.full(k, big)
    bx1 = np.full(k, -1)
    by1 = np.full(k, -1)
    np.minimum.at(bx0, tobj, x0)
    np.minimum.at(by0, tobj, y0)
    np.maximum.at(bx1, tobj, x1)
    np.maximum.at(by1, tobj, y1)
    vboxes, vhas = visible_boxes if visible_boxes is not None else pixel_bboxes(obj_px, k, w, h)
    bx0 = np.where(vhas, np.minimum(bx0, vboxes[:, 0]), bx0)
    by0 = np.where(vhas, np.minimum(by0, vboxes[:, 1]), by0)
    bx1 = np.where(vhas, np.maximum(bx1, vboxes[:, 2] - 1), bx1)
    by1 = np.where(vhas, np.maximum(by1, vboxes[:, 3] - 1), by1)
    has = bx1 >= bx0
    stride = np.where(has, bx1 - bx0 + 2, 0)  # one spare column per row ends the runs
    rows = np.where(has, by1 - by0 + 1, 0)
    area = stride * rows
    objs = np.flatnonzero(has)
    if objs.size == 0:
        return counts

    # chunks of objects whose buffers fit the budget (one object may exceed it alone)
    chunk_of = np.full(k, -1, dtype=np.int64)
    chunk_of[objs] = np.cumsum(area[objs]) // RASTER_BUDGET
    sel_px = np.flatnonzero(obj_px >= 0)
    px_obj = obj_px[sel_px]
    order_t = np.argsort(chunk_of[tobj], kind="stable")
    tri_chunk = chunk_of[tobj][order_t]
    box = (bx0, by0, stride)
    for chunk in np.unique(chunk_of[objs]):  # loop over chunks of objects
        members = objs[chunk_of[objs] == chunk]
        offset = np.zeros(k, dtype=np.int64)
        offset[members] = np.cumsum(area[members]) - area[members]
        size = int(area[members].sum())
        lo_t, hi_t = np.searchsorted(tri_chunk, [chunk, chunk + 1])
        diff = _span_differences(order_t[lo_t:hi_t], pix, tobj, y0, y1, w, offset, box, size)
        covered = np.cumsum(diff, dtype=np.int32) > 0
        mine = chunk_of[px_obj] == chunk
        p_obj = px_obj[mine]
        py, px = np.divmod(sel_px[mine], w)
        covered[offset[p_obj] + (py - by0[p_obj]) * stride[p_obj] + (px - bx0[p_obj])] = True
        counts[members] = np.add.reduceat(covered, offset[members], dtype=np.int64)
    return counts


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _span_differences(tris, pix, tobj, y0, y1, width, offset, box, size) -> np.ndarray:
    """+1 / -1 at the start / one past the end of every (triangle, row) run of pixel centres."""
    bx0, by0, stride = box
    diff = np.zeros(size, dtype=np.int32)
    if tris.size == 0:
        return diff
    n = y1[tris] - y0[tris] + 1
    cum = np.cumsum(n)
    start = 0
    while start < tris.size:  # batches of (triangle, row) pairs
        base = cum[start - 1] if start else 0
        stop = max(int(np.searchsorted(cum, base + PAIR_BUDGET, side="right")), start + 1)
        sel = tris[start:stop]
        c = n[start:stop]
        pair_tri = np.repeat(sel, c)
        row = y0[pair_tri] + np.arange(pair_tri.size, dtype=np.int64) - np.repeat(np.cumsum(c) - c, c)
        yc = row + 0.5
        t = pix[pair_tri]
        xl = np.full(pair_tri.size, np.inf)
        xr = np.full(pair_tri.size, -np.inf)
        for e in range(3):  # the three edges
            a, b = t[:, e], t[:, (e + 1) % 3]
            dy = b[:, 1] - a[:, 1]
            crosses = ((a[:, 1] - yc) * (b[:, 1] - yc) <= 0) & (dy != 0)
            x = a[:, 0] + (yc - a[:, 1]) * (b[:, 0] - a[:, 0]) / np.where(dy != 0, dy, 1.0)
            xl = np.where(crosses, np.minimum(xl, x), xl)
            xr = np.where(crosses, np.maximum(xr, x), xr)
        xs = np.clip(np.ceil(xl - 0.5), 0, width).astype(np.int64)
        xe = np.clip(np.floor(xr - 0.5), -1, width - 1).astype(np.int64)
        run = np.isfinite(xl) & (xe >= xs)
        o = tobj[pair_tri[run]]
        first = offset[o] + (row[run] - by0[o]) * stride[o] - bx0[o]
        ones = np.ones(o.size, dtype=np.int32)  # same dtype as diff: ufunc.at's fast path
        np.add.at(diff, first + xs[run], ones)
        np.subtract.at(diff, first + xe[run] + 1, ones)
        start = stop
    return diff


# --------------------------------------------------------------- world space
def block_centre_rays(grid: BlockGrid, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Primary rays through every block's centre.

    Parameters
    ----------
    grid : BlockGrid
    camera : Camera

    Returns
    -------
    origins : (num_blocks, 3) float64
        World points of the block centres on the near plane.
    directions : (num_blocks, 3) float64
        Unit directions.
    """
    bounds = grid.block_pixel_bounds(np.arange(grid.num_blocks)).astype(np.float64)
    cx = 0.5 * (bounds[:, 0] + bounds[:, 2])
    cy = 0.5 * (bounds[:, 1] + bounds[:, 3])
    origins, directions, _ = camera.rays(cx, cy)
    return origins, directions


def point_ray_distances(
    points: np.ndarray, origins: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distances of points to ray origins and to the rays (half lines).

    Parameters
    ----------
    points, origins, directions : (n, 3) float64
        Directions are unit length.

    Returns
    -------
    to_origin : (n,) float64
    to_ray : (n,) float64
        Distance to the closest point ``origin + t * direction`` with ``t >= 0``.
    """
    v = points - origins
    to_origin = np.linalg.norm(v, axis=1)
    t = np.maximum(np.einsum("ij,ij->i", v, directions), 0.0)
    to_ray = np.linalg.norm(v - t[:, None] * directions, axis=1)
    return to_origin, to_ray


#: Most (object, neighbour) entries one frame's JSON may list (about 60 bytes each).
MAX_NEIGHBOUR_PAIRS = 2_000_000


def neighbour_lists(positions: np.ndarray, present: np.ndarray, cutoff: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Objects within ``cutoff`` of each object (centre to centre).

    Parameters
    ----------
    positions : (k, 3) float64
        World positions.
    present : (k,) bool
        Absent objects have no neighbours and are nobody's neighbour.
    cutoff : float
        Largest distance kept (inclusive), scene units.

    Returns
    -------
    lists : list of k (indices (m,) int64, distances (m,) float64)
        Sorted by distance then index; the object itself is excluded.

    Raises
    ------
    DecodeError
        More than :data:`MAX_NEIGHBOUR_PAIRS` entries in all (e.g. 10,000 objects
        within the cutoff of each other make 10^8): the cutoff must be lowered.
    """
    k = positions.shape[0]
    empty = (np.zeros(0, np.int64), np.zeros(0))
    out: list[tuple[np.ndarray, np.ndarray]] = [empty] * k
    idx = np.flatnonzero(present & np.all(np.isfinite(positions), axis=1))
    if idx.size < 2 or not cutoff >= 0:
        return out
    # sorted by x, a chunk of objects is only compared with those whose x lies within the
    # cutoff of the chunk's x range (a sweep: scenes of many small objects stay fast)
    order = np.argsort(positions[idx, 0], kind="stable")
    idx = idx[order]
    pts = positions[idx]
    xs = pts[:, 0]
    rows = max(1, (1 << 22) // idx.size)
    total = 0
    for start in range(0, idx.size, rows):  # chunks of objects
        stop = min(idx.size, start + rows)
        lo = int(np.searchsorted(xs, xs[start] - cutoff, side="left"))
        hi = int(np.searchsorted(xs, xs[stop - 1] + cutoff, side="right"))
        d = np.linalg.norm(pts[start:stop, None, :] - pts[None, lo:hi, :], axis=2)
        near = d <= cutoff
        near[np.arange(stop - start), np.arange(start, stop) - lo] = False
        total += int(np.count_nonzero(near))
        if total > MAX_NEIGHBOUR_PAIRS:
            raise DecodeError(
                f"{idx.size} objects have more than {MAX_NEIGHBOUR_PAIRS} neighbour entries within "
                f"--cutoff {cutoff:g}: lower the cutoff (scene units)"
            )
        r, c = np.nonzero(near)
        dist = d[r, c]
        c = c + lo
        order = np.lexsort((idx[c], dist, r))
        r, c, dist = r[order], c[order], dist[order]
        splits = np.searchsorted(r, np.arange(1, stop - start))
        for local, (cc, dd) in enumerate(zip(np.split(c, splits), np.split(dist, splits), strict=True)):
            out[idx[start + local]] = (idx[cc], dd)  # loop over objects
    return out


# ---------------------------------------------------------------------- model
@dataclass
class ObjectTable:
    """The objects a frame's semantics describe, index = JSON ``objects[i].index``.

    Attributes
    ----------
    paths : tuple of str or None
        Prim paths (Cryptomatte names without a stage; None for an unnamed ID).
    anchors : tuple of str or None
        Editable prim of each object (None without a stage).
    labels : tuple of tuple of str
    present : (k,) bool
        Has geometry at this time (stage), or is listed by the manifest / image.
    world_from_object : (k, 4, 4) float64 or None
        None without a stage; rows of objects missing from the stage are NaN.
    codes : (k, 3) uint64 or None
        The encoding's r, g, b at this frame.
    bits : int
    crypto_ids : (k,) uint32 or None
        Cryptomatte ID bits (Cryptomatte decoding only).
    bounds : (k, 2, 3) float64 or None
        World axis-aligned bounds of each object's triangles (NaN: none).
    """

    paths: tuple
    anchors: tuple
    labels: tuple
    present: np.ndarray
    world_from_object: np.ndarray | None
    codes: np.ndarray | None
    bits: int
    crypto_ids: np.ndarray | None = None
    bounds: np.ndarray | None = None

    @property
    def size(self) -> int:
        return len(self.paths)


@dataclass
class BlockPairs:
    """The (block, object) pair table, sorted by block then object.

    Attributes
    ----------
    block, obj : (m,) int64
    pixels : (m,) int64
        Pixels of the block attributed to the object.
    coverage : (m,) float64
        Fraction of the block's pixels the object covers (mask: pixels / block
        pixels; Cryptomatte: summed matte / block pixels).
    nearest_depth : (m,) float64
        Smallest ``Z`` of the object's pixels in the block; NaN when none / no Z.
    claimed : (m,) bool or None
        The encoding's code claims the block (None without an encoding).
    ghost : (m,) int8
        :data:`GHOST_NONE`, :data:`GHOST_OCCLUDED` or :data:`GHOST_AMBIGUITY`.
    visible : (m,) bool
    """

    block: np.ndarray
    obj: np.ndarray
    pixels: np.ndarray
    coverage: np.ndarray
    nearest_depth: np.ndarray
    claimed: np.ndarray | None
    ghost: np.ndarray
    visible: np.ndarray


@dataclass
class PixelStats:
    """Per-object image-space results.

    Attributes
    ----------
    visible : (k,) int64
    tight : (k, 4) int64 ; has_tight : (k,) bool
    loose : (k, 4) float64 or None ; has_loose : (k,) bool or None
    unoccluded : (k,) int64 or None
    """

    visible: np.ndarray
    tight: np.ndarray
    has_tight: np.ndarray
    loose: np.ndarray | None = None
    has_loose: np.ndarray | None = None
    unoccluded: np.ndarray | None = None


@dataclass
class Verification:
    """What checking a render against its encoding found (JSON ``verification``).

    ``status`` is ``"verified"``, ``"failed"`` or ``"unverified"`` (no encoding to
    check against). ``failures`` holds one line per failed check, ``notes`` one
    line per remark that does not fail the frame. Each category is JSON-ready:
    counts plus a list capped at :data:`LIST_CAP` items (``count`` is the full
    number of items, ``more`` how many were left out).
    """

    status: str = "unverified"
    failures: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    object_pixels: int = 0
    background_pixels: int = 0
    foreign_codes: dict = field(default_factory=lambda: {"pixels": 0, **capped([], 0)})
    code_mismatches: dict = field(default_factory=lambda: {"pixels": 0, **capped([], 0)})
    foreign_objects: dict = field(default_factory=lambda: {"pixels": 0, **capped([], 0)})
    misses: dict = field(default_factory=lambda: {"pixels": 0, "pairs": 0, **capped([], 0)})
    ghosts: dict = field(default_factory=lambda: {"occluded": 0, "ambiguity": 0, **capped([], 0)})
    exact_set: dict = field(default_factory=lambda: {"not_claimed": 0, "visible_outside": 0, **capped([], 0)})
    shared_codes: dict = field(default_factory=lambda: capped([], 0))
    header: dict = field(default_factory=dict)

    @property
    def ghost_total(self) -> int:
        return int(self.ghosts["occluded"]) + int(self.ghosts["ambiguity"])

    def summary(self) -> dict:
        """Counts only, for the sequence index and the CLI."""
        return {
            "foreign_code_pixels": int(self.foreign_codes["pixels"]),
            "foreign_codes": int(self.foreign_codes["count"]),
            "code_mismatch_pixels": int(self.code_mismatches["pixels"]),
            "foreign_object_pixels": int(self.foreign_objects["pixels"]),
            "missed_pixels": int(self.misses["pixels"]),
            "missed_blocks": int(self.misses["pairs"]),
            "ghost_occluded": int(self.ghosts["occluded"]),
            "ghost_ambiguity": int(self.ghosts["ambiguity"]),
            "exact_not_claimed": int(self.exact_set["not_claimed"]),
            "shared_code_groups": int(self.shared_codes["count"]),
            "object_pixels": int(self.object_pixels),
            "background_pixels": int(self.background_pixels),
        }

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "failures": list(self.failures),
            "notes": list(self.notes),
            "object_pixels": int(self.object_pixels),
            "background_pixels": int(self.background_pixels),
            "foreign_codes": self.foreign_codes,
            "code_mismatches": self.code_mismatches,
            "foreign_objects": self.foreign_objects,
            "misses": self.misses,
            "ghosts": self.ghosts,
            "exact_set": self.exact_set,
            "shared_codes": self.shared_codes,
            "header": self.header,
        }


def capped(items: list, count: int, cap: int = LIST_CAP) -> dict:
    """``{"count": total, "items": the first cap items, "more": total - shown}``."""
    shown = list(items[:cap])
    return {"count": int(count), "items": shown, "more": int(count) - len(shown)}


@dataclass
class SourceInfo:
    """Where the object pixels came from (JSON ``source``)."""

    kind: str  # "mask", "mask_preview", "image", "cryptomatte"
    detail: str
    id_aov: bool = False
    depth_aov: bool = False
    cryptomatte_layer: str | None = None

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "detail": self.detail,
            "id_aov": bool(self.id_aov),
            "depth_aov": bool(self.depth_aov),
            "cryptomatte_layer": self.cryptomatte_layer,
        }


@dataclass
class FrameSemantics:
    """Everything one frame's JSON holds, as arrays; :meth:`to_dict` makes the JSON.

    Attributes
    ----------
    time : float
        USD time code.
    render : str
        The decoded image file.
    grid : BlockGrid
    encoding : str or None
    source : SourceInfo
    camera : Camera or None
    objects : ObjectTable
    stats : PixelStats
    pairs : BlockPairs
    verification : Verification
    cutoff : float
        Neighbour distance cutoff (scene units).
    block_pixels : (num_blocks,) int64
    """

    time: float
    render: str
    grid: BlockGrid
    encoding: str | None
    source: SourceInfo
    camera: Camera | None
    objects: ObjectTable
    stats: PixelStats
    pairs: BlockPairs
    verification: Verification
    cutoff: float
    block_pixels: np.ndarray
    shares: list = field(default_factory=list)

    def to_dict(self) -> dict:
        """The JSON document (plain Python types; null where a value does not exist)."""
        grid = self.grid
        rays = block_centre_rays(grid, self.camera) if self.camera is not None else None
        tf = None
        if self.objects.world_from_object is not None:
            finite = np.all(np.isfinite(self.objects.world_from_object.reshape(self.objects.size, -1)), axis=1)
            safe = np.where(finite[:, None, None], self.objects.world_from_object, np.eye(4))
            tf = (decompose_transforms(safe), finite)
        doc = {
            "schema": SCHEMA_VERSION,
            "frame": _frame_number(self.time),
            "time_code": float(self.time),
            "render": self.render,
            "resolution": [int(grid.width), int(grid.height)],
            "encoding": self.encoding,
            "bits": int(grid.bits),
            "layout": grid.layout,
            "cols": int(grid.cols),
            "rows": int(grid.rows),
            "block_size": [grid.width / grid.cols, grid.height / grid.rows],
            "neighbour_cutoff": float(self.cutoff),
            "source": self.source.to_dict(),
            "camera": _camera_dict(self.camera) if self.camera is not None else None,
            "objects": self._objects(tf),
            "blocks": self._blocks(rays),
            "block_objects": self._pairs(rays, tf),
            "verification": self.verification.to_dict(),
        }
        return doc

    # -------------------------------------------------------------- pieces
    def _objects(self, tf) -> list[dict]:
        objs, st = self.objects, self.stats
        k = objs.size
        bits = objs.bits
        pairs = self.pairs
        # per-object block counts from the pair table
        claimed_n = np.bincount(pairs.obj[pairs.claimed], minlength=k) if pairs.claimed is not None else None
        visible_n = np.bincount(pairs.obj[pairs.visible], minlength=k)
        occl_n = np.bincount(pairs.obj[pairs.ghost == GHOST_OCCLUDED], minlength=k)
        amb_n = np.bincount(pairs.obj[pairs.ghost == GHOST_AMBIGUITY], minlength=k)
        missed = (pairs.pixels > 0) & ~pairs.claimed if pairs.claimed is not None else None
        missed_n = np.bincount(pairs.obj[missed], minlength=k) if missed is not None else None
        neighbours = None
        if tf is not None:
            neighbours = neighbour_lists(tf[0].translate, objs.present & tf[1], self.cutoff)
        share_of: dict[int, list[int]] = {}
        for group in self.shares:  # groups of objects with one code (few)
            for member in group:
                share_of[member] = [g for g in group if g != member]
        occlusion = None
        if st.unoccluded is not None:
            occlusion = np.where(st.unoccluded > 0, 1.0 - st.visible / np.maximum(st.unoccluded, 1), np.nan)
        out = []
        for i in range(k):  # loop over objects
            rec: dict = {
                "index": i,
                "path": objs.paths[i],
                "anchor": objs.anchors[i],
                "labels": list(objs.labels[i]) if i < len(objs.labels) else [],
                "present": bool(objs.present[i]),
                "visible_pixels": int(st.visible[i]),
                "bbox_tight": [int(v) for v in st.tight[i]] if st.has_tight[i] else None,
                "bbox_loose": _float_list(st.loose[i]) if st.loose is not None and st.has_loose[i] else None,
                "unoccluded_pixels": int(st.unoccluded[i]) if st.unoccluded is not None else None,
                "occlusion": _finite_or_none(occlusion[i]) if occlusion is not None else None,
                "blocks": {
                    "claimed": int(claimed_n[i]) if claimed_n is not None else None,
                    "visible": int(visible_n[i]),
                    "missed": int(missed_n[i]) if missed_n is not None else None,
                    "ghost_occluded": int(occl_n[i]),
                    "ghost_ambiguity": int(amb_n[i]),
                },
                "shares_code_with": [objs.paths[j] for j in share_of.get(i, [])],
            }
            if objs.codes is not None:
                code = [int(c) for c in objs.codes[i]]
                digits = max(1, bits // 4)
                rec["mask"] = {
                    "r": code[0], "g": code[1], "b": code[2],
                    "r_hex": f"{code[0]:0{digits}x}", "g_hex": f"{code[1]:0{digits}x}", "b_hex": f"{code[2]:0{digits}x}",
                }  # fmt: skip
            else:
                rec["mask"] = None
            rec["cryptomatte_id"] = f"{int(objs.crypto_ids[i]):08x}" if objs.crypto_ids is not None else None
            bounds = objs.bounds[i] if objs.bounds is not None else None
            has_bounds = bounds is not None and bool(np.all(np.isfinite(bounds)))
            rec["world_bounds"] = [_float_list(bounds[0]), _float_list(bounds[1])] if has_bounds else None
            if tf is not None and tf[1][i]:
                t: Transforms = tf[0]
                rec["translate"] = _float_list(t.translate[i])
                rec["rotate_xyz"] = _float_list(t.rotate_xyz[i])
                rec["orientation"] = _float_list(t.orientation[i])
                rec["scale"] = _float_list(t.scale[i])
                rec["world_from_object"] = _matrix(objs.world_from_object[i])
                idx, dist = neighbours[i]
                rec["neighbours"] = [
                    {"index": int(j), "path": objs.paths[j], "distance": float(d)}
                    for j, d in zip(idx.tolist(), dist.tolist(), strict=True)
                ]
            else:
                rec["translate"] = rec["rotate_xyz"] = rec["orientation"] = rec["scale"] = None
                rec["world_from_object"] = None
                rec["neighbours"] = None
            out.append(rec)
        return out

    def _blocks(self, rays) -> dict:
        grid = self.grid
        nb = grid.num_blocks
        ids = np.arange(nb, dtype=np.int64)
        r, g, b = grid.bit_indices(grid.block_rows, grid.block_cols)
        first = np.searchsorted(self.pairs.block, np.arange(nb + 1))
        return {
            "count": int(nb),
            "i": grid.block_rows.tolist(),
            "j": grid.block_cols.tolist(),
            "bounds": grid.block_pixel_bounds(ids).tolist(),
            "bits": np.stack([r, g, b], axis=1).tolist(),
            "pixel_count": self.block_pixels.tolist(),
            "centre_near_plane": _float_rows(rays[0]) if rays is not None else None,
            "centre_direction": _float_rows(rays[1]) if rays is not None else None,
            "pairs_start": first.tolist(),
        }

    def _pairs(self, rays, tf) -> dict:
        p = self.pairs
        m = p.block.size
        d = ray_d = None
        if rays is not None and tf is not None:
            pos = tf[0].translate[p.obj]
            d, ray_d = point_ray_distances(pos, rays[0][p.block], rays[1][p.block])
            bad = ~tf[1][p.obj]
            d = np.where(bad, np.nan, d)
            ray_d = np.where(bad, np.nan, ray_d)
        ghost = np.array(GHOST_NAMES, dtype=object)[p.ghost]
        return {
            "count": int(m),
            "block": p.block.tolist(),
            "object": p.obj.tolist(),
            "d": _nullable(d) if d is not None else None,
            "ray_distance": _nullable(ray_d) if ray_d is not None else None,
            "nearest_depth": _nullable(p.nearest_depth),
            "pixels": p.pixels.tolist(),
            "coverage": p.coverage.astype(np.float64).tolist(),
            "visible": p.visible.tolist(),
            "claimed": p.claimed.tolist() if p.claimed is not None else None,
            "ghost": ghost.tolist(),
        }


def _frame_number(t: float) -> float | int:
    return int(t) if float(t).is_integer() else float(t)


def _finite_or_none(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _float_list(a) -> list:
    return [_finite_or_none(v) for v in np.asarray(a, dtype=np.float64).tolist()]


def _float_rows(a: np.ndarray) -> list:
    a = np.asarray(a, dtype=np.float64)
    if np.all(np.isfinite(a)):
        return (a + 0.0).tolist()
    return _nullable(a)


def _nullable(a: np.ndarray) -> list:
    """A float array as (nested) lists with None where not finite (vectorised)."""
    a = np.asarray(a, dtype=np.float64) + 0.0
    obj = a.astype(object)
    obj[~np.isfinite(a)] = None
    return obj.tolist()


def _matrix(m: np.ndarray) -> list:
    return [_float_list(row) for row in np.asarray(m, dtype=np.float64)]


def _camera_dict(cam: Camera) -> dict:
    return {
        "path": cam.path,
        "projection": cam.projection,
        "world_from_camera": _matrix(cam.world_from_cam),
        "projection_matrix": _matrix(cam.clip_from_cam),
        "focal_length": float(cam.focal_length),
        "horizontal_aperture": float(cam.horizontal_aperture),
        "vertical_aperture": float(cam.vertical_aperture),
        "horizontal_aperture_offset": float(cam.horizontal_offset),
        "vertical_aperture_offset": float(cam.vertical_offset),
        "clipping_range": [float(cam.near), float(cam.far)],
        "position": _float_list(cam.position),
    }


# ---------------------------------------------------------------------- output
def dumps(doc: dict) -> str:
    """Deterministic JSON text of a document (sorted keys, no NaN, trailing newline).

    Raises
    ------
    DecodeError
        The document holds a NaN or infinity (a bug: every such value must be null).
    """
    try:
        return json.dumps(doc, sort_keys=True, allow_nan=False, separators=(",", ":"), ensure_ascii=False) + "\n"
    except ValueError as exc:
        raise DecodeError(f"semantics JSON holds a non-finite number ({exc})") from exc


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and ``os.replace``.

    Raises
    ------
    DecodeError
        The directory cannot be created or the file cannot be written (no
        partial or temporary file is left behind).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise DecodeError(f"cannot write {path}: {exc.strerror or exc}") from exc
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise DecodeError(f"cannot write {path}: {exc.strerror or exc}") from exc
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
