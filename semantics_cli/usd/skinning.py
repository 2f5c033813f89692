"""UsdSkel skinning read through usd-core: which prims are skinned, and their deformation per frame.

Owns everything skeletal that touches pxr. :class:`SkinIndex` is filled by the
namespace walk (:mod:`semantics_cli.usd.traversal`): every ``SkelRoot`` it meets
is populated into one ``UsdSkel.Cache`` and its bindings
(``ComputeSkelBindings``) give a :class:`SkinBinding` per skinned prim. Per
frame a binding reads the skeleton's skinning transforms
(``SkeletonQuery.ComputeSkinningTransforms``), the animation's blend-shape
weights, the prim's rest points and normals, and hands them to
:mod:`semantics_cli.model.skinning` (the maths, numpy). The result is what
``UsdSkel.BakeSkinning`` writes into a stage:

* Point-based prims (Mesh, BasisCurves, Points) with ``vertex`` joint
  influences: blend shapes (in-betweens included), then linear blend or
  dual-quaternion skinning (``primvars:skel:skinningMethod``) with the
  ``geomBindTransform`` and the prim's ``skel:joints`` order, in skeleton
  space, then taken to the prim's own space
  (``inverse(prim to world) * skeleton to world``) so the prim's placement
  (its transform, its instances) applies as usual. Authored normals
  (``primvars:normals`` or ``normals``; vertex, varying or faceVarying) are
  skinned the same way with inverse-transpose matrices; uniform or constant
  ones are dropped and the normals computed from the skinned points.
* Rigid bindings (``constant`` influences, ``IsRigidlyDeformed``), any
  gprim: one transform, ``skeleton to world * UsdSkelSkinTransform``, replaces
  the prim's own world transform (its blend shapes, for point-based prims,
  still move its points).
* Blend shapes without joint influences move the points in the prim's space.
* A binding whose data UsdSkel would refuse (a joint index out of range,
  influences of the wrong size, an unknown skinning method, blend-shape
  offsets that do not fit) leaves the prim in its rest pose, with a warning
  naming it, as BakeSkinning does; bad blend shapes drop the prim's blend
  shapes only.

A skinned prim inside a native instance is read through its instance proxy,
per instance (an instance may bind its own animation). A prim's deformation is
evaluated once per session when nothing it depends on can vary: the
animation's joint transforms and blend-shape weights, the influences and
geomBindTransform, and the transforms between the skeleton and the prim
(below their common ancestor).
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd, UsdGeom, Vt  # the package __init__ registered our plugin first

from semantics_cli.model import skinning as skinlib

__all__ = ["Deformed", "SkinBinding", "SkinIndex", "SkinResult"]

_METHODS = (skinlib.CLASSIC_LINEAR, skinlib.DUAL_QUATERNION)
_INBETWEEN_EPS = 1e-6


@dataclass
class Deformed:
    """A point-based prim's deformed points (and normals) in its own space, at one time."""

    points: np.ndarray  # (n, 3) float64
    normals: np.ndarray | None  # authored normals, skinned; None: computed from the points
    normals_interpolation: str = ""


@dataclass
class SkinResult:
    """What skinning does to one prim at one time.

    ``deformed`` replaces the authored points (None: read them as authored);
    ``rigid`` (4, 4) column-vector, prim space to prim space, is applied before
    the prim's placement (None: no rigid motion); ``warning`` names a refusal.
    """

    deformed: Deformed | None = None
    rigid: np.ndarray | None = None
    warning: str | None = None


def _np_matrices(values) -> np.ndarray:
    """Vt.Matrix4dArray (row vectors) -> (j, 4, 4) float64 column vectors."""
    return np.asarray(values, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)


def _np_matrix(m) -> np.ndarray:
    return np.asarray(m, dtype=np.float64).T


