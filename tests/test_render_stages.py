"""Each path-tracing stage alone, on a tiny batch (numpy reference accelerator), and the per-stage timing."""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.model.scene import Light, Material
from semantics_cli.render import RenderConfig, RenderPool, make_accelerator, render_frame, scatter
from semantics_cli.render import testscenes as ts
from semantics_cli.render.bsdf import KIND_GLASS, KIND_GLOSSY, KIND_LAMBERT
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.render.film import PixelFilter
from semantics_cli.render.integrator import INTERSECT_STAGES, OVERHEAD_STAGES
from semantics_cli.render.path import (
    STAGE_NAMES,
    add_light_emission,
    add_surface_emission,
    compact_to_hits,
    generate_camera_paths,
    handle_escaped,
    intersect,
    russian_roulette,
    spawn_next_bounce,
    surface_interactions,
)
from semantics_cli.render.sampling import PAIR_FILTER, PAIR_ROULETTE, PathSampler, pair_index
from semantics_cli.render.surface import Interaction
from semantics_cli.render.tiles import SamplePass, Tile
from semantics_cli.render.wavefront import FrameContext, PathState, Scattered

LAMBERT = Material(diffuse_color=(0.5, 0.5, 0.5), use_specular_workflow=True, specular_color=(0.0, 0.0, 0.0))
MIRROR = Material(diffuse_color=(0.9, 0.9, 0.9), metallic=1.0, roughness=0.0)
EMITTER = Material(diffuse_color=(0.0, 0.0, 0.0), emissive_color=(2.0, 1.0, 0.5), use_specular_workflow=True)
DOME = Light("/dome", "dome", np.eye(4), (0.2, 0.3, 0.4))
#: Looking straight down at the unit ts.quad from z = 5: the middle of the 4x4 image hits it, the border misses.
CAMERA = ts.look_at_camera((0, 0, 5), (0, 0, 0), up=(0, 1, 0), width=4, height=4, orthographic_height=2.0)
TILE = Tile("beauty", 0, 16)


def _context(material=LAMBERT, lights=(DOME,), meshes=None, materials=None, material_index=None, **cfg):
    meshes = meshes if meshes is not None else [ts.quad(1.0, 1.0)]
    frame = ts.frame_from_meshes(
        meshes,
        materials=materials if materials is not None else (material,),
        material_index=material_index if material_index is not None else [0] * len(meshes),
        lights=lights,
    )
    return FrameContext(frame, CAMERA, RenderConfig(**cfg), make_accelerator(frame, "numpy"))


def _first_vertices(ctx, samples=4):
    """Camera paths through their first intersection: (samples, wave, hits, paths, si, mat)."""
    samples_, wave = generate_camera_paths(ctx, TILE, SamplePass(0, samples))
    hits = intersect(ctx, wave)
    paths, hits_c, dirs, _ = compact_to_hits(ctx, wave, hits)
    si, mat = surface_interactions(ctx, hits_c, dirs)
    return samples_, wave, hits, paths, si, mat, dirs


def test_camera_paths_are_fresh_one_per_sample():
    ctx = _context()
    tile = Tile("beauty", 4, 6)
    samples, wave = generate_camera_paths(ctx, tile, SamplePass(first_sample=2, samples=3))
    np.testing.assert_array_equal(samples.pixel, np.repeat(np.arange(6), 3))
    sample = np.tile(np.arange(3), 6) + 2
    keys = PathSampler(0, 0).path_keys(samples.pixel + 4, sample)
    np.testing.assert_array_equal(wave.paths.keys, keys)
    np.testing.assert_array_equal(wave.paths.slot, np.arange(18))
    offsets, weights = PixelFilter("box").sample(*ctx.sampler.get2d(PAIR_FILTER, keys))
    rays = generate_camera_rays(CAMERA, samples.pixel + 4, offsets)
    np.testing.assert_array_equal(wave.directions, rays.directions)
    np.testing.assert_array_equal(wave.origins, rays.origins)
    np.testing.assert_array_equal(samples.weight, weights)
    assert (wave.paths.beta == 1).all() and not wave.paths.radiance.any() and not samples.radiance.any()
    assert not wave.paths.prev_pdf.any() and wave.live is None


