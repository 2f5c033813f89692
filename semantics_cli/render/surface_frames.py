"""Surface tables across a sequence of frames: only the triangles whose corners moved are computed again.

A frame of a production-size scene has most of its triangles standing still
(a set, with a character or a prop moving in it). :class:`SurfaceBuilder`
keeps the inputs and the table of the frame it built last; for a frame with
the same triangles (the same topology) it compares the vertex positions and
normals with the last frame's, recomputes the rows of the triangles that
touch a changed vertex and copies every other row. It trusts no flag: what
changed is found from the values, so a frame whose "static" objects did move
is still exact. The bounds come from the vertices the soup's triangles use
(the same numbers as from their corners), the offsets from the kept
per-triangle magnitudes, so every array equals, bit for bit,
:meth:`SurfaceTable.from_frame`'s (the reference; the tests compare them).

``changes`` tells the consumers of the table what they can keep from the
previous frame: the rows that changed, and whether the offsets of every row
changed (the scene's extent did). :func:`pack_rows` uses it to update the compiled
kernels' packed table (``kernels.pack_surfaces``), ``embree.sources.split_sources``
to keep the static part's triangles.

Measured (glass table at ``detail=12``: 861,116 triangles, 41,472 of them
moving; one worker): the table 0.09-0.11 -> 0.03 s per frame, its packed rows
0.04 -> 0.005-0.015 s, the time outside the render's stages 0.21-0.27 -> 0.08-0.12 s (README).
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from semantics_cli.model.scene import FrameScene
from semantics_cli.render.surface import (
    SurfaceTable,
    TableInputs,
    corner_rows,
    edge_rows,
    normal_rows,
    triangle_magnitudes,
)


@dataclass(frozen=True)
class SurfaceChanges:
    """How a table differs from the one built before it (with the same triangles).

    Attributes
    ----------
    rows : (c,) int64
        The triangle rows whose corners (positions or normals) changed.
    offsets : bool
        Every row's offset changed (the scene's extent did); else only ``rows``' offsets may have.
    previous_ref : weakref to SurfaceTable
        The table these changes are against (:attr:`previous`; weak, so that the previous frame's table is not
        held for a whole frame: 72 MB at 861k triangles).
    """

    rows: np.ndarray
    offsets: bool
    previous_ref: weakref.ref

    @property
    def previous(self) -> SurfaceTable | None:
        """The table these changes are against (None once nothing else holds it)."""
        return self.previous_ref()


@dataclass
class _Kept:
    """Copies of the inputs of the last table, the table and its triangles' magnitudes."""

    tris: np.ndarray
    verts: np.ndarray
    normals: np.ndarray | None
    soup_t: int
    table: SurfaceTable
    magnitude: np.ndarray
    used: np.ndarray | None = None  # the vertices the soup's triangles use (empty: all; None: not needed yet)

    @classmethod
    def of(cls, geo: TableInputs, table: SurfaceTable, magnitude: np.ndarray, used=None) -> _Kept:
        return cls(geo.tris.copy(), geo.verts.copy(), None if geo.normals is None else geo.normals.copy(),
                   geo.soup_t, table, magnitude, used)


def _same_topology(geo: TableInputs, old: _Kept) -> bool:
    return (geo.soup_t == old.soup_t and geo.tris.shape == old.tris.shape and geo.verts.shape == old.verts.shape
            and (geo.normals is None) == (old.normals is None) and np.array_equal(geo.tris, old.tris))


def _moved(new: np.ndarray, old: np.ndarray) -> np.ndarray:
    """(v,) bool: the vertices (rows of (v, 3) float64) whose values differ in any bit."""
    ne = np.ascontiguousarray(new).view(np.uint64) != old.view(np.uint64)
    return ne[:, 0] | ne[:, 1] | ne[:, 2]  # (an ``any`` along a 3-long axis is several times slower)


