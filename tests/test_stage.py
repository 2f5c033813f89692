"""StageScene: real USD stages built in temp dirs (and corpus scenes when present)."""

import os
from pathlib import Path

import numpy as np
import pytest

import semantics_cli.usd

# pxr must load after semantics_cli.usd (it registers the schema plugin); this
# statement keeps the import sorter from moving pxr above it
PLUGIN_DIR = semantics_cli.usd.SCHEMA_DIR

from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender, UsdSemantics, UsdShade, Vt  # noqa: E402

from semantics_cli.errors import SceneError  # noqa: E402
from semantics_cli.model import mesh as meshlib  # noqa: E402
from semantics_cli.model.frames import parse_frames  # noqa: E402
from semantics_cli.usd.stage import StageScene  # noqa: E402

# the shared corpus (as tests/conftest.py finds it); tests using it skip when it is absent
CORPUS = (
    Path(os.environ.get("SCENESEM_CORPUS", Path(__file__).resolve().parents[2] / "shared" / "corpus")) / "usd"
)
needs_corpus = pytest.mark.skipif(not CORPUS.exists(), reason="USD corpus not available")

# a closed unit cube as quads, counter-clockwise from outside (right-handed)
CUBE_POINTS = [(x, y, z) for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)]
CUBE_COUNTS = [4] * 6
CUBE_INDICES = [0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5]


def new_stage(tmp_path, name="scene.usda"):
    path = tmp_path / name
    stage = Usd.Stage.CreateNew(str(path))
    return stage, path


def add_cube_mesh(stage, path, translate=None, left_handed=False, points=None):
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(points if points is not None else CUBE_POINTS)
    m.CreateFaceVertexCountsAttr(CUBE_COUNTS)
    if left_handed:
        m.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
        m.CreateFaceVertexIndicesAttr(np.array(CUBE_INDICES).reshape(6, 4)[:, ::-1].reshape(-1).tolist())
    else:
        m.CreateFaceVertexIndicesAttr(CUBE_INDICES)
    m.CreateSubdivisionSchemeAttr("none")
    if translate is not None:
        m.AddTranslateOp().Set(Gf.Vec3d(*translate))
    return m


def object_triangles(fs, k):
    return fs.triangles[fs.tri_object == k]


def signed_volume(fs, k):
    p = fs.vertices[object_triangles(fs, k)]
    return np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0


def edge_use_counts(triangles, vertices):
    """Edges keyed by vertex positions (split shading vertices still share positions)."""
    _, pos_id = np.unique(np.round(vertices, 9), axis=0, return_inverse=True)
    t = pos_id.reshape(-1)[triangles]
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)[1]


def world_matrix(stage, path, t):
    return np.array(
        UsdGeom.Xformable(stage.GetPrimAtPath(path)).ComputeLocalToWorldTransform(Usd.TimeCode(t))
    ).T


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
    stage, path = new_stage(tmp_path)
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
    assert info["objects"] == [] and info["has_authored_range"] is False and info["bounds"] is None


def test_metadata_is_read(tmp_path):
    stage, path = new_stage(tmp_path)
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


# ------------------------------------------------------------------ meshes
def test_world_transforms_match_usd(tmp_path):
    stage, path = new_stage(tmp_path)
    a = UsdGeom.Xform.Define(stage, "/A")
    a.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    a.AddRotateXYZOp().Set(Gf.Vec3f(10, 20, 30))
    b = UsdGeom.Xform.Define(stage, "/A/B")
    b.AddScaleOp().Set(Gf.Vec3f(2, 0.5, 1.5))
    b.AddRotateYOp().Set(40)
    add_cube_mesh(stage, "/A/B/Cube", translate=(0.3, -0.2, 0.1))
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    m = world_matrix(stage, "/A/B/Cube", 0)
    np.testing.assert_allclose(fs.world_from_object[0], m, atol=1e-12)
    tris = object_triangles(fs, 0)
    local_tris, _ = meshlib.triangulate(np.array(CUBE_COUNTS), np.array(CUBE_INDICES))
    pts = np.array(CUBE_POINTS, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]
    got = np.sort(fs.vertices[tris].reshape(-1, 9), axis=0)
    np.testing.assert_allclose(got, np.sort(pts[local_tris].reshape(-1, 9), axis=0), atol=1e-9)
    np.testing.assert_allclose(fs.bounds[0], [pts.min(0), pts.max(0)], atol=1e-9)
    assert fs.triangles.dtype == np.int64 and fs.tri_object.dtype == np.int32
    assert fs.material_index.tolist() == [-1] and fs.materials == () and fs.labels == ((),)
    assert fs.present.tolist() == [True] and fs.dynamic.tolist() == [False]
    assert signed_volume(fs, 0) > 0


