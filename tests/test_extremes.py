"""Numerical stability at the extremes, end to end: encode -> render -> decode on real USD stages.

Every case builds a small stage with pxr, runs the library's own ``encode_scene``,
``render_sequence`` and ``decode_sequence`` (real Embree, real EXR files read back)
and checks that the pipeline stays exact -- or refuses with one clear line
(a ScenesemError, nothing written).

"Exact" means: with ``--method visible`` at one sample per pixel the encoded block
sets equal the blocks of the render's ``id.object`` AOV, every mask pixel holds its
object's code, and decode finds 0 foreign codes and 0 misses; ``exact`` coverage
claims a superset of the ``visible`` blocks.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

import semantics_cli.usd
from semantics_cli.errors import CodecError, SceneError, ScenesemError
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.io import cryptomatte, cryptomatte_layers, exr
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from semantics_cli.render import has_embree
from semantics_cli.usd import schema as usd_schema
from semantics_cli.usd.stage import StageScene

# pxr must load after semantics_cli.usd (it registers the schema plugin)
PLUGIN_DIR = semantics_cli.usd.SCHEMA_DIR
from pxr import Gf, Usd, UsdGeom, UsdLux, Vt  # noqa: E402

pytestmark = pytest.mark.skipif(not has_embree, reason="embreex not installed")

W, H = 160, 90


# ------------------------------------------------------------------ stages
def new_stage(path: Path, start: float = 1, end: float = 1, tcps: float | None = None, fps: float | None = None):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    if tcps is not None:
        stage.SetTimeCodesPerSecond(tcps)
    if fps is not None:
        stage.SetFramesPerSecond(fps)
    return stage


def add_camera(stage, path="/Cam", pos=(0.0, 2.0, 10.0), rot_x=-11.0, focal=35.0, aperture=(36.0, 20.25),
               clip=(0.1, 100.0), ortho=False, offset=(0.0, 0.0)):
    cam = UsdGeom.Camera.Define(stage, path)
    cam.AddTranslateOp().Set(Gf.Vec3d(*pos))
    if rot_x:
        cam.AddRotateXOp().Set(float(rot_x))
    cam.CreateFocalLengthAttr(float(focal))
    cam.CreateHorizontalApertureAttr(float(aperture[0]))
    cam.CreateVerticalApertureAttr(float(aperture[1]))
    cam.CreateClippingRangeAttr(Gf.Vec2f(float(clip[0]), float(clip[1])))
    cam.CreateHorizontalApertureOffsetAttr(float(offset[0]))
    cam.CreateVerticalApertureOffsetAttr(float(offset[1]))
    if ortho:
        cam.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    return cam


def add_mesh(stage, path, points, counts, indices):
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in points]))
    m.CreateFaceVertexCountsAttr(list(counts))
    m.CreateFaceVertexIndicesAttr(list(indices))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    return m


def add_floor(stage, path, half=6.0, y=0.0):
    pts = [(-half, y, -half), (half, y, -half), (half, y, half), (-half, y, half)]
    return add_mesh(stage, path, pts, [4], [0, 3, 2, 1])  # counter-clockwise seen from +Y


def add_sun(stage, path="/Sun", rot_x=-60.0):
    sun = UsdLux.DistantLight.Define(stage, path)
    sun.AddRotateXOp().Set(float(rot_x))
    sun.CreateIntensityAttr(3.0)
    sun.CreateNormalizeAttr(True)
    return sun


def add_table(stage, root="/World"):
    """A floor, a ball and a box under ``root`` (unit scale)."""
    add_floor(stage, f"{root}/floor")
    ball = UsdGeom.Sphere.Define(stage, f"{root}/ball")
    ball.AddTranslateOp().Set(Gf.Vec3d(-1.5, 1.0, 0.0))
    box = UsdGeom.Cube.Define(stage, f"{root}/box")
    box.CreateSizeAttr(1.5)
    box.AddTranslateOp().Set(Gf.Vec3d(1.5, 0.75, -1.0))
    box.AddRotateYOp().Set(30.0)


def table_stage(path: Path, scale: float = 1.0, shift: float = 0.0, camera_in_root: bool = False) -> Path:
    """The table under a root Xform scaled by ``scale`` and moved by ``shift`` on every axis.

    The camera sees the same picture at any scale: its clipping range is scaled
    with the scene (clipping is in world units; a camera's own scale is ignored).
    """
    stage = new_stage(path)
    root = UsdGeom.Xform.Define(stage, "/World")
    root.AddTranslateOp().Set(Gf.Vec3d(shift, shift, shift))
    root.AddScaleOp().Set(Gf.Vec3f(scale, scale, scale))
    add_table(stage)
    clip = (0.1 * scale, 100.0 * scale)
    if camera_in_root:
        add_camera(stage, "/World/Cam", clip=clip)
    else:
        add_camera(stage, pos=(shift, shift + 2.0 * scale, shift + 10.0 * scale), clip=clip)
    add_sun(stage)
    stage.GetRootLayer().Save()
    return path


# ---------------------------------------------------------------- pipeline
@dataclass
class Run:
    """What one encode -> render -> decode produced."""

    enc: usd_schema.Encoding
    encode_report: object
    render_report: object = None
    decode_report: object = None
    parts: dict = field(default_factory=dict)  # time -> {part name: ExrPart}
    docs: dict = field(default_factory=dict)  # time -> semantics JSON

    @property
    def grid(self) -> BlockGrid:
        m = self.enc.meta
        return BlockGrid(m.bits, m.layout, *m.resolution)


def encode(src: Path, out: Path, **kw):
    cfg = dict(bits=8, layout="seed", method="visible", resolution=(W, H))
    cfg.update(kw)
    report = encode_scene(EncodeConfig(scene=src, output=out, **cfg))
    return report, usd_schema.read_encoding(StageScene.open(out).stage)


def strict_json(path) -> dict:
    """Parse a JSON file, failing on NaN / Infinity (which strict JSON does not allow)."""
    def refuse(token):
        raise AssertionError(f"{path} holds {token}")

    return json.loads(Path(path).read_text(), parse_constant=refuse)


def pipeline(src: Path, d: Path, *, spp=2, depth=2, render=True, decode=True, frames=None, render_aovs=None,
             decode_kw=None, **enc_kw) -> Run:
    d.mkdir(parents=True, exist_ok=True)
    rep, enc = encode(src, d / "enc.usda", frames=frames, **enc_kw)
    run = Run(enc, rep)
    if not render:
        return run
    rcfg = dict(spp=spp, max_depth=depth)
    if render_aovs is not None:
        rcfg["aovs"] = render_aovs
    run.render_report = render_sequence(RenderJobConfig(scene=d / "enc.usda", output=str(d / "r.####.exr"), **rcfg))
    for f in run.render_report.frames:
        run.parts[f.time] = exr.read_exr(f.path)
    if decode:
        cfg = DecodeConfig(encoded=d / "enc.usda", renders=str(d / "r.####.exr"), output=str(d / "s.####.json"),
                           **(decode_kw or {}))
        run.decode_report = decode_sequence(cfg)
        for f in run.decode_report.frames:
            if f.output is not None:
                run.docs[f.time] = strict_json(f.output)
    return run


def channel(part, name: str) -> np.ndarray:
    return part.pixels[..., list(part.channels).index(name)]


def id_image(parts) -> np.ndarray:
    """(h, w) int64 object index (in the id manifest's order), -1 for background."""
    return channel(parts[aovs.PART_MASK], aovs.ID_CHANNEL).astype(np.int64) - 1


def id_paths(parts) -> list[str]:
    manifest = json.loads(parts[aovs.PART_MASK].attributes[aovs.H_ID_MANIFEST])
    return [manifest[str(i)] for i in range(len(manifest))]


def mask_image(parts, bits: int) -> np.ndarray:
    """(h, w, 3) uint64 mask codes, joined from the 32-bit words for n > 32."""
    part = parts[aovs.PART_MASK]
    words = np.stack([channel(part, c) for c in aovs.mask_channels(bits)], axis=-1)
    return aovs.join_words(words, bits)


def render_blocks(run: Run, t: float) -> np.ndarray:
    """(k, num_blocks) bool in the encoding's object order: blocks where the id AOV shows each object."""
    grid, parts = run.grid, run.parts[t]
    ids = id_image(parts).reshape(-1)
    to_enc = np.array([run.enc.objects.index(p) for p in id_paths(parts)], dtype=np.int64)
    hit = ids >= 0
    covered = np.zeros((len(run.enc.objects), grid.num_blocks), dtype=bool)
    covered[to_enc[ids[hit]], grid.pixel_block_image.reshape(-1)[hit]] = True
    return covered


def encoded_blocks(enc, f: int) -> np.ndarray:
    """(k, num_blocks) bool of encoding frame ``f``."""
    m = enc.meta
    nb = m.cols * m.rows
    covered = np.zeros((len(enc.objects), nb), dtype=bool)
    for k, blocks in enumerate(enc.blocks[f]):  # loop over objects
        covered[k, blocks.astype(np.int64)] = True
    return covered


def assert_exact_pipeline(run: Run) -> None:
    """K = 1 visible encode == the render's AOVs, and decode verifies with 0 foreign / 0 misses."""
    assert run.decode_report.exit_code == 0, [f.line for f in run.decode_report.frames]
    for f, t in enumerate(run.enc.frames):
        parts = run.parts[t]
        assert np.array_equal(render_blocks(run, t), encoded_blocks(run.enc, f)), f"frame {t}: blocks differ"
        ids = id_image(parts)
        to_enc = np.array([run.enc.objects.index(p) for p in id_paths(parts)], dtype=np.int64)
        expect = np.zeros(ids.shape + (3,), dtype=np.uint64)
        expect[ids >= 0] = run.enc.codes[f][to_enc[ids[ids >= 0]]]
        assert np.array_equal(mask_image(parts, run.enc.bits), expect), f"frame {t}: mask AOV differs"
    for out in run.decode_report.frames:
        s = out.summary
        assert out.status == "verified"
        assert s["foreign_code_pixels"] == 0 and s["missed_pixels"] == 0 and s["code_mismatch_pixels"] == 0


def assert_one_line(exc: BaseException) -> None:
    msg = str(exc)
    assert isinstance(exc, ScenesemError) and msg and "\n" not in msg and "Traceback" not in msg


def by_path(enc, f: int = 0) -> dict[str, set[int]]:
    return {p: set(enc.blocks[f][k].tolist()) for k, p in enumerate(enc.objects)}


# =================================================================== 1. bits
@pytest.mark.parametrize(
    "bits, layout, resolution",
    [(4, "seed", (W, H)), (4, "square", (W, H)), (64, "seed", (256, 512)), (64, "square", (256, 256))],
    ids=["4-seed", "4-square", "64-seed", "64-square"],
)
def test_bits_extremes_intact_from_usd_to_exr_to_json(tmp_path, bits, layout, resolution):
    src = table_stage(tmp_path / "src.usda")
    run = pipeline(src, tmp_path / "out", bits=bits, layout=layout, resolution=resolution, spp=1, depth=1)
    grid = run.grid
    # USD: the codes read back are the OR of the exact blocks' bits
    codes = run.enc.codes[0]
    for k in range(len(run.enc.objects)):  # loop over objects (3)
        assert np.array_equal(codes[k], grid.encode_blocks(run.enc.blocks[0][k]))
    if bits == 64:  # the high word is really used, up to bit 63
        assert (codes >> np.uint64(32)).any()
        assert (codes & np.uint64(1 << 63)).any()
        part = run.parts[1.0][aovs.PART_MASK]
        assert {f"mask.{c}{w}" for c in "RGB" for w in (0, 1)} <= set(part.channels)
    assert_exact_pipeline(run)
    # JSON: the decoded objects carry the encoding's codes, as ints and as hex
    doc = run.docs[1.0]
    assert doc["bits"] == bits and (doc["cols"], doc["rows"]) == (grid.cols, grid.rows)
    for o in doc["objects"]:
        code = codes[run.enc.objects.index(o["path"])]
        assert [o["mask"][c] for c in "rgb"] == [int(v) for v in code]
        assert [o["mask"][f"{c}_hex"] for c in "rgb"] == [f"{int(v):0{bits // 4}x}" for v in code]


@pytest.mark.parametrize("layout, resolution", [("seed", (16, 8)), ("square", (16, 8))])
def test_one_pixel_blocks(tmp_path, layout, resolution):
    src = table_stage(tmp_path / "src.usda")
    run = pipeline(src, tmp_path / "out", bits=8, layout=layout, resolution=resolution, spp=1, depth=1)
    grid = run.grid
    assert (grid.cols, grid.rows) == resolution  # one block per pixel
    assert np.array_equal(grid.pixel_block_image.reshape(-1), np.arange(grid.num_blocks))
    assert_exact_pipeline(run)
    # with 1 px blocks the visible block sets are the id AOV itself
    ids = id_image(run.parts[1.0]).reshape(-1)
    paths = id_paths(run.parts[1.0])
    for k, p in enumerate(run.enc.objects):
        assert set(run.enc.blocks[0][k].tolist()) == set(np.flatnonzero(ids == paths.index(p)).tolist())


@pytest.mark.parametrize(
    "bits, layout, resolution",
    [(8, "seed", (15, 8)), (8, "seed", (16, 7)), (64, "seed", (W, H)), (64, "square", (255, 256)), (4, "seed", (7, 1))],
)
def test_grid_that_cannot_fit_is_refused(tmp_path, bits, layout, resolution):
    src = table_stage(tmp_path / "src.usda")
    out = tmp_path / "enc.usda"
    with pytest.raises(CodecError) as info:
        encode_scene(EncodeConfig(scene=src, output=out, bits=bits, layout=layout, resolution=resolution))
    assert_one_line(info.value)
    assert f"{resolution[0]}x{resolution[1]}" in str(info.value) and "bits" in str(info.value)
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["src.usda"]


# ================================================================== 2. scale
SCALES = [(1e-6, 0.0, False), (1e7, 0.0, False), (1.0, 1e6, False), (1e-6, 1e6, False), (1e7, 0.0, True),
          (1.0, 1e6, True)]
SCALE_IDS = ["scale-1e-6", "scale-1e7", "shift-1e6", "scale-1e-6-shift-1e6", "scale-1e7-camera-in-root",
             "shift-1e6-camera-in-root"]


@pytest.fixture(scope="module")
def unit_table(tmp_path_factory):
    d = tmp_path_factory.mktemp("unit")
    src = table_stage(d / "src.usda")
    run = pipeline(src, d / "visible", spp=4, depth=2)
    _, exact = encode(src, d / "exact.usda", method="exact")
    return run, exact


@pytest.mark.parametrize("scale, shift, camera_in_root", SCALES, ids=SCALE_IDS)
def test_scaled_and_far_scenes_match_the_unit_scene(tmp_path, unit_table, scale, shift, camera_in_root):
    ref, ref_exact = unit_table
    src = table_stage(tmp_path / "src.usda", scale, shift, camera_in_root)
    run = pipeline(src, tmp_path / "visible", spp=4, depth=2)
    _, exact = encode(src, tmp_path / "exact.usda", method="exact")
    assert_exact_pipeline(run)
    # masks unchanged: the same block set per object, for exact (float64) coverage ...
    assert by_path(exact) == by_path(ref_exact)
    # ... and for ray-cast coverage, which follows the id AOV
    ids, ref_ids = id_image(run.parts[1.0]), id_image(ref.parts[1.0])
    differ = int((ids != ref_ids).sum())
    # measured: 0 pixels differ, except 1 of 14400 (an edge pixel) for 1e-6 units at 1e6 from the origin,
    # where 1e-6 is 2**-20 of the distance and float64 rounding of the placed points differs
    assert differ <= 1
    if differ == 0:
        assert by_path(run.enc) == by_path(ref.enc)
    # no acne: the lit floor (away from its silhouette, where the pixel filter mixes in other
    # objects) is as bright as at unit scale, pixel by pixel and on average
    beauty = run.parts[1.0][aovs.PART_BEAUTY].pixels[..., :3].astype(np.float64).mean(axis=-1)
    ref_beauty = ref.parts[1.0][aovs.PART_BEAUTY].pixels[..., :3].astype(np.float64).mean(axis=-1)
    lit = lit_floor(ref)
    region_mean = ref_beauty[lit].mean()
    ratio = beauty[lit] / ref_beauty[lit]
    assert lit.sum() > 0.3 * ids.size
    assert beauty[lit].min() >= 0.5 * region_mean
    assert abs(beauty[lit].mean() / region_mean - 1.0) <= 0.05
    assert np.quantile(np.abs(ratio - 1.0), 0.999) <= 0.01  # same samples, same image: measured max 0.1 %
    assert abs(beauty.mean() / ref_beauty.mean() - 1.0) <= 0.05


def lit_floor(run: Run) -> np.ndarray:
    """(h, w) bool: floor pixels whose 5 x 5 neighbourhood is floor and which the sun reaches."""
    ids = id_image(run.parts[1.0])
    m = ids == id_paths(run.parts[1.0]).index("/World/floor")
    inner = m.copy()
    for dy in range(-2, 3):  # 25 shifted copies of the mask
        for dx in range(-2, 3):
            inner &= np.roll(np.roll(m, dy, axis=0), dx, axis=1)
    beauty = run.parts[1.0][aovs.PART_BEAUTY].pixels[..., :3].astype(np.float64).mean(axis=-1)
    return inner & (beauty > 0.5 * beauty[inner].mean())


def test_trace_origin_leaves_ordinary_scenes_alone(tmp_path):
    from semantics_cli.render.recentre import recentre, trace_origin

    near = StageScene.open(table_stage(tmp_path / "a.usda")).frame(1.0)
    assert not trace_origin(near).any()
    far = StageScene.open(table_stage(tmp_path / "b.usda", shift=1e6)).frame(1.0)
    origin = trace_origin(far)
    assert np.all(np.abs(origin - 1e6) <= 8.0) and np.all(origin % 8.0 == 0)  # a multiple of the extent's power of 2
    cam = StageScene.open(tmp_path / "b.usda").camera("/Cam", 1.0, W, H)
    moved, moved_cam = recentre(far, cam, origin)
    assert np.abs(moved.vertices).max() < 16 and np.allclose(moved_cam.position, cam.position - origin)
    assert np.allclose(cam.to_camera(far.vertices), moved_cam.to_camera(moved.vertices), atol=1e-9)


# ================================================================= 3. camera
def _camera_scene(stage, case: str) -> None:
    """The table, plus what ``case`` needs, seen by /Cam."""
    if case == "inside-sphere":  # the camera sits inside a closed sphere that also holds the table
        add_table(stage)
        shell = UsdGeom.Sphere.Define(stage, "/World/shell")
        shell.CreateRadiusAttr(30.0)
        add_camera(stage)
    elif case == "behind-and-straddling":  # camera at (0, 2, 10) looking down -Z
        add_table(stage)
        behind = UsdGeom.Cube.Define(stage, "/World/behind")
        behind.AddTranslateOp().Set(Gf.Vec3d(0.0, 2.0, 15.0))  # 5 units behind the camera
        # a thin slab from 8 units behind the camera to 10 in front of it, 1 unit below the eye
        add_mesh(stage, "/World/straddle", [(-0.5, 1.0, 18.0), (0.5, 1.0, 18.0), (0.5, 1.0, 0.0), (-0.5, 1.0, 0.0)],
                 [4], [0, 3, 2, 1])
        add_camera(stage, rot_x=0.0)
    elif case == "clip-1e-5-1e9":
        add_table(stage)
        tiny = UsdGeom.Sphere.Define(stage, "/World/tiny")  # 3e-5 in front of the lens, 1e-5 across
        tiny.CreateRadiusAttr(5e-6)
        tiny.AddTranslateOp().Set(Gf.Vec3d(-4e-6, 2.0 - 1e-6, 10.0 - 3e-5))
        huge = UsdGeom.Sphere.Define(stage, "/World/huge")  # 5e8 away, 2e8 across
        huge.CreateRadiusAttr(1e8)
        huge.AddTranslateOp().Set(Gf.Vec3d(1.2e8, 1e8, -5e8))
        add_camera(stage, rot_x=0.0, clip=(1e-5, 1e9))
    elif case == "focal-1mm":  # a 174 degree field of view
        add_table(stage)
        add_camera(stage, pos=(0.0, 3.0, 3.0), rot_x=-30.0, focal=1.0)
    elif case == "focal-10m":  # a 0.2 degree field of view: the table from 2.2 km
        add_table(stage)
        add_camera(stage, pos=(0.0, 1.0 + 2200.0 * math.tan(math.radians(11.0)), 2200.0), rot_x=-11.0, focal=10000.0,
                   clip=(1000.0, 4000.0))
    elif case == "orthographic":  # a 14 unit wide window
        add_table(stage)
        add_camera(stage, pos=(0.0, 8.0, 8.0), rot_x=-45.0, aperture=(140.0, 78.75), ortho=True)
    elif case == "ortho-offset":
        add_table(stage)
        add_camera(stage, pos=(0.0, 8.0, 8.0), rot_x=-45.0, aperture=(140.0, 78.75), ortho=True, offset=(30.0, -20.0))
    elif case == "film-offset":  # the film shifted by a third of its width and a fifth of its height
        add_table(stage)
        add_camera(stage, offset=(12.0, -4.0))
    else:  # pragma: no cover - the parametrisation lists every case
        raise ValueError(case)
    add_sun(stage)


CAMERA_CASES = ["inside-sphere", "behind-and-straddling", "clip-1e-5-1e9", "focal-1mm", "focal-10m", "orthographic",
                "ortho-offset", "film-offset"]


@pytest.mark.parametrize("case", CAMERA_CASES)
def test_camera_extremes_visible_equals_render_and_exact_contains_it(tmp_path, case):
    src = tmp_path / "src.usda"
    stage = new_stage(src)
    _camera_scene(stage, case)
    stage.GetRootLayer().Save()
    run = pipeline(src, tmp_path / "visible", spp=1, depth=2)
    assert_exact_pipeline(run)
    blocks = by_path(run.enc)
    for method in ("exact", "bbox"):  # (edges, the paper's test, misses blocks inside large polygons)
        _, enc = encode(src, tmp_path / f"{method}.usda", method=method)
        other = by_path(enc)
        for p, vis in blocks.items():  # loop over objects
            assert vis <= other[p], f"{method} misses visible blocks of {p}"
        if method == "exact":
            exact = other
    seen = {p for p, b in blocks.items() if b}
    grid = run.grid
    if case == "inside-sphere":
        assert seen == {"/World/shell", "/World/floor", "/World/ball", "/World/box"}
    elif case == "behind-and-straddling":
        _, bbox = encode(src, tmp_path / "bbox2.usda", method="bbox")
        for enc in (run.enc, bbox):
            k = enc.objects.index("/World/behind")
            assert enc.blocks[0][k].size == 0 and not enc.codes[0, k].any()
        assert not exact["/World/behind"]
        # the slab is below the eye: its front part lies in the lower half; a folded-over back
        # part would land in the upper half
        for method_blocks in (exact, by_path(bbox)):
            rows = {b // grid.cols for b in method_blocks["/World/straddle"]}
            assert rows and min(rows) >= grid.rows // 2
        assert "/World/straddle" in seen
    elif case == "clip-1e-5-1e9":
        assert {"/World/tiny", "/World/huge", "/World/floor"} <= seen
    else:
        assert {"/World/floor", "/World/ball", "/World/box"} <= seen


@pytest.mark.parametrize("scale", [(0.0, 0.0, 0.0), (1.0, 0.0, 1.0), (float("nan"), 1.0, 1.0)],
                         ids=["zero", "flat", "nan"])
def test_degenerate_camera_transform_is_refused(tmp_path, scale):
    src = tmp_path / "src.usda"
    stage = new_stage(src)
    add_table(stage)
    add_camera(stage).AddScaleOp().Set(Gf.Vec3f(*scale))
    stage.GetRootLayer().Save()
    out = tmp_path / "enc.usda"
    with pytest.raises(SceneError) as info:
        encode_scene(EncodeConfig(scene=src, output=out, resolution=(W, H)))
    assert_one_line(info.value)
    assert str(info.value) == "camera /Cam: its transform at time 1 is degenerate (a zero scale or non-finite values)"
    assert not out.exists()


# ============================================================= 4. degenerate
def _degenerate_stage(path: Path) -> Path:
    stage = new_stage(path)
    add_table(stage)
    nan, inf = float("nan"), float("inf")
    tri = [(-3.0, 2.0, 1.0), (-2.0, 2.0, 1.0), (-2.5, 3.0, 1.0)]
    # a quad plus a zero-area triangle (three collinear points) and a triangle with a repeated point
    add_mesh(stage, "/World/slivers", tri + [(-1.0, 2.0, 1.0), (0.0, 2.0, 1.0), (1.0, 2.0, 1.0)],
             [3, 3, 3], [0, 1, 2, 3, 4, 5, 1, 1, 2])
    add_mesh(stage, "/World/only_slivers", [(2.0, 2.3, 1.0), (3.0, 2.3, 1.0), (4.0, 2.3, 1.0)], [3], [0, 1, 2])
    # the same triangle four times, twice with each winding
    add_mesh(stage, "/World/repeated", [(0.5, 2.5, 2.0), (1.5, 2.5, 2.0), (1.0, 3.2, 2.0)], [3, 3, 3, 3],
             [0, 1, 2, 0, 1, 2, 2, 1, 0, 0, 1, 2])
    # two objects with identical triangles (they z-fight: encode and render must pick the same one)
    for name in ("twin_a", "twin_b"):
        add_mesh(stage, f"/World/{name}", [(2.0, 0.5, 2.0), (3.5, 0.5, 2.0), (2.7, 1.8, 2.0)], [3], [0, 1, 2])
    add_mesh(stage, "/World/nan_points", [(0.0, 0.0, 3.0), (nan, 1.0, 3.0), (1.0, 1.0, 3.0)], [3], [0, 1, 2])
    add_mesh(stage, "/World/inf_points", [(0.0, 0.0, 3.0), (inf, 1.0, 3.0), (1.0, -inf, 3.0)], [3], [0, 1, 2])
    no_faces = UsdGeom.Mesh.Define(stage, "/World/no_faces")
    no_faces.CreatePointsAttr([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)])
    flat = UsdGeom.Cube.Define(stage, "/World/zero_scale")
    flat.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.0, 2.0))
    flat.AddScaleOp().Set(Gf.Vec3f(0.0, 0.0, 0.0))
    flat_axis = UsdGeom.Sphere.Define(stage, "/World/zero_scale_y")
    flat_axis.AddTranslateOp().Set(Gf.Vec3d(-2.0, 1.0, 2.0))
    flat_axis.AddScaleOp().Set(Gf.Vec3f(1.0, 0.0, 1.0))
    add_camera(stage)
    add_sun(stage)
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("method", ["visible", "exact", "bbox", "edges"])
def test_degenerate_input(tmp_path, method):
    src = _degenerate_stage(tmp_path / "src.usda")
    if method != "visible":  # geometric methods: encode and decode against a visible-method render
        rep, enc = encode(src, tmp_path / f"{method}.usda", method=method)
        blocks = by_path(enc)
        _, vis = encode(src, tmp_path / "vis.usda", method="visible")
        if method != "edges":
            assert all(b <= blocks[p] for p, b in by_path(vis).items())
    else:
        run = pipeline(src, tmp_path / "out", spp=2, depth=2)
        assert_exact_pipeline(run)
        rep, enc, blocks = run.encode_report, run.enc, by_path(run.enc)
        doc = run.docs[1.0]  # strict_json already refused NaN / Infinity anywhere in it
        objs = {o["path"]: o for o in doc["objects"]}
        for p in ("/World/zero_scale", "/World/zero_scale_y", "/World/nan_points", "/World/inf_points",
                  "/World/no_faces"):
            if p in objs:
                assert not objs[p]["present"] and objs[p]["visible_pixels"] == 0 and objs[p]["mask"]["r"] == 0
        assert objs["/World/slivers"]["visible_pixels"] > 0 and objs["/World/repeated"]["visible_pixels"] > 0
        assert objs["/World/twin_a"]["visible_pixels"] + objs["/World/twin_b"]["visible_pixels"] > 0
    for p in ("/World/nan_points", "/World/inf_points", "/World/no_faces"):
        assert any(p in w for w in rep.warnings), (p, rep.warnings)
        assert all("\n" not in w for w in rep.warnings)
    for p in ("/World/zero_scale", "/World/zero_scale_y", "/World/nan_points", "/World/inf_points", "/World/no_faces"):
        if p in enc.objects:
            assert not blocks[p] and not enc.codes[0, enc.objects.index(p)].any(), p
    assert blocks["/World/slivers"] and blocks["/World/repeated"] and blocks["/World/floor"]
    if method in ("exact", "bbox", "edges"):  # a zero-area triangle still covers the blocks its segment crosses
        assert blocks["/World/only_slivers"]


