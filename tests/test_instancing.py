"""usd/traversal + usd/instancing through StageScene: native instances and PointInstancers.

Real USD stages built in temp dirs (and corpus scenes when present).
"""

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from semantics_cli.usd.stage import StageScene
from tests import usd_helpers as H


# -------------------------------------------------------------- instancing
def test_native_instances_share_one_prototype_read(tmp_path):
    stage, path = H.new_stage(tmp_path)
    H.add_cube_mesh(stage, "/Proto/Geo/Cube")
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    for name, x in (("A", -3.0), ("B", 4.0)):
        inst = UsdGeom.Xform.Define(stage, f"/World/{name}")
        inst.AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
        inst.GetPrim().GetReferences().AddInternalReference("/Proto")
        inst.GetPrim().SetInstanceable(True)
    stage.Save()
    s = StageScene.open(path)
    assert s.objects == ("/World/A/Geo/Cube", "/World/B/Geo/Cube")
    assert s.anchors == ("/World/A", "/World/B")
    fs = s.frame(0)
    centres = fs.bounds.mean(axis=1)
    np.testing.assert_allclose(centres, [[-3, 0, 0], [4, 0, 0]], atol=1e-12)
    assert s.stats["prim_reads"] == 1 and s.stats["sources"] == 1
    for k, p in enumerate(s.objects):
        np.testing.assert_allclose(fs.world_from_object[k], H.world_matrix(stage, p, 0))
    # same as a TraverseInstanceProxies walk
    walked = [str(p.GetPath()) for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Mesh)]
    assert list(s.objects) == walked


def test_animated_prototype_is_read_once_per_frame(tmp_path):
    stage, path = H.new_stage(tmp_path)
    proto = H.add_cube_mesh(stage, "/Proto/Cube")
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    for t in range(3):
        proto.GetPointsAttr().Set(
            Vt.Vec3fArray.FromNumpy((np.array(H.CUBE_POINTS) * (t + 1)).astype(np.float32)), t
        )
    for i in range(4):
        inst = UsdGeom.Xform.Define(stage, f"/I{i}")
        inst.AddTranslateOp().Set(Gf.Vec3d(10 * i, 0, 0))
        inst.GetPrim().GetReferences().AddInternalReference("/Proto")
        inst.GetPrim().SetInstanceable(True)
    stage.Save()
    s = StageScene.open(path)
    for t in range(3):
        fs = s.frame(t)
        np.testing.assert_allclose(np.ptp(fs.bounds, axis=1), t + 1.0)
        np.testing.assert_allclose(fs.bounds.mean(axis=1)[:, 0], [0, 10, 20, 30], atol=1e-9)
        assert s.stats["prim_reads"] == t + 1  # one read per frame for the 4 instances
    assert fs.dynamic.all() and s.stats["dynamic_objects"] == 4


def test_instancer_inside_its_own_prototype_is_refused(tmp_path):
    stage, path = H.new_stage(tmp_path)
    UsdGeom.Sphere.Define(stage, "/R/Ball")
    inner = UsdGeom.PointInstancer.Define(stage, "/R/P")  # instances its own ancestor: a cycle
    inner.CreatePrototypesRel().SetTargets([Sdf.Path("/R")])
    inner.CreateProtoIndicesAttr([0])
    inner.CreatePositionsAttr([(0, 0, 0)])
    outer = UsdGeom.PointInstancer.Define(stage, "/Q")
    outer.CreatePrototypesRel().SetTargets([Sdf.Path("/R")])
    outer.CreateProtoIndicesAttr([0, 0])
    outer.CreatePositionsAttr([(0, 0, 0), (3, 0, 0)])
    stage.Save()
    s = StageScene.open(path)
    assert s.objects == ("/Q/instance_0/R/Ball", "/Q/instance_1/R/Ball")
    assert any("contains the instancer" in w for w in s.warnings)
    np.testing.assert_allclose(s.frame(0).bounds.mean(axis=1), [[0, 0, 0], [3, 0, 0]], atol=1e-9)


