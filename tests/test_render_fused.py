"""The fused bounce (``render/fused.py``, ``fused_kernels.trace_paths``) against the wavefront, pixel for pixel.

Every scene is rendered three times on the same seed: the numpy reference
(``kernels.ACTIVE`` off), the compiled wavefront stages (``fused.ENABLED``
off) and the fused bounce. The fused bounce draws the same random numbers for
the same path, pair and bounce and runs the compiled stages' float32
arithmetic in their order, so it agrees with the compiled wavefront bit for bit
(measured on every scene below: not one pixel differs) and traces the same
rays, except where the frame traces caustic light paths (their compiled loop,
``light_path_kernels``, agrees with the numpy one to float32 rounding); against numpy it agrees as the compiled wavefront does
(``tests/test_render_kernels.py``: the sin/cos warps differ by a few ulps, so
a few per cent of the pixels differ by ~1e-6 and a path on the edge of a
roulette or Fresnel decision may go elsewhere; allowed: 1 % of the pixels
beyond 1e-4 of the image's peak). Skipped only when numba cannot be imported.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from semantics_cli.errors import RenderError
from semantics_cli.model.scene import Light, Material
from semantics_cli.render import RenderConfig, fused, kernels, make_accelerator, render_frame
from semantics_cli.render import testscenes as ts
from semantics_cli.render.tiles import Tile
from semantics_cli.render.wavefront import FrameContext

pytestmark = pytest.mark.skipif(not kernels.COMPILED, reason="numba is not installed (pip install 'scenesem[jit]')")

LAMBERT = Material(diffuse_color=(0.6, 0.5, 0.4), use_specular_workflow=True, specular_color=(0.0, 0.0, 0.0))
GLOSSY = Material(diffuse_color=(0.8, 0.7, 0.3), metallic=1.0, roughness=0.3)
PLASTIC = Material(diffuse_color=(0.2, 0.4, 0.7), roughness=0.2)
EMITTER = Material(diffuse_color=(0.0, 0.0, 0.0), emissive_color=(3.0, 2.0, 1.0), use_specular_workflow=True)
SUN = ts.rotate_x(0.4)
LIGHTS = {
    "distant": (Light("/sun", "distant", SUN, (3.0, 2.9, 2.7), angle=0.53),
                Light("/sun2", "distant", ts.rotate_z(1.0) @ SUN, (0.5, 0.5, 0.6), angle=0.0)),
    "area": (Light("/bulb", "sphere", ts.translate(-1.0, 0.8, 2.0), (30.0, 28.0, 25.0), radius=0.2),
             Light("/rect", "rect", ts.translate(0.5, -0.5, 2.5), (6.0, 6.0, 6.0), width=1.0, height=0.6),
             Light("/disk", "disk", ts.translate(-0.5, 0.5, 2.2), (6.0, 5.0, 4.0), radius=0.4)),
    "dome": (Light("/dome", "dome", np.eye(4), (0.4, 0.5, 0.6)),),
}


def _frame(kind: str, lights: str):
    """A ground, two spheres and a box of material ``kind`` (diffuse, glossy or glass) under ``lights``."""
    meshes = [ts.quad(6.0, 6.0), ts.uv_sphere(0.5, 10, 20).transformed(ts.translate(-0.6, 0.0, 0.5)),
              ts.uv_sphere(0.4, 10, 20).transformed(ts.translate(0.7, 0.2, 0.4)),
              ts.box((0.5, 0.5, 0.5)).transformed(ts.translate(0.0, 0.9, 0.25)),
              ts.quad(0.4, 0.4).transformed(ts.translate(1.2, -1.0, 0.6))]
    main = {"diffuse": LAMBERT, "glossy": GLOSSY, "glass": ts.GLASS_CLEAR}[kind]
    materials = (LAMBERT, main, PLASTIC, main, EMITTER)
    return ts.frame_from_meshes(meshes, materials=materials, material_index=[0, 1, 2, 3, 4],
                                lights=LIGHTS[lights])


def _camera(width=40, height=30, **kw):
    return ts.look_at_camera((0.3, -3.5, 2.0), (0.0, 0.0, 0.4), width=width, height=height, **kw)


def _three(monkeypatch, frame, camera, cfg):
    """(numpy reference, compiled wavefront, fused) renders of one frame."""
    out = []
    for active, on in ((False, False), (True, False), (True, True)):
        monkeypatch.setattr(kernels, "ACTIVE", active)
        monkeypatch.setattr(fused, "ENABLED", on)
        out.append(render_frame(frame, camera, cfg))
    ran = [r.stats.stage_seconds.get("fused_paths", 0.0) > 0 for r in out]
    assert ran == [False, False, True]  # the fused bounce ran in the third render only
    return out


def _agree_with_wavefront(ref, wave, got, caustics: bool) -> None:
    """The fused render ``got`` against the compiled wavefront's ``wave`` and the numpy reference's ``ref``: bit
    for bit and the same rays without caustic light paths; with them, the deposits agree to float32 rounding
    (a light path may go elsewhere) and the ray counts within 0.1 %."""
    if caustics:
        _agree_with_reference(wave, got)
        for name in ("closest_rays", "shadow_rays"):
            assert abs(getattr(got.stats, name) - getattr(wave.stats, name)) <= 1e-3 * getattr(wave.stats, name)
    else:
        np.testing.assert_array_equal(got.beauty, wave.beauty)
        assert (got.stats.closest_rays, got.stats.shadow_rays) == (wave.stats.closest_rays, wave.stats.shadow_rays)
    _agree_with_reference(ref, got)


def _agree_with_reference(ref, got):
    a, b = ref.beauty[..., :3].astype(np.float64), got.beauty[..., :3].astype(np.float64)
    np.testing.assert_array_equal(got.beauty[..., 3], ref.beauty[..., 3])  # alpha: the same primary hits
    d = np.abs(a - b).max(axis=-1)
    assert (d > 1e-4 * max(a.max(), 1.0)).mean() <= 0.01
    assert abs(a.mean() - b.mean()) <= 1e-4 * a.mean()
    assert a.mean() > 0.01  # something is lit


@pytest.mark.parametrize("kind,lights", [("diffuse", "distant"), ("glossy", "area"), ("glass", "dome"),
                                         ("glass", "area"), ("glossy", "dome")])
def test_fused_bounce_matches_the_wavefront_pixel_for_pixel(monkeypatch, kind, lights):
    frame = _frame(kind, lights)
    cfg = RenderConfig(spp=8, max_depth=6, rr_depth=2, filter="gaussian", aovs=frozenset({"beauty", "albedo"}))
    ref, wave, got = _three(monkeypatch, frame, _camera(), cfg)
    caustics = FrameContext(frame, _camera(), cfg, make_accelerator(frame)).caustics is not None
    assert caustics == (kind == "glass" and lights == "area")
    np.testing.assert_array_equal(got.albedo, wave.albedo)
    _agree_with_wavefront(ref, wave, got, caustics)


@pytest.mark.parametrize("pixel_filter", ["gaussian", "box", "gaussian-splat"])
def test_compiled_light_paths_make_the_reference_deposits(pixel_filter):
    """``fused.trace_light_paths`` against ``CausticPaths.trace``: the same rays and the same deposits, pixel by
    pixel, to float32 rounding. The light's cone direction goes through a float32 sine and cosine (numpy's SIMD
    ones against the C library's) and on through the glass, which magnifies an ulp: measured on the bundled-like
    table at 96x54, 16 spp, the same rays and deposits, values median 3e-7 and worst 1.6e-4 relative apart; at
    64x36, 8 spp one light path of 20,602 went elsewhere (a Fresnel or edge decision) and a few deposits moved
    by up to 0.9 %. Allowed: 0.1 % of the rays, 2 % of the pixels beyond 1e-3 of the peak, 1e-3 of the total."""
    frame = ts.table_frame(0.3)
    ctx = FrameContext(frame, ts.table_camera(64, 36), RenderConfig(spp=8, max_depth=8, filter=pixel_filter),
                       make_accelerator(frame))
    tile = Tile("beauty", 0, 64 * 36)
    ref_pix, ref_rgb, ref_closest, ref_shadow = ctx.caustics.trace(ctx, tile)
    pix, rgb, closest, shadow = fused.trace_light_paths(ctx, fused.frame_tables(ctx), tile)
    assert abs(closest - ref_closest) <= 1e-3 * ref_closest and abs(shadow - ref_shadow) <= 1e-3 * ref_shadow
    assert ref_pix.size > 20  # the table's bulb makes caustics
    n = 64 * 36
    a = np.stack([np.bincount(ref_pix, ref_rgb[:, c], n) for c in range(3)])
    b = np.stack([np.bincount(pix, rgb[:, c], n) for c in range(3)])
    assert np.array_equal(a.max(axis=0) > 0, b.max(axis=0) > 0)  # the same pixels lit
    assert (np.abs(a - b).max(axis=0) > 1e-3 * a.max()).mean() <= 0.02
    assert abs(b.sum() - a.sum()) <= 1e-3 * a.sum()


def test_fused_bounce_with_a_splatting_filter_an_orthographic_camera_and_cryptomatte(monkeypatch):
    frame = _frame("glossy", "area")
    cam = _camera(32, 24, orthographic_height=4.0)
    cfg = RenderConfig(spp=4, max_depth=5, filter="gaussian-splat", aovs=frozenset({"beauty", "crypto"}))
    ref, wave, got = _three(monkeypatch, frame, cam, cfg)
    np.testing.assert_array_equal(got.beauty, wave.beauty)
    for name in ("crypto_ids", "crypto_coverage"):
        np.testing.assert_array_equal(getattr(got, name, None), getattr(wave, name, None))
    _agree_with_reference(ref, got)


def test_a_moving_part_is_traced_as_one_part_of_the_whole_frame(monkeypatch):
    frame = ts.table_frame(0.3)  # the rings are dynamic: a static and a moving part
    cfg = RenderConfig(spp=4, max_depth=8, filter="gaussian")
    ctx = FrameContext(frame, ts.table_camera(48, 27), cfg, make_accelerator(frame))
    assert ctx.accel._dynamic_src is not None and ctx.caustics is not None
    assert len(fused.frame_tables(ctx).parts) == 1  # built once for the beauty's many rays
    ref, wave, got = _three(monkeypatch, frame, ts.table_camera(48, 27), cfg)
    _agree_with_reference(wave, got)  # the light paths: float32 rounding
    _agree_with_reference(ref, got)


def test_frames_the_fused_bounce_does_not_handle_fall_back(monkeypatch):
    frame = _frame("diffuse", "distant")
    cfg = RenderConfig(spp=2, max_depth=3)

    def reason(f=frame, accel=None, c=cfg):
        return fused.fallback_reason(FrameContext(f, _camera(), c, accel or make_accelerator(f)))

    assert reason() is None
    coat = dataclasses.replace(frame, materials=(LAMBERT, dataclasses.replace(GLOSSY, clearcoat=1.0),
                                                 *frame.materials[2:]))
    assert reason(coat) == "clearcoat lobes"
    assert reason(accel=make_accelerator(frame, "numpy")) == "not the own Embree binding's accelerator"
    assert reason(c=dataclasses.replace(cfg, aovs=frozenset({"object_id"}))) == "no beauty AOV"
    monkeypatch.setattr(fused, "ENABLED", False)
    assert reason() == "SCENESEM_FUSED=off"
    monkeypatch.setattr(kernels, "ACTIVE", False)
    assert reason() == "the numpy kernels are selected"
    monkeypatch.setenv(fused.ENV, "sometimes")
    with pytest.raises(RenderError, match="SCENESEM_FUSED"):
        fused._enabled()