# ================================================================== 5. time
def _moving_cube_stage(path: Path, start: float, end: float, samples: dict, tcps=None, fps=None) -> Path:
    """The usdwg_foundation ``large_start_end_timeCodes.usda`` idea: a cube translated by time samples."""
    stage = new_stage(path, start, end, tcps, fps)
    add_floor(stage, "/World/floor")
    cube = UsdGeom.Cube.Define(stage, "/World/cube")
    op = cube.AddTranslateOp()
    for t, x in samples.items():
        op.Set(Gf.Vec3d(x, 0.5, 0.0), t)
    add_camera(stage)
    add_sun(stage)
    stage.GetRootLayer().Save()
    return path


def test_time_codes_at_plus_minus_1e7(tmp_path):
    src = _moving_cube_stage(tmp_path / "src.usda", -1e7, 1e7, {0: -3.0, 100: 3.0})
    out = tmp_path / "out"
    # the authored range is 20,000,001 frames: refused by encode and render, nothing written
    with pytest.raises(SceneError) as info:
        encode_scene(EncodeConfig(scene=src, output=out / "enc.usda", resolution=(W, H)))
    assert_one_line(info.value)
    assert "20000001 frames" in str(info.value) and not out.exists()
    with pytest.raises(SceneError) as info:
        render_sequence(RenderJobConfig(scene=src, output=str(out / "r.####.exr"), spp=1, max_depth=1))
    assert_one_line(info.value)
    assert "20000001 frames" in str(info.value) and not out.exists()
    # explicit frames at both ends work; values are held beyond the last time sample
    run = pipeline(src, out, frames="-10000000,50,10000000", spp=1, depth=1)
    assert run.enc.frames == [-1e7, 50.0, 1e7]
    assert_exact_pipeline(run)
    names = sorted(p.name for p in out.iterdir() if p.suffix in (".exr", ".json"))
    assert names == ["r.-10000000.exr", "r.0050.exr", "r.10000000.exr",
                     "s.-10000000.json", "s.0050.json", "s.10000000.json"]
    cols = run.grid.cols
    cube = run.enc.objects.index("/World/cube")
    centre = [float(np.mean(run.enc.blocks[f][cube] % cols)) for f in range(3)]
    assert centre[0] < cols / 2 - 2 and abs(centre[1] - (cols - 1) / 2) < 1.5 and centre[2] > cols / 2 + 1
    for t in run.enc.frames:
        doc = run.docs[t]
        assert doc["frame"] == int(t) and doc["time_code"] == t
        assert float(run.parts[t][aovs.PART_MASK].attributes[aovs.H_FRAME]) == t
    index = [json.loads(line) for line in run.decode_report.index.read_text().splitlines()]
    assert [i["frame"] for i in index] == [-10000000, 50, 10000000] and {i["status"] for i in index} == {"verified"}


