"""Which frameblocks each object covers: the ``bbox``, ``edges`` and ``exact`` methods.

All three work on a :class:`~semantics_cli.model.scene.FrameScene` seen through a
:class:`~semantics_cli.model.camera.Camera` and return a ``(objects, blocks)`` boolean
matrix. Everything is vectorised over triangles, edges and blocks.

``bbox``
    Blocks overlapped by the screen rectangle of each object's projected world
    bounds. The bounds box is clipped against the near and far planes in camera
    space first, so corners behind the camera never fold onto the screen.
``edges``
    The paper's method (Appendix B): candidate blocks from ``bbox``, then the
    Cohen-Sutherland trivial-reject test of every triangle edge against each
    candidate block. The trivial reject fails exactly when the edge's screen
    bounding box overlaps the block, so an edge *claims* every block its bounding
    box touches. A block lying wholly inside a large triangle is missed, and a
    long diagonal edge claims blocks it never crosses: it both under- and
    over-covers (measured in ``scenesem bench``). Like Maya's edge iterator it
    uses the *authored polygon* edges (``FrameScene.edges``): with the edges of a
    triangulation it can never miss a block (every point of a triangle lies in
    the bounding box of one of its edges), only over-cover.
``exact``
    True 2D overlap (separating-axis test) of every triangle, clipped against the
    near and far planes, with every block rectangle. Never misses a block any
    ray through the block could see the triangle in; may include blocks where
    the triangle is hidden behind another object (that is ``visible``'s job,
    which ray-casts, in ``semantics_cli.frameblock.visible``). BasisCurves add the
    blocks their native curves show at pixel centres (``curve_coverage``).

Instanced copies (``FrameScene.instances``) are covered without their triangle soup
(:mod:`semantics_cli.frameblock.instance_coverage`).
"""

from __future__ import annotations

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene

METHODS = ("bbox", "edges", "exact", "visible")

#: Largest number of (triangle, block) pairs tested at once by ``exact``.
PAIR_BUDGET = 1 << 22

# The 12 triangles of a box whose corners are indexed by bits (x, y, z).
_BOX_TRIANGLES = np.array(
    [
        [0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6],
        [0, 1, 5], [0, 5, 4], [2, 6, 7], [2, 7, 3],
        [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5],
    ],
    dtype=np.int64,
)  # fmt: skip


