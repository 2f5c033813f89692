"""Per-frame triangle tables and the surface interaction at a hit.

:class:`SurfaceTable` precomputes, once per frame, everything a hit needs per
triangle (vertex and edges in float64, unit geometric normal, corner shading
normals, object, self-intersection offset) as ``(3, t)`` rows, so a hit costs
a few ``np.take`` gathers. Tables that accelerators gather from carry one
sentinel column at the end: index -1 (a miss) yields object -1 and a zero
normal without any masking.

Ray-origin offsets are scale-aware: a triangle's offset is
``RAY_OFFSET_RELATIVE`` times the largest absolute vertex coordinate of the
triangle, floored at ``RAY_OFFSET_EXTENT`` times the scene's bounding-box
diagonal. Embree intersects float32 copies of the triangles and of the
origins, whose rounding is below 2**-24 of those magnitudes; 2**-16 leaves a
factor of 256 (trimesh's ``_ray_offset_factor`` and pbrt's error bounds play
the same role). Every term scales with the scene, so a scene scaled by 1e-4 or
1e5 renders the same image. New rays leave from ``p + offset * ng`` on the
side of the geometric normal they travel to.

Instanced copies (``FrameScene.instances``, traced as Embree instances by the
binding in :mod:`semantics_cli.render.embree`): each prototype's triangles get
rows of their own after the soup's, in local space, and an
:class:`InstanceTable` holds every copy's transform, normal matrix, object and
offset. A hit on a copy carries its copy index (``HitBatch.inst``) and
:func:`to_world` turns the prototype row's local interaction into the world's:
``p = M p_local + t``, normals through ``M^-T`` (renormalised: the flattened
copy's normals, up to rounding), offset from the copy's world bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.model.scene import FrameScene, InstancedMesh
from semantics_cli.render import vec

#: Origin offset relative to the triangle's coordinate magnitude.
RAY_OFFSET_RELATIVE = 2.0**-16
#: Floor of the offset relative to the scene's bounding-box diagonal.
RAY_OFFSET_EXTENT = 1e-7


@dataclass(frozen=True)
class Prototypes:
    """A frame's instanced prototypes, each once: meshes sharing their arrays (one source prim's copies spread
    over several groups, native instances) are one prototype, their copies one run of the global copy index.

    Attributes
    ----------
    meshes : tuple of InstancedMesh
        One representative per prototype (its local geometry).
    copy_base : (p + 1,) int64
        First global copy of each prototype (the last entry: the number of copies).
    copy_object : (c,) int32
        Object of each global copy.
    """

    meshes: tuple[InstancedMesh, ...]
    copy_base: np.ndarray
    copy_object: np.ndarray

    @classmethod
    def of(cls, frame: FrameScene) -> Prototypes:
        groups: dict[tuple[int, int], list[InstancedMesh]] = {}
        for mesh in frame.instances:  # loop over instanced meshes (a few, or one per native instance)
            groups.setdefault((id(mesh.vertices), id(mesh.triangles)), []).append(mesh)
        meshes = tuple(g[0] for g in groups.values())
        copies = [np.concatenate([m.copy_object for m in g]) for g in groups.values()]
        counts = np.array([c.size for c in copies], dtype=np.int64)
        copy_base = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        copy_object = np.concatenate(copies).astype(np.int32) if copies else np.zeros(0, np.int32)
        return cls(meshes, copy_base, copy_object)

    @property
    def num_copies(self) -> int:
        return int(self.copy_object.shape[0])

    def copies(self, p: int) -> np.ndarray:
        """Objects of prototype ``p``'s copies."""
        return self.copy_object[self.copy_base[p]:self.copy_base[p + 1]]