def test_intersect_is_the_accelerators_closest_hit():
    ctx = _context()
    _, wave = generate_camera_paths(ctx, TILE, SamplePass(0, 2))
    hits = intersect(ctx, wave)
    ref = ctx.accel.intersect(wave.origins, wave.directions, wave.tmax)
    np.testing.assert_array_equal(hits.object, ref.object)
    np.testing.assert_array_equal(hits.t, ref.t)
    assert 0 < hits.hit.sum() < len(hits)  # the ts.quad is in the middle of the image


def test_escaped_camera_rays_get_the_dome_radiance_exactly_and_end():
    ctx = _context()
    samples, wave = generate_camera_paths(ctx, TILE, SamplePass(0, 4))
    hits = intersect(ctx, wave)
    handle_escaped(ctx, wave, hits, samples.radiance)
    miss = ~hits.hit
    assert miss.any()
    expected = np.array([0.2, 0.3, 0.4], dtype=np.float32)[:, None]
    np.testing.assert_array_equal(samples.radiance[:, miss], np.broadcast_to(expected, (3, miss.sum())))
    assert not samples.radiance[:, hits.hit].any()  # paths that hit are not ended
    assert not wave.paths.radiance[:, hits.hit].any()


def test_escaped_rays_after_a_bsdf_sample_are_mis_weighted():
    ctx = _context()
    samples, wave = generate_camera_paths(ctx, TILE, SamplePass(0, 4))
    n = len(wave.paths)
    wave.paths.prev_pdf = np.full(n, 0.5, dtype=np.float32)
    wave.paths.prev_ns = np.tile(np.array([[0.0], [0.0], [-1.0]], dtype=np.float32), (1, n))  # facing the rays
    hits = intersect(ctx, wave)
    handle_escaped(ctx, wave, hits, samples.radiance)
    dome_pdf = 1.0 / np.pi  # cosine-weighted about -z, rays along -z
    w = 0.5**2 / (0.5**2 + dome_pdf**2)
    miss = ~hits.hit
    expected = np.broadcast_to(np.array([[0.2], [0.3], [0.4]]) * w, (3, miss.sum()))
    np.testing.assert_allclose(samples.radiance[:, miss], expected, rtol=1e-5)


def test_escaped_paths_without_a_dome_end_dark():
    sun = Light("/sun", "distant", np.eye(4), (1.0, 1.0, 1.0))
    ctx = _context(lights=(sun,))
    samples, wave = generate_camera_paths(ctx, TILE, SamplePass(0, 2))
    samples.radiance[:] = 7.0  # sentinel: ended paths overwrite their slot
    hits = intersect(ctx, wave)
    handle_escaped(ctx, wave, hits, samples.radiance)
    assert not samples.radiance[:, ~hits.hit].any()
    assert (samples.radiance[:, hits.hit] == 7.0).all()


def _rect_light_context():
    # a 0.5 x 0.5 rect light at z = 1 emitting upwards (+z, towards the camera), radiance 3
    rect = Light("/rect", "rect", ts.translate(0, 0, 1) @ ts.rotate_x(np.pi), (3.0, 3.0, 3.0), width=0.5, height=0.5)
    return _context(lights=(rect,))


def test_crossed_lights_add_le_to_camera_rays_with_weight_one():
    ctx = _rect_light_context()
    _, wave = generate_camera_paths(ctx, TILE, SamplePass(0, 4))
    hits = intersect(ctx, wave)
    add_light_emission(ctx, wave, hits)
    x, y = wave.origins[0], wave.origins[1]
    crossed = (np.abs(x) < 0.25) & (np.abs(y) < 0.25)
    assert 0 < crossed.sum() < crossed.size
    np.testing.assert_array_equal(wave.paths.radiance[:, crossed], np.full((3, crossed.sum()), 3.0, np.float32))
    assert not wave.paths.radiance[:, ~crossed].any()


