"""Image-space statistics of a frame's objects: pixel boxes and the scanline rasteriser.

Owns the tight boxes of each object's visible pixels, the projected (loose)
bounds boxes, and :func:`unoccluded_pixels`, which rasterises every object's own
near/far-clipped triangles at pixel centres (run-length differences per row,
cumulative sums per object buffer) to count what it would cover alone. Work is
chunked by :data:`RASTER_BUDGET` buffer cells and :data:`PAIR_BUDGET`
(triangle, row) pairs so memory stays bounded.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.frameblock.coverage import clip_to_frustum_depth, object_screen_rects
from semantics_cli.model.scene import Camera, FrameScene

#: Cells of the per-object raster buffers processed at once by :func:`unoccluded_pixels`.
RASTER_BUDGET = 1 << 24
#: (triangle, pixel) pairs tested at once by :func:`unoccluded_pixels`.
PAIR_BUDGET = 1 << 22


def value_runs(columns: list[np.ndarray], width: int) -> tuple[np.ndarray, np.ndarray]:
    """Runs along the rows over which every one of ``columns`` (flat, row-major) stays the same.

    A mask image is flat over whole spans of a row (about 7 thousand runs in the
    two million pixels of a 1080p frame of the bundled scene), so the per-pixel
    checks run once per run, weighted by its length.

    Returns
    -------
    start, length : (r,) int64
        First flat pixel index and pixel count of each run (runs never cross a row end).
    """
    n = columns[0].size
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    change = np.zeros(n, dtype=bool)
    for col in columns:  # the channels (a few)
        change[1:] |= col[1:] != col[:-1]
    change[::width] = True
    start = np.flatnonzero(change)
    return start, np.diff(np.append(start, n))


def pixel_runs(object_of_pixel: np.ndarray, width: int, cuts: np.ndarray | None = None):
    """Runs of one object along the rows of a row-major object image: (start, length, object), objects >= 0.

    An id image is flat over whole spans of a row, so reductions over its pixels
    can run over its runs (tens of thousands at 1920x1080) instead of its two
    million pixels. Runs never cross a row end, nor a position where ``cuts``
    (the same shape) changes value (e.g. the block index of each pixel).

    Returns
    -------
    start, length : (r,) int64
        First flat pixel index and pixel count of each run.
    obj : (r,) int64
        The run's object.
    """
    obj = np.asarray(object_of_pixel).reshape(-1)
    start, length = value_runs([obj] if cuts is None else [obj, np.asarray(cuts).reshape(-1)], width)
    run_obj = obj[start].astype(np.int64, copy=False)
    keep = run_obj >= 0
    return start[keep], length[keep], run_obj[keep]


def pixel_bboxes(object_of_pixel: np.ndarray, k: int, width: int, height: int,
                 runs: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tight pixel boxes of each object's pixels, from the image's runs (:func:`pixel_runs`).

    Parameters
    ----------
    object_of_pixel : (height * width,) int
        Row-major object index per pixel, negative for none.
    k : int
        Number of objects.
    width, height : int
    runs : (start, length, obj), optional
        :func:`pixel_runs` of ``object_of_pixel`` when already known.

    Returns
    -------
    boxes : (k, 4) int64
        ``x0, y0, x1, y1`` with exclusive upper bounds (0 where ``has`` is False).
    has : (k,) bool
        The object owns at least one pixel.
    """
    start, length, obj = runs if runs is not None else pixel_runs(object_of_pixel, width)
    boxes = np.zeros((k, 4), dtype=np.int64)
    has = np.bincount(obj, minlength=k)[:k] > 0 if obj.size else np.zeros(k, dtype=bool)
    if not obj.size:
        return boxes, has
    vis = np.flatnonzero(has)
    big = np.iinfo(np.int64).max
    ys, xs = np.divmod(start, width)
    lo = np.full((k, 2), big, dtype=np.int64)
    hi = np.full((k, 2), -1, dtype=np.int64)
    np.minimum.at(lo, obj, np.stack([xs, ys], axis=1))
    np.maximum.at(hi, obj, np.stack([xs + length, ys + 1], axis=1))
    boxes[vis, 0] = lo[vis, 0]
    boxes[vis, 1] = lo[vis, 1]
    boxes[vis, 2] = hi[vis, 0]
    boxes[vis, 3] = hi[vis, 1]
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
    runs: tuple | None = None,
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
    runs : (start, length, obj), optional
        :func:`pixel_runs` of ``object_of_pixel`` when already known.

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
    r_start, r_len, r_obj = runs if runs is not None else pixel_runs(obj_px, w)
    r_y, r_x = np.divmod(r_start, w)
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
        # the object's visible pixels, one more span per run of them (the union, after the cumsum)
        mine = chunk_of[r_obj] == chunk
        o = r_obj[mine]
        first = offset[o] + (r_y[mine] - by0[o]) * stride[o] + (r_x[mine] - bx0[o])
        ones = np.ones(o.size, dtype=np.int32)
        np.add.at(diff, first, ones)
        np.subtract.at(diff, first + r_len[mine], ones)
        covered = np.cumsum(diff, dtype=np.int32) > 0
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


