"""A subdivision surface: its cage and tags analysed once, refined to any level on demand.

:class:`SubdivisionSurface` takes the authored topology of a mesh
(``faceVertexCounts``, ``faceVertexIndices``, orientation), its
:class:`SubdivTags` (scheme, creases, corners, holes, boundary and face-varying
interpolation) and the index arrays of its face-varying primvars, cleans the
cage (below), applies the tags as OpenSubdiv's ``TopologyRefinerFactory`` does,
and builds, once per level, a :class:`Refinement`: the stencils of every level,
the limit stencils of the last and the triangles of the refined surface. Per
frame only :meth:`Refinement.evaluate` runs (matrix-vector products).

Sharpening (OpenSubdiv's rules)
-------------------------------
* Boundary edges are infinitely sharp; so are non-manifold edges (more than
  two faces, or two faces winding it the same way).
* ``interpolateBoundary = edgeAndCorner`` (USD's default) makes a boundary
  vertex of one face a corner; ``edgeOnly`` leaves it a crease; ``none`` makes
  every face that touches a boundary vertex a hole unless the boundary edges
  there are authored infinitely sharp (the surface stops short of the border).
* Non-manifold vertices (several fans of faces, or on a non-manifold edge)
  are corners, except along a non-manifold crease (two non-manifold edges).
* Sharpness >= 10 is infinite; ``creaseSharpnesses`` is one value per crease or
  one per crease edge; a crease edge listed twice keeps its largest sharpness.

Cleaning (each reported in :attr:`SubdivisionSurface.warnings`)
---------------------------------------------------------------
* consecutive repeated vertices of a face are merged; faces left with fewer
  than 3 vertices, or that use a vertex twice, are dropped (a hole in the surface);
* points no face uses (isolated vertices) are ignored;
* Loop on faces that are not triangles: those are fan-triangulated first;
* ``orientation = leftHanded``: every face is reversed, so the refined
  triangles and normals face out like a right-handed mesh's.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from semantics_cli.model.subdiv import facevarying
from semantics_cli.model.subdiv.limit import Limit
from semantics_cli.model.subdiv.refine import CATMARK, LOOP, SCHEMES, refine
from semantics_cli.model.subdiv.sparse import Stencils, unique_rows
from semantics_cli.model.subdiv.topology import Level

__all__ = [
    "BOUNDARY_RULES",
    "FVAR_RULES",
    "INFINITELY_SHARP",
    "TRIANGLE_RULES",
    "Refinement",
    "SubdivTags",
    "SubdivisionSurface",
]

#: Sharpness at and above which a crease or corner is infinitely sharp.
INFINITELY_SHARP = 10.0
BOUNDARY_RULES = ("none", "edgeOnly", "edgeAndCorner")
FVAR_RULES = ("none", "cornersOnly", "cornersPlus1", "cornersPlus2", "boundaries", "all")
TRIANGLE_RULES = ("catmullClark", "smooth")


def _ints(a) -> np.ndarray:
    return np.zeros(0, np.int64) if a is None else np.asarray(a, dtype=np.int64).reshape(-1)


def _floats(a) -> np.ndarray:
    return np.zeros(0, np.float64) if a is None else np.asarray(a, dtype=np.float64).reshape(-1)


@dataclass(frozen=True)
class SubdivTags:
    """What a USD mesh says about its subdivision (UsdGeom.Mesh attribute names in brackets).

    Attributes
    ----------
    scheme : str
        ``catmullClark`` or ``loop`` [subdivisionScheme].
    interpolate_boundary : str
        One of :data:`BOUNDARY_RULES` [interpolateBoundary].
    fvar_linear : str
        One of :data:`FVAR_RULES` [faceVaryingLinearInterpolation].
    triangle_rule : str
        One of :data:`TRIANGLE_RULES` [triangleSubdivisionRule].
    crease_indices, crease_lengths : (n,) int, (r,) int
        Runs of vertex indices [creaseIndices, creaseLengths].
    crease_sharpnesses : (r,) or (edges,) float
        One per run or one per run edge [creaseSharpnesses].
    corner_indices : (m,) int
    corner_sharpnesses : (m,) float
    holes : (h,) int
        Face indices [holeIndices].
    """

    scheme: str = CATMARK
    interpolate_boundary: str = "edgeAndCorner"
    fvar_linear: str = "cornersPlus1"
    triangle_rule: str = "catmullClark"
    crease_indices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    crease_lengths: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    crease_sharpnesses: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))
    corner_indices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    corner_sharpnesses: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float64))
    holes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __post_init__(self) -> None:
        for name, fn in (("crease_indices", _ints), ("crease_lengths", _ints), ("crease_sharpnesses", _floats),
                         ("corner_indices", _ints), ("corner_sharpnesses", _floats), ("holes", _ints)):
            object.__setattr__(self, name, fn(getattr(self, name)))
        if self.scheme not in SCHEMES:
            raise ValueError(f"unknown subdivision scheme {self.scheme!r}")

    def digest(self) -> bytes:
        """Bytes that identify the tags (part of a topology's cache key)."""
        h = hashlib.sha1()
        for text in (self.scheme, self.interpolate_boundary, self.fvar_linear, self.triangle_rule):
            h.update(text.encode() + b"\0")
        for arr in (self.crease_indices, self.crease_lengths, self.crease_sharpnesses, self.corner_indices,
                    self.corner_sharpnesses, self.holes):
            h.update(np.ascontiguousarray(arr).tobytes() + b"|")
        return h.digest()


def topology_key(counts, indices, num_points: int, left_handed: bool, tags: SubdivTags, channels=()) -> bytes:
    """A digest of everything a :class:`SubdivisionSurface` depends on (not the points)."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(_ints(counts)).tobytes() + b"|")
    h.update(np.ascontiguousarray(_ints(indices)).tobytes() + b"|")
    h.update(f"{int(num_points)}:{bool(left_handed)}".encode())
    h.update(tags.digest())
    for ch in channels:
        h.update(b"fv" + np.ascontiguousarray(_ints(ch)).tobytes())
    return h.digest()


class SubdivisionSurface:
    """The analysed cage of one mesh (see the module docstring).

    Parameters
    ----------
    counts : (f,) int
        Authored vertices per face.
    indices : (c,) int
        Authored point of every face corner.
    num_points : int
    tags : SubdivTags
    left_handed : bool
        ``orientation = leftHanded``.
    face_varying : sequence of (c,) int
        For every face-varying primvar the refined vertices must be split for,
        the value index of every authored corner (its ``indices``, or
        :func:`~semantics_cli.model.subdiv.facevarying.welded_indices` of its
        values when unindexed).

    Attributes
    ----------
    warnings : list of str
        What cleaning and tags found (without the prim's name).
    """

    def __init__(self, counts, indices, num_points: int, tags: SubdivTags, left_handed: bool = False,
                 face_varying=()):
        self.tags = tags
        self.warnings: list[str] = []
        counts = _ints(counts)
        indices = _ints(indices)
        self.num_points = int(num_points)
        self.num_authored_faces = int(counts.size)
        self.authored_indices = indices
        counts, corner_src, face_src = self._clean(counts, indices, tags.scheme, left_handed)
        verts_authored = indices[corner_src]
        used, verts = np.unique(verts_authored, return_inverse=True)
        isolated = self.num_points - used.size
        if isolated:
            self.warnings.append(f"{isolated} isolated point(s) (used by no face) ignored")
        #: level-0 vertex -> authored point
        self.point_index = used
        #: level-0 corner -> authored corner; level-0 face -> authored face
        self.corner_src = corner_src
        self.face_src = face_src
        holes = np.zeros(counts.size, dtype=bool)
        authored_holes = tags.holes[(tags.holes >= 0) & (tags.holes < self.num_authored_faces)]
        is_hole = np.zeros(self.num_authored_faces, dtype=bool)
        is_hole[authored_holes] = True
        holes = is_hole[face_src]
        base = Level(counts, verts.reshape(-1), used.size, None, None, holes)
        self.base = self._sharpen(base, tags)
        self.channels = [facevarying.Channel(self.base, _ints(ch)[corner_src], tags) for ch in face_varying]
        self._refinements: dict[int, Refinement] = {}

    # ---------------------------------------------------------- cleaning
    def _clean(self, counts, indices, scheme: str, left_handed: bool):
        """Faces as lists of authored corners: merged repeats, dropped degenerates, reversed, triangulated."""
        nf = counts.size
        face = np.repeat(np.arange(nf, dtype=np.int64), counts)
        offsets = np.zeros(nf + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        corner = np.arange(indices.size, dtype=np.int64)
        pos = corner - offsets[face]
        nxt = np.where(pos == counts[face] - 1, offsets[face], corner + 1)
        dup = (indices == indices[nxt]) & (counts[face] > 1)
        keep_corner = ~dup
        merged = int(np.count_nonzero(dup))
        face_k = face[keep_corner]
        corner_k = corner[keep_corner]
        new_counts = np.bincount(face_k, minlength=nf)
        # a vertex used twice in one face (not consecutively): the face is dropped
        pair = face_k * np.int64(max(self.num_points, 1)) + indices[corner_k]
        uniq_pairs = np.unique(pair).size
        twice = np.zeros(nf, dtype=bool)
        if uniq_pairs != pair.size:
            srt = np.sort(pair)
            rep = srt[1:][srt[1:] == srt[:-1]]
            twice[np.unique(rep // np.int64(max(self.num_points, 1)))] = True
        good = (new_counts >= 3) & ~twice
        dropped = int(np.count_nonzero(~good & (counts > 0)))
        if merged:
            self.warnings.append(f"{merged} repeated consecutive face corner(s) merged")
        if dropped:
            self.warnings.append(f"{dropped} degenerate face(s) (fewer than 3 distinct vertices, or a vertex used "
                                 "twice) left out of the surface")
        sel = good[face_k]
        face_k, corner_k = face_k[sel], corner_k[sel]
        faces = np.flatnonzero(good)
        counts_g = new_counts[faces]
        if left_handed:  # (v0, v1, .., vn-1) -> (v0, vn-1, .., v1)
            starts = np.cumsum(counts_g) - counts_g
            local = np.arange(corner_k.size) - np.repeat(starts, counts_g)
            n_rep = np.repeat(counts_g, counts_g)
            flipped = np.where(local == 0, 0, n_rep - local)
            corner_k = corner_k[np.repeat(starts, counts_g) + flipped]
        if scheme == LOOP and (counts_g != 3).any():
            n_poly = int(np.count_nonzero(counts_g != 3))
            self.warnings.append(f"loop subdivision of {n_poly} face(s) that are not triangles: fan-triangulated first")
            starts = np.cumsum(counts_g) - counts_g
            per = counts_g - 2
            tri_face = np.repeat(np.arange(faces.size), per)
            j = np.arange(tri_face.size) - np.repeat(np.cumsum(per) - per, per)
            base = starts[tri_face]
            corner_k = np.stack([corner_k[base], corner_k[base + j + 1], corner_k[base + j + 2]], axis=1).reshape(-1)
            faces = faces[tri_face]
            counts_g = np.full(tri_face.size, 3, dtype=np.int64)
        return counts_g, corner_k, faces

    # ---------------------------------------------------------- sharpening
    def _sharpen(self, level: Level, tags: SubdivTags) -> Level:
        es = self._crease_sharpness(level, tags)
        vs = np.zeros(level.num_verts)
        corner_v = tags.corner_indices
        corner_s = tags.corner_sharpnesses
        if corner_v.size and corner_v.size != corner_s.size:
            self.warnings.append(f"{corner_v.size} cornerIndices but {corner_s.size} cornerSharpnesses: corners ignored")
        elif corner_v.size:
            lv = self._level_vertex(corner_v)
            ok = lv >= 0
            if not ok.all():
                self.warnings.append(f"{int(np.count_nonzero(~ok))} cornerIndices name no vertex of a face: ignored")
            np.maximum.at(vs, lv[ok], np.where(corner_s[ok] >= INFINITELY_SHARP, np.inf, np.maximum(corner_s[ok], 0)))
        boundary, nonmanifold = level.edge_boundary, level.edge_nonmanifold
        if nonmanifold.any():
            self.warnings.append(f"{int(np.count_nonzero(nonmanifold))} non-manifold edge(s) (more than two faces, "
                                 "or opposite windings): made infinitely sharp")
        holes = level.holes.copy()
        if tags.interpolate_boundary == "none":
            # a face touching a boundary vertex whose boundary edges are not all authored infinitely sharp: a hole
            soft = boundary & ~np.isinf(es)
            v_soft = np.zeros(level.num_verts, dtype=bool)
            v_soft[level.edge_verts[soft].reshape(-1)] = True
            holes |= np.bincount(level.corner_face, weights=v_soft[level.verts], minlength=level.num_faces) > 0
        es = np.where(boundary | nonmanifold, np.inf, es)
        nm_edges = np.bincount(level.edge_verts.reshape(-1), weights=np.repeat(nonmanifold, 2).astype(float),
                               minlength=level.num_verts)
        bd_edges = np.bincount(level.edge_verts.reshape(-1), weights=np.repeat(boundary, 2).astype(float),
                               minlength=level.num_verts)
        fans = level.topological_fans()
        used = level.vert_faces > 0
        nonmanifold_v = used & ((fans != 1) | (nm_edges > 0))
        nm_crease = (nm_edges == 2) & (bd_edges == 0) & (level.vert_faces > level.vert_edges)
        vs = np.where(nonmanifold_v & ~nm_crease, np.inf, vs)
        if tags.interpolate_boundary == "edgeAndCorner":
            corner = (level.vert_faces == 1) & (level.vert_edges == 2)
            vs = np.where(corner, np.inf, vs)
        return Level(level.counts, level.verts, level.num_verts, lambda _: es, vs, holes)

    def _level_vertex(self, points: np.ndarray) -> np.ndarray:
        """Level-0 vertex of authored point indices (-1 where no face uses the point)."""
        at = np.searchsorted(self.point_index, points)
        ok = (points >= 0) & (at < self.point_index.size)
        ok[ok] = self.point_index[at[ok]] == points[ok]
        return np.where(ok, at, -1)

    def _crease_sharpness(self, level: Level, tags: SubdivTags) -> np.ndarray:
        es = np.zeros(level.num_edges)
        idx, lengths, sharp = tags.crease_indices, tags.crease_lengths, tags.crease_sharpnesses
        if not lengths.size:
            return es
        if lengths.sum() != idx.size or (lengths < 2).any():
            self.warnings.append("creaseLengths do not fit creaseIndices (runs of >= 2 vertices): creases ignored")
            return es
        run = np.repeat(np.arange(lengths.size), lengths)
        starts = np.cumsum(lengths) - lengths
        pos = np.arange(idx.size) - starts[run]
        edge_first = np.flatnonzero(pos < lengths[run] - 1)  # each run vertex that starts an edge of the run
        n_edges = int(edge_first.size)
        if sharp.size == lengths.size:
            s = sharp[run[edge_first]]
        elif sharp.size == n_edges:
            s = sharp
        else:
            self.warnings.append(f"{sharp.size} creaseSharpnesses for {lengths.size} creases of {n_edges} edges: "
                                 "creases ignored")
            return es
        a = self._level_vertex(idx[edge_first])
        b = self._level_vertex(idx[edge_first + 1])
        ok = (a >= 0) & (b >= 0)
        keys = level.edge_key(np.maximum(a, 0), np.maximum(b, 0))
        at = np.searchsorted(level.edge_keys, keys)
        ok &= at < level.num_edges
        ok[ok] = level.edge_keys[at[ok]] == keys[ok]
        missing = int(np.count_nonzero(~ok))
        if missing:
            self.warnings.append(f"{missing} crease edge(s) are not edges of the mesh: ignored")
        s = np.where(s >= INFINITELY_SHARP, np.inf, np.maximum(s, 0.0))
        np.maximum.at(es, at[ok], s[ok])
        return es

    # --------------------------------------------------------- refinement
    def faces_at(self, level: int) -> int:
        """Faces of the refined surface at ``level`` (Catmull–Clark: quads after the first level)."""
        if level <= 0:
            return self.base.num_faces
        if self.tags.scheme == CATMARK:
            return self.base.num_corners * 4 ** (level - 1)
        return self.base.num_faces * 4**level

    def max_sharpness(self) -> float:
        """Largest finite crease or corner sharpness (0 if none): the levels a semi-sharp feature needs."""
        s = np.concatenate([self.base.edge_sharpness, self.base.vert_sharpness])
        s = s[np.isfinite(s)]
        return float(s.max()) if s.size else 0.0

    def edge_length(self, points: np.ndarray) -> float:
        """Root-mean-square length of the cage's edges for the authored ``points`` (v, 3) (0 for an empty cage)."""
        if not self.base.num_edges:
            return 0.0
        p = np.asarray(points, dtype=np.float64)[self.point_index]
        ev = self.base.edge_verts
        d = p[ev[:, 0]] - p[ev[:, 1]]
        return float(np.sqrt(np.mean(np.einsum("ij,ij->i", d, d))))

    def refined(self, level: int) -> Refinement:
        """The :class:`Refinement` at ``level`` >= 1 (built on first use, then kept)."""
        level = int(level)
        if level < 1:
            raise ValueError("subdivision level must be >= 1 (level 0 is the cage itself)")
        if level not in self._refinements:
            self._refinements[level] = Refinement(self, level)
        return self._refinements[level]

    @property
    def nbytes(self) -> int:
        """Memory the refinements built so far hold."""
        return int(sum(r.nbytes for r in self._refinements.values()))

    def drop(self, level: int) -> None:
        """Forget the refinement at ``level`` (a cache evicting it)."""
        self._refinements.pop(int(level), None)


class Refinement:
    """One mesh refined ``level`` times and pushed to the limit: stencils and triangles, built once.

    Attributes
    ----------
    level : int
    triangles : (t, 3) int64
        Output-vertex indices, counter-clockwise seen from outside.
    tri_face : (t,) int64
        The authored face each triangle lies in.
    polygon_edges : (t, 3) bool
        Which triangle edges are edges of the refined faces (not the quad diagonals).
    num_vertices : int
        Output vertices: one per (refined vertex, normal fan, face-varying value).
    """

    def __init__(self, surface: SubdivisionSurface, level: int):
        self.surface = surface
        self.level = level
        scheme = surface.tags.scheme
        smooth_tris = surface.tags.triangle_rule == "smooth" and scheme == CATMARK
        lv = surface.base
        chain: list[Stencils] = []
        face_parent = np.arange(lv.num_faces, dtype=np.int64)
        for _ in range(level):  # levels
            lv, stencils, parent = refine(lv, scheme, smooth_tris)
            chain.append(stencils)
            face_parent = face_parent[parent]
        self.chain = chain
        self.final = lv
        self.limit = Limit(lv, scheme)
        fvar = [ch.refined(level, scheme, smooth_tris) for ch in surface.channels]
        # output vertices: one per (normal fan, face-varying value of every channel) of a drawn corner
        drawn = ~lv.holes
        corner_fan = self.limit.fans.corner_fan
        drawn_corner = np.flatnonzero(drawn[lv.corner_face])
        first, inverse = unique_rows([corner_fan[drawn_corner]] + [f.corner_values[drawn_corner] for f in fvar])
        corner_out = np.full(lv.num_corners, -1, dtype=np.int64)
        corner_out[drawn_corner] = inverse
        self.num_vertices = int(first.size)
        self._out_corner = drawn_corner[first]  # a corner of every output vertex
        self.out_fan = corner_fan[self._out_corner]
        self.out_vertex = self.limit.fans.vertex[self.out_fan]
        self._fvar = fvar
        faces = np.flatnonzero(drawn)
        corners = lv.offsets[faces]
        if scheme == CATMARK:  # quads (0, 1, 2), (0, 2, 3)
            q = corner_out[corners[:, None] + np.arange(4)]
            self.triangles = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
            self.tri_face = np.repeat(surface.face_src[face_parent[faces]], 2)
            edges = np.array([[True, True, False], [False, True, True]])
            self.polygon_edges = np.tile(edges, (faces.size, 1))
        else:
            self.triangles = corner_out[corners[:, None] + np.arange(3)]
            self.tri_face = surface.face_src[face_parent[faces]]
            self.polygon_edges = np.ones((faces.size, 3), dtype=bool)
        self._face_parent = face_parent
        self._drawn_faces = faces
        self._varying: list[Stencils] | None = None

    # ------------------------------------------------------------- per frame
    def refine_points(self, points: np.ndarray) -> np.ndarray:
        """The last level's points (not at the limit) from authored per-point data (n, ...)."""
        x = np.asarray(points, dtype=np.float64)[self.surface.point_index]
        for stencils in self.chain:  # levels
            x = stencils.apply(x)
        return x

    def evaluate(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Limit positions and unit limit normals of the output vertices from the authored points.

        Parameters
        ----------
        points : (n, 3) float64
            The cage's points (``num_points`` of them).

        Returns
        -------
        positions, normals : (num_vertices, 3) float64
        """
        last = self.refine_points(points)
        return self.limit.positions(last)[self.out_fan], self.limit.normals(last)[self.out_fan]

    def primvar(self, values: np.ndarray, interpolation: str, indices=None) -> np.ndarray:
        """A primvar refined with the surface, on the output vertices (or triangles, for ``uniform``).

        Parameters
        ----------
        values : (k, ...) array
            The primvar's values (flattened by ``indices`` when given, except for faceVarying).
        interpolation : str
            ``vertex`` (refined like the points and taken to the limit), ``varying``
            (bilinear), ``faceVarying`` (refined with the surface's
            ``faceVaryingLinearInterpolation`` and taken to the limit), ``uniform``
            (one value per authored face) or ``constant``.
        indices : (c,) int or None
            faceVarying: the value index of every authored corner (None: one
            value per corner, equal values around a point welded). The
            vertices are split for the channels given to the
            :class:`SubdivisionSurface`; an index array not among them gives
            each output vertex the value of one of its corners.

        Returns
        -------
        (num_vertices, ...) float64 for vertex / varying / faceVarying,
        (triangles, ...) for uniform, ``values`` for constant.
        """
        values = np.asarray(values, dtype=np.float64)
        s = self.surface
        if interpolation == "constant":
            return values
        if interpolation == "uniform":
            return values[self.tri_face]
        if interpolation == "vertex":
            last = self.refine_points(values)
            return self.limit.positions(last)[self.out_fan]
        if interpolation == "varying":
            x = values[s.point_index]
            for stencils in self._varying_chain():  # levels
                x = stencils.apply(x)
            return x[self.out_vertex]
        if interpolation == "faceVarying":
            if indices is None:  # unindexed: equal values around a point are welded (facevarying.welded_indices)
                idx = facevarying.welded_indices(values, s.authored_indices)
                welded = np.zeros((int(idx.max(initial=-1)) + 1, *values.shape[1:]))
                welded[idx] = values
                values = welded
            else:
                idx = _ints(indices)
            channel = None
            for ch, fv in zip(s.channels, self._fvar, strict=True):
                if ch.same_values(idx[s.corner_src]):
                    channel = fv
                    break
            if channel is None:
                ch = facevarying.Channel(s.base, idx[s.corner_src], s.tags)
                channel = ch.refined(self.level, s.tags.scheme, s.tags.triangle_rule == "smooth")
            per_value = channel.values(values)
            return per_value[channel.corner_values[self._out_corner]]
        raise ValueError(f"unknown primvar interpolation {interpolation!r}")

    def _varying_chain(self) -> list[Stencils]:
        """Bilinear stencils (every edge and vertex infinitely sharp), built on first use."""
        if self._varying is None:
            base = self.surface.base
            lv = Level(base.counts, base.verts, base.num_verts, lambda lvl: np.full(lvl.num_edges, np.inf),
                       np.full(base.num_verts, np.inf), base.holes)
            chain = []
            for _ in range(self.level):  # levels
                lv, stencils, _ = refine(lv, self.surface.tags.scheme)
                chain.append(stencils)
            self._varying = chain
        return self._varying

    @property
    def nbytes(self) -> int:
        """Memory the stencils hold (what the cap on refined faces bounds)."""
        total = sum(s.nbytes for s in self.chain)
        total += self.limit.position.nbytes + self.limit.tan1.nbytes + self.limit.tan2.nbytes
        total += self.triangles.nbytes + self.out_vertex.nbytes + self.out_fan.nbytes
        return int(total)
