"""Read a USD stage into the numpy scene model (:mod:`semantics_cli.model.scene`).

:class:`StageScene` owns one opened ``Usd.Stage`` and turns it, one time code at
a time, into a :class:`~semantics_cli.model.scene.FrameScene` of world-space triangles,
plus cameras and stage metadata. Nothing outside ``semantics_cli/usd/`` sees pxr.

What is an object
-----------------
Every renderable gprim: ``UsdGeom.Mesh`` and the implicit Sphere, Cube,
Cylinder, Cone, Capsule, Plane, Cylinder_1 and Capsule_1 (tessellated with
:mod:`semantics_cli.model.mesh` at the :class:`~semantics_cli.model.mesh.Tessellation`
given to :meth:`StageScene.open`). Points, curves, volumes and NURBS are not
rendered (a warning counts them). The table is built once, when the stage is
opened, and is the same for every frame:

* Traversal uses the default predicate (active, defined, loaded, non-abstract)
  through instance proxies. Prims with purpose ``guide`` or ``proxy`` are
  pruned, ``default`` and ``render`` kept (a PointInstancer's purpose does not
  flow into its prototypes: purpose restarts at each prototype root). Subtrees
  whose visibility is ``invisible`` and not animated are pruned; animated
  visibility is evaluated per frame (inherited down the tree) and an invisible
  object is simply absent at that frame.
* Native instances: every prototype prim is read once per frame (once per
  session when static) and placed per instance; object paths are the instance
  proxy paths (what ``Usd.TraverseInstanceProxies`` shows); the anchor is the
  outermost instance prim (the editable one).
* PointInstancers: instance ``k`` (its index in ``protoIndices``) of
  prototype root ``/PI/Protos/Tree`` placing gprim ``Tree/Trunk`` is the
  object ``/PI/instance_<k>/Tree/Trunk``; its anchor is the instancer, or,
  for an instancer that is itself inside a native instance or another
  instancer's prototype, that instancer's own anchor (the outermost editable
  prim). An instancer with purpose guide/proxy is pruned with its instances.
  The table holds every ``(k, prototype)``
  pair found in any authored sample of ``protoIndices``, so it is stable;
  at a frame where instance ``k`` uses another prototype, is masked
  (``ComputeMaskAtTime``: inactiveIds, invisibleIds) or does not exist, the
  object is absent. Prototype roots are walked from the root down (the
  ancestors between instancer and root do not count), a root must have a
  defining specifier itself (prototypes under an ``over`` are fine), and
  prototypes are never drawn where they sit in namespace. Instancers nest
  (a prototype may hold native instances or instancers, up to
  :data:`MAX_INSTANCING_DEPTH`). Instance transforms come from
  ``ComputeInstanceTransformsAtTime`` (prototype xform included, velocities
  honoured); when USD refuses them (e.g. positions and protoIndices of
  different sizes) the instancer's instances are absent with a warning.
  Instances scaled to zero are absent.
* Labels: per object, the unique ``UsdSemantics`` labels of every taxonomy
  inherited by its prim (taxonomies sorted, each taxonomy's labels in
  authored order); PointInstancer instances add the instancer's inherited
  labels. Materials and lights are left to other modules
  (:meth:`StageScene.material_binding_paths`, :meth:`StageScene.prim_for_object`).

Geometry
--------
* Meshes are fan-triangulated (:func:`semantics_cli.model.mesh.triangulate`), hole
  faces dropped. ``orientation = leftHanded`` and a world transform with a
  negative determinant each flip the winding (both: no flip), so output
  triangles are always counter-clockwise from the outside.
* Subdivision surfaces (``subdivisionScheme`` catmullClark / loop, which is
  also the fallback when unauthored) are used as their **control cage**,
  not refined; their computed normals are smooth everywhere.
* Invalid topology, non-finite points (on any point a face uses) and empty
  meshes are skipped with a warning naming the prim, listed in
  ``FrameScene.warnings`` of every frame it affects and in
  :attr:`StageScene.warnings`.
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
* Skinning (UsdSkel) is not applied: skinned meshes show their rest points.
* pxr diagnostics are trapped (``Tf.DiagnosticTrap``), never printed; they are
  reported as warnings prefixed ``usd:``.

Caching
-------
An object whose geometry attributes and placement (its own and every
ancestor's transform and visibility; for instances the instancer's
per-instance attributes) cannot vary over time is evaluated once and its
world triangles reused on every frame. Dynamic objects are re-evaluated, but
their source prim is read only if its own geometry varies (otherwise the
local-space triangles are reused and just placed again). A prototype shared by
many instances is read once per frame. :attr:`StageScene.stats` counts it.
One ``UsdGeom.XformCache`` is made per frame.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade

try:  # UsdSemantics is recent (usd-core 24.11+): without it objects are unlabelled
    from pxr import UsdSemantics
except ImportError:  # pragma: no cover - depends on the installed usd-core
    UsdSemantics = None

from semantics_cli.errors import SceneError
from semantics_cli.model import mesh as meshlib
from semantics_cli.model import scene

__all__ = ["RENDER_CONFORM_POLICIES", "StageScene"]

#: UsdRender ``aspectRatioConformPolicy`` -> :data:`semantics_cli.model.scene.CONFORM_POLICIES`.
RENDER_CONFORM_POLICIES = {
    "expandAperture": "expand",
    "cropAperture": "crop",
    "adjustApertureWidth": "width",
    "adjustApertureHeight": "height",
    "adjustPixelAspectRatio": "none",
}

_WORLD_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
# inside PointInstancer prototypes: the root may sit under an ``over``, so
# "defined" is checked per prim (HasDefiningSpecifier) instead of on ancestors
_PROTO_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimIsActive & Usd.PrimIsLoaded & ~Usd.PrimIsAbstract)
_ALL_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)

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
_IMPLICIT = {
    kind: (getattr(UsdGeom, kind), names) for kind, names in _IMPLICIT_ATTRS.items() if hasattr(UsdGeom, kind)
}
_MESH_ATTRS = (
    "points",
    "faceVertexCounts",
    "faceVertexIndices",
    "holeIndices",
    "orientation",
    "normals",
    "primvars:normals",
    "primvars:normals:indices",
)
_PI_ATTRS = (
    "protoIndices",
    "ids",
    "positions",
    "orientations",
    "orientationsf",
    "scales",
    "velocities",
    "accelerations",
    "angularVelocities",
    "invisibleIds",
)
_SMOOTH_SCHEMES = ("catmullClark", "loop")
_IMPLICIT_CACHE_SIZE = 256
#: PointInstancers nested deeper than this (prototypes holding instancers) are skipped.
MAX_INSTANCING_DEPTH = 8


# --------------------------------------------------------------- diagnostics
class _NoTrap:
    """Stand-in for Tf.DiagnosticTrap on usd-core builds without it."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> bool:
        return False

    def GetErrors(self) -> list:  # noqa: N802 (pxr's spelling)
        return []

    def GetWarnings(self) -> list:  # noqa: N802
        return []

    def Clear(self) -> None:  # noqa: N802
        return None