def test_sample_frame_index_is_unsigned_and_distinct():
    from semantics_cli.pipeline.render import sample_frame_index

    idx = [sample_frame_index(t) for t in (-1e7, -1.0, 0.0, 1.0, 1.5, 1e7, -1e300, 1e307)]
    assert all(0 <= i < 2**64 for i in idx) and len(set(idx)) == len(idx)
    assert idx[1] == 2**64 - 1000 and idx[3] == 1000  # positive frames sample as before


def test_one_frame_range(tmp_path):
    src = _moving_cube_stage(tmp_path / "src.usda", 7, 7, {0: -3.0, 100: 3.0})
    run = pipeline(src, tmp_path / "out", spp=1, depth=1)
    assert run.enc.frames == [7.0] and list(run.parts) == [7.0] and list(run.docs) == [7.0]
    assert_exact_pipeline(run)
    assert run.docs[7.0]["frame"] == 7 and Path(run.render_report.frames[0].path).name == "r.0007.exr"


@pytest.mark.parametrize("method", ["bbox", "exact"])
def test_thousand_frames_encode(tmp_path, method):
    src = _moving_cube_stage(tmp_path / "src.usda", 1, 1000, {1: -3.0, 1000: 3.0})
    rep, enc = encode(src, tmp_path / "enc.usda", method=method, resolution=(32, 16), bits=8)
    assert len(rep.frames) == 1000 and enc.frames == [float(t) for t in range(1, 1001)]
    assert enc.codes.shape == (1000, 2, 3)
    floor, cube = enc.objects.index("/World/floor"), enc.objects.index("/World/cube")
    assert rep.reused_static == 999  # the floor is covered once, then reused
    assert all(np.array_equal(enc.blocks[f][floor], enc.blocks[0][floor]) for f in range(1000))
    cols = np.array([enc.blocks[f][cube] % 16 for f in (0, 333, 666, 999)], dtype=object)
    left = [int(c.min()) for c in cols]
    assert left == sorted(left) and left[0] < left[-1]  # the cube moves right
    grid = BlockGrid(8, "seed", 32, 16)
    sample = np.arange(0, 1000, 37)
    assert all(np.array_equal(enc.codes[f, cube], grid.encode_blocks(enc.blocks[f][cube])) for f in sample)


