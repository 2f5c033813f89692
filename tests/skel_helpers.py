"""Skinned stages built with the USD API for the skinning tests, and their UsdSkel.BakeSkinning copies."""

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

JOINTS = ["hip", "hip/knee", "hip/knee/ankle"]
# BakeSkinning bakes the input's sample times (interpolating between them, as skinning does not), so the
# animation is sampled on every frame and compared there
FRAMES = (1.0, 4.0, 7.0, 10.0)


def _bar(rings=9, sides=8, height=3.0, radius=0.3):
    """A closed tube along +y as quads (rings x sides), with caps; (points, counts, indices)."""
    angle = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    y = np.linspace(0.0, height, rings)
    ring = np.stack([radius * np.cos(angle), np.zeros(sides), -radius * np.sin(angle)], axis=1)
    points = (ring[None] + y[:, None, None] * np.array([0.0, 1.0, 0.0])).reshape(-1, 3)
    i = np.arange(rings - 1)[:, None] * sides
    j = np.arange(sides)[None]
    quads = np.stack([i + j, i + (j + 1) % sides, i + sides + (j + 1) % sides, i + sides + j], axis=-1)
    bottom = np.arange(sides)[::-1]
    top = (rings - 1) * sides + np.arange(sides)
    counts = [4] * quads.reshape(-1, 4).shape[0] + [sides, sides]
    indices = np.concatenate([quads.reshape(-1), bottom, top])
    return points, counts, indices


def _rotation(axis, degrees):
    return Gf.Quatf(Gf.Rotation(Gf.Vec3d(*axis), degrees).GetQuat())


