"""UsdSkel skinning through StageScene.frame: the same geometry as UsdSkel.BakeSkinning's baked copy.

Every consumer reads ``StageScene.frame``, so the checks are made there (points, bounds, rigid
transforms against the baked stage) and on the id AOV (render_frame) against a ray cast of the
baked copy; caching (a skinned prim without animated input is read once) and refusals are checked
on stages built here; CesiumMan (the corpus' skinned walk cycle) when the corpus is present.
"""

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel

from semantics_cli.frameblock.autocam import frame_bounds
from semantics_cli.model.camera import Camera
from semantics_cli.render import RenderConfig, has_embree, primary_hits, render_frame
from semantics_cli.usd.stage import StageScene
from tests import skel_helpers as S
from tests.usd_helpers import CORPUS, needs_corpus

CESIUM_MAN = CORPUS / "usdwg_usdz" / "USDZ" / "CesiumMan" / "CesiumMan.usdz"


def _pair(tmp_path, **kwargs):
    src = tmp_path / "leg.usda"
    S.build_skinned_stage(src, **kwargs)
    baked = S.baked_copy(src, tmp_path / "leg.baked.usdc")
    return StageScene.open(src), StageScene.open(baked)


@pytest.mark.parametrize("method", ["classicLinear", "dualQuaternion"])
def test_frames_equal_the_baked_stage(tmp_path, method):
    scene, baked = _pair(tmp_path, method=method)
    assert scene.objects == baked.objects
    assert not [w for w in scene.warnings if "skin" in w.lower()]
    for t in S.FRAMES:
        a, b = scene.frame(t), baked.frame(t)
        for k in range(a.num_objects):
            pa, pb = S.object_points(a, k), S.object_points(b, k)
            assert pa.shape == pb.shape, a.paths[k]
            assert np.abs(pa - pb).max() < 2e-6, (a.paths[k], t)
        assert np.abs(a.bounds - b.bounds).max() < 2e-6
        # the rigid prims' transforms are the baked xforms (BakeSkinning rewrites them)
        assert np.abs(a.world_from_object - b.world_from_object).max() < 2e-6
        assert np.abs(a.normals - b.normals).max() < 1e-4  # computed from the same skinned points
    tube = scene.objects.index("/World/Leg/Tube")
    assert np.abs(scene.frame(10.0).bounds[tube] - scene.frame(1.0).bounds[tube]).max() > 0.5


def test_skinned_points_move_and_static_parts_stay_cached(tmp_path):
    scene, _ = _pair(tmp_path)
    paths = scene.objects
    floor, tube = paths.index("/World/Floor"), paths.index("/World/Leg/Tube")
    first = scene.frame(1.0)
    assert not first.dynamic[floor] and first.dynamic[tube]
    reads = scene.stats["prim_reads"]
    last = scene.frame(10.0)
    # only the five skinned prims are read again; the floor's triangles are the very same
    assert scene.stats["prim_reads"] == reads + 5
    assert np.array_equal(S.object_points(first, floor), S.object_points(last, floor))
    assert np.abs(last.bounds[tube] - first.bounds[tube]).max() > 0.5
    assert scene.skinning_seconds > 0.0


def test_skinned_prim_without_animated_input_is_static(tmp_path):
    path = tmp_path / "still.usda"
    S.build_skinned_stage(path, animated=False)
    scene = StageScene.open(path)
    assert scene.stats["dynamic_objects"] == 0
    a = scene.frame(1.0)
    reads = scene.stats["prim_reads"]
    b = scene.frame(7.0)
    assert scene.stats["prim_reads"] == reads
    assert np.array_equal(a.vertices, b.vertices)


@pytest.mark.skipif(not has_embree, reason="embreex not installed")
@pytest.mark.parametrize("method", ["classicLinear", "dualQuaternion"])
def test_id_aov_equals_ray_cast_of_baked_stage(tmp_path, method):
    scene, baked = _pair(tmp_path, method=method)
    _id_aov_agreement(scene, baked, S.FRAMES, width=96, height=72)


def _camera(scene, times, width, height) -> Camera:
    boxes = [scene.frame(t).bounds for t in times]
    b = np.concatenate(boxes)
    b = b[np.isfinite(b).all(axis=(1, 2))]
    auto = frame_bounds(np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)]), scene.up_axis, width, height)
    return Camera("", auto.world_from_cam, "perspective", auto.focal_length, auto.horizontal_aperture,
                  auto.vertical_aperture, 0.0, 0.0, auto.near, auto.far, width, height)