def test_left_handed_and_mirror_transforms_flip_winding(tmp_path):
    stage, path = new_stage(tmp_path)
    add_cube_mesh(stage, "/RH")
    add_cube_mesh(stage, "/LH", left_handed=True)
    for name, lh in (("RHMirror", False), ("LHMirror", True)):
        x = UsdGeom.Xform.Define(stage, f"/{name}")
        x.AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
        add_cube_mesh(stage, f"/{name}/Cube", left_handed=lh)
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    assert s.objects == ("/RH", "/LH", "/RHMirror/Cube", "/LHMirror/Cube")
    for k in range(4):
        assert signed_volume(fs, k) == pytest.approx(1.0), s.objects[k]
        # geometric normals agree with the shading normals
        t = object_triangles(fs, k)
        fn = meshlib.triangle_normals(fs.vertices, t)
        assert (np.einsum("ij,ij->i", fn, fs.normals[t[:, 0]]) > 0.99).all()


def test_bad_meshes_are_skipped_with_warnings(tmp_path):
    stage, path = new_stage(tmp_path)
    add_cube_mesh(stage, "/Good")
    bad = add_cube_mesh(stage, "/BadIndex")
    bad.GetFaceVertexIndicesAttr().Set([*CUBE_INDICES[:-1], 99])
    short = add_cube_mesh(stage, "/BadCounts")
    short.GetFaceVertexCountsAttr().Set([4, 4, 4])
    UsdGeom.Mesh.Define(stage, "/Empty")
    inf = add_cube_mesh(stage, "/Inf")
    inf.GetPointsAttr().Set([(float("inf"), 0, 0), *CUBE_POINTS[1:]])
    nan_unused = add_cube_mesh(stage, "/UnusedNaN", points=[*CUBE_POINTS, (float("nan"),) * 3])
    assert nan_unused
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    assert fs.present.tolist() == [True, False, False, False, False, True]
    joined = "\n".join(fs.warnings)
    for name, why in (
        ("BadIndex", "index 99"),
        ("BadCounts", "sum to 12"),
        ("Empty", "empty"),
        ("Inf", "non-finite"),
    ):
        assert any(w.startswith(f"/{name}:") and why in w for w in fs.warnings), joined
    assert set(fs.warnings) <= set(s.warnings)
    assert np.isfinite(fs.vertices).all()
    # warnings of static prims are repeated on every frame, listed once on the scene
    assert s.frame(1).warnings == fs.warnings and len(s.warnings) == len(set(s.warnings))


