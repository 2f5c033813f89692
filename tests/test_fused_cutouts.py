"""Cut-outs and coverage in the fused bounce (``render/fused_cutouts.py``) against the wavefront, pixel for pixel.

Real USD stages (``tests/texture_helpers``: quads under an orthographic camera) with real 8-bit PNG opacity
textures written through OpenImageIO: three layers of checker cut-outs (``opacityThreshold``, the texture's
alpha) over a lit background quad, the same layers as alpha-blended coverage (a connected opacity without a
threshold), a ``displayOpacity`` veil (a primvar), and more absent layers than a ray may cross. A sun at an
angle casts the leaves' shadows through the holes (the shadow rays' two scenes), an area light adds
MIS-weighted crossings, and the paths bounce (diffuse inter-reflection between the layers). Each frame is
rendered by the compiled wavefront stages (``fused.ENABLED`` off: ``CutoutAccelerator``) and by the fused
bounce (which must say ``beauty_path == "fused"``).

Measured: the fused bounce agrees with the wavefront bit for bit on every frame below (beauty, alpha,
Cryptomatte coverage, the closest, shadow and continued ray counts: not one pixel differs).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

from semantics_cli.render import RenderConfig, cutout, fused, fused_cutouts, kernels, render_frame
from semantics_cli.usd.shading import read_lights
from semantics_cli.usd.stage import StageScene
from tests.texture_helpers import add_quad, bind, ortho_stage, textured_material, write_texture

pytestmark = pytest.mark.skipif(not kernels.COMPILED, reason="numba is not installed (pip install 'scenesem[jit]')")

UNIT_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]
SIZE = 40


def _checker(seed: int) -> np.ndarray:
    """8 x 8 RGBA texels, white, their alpha cells 0 or 255 (and a few in between: soft edges)."""
    rng = np.random.default_rng(seed)
    out = np.full((8, 8, 4), 255, np.uint8)
    out[..., 3] = rng.choice([0, 0, 90, 200, 255, 255], size=(8, 8))
    return out


def _plain(stage, path, rgb):
    mat = UsdShade.Material.Define(stage, path)
    s = UsdShade.Shader.Define(stage, f"{path}/Surface")
    s.CreateIdAttr("UsdPreviewSurface")
    s.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*rgb))
    s.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    mat.CreateSurfaceOutput().ConnectToSource(s.ConnectableAPI(), "surface")
    return mat


def _lights(stage):
    sun = UsdLux.DistantLight.Define(stage, "/Sun")
    sun.CreateIntensityAttr(3.0)
    sun.CreateAngleAttr(0.0)
    sun.AddRotateYOp().Set(float(np.degrees(np.arctan2(0.25, 0.5))))  # along (-0.25, 0, -0.5): slanted shadows
    rect = UsdLux.RectLight.Define(stage, "/Panel")
    rect.CreateIntensityAttr(4.0)
    rect.CreateWidthAttr(0.4)
    rect.CreateHeightAttr(0.4)
    rect.AddTranslateOp().Set(Gf.Vec3d(0.3, 0.6, 2.0))  # facing down (-Z), between the camera and the layers


def _layers_stage(tmp_path: Path, mode: str) -> Path:
    """Three textured layers at z = 0.5, 0.65, 0.8 (each its own checker, ``mode`` ``cutout`` or ``blend``) over a
    red background quad; the sun and the panel light."""
    stage, path = ortho_stage(tmp_path)
    for k in range(3):  # three layers of leaves
        write_texture(tmp_path / f"leaf{k}.png", _checker(k))
        quad = add_quad(stage, f"/Leaf{k}", 0.05 * k, 0.0, 1.0, 1.0 - 0.05 * k, UNIT_ST, z=0.5 + 0.15 * k)
        extra = {"opacityThreshold": 0.5} if mode == "cutout" else {}
        mat = textured_material(stage, f"/LeafMat{k}", f"leaf{k}.png", space="raw", output="a", target="opacity",
                                wrap=("repeat", "clamp"), **extra)
        surf = UsdShade.Shader(stage.GetPrimAtPath(f"/LeafMat{k}/Surface"))
        surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.2, 0.9 - 0.2 * k, 0.3))
        bind(quad, mat)
    bind(add_quad(stage, "/Back", -1, -1, 2, 2, z=0.0), _plain(stage, "/Red", (0.9, 0.1, 0.1)))
    _lights(stage)
    stage.Save()
    return path


def _veil_stage(tmp_path: Path) -> Path:
    """A ``displayOpacity`` veil (per vertex: coverage from a primvar) over the lit background."""
    stage, path = ortho_stage(tmp_path)
    veil = add_quad(stage, "/Veil", 0, 0, 1, 1, z=0.5)
    pv = UsdGeom.PrimvarsAPI(veil).CreatePrimvar("displayOpacity", Sdf.ValueTypeNames.FloatArray, "vertex")
    pv.Set([0.1, 0.4, 0.9, 0.6])
    veil.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set([Gf.Vec3f(0.2, 0.2, 0.8)])
    bind(add_quad(stage, "/Back", -1, -1, 2, 2, z=0.0), _plain(stage, "/Red", (0.9, 0.1, 0.1)))
    _lights(stage)
    stage.Save()
    return path


def _stacked_stage(tmp_path: Path) -> Path:
    """More absent layers (constant opacity 0 under a threshold) than a ray may cross, over the background."""
    stage, path = ortho_stage(tmp_path)
    gone = UsdShade.Material.Define(stage, "/Gone")
    s = UsdShade.Shader.Define(stage, "/Gone/Surface")
    s.CreateIdAttr("UsdPreviewSurface")
    s.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(0.0)
    s.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
    gone.CreateSurfaceOutput().ConnectToSource(s.ConnectableAPI(), "surface")
    for i in range(cutout.MAX_LAYERS + 3):
        bind(add_quad(stage, f"/L{i}", 0.0, 0.0, 0.6, 1.0, z=1.0 + 0.01 * i), gone)
    bind(add_quad(stage, "/Back", -1, -1, 2, 2, z=0.0), _plain(stage, "/Red", (0.9, 0.1, 0.1)))
    _lights(stage)
    stage.Save()
    return path


def _both(monkeypatch, path: Path, cfg: RenderConfig):
    """(wavefront, fused) renders of the stage's /Cam."""
    st = StageScene.open(path)
    frame = st.frame(st.start_time)
    frame.lights = read_lights(st.stage, st.start_time)[0]
    cam = st.camera("/Cam", st.start_time, SIZE, SIZE)
    out = []
    for on in (False, True):
        monkeypatch.setattr(fused, "ENABLED", on)
        out.append(render_frame(frame, cam, cfg))
    return out


