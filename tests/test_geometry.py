"""usd/geometry through StageScene: meshes and implicit gprims read into world-space triangles.

Real USD stages built in temp dirs (and corpus scenes when present).
"""

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from semantics_cli.model import mesh as meshlib
from semantics_cli.model.subdiv.levels import SubdivisionOptions
from semantics_cli.usd.stage import StageScene
from tests import usd_helpers as H


# ------------------------------------------------------------------ meshes
def test_world_transforms_match_usd(tmp_path):
    stage, path = H.new_stage(tmp_path)
    a = UsdGeom.Xform.Define(stage, "/A")
    a.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    a.AddRotateXYZOp().Set(Gf.Vec3f(10, 20, 30))
    b = UsdGeom.Xform.Define(stage, "/A/B")
    b.AddScaleOp().Set(Gf.Vec3f(2, 0.5, 1.5))
    b.AddRotateYOp().Set(40)
    H.add_cube_mesh(stage, "/A/B/Cube", translate=(0.3, -0.2, 0.1))
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    m = H.world_matrix(stage, "/A/B/Cube", 0)
    np.testing.assert_allclose(fs.world_from_object[0], m, atol=1e-12)
    tris = H.object_triangles(fs, 0)
    local_tris, _ = meshlib.triangulate(np.array(H.CUBE_COUNTS), np.array(H.CUBE_INDICES))
    pts = np.array(H.CUBE_POINTS, dtype=np.float64) @ m[:3, :3].T + m[:3, 3]
    got = np.sort(fs.vertices[tris].reshape(-1, 9), axis=0)
    np.testing.assert_allclose(got, np.sort(pts[local_tris].reshape(-1, 9), axis=0), atol=1e-9)
    np.testing.assert_allclose(fs.bounds[0], [pts.min(0), pts.max(0)], atol=1e-9)
    assert fs.triangles.dtype == np.int64 and fs.tri_object.dtype == np.int32
    assert fs.material_index.tolist() == [-1] and fs.materials == () and fs.labels == ((),)
    assert fs.present.tolist() == [True] and fs.dynamic.tolist() == [False]
    assert H.signed_volume(fs, 0) > 0


def test_left_handed_and_mirror_transforms_flip_winding(tmp_path):
    stage, path = H.new_stage(tmp_path)
    H.add_cube_mesh(stage, "/RH")
    H.add_cube_mesh(stage, "/LH", left_handed=True)
    for name, lh in (("RHMirror", False), ("LHMirror", True)):
        x = UsdGeom.Xform.Define(stage, f"/{name}")
        x.AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
        H.add_cube_mesh(stage, f"/{name}/Cube", left_handed=lh)
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    assert s.objects == ("/RH", "/LH", "/RHMirror/Cube", "/LHMirror/Cube")
    for k in range(4):
        assert H.signed_volume(fs, k) == pytest.approx(1.0), s.objects[k]
        # geometric normals agree with the shading normals
        t = H.object_triangles(fs, k)
        fn = meshlib.triangle_normals(fs.vertices, t)
        assert (np.einsum("ij,ij->i", fn, fs.normals[t[:, 0]]) > 0.99).all()