def _xform_might_vary(prim, stop: Sdf.Path) -> bool:
    """Whether the transform of ``prim`` or an ancestor strictly below ``stop`` may vary."""
    p = prim
    while p and p.GetPath() != stop and not p.IsPseudoRoot():  # the prim's ancestors
        if p.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(p).TransformMightBeTimeVarying():
            return True
        p = p.GetParent()
    return False


def _attr_varies(attr) -> bool:
    return bool(attr) and attr.ValueMightBeTimeVarying()


def _rest_normals(prim, tc) -> tuple[np.ndarray | None, str]:
    """The normals the mesh reader would use (``primvars:normals``, else ``normals``) and their interpolation."""
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar("normals")
    if primvar and primvar.HasAuthoredValue():
        values, interp = primvar.ComputeFlattened(tc), primvar.GetInterpolation()
    else:
        attr = UsdGeom.PointBased(prim).GetNormalsAttr()
        if not attr or not attr.HasAuthoredValue():
            return None, ""
        values, interp = attr.Get(tc), UsdGeom.PointBased(prim).GetNormalsInterpolation()
    if values is None or len(values) == 0:
        return None, ""
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        return None, ""
    return arr, str(interp)


class SkinBinding:
    """One skinned prim: its UsdSkel queries and what of them is static.

    Attributes
    ----------
    prim : Usd.Prim
        The bound prim (an instance proxy inside a native instance).
    varying : bool
        Whether its deformation may change over time (its points' own time samples aside).
    rigid : bool
        Constant joint influences: the whole prim moves by one transform.
    seconds : float
        Time spent evaluating it so far.
    """

    def __init__(self, prim, skeleton, skel_query, skinning_query, name: str):
        self.prim = prim
        self.name = name
        self._skel = skel_query
        self._query = skinning_query
        # the binding's skeleton prim (an instance proxy where the query holds its prototype's)
        self._skeleton = skeleton
        self._anim = skel_query.GetAnimQuery()
        self.seconds = 0.0
        self._cached: SkinResult | None = None
        self._memo: tuple | None = None  # (xform cache, result) of the frame last evaluated
        self.static_warnings: list[str] = []
        self.has_joints = bool(skinning_query.HasJointInfluences())
        self.rigid = self.has_joints and bool(skinning_query.IsRigidlyDeformed())
        self.point_based = prim.IsA(UsdGeom.PointBased)
        self.method = str(skinning_query.GetSkinningMethod())
        self._joint_map = self._read_joint_map()
        self._shapes, self._shape_map = self._read_blend_shapes()
        self.varying = self._might_vary()

    # ------------------------------------------------------------ static data
    def _read_joint_map(self) -> np.ndarray | None:
        """Per joint of the prim's order, its skeleton joint (-1: none, identity); None: the skeleton's order."""
        return _remap_indices(self._query.GetJointMapper(), len(self._skel.GetJointOrder()),
                              len(self._query.GetJointOrder() or []))

    def _read_blend_shapes(self) -> tuple[skinlib.BlendShapes | None, object]:
        from pxr import UsdSkel  # imported when a stage has skinning (loading it costs 10-20 ms)

        if not (self.point_based and self._query.HasBlendShapes() and self._anim):
            return None, None
        stage = self.prim.GetStage()
        points = UsdGeom.PointBased(self.prim).GetPointsAttr().Get(Usd.TimeCode.EarliestTime())
        num_points = 0 if points is None else len(points)
        targets = self._query.GetBlendShapeTargetsRel().GetTargets()
        order = self._query.GetBlendShapeOrder() or []
        if len(order) != len(targets):
            self.static_warnings.append(
                f"{self.name}: {len(order)} skel:blendShapes but {len(targets)} skel:blendShapeTargets: "
                "blend shapes not applied (UsdSkel refuses them too)")
            return None, None
        shapes, indices = [], []
        for target in targets:  # the prim's blend shapes (tens to hundreds)
            shape = UsdSkel.BlendShape(stage.GetPrimAtPath(target))
            if not shape or not shape.GetPrim().IsActive():
                if not shape:
                    self.static_warnings.append(f"{self.name}: blend shape target {target} is not a BlendShape")
                shapes.append([])
                indices.append(None)
                continue
            subs = [(1.0, _vec3(shape.GetOffsetsAttr().Get()), _vec3(shape.GetNormalOffsetsAttr().Get()))]
            for inbetween in shape.GetInbetweens():  # a shape's in-betweens (a few)
                weight = inbetween.GetWeight()
                if weight is None:
                    continue
                if abs(weight) < _INBETWEEN_EPS or abs(weight - 1.0) < _INBETWEEN_EPS:
                    self.static_warnings.append(f"{inbetween.GetAttr().GetPath()}: in-between weight {weight:g} "
                                                "(0 and 1 are the null and primary shapes): skipped")
                    continue
                subs.append((float(weight), _vec3(inbetween.GetOffsets()), _vec3(inbetween.GetNormalOffsets())))
            shapes.append(subs)
            attr = shape.GetPointIndicesAttr()
            idx = attr.Get() if attr and attr.HasAuthoredValue() else None
            indices.append(None if idx is None else np.asarray(idx, dtype=np.int64))
        try:
            table = skinlib.BlendShapes.build(shapes, indices, num_points)
        except ValueError as exc:
            self.static_warnings.append(f"{self.name}: {exc}: blend shapes not applied")
            return None, None
        return table, _remap_indices(self._query.GetBlendShapeMapper(), len(self._anim.GetBlendShapeOrder() or []),
                                     len(order))

    def _might_vary(self) -> bool:
        q = self._query
        if self._shapes is not None and self._anim.BlendShapeWeightsMightBeTimeVarying():
            return True
        if not self.has_joints:
            return False
        if self._anim and self._anim.JointTransformsMightBeTimeVarying():
            return True
        if any(_attr_varies(a) for a in (q.GetGeomBindTransformAttr(), q.GetSkinningMethodAttr())):
            return True
        if any(p and _attr_varies(p.GetAttr()) for p in (q.GetJointIndicesPrimvar(), q.GetJointWeightsPrimvar())):
            return True
        common = self._skeleton.GetPath().GetCommonPrefix(self.prim.GetPath())
        return _xform_might_vary(self._skeleton, common) or _xform_might_vary(self.prim, common)

    # -------------------------------------------------------------- per frame
    def evaluate(self, tc, xf_cache) -> SkinResult:
        """The prim's deformation at time code ``tc`` (``xf_cache``: that frame's ``UsdGeom.XformCache``)."""
        if not self.varying and self._cached is not None:
            return self._cached
        if self._memo is not None and self._memo[0] is xf_cache:
            return self._memo[1]  # asked again in the same frame (its points, then its rigid motion)
        start = _time.perf_counter()
        result = self._evaluate(tc, xf_cache)
        self.seconds += _time.perf_counter() - start
        if not self.varying:
            self._cached = result
        self._memo = (xf_cache, result)
        return result

    def _evaluate(self, tc, xf_cache) -> SkinResult:
        points = normals = None
        interp = ""
        if self.point_based:
            raw = UsdGeom.PointBased(self.prim).GetPointsAttr().Get(tc)
            if raw is None or len(raw) == 0:
                return SkinResult()  # the reader reports the empty prim
            points = np.asarray(raw, dtype=np.float64).reshape(-1, 3)
            normals, interp = _rest_normals(self.prim, tc)
        warning = None
        if self._shapes is not None:
            points, normals, warning = self._blend(points, normals, interp, tc)
        if not self.has_joints:
            return SkinResult(Deformed(points, normals, interp) if points is not None else None, None, warning)
        skel_to_world = _np_matrix(xf_cache.GetLocalToWorldTransform(self._skeleton))
        prim_to_world = _np_matrix(xf_cache.GetLocalToWorldTransform(self.prim))
        try:
            skel_to_prim = np.linalg.solve(prim_to_world, skel_to_world)
        except np.linalg.LinAlgError:
            return SkinResult(None, None, f"{self.name}: its transform is singular: skinning not applied")
        xforms, problem = self._joint_xforms(tc)
        if problem is None and self.method not in _METHODS:
            problem = f"unknown skinning method {self.method!r}"
        if problem is None:
            influences = self._query.ComputeJointInfluences(tc)
            if not influences:
                problem = "its joint influences cannot be read"
            else:
                k = int(self._query.GetNumInfluencesPerComponent())
                indices = np.asarray(influences[0], dtype=np.int64).reshape(-1, k)
                weights = np.asarray(influences[1], dtype=np.float64).reshape(-1, k)
                geom_bind = _np_matrix(self._query.GetGeomBindTransform(tc))
        if problem is None and self.rigid:
            try:
                skinned = skinlib.skin_transform(geom_bind, xforms, indices, weights, self.method)
            except ValueError as exc:
                problem = str(exc)
            else:
                deformed = Deformed(points, normals, interp) if self._shapes is not None else None
                return SkinResult(deformed, skel_to_prim @ skinned, warning)
        if problem is None and points is not None and indices.shape[0] != points.shape[0]:
            problem = f"{indices.shape[0]} joint influences for {points.shape[0]} points"
        if problem is not None:
            rest = Deformed(points, normals, interp) if self._shapes is not None else None
            return SkinResult(rest, None, f"{self.name}: {problem}: skinning not applied (rest pose)")
        if points is None:
            return SkinResult(None, None, warning)  # vertex influences on a gprim without points: nothing to skin
        try:
            skinned = skinlib.skin_points(points, geom_bind, xforms, indices, weights, self.method)
            if normals is not None:
                normals, interp = self._skin_normals(normals, interp, geom_bind, xforms, indices, weights, tc)
        except ValueError as exc:
            return SkinResult(None, None, f"{self.name}: {exc}: skinning not applied (rest pose)")
        skinned = skinned @ skel_to_prim[:3, :3].T + skel_to_prim[:3, 3]
        if normals is not None:
            normals = normals @ np.linalg.inv(skel_to_prim[:3, :3])  # rows times M^-1 = M^-T n
            normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        return SkinResult(Deformed(skinned, normals, interp), None, warning)

    def _joint_xforms(self, tc) -> tuple[np.ndarray | None, str | None]:
        values = self._skel.ComputeSkinningTransforms(tc)
        num_skel = len(self._skel.GetJointOrder())
        if values is None or len(values) != num_skel or num_skel == 0:
            return None, f"skeleton {self._skeleton.GetPath()} has no pose (no animation, rest or bind transforms)"
        xforms = _np_matrices(values)
        if self._joint_map is not None:
            m = self._joint_map
            xforms = np.where((m >= 0)[:, None, None], xforms[np.maximum(m, 0)], np.eye(4))
        return xforms, None

    def _blend(self, points, normals, interp, tc):
        weights = self._anim.ComputeBlendShapeWeights(tc)
        if weights is None:
            return points, normals, None
        weights = np.asarray(weights, dtype=np.float64).reshape(-1)
        if self._shape_map is not None:
            m = self._shape_map
            weights = np.where(m >= 0, weights[np.clip(m, 0, max(weights.size - 1, 0))] if weights.size else 0.0, 0.0)
        if weights.size != self._shapes.num_shapes:
            return points, normals, (f"{self.name}: {weights.size} blend shape weights for "
                                     f"{self._shapes.num_shapes} blend shapes: not applied")
        if points.shape[0] <= int(self._shapes.offset_point.max(initial=-1)):
            return points, normals, f"{self.name}: blend shape offsets beyond its points: not applied"
        sub = skinlib.sub_shape_weights(weights, self._shapes)
        per_point = normals if (normals is not None and interp in ("vertex", "varying")
                                and normals.shape[0] == points.shape[0]) else None
        points, moved = skinlib.apply_blend_shapes(points, sub, self._shapes, per_point)
        return points, (moved if per_point is not None else normals), None

    def _skin_normals(self, normals, interp, geom_bind, xforms, indices, weights, tc):
        num_points = indices.shape[0]
        if interp in ("vertex", "varying") and normals.shape[0] == num_points:
            point_of = None
        elif interp == "faceVarying" and self.prim.IsA(UsdGeom.Mesh):
            fvi = UsdGeom.Mesh(self.prim).GetFaceVertexIndicesAttr().Get(tc)
            point_of = np.asarray(fvi if fvi is not None else [], dtype=np.int64).reshape(-1)
            if point_of.size != normals.shape[0] or (point_of.size and point_of.max() >= num_points):
                return None, ""
        else:
            return None, ""  # uniform / constant / ill-sized normals: computed from the skinned points
        return skinlib.skin_normals(normals, geom_bind, xforms, indices, weights, self.method, point_of), interp


