"""Subdivision surfaces through USD and the pipeline: tags read, levels chosen per prim and frame, the same
refined surface in encode, render and decode, and renders checked against a reference limit mesh.

The reference is independent of the refinement code: a torus cage has only valence-4 vertices, so its limit
surface is the periodic bicubic B-spline of the cage points, sampled here from the B-spline basis into a dense
polygon mesh (subdivisionScheme none).
"""

import numpy as np
import pytest

from semantics_cli.model.camera import Camera
from semantics_cli.model.subdiv.levels import SubdivisionOptions, choose_level, screen_edge_pixels
from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from semantics_cli.render import RenderConfig, render_frame
from semantics_cli.usd import schema as usd_schema
from semantics_cli.usd.stage import StageScene
from tests.test_subdiv_refine import CUBE, CUBE_FACES, bspline
from tests.usd_helpers import Gf, Sdf, Usd, UsdGeom, Vt, new_stage

NU, NV, R_MAJOR, R_MINOR = 12, 8, 2.0, 0.7


def torus_cage():
    """(points, counts, indices) of a torus cage, faces counter-clockwise from outside."""
    u = 2 * np.pi * np.arange(NU) / NU
    v = 2 * np.pi * np.arange(NV) / NV
    uu, vv = np.meshgrid(u, v, indexing="ij")
    points = np.stack([(R_MAJOR + R_MINOR * np.cos(vv)) * np.cos(uu), (R_MAJOR + R_MINOR * np.cos(vv)) * np.sin(uu),
                       R_MINOR * np.sin(vv)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(NU), np.arange(NV), indexing="ij")
    a = i * NV + j
    b = ((i + 1) % NU) * NV + j
    c = ((i + 1) % NU) * NV + (j + 1) % NV
    d = i * NV + (j + 1) % NV
    quads = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
    return points, np.full(NU * NV, 4), quads.ravel()


def torus_limit_mesh(k: int = 24):
    """The torus cage's limit surface sampled k x k per cage face (periodic bicubic B-spline), as a quad mesh."""
    points, _, _ = torus_cage()
    cage = points.reshape(NU, NV, 3)
    s = np.arange(NU * k) / k
    t = np.arange(NV * k) / k
    iu, iv = np.floor(s).astype(int), np.floor(t).astype(int)
    bu, bv = bspline(s - iu), bspline(t - iv)
    surf = np.zeros((s.size, t.size, 3))
    for a in range(4):
        for b in range(4):
            rows = (iu - 1 + a) % NU
            cols = (iv - 1 + b) % NV
            surf += bu[:, a, None, None] * bv[None, :, b, None] * cage[rows][:, cols]
    n_s, n_t = s.size, t.size
    i, j = np.meshgrid(np.arange(n_s), np.arange(n_t), indexing="ij")
    quads = np.stack([i * n_t + j, ((i + 1) % n_s) * n_t + j, ((i + 1) % n_s) * n_t + (j + 1) % n_t,
                      i * n_t + (j + 1) % n_t], axis=-1).reshape(-1, 4)
    return surf.reshape(-1, 3), np.full(quads.shape[0], 4), quads.ravel()


def write_stage(tmp_path, name, meshes, camera_z=7.0, frames=(1, 1)):
    """A stage with a camera looking down -z from ``camera_z``, a light, and ``meshes``: (path, points, counts,
    indices, scheme, extra) with ``extra(mesh)`` authoring tags."""
    stage, path = new_stage(tmp_path, name)
    stage.SetStartTimeCode(frames[0])
    stage.SetEndTimeCode(frames[1])
    UsdGeom.Xform.Define(stage, "/World")
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, camera_z))
    cam.CreateFocalLengthAttr(35.0)
    light = stage.DefinePrim("/World/Sun", "DistantLight")
    light.CreateAttribute("inputs:intensity", Sdf.ValueTypeNames.Float).Set(3.0)
    for mesh_path, points, counts, indices, scheme, extra in meshes:
        m = UsdGeom.Mesh.Define(stage, mesh_path)
        m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
        m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.asarray(counts, np.int32)))
        m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(indices, np.int32)))
        if scheme is not None:
            m.CreateSubdivisionSchemeAttr(scheme)
        if extra is not None:
            extra(m)
    stage.GetRootLayer().Save()
    return path