def test_time_codes_per_second_48(tmp_path):
    # 48 time codes per second played at 24 fps: frames are time codes, step 1
    src = _moving_cube_stage(tmp_path / "src.usda", 1, 4, {1: -3.0, 4: 3.0}, tcps=48, fps=24)
    info = StageScene.open(src).info()
    assert info.time_codes_per_second == 48 and info.frames_per_second == 24
    run = pipeline(src, tmp_path / "out", spp=1, depth=1, frames="1-4,2.5")
    assert run.enc.frames == [1.0, 2.0, 3.0, 4.0, 2.5]
    assert_exact_pipeline(run)
    assert sorted(p.name for p in (tmp_path / "out").glob("r.*.exr")) == [
        "r.0001.exr", "r.0002.5.exr", "r.0002.exr", "r.0003.exr", "r.0004.exr"]
    assert [run.docs[t]["time_code"] for t in run.enc.frames] == run.enc.frames
    # linear interpolation between the samples at time codes 1 and 4: x = -3 + 2 (t - 1)
    for t in run.enc.frames:
        cube = next(o for o in run.docs[t]["objects"] if o["path"] == "/World/cube")
        assert cube["translate"] == pytest.approx([-3.0 + 2.0 * (t - 1.0), 0.5, 0.0])
    # the encoded layer keeps the source's rate: otherwise USD would rescale the sublayer's samples by 24/48
    assert Usd.Stage.Open(str(tmp_path / "out" / "enc.usda")).GetTimeCodesPerSecond() == 48