def build_skinned_stage(path, method="classicLinear", animated=True, with_blend_shapes=True):
    """A three-joint leg skinning a tube (vertex influences, geomBindTransform, blend shape with in-between),
    a rigid Cube on a joint subset, a rigid Sphere on two joints, skinned BasisCurves and Points, and an
    unskinned static floor.

    Returns the stage (saved at ``path``).
    """
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(10)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    world = UsdGeom.Xform.Define(stage, "/World")
    world.AddTranslateOp().Set(Gf.Vec3d(0.5, 0.0, -0.25))
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr([(-4, -0.1, -4), (4, -0.1, -4), (4, -0.1, 4), (-4, -0.1, 4)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    floor.CreateSubdivisionSchemeAttr("none")

    root = UsdSkel.Root.Define(stage, "/World/Leg")
    root.AddRotateYOp().Set(20.0)
    skel = UsdSkel.Skeleton.Define(stage, "/World/Leg/Skel")
    skel.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.2, 0.0))
    skel.CreateJointsAttr(JOINTS)
    rest = [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, y, 0)) for y in (0.0, 1.0, 1.0)]
    world_bind = [Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, y, 0)) for y in (0.0, 1.0, 2.0)]
    skel.CreateBindTransformsAttr(world_bind)
    skel.CreateRestTransformsAttr(rest)

    anim = UsdSkel.Animation.Define(stage, "/World/Leg/Skel/Anim")
    anim.CreateJointsAttr(JOINTS)
    anim.CreateTranslationsAttr([Gf.Vec3f(0, 0, 0), Gf.Vec3f(0, 1, 0), Gf.Vec3f(0, 1, 0)])
    rotations = anim.CreateRotationsAttr()
    scales = anim.CreateScalesAttr()
    weights = anim.CreateBlendShapeWeightsAttr()
    anim.CreateBlendShapesAttr(["bulge"])
    for t in np.arange(1.0, 11.0) if animated else (None,):
        s = 0.0 if t is None else float(t - 1.0) / 9.0
        value = [_rotation((1, 0, 0), 25 * s), _rotation((0, 0, 1), 80 * s), _rotation((1, 1, 0), -60 * s)]
        scale = [Gf.Vec3h(1, 1, 1), Gf.Vec3h(1, 1.0 + 0.3 * s, 1), Gf.Vec3h(1, 1, 1)]
        time = Usd.TimeCode.Default() if t is None else Usd.TimeCode(float(t))
        rotations.Set(value, time)
        scales.Set(scale, time)
        weights.Set([0.0 if t is None else 1.6 * s], time)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    points, counts, indices = _bar()
    mesh = UsdGeom.Mesh.Define(stage, "/World/Leg/Tube")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(indices.tolist()))
    mesh.CreateSubdivisionSchemeAttr("none")
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateSkinningMethodAttr(method)
    # points live 0.2 lower than the skeleton's bind pose expects: the geomBindTransform lifts them
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 0.2, 0)))
    y = points[:, 1] + 0.2
    w_knee = np.clip(1.0 - np.abs(y - 1.0), 0.0, 1.0)
    w_ankle = np.clip(y - 1.0, 0.0, 1.0) * (y > 1.0)
    w_hip = np.clip(1.0 - w_knee - w_ankle, 0.0, 1.0)
    infl_w = np.stack([w_hip, w_knee, w_ankle], axis=1)
    infl_w /= infl_w.sum(axis=1, keepdims=True)
    ji = binding.CreateJointIndicesPrimvar(False, 3)
    ji.Set(Vt.IntArray(np.tile([0, 1, 2], points.shape[0]).tolist()))
    jw = binding.CreateJointWeightsPrimvar(False, 3)
    jw.Set(Vt.FloatArray(infl_w.reshape(-1).astype(np.float32).tolist()))
    if with_blend_shapes:
        shape = UsdSkel.BlendShape.Define(stage, "/World/Leg/Tube/bulge")
        mid = np.flatnonzero(np.abs(points[:, 1] - 1.5) < 0.6)
        radial = points[mid] * np.array([1.0, 0.0, 1.0])
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy((0.8 * radial).astype(np.float32)))
        shape.CreatePointIndicesAttr(Vt.IntArray(mid.tolist()))
        inbetween = shape.CreateInbetween("half")
        inbetween.SetWeight(0.5)
        inbetween.SetOffsets(Vt.Vec3fArray.FromNumpy((0.1 * radial).astype(np.float32)))
        binding.CreateBlendShapesAttr(["bulge"])
        binding.CreateBlendShapeTargetsRel().SetTargets([shape.GetPath()])

    # a rigid cube on the ankle, through a joint subset naming only that joint
    cube = UsdGeom.Cube.Define(stage, "/World/Leg/Foot")
    cube.CreateSizeAttr(0.5)
    cb = UsdSkel.BindingAPI.Apply(cube.GetPrim())
    cb.CreateJointsAttr(["hip/knee/ankle"])
    cb.CreateGeomBindTransformAttr(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0.3, 2.2, 0)))
    cb.CreateJointIndicesPrimvar(True, 1).Set([0])
    cb.CreateJointWeightsPrimvar(True, 1).Set([1.0])
    cb.CreateSkinningMethodAttr(method)
    # a rigid sphere halfway between two joints
    sphere = UsdGeom.Sphere.Define(stage, "/World/Leg/Knee")
    sphere.CreateRadiusAttr(0.25)
    sb = UsdSkel.BindingAPI.Apply(sphere.GetPrim())
    sb.CreateGeomBindTransformAttr(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(-0.4, 1.0, 0)))
    sb.CreateJointIndicesPrimvar(True, 2).Set([0, 1])
    sb.CreateJointWeightsPrimvar(True, 2).Set([0.4, 0.6])
    sb.CreateSkinningMethodAttr(method)
    # skinned curves and points (point-based prims other than meshes)
    hair = UsdGeom.BasisCurves.Define(stage, "/World/Leg/Hair")
    hair_points = np.array([[0.35, y, 0.0] for y in np.linspace(0.2, 2.6, 7)])
    hair.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(hair_points.astype(np.float32)))
    hair.CreateCurveVertexCountsAttr([7])
    hair.CreateTypeAttr("cubic")
    hair.CreateBasisAttr("bspline")
    hair.CreateWrapAttr("pinned")
    hair.CreateWidthsAttr([0.05])
    hair.SetWidthsInterpolation("constant")
    dots = UsdGeom.Points.Define(stage, "/World/Leg/Dots")
    dots.CreatePointsAttr(Vt.Vec3fArray.FromNumpy((hair_points * [-1, 1, 1]).astype(np.float32)))
    dots.CreateWidthsAttr([0.1])
    dots.SetWidthsInterpolation("constant")
    for prim, pts in ((hair, hair_points), (dots, hair_points)):
        b = UsdSkel.BindingAPI.Apply(prim.GetPrim())
        b.CreateSkinningMethodAttr(method)
        knee = np.clip(pts[:, 1] - 0.5, 0.0, 1.0)
        b.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray(np.tile([0, 1], len(pts)).tolist()))
        b.CreateJointWeightsPrimvar(False, 2).Set(
            Vt.FloatArray(np.stack([1.0 - knee, knee], axis=1).reshape(-1).astype(np.float32).tolist()))
    UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateSkeletonRel().SetTargets([skel.GetPath()])
    stage.GetRootLayer().Save()
    return stage


def baked_copy(src, dst):
    """``src`` flattened into ``dst`` (instances made plain, which BakeSkinning needs) and baked there."""
    flat = Usd.Stage.Open(str(src)).Flatten()
    flat.Export(str(dst))
    stage = Usd.Stage.Open(str(dst))
    for prim in list(stage.Traverse()):  # the few instanceable prims
        if prim.IsInstanceable():
            prim.SetInstanceable(False)
    assert UsdSkel.BakeSkinning(stage.Traverse())
    stage.GetRootLayer().Save()
    return dst


def object_points(frame, k):
    """World points of object ``k``'s triangles (every vertex its triangles use), in vertex order."""
    return frame.vertices[np.unique(frame.triangles[frame.tri_object == k])]


__all__ = ["FRAMES", "baked_copy", "build_skinned_stage", "object_points"]