def _trap():
    """Collect pxr warnings and errors instead of letting them print to stderr."""
    return Tf.DiagnosticTrap() if hasattr(Tf, "DiagnosticTrap") else _NoTrap()


def _diagnostic_lines(trap) -> list[str]:
    """Messages of the warnings and errors a Tf.DiagnosticTrap caught, then clear it."""
    lines = [" ".join(d.commentary.split()) for d in list(trap.GetErrors()) + list(trap.GetWarnings())]
    trap.Clear()
    return [f"usd: {line}" for line in lines if line]


def _tf_error_message(exc: Exception) -> str:
    """The first Tf error's commentary, on one line."""
    text = str(exc)
    blocks = re.split(r"\n\s*Error in ", text)
    for block in blocks:
        i = block.find(" : '")
        if i >= 0:
            return " ".join(block[i + 4 :].rstrip().rstrip("'").split())
    return " ".join(text.split()) or type(exc).__name__


def usd_errors(fn):
    """Methods: a pxr error (a malformed stage) becomes a one-line SceneError."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Tf.ErrorException as exc:
            raise SceneError(f"USD error: {_tf_error_message(exc)}") from exc

    return wrapper


def _gf_to_np(m) -> np.ndarray:
    """USD row-vector Gf.Matrix4d -> (4, 4) float64 acting on column vectors."""
    return np.array(m, dtype=np.float64).T


_IDENTITY = np.eye(4)


def _rigid_camera_transform(gf) -> np.ndarray | None:
    """(4, 4) float64 camera-to-world of a Gf.Camera without scale or shear.

    The rotation is Gf.Frustum's (scale and shear removed, always right-handed),
    the position the transform's own translation (exact, even far from the origin).
    None when the transform is not finite or its axes are zero or coplanar (a zero scale).
    """
    full = _gf_to_np(gf.transform)
    if not np.isfinite(full).all():
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        axes = np.linalg.norm(full[:3, :3], axis=0)
        if not (np.isfinite(axes) & (axes > 0)).all() or not abs(np.linalg.det(full[:3, :3] / axes)) > 1e-9:
            return None  # zero, overflowing or coplanar axes
    with _trap() as trap:  # Gf's orthonormalisation warns on nearly singular input
        m = _gf_to_np(gf.frustum.ComputeViewInverse())
        trap.Clear()
    if not np.isfinite(m).all():
        return None
    m[:3, 3] = full[:3, 3]
    m[3] = (0.0, 0.0, 0.0, 1.0)
    return m


# ------------------------------------------------------------- frame context
class _Frame:
    """Per-frame evaluation state: one XformCache and the per-frame memos."""

    def __init__(self, time: float):
        self.time = time
        self.tc = Usd.TimeCode(time)
        self.xf = UsdGeom.XformCache(self.tc)
        self.placed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.instancers: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.local: dict[str, tuple[_Local | None, str | None]] = {}
        self.warnings: list[str] = []

    def place(self, node: _Placement) -> tuple[np.ndarray, np.ndarray]:
        key = id(node)
        if key not in self.placed:
            self.placed[key] = node.evaluate(self)
        return self.placed[key]


def _visible(attrs: tuple, tc) -> bool:
    invisible = UsdGeom.Tokens.invisible
    return all(a.Get(tc) != invisible for a in attrs)


# ---------------------------------------------------------------- placements
class _Placement:
    """Where the ``count`` copies of something are, per frame.

    ``evaluate`` returns ``(mats (count, 4, 4) float64 column-vector
    local-to-world, present (count,) bool)``.
    """

    count: int
    paths: list[str]
    anchors: list[str]
    varying: bool

    def evaluate(self, fr: _Frame) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        raise TypeError("abstract placement")


class _WorldPlacement(_Placement):
    """A prim in the stage's namespace (possibly an instance proxy)."""

    def __init__(self, prim, anchor: str, vis_attrs: tuple, xform_varying: bool):
        self.prim = prim
        self.count = 1
        self.paths = [str(prim.GetPath())]
        self.anchors = [anchor]
        self.vis_attrs = vis_attrs
        self.varying = xform_varying or bool(vis_attrs)

    def evaluate(self, fr):
        mats = _gf_to_np(fr.xf.GetLocalToWorldTransform(self.prim))[None]
        return mats, np.array([_visible(self.vis_attrs, fr.tc)])


class _PrototypePlacement(_Placement):
    """A prim inside a PointInstancer prototype, placed by every instance of it."""

    def __init__(self, parent: _InstancePlacement, prim, root, vis_attrs: tuple, xform_varying: bool):
        self.parent = parent
        self.prim = prim
        self.root = root
        self.is_root = prim.GetPath() == root.GetPath()
        rel = prim.GetPath().MakeRelativePath(root.GetPath().GetParentPath())
        self.count = parent.count
        self.paths = [f"{p}/{rel}" for p in parent.paths]
        self.anchors = parent.anchors
        self.vis_attrs = vis_attrs
        self.varying = parent.varying or xform_varying or bool(vis_attrs)

    def evaluate(self, fr):
        mats, present = fr.place(self.parent)
        if not self.is_root:  # the root's own transform is in the instance transforms
            rel, _ = fr.xf.ComputeRelativeTransform(self.prim, self.root)
            mats = mats @ _gf_to_np(rel)
        if not _visible(self.vis_attrs, fr.tc):
            present = np.zeros_like(present)
        return mats, present