def test_crossed_lights_after_a_bsdf_sample_are_mis_weighted():
    ctx = _rect_light_context()
    _, wave = generate_camera_paths(ctx, TILE, SamplePass(0, 4))
    wave.paths.prev_pdf = np.full(len(wave.paths), 0.7, dtype=np.float32)
    wave.paths.beta *= np.float32(0.5)
    hits = intersect(ctx, wave)
    add_light_emission(ctx, wave, hits)
    crossed = (np.abs(wave.origins[0]) < 0.25) & (np.abs(wave.origins[1]) < 0.25)
    t = wave.origins[2][crossed].astype(np.float64) - 1.0  # rays along -z down to the light's plane
    light_pdf = t * t / 0.25  # area sampling in solid angle: d^2 / (area cos), cos = 1
    w = 0.7**2 / (0.7**2 + light_pdf**2)
    np.testing.assert_allclose(wave.paths.radiance[0, crossed], 0.5 * 3.0 * w, rtol=1e-5)


def test_surface_emission_adds_beta_times_emissive_colour():
    ctx = _context(material=EMITTER)
    _, _, _, paths, si, mat, _ = _first_vertices(ctx)
    paths.beta[:] = np.float32(0.25)
    add_surface_emission(ctx, paths, mat)
    np.testing.assert_array_equal(paths.radiance, np.broadcast_to(np.float32(0.25) * np.array(
        [[2.0], [1.0], [0.5]], dtype=np.float32), paths.radiance.shape))  # fmt: skip


def test_compaction_keeps_the_hits_grouped_by_material_kind():
    meshes = [ts.quad(1.0, 1.0).transformed(ts.translate(-0.25, 0, 0)), ts.quad(1.0, 1.0).transformed(ts.translate(0.5, 0, 0.1))]
    ctx = _context(meshes=meshes, materials=(LAMBERT, ts.GLASS_CLEAR), material_index=[0, 1])
    assert ctx.multi_kind
    _, wave = generate_camera_paths(ctx, TILE, SamplePass(0, 4))
    hits = intersect(ctx, wave)
    paths, hits_c, dirs, bounds = compact_to_hits(ctx, wave, hits)
    np.testing.assert_array_equal(np.sort(paths.slot), np.flatnonzero(hits.hit))
    kinds = ctx.object_kind[hits_c.object]
    assert (np.diff(kinds) >= 0).all() and set(kinds) == {KIND_LAMBERT, KIND_GLASS}
    np.testing.assert_array_equal(bounds, np.cumsum(np.bincount(kinds, minlength=3)))
    np.testing.assert_array_equal(dirs, wave.directions[:, paths.slot])


