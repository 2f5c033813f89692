"""The compiled kernels (``render/kernels.py``, numba) against the numpy reference, stage by stage and whole.

Every stage is run twice on the same inputs, once with ``kernels.ACTIVE`` off
(numpy, the reference) and once on (numba). Integer work and float32
arithmetic without ``sin``/``cos`` must agree bit for bit; the warps that call
``sin``/``cos`` (numpy's SIMD float32 versions vs the C library's) agree to
a few ulps: the tolerances below are the measured worst cases with a margin.
Skipped only when numba cannot be imported.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from semantics_cli.model.environment import EnvironmentImage
from semantics_cli.model.scene import Light
from semantics_cli.render import RenderConfig, RenderPool, kernels, make_accelerator, render_frame, scatter
from semantics_cli.render import testscenes as ts
from semantics_cli.render.bsdf import KIND_GLASS, KIND_GLOSSY, KIND_LAMBERT
from semantics_cli.render.path import (
    compact_and_interact,
    compact_to_hits,
    generate_camera_paths,
    intersect,
    scatter_by_kind,
    spawn_next_bounce,
    surface_interactions,
)
from semantics_cli.render.sampling import PathSampler, pair_index
from semantics_cli.render.surface import interact
from semantics_cli.render.tiles import SamplePass, StageClock, Tile, TileStats
from semantics_cli.render.wavefront import FrameContext

pytestmark = pytest.mark.skipif(not kernels.COMPILED, reason="numba is not installed (pip install 'scenesem[jit]')")

#: Unit directions through the sin/cos warps: measured worst difference 1.5e-6 (GGX visible-normal
#: sampling: about 12 ulps of 1), 1.2e-7 for the light warps; allowed 4e-6.
DIRECTION_ATOL = 4e-6
#: Their light contributions: measured worst relative difference 1.3e-5 (dome, sphere); allowed 5e-5.
CONTRIB_RTOL = 5e-5


@pytest.fixture
def use_kernels(monkeypatch):
    """``use_kernels(True/False)`` switches the stages' implementation for the rest of the test."""

    def switch(on: bool) -> None:
        monkeypatch.setattr(kernels, "ACTIVE", on)

    return switch


def _both(use_kernels, fn, first, *args):
    """``fn(first, *deep copies of args)`` with numpy, then with numba: (reference, compiled, the args after each)."""
    out = []
    for on in (False, True):
        use_kernels(on)
        a = copy.deepcopy(args)
        out.append((fn(first, *a), a))
    return out[0][0], out[1][0], out[0][1], out[1][1]


def _context(use_kernels, lights=None, on=True, width=48, height=27):
    frame = ts.table_frame(0.3)
    if lights is not None:
        frame = dataclasses.replace(frame, lights=tuple(lights))
    use_kernels(on)  # the light tables for the kernels are built with the context
    return FrameContext(frame, ts.table_camera(width, height), RenderConfig(max_depth=8), make_accelerator(frame))


def _first_hits(ctx, samples=8):
    tile = Tile("beauty", 0, ctx.camera.width * ctx.camera.height)
    _, wave = generate_camera_paths(ctx, tile, SamplePass(0, samples))
    hits = intersect(ctx, wave)
    return compact_to_hits(ctx, wave, hits)


def _kind_rows(ctx, mat, bounds, kind):
    starts = np.concatenate([[0], bounds[:-1]])
    return slice(int(starts[kind]), int(bounds[kind]))


def test_sampler_pairs_are_bit_identical(use_kernels):
    sampler = PathSampler(11, 42)
    rng = np.random.default_rng(0)
    keys = PathSampler.path_keys(rng.integers(0, 2**31, 50_000), rng.integers(0, 2**20, 50_000))
    for pair in (0, pair_index(0, 0), pair_index(0, 1), pair_index(0, 2), pair_index(5, 3)):  # Sobol and hashed
        ref, got, _, _ = _both(use_kernels, sampler.get2d, pair, keys)
        for r, g in zip(ref, got, strict=True):
            assert g.dtype == r.dtype == np.float32
            np.testing.assert_array_equal(g, r)
        assert 0.45 < ref[0].mean() < 0.55  # uniform in [0, 1)


