"""Sparse stencils: rows of (column, weight) pairs in CSR form, numpy only.

A :class:`Stencils` is the sparse matrix ``S`` of one linear map ``y = S x``
between point sets: one refinement level (child points from parent points), a
limit projection (limit positions or tangents from the last level's points) or
a chain of them. It is built once per topology from (row, column, weight)
triplets and applied per frame to the points, or to any per-point data
(colours, texture coordinates): ``apply`` is one gather, one multiply and one
segmented sum.

scipy is not a dependency of scenesem; these few operations (build from
triplets with duplicates summed, apply, compose) are all the refinement needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Stencils", "sort_keys", "unique_inverse", "unique_rows"]

#: Column indices are stored as int32 (a refined mesh of more than 2**31 points is far beyond any cap).
_COL = np.int32


def sort_keys(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``key`` sorted, and the permutation that sorts it.

    numpy's ``sort`` of int64 is vectorised (several times faster than
    ``argsort`` here), so when the keys leave room the position is packed into
    the low bits and one ``sort`` does both.
    """
    n = key.size
    bits = max(int(n - 1).bit_length(), 1)
    top = int(key.max(initial=0))
    if top < (1 << (62 - bits)):
        packed = np.sort((key << np.int64(bits)) | np.arange(n, dtype=np.int64))
        return packed >> np.int64(bits), packed & np.int64((1 << bits) - 1)
    order = np.argsort(key)
    return key[order], order