class _InstancePlacement(_Placement):
    """The instances ``ks`` of one prototype of a PointInstancer, per copy of the instancer."""

    def __init__(self, parent: _Placement, instancer, key: str, proto: int, ks: np.ndarray, varying: bool):
        self.parent = parent
        self.instancer = instancer
        self.key = key  # the prim read (prototype prim for an instance proxy): per-frame memo key
        self.name = parent.paths[0]  # shown in warnings
        self.proto = proto
        self.ks = ks
        self.count = parent.count * ks.size
        self.paths = [f"{p}/instance_{k}" for p in parent.paths for k in ks.tolist()]
        self.anchors = [a for a in parent.anchors for _ in range(ks.size)]
        self.varying = varying

    def evaluate(self, fr):
        pmats, ppresent = fr.place(self.parent)
        xfs, ok, protos = _instancer_data(fr, self.instancer, self.key, self.name)
        n = ok.size
        exists = self.ks < n
        kk = np.where(exists, self.ks, 0)
        inst = np.where(exists[:, None, None], xfs[kk] if n else _IDENTITY, _IDENTITY)
        here = exists & (ok[kk] if n else False) & ((protos[kk] if n else -1) == self.proto)
        mats = (pmats[:, None] @ inst[None]).reshape(-1, 4, 4)
        present = (ppresent[:, None] & here[None]).reshape(-1)
        return mats, present