def test_authored_normals(tmp_path):
    stage, path = new_stage(tmp_path)
    x = UsdGeom.Xform.Define(stage, "/S")
    x.AddScaleOp().Set(Gf.Vec3f(1, 4, 1))  # non-uniform: normals need the inverse transpose
    fv = add_cube_mesh(stage, "/S/FaceVarying")
    quad_n = np.array([[0, 0, -1], [0, 0, 1], [0, -1, 0], [0, 1, 0], [-1, 0, 0], [1, 0, 0]], dtype=float)
    fv.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.repeat(quad_n, 4, axis=0).astype(np.float32)))
    fv.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    vert = add_cube_mesh(stage, "/S/Vertex")
    diag = np.array(CUBE_POINTS) / np.linalg.norm(CUBE_POINTS, axis=1, keepdims=True)
    UsdGeom.PrimvarsAPI(vert.GetPrim()).CreatePrimvar(
        "normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.vertex
    ).Set(Vt.Vec3fArray.FromNumpy(diag.astype(np.float32)))
    wrong = add_cube_mesh(stage, "/S/Wrong")
    wrong.CreateNormalsAttr([(0, 0, 1)] * 5)
    wrong.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    # faceVarying: split per corner (24 vertices), each face's normal exactly its quad's
    t = object_triangles(fs, 0)
    used = np.unique(t)
    assert used.size == 24
    fn = meshlib.triangle_normals(fs.vertices, t)
    np.testing.assert_allclose(fs.normals[t[:, 0]], fn, atol=1e-6)
    # vertex primvar: 8 shared vertices, normal = inverse-transpose-mapped diagonal
    t = object_triangles(fs, 1)
    used = np.unique(t)
    assert used.size == 8
    m = fs.world_from_object[1][:3, :3]
    expect = diag @ np.linalg.inv(m)  # (M^-T n) as rows
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    idx = np.argmin(
        np.linalg.norm(fs.vertices[used][:, None] - (np.array(CUBE_POINTS) @ m.T)[None], axis=2), axis=1
    )
    np.testing.assert_allclose(fs.normals[used], expect[idx], atol=1e-6)
    assert any("/S/Wrong" in w and "normals" in w for w in fs.warnings)
    assert np.allclose(np.linalg.norm(fs.normals, axis=1), 1.0)


# ------------------------------------------------------------ implicit prims
def test_implicit_prims_are_watertight_with_schema_extents(tmp_path):
    stage, path = new_stage(tmp_path)
    prims = {
        "/Sphere": UsdGeom.Sphere.Define(stage, "/Sphere"),
        "/Cube": UsdGeom.Cube.Define(stage, "/Cube"),
        "/CylX": UsdGeom.Cylinder.Define(stage, "/CylX"),
        "/Cone": UsdGeom.Cone.Define(stage, "/Cone"),
        "/Capsule": UsdGeom.Capsule.Define(stage, "/Capsule"),
        "/Cyl1": UsdGeom.Cylinder_1.Define(stage, "/Cyl1"),
        "/Caps1": UsdGeom.Capsule_1.Define(stage, "/Caps1"),
        "/Plane": UsdGeom.Plane.Define(stage, "/Plane"),
    }
    prims["/Sphere"].CreateRadiusAttr(2.5)
    prims["/CylX"].CreateAxisAttr("X")
    prims["/CylX"].CreateHeightAttr(3.0)
    prims["/CylX"].CreateRadiusAttr(0.5)
    prims["/Cone"].CreateAxisAttr("Y")
    prims["/Cyl1"].CreateRadiusTopAttr(0.25)
    prims["/Caps1"].CreateRadiusBottomAttr(0.75)
    prims["/Caps1"].CreateAxisAttr("X")
    prims["/Plane"].CreateAxisAttr("X")
    prims["/Plane"].CreateWidthAttr(4.0)
    for p in prims.values():
        UsdGeom.Xformable(p).AddTranslateOp().Set(Gf.Vec3d(1, -2, 3))
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    assert s.objects == tuple(prims)
    for k, p in enumerate(prims.values()):
        ext = np.array(UsdGeom.Boundable.ComputeExtentFromPlugins(p, Usd.TimeCode(0))) + [1, -2, 3]
        tol = 1e-3 if s.objects[k] == "/Caps1" else 1e-9  # its sphere equators fall between rings
        np.testing.assert_allclose(fs.bounds[k], ext, atol=tol, err_msg=s.objects[k])
        t = object_triangles(fs, k)
        assert (edge_use_counts(t, fs.vertices) == 2).all(), s.objects[k]
        if s.objects[k] != "/Plane":
            assert signed_volume(fs, k) > 0
    # Cube size 2 spans +-1; Cylinder axis X spans +-height/2 along x
    np.testing.assert_allclose(fs.bounds[1] - [1, -2, 3], [[-1, -1, -1], [1, 1, 1]])
    np.testing.assert_allclose(fs.bounds[2][:, 0] - 1, [-1.5, 1.5])
    info = s.info()
    assert [o["type"] for o in info["objects"]] == [
        "Sphere", "Cube", "Cylinder", "Cone", "Capsule", "Cylinder_1", "Capsule_1", "Plane"
    ]  # fmt: skip


