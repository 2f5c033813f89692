"""StageScene, the facade: opening, metadata, caching of static prims, materials, info, bounds.

Real USD stages built in temp dirs (and corpus scenes when present).
"""

from pathlib import Path

import numpy as np
import pytest
from pxr import UsdGeom, UsdSemantics, UsdShade, Vt

from semantics_cli.errors import SceneError
from semantics_cli.model.frames import parse_frames
from semantics_cli.model.subdiv.levels import SubdivisionOptions
from semantics_cli.usd.stage import StageScene
from tests import usd_helpers as H


# ------------------------------------------------------------- open & metadata
def test_open_errors_are_one_line_scene_errors(tmp_path, capfd):
    (tmp_path / "junk.usda").write_text("hello, not usd\n")
    (tmp_path / "broken.usda").write_text('#usda 1.0\ndef Xform "A" {\n  bogus!!\n}\n')
    (tmp_path / "notes.txt").write_text("x")
    cases = {
        tmp_path / "missing.usda": "not found",
        tmp_path: "directory",
        tmp_path / "junk.usda": "cannot open",
        tmp_path / "broken.usda": "broken.usda:3",
        tmp_path / "notes.txt": "file format",
    }
    for path, fragment in cases.items():
        with pytest.raises(SceneError) as info:
            StageScene.open(path)
        message = str(info.value)
        assert "\n" not in message and fragment in message, message
    captured = capfd.readouterr()
    assert "Error" not in captured.err and "Traceback" not in captured.err


def test_empty_stage_fallbacks(tmp_path):
    stage, path = H.new_stage(tmp_path)
    UsdGeom.Xform.Define(stage, "/World")
    stage.Save()
    s = StageScene.open(path)
    assert (s.start_time, s.end_time, s.has_authored_range) == (0.0, 0.0, False)
    assert (s.time_codes_per_second, s.frames_per_second) == (24.0, 24.0)
    assert s.up_axis == "Y" and s.meters_per_unit == pytest.approx(0.01)
    assert Path(s.root_layer_path) == path.resolve()
    assert s.objects == () and s.cameras() == [] and s.render_settings() is None
    fs = s.frame(0)
    assert fs.num_objects == 0 and fs.triangles.shape == (0, 3) and fs.vertices.shape == (0, 3)
    assert parse_frames(None, s.start_time, s.end_time) == [0.0]
    info = s.info()
    assert info.objects == [] and info.has_authored_range is False and info.bounds is None


def test_metadata_is_read(tmp_path):
    stage, path = H.new_stage(tmp_path)
    stage.SetStartTimeCode(-5)
    stage.SetEndTimeCode(7)
    stage.SetTimeCodesPerSecond(48)
    stage.SetFramesPerSecond(12)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.Save()
    s = StageScene.open(path)
    assert (s.start_time, s.end_time, s.has_authored_range) == (-5.0, 7.0, True)
    assert (s.time_codes_per_second, s.frames_per_second, s.up_axis, s.meters_per_unit) == (
        48.0,
        12.0,
        "Z",
        1.0,
    )


# ---------------------------------------------------------------- caching
def test_static_prims_are_read_once(tmp_path):
    stage, path = H.new_stage(tmp_path)
    for i in range(3):
        H.add_cube_mesh(stage, f"/Static{i}", translate=(3 * i, 0, 0))
    animated = H.add_cube_mesh(stage, "/Animated")
    pts = np.array(H.CUBE_POINTS)
    for t in range(10):
        animated.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((pts * (1 + 0.1 * t)).astype(np.float32)), t)
    spin = UsdGeom.Xform.Define(stage, "/Spin")
    op = spin.AddRotateZOp()
    op.Set(0.0, 0)
    op.Set(90.0, 9)
    H.add_cube_mesh(stage, "/Spin/Child", translate=(2, 0, 0))  # own ops static: parent spins
    stage.Save()
    s = StageScene.open(path)
    assert s.stats["static_objects"] == 3 and s.stats["dynamic_objects"] == 2
    for t in range(10):
        fs = s.frame(t)
        k = s.objects.index("/Spin/Child")
        np.testing.assert_allclose(fs.world_from_object[k], H.world_matrix(stage, "/Spin/Child", t), atol=1e-12)
        k = s.objects.index("/Animated")
        np.testing.assert_allclose(np.ptp(fs.bounds[k], axis=0), 1 + 0.1 * t, rtol=1e-6)
    # 3 static meshes once, the spinning child's (static) mesh once, the animated mesh every frame
    assert s.stats["prim_reads"] == 3 + 1 + 10
    assert fs.dynamic.tolist() == [False, False, False, True, True]