# ------------------------------------------------------------------- clipping
def clip_triangles(tris: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip a triangle soup against the half space ``dist >= 0``.

    Parameters
    ----------
    tris : (t, 3, 3) float64
        Triangle vertices.
    dist : (t, 3) float64
        Signed distance of every vertex to the plane (kept where >= 0).

    Returns
    -------
    clipped : (m, 3, 3) float64
        The kept parts, as triangles with the input winding.
    source : (m,) int64
        Index of the input triangle each output triangle comes from.
    """
    inside = dist >= 0.0
    count = inside.sum(axis=1)
    idx = np.arange(tris.shape[0], dtype=np.int64)
    out_tris = [tris[count == 3]]
    out_src = [idx[count == 3]]

    # roll each triangle so the odd vertex (the lone inside one for count 1, the
    # lone outside one for count 2) comes first; rolling keeps the winding
    for n_in in (1, 2):
        sel = np.flatnonzero(count == n_in)
        if sel.size == 0:
            continue
        odd = inside[sel] if n_in == 1 else ~inside[sel]
        first = np.argmax(odd, axis=1)
        order = (first[:, None] + np.arange(3)[None, :]) % 3
        t = np.take_along_axis(tris[sel], order[:, :, None], axis=1)
        d = np.take_along_axis(dist[sel], order, axis=1)
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        da, db, dc = d[:, 0:1], d[:, 1:2], d[:, 2:3]
        ab = a + (b - a) * (da / (da - db))
        ac = a + (c - a) * (da / (da - dc))
        if n_in == 1:  # a inside: keep (a, ab, ac)
            out_tris.append(np.stack([a, ab, ac], axis=1))
            out_src.append(sel)
        else:  # a outside, b and c inside: quad (ab, b, c, ac)
            out_tris.append(np.stack([ab, b, c], axis=1))
            out_tris.append(np.stack([ab, c, ac], axis=1))
            out_src.extend([sel, sel])
    return np.concatenate(out_tris, axis=0), np.concatenate(out_src)


def clip_to_frustum_depth(tris_cam: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Clip camera-space triangles to ``near <= -z <= far``; returns (tris, source)."""
    src = np.arange(tris_cam.shape[0], dtype=np.int64)
    tris, s1 = clip_triangles(tris_cam, -tris_cam[..., 2] - camera.near)
    src = src[s1]
    tris, s2 = clip_triangles(tris, tris[..., 2] + camera.far)
    return tris, src[s2]


def _camera_triangles(frame: FrameScene, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Camera-space triangle soup of the frame and the object of each triangle."""
    pts = camera.to_camera(frame.vertices)
    return pts[frame.triangles], frame.tri_object.astype(np.int64)


def _project_soup(tris_cam: np.ndarray, camera: Camera) -> np.ndarray:
    """(t, 3, 2) pixel coordinates of depth-clipped camera-space triangles."""
    flat = tris_cam.reshape(-1, 3)
    ndc, _ = camera.ndc_from_cam_points(flat)
    return camera.pixels_from_ndc(ndc).reshape(-1, 3, 2)


def _on_screen(lo: np.ndarray, hi: np.ndarray, camera: Camera) -> np.ndarray:
    """Rows whose pixel rectangle [lo, hi] touches the image."""
    return (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] < camera.width) & (lo[:, 1] < camera.height)


# ------------------------------------------------------------------------ bbox
#: Objects whose bounds boxes are clipped and projected at once by :func:`object_screen_rects` (about 5 kB each: 80 MB a chunk).
RECT_CHUNK = 1 << 14


def object_screen_rects(frame: FrameScene, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Screen rectangle of each object's depth-clipped world bounds.

    Returns
    -------
    rects : (k, 4) float64
        ``x0, y0, x1, y1`` in continuous pixels (unclamped).
    valid : (k,) bool
        The clipped box is non-empty and touches the image.
    """
    k = frame.num_objects
    rects = np.zeros((k, 4))
    valid = np.zeros(k, dtype=bool)
    has = frame.present & np.all(np.isfinite(frame.bounds.reshape(k, -1)), axis=1)
    objs = np.flatnonzero(has)
    if objs.size == 0:
        return rects, valid
    big = np.finfo(np.float64).max
    mins = np.full((k, 2), big)
    maxs = np.full((k, 2), -big)
    seen = np.zeros(k, dtype=bool)
    bits = np.arange(8)
    for start in range(0, objs.size, RECT_CHUNK):  # chunks of objects (12 clipped triangles each)
        part = objs[start:start + RECT_CHUNK]
        lo, hi = frame.bounds[part, 0], frame.bounds[part, 1]
        corners = np.where(((bits[:, None] >> np.arange(3)[None, :]) & 1)[None].astype(bool), hi[:, None], lo[:, None])
        corners_cam = camera.to_camera(corners.reshape(-1, 3)).reshape(-1, 8, 3)
        tris = corners_cam[:, _BOX_TRIANGLES].reshape(-1, 3, 3)
        tri_obj = np.repeat(part, len(_BOX_TRIANGLES))
        clipped, src = clip_to_frustum_depth(tris, camera)
        if clipped.shape[0] == 0:
            continue
        pix = _project_soup(clipped, camera).reshape(-1, 2)
        owner = np.repeat(tri_obj[src], 3)
        np.minimum.at(mins, owner, pix)
        np.maximum.at(maxs, owner, pix)
        seen[owner] = True
    if not seen.any():
        return rects, valid
    rects[seen] = np.concatenate([mins[seen], maxs[seen]], axis=1)
    valid[seen] = _on_screen(mins[seen], maxs[seen], camera)
    return rects, valid


def _rect_block_ranges(grid: BlockGrid, rects: np.ndarray) -> np.ndarray:
    """(n, 4) int64 inclusive block ranges ``j0, i0, j1, i1`` of pixel rectangles."""
    return np.stack(
        [grid.col_of(rects[:, 0]), grid.row_of(rects[:, 1]), grid.col_of(rects[:, 2]), grid.row_of(rects[:, 3])],
        axis=1,
    )


def _mark_ranges(grid: BlockGrid, k: int, owner: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """Union of inclusive block ranges per owner, with a 2D difference array (of the owners present only)."""
    rows, cols = grid.rows, grid.cols
    out = np.zeros((k, rows * cols), dtype=bool)
    if owner.size == 0:
        return out
    present, owner = np.unique(owner, return_inverse=True)
    diff = np.zeros((present.size, rows + 1, cols + 1), dtype=np.int64)
    j0, i0, j1, i1 = ranges.T
    flat = diff.reshape(-1)
    base = owner * (rows + 1) * (cols + 1)
    stride = cols + 1
    np.add.at(flat, base + i0 * stride + j0, 1)
    np.add.at(flat, base + i0 * stride + j1 + 1, -1)
    np.add.at(flat, base + (i1 + 1) * stride + j0, -1)
    np.add.at(flat, base + (i1 + 1) * stride + j1 + 1, 1)
    counts = diff.cumsum(axis=1).cumsum(axis=2)[:, :rows, :cols]
    out[present] = (counts > 0).reshape(present.size, rows * cols)
    return out


def cover_bbox(frame: FrameScene, camera: Camera, grid: BlockGrid) -> np.ndarray:
    """(k, num_blocks) bool coverage by projected world bounds."""
    rects, valid = object_screen_rects(frame, camera)
    objs = np.flatnonzero(valid)
    return _mark_ranges(grid, frame.num_objects, objs, _rect_block_ranges(grid, rects[objs]))


# ----------------------------------------------------------------------- edges
def cover_edges(frame: FrameScene, camera: Camera, grid: BlockGrid) -> np.ndarray:
    """(k, num_blocks) bool coverage by the paper's Cohen-Sutherland edge test."""
    candidates = cover_bbox(frame, camera, grid)
    covered = cover_segments(frame, camera, grid, candidates)
    from semantics_cli.frameblock.instance_coverage import (
        instance_coverage,  # it builds on this module's tests
    )

    for mesh in frame.instances:  # loop over instanced prototypes
        instance_coverage(frame, mesh, camera, grid, covered, "edges", candidates)
    return covered


def _segments(frame: FrameScene, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Camera-space segments (e, 2, 3) of the frame's edges (authored polygon edges, else triangle edges)."""
    pts = camera.to_camera(frame.vertices)
    if frame.edges is not None and frame.edge_object is not None:
        return pts[frame.edges], frame.edge_object.astype(np.int64)
    tris_cam = pts[frame.triangles]  # the three edges of every triangle
    seg = np.stack([tris_cam, np.roll(tris_cam, -1, axis=1)], axis=2).reshape(-1, 2, 3)
    return seg, np.repeat(frame.tri_object.astype(np.int64), 3)


def cover_segments(frame: FrameScene, camera: Camera, grid: BlockGrid, candidates: np.ndarray,
                    segments: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The edge test of the frame's soup edges (or of ``segments``) within ``candidates``."""
    k = frame.num_objects
    seg, seg_obj = segments if segments is not None else _segments(frame, camera)
    if seg.shape[0] == 0:
        return np.zeros_like(candidates)
    # clip the segments to the depth range
    for dist in (lambda p: -p[..., 2] - camera.near, lambda p: p[..., 2] + camera.far):
        d = dist(seg)
        keep = (d[:, 0] >= 0) | (d[:, 1] >= 0)
        seg, seg_obj, d = seg[keep], seg_obj[keep], d[keep]
        t = np.where((d[:, 0] < 0) | (d[:, 1] < 0), d[:, 0] / np.where(d[:, 0] == d[:, 1], 1.0, d[:, 0] - d[:, 1]), 0.0)
        cut = seg[:, 0] + (seg[:, 1] - seg[:, 0]) * t[:, None]
        seg = seg.copy()
        seg[d[:, 0] < 0, 0] = cut[d[:, 0] < 0]
        seg[d[:, 1] < 0, 1] = cut[d[:, 1] < 0]
    if seg.shape[0] == 0:
        return np.zeros_like(candidates)
    ndc, _ = camera.ndc_from_cam_points(seg.reshape(-1, 3))
    pix = camera.pixels_from_ndc(ndc).reshape(-1, 2, 2)
    lo, hi = np.minimum(pix[:, 0], pix[:, 1]), np.maximum(pix[:, 0], pix[:, 1])
    on = _on_screen(lo, hi, camera)
    ranges = _rect_block_ranges(grid, np.concatenate([lo[on], hi[on]], axis=1))
    return _mark_ranges(grid, k, seg_obj[on], ranges) & candidates


# ----------------------------------------------------------------------- exact
# Reductions over a few columns as element-wise ufuncs: numpy's reduce over a short axis of many rows costs
# several times more (the same values: min and max are exact).
def _vertex_min(pix: np.ndarray) -> np.ndarray:
    """(n, 3, 2) triangle vertices -> (n, 2) per-triangle minimum."""
    return np.minimum(np.minimum(pix[:, 0], pix[:, 1]), pix[:, 2])


def _vertex_max(pix: np.ndarray) -> np.ndarray:
    """(n, 3, 2) triangle vertices -> (n, 2) per-triangle maximum."""
    return np.maximum(np.maximum(pix[:, 0], pix[:, 1]), pix[:, 2])


def _column_max(a: np.ndarray) -> np.ndarray:
    """(n, c) -> (n,) row maximum, for a handful of columns c."""
    out = a[:, 0].copy()
    for j in range(1, a.shape[1]):  # loop over the few columns
        np.maximum(out, a[:, j], out=out)
    return out


def _sat_overlap(tri: np.ndarray, rect: np.ndarray) -> np.ndarray:
    """Separating-axis test of 2D triangles against axis-aligned rectangles.

    Parameters
    ----------
    tri : (n, 3, 2) float64
        Triangle vertices (pixels).
    rect : (n, 4) float64
        ``x0, y0, x1, y1``.

    Returns
    -------
    (n,) bool, True where they overlap (touching counts).
    """
    overlap = np.ones(tri.shape[0], dtype=bool)
    scale = _column_max(np.abs(tri).reshape(-1, 6)) + _column_max(np.abs(rect)) + 1.0
    eps = 1e-9 * scale
    for e in range(3):
        a, b, c = tri[:, e], tri[:, (e + 1) % 3], tri[:, (e + 2) % 3]
        nx, ny = b[:, 1] - a[:, 1], a[:, 0] - b[:, 0]  # perpendicular of a->b
        flip = nx * (c[:, 0] - a[:, 0]) + ny * (c[:, 1] - a[:, 1]) > 0
        nx, ny = np.where(flip, -nx, nx), np.where(flip, -ny, ny)  # outward normal
        offset = nx * a[:, 0] + ny * a[:, 1]
        # the rectangle corner with the smallest projection on n
        cx = np.where(nx >= 0, rect[:, 0], rect[:, 2])
        cy = np.where(ny >= 0, rect[:, 1], rect[:, 3])
        overlap &= nx * cx + ny * cy <= offset + eps * (np.abs(nx) + np.abs(ny))
    return overlap


def cover_exact(frame: FrameScene, camera: Camera, grid: BlockGrid) -> np.ndarray:
    """(k, num_blocks) bool coverage by exact triangle/block overlap."""
    k = frame.num_objects
    covered = np.zeros((k, grid.num_blocks), dtype=bool)
    cover_triangles(*_camera_triangles(frame, camera), camera, grid, covered)
    from semantics_cli.frameblock.instance_coverage import (
        instance_coverage,  # it builds on this module's tests
    )

    for mesh in frame.instances:  # loop over instanced prototypes
        instance_coverage(frame, mesh, camera, grid, covered, "exact")
    if frame.curves:  # what the native curves the renderer traces add to their tessellation's triangles
        from semantics_cli.frameblock.curve_coverage import cover_native_curves

        cover_native_curves(frame, camera, grid, covered)
    return covered


def cover_triangles(tris_cam: np.ndarray, tri_obj: np.ndarray, camera: Camera, grid: BlockGrid,
                     covered: np.ndarray) -> np.ndarray:
    """Mark into ``covered`` the blocks camera-space triangles ``tris_cam`` (t, 3, 3) of objects ``tri_obj`` overlap."""
    if tris_cam.shape[0] == 0:
        return covered
    clipped, src = clip_to_frustum_depth(tris_cam, camera)
    if clipped.shape[0] == 0:
        return covered
    pix = _project_soup(clipped, camera)
    obj = tri_obj[src]
    lo, hi = _vertex_min(pix), _vertex_max(pix)
    on = _on_screen(lo, hi, camera) & np.all(np.isfinite(pix), axis=(1, 2))
    pix, obj, lo, hi = pix[on], obj[on], lo[on], hi[on]
    ranges = _rect_block_ranges(grid, np.concatenate([lo, hi], axis=1))
    wj = ranges[:, 2] - ranges[:, 0] + 1
    wi = ranges[:, 3] - ranges[:, 1] + 1
    counts = wj * wi

    # triangles inside a single block need no test
    single = counts == 1
    covered[obj[single], ranges[single, 1] * grid.cols + ranges[single, 0]] = True

    multi = np.flatnonzero(~single)
    if multi.size == 0:
        return covered
    cum = np.cumsum(counts[multi])
    start = 0
    while start < multi.size:
        base = cum[start - 1] if start else 0
        stop = int(np.searchsorted(cum, base + PAIR_BUDGET, side="right"))
        stop = max(stop, start + 1)
        sel = multi[start:stop]
        c = counts[sel]
        pair_tri = np.repeat(sel, c)
        first = np.repeat(np.cumsum(c) - c, c)
        local = np.arange(pair_tri.size, dtype=np.int64) - first
        jj = ranges[pair_tri, 0] + local % wj[pair_tri]
        ii = ranges[pair_tri, 1] + local // wj[pair_tri]
        rect = np.stack(
            [grid.col_edges[jj], grid.row_edges[ii], grid.col_edges[jj + 1], grid.row_edges[ii + 1]], axis=1
        ).astype(np.float64)
        hit = _sat_overlap(pix[pair_tri], rect)
        covered[obj[pair_tri[hit]], ii[hit] * grid.cols + jj[hit]] = True
        start = stop
    return covered


def cover(frame: FrameScene, camera: Camera, grid: BlockGrid, method: str) -> np.ndarray:
    """Dispatch to one of the geometric methods (``visible`` lives in ``visible.py``)."""
    if method == "bbox":
        return cover_bbox(frame, camera, grid)
    if method == "edges":
        return cover_edges(frame, camera, grid)
    if method == "exact":
        return cover_exact(frame, camera, grid)
    raise ValueError(f"unknown geometric coverage method {method!r}")
