"""`scenesem encode` on real stages: the layer it writes, the methods, static reuse, bad input."""

from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom  # noqa: I001

from semantics_cli.errors import CodecError, SceneError
from semantics_cli.frameblock import coverage
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model.subdiv.levels import SubdivisionOptions
from semantics_cli.pipeline.encode import CoverageEngine, EncodeConfig, encode_scene
from semantics_cli.usd import schema as S
from semantics_cli.usd.stage import StageScene
from tests.conftest import CORPUS, TABLE, needs_corpus


def _simple_stage(path: Path, cameras=1, inf=False, empty=False, quad=False) -> Path:
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(4)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    for c in range(cameras):
        cam = UsdGeom.Camera.Define(stage, f"/Cam{c}")
        cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
        cam.GetHorizontalApertureAttr().Set(36.0)
        cam.GetVerticalApertureAttr().Set(20.25)
    s = UsdGeom.Sphere.Define(stage, "/World/ball")
    op = s.AddTranslateOp()
    for t in range(1, 5):
        op.Set(Gf.Vec3d(-2.5 + t, 0, 0), t)
    UsdGeom.Cube.Define(stage, "/World/box").AddTranslateOp().Set(Gf.Vec3d(0, -2, -2))
    if quad:
        m = UsdGeom.Mesh.Define(stage, "/World/quad")
        m.GetPointsAttr().Set([(-4, -4, -5), (4, -4, -5), (4, 4, -5), (-4, 4, -5)])
        m.GetFaceVertexCountsAttr().Set([4])
        m.GetFaceVertexIndicesAttr().Set([0, 1, 2, 3])
    if inf:
        m = UsdGeom.Mesh.Define(stage, "/World/inf")
        m.GetPointsAttr().Set([(0, 0, 0), (float("inf"), 0, 0), (0, 1, 0)])
        m.GetFaceVertexCountsAttr().Set([3])
        m.GetFaceVertexIndicesAttr().Set([0, 1, 2])
    if empty:
        UsdGeom.Mesh.Define(stage, "/World/empty")
    stage.GetRootLayer().Save()
    return path


def test_encode_writes_sublayer_and_exact_masks(tmp_path):
    src = _simple_stage(tmp_path / "scene.usda")
    before = src.read_bytes()
    out = tmp_path / "enc" / "scene.enc.usdc"
    rep = encode_scene(EncodeConfig(scene=src, output=out, bits=8, resolution=(320, 180)))
    assert src.read_bytes() == before
    assert rep.name == "Cam0" and rep.objects == 2 and len(rep.frames) == 4
    stage = Usd.Stage.Open(str(out))
    assert stage.GetRootLayer().subLayerPaths[0] == "../scene.usda"
    # a stage's time range is its root layer's alone: the encoded stage carries the scene's
    assert stage.HasAuthoredTimeCodeRange() and (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 4.0)
    enc = S.read_encoding(stage)
    grid = BlockGrid(8, "seed", 320, 180)
    for f in range(4):
        for k in range(2):
            blocks = enc.blocks[f][k]
            assert np.array_equal(enc.codes[f, k], grid.encode_blocks(blocks))
            assert set(blocks.tolist()) <= set(grid.decode_blocks(enc.codes[f, k]).tolist())
    ball = enc.objects.index("/World/ball")
    # the ball moves right: its rightmost covered column grows
    right = [int((enc.blocks[f][ball] % grid.cols).max()) for f in range(4)]
    assert right == sorted(right) and right[-1] > right[0]
    prim = stage.GetPrimAtPath("/World/ball")
    assert prim.HasAPI(S.API_NAME, "Cam0")
    assert prim.GetAttribute(S.attr_name("Cam0", "r")).GetTimeSamples() == [1.0, 2.0, 3.0, 4.0]
    assert enc.meta.method == "exact" and enc.meta.resolution == (320, 180)


def test_bundled_table_methods_and_static_reuse(tmp_path):
    st = StageScene.open(TABLE)
    grid = BlockGrid(16, "seed", 480, 270)
    engine = CoverageEngine(grid, "exact")
    for t in (1.0, 17.0, 40.0):
        frame = st.frame(t)
        cam = st.camera("/Camera", t, 480, 270)
        cached = engine(frame, cam)
        direct = coverage.cover_exact(frame, cam, grid)
        assert np.array_equal(cached, direct)
        bbox = coverage.cover_bbox(frame, cam, grid)
        edges = coverage.cover_edges(frame, cam, grid)
        assert not (direct & ~bbox).any()
        assert not (direct & ~edges).any()  # triangle meshes: the edge test only over-covers
        assert (bbox & ~direct).sum() > 0
    assert engine.reused >= 2 * 16  # 16 static parts reused on frames 2 and 3
    assert st.stats["static_objects"] == 16


def test_encode_64_bits_round_trip(tmp_path):
    src = _simple_stage(tmp_path / "scene.usda", quad=True)
    out = tmp_path / "e64.usda"
    encode_scene(EncodeConfig(scene=src, output=out, bits=64, layout="square", resolution=(512, 512), frames="1"))
    enc = S.read_encoding(Usd.Stage.Open(str(out)))
    grid = BlockGrid(64, "square", 512, 512)
    quad = enc.objects.index("/World/quad")
    # the quad fills the middle of the view: many blocks, high bits set
    assert enc.blocks[0][quad].size > 100
    code = enc.codes[0, quad]
    assert np.array_equal(code, grid.encode_blocks(enc.blocks[0][quad]))
    assert int(code.max()) >= 2**63