def test_bad_meshes_are_skipped_with_warnings(tmp_path):
    stage, path = H.new_stage(tmp_path)
    H.add_cube_mesh(stage, "/Good")
    bad = H.add_cube_mesh(stage, "/BadIndex")
    bad.GetFaceVertexIndicesAttr().Set([*H.CUBE_INDICES[:-1], 99])
    short = H.add_cube_mesh(stage, "/BadCounts")
    short.GetFaceVertexCountsAttr().Set([4, 4, 4])
    UsdGeom.Mesh.Define(stage, "/Empty")
    inf = H.add_cube_mesh(stage, "/Inf")
    inf.GetPointsAttr().Set([(float("inf"), 0, 0), *H.CUBE_POINTS[1:]])
    nan_unused = H.add_cube_mesh(stage, "/UnusedNaN", points=[*H.CUBE_POINTS, (float("nan"),) * 3])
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
    stage, path = H.new_stage(tmp_path)
    x = UsdGeom.Xform.Define(stage, "/S")
    x.AddScaleOp().Set(Gf.Vec3f(1, 4, 1))  # non-uniform: normals need the inverse transpose
    fv = H.add_cube_mesh(stage, "/S/FaceVarying")
    quad_n = np.array([[0, 0, -1], [0, 0, 1], [0, -1, 0], [0, 1, 0], [-1, 0, 0], [1, 0, 0]], dtype=float)
    fv.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(np.repeat(quad_n, 4, axis=0).astype(np.float32)))
    fv.SetNormalsInterpolation(UsdGeom.Tokens.faceVarying)
    vert = H.add_cube_mesh(stage, "/S/Vertex")
    diag = np.array(H.CUBE_POINTS) / np.linalg.norm(H.CUBE_POINTS, axis=1, keepdims=True)
    UsdGeom.PrimvarsAPI(vert.GetPrim()).CreatePrimvar(
        "normals", Sdf.ValueTypeNames.Normal3fArray, UsdGeom.Tokens.vertex
    ).Set(Vt.Vec3fArray.FromNumpy(diag.astype(np.float32)))
    wrong = H.add_cube_mesh(stage, "/S/Wrong")
    wrong.CreateNormalsAttr([(0, 0, 1)] * 5)
    wrong.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    stage.Save()
    s = StageScene.open(path)
    fs = s.frame(0)
    # faceVarying: split per corner (24 vertices), each face's normal exactly its quad's
    t = H.object_triangles(fs, 0)
    used = np.unique(t)
    assert used.size == 24
    fn = meshlib.triangle_normals(fs.vertices, t)
    np.testing.assert_allclose(fs.normals[t[:, 0]], fn, atol=1e-6)
    # vertex primvar: 8 shared vertices, normal = inverse-transpose-mapped diagonal
    t = H.object_triangles(fs, 1)
    used = np.unique(t)
    assert used.size == 8
    m = fs.world_from_object[1][:3, :3]
    expect = diag @ np.linalg.inv(m)  # (M^-T n) as rows
    expect /= np.linalg.norm(expect, axis=1, keepdims=True)
    idx = np.argmin(
        np.linalg.norm(fs.vertices[used][:, None] - (np.array(H.CUBE_POINTS) @ m.T)[None], axis=2), axis=1
    )
    np.testing.assert_allclose(fs.normals[used], expect[idx], atol=1e-6)
    assert any("/S/Wrong" in w and "normals" in w for w in fs.warnings)
    assert np.allclose(np.linalg.norm(fs.normals, axis=1), 1.0)


# ------------------------------------------------------------ implicit prims
def test_implicit_prims_are_watertight_with_schema_extents(tmp_path):
    stage, path = H.new_stage(tmp_path)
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
        t = H.object_triangles(fs, k)
        assert (H.edge_use_counts(t, fs.vertices) == 2).all(), s.objects[k]
        if s.objects[k] != "/Plane":
            assert H.signed_volume(fs, k) > 0
    # Cube size 2 spans +-1; Cylinder axis X spans +-height/2 along x
    np.testing.assert_allclose(fs.bounds[1] - [1, -2, 3], [[-1, -1, -1], [1, 1, 1]])
    np.testing.assert_allclose(fs.bounds[2][:, 0] - 1, [-1.5, 1.5])
    info = s.info()
    assert [o.type for o in info.objects] == [
        "Sphere", "Cube", "Cylinder", "Cone", "Capsule", "Cylinder_1", "Capsule_1", "Plane"
    ]  # fmt: skip


def test_tessellation_is_configurable(tmp_path):
    stage, path = H.new_stage(tmp_path)
    UsdGeom.Sphere.Define(stage, "/S")
    stage.Save()
    coarse = StageScene.open(path, meshlib.Tessellation(slices=8, stacks=4)).frame(0)
    fine = StageScene.open(path).frame(0)
    assert coarse.triangles.shape[0] == 2 * 8 * 3
    assert fine.triangles.shape[0] == 2 * 32 * 15


@H.needs_corpus
def test_corpus_inf_geom_is_skipped_with_a_warning():
    s = StageScene.open(H.CORPUS / "openusd_InfGeom/infGeom.usda")
    fs = s.frame(0)
    assert s.objects == ("/PentagonWithInfPoint",) and not fs.present.any()
    assert any(w.startswith("/PentagonWithInfPoint:") and "non-finite" in w for w in fs.warnings)
    assert np.isnan(s.bounds_world(0)).all()


@H.needs_corpus
def test_corpus_ngon_and_left_handed():
    s = StageScene.open(H.CORPUS / "openusd_Ngon249/geo.usda")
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
        fs.vertices[H.object_triangles(fs, 0)], (pts @ m[:3, :3].T + m[:3, 3])[ref], atol=1e-9
    )

    path = H.CORPUS / "openusd_LeftHandedSubdiv/lefthandedMesh.usda"
    s = StageScene.open(path, subdivision=SubdivisionOptions(level=0))  # the cage, as before subdivision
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
    # refined to the limit: the left-handed faces still wind counter-clockwise from outside, normals agree
    fs = StageScene.open(path).frame(0)
    assert fs.subdivision_levels and fs.triangles.shape[0] > 868
    n = meshlib.triangle_normals(fs.vertices, fs.triangles)
    assert (np.einsum("ij,ij->i", n, fs.normals[fs.triangles[:, 0]]) > 0).mean() > 0.99
