"""(block, object) pair reductions: the keys ``block * k + obj`` and what is grouped by them.

Owns grouping per-pixel samples into (block, object) pairs (counts, weight sums,
minima; dense bincounts when the table is small, sorting otherwise), the claimed
pairs of the encoding's codes, the exact ``:blocks`` pairs, and membership of keys
in a sorted key array.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model.encoding import BlockLists

#: Largest (objects x blocks) table built densely by the pair reductions.
DENSE_PAIRS = 1 << 25


def pair_reduce(block: np.ndarray, obj: np.ndarray, k: int, nb: int, weights=None, mins=None):
    """Group (block, object) samples: counts, weight sums and minima per distinct pair.

    Parameters
    ----------
    block, obj : (n,) int64
    k, nb : int
        Objects and blocks.
    weights : (n,) float, optional
    mins : (n,) float, optional

    Returns
    -------
    keys : (m,) int64
        ``block * k + obj``, sorted.
    counts : (m,) int64
    sums : (m,) float64 or None
    minima : (m,) float64 or None
    """
    if block.size == 0:
        z = np.zeros(0)
        return np.zeros(0, np.int64), np.zeros(0, np.int64), (z if weights is not None else None), \
            (z.copy() if mins is not None else None)
    present = np.bincount(obj, minlength=k) > 0
    objs = np.flatnonzero(present)
    kv = objs.size
    if kv * nb <= DENSE_PAIRS:
        compact = np.zeros(k, dtype=np.int64)
        compact[objs] = np.arange(kv)
        ckey = block * kv + compact[obj]
        counts = np.bincount(ckey, minlength=kv * nb)
        nz = np.flatnonzero(counts)
        keys = (nz // kv) * k + objs[nz % kv]
        sums = np.bincount(ckey, weights=weights, minlength=kv * nb)[nz] if weights is not None else None
        minima = None
        if mins is not None:
            buf = np.full(kv * nb, np.inf)
            np.minimum.at(buf, ckey, mins)
            minima = buf[nz]
        return keys, counts[nz], sums, minima
    keys, inv = np.unique(block * k + obj, return_inverse=True)
    counts = np.bincount(inv, minlength=keys.size)
    sums = np.bincount(inv, weights=weights, minlength=keys.size) if weights is not None else None
    minima = None
    if mins is not None:
        minima = np.full(keys.size, np.inf)
        np.minimum.at(minima, inv, mins)
    return keys, counts, sums, minima


def member(sorted_keys: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(found (n,) bool, position (n,) int64) of ``query`` in ``sorted_keys``."""
    if sorted_keys.size == 0:
        return np.zeros(query.size, dtype=bool), np.zeros(query.size, dtype=np.int64)
    pos = np.minimum(np.searchsorted(sorted_keys, query), sorted_keys.size - 1)
    return sorted_keys[pos] == query, pos


def claimed_keys(grid: BlockGrid, codes: np.ndarray) -> np.ndarray:
    """Sorted ``block * k + obj`` of every block each code claims.

    Parameters
    ----------
    grid : BlockGrid
    codes : (k, 3) uint64

    Returns
    -------
    keys : (m,) int64
    """
    k = codes.shape[0]
    chunk = max(1, (1 << 24) // grid.num_blocks)
    parts = [np.zeros(0, np.int64)]
    for start in range(0, k, chunk):  # chunks of objects
        o, b = np.nonzero(grid.decode(codes[start : start + chunk]))
        parts.append(b.astype(np.int64) * k + (o + start))
    return np.sort(np.concatenate(parts))


def exact_keys(blocks: list[np.ndarray], k: int) -> np.ndarray:
    """Sorted unique ``block * k + obj`` of the encoding's exact ``:blocks`` lists.

    Parameters
    ----------
    blocks : list of k (m_i,) uint32
        Block indices per object.
    k : int

    Returns
    -------
    keys : (m,) int64
    """
    lists = BlockLists.from_lists(blocks)  # the encoding's own flat lists, or per-object arrays
    if lists.data.size == 0:
        return np.zeros(0, np.int64)
    return np.unique(lists.data.astype(np.int64) * k + lists.owners())