@H.needs_corpus
def test_corpus_varying_topology():
    path = H.CORPUS / "openusd_VaryingTopology/meshVaryingTopologyWithSharing.usda"
    s = StageScene.open(path, subdivision=SubdivisionOptions(level=0))  # the cages
    counts = {1: [4, 8, 12], 2: [8, 12, 4], 3: [12, 4, 8]}
    for t, expect in counts.items():
        fs = s.frame(t)
        assert np.bincount(fs.tri_object, minlength=3).tolist() == expect
    assert s.stats["prim_reads"] == 9
    # refined once (level 1): every cage corner becomes a quad, two triangles; the topology follows each frame
    s = StageScene.open(path, subdivision=SubdivisionOptions(level=1))
    for t in counts:
        fs = s.frame(t)
        corners = [2 * sum(UsdGeom.Mesh(s.stage.GetPrimAtPath(p)).GetFaceVertexCountsAttr().Get(t)) for p in fs.paths]
        assert np.bincount(fs.tri_object, minlength=3).tolist() == corners


# --------------------------------------------------------- labels, materials
def test_labels_materials_and_info(tmp_path):
    stage, path = H.new_stage(tmp_path)
    chair = UsdGeom.Xform.Define(stage, "/Chair")
    UsdSemantics.LabelsAPI.Apply(chair.GetPrim(), "class").CreateLabelsAttr(["chair"])
    leg = H.add_cube_mesh(stage, "/Chair/Leg")
    UsdSemantics.LabelsAPI.Apply(leg.GetPrim(), "class").CreateLabelsAttr(["leg", "chair"])
    UsdSemantics.LabelsAPI.Apply(leg.GetPrim(), "material").CreateLabelsAttr(["wood"])
    UsdGeom.Sphere.Define(stage, "/Ball")
    mat = UsdShade.Material.Define(stage, "/Looks/Red")
    UsdShade.MaterialBindingAPI.Apply(chair.GetPrim()).Bind(mat)
    pi = H.build_point_instancer(stage)
    UsdSemantics.LabelsAPI.Apply(pi.GetPrim(), "class").CreateLabelsAttr(["swarm"])
    light = stage.DefinePrim("/Sun", "DistantLight")
    assert light
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    by_path = dict(zip(fs.paths, fs.labels, strict=True))
    assert by_path["/Chair/Leg"] == ("chair", "leg", "wood")
    assert by_path["/Ball"] == ()
    assert by_path["/World/PI/instance_2/Box"] == ("swarm",)
    assert by_path["/World/PI/instance_3/Spike"] == ("swarm",)  # prototype outside: instancer's labels
    # per taxonomy, nearest first: the leg's own labels as authored, then the chair's (already listed)
    tax = dict(zip(fs.paths, fs.taxonomies, strict=True))
    assert tax["/Chair/Leg"] == (("class", ("leg", "chair")), ("material", ("wood",)))
    assert tax["/Ball"] == ()
    assert tax["/World/PI/instance_3/Spike"] == (("class", ("swarm",)),)
    assert {lab for _, labs in tax["/Chair/Leg"] for lab in labs} == set(by_path["/Chair/Leg"])
    bindings = dict(zip(s.objects, s.material_binding_paths(), strict=True))
    assert bindings["/Chair/Leg"] == "/Looks/Red" and bindings["/Ball"] == ""
    info = s.info()
    assert info.materials == ["/Looks/Red"]
    assert [(li.path, li.type) for li in info.lights] == [("/Sun", "DistantLight")]
    tri = {o.path: o.triangles for o in info.objects}
    assert tri["/Chair/Leg"] == 12 and tri["/World/PI/instance_3/Box"] == 0
    np.testing.assert_allclose(info.bounds, s.bounds_world(0))


def test_bounds_world_matches_bbox_cache(tmp_path):
    stage, path = H.new_stage(tmp_path)
    H.add_cube_mesh(stage, "/A", translate=(5, 0, 0))
    UsdGeom.Sphere.Define(stage, "/B").CreateRadiusAttr(2.0)
    stage.Save()
    s = StageScene.open(path)
    np.testing.assert_allclose(s.bounds_world(0), [[-2, -2, -2], [5.5, 2, 2]])
    fs = s.frame(0)
    b = fs.bounds[fs.present]
    np.testing.assert_allclose([b[:, 0].min(0), b[:, 1].max(0)], s.bounds_world(0), atol=1e-9)


@H.needs_corpus
def test_corpus_time_metadata():
    base = H.CORPUS / "usdwg_foundation/test_assets/foundation/stage_configuration"
    s = StageScene.open(base / "start_end_timeCode/large_start_end_timeCodes.usda")
    assert (s.start_time, s.end_time) == (-1e7, 1e7)
    with pytest.raises(ValueError, match="at most"):
        parse_frames(None, s.start_time, s.end_time)
    k = s.objects.index("/World/animatedCube")
    fs = s.frame(50)
    np.testing.assert_allclose(fs.bounds[k].mean(0), [50, 0, 0], atol=1e-9)
    # held before the first sample
    np.testing.assert_allclose(s.frame(-1e7).bounds[k].mean(0), [0, 0, 0], atol=1e-9)
    assert s.cameras() == ["/World/camera"]
    s = StageScene.open(base / "timeCodesPerSecond/timeCodesPerSecond_48.usda")
    assert (s.time_codes_per_second, s.frames_per_second, s.start_time, s.end_time) == (
        48.0,
        24.0,
        0.0,
        100.0,
    )
    assert len(parse_frames(None, s.start_time, s.end_time)) == 101