def camera_of(stage: StageScene, width=96, height=64, t=1.0) -> Camera:
    return stage.camera("/World/Cam", t, width, height)


def ids(frame, camera) -> np.ndarray:
    res = render_frame(frame, camera, RenderConfig(spp=1, aovs=frozenset({"object_id"})))
    return np.asarray(res.object_id)


# ------------------------------------------------------------ reading
@pytest.fixture(scope="module")
def torus_stages(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("torus")
    points, counts, quads = torus_cage()
    sub = write_stage(tmp, "sub.usda", [("/World/Torus", points, counts, quads, None, None)])
    ref = write_stage(tmp, "ref.usda", [("/World/Torus", *torus_limit_mesh(12), "none", None)])
    return sub, ref


def test_torus_renders_as_its_bicubic_limit_surface(torus_stages):
    sub, ref = torus_stages
    stage = StageScene.open(sub)
    cam = camera_of(stage, 128, 96)
    fs = stage.frame(1, camera=cam)
    assert fs.subdivision_levels["/World/Torus"] == 5
    want = ids(StageScene.open(ref).frame(1), cam)
    agree = (ids(fs, cam) == want).mean()
    assert agree >= 0.995, agree
    cage = ids(StageScene.open(sub, subdivision=SubdivisionOptions(level=0)).frame(1), cam)
    assert (cage == want).mean() < 0.99  # the cage is visibly another shape


def test_subdivided_beauty_and_normals_show_no_cage_facets(torus_stages):
    sub, ref = torus_stages

    def render(path, options=None):
        stage = StageScene.open(path, subdivision=options)
        cam = camera_of(stage, 64, 48)
        cfg = RenderConfig(spp=8, max_depth=2, aovs=frozenset({"beauty", "object_id", "normal"}))
        res = render_frame(stage.frame(1, camera=cam), cam, cfg)
        return np.asarray(res.beauty)[..., :3], np.asarray(res.normal), np.asarray(res.object_id) >= 0

    def angle(a, b):
        return np.degrees(np.arccos(np.clip(np.einsum("...k,...k->...", a, b), -1, 1)))

    b_ref, n_ref, hit_ref = render(ref)
    b_sub, n_sub, hit_sub = render(sub)
    b_cage, n_cage, hit_cage = render(sub, SubdivisionOptions(level=0))
    both = hit_ref & hit_sub & hit_cage
    # shading normals: the limit surface's, pixel for pixel; the cage's are interpolated over its facets
    sub_p95, cage_p95 = (np.percentile(angle(n, n_ref)[both], 95) for n in (n_sub, n_cage))
    assert sub_p95 < 2.0 and cage_p95 > 2 * sub_p95 + 3.0, (sub_p95, cage_p95)
    err_sub = np.abs(b_sub - b_ref)[both].mean()
    err_cage = np.abs(b_cage - b_ref)[both].mean()
    assert err_sub < 0.5 * err_cage, (err_sub, err_cage)


def test_tags_are_read_from_the_mesh(tmp_path):
    runs = CUBE_FACES[:, [0, 1, 2, 3, 0]].ravel()

    def sharp_edges(m):
        m.CreateCreaseIndicesAttr([int(i) for i in runs])
        m.CreateCreaseLengthsAttr([5] * 6)
        m.CreateCreaseSharpnessesAttr([10.0] * 6)

    def corner(m):
        m.CreateCornerIndicesAttr([7])
        m.CreateCornerSharpnessesAttr([10.0])

    def holes(m):
        m.CreateHoleIndicesAttr([0, 1])

    def loop_scheme(m):
        m.CreateTriangleSubdivisionRuleAttr("smooth")

    path = write_stage(tmp_path, "tags.usda", [
        ("/World/Sharp", CUBE, [4] * 6, CUBE_FACES.ravel(), "catmullClark", sharp_edges),
        ("/World/Corner", CUBE, [4] * 6, CUBE_FACES.ravel(), None, corner),
        ("/World/Holes", CUBE, [4] * 6, CUBE_FACES.ravel(), "catmullClark", holes),
        ("/World/Poly", CUBE, [4] * 6, CUBE_FACES.ravel(), "none", None),
    ])
    stage = StageScene.open(path, subdivision=SubdivisionOptions(level=3))
    fs = stage.frame(1)
    assert fs.subdivision_levels == {"/World/Sharp": 3, "/World/Corner": 3, "/World/Holes": 3}
    k = {p: i for i, p in enumerate(fs.paths)}

    def verts(name):
        return fs.vertices[np.unique(fs.triangles[fs.tri_object == k[name]])]

    np.testing.assert_allclose(np.abs(verts("/World/Sharp")).max(axis=1), 1.0, atol=1e-9)  # still a cube
    assert np.linalg.norm(verts("/World/Corner") - CUBE[7], axis=1).min() < 1e-9  # the corner is kept
    assert np.linalg.norm(verts("/World/Corner") - CUBE[0], axis=1).min() > 0.5
    assert (fs.tri_object == k["/World/Holes"]).sum() == 4 * 64 * 2  # 4 of 6 faces, 4^3 quads each (level 3)
    assert (fs.tri_object == k["/World/Poly"]).sum() == 12  # polygons stay polygons
    assert not any("control cage" in w for w in stage.warnings)
    assert any("refined to their limit surface at level 3" in w for w in stage.warnings)


def test_cage_level_reads_the_mesh_as_before(tmp_path):
    path = write_stage(tmp_path, "c.usda", [("/World/Cube", CUBE, [4] * 6, CUBE_FACES.ravel(), None, None)])
    stage = StageScene.open(path, subdivision=SubdivisionOptions(level=0))
    fs = stage.frame(1)
    assert fs.triangles.shape[0] == 12 and fs.subdivision_levels == {"/World/Cube": 0}
    assert any("control cage" in w for w in stage.warnings)


def test_levels_follow_the_camera_and_can_be_reused_for_another_time(tmp_path):
    points, counts, quads = torus_cage()

    def animate(m):
        attr = m.GetPointsAttr()
        for t, scale in ((1, 1.0), (2, 1.1)):
            attr.Set(Vt.Vec3fArray.FromNumpy((points * scale).astype(np.float32)), Usd.TimeCode(t))

    path = write_stage(tmp_path, "a.usda", [("/World/Torus", points, counts, quads, None, animate)], frames=(1, 2))
    stage = StageScene.open(path)
    near = camera_of(stage, 128, 96)
    far = Camera(near.path, near.world_from_cam @ np.diag([1, 1, 1, 1.0]), near.projection, near.focal_length / 8,
                 near.horizontal_aperture, near.vertical_aperture, 0, 0, near.near, near.far, 128, 96)
    a = stage.frame(1, camera=near)
    b = stage.frame(1, camera=far)
    assert (a.subdivision_levels["/World/Torus"], b.subdivision_levels["/World/Torus"]) == (5, 2)  # 8x smaller
    # the levels of frame 1 applied at frame 2: the same topology, triangles in the same order, points moved
    c = stage.frame(2, camera=far, levels=a.subdivision_levels)
    np.testing.assert_array_equal(c.triangles, a.triangles)
    np.testing.assert_allclose(c.vertices, a.vertices * 1.1, atol=1e-6)
    assert stage.subdivision_seconds > 0


def test_level_choice_closed_form():
    # a unit edge at depth 10 seen by a 35 mm lens on a 36 mm wide film 1000 px wide spans 1000 * 35/36 / 10 px
    cam = Camera("", np.eye(4), "perspective", 35.0, 36.0, 24.0, 0, 0, 0.1, 1000.0, 1000, 666)
    mats = np.eye(4)[None].copy()
    mats[0, 2, 3] = -10.0
    bounds = np.array([[0, 0, 0], [1, 0, 0]], float)
    px = screen_edge_pixels(1.0, mats, bounds, cam)
    assert px == pytest.approx(1000 * 35 / 36 / 10)
    assert screen_edge_pixels(1.0, mats * np.diag([1, 1, -1, 1]), bounds, cam) == 0.0  # behind the camera

    class Surface:
        def __init__(self, faces, sharp=0.0):
            self.faces, self.sharp = faces, sharp

        def faces_at(self, level):
            return self.faces * 4**level

        def max_sharpness(self):
            return self.sharp

    auto = SubdivisionOptions()
    assert choose_level(auto, Surface(6), 97.2)[0] == 6  # round(log2 97.2) = 7, capped at 6
    assert choose_level(auto, Surface(6), 9.0)[0] == 3  # log2 9 = 3.17: edges of 9/8 px
    assert choose_level(auto, Surface(6), 12.0)[0] == 4  # log2 12 = 3.58: edges of 12/16 px
    assert choose_level(auto, Surface(6), 0.5)[0] == 1  # at least one level
    assert choose_level(auto, Surface(6, sharp=3.5), 2.0)[0] == 4  # semi-sharp creases decay before the limit
    assert choose_level(auto, Surface(6), None)[0] == 2  # no camera
    assert choose_level(SubdivisionOptions(level=0), Surface(6), 50.0) == (0, None)
    level, note = choose_level(SubdivisionOptions(level=5, max_faces=6 * 4**3), Surface(6), None)
    assert level == 3 and "lowered from 5 to 3" in note


# ------------------------------------------------------------ the pipeline
@pytest.fixture(scope="module")
def encoded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("subdiv_pipeline")
    points, counts, quads = torus_cage()

    def spin(m):
        op = m.AddRotateZOp()
        op.Set(0.0, Usd.TimeCode(1))
        op.Set(20.0, Usd.TimeCode(2))

    src = write_stage(tmp, "torus.usda", [("/World/Torus", points, counts, quads, None, spin),
                                          ("/World/Cube", CUBE * 0.5, [4] * 6, CUBE_FACES.ravel(), None, None)],
                      frames=(1, 2))
    out = tmp / "torus.encoded.usda"
    report = encode_scene(EncodeConfig(scene=src, output=out, resolution=(64, 48), bits=8))
    return tmp, src, out, report


def test_encode_records_the_levels_and_render_and_decode_use_them(encoded):
    tmp, src, out, report = encoded
    meta = usd_schema.read_encoding(Usd.Stage.Open(str(out)), None).meta
    sub = meta.subdivision
    assert sub.level == -1 and set(sub.prims) == {"/World/Torus", "/World/Cube"} and len(sub.levels) == 2
    assert all(lv >= 1 for row in sub.levels for lv in row)
    assert report.subdivision.startswith("auto")
    rep = render_sequence(RenderJobConfig(scene=out, output=str(tmp / "r.####.exr"), spp=1, max_depth=1,
                                          aovs=("mask", "id")))
    assert len(rep.frames) == 2 and not rep.notes
    dec = decode_sequence(DecodeConfig(encoded=out, renders=str(tmp / "r.####.exr"), output=str(tmp / "s.####.json")))
    assert dec.exit_code == 0, dec.summary_lines()
    from semantics_cli.io.exr import read_exr
    from semantics_cli.model import aovs

    head = next(iter(read_exr(tmp / "r.0001.exr").values())).attributes
    assert head[aovs.H_SUBDIVISION].startswith("auto") and head[aovs.H_SUBDIVISION_LEVELS]


def test_another_subdivision_level_leaves_the_mask_out_and_decode_refuses_it(encoded):
    tmp, _, out, _ = encoded
    rep = render_sequence(RenderJobConfig(scene=out, output=str(tmp / "cage.####.exr"), frames="1", spp=1,
                                          max_depth=1, aovs=("mask", "id"), subdivision_level=0))
    assert any("mask AOV is left out" in n for n in rep.notes)
    from semantics_cli.errors import DecodeError

    with pytest.raises(DecodeError, match="disagrees with encoding"):
        decode_sequence(DecodeConfig(encoded=out, renders=str(tmp / "r.####.exr"), output=str(tmp / "x.####.json"),
                                     subdivision_level=2))


def test_scenes_without_subdivision_meshes_are_untouched(tmp_path):
    path = write_stage(tmp_path, "p.usda", [("/World/Cube", CUBE, [4] * 6, CUBE_FACES.ravel(), "none", None)])
    stage = StageScene.open(path)
    fs = stage.frame(1, camera=camera_of(stage))
    assert fs.subdivision_levels == {} and fs.triangles.shape[0] == 12
    assert not any("subdivision" in w for w in stage.warnings)


# ------------------------------------------------------------ face-varying
def test_texture_coordinates_are_refined_with_the_surface_and_split_at_seams(tmp_path):
    from semantics_cli.usd.subdivision import SubdivisionReader, refined_primvar
    from tests.test_subdiv_refine import grid

    n = 4
    points, counts, quads = grid(n, np.zeros((n + 1, n + 1)))
    # st = (x, y) / n, indexed; the faces right of x = 2 are a second UV island shifted by 10 in s
    right = np.repeat(np.arange(n * n) // n >= 2, 4)
    idx = quads + np.where(right, (n + 1) ** 2, 0)
    st = np.concatenate([points[:, :2] / n, points[:, :2] / n + [10.0, 0.0]])

    def author(m):
        pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        pv.Set(Vt.Vec2fArray.FromNumpy(st.astype(np.float32)))
        pv.SetIndices(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
        colors = UsdGeom.PrimvarsAPI(m).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray,
                                                      UsdGeom.Tokens.vertex)
        colors.Set(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))

    path = write_stage(tmp_path, "st.usda", [("/World/Grid", points, counts, quads, None, author)])
    usd_stage = Usd.Stage.Open(str(path))
    prim = usd_stage.GetPrimAtPath("/World/Grid")
    reader = SubdivisionReader()
    cage, notes = reader.cage(prim, "/World/Grid", Usd.TimeCode(1))
    local = reader.local(cage, 3)
    got = refined_primvar(local, UsdGeom.PrimvarsAPI(prim).GetPrimvar("st"), Usd.TimeCode(1))
    # linear data is reproduced by the limit (the grid is flat and regular): s = x / n (+ 10 right of the seam)
    island = got[:, 0] > 5
    np.testing.assert_allclose(got[:, 0] - 10 * island, local.points[:, 0] / n, atol=1e-6)
    np.testing.assert_allclose(got[:, 1], local.points[:, 1] / n, atol=1e-6)
    on_seam = np.abs(local.points[:, 0] - 2) < 1e-9
    assert on_seam.sum() == 2 * (8 * n + 1)  # every seam vertex twice, once per island
    assert island[local.points[:, 0] > 2 + 1e-9].all() and not island[local.points[:, 0] < 2 - 1e-9].any()
    color = refined_primvar(local, UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor"), Usd.TimeCode(1))
    np.testing.assert_allclose(color, local.points, atol=1e-6)  # vertex primvars go like the points


def test_the_frame_budget_lowers_the_highest_levels_first():
    from semantics_cli.model.subdiv.levels import fit_frame_budget

    faces = np.array([[6 * 4**lv for lv in range(11)], [100 * 4**lv for lv in range(11)]])
    # 6 * 4^5 + 100 * 4^3 = 6144 + 6400 fits 13000; 6 * 4^6 + 100 * 4^3 = 24576 + 6400 does not
    np.testing.assert_array_equal(fit_frame_budget([6, 3], faces, 13000), [5, 3])
    np.testing.assert_array_equal(fit_frame_budget([2, 2], faces, 1), [1, 1])  # never below 1
    np.testing.assert_array_equal(fit_frame_budget([0, 4], faces, 10), [0, 1])  # cages are not counted