def test_point_instancer(tmp_path):
    stage, path = H.new_stage(tmp_path)
    pi = H.build_point_instancer(stage)
    UsdGeom.Cube.Define(stage, "/World/Plain")
    stage.Save()
    s = StageScene.open(path)
    expected = [
        "/World/PI/instance_0/Ball/Sphere",
        "/World/PI/instance_1/Ball/Sphere",
        "/World/PI/instance_0/Box",
        "/World/PI/instance_2/Box",
        "/World/PI/instance_3/Box",
        "/World/PI/instance_3/Spike",
        "/World/Plain",
    ]
    assert sorted(s.objects) == sorted(expected)
    assert all(
        a == "/World/PI" for p, a in zip(s.objects, s.anchors, strict=True) if p.startswith("/World/PI")
    )
    assert not any("/Protos/" in p or p.startswith("/World/Elsewhere") for p in s.objects)
    k = {p: i for i, p in enumerate(s.objects)}

    def shown(t):
        fs = s.frame(t)
        return {p for p in s.objects if fs.present[k[p]]}, fs

    on, fs = shown(0)  # protoIndices [0, 0, 1, 1]; id 3 deactivated
    assert on == {
        "/World/PI/instance_0/Ball/Sphere",
        "/World/PI/instance_1/Ball/Sphere",
        "/World/PI/instance_2/Box",
        "/World/Plain",
    }
    xfs = np.array(pi.ComputeInstanceTransformsAtTime(Usd.TimeCode(0), Usd.TimeCode(0))).transpose(0, 2, 1)
    world = H.world_matrix(stage, "/World/PI", 0)
    for inst, path_ in ((0, "/World/PI/instance_0/Ball/Sphere"), (2, "/World/PI/instance_2/Box")):
        np.testing.assert_allclose(fs.world_from_object[k[path_]], world @ xfs[inst])
        np.testing.assert_allclose(fs.bounds[k[path_]].mean(0), [2 * inst, 10, 0], atol=1e-9)
    on, _ = shown(5)  # invisibleIds [1]
    assert on == {"/World/PI/instance_0/Ball/Sphere", "/World/PI/instance_2/Box", "/World/Plain"}
    on, _ = shown(10)  # protoIndices [1, 0, 1, 2], id 1 invisible, id 3 deactivated
    assert on == {"/World/PI/instance_0/Box", "/World/PI/instance_2/Box", "/World/Plain"}
    assert s.stats["static_objects"] == 1


def test_point_instancer_velocities_and_scales(tmp_path):
    stage, path = H.new_stage(tmp_path)
    stage.SetTimeCodesPerSecond(24)
    pi = UsdGeom.PointInstancer.Define(stage, "/PI")
    UsdGeom.Cube.Define(stage, "/PI/P/Cube")
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/PI/P")])
    pi.CreateProtoIndicesAttr([0, 0])
    pi.CreatePositionsAttr().Set([(0, 0, 0), (5, 0, 0)], 0)
    pi.CreateVelocitiesAttr().Set([(24, 0, 0), (0, 0, 0)], 0)  # 1 unit per time code
    pi.CreateScalesAttr([(1, 1, 1), (2, 2, 2)])
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(3)
    np.testing.assert_allclose(fs.bounds[:, :, 0], [[2, 4], [3, 7]], atol=1e-9)
    assert fs.dynamic.all()


@H.needs_corpus
def test_corpus_point_instancers():
    base = H.CORPUS / "openusd_PointInstancers"
    s = StageScene.open(base / "testUsdImagingGLPointInstancer/pi_varying.usda")
    assert not any("/Protos/" in p for p in s.objects)
    # purpose proxy and guide instancers are pruned with their instances
    assert not any(p.startswith(("/Instancer__DEFAULT", "/Instancer6Hidden")) for p in s.objects)
    assert not any("HiddenSphere" in p for p in s.objects)  # static invisible / guide inside prototypes
    on = lambda t: sorted(s.objects[i] for i in np.flatnonzero(s.frame(t).present))  # noqa: E731
    assert on(1) == ["/Instancer0_3/instance_1/Proto2/Cube"]  # invisibleIds [0, 2]; Proto1 is purpose proxy
    assert on(2) == ["/Instancer0_3/instance_2/Proto2/Cube"]
    # the invisible "Protos" scope above the prototype roots does not count
    assert on(7) == ["/Instancer7/instance_0/Proto1/Cube", "/Instancer7/instance_1/Proto2/Cube"]
    fs8, fs9 = s.frame(8), s.frame(9)  # animated scales 0.5 -> 5
    i = s.objects.index("/Instancer8_9/instance_0/Proto1/Cube")
    np.testing.assert_allclose(np.ptp(fs9.bounds[i], axis=0) / np.ptp(fs8.bounds[i], axis=0), 10.0)

    nested = StageScene.open(base / "testUsdImagingGLPointInstancer/ni_pi.usda")
    assert len(nested.objects) == 8
    assert "/World/PointInstancer/instance_2/Model/Geom/DG_PointInstancer/instance_1/Cube1" in nested.objects
    assert "/World/Prop/Model/Geom/DG_PointInstancer/instance_0/Cube1" in nested.objects
    assert set(nested.anchors) == {"/World/PointInstancer", "/World/Prop/Model"}
    fs = nested.frame(0)
    assert fs.present.all() and nested.stats["prim_reads"] == 1
    k = nested.objects.index("/World/PointInstancer/instance_1/Model/Geom/DG_PointInstancer/instance_1/Cube1")
    np.testing.assert_allclose(fs.bounds[k].mean(0), [5, 3, 3], atol=1e-9)

    spheres = StageScene.open(base / "testUsdImagingGLInstancing/ni_pi.usda")
    assert len(spheres.objects) == 50 and all(p.endswith("/ValidPrototype") for p in spheres.objects)
    fs = spheres.frame(0)
    assert fs.present.all() and spheres.stats["prim_reads"] == 1
    k = spheres.objects.index("/World/sphereInstancer_2/Instancer/instance_6/ValidPrototype")
    np.testing.assert_allclose(fs.bounds[k].mean(0), [-1000 + 200, 200, 0], atol=1e-9)
