"""Gprims read into numpy arrays: local-space triangles, then placed in world space.

Owns what one renderable prim's geometry becomes. :class:`GprimReader` reads a
``UsdGeom.Mesh`` or an implicit gprim (Sphere, Cube, Cylinder, Cone, Capsule,
Plane, Cylinder_1, Capsule_1, tessellated with :mod:`semantics_cli.model.mesh`
at the reader's :class:`~semantics_cli.model.mesh.Tessellation`) into a
:class:`Local` at one time code; :func:`place_copies` puts a ``Local`` at the
world transforms of its copies (a :class:`Placed`). Which prims are read, and
how often, is decided by :mod:`semantics_cli.usd.traversal` and the facade
:mod:`semantics_cli.usd.stage`.

Geometry
--------
* Meshes are fan-triangulated (:func:`semantics_cli.model.mesh.triangulate`), hole
  faces dropped. ``orientation = leftHanded`` and a world transform with a
  negative determinant each flip the winding (both: no flip), so output
  triangles are always counter-clockwise from the outside.
* Subdivision surfaces (``subdivisionScheme`` catmullClark / loop, which is
  also the fallback when unauthored) are refined to their limit surface by
  :mod:`semantics_cli.usd.subdivision` at the level the stage facade chooses;
  this reader reads them only at level 0, as their **control cage** (fan
  triangulated, normals smooth everywhere), which ``--subdivision-level 0`` asks for.
* Invalid topology, non-finite points (on any point a face uses) and empty
  meshes are skipped with a warning naming the prim, listed in
  ``FrameScene.warnings`` of every frame it affects and in
  :attr:`StageScene.warnings <semantics_cli.usd.stage.StageScene>`.
* Shading normals: authored ``primvars:normals`` (else ``normals``) are used.
  ``vertex``/``varying`` normals stay per point; ``faceVarying`` and
  ``uniform`` normals split the mesh per face corner (positions duplicated,
  so the triangles are unchanged but vertices are not shared across faces);
  ``constant`` is broadcast. A size that does not match the interpolation is
  ignored with a warning. Without authored normals, normals are
  corner-angle weighted and split at edges sharper than
  ``Tessellation.crease_angle`` (:func:`semantics_cli.model.mesh.crease_normals`;
  subdivision cages: never split), so ``FrameScene.vertices`` may hold copies
  of one point. Normals go to world space with the inverse transpose.
* Primvars: the names the reader is given (those the stage's materials read,
  and ``displayColor`` / ``displayOpacity``) are read per triangle corner
  (:class:`~semantics_cli.model.textures.Primvar` layout: a value table per
  source, shared by its copies, and a row per corner). Constant, uniform,
  vertex, varying and faceVarying interpolation, indexed or not; a primvar
  inherited from an ancestor (``FindPrimvarWithInheritance``) counts for a
  constant one. One whose size does not fit its interpolation, or with
  ``elementSize`` > 1, is skipped with a warning. Implicit gprims carry their
  constant primvars only.
* GeomSubsets of the ``materialBind`` family (face subsets) are read per
  triangle (:attr:`Local.tri_subset`, naming :attr:`Local.subsets`); the stage
  binds their materials.
* Copies whose transform is not finite or scaled to zero are absent.
* Skinned prims (UsdSkel, :mod:`semantics_cli.usd.skinning`) are read from
  their deformed points and normals instead of the authored ones.
* Point motion: a point-based prim (mesh, BasisCurves, Points) with authored
  ``velocities`` or ``accelerations`` has its points computed by USD's
  ``UsdGeomPointBased.ComputePointsAtTime(t, t)`` (the positions sample at or
  before t moved by ``v dt + a dt^2 / 2``, dt in seconds: time codes /
  ``timeCodesPerSecond``; extrapolated past the last sample, as USD does;
  velocities of another size than the points are ignored with USD's warning),
  so such a prim moves even with a single positions sample
  (:func:`source_might_vary`).
* BasisCurves (:mod:`semantics_cli.usd.curves`) become tubes or ribbons and
  keep their curves for ``FrameScene.curves``; Points
  (:mod:`semantics_cli.usd.points`) become spheres of their widths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from pxr import UsdGeom  # the package __init__ registered our plugin first

from semantics_cli.model import instances
from semantics_cli.model import mesh as meshlib
from semantics_cli.model.subdiv.levels import SubdivisionOptions
from semantics_cli.usd.curves import CURVES_ATTRS, LocalCurves, place_curves, read_basis_curves
from semantics_cli.usd.points import POINTS_ATTRS, read_points
from semantics_cli.usd.primvars import Topology as _Topology
from semantics_cli.usd.primvars import material_subsets as _material_subsets
from semantics_cli.usd.primvars import place_primvars, read_primvars

__all__ = [
    "IDENTITY",
    "GprimReader",
    "Local",
    "Placed",
    "gf_to_np",
    "gprim_kind",
    "might_vary",
    "place_copies",
    "points_at",
    "source_attrs",
    "source_might_vary",
]

# implicit gprims: kind -> (schema class, attribute names in tessellator order)
_IMPLICIT_ATTRS = {
    "Sphere": ("radius",),
    "Cube": ("size",),
    "Cylinder": ("radius", "height", "axis"),
    "Cylinder_1": ("radiusBottom", "radiusTop", "height", "axis"),
    "Cone": ("radius", "height", "axis"),
    "Capsule": ("radius", "height", "axis"),
    "Capsule_1": ("radiusBottom", "radiusTop", "height", "axis"),
    "Plane": ("width", "length", "axis"),
}
# schemas missing from an older usd-core (Plane, the _1 variants) are left out
IMPLICIT = {
    kind: (getattr(UsdGeom, kind), names) for kind, names in _IMPLICIT_ATTRS.items() if hasattr(UsdGeom, kind)
}
#: gprim kinds whose points are a points attribute (velocities and skinning apply)
POINT_BASED_KINDS = ("Mesh", "BasisCurves", "Points")
MESH_ATTRS = (
    "points",
    "faceVertexCounts",
    "faceVertexIndices",
    "holeIndices",
    "orientation",
    "normals",
    "primvars:normals",
    "primvars:normals:indices",
    "velocities",
    "accelerations",
)
_SMOOTH_SCHEMES = ("catmullClark", "loop")
_IMPLICIT_CACHE_SIZE = 256


def subdivision_warning(prims, names, options: SubdivisionOptions | None = None) -> list[str]:
    """One line for the stage's subdivision meshes, or none.

    Parameters
    ----------
    prims : sequence of Usd.Prim
        The prims whose geometry is read (each prototype once).
    names : sequence of str
        The path shown for each (its first object).
    options : SubdivisionOptions or None
        How they are refined (None or level 0: used as their control cage, not refined).
    """
    smooth = [n for p, n in zip(prims, names, strict=True)  # loop over source prims
              if p.IsA(UsdGeom.Mesh) and UsdGeom.Mesh(p).GetSubdivisionSchemeAttr().Get() in _SMOOTH_SCHEMES]
    if not smooth:
        return []
    more = f" and {len(smooth) - 1} more" if len(smooth) > 1 else ""
    what = f"{smooth[0]}{more}: subdivision meshes (subdivisionScheme catmullClark or loop, USD's default when unauthored)"
    if options is None or options.cage:
        return [f"{what} are used as their control cage, not refined (--subdivision-level 0); author "
                "subdivisionScheme = \"none\" on polygonal meshes"]
    cap = f"at most {options.max_faces} refined faces per prim"
    if options.automatic:
        how = (f"at a level chosen per prim and frame so refined edges span about {options.dicing_rate:g} px "
               f"on screen (levels 1..{options.max_level}, {cap})")
    else:
        how = f"at level {options.level} ({cap})"
    return [f"{what} are refined to their limit surface {how}: flat triangles between limit points, limit normals"]


def gf_to_np(m) -> np.ndarray:
    """USD row-vector Gf.Matrix4d -> (4, 4) float64 acting on column vectors."""
    return np.array(m, dtype=np.float64).T


IDENTITY = np.eye(4)


def might_vary(prim, names) -> bool:
    """Whether any of the attributes ``names`` of ``prim`` might have time samples (or a varying value)."""
    for name in names:
        attr = prim.GetAttribute(name)
        if attr and attr.ValueMightBeTimeVarying():
            return True
    return False


def gprim_kind(prim) -> str | None:
    """``"Mesh"``, an implicit gprim's type name, ``"BasisCurves"``, ``"Points"``, or None for a prim this
    reader does not render."""
    if prim.IsA(UsdGeom.Mesh):
        return "Mesh"
    if prim.IsA(UsdGeom.BasisCurves):
        return "BasisCurves"
    if prim.IsA(UsdGeom.Points):
        return "Points"
    for kind, (cls, _) in IMPLICIT.items():
        if prim.IsA(cls):
            return kind
    return None


def source_attrs(kind: str) -> tuple[str, ...]:
    """Names of the attributes a gprim of ``kind`` is read from (whether its geometry may vary)."""
    if kind == "BasisCurves":
        return CURVES_ATTRS
    if kind == "Points":
        return POINTS_ATTRS
    return MESH_ATTRS if kind == "Mesh" else IMPLICIT[kind][1]


def source_might_vary(prim, kind: str) -> bool:
    """Whether the geometry of a gprim of ``kind`` may differ between time codes.

    Any of its attributes (:func:`source_attrs`) may vary, or a point-based prim
    has point motion (``velocities``/``accelerations``) beside time-sampled
    points, which USD extrapolates from a single sample (see :func:`points_at`).
    """
    if might_vary(prim, source_attrs(kind)):
        return True
    if kind not in POINT_BASED_KINDS:
        return False
    return _has_point_motion(prim) and prim.GetAttribute("points").GetNumTimeSamples() > 0


def _has_point_motion(prim) -> bool:
    for name in ("velocities", "accelerations"):
        attr = prim.GetAttribute(name)
        if attr and attr.HasAuthoredValue():
            return True
    return False


def points_at(mesh, tc):
    """A point-based prim's points at ``tc`` (``mesh``: its UsdGeom schema object, a Mesh, BasisCurves or
    Points), its velocities and accelerations applied (``ComputePointsAtTime(tc, tc)``)."""
    if _has_point_motion(mesh.GetPrim()):
        points = mesh.ComputePointsAtTime(tc, tc)
        if points is not None and len(points):
            return points
    return mesh.GetPointsAttr().Get(tc)


def polygon_edge_mask(corner_points: np.ndarray, face_of_tri: np.ndarray) -> np.ndarray:
    """(t, 3) bool: which triangle edges are authored polygon edges.

    An edge of a fan-triangulated face is a diagonal exactly when another
    triangle of the same face shares it; authored edges appear once per face.

    Parameters
    ----------
    corner_points : (t, 3) int64
        Authored point index of every triangle corner.
    face_of_tri : (t,) int64
        Authored face of every triangle.
    """
    a = corner_points
    b = np.roll(corner_points, -1, axis=1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keys = np.stack([np.repeat(face_of_tri, 3), lo.reshape(-1), hi.reshape(-1)], axis=1)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    return (counts[inverse.reshape(-1)] == 1).reshape(-1, 3)


@dataclass
class Local:
    """Local-space render geometry of one source prim at one time."""

    points: np.ndarray  # (v, 3) float64
    triangles: np.ndarray  # (t, 3) int64, counter-clockwise (leftHanded already flipped)
    normals: np.ndarray  # (v, 3) float64 unit
    # (t, 3) bool: edge e (corner e -> corner e+1) is an authored polygon edge, not a fan diagonal
    polygon_edges: np.ndarray | None = None
    curves: LocalCurves | None = None  # BasisCurves: the curves the triangles tessellate
    # name -> ((m, d) float32 values, (t, 3) int32 rows per triangle corner)
    primvars: dict = field(default_factory=dict)
    # (t,) int32: index into ``subsets`` of the materialBind GeomSubset holding each triangle, -1 for none
    tri_subset: np.ndarray | None = None
    subsets: tuple[str, ...] = ()  # names of those GeomSubset prims (children of the gprim)
    # subdivision surfaces refined to the limit: the Refinement (``.primvar(values, interpolation, indices)``
    # refines any primvar onto ``points``' layout); None for polygons, implicit gprims and cages
    subdivision: object | None = None


@dataclass
class Placed:
    """World-space copies of one :class:`Local` at one time (see :func:`place_copies`)."""

    vertices: np.ndarray  # (n, 3)
    triangles: np.ndarray  # (t, 3) indices into this group's vertices
    tri_object: np.ndarray  # (t,) int32 global object index
    normals: np.ndarray  # (n, 3)
    mats: np.ndarray  # (count, 4, 4)
    present: np.ndarray  # (count,) bool
    bounds: np.ndarray  # (count, 2, 3)
    warnings: list[str] = field(default_factory=list)
    edge_mask: np.ndarray | None = None  # (t, 3) bool, aligned with triangles
    curves: list = field(default_factory=list)  # CurveSets in world space: then every triangle tessellates them
    primvars: dict = field(default_factory=dict)  # name -> (values (m, d) float32, corner rows (t, 3) int32)
    tri_subset: np.ndarray | None = None  # (t,) int32, aligned with triangles (see Local)
    subsets: tuple[str, ...] = ()  # the names ``tri_subset`` indexes (see Local)
    #: instanced copies (``place_copies(..., instanced=True)``): the local geometry they share and the
    #: object of each present copy; the soup above is then empty
    prototype: Local | None = None
    copy_object: np.ndarray | None = None


class GprimReader:
    """Reads gprims into :class:`Local` geometry at one tessellation.

    Equal implicit gprims (same kind and dimensions) share one tessellation
    (a small cache, emptied when full).
    """

    def __init__(self, tessellation: meshlib.Tessellation, primvar_names=()):
        self.tessellation = tessellation
        #: the primvars read per corner (see the module docstring)
        self.primvar_names: tuple[str, ...] = tuple(dict.fromkeys(primvar_names))
        self._implicit_cache: dict[tuple, Local] = {}
        # skinned meshes are read every frame with their topology unchanged: its triangulation is kept
        self._topology_cache: dict[str, tuple] = {}

    def read(self, prim, kind: str, name: str, tc, deformed=None) -> tuple[Local | None, str | None]:
        """Local geometry of ``prim`` (a gprim of :func:`gprim_kind` ``kind``) at time code ``tc``.

        Returns ``(local, warning)``: ``local`` is None when the prim is skipped
        (``warning`` says why, naming it ``name``); a warning may also come
        with geometry (e.g. authored normals that do not fit). ``deformed``
        (a :class:`semantics_cli.usd.skinning.Deformed`) replaces a point-based
        prim's authored points and normals (skinning).
        """
        if kind == "Mesh":
            return self._read_mesh(prim, name, tc, deformed)
        if kind in ("BasisCurves", "Points"):
            points = points_at(UsdGeom.PointBased(prim), tc) if deformed is None else deformed.points
        if kind == "BasisCurves":
            geometry, warning = read_basis_curves(prim, name, tc, self.tessellation.curve_tolerance, points,
                                                  deformed)
            if geometry is None:
                return None, warning
            local = Local(geometry.vertices, geometry.triangles, geometry.normals, geometry.edge_mask,
                          geometry.curves)
        elif kind == "Points":
            geometry, warning = read_points(prim, name, tc, self.tessellation, points)
            if geometry is None:
                return None, warning
            local = Local(*geometry)
        else:
            local, warning = self._read_implicit(prim, kind, name, tc)
        if local is not None and self.primvar_names:
            primvars, notes = read_primvars(prim, self.primvar_names, tc, None, name, local.triangles.shape[0])
            if primvars:
                local = replace(local, primvars=primvars)
            warning = warning or (notes[0] if notes else None)
        return local, warning

    def _read_mesh(self, prim, name: str, tc, deformed=None) -> tuple[Local | None, str | None]:
        mesh = UsdGeom.Mesh(prim)
        points = points_at(mesh, tc) if deformed is None else deformed.points
        counts = mesh.GetFaceVertexCountsAttr().Get(tc)
        indices = mesh.GetFaceVertexIndicesAttr().Get(tc)
        if points is None or counts is None or indices is None:
            return None, f"{name}: empty mesh (no points or faces): skipped"
        try:
            points = np.asarray(points, dtype=np.float64)
            counts = np.asarray(counts, dtype=np.int64).reshape(-1)
            indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        except (TypeError, ValueError):
            return None, f"{name}: points or face arrays of an unusable type: skipped"
        if points.ndim != 2 or points.shape[1] != 3:
            return None, f"{name}: its points do not hold 3-vectors (shape {points.shape}): skipped"
        if points.shape[0] == 0 or counts.size == 0:
            return None, f"{name}: empty mesh (no points or faces): skipped"
        holes = mesh.GetHoleIndicesAttr().Get(tc)
        holes = np.asarray(holes, dtype=np.int64).reshape(-1) if holes is not None else None
        problem = meshlib.validate_topology(counts, indices, points.shape[0], holes)
        if problem is not None:
            return None, f"{name}: invalid topology ({problem}): skipped"
        left_handed = mesh.GetOrientationAttr().Get(tc) == UsdGeom.Tokens.leftHanded
        topology_key = (counts.tobytes(), indices.tobytes(), None if holes is None else holes.tobytes(), left_handed)
        kept = self._topology_cache.get(str(prim.GetPath())) if deformed is not None else None
        if kept is not None and kept[0] == topology_key:
            corner_tris, polygon_edges, face_of_tri = kept[1], kept[2], kept[3]
        else:
            corner_tris, face_of_tri = meshlib.triangulate(counts, np.arange(indices.size), holes, left_handed)
            polygon_edges = polygon_edge_mask(indices[corner_tris], face_of_tri) if corner_tris.shape[0] else None
            if deformed is not None:
                self._topology_cache[str(prim.GetPath())] = (topology_key, corner_tris, polygon_edges, face_of_tri)
        if corner_tris.shape[0] == 0:
            return None, f"{name}: no triangles (every face is a hole or has fewer than 3 vertices): skipped"
        warning = None
        primvars: dict = {}
        if self.primvar_names:
            topology = _Topology(counts, indices, corner_tris, face_of_tri, points.shape[0])
            primvars, notes = read_primvars(prim, self.primvar_names, tc, topology, name)
            warning = notes[0] if notes else None
        tri_subset, subsets = _material_subsets(prim, counts.size, face_of_tri, tc)
        if deformed is None:
            normals, interp = self._authored_normals(mesh, tc)
        else:
            normals, interp = deformed.normals, deformed.normals_interpolation
        if normals is not None:
            n = normals.shape[0]
            if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and n == points.shape[0]:
                verts, tris = points, indices[corner_tris]
            elif interp == UsdGeom.Tokens.faceVarying and n == indices.size:
                verts, tris = points[indices], corner_tris
            elif interp == UsdGeom.Tokens.uniform and n == counts.size:
                verts, tris = points[indices], corner_tris
                normals = normals[np.repeat(np.arange(counts.size), counts)]
            elif interp == UsdGeom.Tokens.constant and n >= 1:
                verts, tris = points, indices[corner_tris]
                normals = np.broadcast_to(normals[:1], points.shape)
            else:
                warning = warning or f"{name}: {n} {interp} normals do not fit the mesh: normals computed instead"
                normals = None
        if normals is None:
            verts, tris = points, indices[corner_tris]
        # keep only the vertices triangles use
        used = np.unique(tris)
        remap = np.zeros(verts.shape[0], dtype=np.int64)
        remap[used] = np.arange(used.size)
        verts, tris = verts[used], remap[tris]
        if not np.isfinite(verts).all():
            return None, f"{name}: non-finite point positions: skipped"
        if normals is None:
            angle = (
                180.0
                if mesh.GetSubdivisionSchemeAttr().Get(tc) in _SMOOTH_SCHEMES
                else self.tessellation.crease_angle
            )
            verts, tris, vn, _ = meshlib.crease_normals(verts, tris, angle)
        else:
            vn = np.asarray(normals, dtype=np.float64)[used]
            length = np.linalg.norm(vn, axis=1)
            bad = ~(np.isfinite(length) & (length > 0))
            if bad.any():
                vn = np.where(bad[:, None], meshlib.vertex_normals(verts, tris), vn)
                length = np.linalg.norm(vn, axis=1)
            vn = vn / length[:, None]
        return Local(verts, tris, vn, polygon_edges, primvars=primvars, tri_subset=tri_subset, subsets=subsets), warning

    @staticmethod
    def _authored_normals(mesh, tc) -> tuple[np.ndarray | None, str]:
        primvar = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar("normals")
        if primvar and primvar.HasAuthoredValue():
            values = primvar.ComputeFlattened(tc)
            interp = primvar.GetInterpolation()
        else:
            attr = mesh.GetNormalsAttr()
            if not attr.HasAuthoredValue():
                return None, ""
            values = attr.Get(tc)
            interp = mesh.GetNormalsInterpolation()
        if values is None:
            return None, ""
        try:
            arr = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            return None, ""
        if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
            return None, ""  # not usable normals: computed from the geometry instead
        return arr, str(interp)

    def _read_implicit(self, prim, kind: str, name: str, tc) -> tuple[Local | None, str | None]:
        names = IMPLICIT[kind][1]
        values = [prim.GetAttribute(n).Get(tc) for n in names]
        dims = [float(v) if v is not None else float("nan") for v in values if not isinstance(v, str)]
        if not all(math.isfinite(d) and d >= 0.0 for d in dims):
            return None, f"{name}: {kind} dimensions {dims} are not finite and >= 0: skipped"
        key = (kind, *values)
        if key in self._implicit_cache:
            return self._implicit_cache[key], None
        try:
            points, tris = self._tessellate(kind, dims, values)
        except ValueError as exc:
            return None, f"{name}: {exc}: skipped"
        if not np.any(np.linalg.norm(meshlib.triangle_normals(points, tris, unit=False), axis=1) > 0):
            return None, f"{name}: {kind} has zero size: skipped"
        points, tris, normals, _ = meshlib.crease_normals(points, tris, self.tessellation.crease_angle)
        local = Local(points, tris, normals)
        if len(self._implicit_cache) >= _IMPLICIT_CACHE_SIZE:
            self._implicit_cache.clear()
        self._implicit_cache[key] = local
        return local, None

    def _tessellate(self, kind: str, dims: list[float], values: list) -> tuple[np.ndarray, np.ndarray]:
        t = self.tessellation
        if kind == "Sphere":
            points, tris = meshlib.tessellate_sphere(dims[0], t.slices, t.stacks)
        elif kind == "Cube":
            points, tris = meshlib.tessellate_cube(dims[0])
        elif kind == "Cylinder":
            points, tris = meshlib.tessellate_cylinder(dims[0], dims[0], dims[1], values[2], t.slices)
        elif kind == "Cylinder_1":
            points, tris = meshlib.tessellate_cylinder(dims[0], dims[1], dims[2], values[3], t.slices)
        elif kind == "Cone":
            points, tris = meshlib.tessellate_cone(dims[0], dims[1], values[2], t.slices)
        elif kind == "Capsule":
            points, tris = meshlib.tessellate_capsule(dims[0], dims[1], values[2], t.slices, t.stacks)
        elif kind == "Capsule_1":
            points, tris = meshlib.tessellate_capsule(
                dims[0], dims[2], values[3], t.slices, t.stacks, radius_top=dims[1]
            )
        else:
            points, tris = meshlib.tessellate_plane(dims[0], dims[1], values[2])
        return points, tris


def place_copies(
    local: Local | None, warning: str | None, mats, present, first: int, paths: list[str], time: float,
    instanced: bool = False,
) -> Placed:
    """World-space triangles of the copies of one ``local`` geometry (or, ``instanced``, their placements only).

    Parameters
    ----------
    local : Local or None
        The geometry (None: the prim was skipped, every copy is absent).
    warning : str or None
        The reader's warning, passed on in ``Placed.warnings``.
    mats : (count, 4, 4) float64
        Column-vector local-to-world transform of every copy.
    present : (count,) bool
        Copies shown at this time.
    first : int
        Object index of the first copy (copy ``i`` is object ``first + i``).
    paths : list of str
        Object path of every copy (named in warnings).
    time : float
        The time code (named in warnings).
    instanced : bool
        Leave the soup empty and return the shared ``local`` as ``Placed.prototype`` with the object of
        every present copy (``Placed.copy_object``); the bounds are the soup's all the same
        (:func:`semantics_cli.model.instances.copy_bounds`).
    """
    mats = np.asarray(mats, dtype=np.float64)
    present = np.array(present, dtype=bool)
    warnings = [warning] if warning else []
    if local is None:
        present[:] = False
    finite, lin, det = instances.linear_parts(mats)
    if (present & ~finite).any():
        bad = int(np.flatnonzero(present & ~finite)[0])
        warnings.append(f"{paths[bad]}: non-finite transform at time {time:g}: skipped")
    present &= finite & (np.abs(det) > 1e-300)  # zero scale (a common way to hide instances): absent
    idx = np.flatnonzero(present)
    bounds = np.full((len(paths), 2, 3), np.nan)
    if instanced and idx.size and local is not None:
        bounds[idx] = instances.copy_bounds(local.points, lin[idx], mats[idx, :3, 3])
        zero3 = np.zeros((0, 3))
        return Placed(zero3, np.zeros((0, 3), np.int64), np.zeros(0, np.int32), zero3, mats, present, bounds,
                      warnings, np.zeros((0, 3), dtype=bool), prototype=local, copy_object=(first + idx).astype(np.int32))
    if idx.size == 0 or local is None:
        zero3 = np.zeros((0, 3))
        return Placed(
            zero3,
            np.zeros((0, 3), np.int64),
            np.zeros(0, np.int32),
            zero3,
            mats,
            present,
            bounds,
            warnings,
            primvars=place_primvars(local.primvars if local is not None else {}, 0, None),
            tri_subset=None if local is None or local.tri_subset is None else np.zeros(0, np.int32),
            subsets=local.subsets if local is not None else (),
        )
    placed = instances.place(local.points, local.normals, local.triangles, local.polygon_edges, lin[idx],
                             mats[idx, :3, 3], det[idx])
    bounds[idx] = placed.bounds
    tri_object = np.repeat((first + idx).astype(np.int32), local.triangles.shape[0])
    curves = [] if local.curves is None else place_curves(local.curves, mats[idx], first + idx)
    tri_subset = None if local.tri_subset is None else np.tile(local.tri_subset, idx.size)
    return Placed(placed.vertices, placed.triangles, tri_object, placed.normals, mats, present, bounds, warnings,
                  placed.edge_mask, curves, primvars=place_primvars(local.primvars, idx.size, det[idx] < 0.0),
                  tri_subset=tri_subset, subsets=local.subsets)