def test_polygon_edges_feed_the_paper_method(tmp_path):
    src = _simple_stage(tmp_path / "scene.usda", quad=True)
    st = StageScene.open(src, subdivision=SubdivisionOptions(level=0))  # the quad is a subdivision mesh: its cage
    frame = st.frame(1)
    quad = st.objects.index("/World/quad")
    assert (frame.edge_object == quad).sum() == 4  # the authored quad's 4 edges, not its diagonal


def test_errors_are_one_line_and_write_nothing(tmp_path):
    out = tmp_path / "o.usda"
    with pytest.raises(SceneError):
        encode_scene(EncodeConfig(scene=tmp_path / "missing.usda", output=out))
    bad = tmp_path / "bad.usda"
    bad.write_text("this is not usd\n")
    with pytest.raises(SceneError):
        encode_scene(EncodeConfig(scene=bad, output=out))
    src = _simple_stage(tmp_path / "two.usda", cameras=2)
    with pytest.raises(SceneError, match="2 cameras.*--camera"):
        encode_scene(EncodeConfig(scene=src, output=out))
    with pytest.raises(SceneError, match="no camera at /Nope"):
        encode_scene(EncodeConfig(scene=src, output=out, camera="/Nope"))
    with pytest.raises(SceneError):
        encode_scene(EncodeConfig(scene=src, output=out, camera="/Cam0", frames="9-1"))
    with pytest.raises(CodecError, match="more than the"):
        encode_scene(EncodeConfig(scene=src, output=out, camera="/Cam0", bits=64, resolution=(64, 64)))
    with pytest.raises(SceneError, match="overwrite the source"):
        encode_scene(EncodeConfig(scene=src, output=src, camera="/Cam0"))
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.usda", "two.usda"]


def test_non_finite_and_empty_meshes_are_skipped_with_warnings(tmp_path):
    src = _simple_stage(tmp_path / "s.usda", inf=True, empty=True)
    rep = encode_scene(EncodeConfig(scene=src, output=tmp_path / "o.usda", resolution=(160, 90)))
    text = " ".join(rep.warnings)
    assert "/World/inf" in text and "non-finite" in text
    assert "/World/empty" in text


@needs_corpus
def test_corpus_infgeom(tmp_path):
    src = CORPUS / "usd" / "openusd_InfGeom" / "infGeom.usda"
    st = StageScene.open(src)
    frame = st.frame(0)
    assert frame.triangles.shape[0] == 0
    assert any("non-finite" in w for w in st.warnings)


@pytest.mark.parametrize("up", ["Y", "Z"])
def test_camera_auto_frames_the_stage_and_is_written(tmp_path, up):
    src = tmp_path / "nocam.usda"
    stage = Usd.Stage.CreateNew(str(src))
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.Cube.Define(stage, "/W/a").AddTranslateOp().Set(Gf.Vec3d(100, 5, -40))
    UsdGeom.Sphere.Define(stage, "/W/b").AddTranslateOp().Set(Gf.Vec3d(130, 0, -60))
    stage.GetRootLayer().Save()
    with pytest.raises(SceneError, match="--camera auto"):
        encode_scene(EncodeConfig(scene=src, output=tmp_path / "x.usda"))
    out = tmp_path / "auto.usda"
    rep = encode_scene(EncodeConfig(scene=src, output=out, camera="auto", resolution=(320, 180)))
    assert rep.camera == "/ScenesemAutoCamera"
    st = StageScene.open(out)
    assert "/ScenesemAutoCamera" in st.cameras()
    cam = st.camera("/ScenesemAutoCamera", 0, 320, 180)
    pix, _, ok = cam.project(st.frame(0).vertices)
    assert ok.all() and (pix >= 0).all() and (pix[:, 0] < 320).all() and (pix[:, 1] < 180).all()
    # what render and decode read back gives the same masks as the encode computed
    enc = S.read_encoding(st.stage)
    grid = BlockGrid(8, "seed", 320, 180)
    again = grid.encode(coverage.cover_exact(st.frame(0), cam, grid))
    order = [enc.objects.index(p) for p in st.objects]
    assert np.array_equal(enc.codes[0, order], again)


def test_points_and_normals_of_the_wrong_type_are_skipped(tmp_path):
    src = tmp_path / "types.usda"
    src.write_text("""#usda 1.0
def Camera "Cam"
{
    double3 xformOp:translate = (0, 0, 8)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
def Mesh "intpts"
{
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
    int[] points = [0, 1, 2]
}
def Mesh "badnormals"
{
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    int[] normals = [1, 2, 3]
}
""")
    rep = encode_scene(EncodeConfig(scene=src, output=tmp_path / "o.usda", resolution=(64, 36)))
    assert any("/intpts" in w and "3-vectors" in w for w in rep.warnings)
    enc = S.read_encoding(Usd.Stage.Open(str(tmp_path / "o.usda")))
    assert enc.blocks[0][enc.objects.index("/badnormals")].size > 0  # normals computed instead