def test_tessellation_is_configurable(tmp_path):
    stage, path = new_stage(tmp_path)
    UsdGeom.Sphere.Define(stage, "/S")
    stage.Save()
    coarse = StageScene.open(path, meshlib.Tessellation(slices=8, stacks=4)).frame(0)
    fine = StageScene.open(path).frame(0)
    assert coarse.triangles.shape[0] == 2 * 8 * 3
    assert fine.triangles.shape[0] == 2 * 32 * 15


# -------------------------------------------------------------- instancing
def test_native_instances_share_one_prototype_read(tmp_path):
    stage, path = new_stage(tmp_path)
    add_cube_mesh(stage, "/Proto/Geo/Cube")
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
        np.testing.assert_allclose(fs.world_from_object[k], world_matrix(stage, p, 0))
    # same as a TraverseInstanceProxies walk
    walked = [str(p.GetPath()) for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Mesh)]
    assert list(s.objects) == walked


def test_animated_prototype_is_read_once_per_frame(tmp_path):
    stage, path = new_stage(tmp_path)
    proto = add_cube_mesh(stage, "/Proto/Cube")
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    for t in range(3):
        proto.GetPointsAttr().Set(
            Vt.Vec3fArray.FromNumpy((np.array(CUBE_POINTS) * (t + 1)).astype(np.float32)), t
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
    stage, path = new_stage(tmp_path)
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


def build_point_instancer(stage):
    """/World/PI: 4 instances of 2 prototypes with animated protoIndices, invisibleIds and a mask."""
    pi = UsdGeom.PointInstancer.Define(stage, "/World/PI")
    pi.AddTranslateOp().Set(Gf.Vec3d(0, 10, 0))
    protos = UsdGeom.Scope.Define(stage, "/World/PI/Protos")
    assert protos
    sphere = UsdGeom.Sphere.Define(stage, "/World/PI/Protos/Ball/Sphere")
    sphere.CreateRadiusAttr(0.5)
    add_cube_mesh(stage, "/World/PI/Protos/Box")
    # a prototype outside the instancer, visible where it sits: still never drawn in place
    UsdGeom.Cone.Define(stage, "/World/Elsewhere/Spike")
    pi.CreatePrototypesRel().SetTargets(
        [
            Sdf.Path("/World/PI/Protos/Ball"),
            Sdf.Path("/World/PI/Protos/Box"),
            Sdf.Path("/World/Elsewhere/Spike"),
        ]
    )
    pi.CreatePositionsAttr([(0, 0, 0), (2, 0, 0), (4, 0, 0), (6, 0, 0)])
    idx = pi.CreateProtoIndicesAttr()
    idx.Set([0, 0, 1, 1], 0)
    idx.Set([1, 0, 1, 2], 10)
    inv = pi.CreateInvisibleIdsAttr()
    inv.Set([], 0)
    inv.Set([1], 5)
    pi.DeactivateId(3)
    return pi


def test_point_instancer(tmp_path):
    stage, path = new_stage(tmp_path)
    pi = build_point_instancer(stage)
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
    world = world_matrix(stage, "/World/PI", 0)
    for inst, path_ in ((0, "/World/PI/instance_0/Ball/Sphere"), (2, "/World/PI/instance_2/Box")):
        np.testing.assert_allclose(fs.world_from_object[k[path_]], world @ xfs[inst])
        np.testing.assert_allclose(fs.bounds[k[path_]].mean(0), [2 * inst, 10, 0], atol=1e-9)
    on, _ = shown(5)  # invisibleIds [1]
    assert on == {"/World/PI/instance_0/Ball/Sphere", "/World/PI/instance_2/Box", "/World/Plain"}
    on, _ = shown(10)  # protoIndices [1, 0, 1, 2], id 1 invisible, id 3 deactivated
    assert on == {"/World/PI/instance_0/Box", "/World/PI/instance_2/Box", "/World/Plain"}
    assert s.stats["static_objects"] == 1


def test_point_instancer_velocities_and_scales(tmp_path):
    stage, path = new_stage(tmp_path)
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


@needs_corpus
def test_corpus_point_instancers():
    base = CORPUS / "openusd_PointInstancers"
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


# ------------------------------------------------------ visibility, purpose
def test_visibility_inherited_and_animated(tmp_path):
    stage, path = new_stage(tmp_path)
    parent = UsdGeom.Xform.Define(stage, "/Blink")
    vis = parent.CreateVisibilityAttr()
    vis.Set(UsdGeom.Tokens.inherited, 1)
    vis.Set(UsdGeom.Tokens.invisible, 2)
    vis.Set(UsdGeom.Tokens.inherited, 3)
    add_cube_mesh(stage, "/Blink/Child/Cube")
    hidden = UsdGeom.Xform.Define(stage, "/Hidden")
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    add_cube_mesh(stage, "/Hidden/Cube")
    UsdGeom.Cube.Define(stage, "/Plain")
    stage.Save()
    s = StageScene.open(path)
    assert s.objects == ("/Blink/Child/Cube", "/Plain")  # statically hidden subtree pruned
    assert [s.frame(t).present.tolist() for t in (1, 2, 3)] == [[True, True], [False, True], [True, True]]
    fs = s.frame(2)
    assert not np.any(fs.tri_object == 0) and np.isnan(fs.bounds[0]).all()
    assert fs.dynamic.tolist() == [True, False]


def test_purpose_guide_and_proxy_pruned(tmp_path):
    stage, path = new_stage(tmp_path)
    for name, purpose in (("Default", None), ("Render", "render"), ("Guide", "guide"), ("Proxy", "proxy")):
        x = UsdGeom.Xform.Define(stage, f"/{name}")
        if purpose:
            x.CreatePurposeAttr(purpose)
        UsdGeom.Sphere.Define(stage, f"/{name}/Ball")
    stage.Save()
    assert StageScene.open(path).objects == ("/Default/Ball", "/Render/Ball")


def test_inactive_prims_skipped(tmp_path):
    stage, path = new_stage(tmp_path)
    UsdGeom.Cube.Define(stage, "/On")
    UsdGeom.Cube.Define(stage, "/Off/Cube")
    stage.GetPrimAtPath("/Off").SetActive(False)
    stage.Save()
    assert StageScene.open(path).objects == ("/On",)


# ---------------------------------------------------------------- caching
def test_static_prims_are_read_once(tmp_path):
    stage, path = new_stage(tmp_path)
    for i in range(3):
        add_cube_mesh(stage, f"/Static{i}", translate=(3 * i, 0, 0))
    animated = add_cube_mesh(stage, "/Animated")
    pts = np.array(CUBE_POINTS)
    for t in range(10):
        animated.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy((pts * (1 + 0.1 * t)).astype(np.float32)), t)
    spin = UsdGeom.Xform.Define(stage, "/Spin")
    op = spin.AddRotateZOp()
    op.Set(0.0, 0)
    op.Set(90.0, 9)
    add_cube_mesh(stage, "/Spin/Child", translate=(2, 0, 0))  # own ops static: parent spins
    stage.Save()
    s = StageScene.open(path)
    assert s.stats["static_objects"] == 3 and s.stats["dynamic_objects"] == 2
    for t in range(10):
        fs = s.frame(t)
        k = s.objects.index("/Spin/Child")
        np.testing.assert_allclose(fs.world_from_object[k], world_matrix(stage, "/Spin/Child", t), atol=1e-12)
        k = s.objects.index("/Animated")
        np.testing.assert_allclose(np.ptp(fs.bounds[k], axis=0), 1 + 0.1 * t, rtol=1e-6)
    # 3 static meshes once, the spinning child's (static) mesh once, the animated mesh every frame
    assert s.stats["prim_reads"] == 3 + 1 + 10
    assert fs.dynamic.tolist() == [False, False, False, True, True]


