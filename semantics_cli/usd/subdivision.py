"""Subdivision meshes read from USD and refined to the limit (the maths is :mod:`semantics_cli.model.subdiv`).

Owns what a ``UsdGeom.Mesh`` with ``subdivisionScheme`` catmullClark or loop
(catmullClark is USD's fallback, so an unauthored scheme counts) becomes at a
given level: :class:`SubdivisionReader` reads the cage (points, topology,
``creaseIndices/creaseLengths/creaseSharpnesses``, ``cornerIndices/
cornerSharpnesses``, ``holeIndices``, ``interpolateBoundary``,
``faceVaryingLinearInterpolation``, ``triangleSubdivisionRule``,
``orientation`` and the index arrays of every face-varying primvar but the
normals) into a :class:`Cage`, and turns a cage and a level into the
:class:`~semantics_cli.usd.geometry.Local` the rest of the reader places:
limit positions, limit normals, the refined quads (Loop: triangles) split into
triangles, the refined faces' edges as polygon edges, and the
:class:`~semantics_cli.model.subdiv.Refinement` itself in ``Local.subdivision``
so any primvar the mesh carries can be refined the same way —
:func:`refined_primvar` takes a ``UsdGeom.Primvar`` as it is authored::

    st = refined_primvar(local, UsdGeom.PrimvarsAPI(prim).GetPrimvar("st"), tc)  # (len(local.points), 2)
    local.subdivision.primvar(values, "faceVarying", indices)   # the same from arrays
    local.subdivision.primvar(colors, "vertex")

The refined vertices are split wherever a face-varying primvar of the mesh
has a seam (every authored faceVarying primvar but the normals is read for
that when the cage is), so a seam's two sides keep their own values.
Face-varying values are refined with the mesh's
``faceVaryingLinearInterpolation`` and taken to the limit like the points;
``varying`` primvars are interpolated bilinearly, ``vertex`` ones like the
points, ``uniform`` ones come out per triangle, ``constant`` ones unchanged.

Which level a prim gets in a frame is decided by the stage facade with
:func:`semantics_cli.model.subdiv.levels.choose_level`. Level 0 is the cage,
read by :class:`~semantics_cli.usd.geometry.GprimReader` as a polygon mesh
(with smooth normals), as before subdivision was supported.

Topology is refined once: surfaces are cached by a digest of everything but
the points (topology, tags, face-varying indices), least recently used first
out past :data:`CACHE_BYTES`; per frame only the points go through the
stencils. Authored normals are ignored on subdivision surfaces (the limit
surface defines them, as in Hydra).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from pxr import UsdGeom  # the package __init__ registered our plugin first

from semantics_cli.model import mesh as meshlib
from semantics_cli.usd.geometry import Local, points_at
from semantics_cli.usd.primvars import material_subsets

if TYPE_CHECKING:  # the refinement modules load with the first subdivision mesh read (a plain stage never needs them)
    from semantics_cli.model.subdiv import SubdivisionSurface, SubdivTags

__all__ = [
    "CACHE_BYTES",
    "SMOOTH_SCHEMES",
    "SUBDIV_ATTRS",
    "Cage",
    "SubdivisionReader",
    "is_subdivision",
    "local_limit_points",
    "refined_primvar",
]

SMOOTH_SCHEMES = ("catmullClark", "loop")
#: Attributes besides the mesh's own that a cage is read from (whether it may vary).
SUBDIV_ATTRS = (
    "creaseIndices",
    "creaseLengths",
    "creaseSharpnesses",
    "cornerIndices",
    "cornerSharpnesses",
    "interpolateBoundary",
    "faceVaryingLinearInterpolation",
    "triangleSubdivisionRule",
)
#: Refined topology kept across frames (stencils of every cached surface and level).
CACHE_BYTES = 1536 << 20


def is_subdivision(prim) -> bool:
    """A ``UsdGeom.Mesh`` whose ``subdivisionScheme`` (fallback catmullClark) is catmullClark or loop."""
    return bool(prim.IsA(UsdGeom.Mesh)) and UsdGeom.Mesh(prim).GetSubdivisionSchemeAttr().Get() in SMOOTH_SCHEMES


@dataclass
class Cage:
    """The control cage of one subdivision mesh at one time code."""

    points: np.ndarray  # (n, 3) float64, authored
    surface: SubdivisionSurface
    bounds: np.ndarray  # (2, 3) local bounds of the points faces use
    edge: float  # root-mean-square cage edge length (local space)


def _token(attr, allowed: tuple[str, ...], default: str, tc, name: str, notes: list[str]) -> str:
    value = attr.Get(tc) if attr else None
    if value is None:
        return default
    if str(value) not in allowed:
        notes.append(f"{name}: {attr.GetName()} = {value!r} is not one of {', '.join(allowed)}: {default} used")
        return default
    return str(value)


class SubdivisionReader:
    """Reads cages and refines them (see the module docstring).

    Attributes
    ----------
    seconds : float
        Time spent refining (building stencils and evaluating points) since the last :meth:`take_seconds`.
    """

    def __init__(self, cache_bytes: int = CACHE_BYTES):
        self.cache_bytes = int(cache_bytes)
        self._surfaces: OrderedDict[bytes, SubdivisionSurface] = OrderedDict()
        self.seconds = 0.0

    def take_seconds(self) -> float:
        """The refinement time accumulated since the last call (and reset it)."""
        s, self.seconds = self.seconds, 0.0
        return s

    # -------------------------------------------------------------- cage
    def cage(self, prim, name: str, tc, points=None) -> tuple[Cage | None, list[str]]:
        """The cage of a subdivision mesh at ``tc``; None (with the reason) when it cannot be used.

        ``points``: the cage's points when not the authored ones (a skinned mesh's deformed points); else
        ``ComputePointsAtTime`` (velocities and accelerations applied), as for polygon meshes.
        """
        mesh = UsdGeom.Mesh(prim)
        points = points_at(mesh, tc) if points is None else points
        counts = mesh.GetFaceVertexCountsAttr().Get(tc)
        indices = mesh.GetFaceVertexIndicesAttr().Get(tc)
        if points is None or counts is None or indices is None:
            return None, [f"{name}: empty mesh (no points or faces): skipped"]
        try:
            points = np.asarray(points, dtype=np.float64)
            counts = np.asarray(counts, dtype=np.int64).reshape(-1)
            indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        except (TypeError, ValueError):
            return None, [f"{name}: points or face arrays of an unusable type: skipped"]
        if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0 or counts.size == 0:
            return None, [f"{name}: empty mesh (no points or faces): skipped"]
        holes = mesh.GetHoleIndicesAttr().Get(tc)
        holes = np.asarray(holes, dtype=np.int64).reshape(-1) if holes is not None else np.zeros(0, np.int64)
        problem = meshlib.validate_topology(counts, indices, points.shape[0], holes)
        if problem is not None:
            return None, [f"{name}: invalid topology ({problem}): skipped"]
        if not np.isfinite(points[np.unique(indices)]).all():
            return None, [f"{name}: non-finite point positions: skipped"]
        from semantics_cli.model.subdiv import SubdivisionSurface
        from semantics_cli.model.subdiv.surface import topology_key

        notes: list[str] = []
        tags = self._tags(mesh, tc, name, holes, notes)
        left_handed = mesh.GetOrientationAttr().Get(tc) == UsdGeom.Tokens.leftHanded
        channels = self._face_varying(prim, tc, indices)
        key = topology_key(counts, indices, points.shape[0], left_handed, tags, channels)
        surface = self._surfaces.get(key)
        if surface is None:
            t0 = time.perf_counter()
            surface = SubdivisionSurface(counts, indices, points.shape[0], tags, left_handed, channels)
            self.seconds += time.perf_counter() - t0
            self._surfaces[key] = surface
        self._surfaces.move_to_end(key)
        notes.extend(f"{name}: {w}" for w in surface.warnings)
        if surface.base.num_faces == 0:
            return None, [*notes, f"{name}: no faces left to subdivide: skipped"]
        used = points[surface.point_index]
        bounds = np.stack([used.min(axis=0), used.max(axis=0)])
        return Cage(points, surface, bounds, surface.edge_length(points)), notes

    @staticmethod
    def _tags(mesh, tc, name: str, holes: np.ndarray, notes: list[str]) -> SubdivTags:
        from semantics_cli.model.subdiv import SubdivTags
        from semantics_cli.model.subdiv.surface import BOUNDARY_RULES, FVAR_RULES, TRIANGLE_RULES

        def arr(attr, dtype):
            value = attr.Get(tc) if attr else None
            return np.zeros(0, dtype) if value is None else np.asarray(value, dtype=dtype).reshape(-1)

        return SubdivTags(
            scheme=str(mesh.GetSubdivisionSchemeAttr().Get()),
            interpolate_boundary=_token(mesh.GetInterpolateBoundaryAttr(), BOUNDARY_RULES, "edgeAndCorner", tc,
                                        name, notes),
            fvar_linear=_token(mesh.GetFaceVaryingLinearInterpolationAttr(), FVAR_RULES, "cornersPlus1", tc, name,
                               notes),
            triangle_rule=_token(mesh.GetTriangleSubdivisionRuleAttr(), TRIANGLE_RULES, "catmullClark", tc, name,
                                 notes),
            crease_indices=arr(mesh.GetCreaseIndicesAttr(), np.int64),
            crease_lengths=arr(mesh.GetCreaseLengthsAttr(), np.int64),
            crease_sharpnesses=arr(mesh.GetCreaseSharpnessesAttr(), np.float64),
            corner_indices=arr(mesh.GetCornerIndicesAttr(), np.int64),
            corner_sharpnesses=arr(mesh.GetCornerSharpnessesAttr(), np.float64),
            holes=holes,
        )

    @staticmethod
    def _face_varying(prim, tc, face_points: np.ndarray) -> list[np.ndarray]:
        """Per face-varying primvar (normals excepted), the value index of every corner, in name order."""
        from semantics_cli.model.subdiv.facevarying import welded_indices

        corners = face_points.size
        out = []
        for pv in sorted(UsdGeom.PrimvarsAPI(prim).GetPrimvars(), key=lambda p: p.GetPrimvarName()):  # primvars
            if pv.GetInterpolation() != UsdGeom.Tokens.faceVarying or pv.GetPrimvarName() == "normals":
                continue
            if not pv.HasAuthoredValue():
                continue
            if pv.IsIndexed():
                idx = pv.GetIndices(tc)
                idx = np.asarray(idx, dtype=np.int64).reshape(-1) if idx is not None else np.zeros(0, np.int64)
                if idx.size == corners and (idx >= 0).all():
                    out.append(idx)
            else:  # unindexed: equal values around a point welded (what the refinement's primvar() does too)
                values = pv.Get(tc)
                if values is None or len(values) != corners:
                    continue
                try:
                    arr = np.asarray(values, dtype=np.float64)
                except (TypeError, ValueError):
                    continue
                out.append(welded_indices(arr, face_points))
        return out

    # ------------------------------------------------------------ refining
    def refine(self, cage: Cage, level: int):
        """``(points, triangles, normals, polygon_edges, refinement)`` of ``cage`` at ``level`` >= 1."""
        t0 = time.perf_counter()
        refinement = cage.surface.refined(level)
        points, normals = refinement.evaluate(cage.points)
        self.seconds += time.perf_counter() - t0
        self._trim()
        return points, refinement.triangles, normals, refinement.polygon_edges, refinement

    def local(self, cage: Cage, level: int) -> Local:
        """``cage`` at ``level`` >= 1 as the :class:`~semantics_cli.usd.geometry.Local` the stage places."""
        points, tris, normals, edges, refinement = self.refine(cage, level)
        return Local(points, tris, normals, edges, subdivision=refinement)

    def _trim(self) -> None:
        """Drop least recently used refinements past the byte budget (the newest is always kept)."""
        sizes = {k: s.nbytes for k, s in self._surfaces.items()}
        total = sum(sizes.values())
        for key in list(self._surfaces)[:-1]:  # oldest first
            if total <= self.cache_bytes:
                break
            total -= sizes[key]
            del self._surfaces[key]


def refined_primvar(local: Local, primvar, tc) -> np.ndarray | None:
    """A primvar of a refined subdivision mesh on ``local``'s layout, or None when it does not fit the mesh.

    Parameters
    ----------
    local : Local
        A mesh refined by :meth:`SubdivisionReader.local` (``local.subdivision`` set).
    primvar : UsdGeom.Primvar
        Any primvar of the same mesh (indexed or not).
    tc : Usd.TimeCode

    Returns
    -------
    (len(local.points), ...) float64 for vertex, varying and faceVarying primvars, (triangles, ...) for
    uniform, the values for constant; None when the primvar is unauthored, not numeric, or its size does
    not match its interpolation.
    """
    refinement = local.subdivision
    if refinement is None or not primvar or not primvar.HasAuthoredValue():
        return None
    surface = refinement.surface
    interp = str(primvar.GetInterpolation())
    try:
        if interp == UsdGeom.Tokens.faceVarying:
            values = np.asarray(primvar.Get(tc), dtype=np.float64)
            corners = surface.authored_indices.size
            if primvar.IsIndexed():
                idx = np.asarray(primvar.GetIndices(tc), dtype=np.int64).reshape(-1)
                if idx.size != corners or (idx.size and (idx.min() < 0 or idx.max() >= values.shape[0])):
                    return None
                return refinement.primvar(values, "faceVarying", idx)
            return refinement.primvar(values, "faceVarying") if values.shape[0] == corners else None
        values = np.asarray(primvar.ComputeFlattened(tc), dtype=np.float64)
    except (TypeError, ValueError):
        return None
    want = {UsdGeom.Tokens.vertex: surface.num_points, UsdGeom.Tokens.varying: surface.num_points,
            UsdGeom.Tokens.uniform: surface.num_authored_faces}.get(interp)
    if interp == UsdGeom.Tokens.constant:
        return refinement.primvar(values, "constant")
    if want is None or values.ndim == 0 or values.shape[0] != want:
        return None
    return refinement.primvar(values, interp)


def refined_primvars(local: Local, prim, names, tc, shown: str) -> tuple[Local, list[str]]:
    """``local`` (a refined mesh) with the primvars ``names`` the materials read, and its materialBind subsets.

    The same per-corner layout as a polygonal mesh's (:func:`semantics_cli.usd.primvars.read_primvars`):
    vertex, varying and face-varying primvars refined with the surface (face-varying ones with the mesh's
    ``faceVaryingLinearInterpolation``, the refined vertices split at their seams) index the refined
    points; uniform ones follow the authored face each refined triangle lies in; constant ones (also when
    inherited from an ancestor) are one row for every corner. Returns the warnings of primvars that do not
    fit the mesh.
    """
    refinement = local.subdivision
    t = local.triangles.shape[0]
    api = UsdGeom.PrimvarsAPI(prim)
    out: dict = {}
    notes: list[str] = []
    for name in names:  # loop over the primvars the materials read (a handful)
        pv = api.GetPrimvar(name)
        if not (pv and pv.HasValue()):
            pv = api.FindPrimvarWithInheritance(name)
            if not (pv and pv.HasValue()) or pv.GetInterpolation() != UsdGeom.Tokens.constant:
                continue
        if pv.GetElementSize() > 1:
            notes.append(f"{shown}: primvars:{name} has elementSize {pv.GetElementSize()}: not read")
            continue
        interp = str(pv.GetInterpolation())
        if interp == UsdGeom.Tokens.constant:
            try:
                values = np.asarray(pv.Get(tc), dtype=np.float64).reshape(1, -1)
            except (TypeError, ValueError):
                values = None
            rows = np.zeros((t, 3), np.int64)
        else:
            values = refined_primvar(local, pv, tc)
            if values is not None:
                values = values.reshape(values.shape[0], -1)
            rows = (np.repeat(np.arange(t), 3).reshape(t, 3) if interp == UsdGeom.Tokens.uniform
                    else local.triangles)
        if values is None or not 1 <= values.shape[1] <= 4 or values.shape[0] == 0:
            notes.append(f"{shown}: primvars:{name} ({interp}) does not fit the subdivision mesh: not read")
            continue
        out[name] = (values.astype(np.float32), rows.astype(np.int32))
    tri_subset, subsets = material_subsets(prim, refinement.surface.num_authored_faces, refinement.tri_face, tc)
    return replace(local, primvars=out, tri_subset=tri_subset, subsets=subsets), notes


def local_limit_points(path, prim_path: str, time: float, level: int) -> np.ndarray:
    """The limit points of one subdivision mesh of the USD file ``path`` refined ``level`` times, in its local space.

    Raises
    ------
    ValueError
        The prim is not a usable subdivision mesh.
    """
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not is_subdivision(prim):
        raise ValueError(f"{prim_path} is not a subdivision mesh of {path}")
    reader = SubdivisionReader()
    cage, notes = reader.cage(prim, prim_path, Usd.TimeCode(float(time)))
    if cage is None:
        raise ValueError("; ".join(notes))
    return reader.refine(cage, int(level))[0]