def test_diffuse_scattering_leaves_above_the_surface_with_beta_times_albedo():
    ctx = _context()
    _, _, _, paths, si, mat, dirs = _first_vertices(ctx, samples=8)
    v = scatter.prepare_opaque(ctx, 1, KIND_LAMBERT, paths, si, dirs, mat)
    out = scatter.scatter_diffuse(ctx, 1, paths, v)
    assert out.alive.all()
    np.testing.assert_array_equal(out.paths.beta, np.full_like(out.paths.beta, 0.5))
    cos = np.sum(out.directions * si.ns, axis=0)
    assert (np.sum(out.directions * si.ng, axis=0) > 0).all()
    np.testing.assert_allclose(out.paths.prev_pdf, cos / np.pi, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(out.paths.prev_ns, si.ns)
    assert (out.side == 1).all()


def test_glossy_scattering_of_a_smooth_metal_is_a_mirror():
    ctx = _context(material=MIRROR)
    _, _, _, paths, si, mat, dirs = _first_vertices(ctx, samples=8)
    assert ctx.materials.kind[mat[0]] == KIND_GLOSSY
    v = scatter.prepare_opaque(ctx, 1, KIND_GLOSSY, paths, si, dirs, mat)
    out = scatter.scatter_glossy(ctx, 1, paths, v)
    mirror = dirs - 2.0 * np.sum(dirs * si.ns, axis=0) * si.ns
    assert (np.sum(out.directions * mirror, axis=0) > 0.999).all()
    assert ((out.paths.beta > 0.85) & (out.paths.beta <= 1.0)).all()  # F(0.9 metal) / pdf, up to the lobe's tail
    assert (out.paths.prev_pdf > 0).all()


def test_dielectric_refracts_through_with_one_over_eta_squared():
    ctx = _context(material=ts.GLASS_CLEAR)
    _, _, _, paths, si, mat, dirs = _first_vertices(ctx, samples=16)
    out = scatter.scatter_dielectric(ctx, 1, paths, si, dirs, mat)
    refracted = out.side < 0
    assert refracted.any() and out.alive.all()
    assert (np.sum(out.directions[:, refracted] * si.ng[:, refracted], axis=0) < -0.999).all()  # straight through
    inv_eta = np.float32(1.0) / np.float32(1.5)
    np.testing.assert_array_equal(out.paths.beta[:, refracted], np.full((3, refracted.sum()), inv_eta * inv_eta))
    np.testing.assert_array_equal(out.paths.beta[:, ~refracted], 1.0)
    np.testing.assert_allclose(out.paths.eta_scale[refracted], 2.25, rtol=1e-6)
    assert not out.paths.prev_pdf.any()  # a delta bounce: emission it finds gets MIS weight 1


def test_nee_from_a_delta_light_adds_rho_over_pi_times_irradiance():
    sun = Light("/sun", "distant", np.eye(4), (2.0, 2.0, 2.0), angle=0.0)  # a delta light of irradiance 2 along -z
    ctx = _context(lights=(sun,))
    _, _, _, paths, si, mat, dirs = _first_vertices(ctx)
    v = scatter.prepare_opaque(ctx, 0, KIND_LAMBERT, paths, si, dirs, mat)
    shadow = scatter.sample_light(ctx, 0, paths, v)
    assert shadow.rows.size == len(paths)
    np.testing.assert_allclose(shadow.contribution, 0.5 / np.pi * 2.0, rtol=1e-6)
    assert (shadow.directions[2] > 0.9999).all() and np.isinf(shadow.tmax).all()
    assert (np.sum((shadow.origins - si.p) * si.ng, axis=0) > 0).all()  # shadow rays start above the surface
    assert not paths.radiance.any()  # nothing is added before the shadow rays are traced
    assert scatter.trace_shadow_rays(ctx, paths, shadow) == len(paths)
    np.testing.assert_allclose(paths.radiance, 0.5 / np.pi * 2.0, rtol=1e-6)


def test_shadow_rays_add_only_unoccluded_contributions():
    ctx = _context()
    paths = PathState(np.arange(2), np.arange(2, dtype=np.uint64), np.ones((3, 2), np.float32),
                      np.zeros((3, 2), np.float32), np.zeros(2, np.float32), None, None)  # fmt: skip
    up = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]], dtype=np.float32)
    origins = np.array([[0.0, 0.0], [0.0, 0.0], [-1.0, 1.0]], dtype=np.float32)  # below / above the ts.quad
    shadow = scatter.ShadowRays(np.array([0, 1]), origins, up, np.full(2, np.inf), np.ones((3, 2), np.float32))
    assert scatter.trace_shadow_rays(ctx, paths, shadow) == 2
    np.testing.assert_array_equal(paths.radiance, [[0.0, 1.0]] * 3)


def test_roulette_divides_survivors_throughput_by_their_survival_probability():
    ctx = _context()
    n = 64
    keys = PathSampler.path_keys(np.arange(n), np.zeros(n, dtype=np.int64))
    beta = np.tile(np.linspace(0.02, 1.5, n, dtype=np.float32), (3, 1))
    beta[1] *= np.float32(0.5)
    paths = PathState(np.arange(n), keys, beta.copy(), np.zeros((3, n), np.float32), np.zeros(n, np.float32), None, None)
    scattered = Scattered(paths, np.zeros((3, n), np.float32), np.ones(n, dtype=bool), np.ones(n, np.float32))
    russian_roulette(ctx, 3, scattered)
    survive = np.minimum(beta.max(axis=0), np.float32(1.0))
    ru, _ = ctx.sampler.get2d(pair_index(3, PAIR_ROULETTE), keys)
    np.testing.assert_array_equal(scattered.alive, ru < survive)
    alive = scattered.alive
    assert 0 < alive.sum() < n  # both outcomes happen
    np.testing.assert_array_equal(paths.beta[:, alive], beta[:, alive] / survive[alive])
    np.testing.assert_array_equal(paths.beta[:, ~alive], beta[:, ~alive])
    assert (paths.beta[:, beta[0] >= 1.0] == beta[:, beta[0] >= 1.0]).all()  # certain survivors keep their beta