def test_values_authored_at_one_time_code_only(tmp_path):
    src = tmp_path / "src.usda"
    stage = new_stage(src, 1, 3)
    add_floor(stage, "/World/floor")
    held = UsdGeom.Sphere.Define(stage, "/World/held")  # one time sample each, at time code 2
    held.AddTranslateOp().Set(Gf.Vec3d(-2.0, 1.0, 0.0), 2.0)
    held.CreateRadiusAttr().Set(0.75, 2.0)
    twin = UsdGeom.Sphere.Define(stage, "/World/twin")  # the same values, authored as defaults
    twin.AddTranslateOp().Set(Gf.Vec3d(2.0, 1.0, 0.0))
    twin.CreateRadiusAttr(0.75)
    add_camera(stage)
    add_sun(stage)
    stage.GetRootLayer().Save()
    run = pipeline(src, tmp_path / "out", spp=1, depth=1)
    assert run.enc.frames == [1.0, 2.0, 3.0]
    assert_exact_pipeline(run)
    k_held, k_twin = run.enc.objects.index("/World/held"), run.enc.objects.index("/World/twin")
    cols = run.grid.cols
    for f in range(3):  # the sample is held at every frame: the same blocks, mirrored like the twin
        assert np.array_equal(run.enc.blocks[f][k_held], run.enc.blocks[0][k_held])
        mirrored = {(b // cols) * cols + (cols - 1 - b % cols) for b in run.enc.blocks[f][k_twin].tolist()}
        assert mirrored == set(run.enc.blocks[f][k_held].tolist())
    assert not StageScene.open(src).frame(1.0).dynamic[StageScene.open(src).objects.index("/World/held")]


# ============================================================ 6. Cryptomatte
def test_cryptomatte_ten_thousand_instances(tmp_path):
    src = tmp_path / "src.usda"
    stage = new_stage(src)
    pi = UsdGeom.PointInstancer.Define(stage, "/World/PI")
    proto = UsdGeom.Cube.Define(stage, "/World/PI/Protos/Box")
    proto.CreateSizeAttr(0.05)
    pi.CreatePrototypesRel().SetTargets([proto.GetPath()])
    i, j = np.divmod(np.arange(10_000), 100)  # a 100 x 100 wall of boxes facing the camera
    pos = np.stack([-5.0 + 0.1 * j + 0.05, -0.8 + 0.056 * i, np.zeros(10_000)], axis=1).astype(np.float32)
    pi.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(pos))
    pi.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(10_000, np.int32)))
    add_camera(stage, rot_x=0.0)
    add_sun(stage)
    stage.GetRootLayer().Save()
    d = tmp_path / "out"
    _, enc = encode(src, d / "enc.usda", method="exact", resolution=(320, 180))
    names = list(enc.objects)
    assert len(set(names)) == 10_000 and names[0].startswith("/World/PI/instance_")
    # a box filter keeps every sample's ID inside its pixel (the default Gaussian spills IDs up to
    # 1.5 px across block edges: see test_gaussian_cryptomatte_spill_is_not_a_miss)
    report = render_sequence(RenderJobConfig(scene=d / "enc.usda", output=str(d / "r.####.exr"), spp=1, max_depth=1,
                                             filter="box", aovs=("mask", "id", "crypto")))
    # the manifest names every instance; a collision (none among these names) would be a warning
    pairs = cryptomatte.collisions(names)
    layer = cryptomatte_layers.read_cryptomatte(report.frames[0].path)
    assert len(layer.manifest) == 10_000 and len(set(layer.manifest.values())) == 10_000 - len(pairs)
    assert not pairs and not [w for w in report.warnings if "collide" in w]
    rank0 = layer.ids[..., 0][layer.coverage[..., 0] > 0].view(np.uint32)
    by_id = {int(v, 16): n for n, v in layer.manifest.items()}
    shown = {by_id[int(v)] for v in np.unique(rank0)}
    assert len(shown) > 5_000  # most instances are hit
    rep = decode_sequence(DecodeConfig(encoded=d / "enc.usda", renders=str(d / "r.####.exr"),
                                       output=str(d / "c.####.json"), cryptomatte=True, cutoff=0.15))
    assert rep.exit_code == 0, [f.line for f in rep.frames]
    (out,) = rep.frames
    assert out.summary["missed_pixels"] == 0 and out.summary["foreign_object_pixels"] == 0
    doc = strict_json(out.output)
    assert doc["source"]["kind"] == "cryptomatte" and len(doc["objects"]) == 10_000
    assert {o["path"] for o in doc["objects"] if o["visible_pixels"]} == shown
    # neighbours within the 0.15 cutoff: the adjacent boxes only, as brute force finds them
    k = names.index("/World/PI/instance_5050/Box")
    brute = np.flatnonzero(np.linalg.norm(pos.astype(np.float64) - pos[k], axis=1) <= 0.15)
    assert {n["path"] for n in doc["objects"][k]["neighbours"]} == {f"/World/PI/instance_{b}/Box" for b in brute} - {names[k]}
    assert max(len(o["neighbours"]) for o in doc["objects"]) == 10