def _agree(wave, got) -> None:
    assert wave.stats.beauty_path.startswith("wavefront: ") and got.stats.beauty_path == "fused"
    np.testing.assert_array_equal(got.beauty, wave.beauty)
    for name in ("closest_rays", "shadow_rays", "cutout_rays", "cutout_exhausted"):
        assert getattr(got.stats, name) == getattr(wave.stats, name), name


CFG = RenderConfig(spp=8, max_depth=4, rr_depth=2, filter="box", workers=1,
                   aovs=frozenset({"beauty", "crypto", "object_id"}))


@pytest.mark.parametrize("mode", ["cutout", "blend"])
def test_fused_bounce_matches_the_wavefront_through_layers_of_cutouts(monkeypatch, tmp_path, mode):
    wave, got = _both(monkeypatch, _layers_stage(tmp_path, mode), CFG)
    _agree(wave, got)
    np.testing.assert_array_equal(got.crypto_coverage, wave.crypto_coverage)
    assert got.stats.cutout_rays > SIZE * SIZE  # rays went through the layers (camera, bounce and shadow rays)
    alpha = got.beauty[..., 3]
    assert 0.0 <= alpha.min() and alpha.max() == 1.0
    red = got.beauty[..., 0]
    assert red.max() > 0.3 and np.count_nonzero(red < 0.05) > 0  # lit holes, and shadowed or covered pixels


def test_fused_bounce_matches_the_wavefront_through_a_primvar_veil(monkeypatch, tmp_path):
    path = _veil_stage(tmp_path)
    wave, got = _both(monkeypatch, path, CFG)
    _agree(wave, got)
    np.testing.assert_array_equal(got.crypto_coverage, wave.crypto_coverage)
    veil = StageScene.open(path).objects.index("/Veil")
    share = np.where(got.crypto_ids == veil, got.crypto_coverage, 0.0).sum(axis=-1)
    assert 0.05 < float(share.mean()) < 0.95 and share.std() > 0.05  # partial coverage, varying with opacity


def test_fused_bounce_keeps_the_last_layer_a_ray_may_cross(monkeypatch, tmp_path):
    wave, got = _both(monkeypatch, _stacked_stage(tmp_path), RenderConfig(spp=2, max_depth=2, filter="box",
                                                                         workers=1, aovs=frozenset({"beauty"})))
    _agree(wave, got)
    assert got.stats.cutout_exhausted > 0
    assert any(f"more than {cutout.MAX_LAYERS} cut-out" in w for w in got.warnings)