def test_spawn_offsets_origins_to_the_side_the_ray_leaves_and_ends_the_dead():
    n = 4
    ng = np.tile(np.array([[0.0], [0.0], [1.0]], dtype=np.float32), (1, n))
    p = np.array([[0, 1, 2, 3], [0, 0, 0, 0], [5, 5, 5, 5]], dtype=np.float32)
    offset = np.full(n, 1e-3, dtype=np.float32)
    si = Interaction(p, ng, ng, np.ones(n, bool), offset, np.zeros(n, np.int32))
    paths = PathState(np.array([3, 0, 2, 1]), np.arange(n, dtype=np.uint64), np.ones((3, n), np.float32),
                      np.tile(np.arange(n, dtype=np.float32) + 1, (3, 1)), np.zeros(n, np.float32), None, None)  # fmt: skip
    dirs = np.tile(np.array([[0.0], [0.6], [0.8]], dtype=np.float32), (1, n))
    side = np.array([1.0, -1.0, -1.0, 1.0], dtype=np.float32)
    alive = np.array([True, False, True, True])
    sample_radiance = np.zeros((3, n), dtype=np.float32)
    wave = spawn_next_bounce(Scattered(paths, dirs, alive, side), si, sample_radiance)
    np.testing.assert_array_equal(wave.live, [0, 2, 3])
    lift = np.sum((wave.origins - p[:, wave.live]) * ng[:, wave.live], axis=0)
    np.testing.assert_array_equal(np.sign(lift), side[wave.live])
    np.testing.assert_allclose(np.abs(lift), 1e-3, rtol=1e-3)
    np.testing.assert_array_equal(wave.directions, dirs[:, wave.live])
    assert np.isinf(wave.tmax)
    ended = np.zeros((3, n), dtype=np.float32)
    ended[:, 0] = 2.0  # the dead path (column 1) gathered 2 and holds slot 0
    np.testing.assert_array_equal(sample_radiance, ended)
    none = spawn_next_bounce(Scattered(paths, dirs, np.zeros(n, bool), side), si, sample_radiance)
    assert none is None


@pytest.mark.parametrize("workers,parallel", [(1, "process"), (2, "thread")])
def test_stage_seconds_cover_every_stage_and_add_up(workers, parallel):
    meshes = [ts.quad(6.0, 6.0), ts.uv_sphere(0.5, 8, 16).transformed(ts.translate(-0.6, 0, 0.5)),
              ts.uv_sphere(0.4, 8, 16).transformed(ts.translate(0.6, 0, 0.4))]  # fmt: skip
    lights = (Light("/sun", "distant", ts.rotate_x(0.3), (2.0, 2.0, 2.0)), DOME)
    frame = ts.frame_from_meshes(meshes, materials=(LAMBERT, MIRROR, ts.GLASS_CLEAR), material_index=[0, 1, 2], lights=lights)
    cam = ts.look_at_camera((0, -4, 2), (0, 0, 0.4), width=12, height=8)
    cfg = RenderConfig(spp=2, max_depth=4, rr_depth=1, workers=workers, parallel=parallel, backend="numpy")
    with RenderPool(workers, parallel, "numpy") as pool:
        stats = render_frame(frame, cam, cfg, pool=pool).stats
    assert tuple(stats.stage_seconds) == STAGE_NAMES
    assert all(s >= 0.0 for s in stats.stage_seconds.values())
    ran = {name for name, s in stats.stage_seconds.items() if s > 0}
    # no area light (so no caustic light paths either), no emitter, no texture
    # (and the numpy backend: no fused bounce)
    assert set(STAGE_NAMES) - {"light_emission", "surface_emission", "light_paths", "texturing", "fused_paths"} <= ran
    total = sum(stats.stage_seconds.values())
    assert total == pytest.approx(stats.intersect_seconds + stats.shading_seconds + stats.overhead_seconds)
    assert stats.intersect_seconds == pytest.approx(sum(stats.stage_seconds[s] for s in INTERSECT_STAGES))
    assert stats.overhead_seconds == pytest.approx(sum(stats.stage_seconds[s] for s in OVERHEAD_STAGES))
    assert total <= stats.seconds * workers * 1.05
