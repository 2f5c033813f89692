"""COCO run-length encoding of every object of an id image at once, in numpy.

COCO stores an instance mask as the run lengths of its pixels in column-major
order (down the first column, then the next), starting with a run of zeros
(possibly empty), compressed into a string by pycocotools' ``rleToString``:
from the third count on each count is stored as its difference to the count
two before, then every value is written in 5-bit groups, low group first,
``0x20`` marking "more groups follow", each group offset by 48 into printable
ASCII. :func:`encode_labels` builds these strings for many objects of one
label image in one pass: the column-major runs of the whole image are found
once, sorted by object, turned into counts with array arithmetic and packed
with a vectorised form of ``rleToString`` — no Python loop over pixels, runs
or counts (only a final slice per object). The test suite checks the strings
byte for byte against ``pycocotools.mask.encode``, so pycocotools is not needed
to write them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["RleBatch", "counts_to_string", "encode_labels", "encode_mask"]

#: 5-bit groups per count: 8 hold any signed 40-bit value (images are at most 2**28 pixels)
_GROUPS = 8


@dataclass(frozen=True)
class RleBatch:
    """The COCO encodings of several objects of one label image.

    Attributes
    ----------
    height, width : int
        Image size (COCO's ``size`` is ``[height, width]``).
    counts : tuple of str, length m
        Compressed COCO RLE strings (``segmentation["counts"]``), one per value asked for.
    areas : (m,) int64
        Pixels of each value.
    bboxes : (m, 4) int64
        Tight ``[x, y, w, h]`` boxes of each value's pixels; zeros for an absent value.
    """

    height: int
    width: int
    counts: tuple[str, ...]
    areas: np.ndarray
    bboxes: np.ndarray

    def segmentation(self, i: int) -> dict:
        """COCO ``segmentation`` of entry ``i``: ``{"size": [h, w], "counts": str}``."""
        return {"size": [self.height, self.width], "counts": self.counts[i]}


def counts_to_string(counts: np.ndarray, starts: np.ndarray | None = None) -> tuple[bytes, np.ndarray]:
    """pycocotools' ``rleToString`` over many count sequences at once.

    Parameters
    ----------
    counts : (c,) int64
        The run lengths of every sequence, concatenated.
    starts : (m,) int64 or None
        Index in ``counts`` where each sequence starts (None: one sequence).

    Returns
    -------
    text : bytes
        The strings of every sequence, concatenated.
    ends : (m,) int64
        End offset of each sequence's string in ``text``.
    """
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.zeros(1, np.int64) if starts is None else np.asarray(starts, dtype=np.int64)
    total = counts.size
    owner = np.repeat(np.arange(starts.size), np.diff(np.append(starts, total)))
    local = np.arange(total) - starts[owner]
    x = counts.copy()
    later = np.flatnonzero(local > 2)
    x[later] -= counts[later - 2]
    shifted = x[:, None] >> (5 * np.arange(_GROUPS + 1, dtype=np.int64))[None, :]  # arithmetic shifts
    groups = shifted[:, :_GROUPS] & 0x1F
    rest = shifted[:, 1:]
    more = np.where(groups & 0x10, rest != -1, rest != 0)
    used = np.argmin(more, axis=1) + 1  # groups up to and including the first without "more"
    emit = np.arange(_GROUPS)[None, :] < used[:, None]
    chars = (groups | np.where(more, 0x20, 0)) + 48
    text = chars[emit].astype(np.uint8).tobytes()
    per_sequence = np.bincount(owner, weights=used, minlength=starts.size).astype(np.int64)
    return text, np.cumsum(per_sequence)


def encode_labels(labels: np.ndarray, values) -> RleBatch:
    """COCO RLE, area and tight box of the pixels of each value in a label image.

    Parameters
    ----------
    labels : (h, w) integer ndarray
        A label per pixel (e.g. the ``id.object`` AOV).
    values : (m,) sequence of int
        The labels to encode, distinct; a value without pixels gets the empty
        mask (area 0, box zeros).

    Returns
    -------
    RleBatch
        Entry ``i`` describes ``labels == values[i]``.
    """
    labels = np.asarray(labels)
    if labels.ndim != 2 or labels.dtype.kind not in "iub":
        raise ValueError(f"labels must be a 2-D integer array, got {labels.dtype} {labels.shape}")
    h, w = labels.shape
    n = h * w
    values = np.asarray(values, dtype=np.int64).reshape(-1)
    m = values.size
    if np.unique(values).size != m:
        raise ValueError("values must be distinct")
    flat = np.ascontiguousarray(labels.T).reshape(-1)  # column-major order
    if n:
        change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
        run_start = np.concatenate([[0], change])
        run_end = np.concatenate([change, [n]])
    else:
        run_start = run_end = np.zeros(0, np.int64)
    # runs of the wanted values, grouped by value (slot), in image order within a slot
    order = np.argsort(values, kind="stable")
    sorted_values = values[order]
    run_value = flat[run_start].astype(np.int64)
    pos = np.minimum(np.searchsorted(sorted_values, run_value), max(m - 1, 0))
    hit = sorted_values[pos] == run_value if m else np.zeros(run_start.size, bool)
    slot = order[pos[hit]]
    by_slot = np.argsort(slot, kind="stable")
    slot, start, end = slot[by_slot], run_start[hit][by_slot], run_end[hit][by_slot]
    runs = np.bincount(slot, minlength=m).astype(np.int64)
    first = np.concatenate([[0], np.cumsum(runs)[:-1]]).astype(np.int64)
    run_local = np.arange(slot.size) - first[slot]
    prev_end = np.concatenate([[0], end[:-1]]).astype(np.int64)
    prev_end[run_local == 0] = 0
    last_end = np.zeros(m, np.int64)
    nonempty = runs > 0
    last_end[nonempty] = end[first[nonempty] + runs[nonempty] - 1]
    trailing = n - last_end
    has_trailing = trailing > 0
    # counts: (zeros, ones) per run, then the trailing zeros (an empty mask is [n])
    ncounts = 2 * runs + has_trailing
    cstart = np.concatenate([[0], np.cumsum(ncounts)[:-1]]).astype(np.int64)
    counts = np.zeros(int(ncounts.sum()), np.int64)
    base = cstart[slot] + 2 * run_local
    counts[base] = start - prev_end
    counts[base + 1] = end - start
    counts[(cstart + 2 * runs)[has_trailing]] = trailing[has_trailing]
    if n == 0:
        counts = np.zeros(m, np.int64)  # pycocotools writes one empty count per mask
        cstart = np.arange(m, dtype=np.int64)
    text, ends = counts_to_string(counts, cstart)
    begins = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    strings = tuple(text[a:b].decode("ascii") for a, b in zip(begins.tolist(), ends.tolist(), strict=True))
    areas = np.bincount(slot, weights=end - start, minlength=m).astype(np.int64)
    bboxes = np.zeros((m, 4), np.int64)
    if slot.size:
        col0, col1 = start // h, (end - 1) // h
        one_column = col0 == col1
        y0 = np.where(one_column, start % h, 0)
        y1 = np.where(one_column, (end - 1) % h, h - 1)
        at = first[nonempty]
        x_min, x_max = np.minimum.reduceat(col0, at), np.maximum.reduceat(col1, at)
        y_min, y_max = np.minimum.reduceat(y0, at), np.maximum.reduceat(y1, at)
        bboxes[nonempty] = np.stack([x_min, y_min, x_max - x_min + 1, y_max - y_min + 1], axis=1)
    return RleBatch(h, w, strings, areas, bboxes)


def encode_mask(mask: np.ndarray) -> dict:
    """COCO ``segmentation`` of one (h, w) boolean mask."""
    batch = encode_labels(np.asarray(mask, dtype=bool).astype(np.uint8), [1])
    return batch.segmentation(0)