@dataclass(frozen=True)
class InstanceTable:
    """Per copy of an instanced prototype, what a hit on it needs (``c`` copies; ``+1``: the sentinel).

    Attributes
    ----------
    xf : (c, 12) float32
        World from local: rows ``r00 r01 r02 t0 r10 r11 r12 t1 r20 r21 r22 t2``.
    nxf : (c, 9) float32
        The normal matrix ``M^-T`` (row-major) of the linear part.
    object : (c + 1,) int32
        Object of each copy; sentinel -1.
    offset : (c,) float32
        Self-intersection offset: :data:`RAY_OFFSET_RELATIVE` times the largest absolute coordinate of
        the copy's world bounds, floored like the soup's.
    proto_row : (p,) int64
        First surface row of each prototype (its triangles in local space).
    prototypes : Prototypes
    """

    xf: np.ndarray
    nxf: np.ndarray
    object: np.ndarray
    offset: np.ndarray
    proto_row: np.ndarray
    prototypes: Prototypes

    @classmethod
    def build(cls, frame: FrameScene, protos: Prototypes, first_row: int, extent_floor: float) -> InstanceTable:
        mats = np.asarray(frame.world_from_object, dtype=np.float64)[protos.copy_object]  # (c, 4, 4)
        xf = np.ascontiguousarray(mats[:, :3, :4].reshape(-1, 12), dtype=np.float32)
        lin = mats[:, :3, :3]
        nxf = np.ascontiguousarray(np.linalg.inv(lin).transpose(0, 2, 1).reshape(-1, 9), dtype=np.float32)
        obj = np.full(protos.num_copies + 1, -1, dtype=np.int32)
        obj[:-1] = protos.copy_object
        bounds = np.asarray(frame.bounds, dtype=np.float64)[protos.copy_object]
        magnitude = np.abs(bounds).max(axis=(1, 2)) if bounds.size else np.zeros(0)
        offset = np.maximum(magnitude * RAY_OFFSET_RELATIVE, extent_floor).astype(np.float32)
        sizes = np.array([m.triangles.shape[0] for m in protos.meshes], dtype=np.int64)  # prototypes
        proto_row = first_row + np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        return cls(xf, nxf, obj, offset, proto_row, protos)


@dataclass(frozen=True)
class SurfaceTable:
    """Per-triangle data of one frame (``t`` triangles; ``+1`` marks the sentinel column).

    Attributes
    ----------
    p0, e1, e2 : (3, t) float32
        First vertex and edges ``p1 - p0``, ``p2 - p0`` (world space), in float32
        like the triangles Embree intersects.
    ng : (3, t + 1) float32
        Unit geometric normal ``cross(e1, e2)``; sentinel zeros.
    tri_object : (t + 1,) int32
        Object index per triangle; sentinel -1.
    n0, dn1, dn2 : (3, t) float32 or None
        Corner shading normals ``n0``, ``n1 - n0``, ``n2 - n0`` (None: flat shading).
    offset : (t,) float32
        Self-intersection offset distance per triangle (world units).
    centre : (3,) float64
        Centre of the scene's bounding box (instanced copies included).
    radius : float
        Half the bounding-box diagonal (> 0).
    instances : InstanceTable or None
        The instanced copies; their prototypes' rows follow the soup's (None: no instances).
    """

    p0: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    ng: np.ndarray
    tri_object: np.ndarray
    n0: np.ndarray | None
    dn1: np.ndarray | None
    dn2: np.ndarray | None
    offset: np.ndarray
    centre: np.ndarray
    radius: float
    instances: InstanceTable | None = None

    @classmethod
    def from_frame(cls, frame: FrameScene) -> SurfaceTable:
        """Build the table for ``frame`` (vectorised over triangles; its instanced prototypes' rows last)."""
        geo = TableInputs.of(frame)
        t = geo.tris.shape[0]
        # the corners gathered per coordinate into (3, t) rows: contiguous rows for every step after (the values
        # of a (t, 3, 3) gather, several times faster at a million triangles)
        c0, c1, c2 = corner_rows(geo.verts, geo.tris)
        p0, e1, e2, ng = edge_rows(c0, c1, c2, t + 1)
        n0 = dn1 = dn2 = None
        if geo.normals is not None and t:
            n0, dn1, dn2 = normal_rows(*corner_rows(geo.normals, geo.tris))
        soup_t = geo.soup_t
        lo = hi = None
        if soup_t:
            lo = np.minimum(np.minimum(c0[:, :soup_t].min(axis=1), c1[:, :soup_t].min(axis=1)),
                            c2[:, :soup_t].min(axis=1))
            hi = np.maximum(np.maximum(c0[:, :soup_t].max(axis=1), c1[:, :soup_t].max(axis=1)),
                            c2[:, :soup_t].max(axis=1))
        return geo.table(p0, e1, e2, ng, n0, dn1, dn2, triangle_magnitudes(geo.verts, geo.tris), lo, hi)

    @property
    def num_triangles(self) -> int:
        return int(self.p0.shape[1])


