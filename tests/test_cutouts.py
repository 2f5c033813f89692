"""Cut-outs (opacityThreshold) and coverage (alpha-blended opacity) for every ray: the pixel-centre AOVs, the
albedo, shadow rays, Cryptomatte, alpha, the continuation bound, and encode / render / decode on a cut-out scene.

Expected visibility comes from the texture's alpha in closed form (``tests/texture_helpers.expected_lookup``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

from semantics_cli.render import RenderConfig, make_accelerator, render_frame
from semantics_cli.render.cutout import MAX_LAYERS
from semantics_cli.usd.shading import read_lights
from semantics_cli.usd.stage import StageScene
from tests.texture_helpers import (
    HEIGHT,
    WIDTH,
    add_quad,
    bind,
    expected_lookup,
    ortho_stage,
    textured_material,
    write_texture,
)

UNIT_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]
#: 4 x 4 cells of alpha 0 or 255 (no period: a shifted copy overlaps holes and leaf alike) on white texels
CHECKER = np.full((4, 4, 4), 255, np.uint8)
CHECKER[..., 3] = np.array([[1, 0, 0, 1], [0, 1, 1, 1], [1, 1, 0, 0], [0, 0, 1, 0]]) * 255


def _colour_material(stage, path, rgb, **inputs):
    mat = UsdShade.Material.Define(stage, path)
    s = UsdShade.Shader.Define(stage, f"{path}/Surface")
    s.CreateIdAttr("UsdPreviewSurface")
    s.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*rgb))
    s.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
    for k, v in inputs.items():
        s.CreateInput(k, Sdf.ValueTypeNames.Float).Set(v)
    mat.CreateSurfaceOutput().ConnectToSource(s.ConnectableAPI(), "surface")
    return mat


def _cutout_scene(tmp_path, threshold=0.5, light=False, coat=False):
    """A checker cut-out quad at z = 0.5 over a red background quad at z = 0 (object ids 0 = front, 1 = back; the
    back one with a clearcoat lobe with ``coat``)."""
    write_texture(tmp_path / "checker.png", CHECKER)
    stage, path = ortho_stage(tmp_path)
    front = add_quad(stage, "/Front", 0, 0, 1, 1, UNIT_ST, z=0.5)
    mat = textured_material(stage, "/Leaf", "checker.png", space="raw", output="a", target="opacity",
                            wrap=("clamp", "clamp"))
    surf = UsdShade.Shader(stage.GetPrimAtPath("/Leaf/Surface"))
    surf.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(threshold)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.2, 0.9, 0.3))
    bind(front, mat)
    back = add_quad(stage, "/Back", -1, -1, 2, 2, z=0.0)
    bind(back, _colour_material(stage, "/Red", (0.9, 0.1, 0.1), **({"clearcoat": 1.0} if coat else {})))
    if light:
        sun = UsdLux.DistantLight.Define(stage, "/Sun")
        sun.CreateIntensityAttr(3.0)
        sun.CreateAngleAttr(0.0)
        # lights shine along their -Z: rotated about +Y the sun travels along (-0.25, 0, -0.5) (normalised)
        sun.AddRotateYOp().Set(float(np.degrees(np.arctan2(0.25, 0.5))))
    stage.Save()
    return path


def _centres():
    ys, xs = np.mgrid[0:HEIGHT, 0:WIDTH]
    return (xs + 0.5) / WIDTH, 1.0 - (ys + 0.5) / HEIGHT


def _alpha_at(x, y):
    return expected_lookup(CHECKER, x, y, ("clamp", "clamp"), decode=False)[..., 3]


def _one_side(x, y, margin=0.6):
    """Pixels whose whole square (and ``margin`` px around) lies on one side of the alpha = 0.5 contour."""
    sides = []
    for dx in (-margin, 0.0, margin):  # a 3 x 3 grid over the pixel and a bit beyond
        for dy in (-margin, 0.0, margin):
            sides.append(_alpha_at(np.clip(x + dx / WIDTH, 0, 1), np.clip(y + dy / HEIGHT, 0, 1)) >= 0.5)
    sides = np.array(sides)
    return sides.all(axis=0) | (~sides).all(axis=0)


def test_cutouts_hide_the_surface_in_every_pixel_centre_aov_and_the_albedo(tmp_path):
    path = _cutout_scene(tmp_path)
    st = StageScene.open(path)
    frame = st.frame(st.start_time)
    cam = st.camera("/Cam", st.start_time, WIDTH, HEIGHT)
    result = render_frame(frame, cam, RenderConfig(aovs=frozenset({"object_id", "depth", "normal", "beauty",
                                                                    "albedo", "crypto"}),
                                                   spp=16, max_depth=1, filter="box", workers=1))
    x, y = _centres()
    present = _alpha_at(x, y) >= 0.5
    ids = result.object_id
    front, back = st.objects.index("/Front"), st.objects.index("/Back")
    np.testing.assert_array_equal(ids, np.where(present, front, back))
    np.testing.assert_allclose(result.depth, np.where(present, 4.5, 5.0), rtol=1e-5)
    np.testing.assert_allclose(result.normal, np.broadcast_to([0.0, 0.0, 1.0], result.normal.shape), atol=1e-6)
    # the albedo of pixels away from the checker edges: green where the leaf is, red through the holes
    clear = _one_side(x, y)  # every sample of the pixel on one side of the cut
    want = np.where(present[..., None], [0.2, 0.9, 0.3], [0.9, 0.1, 0.1])
    np.testing.assert_allclose(result.albedo[clear], want[clear], atol=1e-5)
    # Cryptomatte's top rank is the pixel's object as well
    top = result.crypto_ids[..., 0]
    assert np.mean(top[clear] == ids[clear]) == 1.0
    assert np.count_nonzero(present) > 0 and np.count_nonzero(~present) > 0


def test_shadow_rays_pass_the_holes(tmp_path):
    path = _cutout_scene(tmp_path, light=True)
    st = StageScene.open(path)
    frame = st.frame(st.start_time)
    frame.lights = read_lights(st.stage, st.start_time)[0]
    cam = st.camera("/Cam", st.start_time, WIDTH, HEIGHT)
    result = render_frame(frame, cam, RenderConfig(aovs=frozenset({"beauty", "object_id"}), spp=4, max_depth=1,
                                                   filter="box", workers=1))
    x, y = _centres()
    back = result.object_id == st.objects.index("/Back")
    # a background point (x, y, 0) sees the sun through the leaf at (x + 0.25, y, 0.5)
    lit = _alpha_at(np.clip(x + 0.25, 0, 1), y) < 0.5
    clear = back & _one_side(x + 0.25, y, 1.0) & _one_side(x, y) & (x + 0.25 < 1.0)
    red = result.beauty[..., 0]
    assert clear.sum() > 100
    assert red[clear & lit].min() > 0.3
    assert red[clear & ~lit].max() < 1e-6


def test_coverage_opacity_is_a_chance_for_camera_rays_and_a_half_rule_for_the_mask(tmp_path):
    stage, path = ortho_stage(tmp_path)
    front = add_quad(stage, "/Veil", 0, 0, 1, 1, z=0.5)
    pv = UsdGeom.PrimvarsAPI(front).CreatePrimvar("displayOpacity", Sdf.ValueTypeNames.FloatArray, "constant")
    pv.Set([0.3])
    front.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set([Gf.Vec3f(0.2, 0.2, 0.8)])
    stage.Save()
    st = StageScene.open(path)
    frame = st.frame(st.start_time)
    cam = st.camera("/Cam", st.start_time, WIDTH, HEIGHT)
    result = render_frame(frame, cam, RenderConfig(aovs=frozenset({"beauty", "object_id", "crypto"}), spp=64,
                                                   max_depth=1, workers=1))
    alpha = result.beauty[..., 3]
    assert abs(float(alpha.mean()) - 0.3) < 0.01  # 147,456 camera rays, each through with chance 0.7
    assert alpha.std() > 0.01  # per pixel it varies: a chance, not a constant
    coverage = result.crypto_coverage[..., 0]
    assert abs(float(coverage.mean()) - 0.3) < 0.01
    assert (result.object_id == -1).all()  # opacity 0.3 < 0.5: not there for the deterministic pixel centres


def test_continuation_is_bounded_and_counted(tmp_path):
    stage, path = ortho_stage(tmp_path)
    gone = _colour_material(stage, "/Gone", (1, 1, 1), opacity=0.0, opacityThreshold=0.5)
    for i in range(MAX_LAYERS + 3):  # more absent layers than a ray may cross
        bind(add_quad(stage, f"/L{i}", 0, 0, 1, 1, z=1.0 + 0.01 * i), gone)
    stage.Save()
    st = StageScene.open(path)
    frame = st.frame(st.start_time)
    accel = make_accelerator(frame, "numpy")
    cam = st.camera("/Cam", st.start_time, 4, 4)
    o, d, tmax = cam.pixel_centre_rays()
    hits = accel.intersect(o.T.astype(np.float32), d.T.astype(np.float32), tmax)
    assert accel.counters.exhausted == 16  # every ray passed MAX_LAYERS absent layers: its last hit is kept
    assert accel.counters.rays == 16 * (MAX_LAYERS - 1)
    assert hits.hit.all()
    # the kept hit is the MAX_LAYERS-th layer from the camera (at z = 5, looking down): /L<n - MAX_LAYERS>
    kept = st.objects.index(f"/L{MAX_LAYERS + 3 - MAX_LAYERS}")
    assert (np.asarray(hits.object) == kept).all()
    # a render counts them and says so once
    result = render_frame(frame, cam, RenderConfig(aovs=frozenset({"object_id"}), spp=1, workers=1, backend="numpy"))
    assert result.stats.cutout_exhausted == 16 and result.stats.cutout_rays == 16 * (MAX_LAYERS - 1)
    assert any(f"more than {MAX_LAYERS} cut-out" in w for w in result.warnings)


def test_frames_without_cutouts_trace_straight_through(tmp_path):
    stage, path = ortho_stage(tmp_path)
    bind(add_quad(stage, "/Q", 0, 0, 1, 1), _colour_material(stage, "/Red", (0.9, 0.1, 0.1)))
    stage.Save()
    st = StageScene.open(path)
    accel = make_accelerator(st.frame(st.start_time))
    assert accel.presence is None  # every query goes straight to the Embree accelerator


@pytest.mark.parametrize("method", ["visible", "exact"])
def test_encode_render_decode_verify_a_cutout_scene(tmp_path, method):
    from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    src = _cutout_scene(tmp_path)
    enc = tmp_path / "enc.usda"
    encode_scene(EncodeConfig(scene=src, output=enc, bits=8, method=method, resolution=(WIDTH, HEIGHT),
                              camera="/Cam"))
    render_sequence(RenderJobConfig(scene=enc, output=str(tmp_path / "r.####.exr"), aovs=("mask", "id"), spp=1,
                                    resolution=(WIDTH, HEIGHT)))
    report = decode_sequence(DecodeConfig(encoded=enc, renders=str(tmp_path / "r.####.exr"),
                                          output=str(tmp_path / "s.####.json")))
    (frame,) = report.frames
    doc = json.loads(open(frame.output).read())
    ver = doc["verification"]
    assert ver["status"] == "verified", ver["failures"]
    assert ver["recast"]["mismatches"] == 0


def test_the_render_says_which_frames_ran_the_wavefront_stages_and_why(tmp_path):
    """A cut-out frame runs the fused bounce (``render/fused_cutouts.py``); one with a clearcoat lobe is traced by
    the compiled wavefront stages (the fused bounce has none): the frame's stats, the render's note and the run
    manifest's frame record say so."""
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.pipeline.render import RenderJobConfig, beauty_path_note, render_sequence
    from semantics_cli.render import fused, kernels, render_frame, testscenes
    from semantics_cli.render.config import RenderConfig

    cfg = RenderConfig(spp=1, max_depth=2, aovs=frozenset({"beauty"}), workers=1)
    plain = render_frame(testscenes.table_frame(0.0), testscenes.table_camera(16, 9), cfg)
    expected = "fused" if kernels.ACTIVE and fused.ENABLED else "wavefront: "
    assert plain.stats.beauty_path.startswith(expected)
    ids = render_frame(testscenes.table_frame(0.0), testscenes.table_camera(16, 9),
                       RenderConfig(spp=1, aovs=frozenset({"object_id"}), workers=1))
    assert ids.stats.beauty_path == ""  # no beauty traced
    for coat in (False, True):  # the cut-out frame, then the same with a clearcoat lobe
        folder = tmp_path / f"coat{int(coat)}"
        folder.mkdir()
        src = _cutout_scene(folder, coat=coat)
        enc = folder / "enc.usda"
        encode_scene(EncodeConfig(scene=src, output=enc, bits=8, method="exact", resolution=(WIDTH, HEIGHT),
                                  camera="/Cam"))
        report = render_sequence(RenderJobConfig(scene=enc, output=str(folder / "r.####.exr"),
                                                 aovs=("beauty", "mask"), spp=2, max_depth=2,
                                                 resolution=(WIDTH, HEIGHT), workers=1))
        (frame,) = report.frames
        if not (kernels.ACTIVE and fused.ENABLED):
            continue
        if not coat:
            assert frame.beauty_path == "fused"
            assert not any(n.startswith("beauty: ") for n in report.notes)
        else:
            assert frame.beauty_path == "wavefront: clearcoat lobes"
            assert any(n.startswith("beauty: 1 of 1 frame(s) traced by the compiled wavefront stages") and
                       "clearcoat lobes" in n for n in report.notes)
    assert beauty_path_note(["fused", "fused", ""]) is None
    assert beauty_path_note(["fused", "wavefront: x", "wavefront: y"]).startswith("beauty: 2 of 3 frame(s)")