@needs_corpus
def test_corpus_varying_topology():
    s = StageScene.open(CORPUS / "openusd_VaryingTopology/meshVaryingTopologyWithSharing.usda")
    counts = {1: [4, 8, 12], 2: [8, 12, 4], 3: [12, 4, 8]}
    for t, expect in counts.items():
        fs = s.frame(t)
        assert np.bincount(fs.tri_object, minlength=3).tolist() == expect
    assert s.stats["prim_reads"] == 9


# ------------------------------------------------------------------ camera
def gf_pixels(gfcam, points, width, height):
    frustum = gfcam.frustum
    m = np.array(frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix())
    clip = np.c_[points, np.ones(len(points))] @ m
    ndc = clip[:, :2] / clip[:, 3:4]
    return np.stack([(ndc[:, 0] + 1) * 0.5 * width, (1 - ndc[:, 1]) * 0.5 * height], axis=1), clip[:, 3]


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_camera_projection_matches_gf(tmp_path, projection):
    stage, path = new_stage(tmp_path)
    cam = UsdGeom.Camera.Define(stage, "/Rig/Cam")
    UsdGeom.Xform.Define(stage, "/Rig").AddRotateYOp().Set(25.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(1, 2, 10))
    cam.AddRotateXYZOp().Set(Gf.Vec3f(-10, 15, 5))
    cam.CreateProjectionAttr(projection)
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(30.0)  # not the image aspect: gets conformed
    cam.CreateHorizontalApertureOffsetAttr(2.0)
    cam.CreateVerticalApertureOffsetAttr(-1.5)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.5, 500))
    stage.Save()
    s = StageScene.open(path)
    width, height = 320, 180
    c = s.camera("/Rig/Cam", 0, width, height)
    assert c.projection == projection and c.path == "/Rig/Cam"
    assert c.horizontal_aperture / c.vertical_aperture == pytest.approx(width / height)
    np.testing.assert_allclose(c.world_from_cam, world_matrix(stage, "/Rig/Cam", 0), atol=1e-12)
    gfcam = cam.GetCamera(Usd.TimeCode(0))
    gfcam.horizontalAperture = c.horizontal_aperture
    gfcam.verticalAperture = c.vertical_aperture
    rng = np.random.default_rng(7)
    pts = c.position + rng.normal(scale=8.0, size=(2000, 3))
    pix, depth, valid = c.project(pts)
    ref, w = gf_pixels(gfcam, pts, width, height)
    if projection == "perspective":
        np.testing.assert_array_equal(valid, w > 0)
        assert (~valid).sum() > 100  # plenty of points behind the camera
        assert (pix[~valid] == 0).all()
    else:
        assert valid.all()
    # Gf.Camera keeps apertures in float32: agree to a thousandth of a pixel
    np.testing.assert_allclose(pix[valid], ref[valid], rtol=1e-7, atol=1e-3)
    np.testing.assert_allclose(
        c.clip_from_cam.T, np.array(gfcam.frustum.ComputeProjectionMatrix()), rtol=1e-6, atol=1e-9
    )
    assert (c.near, c.far) == (0.5, 500.0)