def test_gaussian_cryptomatte_spill_is_not_a_miss(tmp_path):
    src = table_stage(tmp_path / "src.usda")
    run = pipeline(src, tmp_path / "out", method="exact", spp=4, depth=1, decode_kw={"cryptomatte": True})
    (out,) = run.decode_report.frames
    assert out.summary["missed_pixels"] == 0, out.line
    doc = json.loads(Path(out.output).read_text())
    assert any("pixel-filter spill" in n for n in doc["verification"]["notes"])


def test_dense_neighbours_keep_the_nearest_and_count_the_rest():
    """2,000 objects all within the cutoff of each other (4 M pairs) list their 32 nearest, as brute force
    finds them, and say the lists are cut; 10,000 and a small cutoff list them all."""
    from semantics_cli.pipeline.semantics import geometry as sem

    pos = np.random.default_rng(1).uniform(0.0, 10.0, (10_000, 3))
    lists, cut = sem.neighbour_search(pos[:2000], np.ones(2000, bool), 100.0)
    assert cut.all()
    for k in (0, 1234, 1999):  # a few objects against brute force
        d = np.linalg.norm(pos[:2000] - pos[k], axis=1)
        want = [j for j in np.lexsort((np.arange(d.size), d)) if j != k][: sem.MAX_NEIGHBOURS]
        assert lists[k][0].tolist() == want and np.allclose(lists[k][1], d[want], rtol=0, atol=1e-12)
    lists, _ = sem.neighbour_search(pos, np.ones(10_000, bool), 0.5, limit=None)
    k = 4321
    brute = np.flatnonzero(np.linalg.norm(pos - pos[k], axis=1) <= 0.5)
    assert set(lists[k][0].tolist()) == set(brute.tolist()) - {k}
    # limited, every object's list is brute force's nearest (finer grids first, wider ones for the rest)
    capped, cut = sem.neighbour_search(pos, np.ones(10_000, bool), 0.5)
    for q in (0, 17, 4321, 9_999):
        d = np.linalg.norm(pos - pos[q], axis=1)
        near = [j for j in np.lexsort((np.arange(d.size), d)) if j != q and d[j] <= 0.5]
        assert capped[q][0].tolist() == near[: sem.MAX_NEIGHBOURS] and cut[q] == (len(near) > sem.MAX_NEIGHBOURS)
    # far-apart clusters (a grid of 2^20 cells along x would not fit one key): the same lists
    far = pos.copy()
    far[5000:, 0] += 1e9
    flists, _ = sem.neighbour_search(far, np.ones(10_000, bool), 0.5, limit=None)
    assert set(flists[k][0].tolist()) == set(brute.tolist()) - {k}