@pytest.mark.parametrize("pixel_filter", ["gaussian", "box"])
def test_camera_paths_and_closest_hits_are_bit_identical(use_kernels, pixel_filter):
    frame = ts.table_frame(0.3)
    frame.dynamic = np.array(["ring" in p for p in frame.paths])  # two Embree scenes: their hits are merged
    assert frame.dynamic.any()
    ctx = FrameContext(frame, ts.table_camera(40, 30), RenderConfig(filter=pixel_filter), make_accelerator(frame))
    tile, sample_pass = Tile("beauty", 130, 700), SamplePass(first_sample=3, samples=5)
    (s_ref, w_ref), (s_got, w_got), _, _ = _both(use_kernels, generate_camera_paths, ctx, tile, sample_pass)
    np.testing.assert_array_equal(s_got.pixel, s_ref.pixel)
    np.testing.assert_array_equal(s_got.weight, s_ref.weight)
    for name in ("origins", "directions", "tmax"):
        r, g = getattr(w_ref, name), getattr(w_got, name)
        assert g.dtype == r.dtype, name
        np.testing.assert_array_equal(g, r, err_msg=name)
    np.testing.assert_array_equal(w_got.paths.keys, w_ref.paths.keys)
    ref, got, _, _ = _both(use_kernels, intersect, ctx, w_ref)
    assert 0.2 < ref.hit.mean() < 1.0  # hits and misses
    hit = ref.hit
    for f in dataclasses.fields(ref):  # u, v are only defined at hits
        r, g = getattr(ref, f.name), getattr(got, f.name)
        if r is None and g is None:  # inst: no instanced copies in this frame
            continue
        assert g.dtype == r.dtype, f.name
        np.testing.assert_array_equal(g[..., hit] if f.name in ("u", "v") else g, r[..., hit] if f.name in ("u", "v") else r)
    shadow = ctx.accel.occluded(w_ref.origins, w_ref.directions, np.full(w_ref.origins.shape[1], 3.0))
    use_kernels(False)
    np.testing.assert_array_equal(shadow, ctx.accel.occluded(w_ref.origins, w_ref.directions, np.full(w_ref.origins.shape[1], 3.0)))


def test_surface_interactions_are_bit_identical(use_kernels):
    ctx = _context(use_kernels)
    paths, hits, dirs, _ = _first_hits(ctx)
    (si_ref, mat_ref), (si, mat), _, _ = _both(use_kernels, surface_interactions, ctx, hits, dirs)

    np.testing.assert_array_equal(mat, mat_ref)
    for f in dataclasses.fields(si):  # every field, dtypes included
        r, g = getattr(si_ref, f.name), getattr(si, f.name)
        assert g.dtype == r.dtype, f.name
        np.testing.assert_array_equal(g, r, err_msg=f.name)
    # the reference is surface.interact itself
    direct = interact(ctx.table, hits.prim, hits.u, hits.v, hits.ng, hits.object, dirs)
    np.testing.assert_array_equal(direct.ns, si.ns)


def test_compaction_and_next_rays_are_bit_identical(use_kernels):
    """Bounce 1 of the table: paths ended and compacted lazily (``live``), three material kinds."""
    ctx = _context(use_kernels, width=64, height=36)
    use_kernels(False)
    tile = Tile("beauty", 0, 64 * 36)
    samples, wave = generate_camera_paths(ctx, tile, SamplePass(0, 8))
    paths, hits, dirs, bounds = compact_to_hits(ctx, wave, intersect(ctx, wave))
    si, mat = surface_interactions(ctx, hits, dirs)
    stats = TileStats()
    scattered = scatter_by_kind(ctx, 0, paths, si, dirs, mat, bounds, stats, StageClock(stats.stage_seconds))
    out = {}
    for on in (False, True):
        use_kernels(on)
        radiance = samples.radiance.copy()
        out[on] = (spawn_next_bounce(copy.deepcopy(scattered), si, radiance), radiance)
    (w_ref, r_ref), (w_got, r_got) = out[False], out[True]
    assert w_ref.live is not None and 0 < w_ref.live.size < len(paths)  # some paths ended
    np.testing.assert_array_equal(r_got, r_ref)  # the ended paths' radiance, in their slots
    for name in ("origins", "directions", "live"):
        np.testing.assert_array_equal(getattr(w_got, name), getattr(w_ref, name), err_msg=name)
    use_kernels(False)
    hits1 = intersect(ctx, w_ref)
    assert 0 < hits1.hit.mean() < 1
    ref = compact_to_hits(ctx, w_ref, hits1)
    si_ref, mat_ref = surface_interactions(ctx, ref[1], ref[2])
    use_kernels(True)
    got = compact_to_hits(ctx, w_ref, hits1)
    fused = compact_and_interact(ctx, w_ref, hits1)
    np.testing.assert_array_equal(got[3], ref[3])
    np.testing.assert_array_equal(fused[4], ref[3])
    assert (np.diff(np.concatenate([[0], ref[3]])) > 0).sum() >= 2  # at least two kinds among the hits
    np.testing.assert_array_equal(got[2], ref[2])
    np.testing.assert_array_equal(fused[3], ref[2])
    for f in dataclasses.fields(ref[0]):  # the path state
        r = getattr(ref[0], f.name)
        for other in (got[0], fused[0]):
            g = getattr(other, f.name)
            assert (g is None) == (r is None), f.name
            if r is not None:
                assert g.dtype == r.dtype
                np.testing.assert_array_equal(g, r, err_msg=f.name)
    for f in dataclasses.fields(ref[1]):  # the hits
        np.testing.assert_array_equal(getattr(got[1], f.name), getattr(ref[1], f.name), err_msg=f.name)
    np.testing.assert_array_equal(fused[2], mat_ref)
    for f in dataclasses.fields(si_ref):  # the interactions
        np.testing.assert_array_equal(getattr(fused[1], f.name), getattr(si_ref, f.name), err_msg=f.name)