def test_conform_policies_and_rays(tmp_path):
    stage, path = new_stage(tmp_path)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 1, 5))
    stage.Save()
    s = StageScene.open(path)
    e = s.camera("/Cam", 0, 1920, 1080, "expand")
    assert (e.horizontal_aperture, e.vertical_aperture) == pytest.approx((42.6667, 24.0), abs=1e-4)
    cr = s.camera("/Cam", 0, 1920, 1080, "crop")
    assert (cr.horizontal_aperture, cr.vertical_aperture) == pytest.approx((36.0, 20.25))
    assert s.camera("/Cam", 0, 1920, 1080, "none").vertical_aperture == 24.0
    # rays through pixel centres project back onto those pixels
    xs, ys = np.meshgrid(np.arange(0, 1920, 97) + 0.5, np.arange(0, 1080, 61) + 0.5)
    o, d, tmax = e.rays(xs.ravel(), ys.ravel())
    pts = o + d * (0.3 * tmax)[:, None]
    pix, _, valid = e.project(pts)
    assert valid.all()
    np.testing.assert_allclose(pix, np.stack([xs.ravel(), ys.ravel()], axis=1), atol=1e-6)
    with pytest.raises(SceneError, match="/Cam"):
        s.camera("/Nope", 0, 10, 10)
    with pytest.raises(SceneError, match="conform"):
        s.camera("/Cam", 0, 10, 10, "stretch")
    with pytest.raises(SceneError):
        s.camera("/Cam", 0, 0, 10)