def test_cut_neighbour_lists_are_said_in_the_frame_json(tmp_path, monkeypatch):
    from semantics_cli.pipeline.semantics import model as sem_model

    src = table_stage(tmp_path / "src.usda")
    pipeline(src, tmp_path / "out", spp=1, depth=1, decode=False)
    monkeypatch.setattr(sem_model, "MAX_NEIGHBOURS", 1)  # the 3 objects are within 100 units of each other
    rep = decode_sequence(DecodeConfig(encoded=tmp_path / "out" / "enc.usda", renders=str(tmp_path / "out" / "r.####.exr"),
                                       output=str(tmp_path / "out" / "s.####.json")))
    (out,) = rep.frames
    assert rep.exit_code == 0, out.line
    doc = json.loads(Path(out.output).read_text())
    assert doc["neighbour_limit"] == 1
    placed = [o for o in doc["objects"] if o["neighbours"] is not None]
    assert placed and all(len(o["neighbours"]) <= 1 for o in placed)
    assert any(o["neighbours_cut"] for o in placed)


COLLIDING = ("/World/obj_10751", "/World/obj_96345")


def test_cryptomatte_collisions_are_reported_by_name(tmp_path):
    assert cryptomatte.collisions(list(COLLIDING)) == [COLLIDING]
    src = tmp_path / "src.usda"
    stage = new_stage(src)
    add_floor(stage, "/World/floor")
    for name, x in zip(COLLIDING, (-1.2, 1.2), strict=True):
        cube = UsdGeom.Cube.Define(stage, name)
        cube.AddTranslateOp().Set(Gf.Vec3d(x, 1.0, 0.0))
    add_camera(stage)
    add_sun(stage)
    stage.GetRootLayer().Save()
    d = tmp_path / "out"
    run = pipeline(src, d, spp=1, depth=1)
    # the render names both objects: a warning line and a header attribute
    warn = [w for w in run.render_report.warnings if "collide" in w]
    assert len(warn) == 1 and all(p in warn[0] for p in COLLIDING) and "\n" not in warn[0]
    head = run.parts[1.0][aovs.PART_CRYPTO].attributes
    assert json.loads(head[aovs.H_CRYPTO_COLLISIONS]) == [list(COLLIDING)]
    # the mask decode tells them apart
    assert_exact_pipeline(run)
    objs = {o["path"]: o for o in run.docs[1.0]["objects"]}
    assert objs[COLLIDING[0]]["visible_pixels"] > 0 and objs[COLLIDING[1]]["visible_pixels"] > 0
    # decoding the Cryptomatte layer cannot: it says so by name, and fails instead of merging silently
    for encoded, kw in ((d / "enc.usda", {}), (None, {"bits": 8})):
        rep = decode_sequence(DecodeConfig(encoded=encoded, renders=str(d / "r.####.exr"),
                                           output=str(d / "c.####.json"), cryptomatte=True, frames="1", **kw))
        (out,) = rep.frames
        doc = strict_json(out.output)
        notes = [n for n in doc["verification"]["notes"] if "collide" in n]
        assert len(notes) == 1 and all(p in notes[0] for p in COLLIDING), doc["verification"]["notes"]
        if encoded is not None:
            assert out.status == "failed" and out.summary["missed_pixels"] > 0