def test_dielectric_scattering_is_bit_identical(use_kernels):
    ctx = _context(use_kernels)
    paths, hits, dirs, bounds = _first_hits(ctx, samples=16)
    si, mat = surface_interactions(ctx, hits, dirs)
    rows = _kind_rows(ctx, mat, bounds, KIND_GLASS)
    assert rows.stop - rows.start > 100
    sub_si = scatter.Interaction(*(getattr(si, f.name)[..., rows] for f in dataclasses.fields(si)))
    ref, got, _, _ = _both(
        use_kernels, lambda p, s_, d, m: scatter.scatter_dielectric(ctx, 0, p, s_, d, m),
        paths.slice(rows), sub_si, dirs[:, rows], mat[rows])
    for name in ("directions", "alive", "side"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    for name in ("beta", "prev_pdf", "prev_ns", "eta_scale"):
        np.testing.assert_array_equal(getattr(got.paths, name), getattr(ref.paths, name), err_msg=name)
    assert (ref.side < 0).any() and (ref.side > 0).any()  # both refraction and reflection happened


@pytest.mark.parametrize("kind", [KIND_GLOSSY, KIND_LAMBERT])
def test_opaque_bsdf_sampling_matches_to_float32_warps(use_kernels, kind):
    ctx = _context(use_kernels)
    paths, hits, dirs, bounds = _first_hits(ctx, samples=16)
    si, mat = surface_interactions(ctx, hits, dirs)
    rows = _kind_rows(ctx, mat, bounds, KIND_GLOSSY)  # the table's opaque materials are glossy
    sub_si = scatter.Interaction(*(getattr(si, f.name)[..., rows] for f in dataclasses.fields(si)))
    sub = paths.slice(rows)
    stage = scatter.scatter_glossy if kind == KIND_GLOSSY else scatter.scatter_diffuse

    def run(sub, sub_si, d, m):
        v = scatter.prepare_opaque(ctx, 0, kind, sub, sub_si, d, m)
        return stage(ctx, 0, sub, v)

    ref, got, _, _ = _both(use_kernels, run, sub, sub_si, dirs[:, rows], mat[rows])
    np.testing.assert_array_equal(got.alive, ref.alive)
    np.testing.assert_allclose(got.directions, ref.directions, rtol=0, atol=DIRECTION_ATOL)
    # measured: throughputs and pdfs came out bit-identical (the ulps of the directions do not reach them)
    np.testing.assert_allclose(got.paths.beta, ref.paths.beta, rtol=CONTRIB_RTOL)
    np.testing.assert_allclose(got.paths.prev_pdf, ref.paths.prev_pdf, rtol=CONTRIB_RTOL)
    np.testing.assert_array_equal(got.paths.prev_ns, ref.paths.prev_ns)
    assert ref.alive.mean() > 0.5 and (ref.paths.beta > 0).any()


SUN = np.eye(4)
SUN[:3, :3] = (ts.rotate_z(0.6) @ ts.rotate_x(0.7))[:3, :3]


def _sun_sky() -> np.ndarray:
    from semantics_cli.usd.example_dome import sun_sky

    return sun_sky(128, 64)


SKY = _sun_sky()  # the bundled dome example's sky, small: a sun of 1 degree radius
LIGHT_SETS = {
    "distant_cone": [Light("/sun", "distant", SUN, (3.0, 2.9, 2.7), angle=0.53)],
    "distant_delta": [Light("/sun", "distant", SUN, (3.0, 2.9, 2.7), angle=0.0)],
    "sphere": [Light("/bulb", "sphere", ts.translate(-2.0, 1.5, 3.0), (40.0, 38.0, 35.0), radius=0.25)],
    "point": [Light("/pt", "sphere", ts.translate(-2.0, 1.5, 3.0), (40.0, 38.0, 35.0), radius=0.25,
                    treat_as_point=True)],
    "rect": [Light("/rect", "rect", ts.translate(0.5, -0.5, 3.5), (9.0, 9.0, 9.0), width=1.5, height=0.7)],
    "disk": [Light("/disk", "disk", ts.translate(-0.5, 0.5, 3.2), (9.0, 8.0, 7.0), radius=0.6)],
    "dome": [Light("/dome", "dome", np.eye(4), (0.3, 0.4, 0.5))],
    "dome_texture": [Light("/sky", "dome", SUN, (0.8, 0.9, 1.0), texture=EnvironmentImage("sky", "sky", SKY))],
    "mixed": [Light("/sun", "distant", SUN, (3.0, 2.9, 2.7), angle=0.53),
              Light("/bulb", "sphere", ts.translate(-2.0, 1.5, 3.0), (40.0, 38.0, 35.0), radius=0.25),
              Light("/rect", "rect", ts.translate(0.5, -0.5, 3.5), (9.0, 9.0, 9.0), width=1.5, height=0.7),
              Light("/dome", "dome", np.eye(4), (0.3, 0.4, 0.5))],
}


@pytest.mark.parametrize("name", sorted(LIGHT_SETS))
def test_light_sampling_matches_per_light_kind(use_kernels, name):
    ref_ctx = _context(use_kernels, LIGHT_SETS[name], on=False)
    ctx = _context(use_kernels, LIGHT_SETS[name], on=True)
    assert ctx.light_kernel_tables is not None and ref_ctx.light_kernel_tables is None
    paths, hits, dirs, bounds = _first_hits(ctx, samples=16)
    si, mat = surface_interactions(ctx, hits, dirs)
    rows = _kind_rows(ctx, mat, bounds, KIND_GLOSSY)
    sub_si = scatter.Interaction(*(getattr(si, f.name)[..., rows] for f in dataclasses.fields(si)))
    sub = paths.slice(rows)
    out = {}
    for on, c in ((False, ref_ctx), (True, ctx)):
        use_kernels(on)
        v = scatter.prepare_opaque(c, 0, KIND_GLOSSY, sub, sub_si, dirs[:, rows], mat[rows])
        out[on] = scatter.sample_light(c, 0, sub, v)
    ref, got = out[False], out[True]
    np.testing.assert_array_equal(got.rows, ref.rows)
    assert ref.rows.size > 0.2 * len(sub)  # most vertices see some light
    np.testing.assert_array_equal(got.origins, ref.origins)
    np.testing.assert_allclose(got.directions, ref.directions, rtol=0, atol=DIRECTION_ATOL)
    np.testing.assert_allclose(got.tmax, ref.tmax, rtol=1e-6)
    np.testing.assert_allclose(got.contribution, ref.contribution, rtol=CONTRIB_RTOL, atol=1e-6 * ref.contribution.max())
    if name in ("point", "rect", "disk", "distant_delta"):  # no float32 sin/cos on these paths: bit for bit
        np.testing.assert_array_equal(got.directions, ref.directions)
        np.testing.assert_array_equal(got.contribution, ref.contribution)


@pytest.mark.parametrize("origin_dtype", [np.float32, np.float64])
def test_sphere_light_crossings_are_bit_identical(use_kernels, origin_dtype):
    """``SphereLight.intersect`` (the light-emission stage's test): same crossings, same pdfs, on rays that hit,
    graze and miss a small sphere light, from float32 (bounce) and float64 (camera) origins."""
    from semantics_cli.render.lights import SphereLight

    light = SphereLight(Light("/bulb", "sphere", ts.translate(1.5, -1.5, 2.5), (20.0,) * 3, radius=0.3))
    rng = np.random.default_rng(3)
    n = 50_000
    o = rng.uniform(-3.0, 3.0, (3, n))
    # half the rays aimed at points within 1.5 radii of the centre (hits and grazes), half anywhere
    aim = np.array([[1.5], [-1.5], [2.5]]) + rng.uniform(-0.45, 0.45, (3, n))
    aim[:, n // 2:] = rng.uniform(-3.0, 3.0, (3, n - n // 2))
    d = aim - o
    d = (d / np.linalg.norm(d, axis=0)).astype(np.float32)
    tmax = np.where(rng.random(n) < 0.3, rng.uniform(0.5, 4.0, n), np.inf)
    out = {}
    for on in (False, True):
        use_kernels(on)
        out[on] = light.intersect(o.astype(origin_dtype), d, tmax)
    np.testing.assert_array_equal(out[True][0], out[False][0])
    np.testing.assert_array_equal(out[True][1], out[False][1])
    assert 0.05 * n < out[False][0].sum() < 0.6 * n  # some rays cross it, most do not


def _table_render(spp=16, **cfg):
    frame = ts.table_frame(0.3)
    return render_frame(frame, ts.table_camera(96, 54), RenderConfig(spp=spp, max_depth=8, filter="gaussian", **cfg))


def test_whole_render_agrees_with_the_numpy_reference(use_kernels):
    use_kernels(False)
    ref = _table_render()
    use_kernels(True)
    got = _table_render()
    a, b = ref.beauty[..., :3].astype(np.float64), got.beauty[..., :3].astype(np.float64)
    np.testing.assert_array_equal(got.beauty[..., 3], ref.beauty[..., 3])  # alpha: the same primary hits
    assert abs(ref.stats.closest_rays - got.stats.closest_rays) <= 1e-3 * ref.stats.closest_rays
    # measured at 96x54, 16 spp: 2.7 % of the pixels differ at all, by at most 1.2e-6 (image max ~2), and the
    # means by 2.6e-9 relative. An ulp in a sampled direction could also send a path elsewhere (a roulette or
    # Fresnel decision on its edge), so a few pixels may differ by more: allowed 1 % of them above 1e-4.
    d = np.abs(a - b).max(axis=-1)
    assert (d > 0).mean() < 0.2
    assert (d > 1e-4 * max(a.max(), 1.0)).mean() < 0.01
    assert abs(a.mean() - b.mean()) < 1e-5 * a.mean()


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_worker_count_does_not_change_a_pixel(use_kernels, monkeypatch, backend):
    monkeypatch.setenv(kernels.ENV, backend)  # the worker processes choose from the environment
    use_kernels(backend == "numba")
    one = _table_render(spp=4)
    with RenderPool(2, "process") as pool:
        frame = ts.table_frame(0.3)
        cfg = RenderConfig(spp=4, max_depth=8, filter="gaussian", workers=2)
        two = render_frame(frame, ts.table_camera(96, 54), cfg, pool=pool)
    assert two.beauty.tobytes() == one.beauty.tobytes()


def test_kernel_choice_comes_from_the_environment(monkeypatch):
    from semantics_cli.errors import RenderError

    for choice, backend in (("numpy", "numpy"), ("numba", "numba"), ("auto", "numba"), ("", "numba")):
        monkeypatch.setenv(kernels.ENV, choice)
        assert kernels._select()[0] == backend
    monkeypatch.setenv(kernels.ENV, "fortran")
    with pytest.raises(RenderError, match="SCENESEM_KERNELS"):
        kernels._select()


@pytest.mark.parametrize("sampling", ["luminance", "uniform"])
def test_textured_dome_sampling_and_escapes_match_the_reference(use_kernels, sampling):
    """``light_kernels._env_sample`` (through ``nee_lights``) and ``env_escaped`` against ``environment.EnvironmentMap``."""
    frame = dataclasses.replace(ts.table_frame(0.3), lights=tuple(LIGHT_SETS["dome_texture"]))
    cfg = RenderConfig(max_depth=8, dome_sampling=sampling)
    ctxs = {}
    for on in (False, True):
        use_kernels(on)
        ctxs[on] = FrameContext(frame, ts.table_camera(48, 27), cfg, make_accelerator(frame))
    paths, hits, dirs, bounds = _first_hits(ctxs[True], samples=16)
    si, mat = surface_interactions(ctxs[True], hits, dirs)
    rows = _kind_rows(ctxs[True], mat, bounds, KIND_GLOSSY)
    sub_si = scatter.Interaction(*(getattr(si, f.name)[..., rows] for f in dataclasses.fields(si)))
    sub = paths.slice(rows)
    out = {}
    for on in (False, True):
        use_kernels(on)
        v = scatter.prepare_opaque(ctxs[on], 0, KIND_GLOSSY, sub, sub_si, dirs[:, rows], mat[rows])
        out[on] = scatter.sample_light(ctxs[on], 0, sub, v)
    ref, got = out[False], out[True]
    np.testing.assert_array_equal(got.rows, ref.rows)
    assert ref.rows.size > 0.2 * len(sub)
    np.testing.assert_allclose(got.directions, ref.directions, rtol=0, atol=DIRECTION_ATOL)
    np.testing.assert_allclose(got.contribution, ref.contribution, rtol=CONTRIB_RTOL, atol=1e-6 * ref.contribution.max())
    # escaped rays: the texture seen along random directions and the sampling pdf there
    dome = ctxs[False].dome
    rng = np.random.default_rng(5)
    d = rng.normal(size=(3, 20_000))
    d = (d / np.linalg.norm(d, axis=0)).astype(np.float32)
    le, pdf = kernels.env_escaped(d, dome.env.q.ravel(), dome.env.uniform, ctxs[True].env_kernel_tables)
    np.testing.assert_allclose(le, dome.emitted(d), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(pdf, dome.pdf(None, d), rtol=1e-6)


def test_whole_render_under_a_textured_dome_agrees_with_the_numpy_reference(use_kernels):
    frame = dataclasses.replace(ts.table_frame(0.3), lights=tuple(LIGHT_SETS["dome_texture"]))
    imgs = {}
    for on in (False, True):
        use_kernels(on)
        imgs[on] = render_frame(frame, ts.table_camera(64, 36), RenderConfig(spp=8, max_depth=4, filter="gaussian"))
    a, b = imgs[False].beauty[..., :3].astype(np.float64), imgs[True].beauty[..., :3].astype(np.float64)
    d = np.abs(a - b).max(axis=-1)
    assert (d > 1e-4 * max(a.max(), 1.0)).mean() < 0.01  # as the table's render above
    assert abs(a.mean() - b.mean()) < 1e-4 * a.mean()


def test_textured_hits_bsdf_derivation_is_bit_identical(use_kernels):
    """The per-hit BSDF table of textured hits (``bsdf.derive_hits``): compiled vs ``bsdf.derive`` in float32, on
    inputs covering the metallic and specular workflows, clearcoat, glass, out-of-range values and ior 0."""
    from semantics_cli.render.bsdf import SurfaceInputs, derive, derive_hits

    rng = np.random.default_rng(7)
    n = 4000
    f32 = np.float32
    inputs = SurfaceInputs(
        base=rng.uniform(-0.2, 1.2, (3, n)).astype(f32), specular=rng.uniform(-0.1, 1.1, (3, n)).astype(f32),
        emissive=rng.uniform(-0.5, 2.0, (3, n)).astype(f32), specular_workflow=rng.random(n) < 0.3,
        metallic=np.where(rng.random(n) < 0.4, 0.0, rng.uniform(-0.1, 1.1, n)).astype(f32),
        roughness=rng.uniform(0.0, 1.0, n).astype(f32), ior=np.where(rng.random(n) < 0.1, 0.0, rng.uniform(1.0, 2.5, n)).astype(f32),
        clearcoat=np.where(rng.random(n) < 0.7, 0.0, rng.uniform(0.0, 1.2, n)).astype(f32),
        clearcoat_roughness=rng.uniform(0.0, 1.0, n).astype(f32),
    )
    inputs.specular[:, :50] = 0.0  # specular workflow with no specular: Lambert
    inputs.specular_workflow[:50] = True
    inputs.clearcoat[:50] = 0.0
    kind = np.where(rng.random(n) < 0.2, KIND_GLASS, KIND_LAMBERT).astype(np.int8)
    ref = derive(inputs, kind, np.float32, ())
    use_kernels(True)
    got = derive_hits(inputs, kind)
    for name in ("kind", "diffuse", "f0", "alpha", "ior", "emission", "coat", "coat_alpha"):
        a, b = getattr(ref, name), getattr(got, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a, b), name
    assert set(np.unique(got.kind)) == {KIND_LAMBERT, KIND_GLOSSY, KIND_GLASS}
    # after a head of the frame's rows (shading's appended layout): those rows first, unchanged
    head = derive(dataclasses.replace(inputs, **{f: getattr(inputs, f)[..., :7] for f in inputs.__dataclass_fields__}),
                  kind[:7], np.float32, ())
    both = derive_hits(inputs, kind, head)
    for name in ("kind", "diffuse", "f0", "alpha", "ior", "emission", "coat", "coat_alpha"):
        want = np.concatenate([getattr(head, name), getattr(ref, name)], axis=-1)
        assert np.array_equal(getattr(both, name), want), name
    # fields no connection drives read per material row (never gathered per hit): the same table
    rows = rng.integers(0, 7, n)
    per_hit = {f: f in ("base", "roughness") for f in inputs.__dataclass_fields__}
    mixed = dataclasses.replace(inputs, **{f: getattr(inputs, f)[..., :7] for f, hit in per_hit.items() if not hit})
    gathered = dataclasses.replace(inputs, **{f: np.take(getattr(inputs, f)[..., :7], rows, axis=-1)
                                              for f, hit in per_hit.items() if not hit})
    want = derive(gathered, kind, np.float32, ())
    got = derive_hits(mixed, kind, None, rows, per_hit)
    for name in ("kind", "diffuse", "f0", "alpha", "ior", "emission", "coat", "coat_alpha"):
        assert np.array_equal(getattr(want, name), getattr(got, name)), name


def test_ray_cone_kernels_are_bit_identical(use_kernels):
    """Textured frames' ray cones: the footprint at the hits and the next rays' cones (``path.cone_footprint``,
    ``path.widen_cones``) and the gathered hit coordinates, compiled vs numpy."""
    from semantics_cli.render import texture_kernels as tk
    from semantics_cli.render.bsdf import MaterialTable
    from semantics_cli.render.path import cone_footprint, widen_cones
    from semantics_cli.render.surface import Interaction
    from semantics_cli.render.wavefront import PathState

    rng = np.random.default_rng(3)
    n = 5000
    d = rng.normal(size=(3, n)).astype(np.float32)
    d /= np.linalg.norm(d, axis=0)
    ng = rng.normal(size=(3, n)).astype(np.float32)
    ng /= np.linalg.norm(ng, axis=0)
    ng[:, :20] = np.cross(d[:, :20].T, [0.0, 0.0, 1.0]).T  # grazing: the cosine floor
    t = rng.uniform(0.0, 20.0, n).astype(np.float32)
    mat = rng.integers(0, 3, n)
    table = MaterialTable(np.array([KIND_LAMBERT, KIND_GLOSSY, KIND_GLASS], np.int8), np.zeros((3, 3), np.float32),
                          np.zeros((3, 3), np.float32), np.array([0.2, 0.05, 0.01], np.float32),
                          np.ones(3, np.float32), np.zeros((3, 3), np.float32), ())

    def state():
        z = np.zeros(n, np.float32)
        q = PathState(np.arange(n), z.astype(np.uint64), np.ones((3, n), np.float32), np.zeros((3, n), np.float32), z,
                      None, None)
        q.cone_width = rng.uniform(0.0, 0.1, n).astype(np.float32)
        q.cone_spread = rng.uniform(0.0, 2.0, n).astype(np.float32)
        return q

    si = Interaction(np.zeros((3, n), np.float32), ng, ng, np.ones(n, bool), np.zeros(n, np.float32),
                     np.zeros(n, np.int32))
    p0 = state()
    p1 = PathState(*(None if x is None else x.copy() for x in dataclasses.astuple(p0)[:7]))
    p1.cone_width, p1.cone_spread = p0.cone_width.copy(), p0.cone_spread.copy()
    use_kernels(False)
    want = cone_footprint(p0, si, d, t)
    widen_cones(p0, d, si, t, table, mat)
    use_kernels(True)
    got = cone_footprint(p1, si, d, t)
    widen_cones(p1, d, si, t, table, mat)
    assert np.array_equal(want, got)
    assert np.array_equal(p0.cone_width, p1.cone_width) and np.array_equal(p0.cone_spread, p1.cone_spread)
    order = rng.permutation(n)[: n // 3]
    prim, u = rng.integers(0, 100, n), rng.random(n).astype(np.float32)
    got = tk.hits_at(order, prim, u, u * 2, t)
    for a, b in zip(got, (prim[order], u[order], (u * 2)[order], t[order]), strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