def _remap_indices(mapper, num_source: int, num_target: int) -> np.ndarray | None:
    """Per target element (the prim's order) its source element (-1: none); None for an identity mapper."""
    if mapper is None or mapper.IsIdentity():
        return None
    mapped = np.asarray(mapper.Remap(Vt.IntArray(list(range(num_source))), None, 1, -1), dtype=np.int64)
    out = np.full(num_target, -1, np.int64)
    out[: min(num_target, mapped.size)] = mapped.reshape(-1)[:num_target]
    return out


def _vec3(values) -> np.ndarray | None:
    if values is None or len(values) == 0:
        return None
    return np.asarray(values, dtype=np.float64).reshape(-1, 3)


class SkinIndex:
    """The skinned prims of one stage, found as the namespace walk meets their ``SkelRoot``.

    Attributes
    ----------
    warnings : list of str
        Bindings UsdSkel refused or data it would not use, in order found.
    """

    def __init__(self):
        self._cache = None  # a UsdSkel.Cache, made at the first SkelRoot
        self._bindings: dict[str, SkinBinding] = {}
        self._roots: list[Sdf.Path] = []
        self.warnings: list[str] = []

    def __bool__(self) -> bool:
        return bool(self._bindings)

    def add_root(self, prim, predicate) -> None:
        """Populate the skeletons and bindings under the ``SkelRoot`` ``prim`` (nested roots once)."""
        path = prim.GetPath()
        if any(path.HasPrefix(root) for root in self._roots):
            return
        self._roots.append(path)
        from pxr import UsdSkel  # imported when a stage has skinning (loading it costs 10-20 ms)

        if self._cache is None:
            self._cache = UsdSkel.Cache()
        root = UsdSkel.Root(prim)
        if not self._cache.Populate(root, predicate):
            self.warnings.append(f"{path}: UsdSkel cannot read this SkelRoot: skinning not applied")
            return
        for binding in self._cache.ComputeSkelBindings(root, predicate):  # skeletons under the root
            skel_query = self._cache.GetSkelQuery(binding.GetSkeleton())
            if not skel_query:
                self.warnings.append(f"{binding.GetSkeleton().GetPath()}: invalid skeleton: its prims are not "
                                     "skinned")
                continue
            for query in binding.GetSkinningTargets():  # the prims bound to this skeleton
                target = query.GetPrim()
                key = str(target.GetPath())
                b = SkinBinding(target, binding.GetSkeleton().GetPrim(), skel_query, query, key)
                self.warnings.extend(b.static_warnings)
                self._bindings[key] = b

    def binding(self, prim) -> SkinBinding | None:
        """The skinning of ``prim`` (looked up by its path, an instance proxy's included), or None."""
        return self._bindings.get(str(prim.GetPath())) if self._bindings else None

    @property
    def bindings(self) -> list[SkinBinding]:
        return list(self._bindings.values())

    @property
    def seconds(self) -> float:
        """Time spent skinning so far, every prim."""
        return float(sum(b.seconds for b in self._bindings.values()))