def corner_rows(values: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The three corners' ``values`` (v, 3) of triangles ``tris`` (t, 3) as three (3, t) arrays, gathered per
    coordinate (the same numbers as ``values[tris]``, in contiguous rows)."""
    cols = np.ascontiguousarray(values.T)  # (3, v)
    index = np.ascontiguousarray(tris.T)  # (3, t)
    out = np.zeros((3, 3, index.shape[1]), dtype=cols.dtype)
    for c in range(3):  # corners
        for k in range(3):  # coordinates
            np.take(cols[k], index[c], out=out[c, k])
    return out[0], out[1], out[2]


@dataclass(frozen=True)
class TableInputs:
    """What a frame's :class:`SurfaceTable` is computed from: the soup's triangles followed by the prototypes'
    local ones (``tris`` (t, 3) int64 into ``verts`` (v, 3) float64 and ``normals`` (v, 3) or None), the number
    of soup triangles, and the frame's prototypes (None: no instances)."""

    frame: FrameScene
    tris: np.ndarray
    verts: np.ndarray
    normals: np.ndarray | None
    soup_t: int
    protos: Prototypes | None

    @classmethod
    def of(cls, frame: FrameScene) -> TableInputs:
        tris = np.asarray(frame.triangles, dtype=np.int64).reshape(-1, 3)
        verts = np.asarray(frame.vertices, dtype=np.float64).reshape(-1, 3)
        normals = None if frame.normals is None else np.asarray(frame.normals, dtype=np.float64)
        protos = Prototypes.of(frame) if frame.instances else None
        soup_t = tris.shape[0]
        if protos is not None and protos.meshes:  # the prototypes' local triangles after the soup's
            tris = np.concatenate([tris] + [m.triangles + verts.shape[0] + off for m, off in
                                            zip(protos.meshes, _vertex_offsets(protos.meshes), strict=True)])
            if normals is not None:
                normals = np.concatenate([normals] + [m.normals for m in protos.meshes])
            verts = np.concatenate([verts] + [m.vertices for m in protos.meshes])
        return cls(frame, tris, verts, normals, soup_t, protos)

    def table(self, p0, e1, e2, ng, n0, dn1, dn2, magnitude, lo, hi) -> SurfaceTable:
        """The table of these inputs from its rows, the triangles' magnitudes and the soup's bounds (None:
        no soup triangles): the scene's extent, the offsets, the objects and the copies' table."""
        t = self.tris.shape[0]
        tri_object = np.full(t + 1, -1, dtype=np.int32)
        tri_object[:self.soup_t] = np.asarray(self.frame.tri_object, dtype=np.int32)  # prototype rows: no object
        centre, radius = self.extent(lo, hi)
        floor = 2.0 * radius * RAY_OFFSET_EXTENT
        offset = np.maximum(magnitude * RAY_OFFSET_RELATIVE, floor).astype(np.float32)
        instances = InstanceTable.build(self.frame, self.protos, self.soup_t, floor) if self.protos is not None \
            else None
        return SurfaceTable(p0, e1, e2, ng, tri_object, n0, dn1, dn2, offset, centre, radius, instances)

    def extent(self, lo, hi) -> tuple[np.ndarray, float]:
        """The scene's centre and radius from the soup's bounds ``lo``, ``hi`` (None: none) and the copies'."""
        lows, highs = ([lo], [hi]) if lo is not None else ([], [])
        protos = self.protos
        if protos is not None and protos.num_copies:  # the copies' world bounds: their placed vertices' (exact)
            b = np.asarray(self.frame.bounds, dtype=np.float64)[protos.copy_object]
            lows.append(b[:, 0].min(axis=0))
            highs.append(b[:, 1].max(axis=0))
        if lows:
            lo, hi = np.min(lows, axis=0), np.max(highs, axis=0)
        else:
            lo = hi = np.zeros(3)
        centre = 0.5 * (lo + hi)
        radius = float(0.5 * np.linalg.norm(hi - lo))
        if not radius > 0.0:
            radius = max(float(np.abs(centre).max()), 1.0)
        return centre, radius


def edge_rows(c0: np.ndarray, c1: np.ndarray, c2: np.ndarray, columns: int):
    """``p0, e1, e2`` (3, t) float32 and the unit geometric normals ``ng`` (3, columns) float32 (columns past
    ``t``: zero) of triangles with corners ``c0, c1, c2`` (3, t) float64."""
    e1 = c1 - c0
    e2 = c2 - c0
    ng = np.zeros((3, columns), dtype=np.float32)
    ng[:, :c0.shape[1]] = vec.normalize(vec.cross(e1, e2))
    return c0.astype(np.float32), e1.astype(np.float32), e2.astype(np.float32), ng


def normal_rows(m0: np.ndarray, m1: np.ndarray, m2: np.ndarray):
    """``n0, dn1, dn2`` (3, t) float32: the first corner's shading normal and the other two's differences."""
    return m0.astype(np.float32), (m1 - m0).astype(np.float32), (m2 - m0).astype(np.float32)


def triangle_magnitudes(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """(t,) float64: each triangle's largest coordinate magnitude (per vertex first, then the largest of its
    three corners)."""
    if not tris.shape[0]:
        return np.zeros(0)
    av = np.abs(verts)
    vmag = np.maximum(np.maximum(av[:, 0], av[:, 1]), av[:, 2])
    return np.maximum(np.maximum(vmag[tris[:, 0]], vmag[tris[:, 1]]), vmag[tris[:, 2]])


def _vertex_offsets(meshes) -> list[int]:
    """Where each prototype's vertices start after the soup's (their concatenation order)."""
    sizes = [m.vertices.shape[0] for m in meshes]  # prototypes
    return [int(x) for x in np.concatenate([[0], np.cumsum(sizes)[:-1]])] if sizes else []


@dataclass(frozen=True)
class Interaction:
    """Surface data at the hits of a batch of rays (every column is a hit).

    Attributes
    ----------
    p : (3, n) float32
        World-space hit points, interpolated on the float32 triangle. float32
        is safe here: its rounding (2**-24 of the coordinates) is 256 times
        smaller than the ray offsets.
    ng : (3, n) float32
        Unit geometric normal, flipped to the side the ray came from.
    ns : (3, n) float32
        Unit shading normal, flipped to the same side as ``ng``.
    front : (n,) bool
        The ray hit the triangle's front (counter-clockwise) side.
    offset : (n,) float32
        Self-intersection offset for rays leaving the hit.
    object : (n,) int32
        Object index.
    """

    p: np.ndarray
    ng: np.ndarray
    ns: np.ndarray
    front: np.ndarray
    offset: np.ndarray
    object: np.ndarray


def interact(
    table: SurfaceTable,
    prim: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    ng: np.ndarray,
    obj: np.ndarray,
    directions: np.ndarray,
) -> Interaction:
    """Surface interaction of rays ``directions`` (3, n) float32 at their hits.

    Parameters
    ----------
    table : SurfaceTable
    prim : (n,) int64
        Hit triangles (all valid).
    u, v : (n,) float32
        Barycentrics.
    ng : (3, n) float32
        Unit geometric normals of the hit triangles.
    obj : (n,) int32
        Hit objects.
    directions : (3, n) float32
        The rays' directions.
    """
    p = np.take(table.p0, prim, axis=1)
    p += np.take(table.e1, prim, axis=1) * u
    p += np.take(table.e2, prim, axis=1) * v
    front = vec.dot(directions, ng) < 0
    flip = np.where(front, np.float32(1.0), np.float32(-1.0))
    ng_ff = ng * flip
    if table.n0 is not None:
        ns = np.take(table.n0, prim, axis=1)
        ns += np.take(table.dn1, prim, axis=1) * u
        ns += np.take(table.dn2, prim, axis=1) * v
        length = vec.norm(ns)
        good = length > 1e-12
        # same side as the face-forwarded geometric normal
        side = np.where(vec.dot(ns, ng_ff) >= 0, np.float32(1.0), np.float32(-1.0))
        ns *= side / np.where(good, length, np.float32(1.0))
        if not good.all():
            ns = np.where(good, ns, ng_ff)
    else:
        ns = ng_ff
    return Interaction(p, ng_ff, ns, front, np.take(table.offset, prim), obj)


def to_world(
    table: SurfaceTable,
    si: Interaction,
    inst: np.ndarray | None,
    prim: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    directions: np.ndarray,
) -> Interaction:
    """``si`` with the hits on instanced copies (``inst >= 0``) as world-space interactions.

    Parameters
    ----------
    table : SurfaceTable
    si : Interaction
        From :func:`interact` (or the compiled kernel) at the same hits: its instanced columns hold the
        prototype row's local-space values and are replaced.
    inst : (n,) int64 or None
        Global copy of each hit (-1: not instanced); None: nothing is instanced.
    prim, u, v : (n,)
        The hits' surface rows and barycentrics.
    directions : (3, n) float32
        World-space ray directions.
    """
    if inst is None or table.instances is None:
        return si
    rows = np.flatnonzero(inst >= 0)
    if rows.size == 0:
        return si
    it = table.instances
    copy = inst[rows]
    pr, a, b = prim[rows], u[rows], v[rows]
    xf, nxf = it.xf[copy], it.nxf[copy]  # (m, 12), (m, 9)
    local = np.take(table.p0, pr, axis=1) + np.take(table.e1, pr, axis=1) * a + np.take(table.e2, pr, axis=1) * b
    p = np.stack([xf[:, 4 * r + 0] * local[0] + xf[:, 4 * r + 1] * local[1] + xf[:, 4 * r + 2] * local[2]
                  + xf[:, 4 * r + 3] for r in range(3)])

    def normal(n_local: np.ndarray) -> np.ndarray:
        w = np.stack([nxf[:, 3 * r] * n_local[0] + nxf[:, 3 * r + 1] * n_local[1] + nxf[:, 3 * r + 2] * n_local[2]
                      for r in range(3)])
        return vec.normalize(w)

    ng = normal(np.take(table.ng, pr, axis=1))
    d = vec.take(directions, rows)
    front = vec.dot(d, ng) < 0
    ng_ff = ng * np.where(front, np.float32(1.0), np.float32(-1.0))
    if table.n0 is not None:
        ns = normal(np.take(table.n0, pr, axis=1) + np.take(table.dn1, pr, axis=1) * a
                    + np.take(table.dn2, pr, axis=1) * b)
        good = vec.norm(ns) > 1e-12
        ns = np.where(good, ns * np.where(vec.dot(ns, ng_ff) >= 0, np.float32(1.0), np.float32(-1.0)), ng_ff)
    else:
        ns = ng_ff
    out = {name: np.array(getattr(si, name)) for name in ("p", "ng", "ns", "front", "offset", "object")}
    out["p"][:, rows] = p
    out["ng"][:, rows] = ng_ff
    out["ns"][:, rows] = ns
    out["front"][rows] = front
    out["offset"][rows] = it.offset[copy]
    out["object"][rows] = it.object[copy]
    return Interaction(**out)