class SurfaceBuilder:
    """Builds the :class:`SurfaceTable` of each frame of a sequence, from the previous frame's where it can.

    ``changes`` is the :class:`SurfaceChanges` of the last table built (None: built from scratch).
    """

    def __init__(self) -> None:
        self._kept: _Kept | None = None
        self.changes: SurfaceChanges | None = None

    def build(self, frame: FrameScene) -> SurfaceTable:
        geo = TableInputs.of(frame)
        kept = self._kept
        self.changes = None
        if kept is None or not _same_topology(geo, kept) or geo.tris.shape[0] == 0:
            table = SurfaceTable.from_frame(frame)
            self._kept = _Kept.of(geo, table, triangle_magnitudes(geo.verts, geo.tris))
            return table
        moved = _moved(geo.verts, kept.verts)
        if geo.normals is not None:
            moved |= _moved(geo.normals, kept.normals)
        tris = geo.tris
        mv = np.flatnonzero(moved)
        rows = (np.flatnonzero(moved[tris[:, 0]] | moved[tris[:, 1]] | moved[tris[:, 2]]) if mv.size
                else np.zeros(0, dtype=np.int64))
        old = kept.table
        p0, e1, e2, ng = old.p0, old.e1, old.e2, old.ng
        n0, dn1, dn2 = old.n0, old.dn1, old.dn2
        magnitude = kept.magnitude
        if rows.size:
            sub = geo.tris[rows]
            c0, c1, c2 = corner_rows(geo.verts, sub)
            patch = edge_rows(c0, c1, c2, rows.size)
            p0, e1, e2, ng = (_patched(a, rows, b) for a, b in zip((p0, e1, e2, ng), patch, strict=True))
            if n0 is not None:
                patch = normal_rows(*corner_rows(geo.normals, sub))
                n0, dn1, dn2 = (_patched(a, rows, b) for a, b in zip((n0, dn1, dn2), patch, strict=True))
            magnitude = magnitude.copy()
            magnitude[rows] = triangle_magnitudes(geo.verts, sub)
        lo = hi = None
        if geo.soup_t:
            if kept.used is None:
                used = np.zeros(geo.verts.shape[0], dtype=bool)
                used[geo.tris[:geo.soup_t].ravel()] = True
                kept.used = np.flatnonzero(used) if not used.all() else np.zeros(0, dtype=np.int64)
            pts = (geo.verts[kept.used] if kept.used.size else geo.verts).T
            lo = np.array([pts[k].min() for k in range(3)])  # coordinates
            hi = np.array([pts[k].max() for k in range(3)])  # coordinates
        table = geo.table(p0, e1, e2, ng, n0, dn1, dn2, magnitude, lo, hi)
        self.changes = SurfaceChanges(rows, table.radius != old.radius, weakref.ref(old))
        # the kept copies brought up to this frame where they differ (the triangles are the same)
        if mv.size:
            kept.verts[mv] = geo.verts[mv]
            if kept.normals is not None:
                kept.normals[mv] = geo.normals[mv]
        kept.table, kept.magnitude = table, magnitude
        return table


def _patched(a: np.ndarray, rows: np.ndarray, values: np.ndarray) -> np.ndarray:
    """A copy of the (3, n) rows ``a`` with columns ``rows`` set to ``values`` (3, len(rows))."""
    out = a.copy()
    out[:, rows] = values[:, :rows.size]
    return out


def pack_rows(table: SurfaceTable, changes: SurfaceChanges | None, previous_rows: np.ndarray | None,
              pack: Callable[..., np.ndarray]) -> np.ndarray:
    """``pack(p0, e1, e2, ng, n0, dn1, dn2, offset)`` of ``table`` (``kernels.pack_surfaces``' (t + 1, k) rows),
    from ``previous_rows`` (those of ``changes.previous``) where ``changes`` allows: the changed rows packed
    again, in place (the rows are their accelerator's, which serves one frame at a time: its previous frame's
    tables, Embree parts included, are gone once it is updated); packed anew when every offset changed."""
    t = table.num_triangles

    def packed(index):  # the rows of triangles ``index`` (their last, sentinel row dropped)
        cols = [None if a is None else a[:, index] for a in (table.p0, table.e1, table.e2, table.ng[:, :t], table.n0,
                                                              table.dn1, table.dn2)]
        return pack(*cols, table.offset[index])[:-1]

    if changes is None or changes.offsets or previous_rows is None or previous_rows.shape[0] != t + 1:
        return pack(table.p0, table.e1, table.e2, table.ng, table.n0, table.dn1, table.dn2, table.offset)
    rows = previous_rows
    if changes.rows.size:
        rows[changes.rows] = packed(changes.rows)
    return rows