def _id_aov_agreement(scene, baked, times, width, height):
    """The id AOV of ``scene`` equals a ray cast of ``baked`` on >= 99.5 % of all pixels and of the drawn ones."""
    camera = _camera(baked, times, width, height)
    config = RenderConfig(spp=1, aovs=frozenset({"object_id"}))
    ys, xs = np.divmod(np.arange(width * height), width)
    worst = 1.0
    for t in times:
        a, b = scene.frame(t), baked.frame(t)
        ids = render_frame(a, camera, config).object_id.reshape(-1)
        ref = primary_hits(b, camera, None, xs + 0.5, ys + 0.5)
        assert (ref >= 0).mean() > 0.04  # the character is in view
        drawn = (ids >= 0) | (ref >= 0)
        worst = min(worst, float(np.mean(ids == ref)), float(np.mean(ids[drawn] == ref[drawn])))
    assert worst >= 0.995, worst
    return camera


def test_instanced_skel_roots_each_bind_their_own_animation(tmp_path):
    """Two instances of one SkelRoot, each binding another animation: skinned per instance."""
    path = tmp_path / "crowd.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(10)
    UsdSkel.Root.Define(stage, "/Asset").GetPrim().SetSpecifier(Sdf.SpecifierClass)
    skel = UsdSkel.Skeleton.Define(stage, "/Asset/Skel")
    skel.CreateJointsAttr(["a", "a/b"])
    bind = [Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 1, 0))]
    skel.CreateBindTransformsAttr(bind)
    skel.CreateRestTransformsAttr(bind)
    mesh = UsdGeom.Mesh.Define(stage, "/Asset/Box")
    pts = [(x, y, z) for z in (-0.2, 0.2) for y in (0, 2) for x in (-0.2, 0.2)]
    mesh.CreatePointsAttr(pts)
    mesh.CreateFaceVertexCountsAttr([4] * 6)
    mesh.CreateFaceVertexIndicesAttr([0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5])
    mesh.CreateSubdivisionSchemeAttr("none")
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, 1).Set([0 if p[1] == 0 else 1 for p in pts])
    binding.CreateJointWeightsPrimvar(False, 1).Set([1.0] * 8)
    for name, angle in (("A", 30.0), ("B", -60.0)):
        anim = UsdSkel.Animation.Define(stage, f"/Anims/{name}")
        anim.CreateJointsAttr(["a", "a/b"])
        anim.CreateTranslationsAttr([Gf.Vec3f(0), Gf.Vec3f(0, 1, 0)])
        anim.CreateScalesAttr([Gf.Vec3h(1, 1, 1)] * 2)
        rot = anim.CreateRotationsAttr()
        for t in range(1, 11):
            rot.Set([Gf.Quatf(1), Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 0, 1), angle * (t - 1) / 9).GetQuat())], t)
    for i, name in enumerate("AB"):
        inst = stage.DefinePrim(f"/World/Char{i}", "SkelRoot")
        inst.GetReferences().AddInternalReference("/Asset")
        inst.SetInstanceable(True)
        UsdGeom.Xformable(inst).AddTranslateOp().Set(Gf.Vec3d(3.0 * i, 0, 0))
        UsdSkel.BindingAPI.Apply(inst).CreateAnimationSourceRel().SetTargets([f"/Anims/{name}"])
    stage.GetRootLayer().Save()
    scene = StageScene.open(path)
    baked = StageScene.open(S.baked_copy(path, tmp_path / "crowd.baked.usdc"))
    assert scene.objects == baked.objects == ("/World/Char0/Box", "/World/Char1/Box")
    for t in (1.0, 6.0, 10.0):
        a, b = scene.frame(t), baked.frame(t)
        assert np.abs(a.vertices - b.vertices).max() < 2e-6
    tip = scene.frame(10.0).bounds[:, 1, 0] - np.array([0.0, 3.0])
    assert abs(tip[0] - tip[1]) > 0.3  # the two instances are posed differently


def test_bad_binding_is_left_in_rest_pose_with_a_warning(tmp_path):
    path = tmp_path / "bad.usda"
    stage = S.build_skinned_stage(path, with_blend_shapes=False)
    tube = UsdSkel.BindingAPI(stage.GetPrimAtPath("/World/Leg/Tube"))
    n = len(tube.GetJointIndicesPrimvar().Get())
    tube.GetJointIndicesPrimvar().Set([7] * n)  # the skeleton has 3 joints
    stage.GetRootLayer().Save()
    scene = StageScene.open(path)
    frame = scene.frame(10.0)
    k = scene.objects.index("/World/Leg/Tube")
    rest = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath("/World/Leg/Tube")).GetPointsAttr().Get(), np.float64)
    world = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Leg/Tube")).ComputeLocalToWorldTransform(10.0)
    expected = rest @ np.asarray(world)[:3, :3] + np.asarray(world)[3, :3]
    got = np.unique(np.round(S.object_points(frame, k), 6), axis=0)  # normals split some points
    assert np.abs(got - np.unique(np.round(expected, 6), axis=0)).max() < 1e-5
    assert any("/World/Leg/Tube" in w and "skinning not applied" in w for w in scene.warnings)