def test_coverage_among_instanced_copies(monkeypatch, tmp_path):
    """A coverage ground (a constant opacity connected: a 0.6 chance) under a PointInstancer's copies, native
    instances and nested copies, under area lights: the copies are always there (in the opaque scene of the shadow
    rays, as instance arrays), the ground is passed by chance (the cut-out scene)."""
    from semantics_cli.model.textures import Connection, ConstantNode
    from semantics_cli.render import make_accelerator
    from tests.test_render_fused_instances import AREA, _instanced_stage
    from tests.test_render_fused_instances import _camera as instances_camera

    frame = _instanced_stage(tmp_path, glass=False)
    materials = list(frame.materials)
    row = next(i for i, m in enumerate(materials) if m.path.endswith("/Ground"))
    materials[row] = dataclasses.replace(materials[row], connections=(Connection("opacity", ConstantNode((0.6,) * 4)),))
    frame = dataclasses.replace(frame, materials=tuple(materials), lights=AREA)
    cfg = RenderConfig(spp=4, max_depth=4, rr_depth=2, aovs=frozenset({"beauty", "crypto"}))
    out = []
    for on in (False, True):
        monkeypatch.setattr(fused, "ENABLED", on)
        out.append(render_frame(frame, instances_camera(), cfg, accel=make_accelerator(None, "embree")))
    wave, got = out
    _agree(wave, got)
    np.testing.assert_array_equal(got.crypto_coverage, wave.crypto_coverage)
    assert got.stats.cutout_rays > 0 and np.unique(got.crypto_ids[..., 0]).size > 10


@pytest.mark.parametrize("mode", ["cutout", "blend"])
def test_cutout_frames_trace_their_first_hits_and_opaque_shadows_in_packets(monkeypatch, tmp_path, mode):
    """With packets on, a frame with cut-outs traces 16 lanes per Embree call (the first closest hits and the opaque
    scene's shadow tests; the rounds past absent surfaces ray by ray) and renders what it renders ray by ray."""
    monkeypatch.setattr(fused, "ENABLED", True)
    widths = []
    trace = fused.trace_pass

    def spy(ctx, ff, samples, wave, tile_start):
        widths.append(int(ff.packets[2]))
        return trace(ctx, ff, samples, wave, tile_start)

    monkeypatch.setattr(fused, "trace_pass", spy)
    st = StageScene.open(_layers_stage(tmp_path, mode))
    frame = st.frame(st.start_time)
    frame.lights = read_lights(st.stage, st.start_time)[0]
    cam = st.camera("/Cam", st.start_time, SIZE, SIZE)
    off, on = (render_frame(frame, cam, dataclasses.replace(CFG, packets=p)) for p in ("off", "on"))
    assert set(widths) == {1, 16}  # the two renders' frames: ray by ray, then packets
    assert off.stats.beauty_path == on.stats.beauty_path == "fused"
    a, b = off.beauty.astype(np.float64), on.beauty.astype(np.float64)
    differ = np.abs(a - b).max(axis=-1) > 1e-5 * max(a.max(), 1.0)
    assert differ.mean() <= 0.005  # (a packet lane's barycentrics may round otherwise in the last bit)
    assert abs(a[..., :3].mean() - b[..., :3].mean()) <= 1e-3 * a[..., :3].mean() and a[..., 0].max() > 0.3
    for name in ("closest_rays", "shadow_rays", "cutout_rays"):
        assert abs(getattr(on.stats, name) - getattr(off.stats, name)) <= 1e-3 * getattr(off.stats, name), name
    assert on.stats.cutout_rays > SIZE * SIZE