def test_cameras_and_render_settings(tmp_path):
    stage, path = new_stage(tmp_path)
    UsdGeom.Camera.Define(stage, "/A/Cam")
    UsdGeom.Camera.Define(stage, "/Proto/InnerCam")
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    inst = UsdGeom.Xform.Define(stage, "/Inst").GetPrim()
    inst.GetReferences().AddInternalReference("/Proto")
    inst.SetInstanceable(True)
    rs = UsdRender.Settings.Define(stage, "/Render/Settings")
    rs.CreateResolutionAttr(Gf.Vec2i(640, 360))
    rs.CreateCameraRel().SetTargets([Sdf.Path("/A/Cam")])
    rs.CreateAspectRatioConformPolicyAttr(UsdRender.Tokens.cropAperture)
    stage.Save()
    s = StageScene.open(path)
    assert s.cameras() == ["/A/Cam", "/Inst/InnerCam"]
    assert s.camera("/Inst/InnerCam", 0, 64, 48).path == "/Inst/InnerCam"  # an instance proxy
    rset = s.render_settings()
    assert rset["resolution"] == (640, 360) and rset["camera"] == "/A/Cam" and rset["conform"] == "crop"
    assert rset["path"] == "/Render/Settings"
    info = s.info()
    assert [c["path"] for c in info["cameras"]] == ["/A/Cam", "/Inst/InnerCam"]
    assert info["cameras"][0]["focal_length"] == pytest.approx(50.0)
    assert info["render_settings"] == rset


# --------------------------------------------------------- labels, materials
def test_labels_materials_and_info(tmp_path):
    stage, path = new_stage(tmp_path)
    chair = UsdGeom.Xform.Define(stage, "/Chair")
    UsdSemantics.LabelsAPI.Apply(chair.GetPrim(), "class").CreateLabelsAttr(["chair"])
    leg = add_cube_mesh(stage, "/Chair/Leg")
    UsdSemantics.LabelsAPI.Apply(leg.GetPrim(), "class").CreateLabelsAttr(["leg", "chair"])
    UsdSemantics.LabelsAPI.Apply(leg.GetPrim(), "material").CreateLabelsAttr(["wood"])
    UsdGeom.Sphere.Define(stage, "/Ball")
    mat = UsdShade.Material.Define(stage, "/Looks/Red")
    UsdShade.MaterialBindingAPI.Apply(chair.GetPrim()).Bind(mat)
    pi = build_point_instancer(stage)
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
    bindings = dict(zip(s.objects, s.material_binding_paths(), strict=True))
    assert bindings["/Chair/Leg"] == "/Looks/Red" and bindings["/Ball"] == ""
    info = s.info()
    assert info["materials"] == ["/Looks/Red"]
    assert info["lights"] == [{"path": "/Sun", "type": "DistantLight"}]
    tri = {o["path"]: o["triangles"] for o in info["objects"]}
    assert tri["/Chair/Leg"] == 12 and tri["/World/PI/instance_3/Box"] == 0
    np.testing.assert_allclose(info["bounds"], s.bounds_world(0))


