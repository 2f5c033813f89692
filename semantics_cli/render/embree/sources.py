"""What a part of a frame's Embree scene is made of: soup triangles, instance sets, native curves.

:func:`split_sources` splits a frame into the static part's and the moving part's :class:`PartSource`
(:mod:`semantics_cli.render.embree.engine` builds and traces them); :func:`curves_of` picks the curves
of some objects. Pure data, no Embree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model.scene import FrameScene
from semantics_cli.render.surface import SurfaceTable

_EMBREE_DTYPE = np.float32


def as_embree(a: np.ndarray) -> np.ndarray:
    """Writable C-contiguous float32 copy (or view) of ``a``."""
    out = np.ascontiguousarray(a, dtype=_EMBREE_DTYPE)
    if not out.flags.writeable:
        out = out.copy()
    return out


@dataclass(frozen=True)
class InstanceSet:
    """Some copies of one instanced prototype, in one part.

    Attributes
    ----------
    proto : int
        Index of the prototype (``SurfaceTable.instances.prototypes``).
    mesh : InstancedMesh
        Its geometry (identity tells a prototype kept from frame to frame).
    transforms : (c, 12) float32
        The copies' world-from-local matrices, Embree's column-major 3x4.
    copies : (c,) int64
        Their global copy indices (``HitBatch.inst``).
    """

    proto: int
    mesh: object
    transforms: np.ndarray
    copies: np.ndarray

    def same_geometry(self, other: InstanceSet) -> bool:
        return (self.mesh.vertices is other.mesh.vertices and self.mesh.triangles is other.mesh.triangles
                and np.array_equal(self.transforms, other.transforms))


@dataclass
class PartSource:
    """What one part holds: ``soup`` (m, 3, 3) float32 triangles, which are the surface rows ``rows`` (m,)
    int64, and instance sets; for an accelerator with native curves (``FrameAccelerator.native_curves``) also
    the curve sets of its objects (``curves``), their tessellation's triangles ``tess`` (e, 3, 3) float32 and
    rows ``tess_rows`` (e,) int64 (not in ``soup``), and ``object_row`` (k,) int64: a tessellation row of each
    curve object (-1: none), the row a curve hit falls back to."""

    soup: np.ndarray
    rows: np.ndarray
    instances: tuple[InstanceSet, ...] = ()
    curves: tuple = ()
    tess: np.ndarray | None = None
    tess_rows: np.ndarray | None = None
    object_row: np.ndarray | None = None

    @property
    def size(self) -> int:
        """Primitives a rebuild touches: soup triangles, copies (the prototypes' own BVHs are kept) and curve
        control points."""
        return (int(self.soup.shape[0]) + sum(s.copies.shape[0] for s in self.instances)  # loop over sets
                + sum(int(c.points.shape[0]) for c in self.curves))  # loop over curve sets

    @property
    def empty(self) -> bool:
        return self.size == 0

    def same_geometry(self, other: PartSource) -> bool:
        """The same triangles, copies and curves at the same places (what a built part can be reused for)."""
        return (np.array_equal(self.soup, other.soup) and len(self.instances) == len(other.instances)
                and all(a.same_geometry(b) for a, b in zip(self.instances, other.instances, strict=True))
                and len(self.curves) == len(other.curves)
                and all(_same_curves(a, b) for a, b in zip(self.curves, other.curves, strict=True))
                and (self.tess is None) == (other.tess is None)
                and (self.tess is None or np.array_equal(self.tess, other.tess)))

    @staticmethod
    def concat(a: PartSource | None, b: PartSource | None) -> PartSource | None:
        if a is None or b is None:
            return a if b is None else b
        tess = tess_rows = object_row = None
        if a.tess is not None or b.tess is not None:
            pick = [s for s in (a, b) if s.tess is not None]
            tess = np.concatenate([s.tess for s in pick])
            tess_rows = np.concatenate([s.tess_rows for s in pick])
            object_row = np.max(np.stack([s.object_row for s in pick]), axis=0)
        return PartSource(np.concatenate([a.soup, b.soup]), np.concatenate([a.rows, b.rows]),
                          a.instances + b.instances, a.curves + b.curves, tess, tess_rows, object_row)


def _same_curves(a, b) -> bool:
    """Two CurveSets with the same curves (every array equal)."""
    return ((a.type, a.basis, a.wrap) == (b.type, b.basis, b.wrap) and np.array_equal(a.points, b.points)
            and np.array_equal(a.widths, b.widths) and np.array_equal(a.vertex_counts, b.vertex_counts)
            and np.array_equal(a.curve_object, b.curve_object) and (a.normals is None) == (b.normals is None)
            and (a.normals is None or np.array_equal(a.normals, b.normals)))


def curves_of(sets, keep: np.ndarray) -> tuple:
    """The curves of ``sets`` whose object ``keep`` holds (sets left empty dropped)."""
    from dataclasses import replace

    out = []
    for cs in sets:  # loop over curve sets (a few per frame)
        mine = keep[np.asarray(cs.curve_object, dtype=np.int64)]
        if not mine.any():
            continue
        if mine.all():
            out.append(cs)
            continue
        pk = np.repeat(mine, cs.vertex_counts)
        out.append(replace(cs, points=cs.points[pk], widths=cs.widths[pk], vertex_counts=cs.vertex_counts[mine],
                           curve_object=cs.curve_object[mine], normals=None if cs.normals is None else cs.normals[pk]))
    return tuple(out)


def split_sources(frame: FrameScene, table: SurfaceTable, native_curves: bool = False,
                  kept: PartSource | None = None,
                  changed: np.ndarray | None = None) -> tuple[PartSource | None, PartSource | None]:
    """The static and the moving part of ``frame`` (None: nothing there), triangles and instanced copies;
    ``native_curves``: the frame's curve sets instead of their tessellation (see :class:`PartSource`).

    ``kept`` is the previous frame's static part and ``changed`` (c,) int64 the triangle rows whose corners
    changed since (``surface_frames.SurfaceChanges.rows``): when the static triangles are the same rows and
    none of them changed, ``kept`` itself is the static part (a frame without copies or native curves; its
    triangles are not gathered again)."""
    tris = np.asarray(frame.triangles, dtype=np.int64).reshape(-1, 3)
    tri_object = np.asarray(frame.tri_object, dtype=np.int64)
    if tri_object.shape[0] != tris.shape[0]:
        raise RenderError(f"frame has {tris.shape[0]} triangles but {tri_object.shape[0]} tri_object entries")
    dynamic = np.zeros(frame.num_objects, dtype=bool) if frame.dynamic is None else np.asarray(frame.dynamic, bool)
    tri_dynamic = dynamic[tri_object]
    verts = np.asarray(frame.vertices, dtype=np.float64)
    parts = []
    sets: tuple[list, list] = ([], [])
    if table.instances is not None:
        from semantics_cli.render.embree.library import column_major_3x4

        protos = table.instances.prototypes
        mats = np.asarray(frame.world_from_object, dtype=np.float64)
        for p, mesh in enumerate(protos.meshes):  # loop over prototypes
            copies = np.arange(protos.copy_base[p], protos.copy_base[p + 1], dtype=np.int64)
            moving = dynamic[protos.copy_object[copies]]
            for side, sel in ((0, ~moving), (1, moving)):
                if sel.any():
                    c = copies[sel]
                    sets[side].append(InstanceSet(p, mesh, column_major_3x4(mats[protos.copy_object[c]]), c))
    native = native_curves and bool(frame.curves) and frame.curve_tris is not None
    curve_tri = np.asarray(frame.curve_tris, dtype=bool) if native else None
    object_row = None
    if native:  # each curve object's first tessellation row (curve hits fall back to it)
        crow = np.flatnonzero(curve_tri)[::-1]
        object_row = np.full(frame.num_objects, -1, dtype=np.int64)
        object_row[tri_object[crow]] = crow
    for side, sel in ((0, ~tri_dynamic), (1, tri_dynamic)):
        if side == 0 and kept is not None and changed is not None and not native and not sets[0] \
                and not kept.instances and not kept.curves and kept.tess is None \
                and not (~tri_dynamic[changed]).any() and np.array_equal(kept.rows, np.flatnonzero(sel)):
            parts.append(kept)  # the same static triangles, none of them moved
            continue
        if native:
            index = np.flatnonzero(sel & ~curve_tri)
            tess_index = np.flatnonzero(sel & curve_tri)
            keep = ~dynamic if side == 0 else dynamic
            curves = curves_of(frame.curves, keep)
            extra = {"curves": curves, "tess": as_embree(verts[tris[tess_index]]).reshape(-1, 3, 3),
                     "tess_rows": tess_index.astype(np.int64), "object_row": object_row} if curves else {}
        else:
            index, extra = np.flatnonzero(sel), {}
        src = PartSource(as_embree(verts[tris[index]]).reshape(-1, 3, 3), index.astype(np.int64), tuple(sets[side]),
                         **extra)
        parts.append(None if src.empty else src)
    return parts[0], parts[1]