@pytest.mark.parametrize("opacity", [0.3, 0.7])
def test_caustic_light_paths_go_past_absent_surfaces_as_the_wrapper_lets_them(monkeypatch, opacity):
    """A glass frame under small area lights (caustic light paths) with a cut-out sphere (threshold 0.5) absent
    (opacity 0.3) or there (0.7): the compiled light paths make ``CausticPaths.trace``'s deposits through the
    cut-out wrapper, with the same rays continued, and the whole render runs fused. (Coverage surfaces turn the
    light paths off: ``CausticPaths.build``.)"""
    from semantics_cli.model.textures import Connection, ConstantNode
    from semantics_cli.render import make_accelerator
    from semantics_cli.render.tiles import Tile
    from semantics_cli.render.wavefront import FrameContext
    from tests.test_render_fused import _agree_with_reference, _camera, _frame

    frame = _frame("glass", "area")
    materials = list(frame.materials)
    materials[2] = dataclasses.replace(materials[2], connections=(Connection("opacity", ConstantNode((opacity,) * 4)),),
                                       opacity_threshold=0.5)
    frame = dataclasses.replace(frame, materials=tuple(materials))
    assert frame.materials[2].presence == "cutout"
    cfg = RenderConfig(spp=8, max_depth=6, rr_depth=2, filter="gaussian", aovs=frozenset({"beauty"}))
    ctx = FrameContext(frame, _camera(), cfg, make_accelerator(frame))
    assert ctx.caustics is not None and fused.fallback_reason(ctx) is None
    tile = Tile("beauty", 0, 40 * 30)
    counters = ctx.accel.counters
    runs = []
    for trace in (lambda: ctx.caustics.trace(ctx, tile), lambda: fused.trace_light_paths(ctx, fused.frame_tables(ctx),
                                                                                          tile)):
        before = counters.rays
        runs.append((*trace(), counters.rays - before))
    (ref_pix, ref_rgb, ref_closest, ref_shadow, ref_cont), (pix, rgb, closest, shadow, cont) = runs
    # (a light path whose direction went through a float32 sine otherwise may go elsewhere: a few rays)
    assert abs(closest - ref_closest) <= 1e-3 * ref_closest + 4 and abs(shadow - ref_shadow) <= 1e-3 * ref_shadow + 4
    assert abs(cont - ref_cont) <= 1e-3 * ref_cont + 4
    assert (ref_cont > 0) == (opacity < 0.5)  # light paths passed the absent sphere, or met it there
    a = np.stack([np.bincount(ref_pix, ref_rgb[:, c], 40 * 30) for c in range(3)])
    b = np.stack([np.bincount(pix, rgb[:, c], 40 * 30) for c in range(3)])
    assert ref_pix.size > 20 and np.array_equal(a.max(axis=0) > 0, b.max(axis=0) > 0)
    assert (np.abs(a - b).max(axis=0) > 1e-3 * a.max()).mean() <= 0.02 and abs(b.sum() - a.sum()) <= 1e-3 * a.sum()
    out = []
    for on in (False, True):
        monkeypatch.setattr(fused, "ENABLED", on)
        out.append(render_frame(frame, _camera(), cfg))
    wave, got = out
    assert wave.stats.beauty_path.startswith("wavefront: ") and got.stats.beauty_path == "fused"
    _agree_with_reference(wave, got)  # the light paths: float32 rounding (``tests/test_render_fused.py``)
    for name in ("closest_rays", "shadow_rays", "cutout_rays"):
        assert abs(getattr(got.stats, name) - getattr(wave.stats, name)) <= 1e-3 * getattr(wave.stats, name) + 4, name
    assert (got.stats.cutout_rays > 0) == (opacity < 0.5)


def test_the_kernels_share_the_wrappers_constants():
    assert fused_cutouts.MAX_LAYERS == cutout.MAX_LAYERS
    assert fused_cutouts._GOLDEN == cutout._GOLDEN


CORPUS = Path(__file__).resolve().parents[2] / "shared" / "corpus" / "usd"


@pytest.mark.skipif(not CORPUS.is_dir(), reason="no ../shared/corpus")
@pytest.mark.parametrize("name", ["usdwg_texture_tests/TextureFileFormatTests/png_rgb_8-bit.usda",
                                  "usdwg_usdz/RoughnessTest/RoughnessTest.usdz"])
def test_corpus_cutout_scenes_run_fused_and_match(monkeypatch, name):
    path = CORPUS / name
    if not path.exists():
        pytest.skip(f"{name} is not in the corpus")
    from semantics_cli.frameblock.autocam import as_camera, frame_bounds, union_bounds

    st = StageScene.open(path)
    t = st.start_time
    if st.cameras():
        cam = st.camera(st.cameras()[0], t, 64, 36)
    else:  # ``--camera auto``
        cam = as_camera(frame_bounds(union_bounds(st, [t]), st.up_axis, 64, 36), 64, 36)
    frame = st.frame(t, camera=cam)
    frame.lights = read_lights(st.stage, t)[0]
    cfg = RenderConfig(spp=2, max_depth=3, filter="box", workers=1, aovs=frozenset({"beauty"}))
    out = []
    for on in (False, True):
        monkeypatch.setattr(fused, "ENABLED", on)
        out.append(render_frame(frame, cam, cfg))
    wave, got = out
    _agree(wave, got)