def _instancer_data(fr: _Frame, instancer, key: str, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame ``(transforms (n, 4, 4), shown (n,) bool, protoIndices (n,))`` of an instancer."""
    if key in fr.instancers:
        return fr.instancers[key]
    empty = (np.zeros((0, 4, 4)), np.zeros(0, bool), np.zeros(0, np.int64))
    tc = fr.tc
    protos = np.asarray(instancer.GetProtoIndicesAttr().Get(tc) or [], dtype=np.int64).reshape(-1)
    try:
        xfs = instancer.ComputeInstanceTransformsAtTime(
            tc, tc, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask
        )
        mask = instancer.ComputeMaskAtTime(tc)
    except Tf.ErrorException as exc:
        fr.warnings.append(f"{name}: cannot compute instances at time {fr.time:g} ({_tf_error_message(exc)})")
        fr.instancers[key] = empty
        return empty
    mats = np.asarray(xfs, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
    if mats.shape[0] != protos.size:
        if protos.size:
            fr.warnings.append(
                f"{name}: {protos.size} protoIndices but {mats.shape[0]} instance transforms at time "
                f"{fr.time:g} (positions/orientations/scales sizes disagree): instances skipped"
            )
        fr.instancers[key] = empty
        return empty
    shown = np.ones(protos.size, bool) if len(mask) == 0 else np.asarray(mask, dtype=bool)
    fr.instancers[key] = (mats, shown, protos)
    return fr.instancers[key]


def _polygon_edge_mask(corner_points: np.ndarray, face_of_tri: np.ndarray) -> np.ndarray:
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


# ------------------------------------------------------------------ sources
@dataclass
class _Local:
    """Local-space render geometry of one source prim at one time."""

    points: np.ndarray  # (v, 3) float64
    triangles: np.ndarray  # (t, 3) int64, counter-clockwise (leftHanded already flipped)
    normals: np.ndarray  # (v, 3) float64 unit
    # (t, 3) bool: edge e (corner e -> corner e+1) is an authored polygon edge, not a fan diagonal
    polygon_edges: np.ndarray | None = None


@dataclass
class _Source:
    """A prim whose geometry is read (a prototype prim is shared by its instances)."""

    key: str
    prim: Usd.Prim
    kind: str
    varying: bool
    name: str  # path shown in warnings (first object using it)
    cached: tuple[_Local | None, str | None] | None = None


@dataclass
class _Group:
    """Objects sharing one source and one placement: indices ``first .. first+count``."""

    placement: _Placement
    source: _Source
    first: int
    rep_prim: Usd.Prim
    label_prims: tuple

    @property
    def count(self) -> int:
        return self.placement.count

    @property
    def static(self) -> bool:
        return not (self.placement.varying or self.source.varying)


@dataclass
class _Placed:
    """World-space result of one group at one time."""

    vertices: np.ndarray  # (n, 3)
    triangles: np.ndarray  # (t, 3) indices into this group's vertices
    tri_object: np.ndarray  # (t,) int32 global object index
    normals: np.ndarray  # (n, 3)
    mats: np.ndarray  # (count, 4, 4)
    present: np.ndarray  # (count,) bool
    bounds: np.ndarray  # (count, 2, 3)
    warnings: list[str] = field(default_factory=list)
    edge_mask: np.ndarray | None = None  # (t, 3) bool, aligned with triangles


@dataclass
class _Walk:
    """State handed down the namespace walk."""

    anchor: str | None = None
    purpose: object = None  # UsdGeom.Imageable.PurposeInfo
    vis_attrs: tuple = ()
    xform_varying: bool = False
    instances: _InstancePlacement | None = None  # set inside a PointInstancer prototype
    root: Usd.Prim | None = None
    label_prims: tuple = ()
    depth: int = 0  # PointInstancers above


def _might_vary(prim, names) -> bool:
    for name in names:
        attr = prim.GetAttribute(name)
        if attr and attr.ValueMightBeTimeVarying():
            return True
    return False


# ---------------------------------------------------------------- the scene
class StageScene:
    """One opened USD stage, read frame by frame into :class:`~semantics_cli.model.scene.FrameScene`.

    Use :meth:`open`; the constructor is internal.

    Attributes
    ----------
    warnings : list of str
        Every distinct warning seen so far (open, traversal, frames).
    stats : dict of str to int
        ``static_objects`` / ``dynamic_objects`` (objects whose world triangles
        are cached / re-evaluated), ``prim_reads`` (times geometry was read
        from a USD prim), ``frames`` (frames built), ``sources`` (distinct prims
        read), ``groups``.
    tessellation : semantics_cli.model.mesh.Tessellation
    """

    def __init__(self, stage, tessellation: meshlib.Tessellation, warnings: list[str]):
        self._stage = stage
        self.tessellation = tessellation
        self.warnings: list[str] = []
        self._seen: set[str] = set()
        self._add_warnings(warnings)
        self._groups: list[_Group] = []
        self._sources: dict[str, _Source] = {}
        self._paths: list[str] = []
        self._anchors: list[str] = []
        self._object_group: list[int] = []
        self._targets: set[str] = set()
        self._has_labels = False
        self._labels_vary = False
        self._static_labels: tuple[tuple[str, ...], ...] | None = None
        self._implicit_cache: dict[tuple, _Local] = {}
        self._ignored: dict[str, list[str]] = {}
        self._static_block: dict | None = None
        self._cameras: list[str] | None = None
        self.stats = {
            "static_objects": 0,
            "dynamic_objects": 0,
            "prim_reads": 0,
            "frames": 0,
            "sources": 0,
            "groups": 0,
        }
        with _trap() as trap:
            self._build()
            self._add_warnings(_diagnostic_lines(trap))

    # ------------------------------------------------------------ opening
    @classmethod
    def open(cls, path: str | Path, tessellation: meshlib.Tessellation | None = None) -> StageScene:
        """Open a USD file (usd, usda, usdc, usdz).

        Parameters
        ----------
        path : str or Path
        tessellation : semantics_cli.model.mesh.Tessellation, optional
            Resolution of implicit gprims and crease angle (defaults: 32 slices,
            16 stacks, 30 degrees).

        Returns
        -------
        StageScene

        Raises
        ------
        SceneError
            The file is missing, a directory, not USD, or cannot be parsed.
        """
        tessellation = tessellation or meshlib.Tessellation()
        p = Path(path)
        if not p.exists():
            raise SceneError(f"USD file not found: {p}")
        if p.is_dir():
            raise SceneError(f"{p} is a directory, not a USD file")
        with _trap() as trap:
            try:
                stage = Usd.Stage.Open(str(p), Usd.Stage.LoadAll)
            except Tf.ErrorException as exc:
                trap.Clear()
                raise SceneError(f"cannot open USD stage {p}: {_tf_error_message(exc)}") from None
            lines = _diagnostic_lines(trap)
        if stage is None:
            detail = lines[0][5:] if lines else "not a USD file"
            raise SceneError(f"cannot open USD stage {p}: {detail}")
        return cls(stage, tessellation, lines)

    def _add_warnings(self, lines) -> None:
        for line in lines:
            if line not in self._seen:
                self._seen.add(line)
                self.warnings.append(line)

    # ----------------------------------------------------------- metadata
    @property
    def stage(self):
        """The ``Usd.Stage`` (for other ``semantics_cli.usd`` modules only)."""
        return self._stage

    @property
    def start_time(self) -> float:
        return float(self._stage.GetStartTimeCode())

    @property
    def end_time(self) -> float:
        return float(self._stage.GetEndTimeCode())

    @property
    def has_authored_range(self) -> bool:
        return bool(self._stage.HasAuthoredTimeCodeRange())

    @property
    def time_codes_per_second(self) -> float:
        return float(self._stage.GetTimeCodesPerSecond())

    @property
    def frames_per_second(self) -> float:
        return float(self._stage.GetFramesPerSecond())

    @property
    def up_axis(self) -> str:
        """``"Y"`` or ``"Z"``."""
        return str(UsdGeom.GetStageUpAxis(self._stage))

    @property
    def meters_per_unit(self) -> float:
        return float(UsdGeom.GetStageMetersPerUnit(self._stage))

    @property
    def root_layer_path(self) -> str:
        layer = self._stage.GetRootLayer()
        return layer.realPath or layer.identifier

    # ------------------------------------------------------ object table
    @property
    def objects(self) -> tuple[str, ...]:
        """Object paths, the same for every frame (index = object id)."""
        return tuple(self._paths)

    @property
    def anchors(self) -> tuple[str, ...]:
        """Per object, the editable prim its encoding is authored on."""
        return tuple(self._anchors)

    def prim_for_object(self, k: int):
        """The ``Usd.Prim`` standing for object ``k``.

        The prim itself, or its instance proxy under a native instance; for a
        PointInstancer instance (which has no prim) the prototype gprim it copies.
        """
        return self._groups[self._object_group[k]].rep_prim

    @usd_errors
    def material_binding_paths(self) -> list[str]:
        """Per object, the path of its bound material (all-purpose binding), '' if none."""
        out: list[str] = []
        for g in self._groups:
            material, _ = UsdShade.MaterialBindingAPI(g.rep_prim).ComputeBoundMaterial()
            path = str(material.GetPath()) if material else ""
            out.extend([path] * g.count)
        return out

    def _build(self) -> None:
        self._prepass()
        try:
            self._visit_children(self._stage.GetPseudoRoot(), _Walk(purpose=UsdGeom.Imageable.PurposeInfo()))
        except RecursionError:
            raise SceneError(f"{self.root_layer_path}: prim hierarchy too deep to traverse") from None
        for type_name, paths in sorted(self._ignored.items()):
            if type_name == "SkelRoot":
                self._add_warnings([f"UsdSkel skinning is not applied (rest points used) under {paths[0]}"])
            else:
                self._add_warnings(
                    [
                        f"{len(paths)} {type_name} prim(s) not rendered (unsupported gprim type), e.g. {paths[0]}"
                    ]
                )
        self._dynamic = np.zeros(len(self._paths), bool)
        for g in self._groups:
            self._dynamic[g.first : g.first + g.count] = not g.static
        static = int(np.count_nonzero(~self._dynamic))
        self.stats.update(
            static_objects=static,
            dynamic_objects=len(self._paths) - static,
            sources=len(self._sources),
            groups=len(self._groups),
        )

    def _prepass(self) -> None:
        """Prototype targets of every PointInstancer; whether labels exist and vary."""
        for prim in self._stage.Traverse(_ALL_PREDICATE):
            if prim.IsActive() and prim.IsA(UsdGeom.PointInstancer):
                for target in UsdGeom.PointInstancer(prim).GetPrototypesRel().GetForwardedTargets():
                    self._targets.add(str(target))
            if UsdSemantics is not None and any(
                name.startswith("SemanticsLabelsAPI") for name in prim.GetAppliedSchemas()
            ):
                self._has_labels = True
                for attr in prim.GetAttributes():
                    if attr.GetName().startswith("semantics:labels:") and attr.ValueMightBeTimeVarying():
                        self._labels_vary = True

    def _visit_children(self, prim, walk: _Walk) -> None:
        predicate = _WORLD_PREDICATE if walk.root is None else _PROTO_PREDICATE
        for child in prim.GetFilteredChildren(predicate):
            self._visit(child, walk)

    def _visit(self, prim, walk: _Walk) -> None:
        path = str(prim.GetPath())
        is_root = walk.root is not None and prim.GetPath() == walk.root.GetPath()
        if path in self._targets and not is_root:
            return  # a PointInstancer prototype: drawn only through its instancer
        if walk.root is not None and not prim.HasDefiningSpecifier():
            return
        purpose = walk.purpose
        vis_attrs = walk.vis_attrs
        if prim.IsA(UsdGeom.Imageable):
            imageable = UsdGeom.Imageable(prim)
            purpose = imageable.ComputePurposeInfo(walk.purpose)
            if purpose.purpose in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
                return
            vis = imageable.GetVisibilityAttr()
            if vis.ValueMightBeTimeVarying():
                vis_attrs = vis_attrs + (vis,)
            elif vis.Get(Usd.TimeCode.EarliestTime()) == UsdGeom.Tokens.invisible:
                return
        xform_varying = walk.xform_varying
        if prim.IsA(UsdGeom.Xformable) and not is_root:
            xform_varying = xform_varying or UsdGeom.Xformable(prim).TransformMightBeTimeVarying()
        anchor = walk.anchor
        here = _Walk(
            anchor, purpose, vis_attrs, xform_varying, walk.instances, walk.root, walk.label_prims, walk.depth
        )

        if prim.IsA(UsdGeom.PointInstancer):
            self._add_instancer(prim, here)
            return  # nothing under an instancer is drawn in place
        kind = self._gprim_kind(prim)
        if kind is not None:
            self._add_object(prim, kind, here)
        elif prim.IsA(UsdGeom.Gprim):
            self._ignored.setdefault(prim.GetTypeName(), []).append(path)
        elif prim.GetTypeName() == "SkelRoot":
            self._ignored.setdefault("SkelRoot", []).append(path)
        if anchor is None and prim.IsInstance():
            here.anchor = path
        self._visit_children(prim, here)

    @staticmethod
    def _gprim_kind(prim) -> str | None:
        if prim.IsA(UsdGeom.Mesh):
            return "Mesh"
        for kind, (cls, _) in _IMPLICIT.items():
            if prim.IsA(cls):
                return kind
        return None

    def _placement(self, prim, walk: _Walk) -> _Placement:
        if walk.instances is None:
            anchor = walk.anchor or str(prim.GetPath())
            return _WorldPlacement(prim, anchor, walk.vis_attrs, walk.xform_varying)
        return _PrototypePlacement(walk.instances, prim, walk.root, walk.vis_attrs, walk.xform_varying)

    def _add_object(self, prim, kind: str, walk: _Walk) -> None:
        placement = self._placement(prim, walk)
        source = self._source(prim, kind, placement.paths[0])
        group = _Group(placement, source, len(self._paths), prim, (prim, *walk.label_prims))
        self._object_group.extend([len(self._groups)] * placement.count)
        self._groups.append(group)
        self._paths.extend(placement.paths)
        self._anchors.extend(placement.anchors)

    def _source(self, prim, kind: str, name: str) -> _Source:
        read = prim.GetPrimInPrototype() if prim.IsInstanceProxy() else prim
        key = str(read.GetPath())
        if key not in self._sources:
            names = _MESH_ATTRS if kind == "Mesh" else _IMPLICIT[kind][1]
            self._sources[key] = _Source(key, read, kind, _might_vary(read, names), name)
        return self._sources[key]

    def _add_instancer(self, prim, walk: _Walk) -> None:
        instancer = UsdGeom.PointInstancer(prim)
        placement = self._placement(prim, walk)
        read = prim.GetPrimInPrototype() if prim.IsInstanceProxy() else prim
        key = str(read.GetPath())
        name = placement.paths[0]
        if walk.depth >= MAX_INSTANCING_DEPTH:
            self._add_warnings(
                [f"{name}: PointInstancers nested more than {MAX_INSTANCING_DEPTH} deep: skipped"]
            )
            return
        per_instance_varying = _might_vary(read, _PI_ATTRS)
        if not per_instance_varying:
            # velocities extrapolate from a single time sample
            motion = [read.GetAttribute(n) for n in ("velocities", "angularVelocities", "accelerations")]
            sampled = [read.GetAttribute(n) for n in ("positions", "orientations", "orientationsf")]
            if any(a and a.HasAuthoredValue() for a in motion) and any(
                a and a.GetNumTimeSamples() for a in sampled
            ):
                per_instance_varying = True
        targets = instancer.GetPrototypesRel().GetForwardedTargets()
        ks_by_proto = self._instance_indices(instancer)
        for proto, target in enumerate(targets):
            ks = ks_by_proto.get(proto)
            if ks is None:
                continue
            root = self._stage.GetPrimAtPath(target)
            if not root or not root.IsActive() or not root.HasDefiningSpecifier():
                self._add_warnings(
                    [f"{name}: prototype {target} is not a defined, active prim: its instances are skipped"]
                )
                continue
            if prim.GetPath().HasPrefix(root.GetPath()):
                self._add_warnings([f"{name}: prototype {target} contains the instancer itself: skipped"])
                continue
            root_varying = (
                root.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(root).TransformMightBeTimeVarying()
            )
            instances = _InstancePlacement(
                placement,
                instancer,
                key,
                proto,
                ks,
                placement.varying or per_instance_varying or root_varying,
            )
            inner = _Walk(
                anchor=walk.anchor,
                purpose=UsdGeom.Imageable.PurposeInfo(),
                instances=instances,
                root=root,
                label_prims=(prim, *walk.label_prims),
                depth=walk.depth + 1,
            )
            self._visit(root, inner)

    def _instance_indices(self, instancer) -> dict[int, np.ndarray]:
        """Prototype index -> sorted instance indices using it in any authored sample."""
        attr = instancer.GetProtoIndicesAttr()
        times = attr.GetTimeSamples()
        values = (
            [attr.Get(Usd.TimeCode(t)) for t in times] if times else [attr.Get(Usd.TimeCode.EarliestTime())]
        )
        pairs = [
            np.stack([np.arange(len(v), dtype=np.int64), np.asarray(v, dtype=np.int64)], axis=1)
            for v in values
            if v is not None and len(v)
        ]
        if not pairs:
            return {}
        uniq = np.unique(np.concatenate(pairs), axis=0)  # rows (k, proto), sorted by k
        out: dict[int, np.ndarray] = {}
        for proto in np.unique(uniq[:, 1]).tolist():  # prototypes, a handful
            if proto >= 0:
                out[proto] = uniq[uniq[:, 1] == proto, 0]
        return out

    # --------------------------------------------------------- geometry
    def _local(self, src: _Source, fr: _Frame) -> tuple[_Local | None, str | None]:
        if not src.varying and src.cached is not None:
            return src.cached
        if src.key in fr.local:
            return fr.local[src.key]
        self.stats["prim_reads"] += 1
        if src.kind == "Mesh":
            result = self._read_mesh(src, fr.tc)
        else:
            result = self._read_implicit(src, fr.tc)
        if not src.varying:
            src.cached = result
        fr.local[src.key] = result
        return result

    def _read_mesh(self, src: _Source, tc) -> tuple[_Local | None, str | None]:
        mesh = UsdGeom.Mesh(src.prim)
        name = src.name
        points = mesh.GetPointsAttr().Get(tc)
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
        corner_tris, face_of_tri = meshlib.triangulate(counts, np.arange(indices.size), holes, left_handed)
        if corner_tris.shape[0] == 0:
            return None, f"{name}: no triangles (every face is a hole or has fewer than 3 vertices): skipped"
        polygon_edges = _polygon_edge_mask(indices[corner_tris], face_of_tri)
        warning = None
        normals, interp = self._authored_normals(mesh, tc)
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
                warning = f"{name}: {n} {interp} normals do not fit the mesh: normals computed instead"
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
        return _Local(verts, tris, vn, polygon_edges), warning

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

    def _read_implicit(self, src: _Source, tc) -> tuple[_Local | None, str | None]:
        names = _IMPLICIT[src.kind][1]
        values = [src.prim.GetAttribute(n).Get(tc) for n in names]
        dims = [float(v) if v is not None else float("nan") for v in values if not isinstance(v, str)]
        if not all(math.isfinite(d) and d >= 0.0 for d in dims):
            return None, f"{src.name}: {src.kind} dimensions {dims} are not finite and >= 0: skipped"
        key = (src.kind, *values)
        if key in self._implicit_cache:
            return self._implicit_cache[key], None
        try:
            points, tris = self._tessellate(src.kind, dims, values)
        except ValueError as exc:
            return None, f"{src.name}: {exc}: skipped"
        if not np.any(np.linalg.norm(meshlib.triangle_normals(points, tris, unit=False), axis=1) > 0):
            return None, f"{src.name}: {src.kind} has zero size: skipped"
        points, tris, normals, _ = meshlib.crease_normals(points, tris, self.tessellation.crease_angle)
        local = _Local(points, tris, normals)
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

    def _place_group(self, g: _Group, fr: _Frame) -> _Placed:
        local, warning = self._local(g.source, fr)
        mats, present = fr.place(g.placement)
        mats = np.asarray(mats, dtype=np.float64)
        present = np.array(present, dtype=bool)
        warnings = [warning] if warning else []
        if local is None:
            present[:] = False
        finite = np.isfinite(mats).all(axis=(1, 2))
        if (present & ~finite).any():
            bad = int(np.flatnonzero(present & ~finite)[0])
            warnings.append(f"{g.placement.paths[bad]}: non-finite transform at time {fr.time:g}: skipped")
        lin = np.where(finite[:, None, None], mats[:, :3, :3], 0.0)
        det = np.linalg.det(lin)
        present &= finite & (np.abs(det) > 1e-300)  # zero scale (a common way to hide instances): absent
        idx = np.flatnonzero(present)
        bounds = np.full((g.count, 2, 3), np.nan)
        if idx.size == 0 or local is None:
            zero3 = np.zeros((0, 3))
            return _Placed(
                zero3,
                np.zeros((0, 3), np.int64),
                np.zeros(0, np.int32),
                zero3,
                mats,
                present,
                bounds,
                warnings,
            )
        m = lin[idx]
        world = local.points @ m.transpose(0, 2, 1) + mats[idx, None, :3, 3]  # (r, v, 3)
        normals = local.normals @ np.linalg.inv(m)  # rows times M^-1 = (M^-T n) per row
        normals /= np.maximum(np.linalg.norm(normals, axis=2, keepdims=True), 1e-300)
        nv, nt = local.points.shape[0], local.triangles.shape[0]
        tris = local.triangles[None] + (np.arange(idx.size, dtype=np.int64) * nv)[:, None, None]
        flip = det[idx] < 0.0
        base_mask = local.polygon_edges if local.polygon_edges is not None else np.ones((nt, 3), dtype=bool)
        edge_mask = np.broadcast_to(base_mask, (idx.size, nt, 3)).copy()
        if flip.any():
            tris[flip] = tris[flip][:, :, [0, 2, 1]]
            # corners (0, 2, 1): new edge 0 is old edge 2, edge 1 stays, edge 2 is old edge 0
            edge_mask[flip] = edge_mask[flip][:, :, [2, 1, 0]]
        bounds[idx, 0] = world.min(axis=1)
        bounds[idx, 1] = world.max(axis=1)
        tri_object = np.repeat((g.first + idx).astype(np.int32), nt)
        return _Placed(
            world.reshape(-1, 3),
            tris.reshape(-1, 3),
            tri_object,
            normals.reshape(-1, 3),
            mats,
            present,
            bounds,
            warnings,
            edge_mask.reshape(-1, 3),
        )

    # ------------------------------------------------------------- frames
    @usd_errors
    def frame(self, time: float) -> scene.FrameScene:
        """World-space triangles of every object at one time code.

        Parameters
        ----------
        time : float
            USD time code.

        Returns
        -------
        semantics_cli.model.scene.FrameScene
            ``materials`` is empty and ``material_index`` all -1 (filled by the
            materials module from :meth:`material_binding_paths`); ``lights`` empty.
        """
        time = float(time)
        if not math.isfinite(time):
            raise SceneError(f"time code {time} is not finite")
        fr = _Frame(time)
        k = len(self._paths)
        with _trap() as trap:
            if self._static_block is None:
                self._static_block = self._build_static_block(fr)
            block = self._static_block
            mats = block["mats"].copy()
            bounds = block["bounds"].copy()
            present = block["present"].copy()
            verts, tris, tri_obj, norms, emasks = (
                [block["vertices"]],
                [block["triangles"]],
                [block["tri_object"]],
                [block["normals"]],
                [block["edge_mask"]],
            )
            warnings = list(block["warnings"])
            offset = block["vertices"].shape[0]
            for g in self._groups:
                if g.static:
                    continue
                placed = self._place_group(g, fr)
                s = slice(g.first, g.first + g.count)
                mats[s], bounds[s], present[s] = placed.mats, placed.bounds, placed.present
                verts.append(placed.vertices)
                placed.triangles += offset  # a fresh array: dynamic results are not kept
                tris.append(placed.triangles)
                tri_obj.append(placed.tri_object)
                norms.append(placed.normals)
                emasks.append(placed.edge_mask if placed.edge_mask is not None
                              else np.ones((placed.triangles.shape[0], 3), dtype=bool))
                warnings.extend(placed.warnings)
                offset += placed.vertices.shape[0]
            labels = self._labels(fr)
            warnings.extend(fr.warnings)
            warnings.extend(_diagnostic_lines(trap))
        warnings = list(dict.fromkeys(warnings))
        self._add_warnings(warnings)
        self.stats["frames"] += 1
        tri_object = np.concatenate(tri_obj).astype(np.int32, copy=False)
        present &= np.bincount(tri_object, minlength=k)[:k] > 0
        dynamic = self._dynamic.copy()
        all_tris = np.concatenate(tris).astype(np.int64, copy=False)
        emask = np.concatenate(emasks)
        tri_idx, edge_idx = np.nonzero(emask)
        edges = np.stack([all_tris[tri_idx, edge_idx], all_tris[tri_idx, (edge_idx + 1) % 3]], axis=1)
        return scene.FrameScene(
            time=time,
            paths=tuple(self._paths),
            anchors=tuple(self._anchors),
            vertices=np.concatenate(verts),
            triangles=all_tris,
            tri_object=tri_object,
            world_from_object=mats,
            bounds=bounds,
            present=present,
            material_index=np.full(k, -1, dtype=np.int32),
            normals=np.concatenate(norms),
            materials=(),
            labels=labels,
            lights=(),
            dynamic=dynamic,
            warnings=warnings,
            edges=edges,
            edge_object=tri_object[tri_idx],
        )

    def _build_static_block(self, fr: _Frame) -> dict:
        """Evaluate every static group once and concatenate them."""
        k = len(self._paths)
        mats = np.tile(_IDENTITY, (k, 1, 1))
        bounds = np.full((k, 2, 3), np.nan)
        present = np.zeros(k, bool)
        verts, tris, tri_obj, norms, emasks, warnings = (
            [np.zeros((0, 3))],
            [np.zeros((0, 3), np.int64)],
            [],
            [np.zeros((0, 3))],
            [np.zeros((0, 3), dtype=bool)],
            [],
        )
        offset = 0
        for g in self._groups:
            if not g.static:
                continue
            placed = self._place_group(g, fr)
            s = slice(g.first, g.first + g.count)
            mats[s], bounds[s], present[s] = placed.mats, placed.bounds, placed.present
            verts.append(placed.vertices)
            tris.append(placed.triangles + offset)
            tri_obj.append(placed.tri_object)
            norms.append(placed.normals)
            emasks.append(placed.edge_mask if placed.edge_mask is not None
                          else np.ones((placed.triangles.shape[0], 3), dtype=bool))
            warnings.extend(placed.warnings)
            offset += placed.vertices.shape[0]
        return {
            "mats": mats,
            "bounds": bounds,
            "present": present,
            "vertices": np.concatenate(verts),
            "triangles": np.concatenate(tris),
            "tri_object": np.concatenate(tri_obj) if tri_obj else np.zeros(0, np.int32),
            "normals": np.concatenate(norms),
            "edge_mask": np.concatenate(emasks),
            "warnings": warnings,
        }

    def _labels(self, fr: _Frame) -> tuple[tuple[str, ...], ...]:
        """UsdSemantics labels per object: every taxonomy's inherited labels, unique."""
        if not self._has_labels:
            return ((),) * len(self._paths)
        if not self._labels_vary and self._static_labels is not None:
            return self._static_labels
        queries: dict[str, object] = {}
        out: list[tuple[str, ...]] = []
        for g in self._groups:
            labels: list[str] = []
            for prim in g.label_prims:
                for taxonomy in sorted(UsdSemantics.LabelsAPI.ComputeInheritedTaxonomies(prim)):
                    if taxonomy not in queries:
                        queries[taxonomy] = UsdSemantics.LabelsQuery(taxonomy, fr.tc)
                    labels.extend(str(x) for x in queries[taxonomy].ComputeUniqueInheritedLabels(prim))
            out.extend([tuple(dict.fromkeys(labels))] * g.count)
        result = tuple(out)
        if not self._labels_vary:
            self._static_labels = result
        return result

    # ------------------------------------------------------------ cameras
    @usd_errors
    def cameras(self) -> list[str]:
        """Paths of every UsdGeom.Camera (instance proxies included), in traversal order."""
        if self._cameras is None:
            self._cameras = [
                str(p.GetPath()) for p in self._stage.Traverse(_WORLD_PREDICATE) if p.IsA(UsdGeom.Camera)
            ]
        return list(self._cameras)

    @usd_errors
    def camera(
        self, path: str, time: float, width: int, height: int, conform: str = "expand"
    ) -> scene.Camera:
        """A camera at a time code, its aperture conformed to ``width / height``.

        Parameters
        ----------
        path : str
            Camera prim path.
        time : float
        width, height : int
            Image resolution in pixels.
        conform : str
            One of :data:`semantics_cli.model.scene.CONFORM_POLICIES`.

        Returns
        -------
        semantics_cli.model.scene.Camera
            ``world_from_cam`` is rigid: like ``Gf.Frustum`` (USD's own frustum,
            ``SetPositionAndRotationFromMatrix``), the scale and shear of the
            camera's transform are dropped, so clipping range and orthographic
            window stay in world units under a scaled ancestor.

        Raises
        ------
        SceneError
            Unknown path (the message lists the stage's cameras), bad resolution,
            bad policy or a degenerate camera.
        """
        valid = isinstance(path, str) and path.startswith("/") and Sdf.Path.IsValidPathString(path)
        prim = self._stage.GetPrimAtPath(path) if valid else None
        if not prim or not prim.IsA(UsdGeom.Camera):
            available = ", ".join(self.cameras()) or "none"
            raise SceneError(f"no camera {path!r} in {self.root_layer_path} (cameras: {available})")
        if int(width) <= 0 or int(height) <= 0:
            raise SceneError(f"image resolution must be positive, got {width}x{height}")
        if conform not in scene.CONFORM_POLICIES:
            raise SceneError(
                f"unknown conform policy {conform!r} (one of {', '.join(scene.CONFORM_POLICIES)})"
            )
        gf = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode(float(time)))
        ha, va = float(gf.horizontalAperture), float(gf.verticalAperture)
        near, far = float(gf.clippingRange.min), float(gf.clippingRange.max)
        if not (ha > 0 and va > 0 and gf.focalLength > 0):
            raise SceneError(
                f"camera {path}: apertures and focal length must be positive (got {ha}, {va}, {gf.focalLength})"
            )
        if not 0 <= near < far:
            raise SceneError(f"camera {path}: clipping range ({near}, {far}) is invalid")
        world_from_cam = _rigid_camera_transform(gf)
        if world_from_cam is None:
            raise SceneError(f"camera {path}: its transform at time {float(time):g} is degenerate "
                             "(a zero scale or non-finite values)")
        cha, cva = scene.conform_aperture(ha, va, int(width), int(height), conform)
        ortho = gf.projection == Gf.Camera.Orthographic
        return scene.Camera(
            path=str(prim.GetPath()),
            world_from_cam=world_from_cam,
            projection="orthographic" if ortho else "perspective",
            focal_length=float(gf.focalLength),
            horizontal_aperture=float(cha),
            vertical_aperture=float(cva),
            horizontal_offset=float(gf.horizontalApertureOffset),
            vertical_offset=float(gf.verticalApertureOffset),
            near=near,
            far=far,
            width=int(width),
            height=int(height),
        )

    @usd_errors
    def render_settings(self) -> dict | None:
        """The stage's UsdRender.Settings (the nominated one, else the first found).

        Returns
        -------
        dict or None
            ``path`` (str), ``resolution`` ((w, h) ints), ``camera`` (path or ""),
            ``conform`` (a :data:`semantics_cli.model.scene.CONFORM_POLICIES` name),
            ``pixel_aspect_ratio`` (float); None when the stage has none.
        """
        settings = UsdRender.Settings.GetStageRenderSettings(self._stage)
        if not settings:
            for prim in self._stage.Traverse(_WORLD_PREDICATE):
                if prim.IsA(UsdRender.Settings):
                    settings = UsdRender.Settings(prim)
                    break
        if not settings:
            return None
        res = settings.GetResolutionAttr().Get()
        targets = settings.GetCameraRel().GetForwardedTargets()
        policy = str(settings.GetAspectRatioConformPolicyAttr().Get())
        return {
            "path": str(settings.GetPath()),
            "resolution": (int(res[0]), int(res[1])),
            "camera": str(targets[0]) if targets else "",
            "conform": RENDER_CONFORM_POLICIES.get(policy, "expand"),
            "pixel_aspect_ratio": float(settings.GetPixelAspectRatioAttr().Get()),
        }

    # ------------------------------------------------------- info, bounds
    @usd_errors
    def bounds_world(self, time: float) -> np.ndarray:
        """Stage world bounds at a time code (default and render purposes).

        From ``UsdGeom.BBoxCache``; when that is empty or not finite (e.g. a
        mesh with infinite points) the union of this reader's object bounds at
        that frame is used instead.

        Returns
        -------
        (2, 3) float64
            Min and max corners; all NaN when nothing has bounds.
        """
        cache = UsdGeom.BBoxCache(Usd.TimeCode(float(time)), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
        with _trap() as trap:
            rng = cache.ComputeWorldBound(self._stage.GetPseudoRoot()).ComputeAlignedRange()
            trap.Clear()
        if not rng.IsEmpty():
            box = np.array([rng.GetMin(), rng.GetMax()], dtype=np.float64)
            if np.isfinite(box).all():
                return box
        fs = self.frame(time)
        b = fs.bounds[fs.present]
        if b.shape[0] == 0:
            return np.full((2, 3), np.nan)
        return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])

    @usd_errors
    def info(self) -> dict:
        """Plain data describing the stage, for ``scenesem info``.

        Returns
        -------
        dict
            ``path``, ``start_time``, ``end_time``, ``has_authored_range``,
            ``time_codes_per_second``, ``frames_per_second``, ``up_axis``, ``meters_per_unit``, ``cameras``
            (path, projection, focal_length, apertures, offsets, clipping_range
            at the start time), ``render_settings``, ``objects`` (path, anchor,
            type, triangles at the start time, present, dynamic), ``materials``
            (paths), ``lights`` (path, type), ``bounds`` ((2, 3) list or None),
            ``stats``, ``warnings``.
        """
        t0 = self.start_time
        fs = self.frame(t0)
        tri_counts = np.bincount(fs.tri_object, minlength=fs.num_objects)
        objects = [
            {
                "path": fs.paths[k],
                "anchor": fs.anchors[k],
                "type": str(self._groups[self._object_group[k]].source.kind),
                "triangles": int(tri_counts[k]),
                "present": bool(fs.present[k]),
                "dynamic": bool(fs.dynamic[k]),
            }
            for k in range(fs.num_objects)
        ]
        cameras = []
        for path in self.cameras():
            gf = UsdGeom.Camera(self._stage.GetPrimAtPath(path)).GetCamera(Usd.TimeCode(t0))
            cameras.append(
                {
                    "path": path,
                    "projection": "orthographic"
                    if gf.projection == Gf.Camera.Orthographic
                    else "perspective",
                    "focal_length": float(gf.focalLength),
                    "horizontal_aperture": float(gf.horizontalAperture),
                    "vertical_aperture": float(gf.verticalAperture),
                    "horizontal_offset": float(gf.horizontalApertureOffset),
                    "vertical_offset": float(gf.verticalApertureOffset),
                    "clipping_range": [float(gf.clippingRange.min), float(gf.clippingRange.max)],
                }
            )
        materials, lights = [], []
        for prim in self._stage.Traverse(_WORLD_PREDICATE):
            if prim.IsA(UsdShade.Material):
                materials.append(str(prim.GetPath()))
            if prim.HasAPI(UsdLux.LightAPI):
                lights.append({"path": str(prim.GetPath()), "type": str(prim.GetTypeName())})
        box = self.bounds_world(t0)
        return {
            "path": self.root_layer_path,
            "start_time": self.start_time,
            "end_time": self.end_time,
            "has_authored_range": self.has_authored_range,
            "time_codes_per_second": self.time_codes_per_second,
            "frames_per_second": self.frames_per_second,
            "up_axis": self.up_axis,
            "meters_per_unit": self.meters_per_unit,
            "cameras": cameras,
            "render_settings": self.render_settings(),
            "objects": objects,
            "materials": materials,
            "lights": lights,
            "bounds": box.tolist() if np.isfinite(box).all() else None,
            "stats": dict(self.stats),
            "warnings": list(self.warnings),
        }
