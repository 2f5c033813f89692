"""Image-space statistics of a frame's objects: pixel boxes and the scanline rasteriser.

Owns the tight boxes of each object's visible pixels, the projected (loose)
bounds boxes, and :func:`unoccluded_pixels`, which rasterises every object's own
near/far-clipped triangles at pixel centres (one span of pixel centres per
triangle and row, merged per object and row, united with the object's visible
runs) to count what it would cover alone (instanced copies small on screen are
counted by :mod:`.instanced` instead, by casting their pixel centres at each copy
alone, and never flattened). Spans are computed in batches of
:data:`PAIR_BUDGET` (triangle, row) pairs so memory stays bounded, and a
:class:`SpanCache` keeps the merged spans of objects whose projected triangles
do not change from frame to frame.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.frameblock.coverage import clip_to_frustum_depth, object_screen_rects
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene, flatten_instances, restrict_frame
from semantics_cli.pipeline.semantics.instanced import instanced_unoccluded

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


class SpanCache:
    """What :func:`unoccluded_pixels` keeps between frames: each object's merged pixel-centre spans.

    An object's spans are a function of its projected, clipped triangles alone,
    so they are reused while those stay bit-identical (static geometry under a
    still camera) and recomputed for every object whose triangles changed in
    any bit. One cache serves one sequence (one image size, one object table).
    """

    def __init__(self) -> None:
        self.shape: tuple[int, int, int] | None = None  # (width, height, k)
        self.bits = np.zeros((0, 6), dtype=np.int64)  # projected triangles (bit patterns), sorted by object
        self.tobj = np.zeros(0, dtype=np.int64)
        self.counts = np.zeros(0, dtype=np.int64)  # triangles per object
        self.start = np.zeros(0, dtype=np.int64)  # merged span keys (see _span_keys), sorted
        self.end = np.zeros(0, dtype=np.int64)


def unoccluded_pixels(
    frame: FrameScene,
    camera: Camera,
    table_of_frame: np.ndarray,
    k: int,
    object_of_pixel: np.ndarray,
    runs: tuple | None = None,
    cache: SpanCache | None = None,
) -> np.ndarray:
    """Pixel centres each object would cover if it were alone, united with its visible pixels.

    Every triangle is clipped to the near/far range and projected; for each pixel
    row it spans, the run of pixel centres inside it (edges included) is found
    analytically. An object's runs of one row are merged into disjoint spans,
    its visible pixels' runs join them, and the union's length is the count.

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
    runs : (start, length, obj), optional
        :func:`pixel_runs` of ``object_of_pixel`` when already known.
    cache : SpanCache, optional
        Spans of the previous frames: objects whose projected triangles are
        bit-identical reuse theirs (the same counts as without it).

    Returns
    -------
    counts : (k,) int64
    """
    w, h = camera.width, camera.height
    obj_px = np.asarray(object_of_pixel).reshape(-1)
    inst = None
    if frame.instances:  # instanced copies small on screen: their pixel centres cast at each copy alone
        inst = instanced_unoccluded(frame, camera, table_of_frame, k, obj_px)
        if inst.handled.any():
            frame = restrict_frame(frame, ~inst.handled)
    frame = flatten_instances(frame)  # the other copies' own triangles (the counts of an object rendered alone)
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
    pix, tobj = pix[finite], tobj[finite].astype(np.int64, copy=False)
    order = np.argsort(tobj, kind="stable")  # triangles grouped by object, in frame order within one
    pix, tobj = np.ascontiguousarray(pix[order], dtype=np.float64), tobj[order]
    counts_t = np.bincount(tobj, minlength=k)[:k] if tobj.size else np.zeros(k, dtype=np.int64)
    bits = pix.reshape(-1, 6).view(np.int64)

    # objects whose projected triangles are bit-identical to the cached ones keep their spans
    same = np.zeros(k, dtype=bool)
    if cache is not None and cache.shape == (w, h, k):
        same = (counts_t == cache.counts) & (counts_t > 0)
        at = np.flatnonzero(same[tobj])
        if at.size:
            mine = np.cumsum(counts_t) - counts_t
            theirs = np.cumsum(cache.counts) - cache.counts
            o = tobj[at]
            differs = np.any(bits[at] != cache.bits[at - mine[o] + theirs[o]], axis=1)
            same &= np.bincount(o[differs], minlength=k)[:k] == 0
    fresh = np.flatnonzero(~same[tobj])
    s_new, e_new = _merge(*_span_keys(pix[fresh], w, h, tobj[fresh]))
    if cache is not None and cache.shape == (w, h, k) and cache.start.size:
        kept = same[cache.start // ((w + 2) * h)]
        s_all = np.concatenate([cache.start[kept], s_new])
        e_all = np.concatenate([cache.end[kept], e_new])
        order = np.argsort(s_all, kind="stable")
        s_all, e_all = s_all[order], e_all[order]
    else:
        s_all, e_all = s_new, e_new
    if cache is not None:
        cache.shape, cache.bits, cache.tobj, cache.counts = (w, h, k), bits, tobj, counts_t
        cache.start, cache.end = s_all, e_all

    # the object's visible pixels, one more span per run of them
    r_start, r_len, r_obj = runs if runs is not None else pixel_runs(obj_px, w)
    r_y, r_x = np.divmod(r_start, w)
    base = (r_obj.astype(np.int64) * h + r_y) * (w + 2) + 1
    starts = np.concatenate([s_all, base + r_x])
    ends = np.concatenate([e_all, base + r_x + r_len - 1])
    counts = _union_lengths(starts, ends, w, h, k)
    if inst is not None:
        counts[inst.table_handled] = inst.counts[inst.table_handled]
    return counts


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _span_keys(pix: np.ndarray, width: int, height: int, tobj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (triangle, row) run of pixel centres inside the triangle, as span keys.

    A span key is ``(object * height + row) * (width + 2) + x + 1``: sorting keys
    sorts by object, then row, then column, and keys of one (object, row) never
    reach the next one's. Returns the keys of each run's first and last pixel
    (inclusive), unsorted.
    """
    w, h = width, height
    lo, hi = pix.min(axis=1), pix.max(axis=1)
    x0 = np.clip(np.ceil(lo[:, 0] - 0.5), 0, w).astype(np.int64)
    x1 = np.clip(np.floor(hi[:, 0] - 0.5), -1, w - 1).astype(np.int64)
    y0 = np.clip(np.ceil(lo[:, 1] - 0.5), 0, h).astype(np.int64)
    y1 = np.clip(np.floor(hi[:, 1] - 0.5), -1, h - 1).astype(np.int64)
    area2 = _cross2(pix[:, 1] - pix[:, 0], pix[:, 2] - pix[:, 0])
    ok = np.flatnonzero((x1 >= x0) & (y1 >= y0) & (np.abs(area2) > 0))
    n = y1[ok] - y0[ok] + 1
    cum = np.cumsum(n)
    starts: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    start = 0
    while start < ok.size:  # batches of (triangle, row) pairs
        prev = cum[start - 1] if start else 0
        stop = max(int(np.searchsorted(cum, prev + PAIR_BUDGET, side="right")), start + 1)
        sel = ok[start:stop]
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
        base = (tobj[pair_tri[run]] * h + row[run]) * (w + 2) + 1
        starts.append(base + xs[run])
        ends.append(base + xe[run])
        start = stop
    if not starts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(starts), np.concatenate(ends)


def _merge(starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Span keys -> the disjoint spans of their union (sorted; touching spans joined)."""
    if starts.size == 0:
        return starts, ends
    order = np.argsort(starts, kind="stable")
    s, e = starts[order], ends[order]
    reach = np.maximum.accumulate(e)
    new = np.ones(s.size, dtype=bool)
    new[1:] = s[1:] > reach[:-1] + 1
    first = np.flatnonzero(new)
    return s[first], np.maximum.reduceat(e, first)


def _union_lengths(starts: np.ndarray, ends: np.ndarray, width: int, height: int, k: int) -> np.ndarray:
    """Per object, the pixel count of the union of its spans (keys of :func:`_span_keys`)."""
    counts = np.zeros(k, dtype=np.int64)
    if starts.size == 0:
        return counts
    order = np.argsort(starts, kind="stable")
    s, e = starts[order], ends[order]
    reach = np.maximum.accumulate(e)
    before = np.empty_like(reach)
    before[0] = -1
    before[1:] = reach[:-1]
    # the pixels of a span past everything before it (earlier (object, row) groups lie below its key)
    gain = np.maximum(e - np.maximum(s - 1, before), 0)
    np.add.at(counts, s // ((width + 2) * height), gain)
    return counts