def test_bounds_world_matches_bbox_cache(tmp_path):
    stage, path = new_stage(tmp_path)
    add_cube_mesh(stage, "/A", translate=(5, 0, 0))
    UsdGeom.Sphere.Define(stage, "/B").CreateRadiusAttr(2.0)
    stage.Save()
    s = StageScene.open(path)
    np.testing.assert_allclose(s.bounds_world(0), [[-2, -2, -2], [5.5, 2, 2]])
    fs = s.frame(0)
    b = fs.bounds[fs.present]
    np.testing.assert_allclose([b[:, 0].min(0), b[:, 1].max(0)], s.bounds_world(0), atol=1e-9)


# ------------------------------------------------------------------ corpus
@needs_corpus
def test_corpus_inf_geom_is_skipped_with_a_warning():
    s = StageScene.open(CORPUS / "openusd_InfGeom/infGeom.usda")
    fs = s.frame(0)
    assert s.objects == ("/PentagonWithInfPoint",) and not fs.present.any()
    assert any(w.startswith("/PentagonWithInfPoint:") and "non-finite" in w for w in fs.warnings)
    assert np.isnan(s.bounds_world(0)).all()


@needs_corpus
def test_corpus_ngon_and_left_handed():
    s = StageScene.open(CORPUS / "openusd_Ngon249/geo.usda")
    assert s.objects == ("/Geometry/obj_1/mesh_0", "/Geometry/obj_0/mesh_0")  # prototype scope is invisible
    fs = s.frame(14)
    assert np.bincount(fs.tri_object).tolist() == [453, 453]  # 208- and 249-gons fanned
    assert s.stats["prim_reads"] == 1
    mesh = UsdGeom.Mesh(s.stage.GetPrimAtPath(s.objects[0]))
    tc = Usd.TimeCode(14)
    pts = np.array(mesh.GetPointsAttr().Get(tc), dtype=np.float64)
    ref, _ = meshlib.triangulate(
        np.array(mesh.GetFaceVertexCountsAttr().Get(tc)),
        np.array(mesh.GetFaceVertexIndicesAttr().Get(tc)),
        left_handed=True,
    )
    m = fs.world_from_object[0]
    np.testing.assert_allclose(
        fs.vertices[object_triangles(fs, 0)], (pts @ m[:3, :3].T + m[:3, 3])[ref], atol=1e-9
    )

    s = StageScene.open(CORPUS / "openusd_LeftHandedSubdiv/lefthandedMesh.usda")
    fs = s.frame(0)
    assert fs.triangles.shape[0] == 868
    mesh = UsdGeom.Mesh(s.stage.GetPrimAtPath(s.objects[0]))
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    indices = np.array(mesh.GetFaceVertexIndicesAttr().Get())
    pts = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    ref, _ = meshlib.triangulate(counts, indices, left_handed=True)
    m = fs.world_from_object[0]
    got_n = meshlib.triangle_normals(fs.vertices, fs.triangles)
    want_n = meshlib.triangle_normals(pts @ m[:3, :3].T + m[:3, 3], ref)
    np.testing.assert_allclose(got_n, want_n, atol=1e-9)
    # smooth (subdivision cage) shading normals agree with the flipped winding
    assert (np.einsum("ij,ij->i", got_n, fs.normals[fs.triangles[:, 0]]) > 0).mean() > 0.95


@needs_corpus
def test_corpus_time_metadata():
    base = CORPUS / "usdwg_foundation/test_assets/foundation/stage_configuration"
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