@needs_corpus
@pytest.mark.skipif(not has_embree, reason="embreex not installed")
def test_cesium_man_id_aov_equals_ray_cast_of_baked_copy(tmp_path):
    scene = StageScene.open(CESIUM_MAN)
    baked = StageScene.open(S.baked_copy(CESIUM_MAN, tmp_path / "CesiumMan.baked.usdc"))
    assert not [w for w in scene.warnings if "skin" in w.lower()]
    times = (1.0, 13.0, 25.0, 37.0, 48.0)  # the walk cycle's time samples
    for t in times:
        a, b = scene.frame(t), baked.frame(t)
        assert np.abs(a.vertices - b.vertices).max() < 1e-5
    camera = _id_aov_agreement(scene, baked, times, width=120, height=160)
    # the check can tell poses apart: two frames of the walk differ on more than half a percent of the pixels
    ys, xs = np.divmod(np.arange(120 * 160), 120)
    first, middle = (primary_hits(baked.frame(t), camera, None, xs + 0.5, ys + 0.5) for t in (1.0, 25.0))
    assert np.mean(first == middle) < 0.99


@pytest.mark.skipif(not has_embree, reason="embreex not installed")
def test_encode_and_render_report_their_skinning_time(tmp_path):
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    src = tmp_path / "leg.usda"
    S.build_skinned_stage(src)
    enc = tmp_path / "leg.encoded.usda"
    rep = encode_scene(EncodeConfig(scene=src, output=enc, camera="auto", bits=8, resolution=(64, 48), frames="1-3"))
    assert all(f.skinning_seconds > 0 for f in rep.frames)
    assert 0 < rep.skinning_ms_per_frame < rep.mean_frame_ms
    out = render_sequence(RenderJobConfig(scene=enc, output=str(tmp_path / "r.####.exr"), frames="2-3", spp=1,
                                          max_depth=1, aovs=("mask",)))
    assert all(0 < f.skinning_seconds < f.seconds for f in out.frames)


def test_skinned_mesh_topology_change_is_seen(tmp_path):
    """A skinned mesh keeps its triangulation between frames, unless its topology is time sampled and changes."""
    path = tmp_path / "flip.usda"
    stage = S.build_skinned_stage(path, with_blend_shapes=False)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Leg/Tube"))
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
    faces = np.split(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()), np.cumsum(counts)[:-1])
    flipped = np.concatenate([f[::-1] for f in faces]).tolist()
    attr = mesh.GetFaceVertexIndicesAttr()
    attr.Set(np.concatenate(faces).tolist(), 1.0)
    attr.Set(flipped, 6.0)
    stage.GetRootLayer().Save()
    scene = StageScene.open(path)
    k = scene.objects.index("/World/Leg/Tube")

    def volume(t):
        f = scene.frame(t)
        p = f.vertices[f.triangles[f.tri_object == k]]
        return np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0

    assert volume(1.0) > 0 and volume(3.0) > 0  # read twice with one topology
    assert volume(7.0) < 0  # the faces turned over at 6


def test_skinned_prototype_of_a_point_instancer_equals_the_baked_stage(tmp_path):
    """The leg as a PointInstancer's prototype: every instance skinned, placed by the instancer."""
    asset = tmp_path / "leg.usda"
    S.build_skinned_stage(asset)
    path = tmp_path / "crowd.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(10)
    pi = UsdGeom.PointInstancer.Define(stage, "/Crowd")
    proto = stage.DefinePrim("/Crowd/Protos/Leg")
    proto.GetReferences().AddReference(str(asset), "/World")
    pi.CreatePrototypesRel().SetTargets([proto.GetPath()])
    pi.CreateProtoIndicesAttr([0, 0, 0])
    pi.CreatePositionsAttr([(0, 0, 0), (5, 0, 0), (0, 0, 5)])
    stage.GetRootLayer().Save()
    scene = StageScene.open(path)
    baked = StageScene.open(S.baked_copy(path, tmp_path / "crowd.baked.usdc"))
    assert len(scene.objects) == 3 * 6 and scene.objects == baked.objects
    for t in (1.0, 7.0):
        a, b = scene.frame(t), baked.frame(t)
        assert np.abs(a.vertices - b.vertices).max() < 2e-6 and np.abs(a.bounds - b.bounds).max() < 2e-6