def unique_inverse(key: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(key, return_inverse=True, return_counts=True)`` for int64 keys >= 0, on the fast sort."""
    key = np.asarray(key, dtype=np.int64).reshape(-1)
    if key.size == 0:
        return key.copy(), np.zeros(0, np.int64), np.zeros(0, np.int64)
    sk, order = sort_keys(key)
    first = np.ones(sk.size, dtype=bool)
    first[1:] = sk[1:] != sk[:-1]
    inverse = np.zeros(key.size, dtype=np.int64)
    inverse[order] = np.cumsum(first) - 1
    starts = np.flatnonzero(first)
    counts = np.diff(np.append(starts, sk.size))
    return sk[first], inverse, counts


def unique_rows(columns) -> tuple[np.ndarray, np.ndarray]:
    """Distinct rows of integer columns (each >= 0): ``(first occurrence of each, inverse)``.

    Rows are numbered in the order of their first column, then the next, as
    ``np.unique(axis=0)`` would; the columns are combined pairwise so no key overflows.
    """
    columns = [np.asarray(c, dtype=np.int64).reshape(-1) for c in columns]
    _, inverse, _ = unique_inverse(columns[0])
    for col in columns[1:]:  # columns (a handful)
        _, inverse, _ = unique_inverse(inverse * np.int64(int(col.max(initial=0)) + 1) + col)
    first = np.zeros(int(inverse.max(initial=-1)) + 1, dtype=np.int64)
    first[inverse[::-1]] = np.arange(inverse.size - 1, -1, -1, dtype=np.int64)
    return first, inverse


@dataclass(frozen=True)
class Stencils:
    """A sparse ``(rows, cols)`` matrix in compressed-row form.

    Attributes
    ----------
    indptr : (rows + 1,) int64
        Row ``i`` holds entries ``indptr[i] : indptr[i + 1]``.
    cols : (nnz,) int32
        Column (source point) of every entry, sorted within each row.
    weights : (nnz,) float64
        Weight of every entry.
    num_cols : int
        Number of source points.
    """

    indptr: np.ndarray
    cols: np.ndarray
    weights: np.ndarray
    num_cols: int

    @property
    def num_rows(self) -> int:
        return int(self.indptr.size - 1)

    @property
    def nnz(self) -> int:
        return int(self.cols.size)

    @property
    def nbytes(self) -> int:
        """Memory held by the three arrays."""
        return int(self.indptr.nbytes + self.cols.nbytes + self.weights.nbytes)

    @property
    def row_index(self) -> np.ndarray:
        """(nnz,) int64: the row of every entry."""
        return np.repeat(np.arange(self.num_rows, dtype=np.int64), np.diff(self.indptr))

    # ------------------------------------------------------------ building
    @classmethod
    def from_triplets(cls, rows, cols, weights, num_rows: int, num_cols: int) -> Stencils:
        """The matrix whose entry (r, c) is the sum of the weights of every triplet (r, c, w).

        Entries that sum to exactly zero are dropped.

        Parameters
        ----------
        rows, cols : (n,) int
            Row and column of every triplet.
        weights : (n,) float
            Weight of every triplet.
        num_rows, num_cols : int
            Shape of the matrix.
        """
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        cols = np.asarray(cols, dtype=np.int64).reshape(-1)
        weights = np.asarray(weights, dtype=np.float64).reshape(-1)
        key = rows * np.int64(num_cols) + cols
        key, order = sort_keys(key)
        w = weights[order]
        if key.size:
            first = np.ones(key.size, dtype=bool)
            first[1:] = key[1:] != key[:-1]
            starts = np.flatnonzero(first)
            key = key[starts]
            w = np.add.reduceat(w, starts)
        keep = w != 0.0
        key, w = key[keep], w[keep]
        r = key // np.int64(num_cols) if num_cols else key
        c = key - r * np.int64(num_cols)
        indptr = np.zeros(num_rows + 1, dtype=np.int64)
        np.cumsum(np.bincount(r, minlength=num_rows)[:num_rows], out=indptr[1:])
        return cls(indptr, c.astype(_COL), w, int(num_cols))

    @classmethod
    def identity(cls, n: int) -> Stencils:
        return cls(np.arange(n + 1, dtype=np.int64), np.arange(n, dtype=_COL), np.ones(n), int(n))

    @classmethod
    def selection(cls, index, num_cols: int) -> Stencils:
        """Rows that copy source points ``index`` (one weight 1 each)."""
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        return cls(np.arange(index.size + 1, dtype=np.int64), index.astype(_COL), np.ones(index.size), int(num_cols))

    # ------------------------------------------------------------ applying
    def apply(self, x: np.ndarray) -> np.ndarray:
        """``S @ x`` for per-point data ``x`` of shape ``(num_cols, ...)``.

        Returns
        -------
        (num_rows, ...) float64
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape[0] != self.num_cols:
            raise ValueError(f"stencils take {self.num_cols} points, got {x.shape[0]}")
        tail = x.shape[1:]
        columns = np.ascontiguousarray(x.reshape(x.shape[0], -1).T)  # (components, points): gathers stay contiguous
        out = np.zeros((columns.shape[0], self.num_rows))
        if self.nnz:
            starts = self.indptr[:-1]
            empty = starts == self.indptr[1:]
            if empty.any():  # reduceat gives an empty row the next entry: rows without entries stay 0
                filled = np.flatnonzero(~empty)
                starts = starts[filled]
            for k in range(columns.shape[0]):  # components (3 for points)
                sums = np.add.reduceat(columns[k][self.cols] * self.weights, starts)
                if empty.any():
                    out[k, filled] = sums
                else:
                    out[k] = sums
        return out.T.reshape((self.num_rows, *tail))

    def compose(self, inner: Stencils) -> Stencils:
        """``S @ inner``: the stencils of ``self`` applied after ``inner`` (sources: ``inner``'s)."""
        if inner.num_rows != self.num_cols:
            raise ValueError(f"cannot compose {self.num_cols}-column stencils after {inner.num_rows} rows")
        counts = np.diff(inner.indptr)[self.cols]
        rows = np.repeat(self.row_index, counts)
        starts = np.repeat(inner.indptr[self.cols.astype(np.int64)], counts)
        within = np.arange(rows.size, dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
        src = starts + within
        w = np.repeat(self.weights, counts) * inner.weights[src]
        return Stencils.from_triplets(rows, inner.cols[src], w, self.num_rows, inner.num_cols)

    def take_rows(self, rows) -> Stencils:
        """The stencils of the given rows, in that order."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        counts = np.diff(self.indptr)[rows]
        indptr = np.zeros(rows.size + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        src = np.repeat(self.indptr[rows], counts) + (
            np.arange(int(indptr[-1]), dtype=np.int64) - np.repeat(indptr[:-1], counts)
        )
        return Stencils(indptr, self.cols[src], self.weights[src], self.num_cols)

    def dense(self) -> np.ndarray:
        """The matrix as a dense (num_rows, num_cols) array (for tests and small meshes)."""
        m = np.zeros((self.num_rows, self.num_cols))
        np.add.at(m, (self.row_index, self.cols.astype(np.int64)), self.weights)
        return m
