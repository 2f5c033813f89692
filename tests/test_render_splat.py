"""The splatting Gaussian pixel filter (``gaussian-splat``) against closed forms, real renders and EXR files."""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.io.exr import read_exr
from semantics_cli.model import aovs
from semantics_cli.model.scene import Light
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from semantics_cli.render import RenderConfig, has_embree, render_frame
from semantics_cli.render import testscenes as ts
from semantics_cli.render.film import SPLAT_TABLE_SIZE, FrameFilm, TileFilm, splat_taps, splat_weight
from tests.conftest import TABLE


def gauss(d):
    """Mitsuba 3's ``gaussian`` rfilter written out: stddev 0.5, cut at 4 stddev, the value there subtracted."""
    d = np.asarray(d, dtype=np.float64)
    return np.where(np.abs(d) < 2.0, np.exp(-(d**2) / (2 * 0.25)) - np.exp(-4.0 / (2 * 0.25)), 0.0)


def at_bins(u):
    """Positions at the centres of the filter's sub-pixel bins (where its table is exact)."""
    return (np.floor(np.asarray(u) * SPLAT_TABLE_SIZE) + 0.5) / SPLAT_TABLE_SIZE


def brute_force(width, height, px, py, values):
    """sum(w L) / sum(w) per pixel, w = g(x + 0.5 - px) g(y + 0.5 - py), by a dense (pixels x samples) matrix."""
    yy, xx = np.divmod(np.arange(width * height), width)
    w = gauss(xx[:, None] + 0.5 - px[None, :]) * gauss(yy[:, None] + 0.5 - py[None, :])
    return (w @ values.T) / w.sum(axis=1)[:, None], w.sum(axis=1)


def test_weights_follow_the_definition():
    assert splat_weight(0.0) == pytest.approx(1.0 - np.exp(-8.0), rel=1e-15)
    assert splat_weight(2.0) == 0.0 and splat_weight(-2.5) == 0.0 and splat_weight(1.999) > 0.0
    d = np.linspace(-3, 3, 601)
    np.testing.assert_allclose(splat_weight(d), gauss(d), rtol=0, atol=1e-15)
    u = at_bins(np.random.default_rng(1).random(50))
    # taps of pixels -2 .. +2 from the sample's own: distance from the sample to those pixel centres
    np.testing.assert_allclose(splat_taps(u), gauss(np.arange(-2, 3)[:, None] + 0.5 - u[None, :]), atol=1e-7)
    # the table's error anywhere in a bin: at most half a bin times the filter's steepest slope (2 exp(-1/2))
    v = np.random.default_rng(2).random(1000)
    err = np.abs(splat_taps(v) - gauss(np.arange(-2, 3)[:, None] + 0.5 - v[None, :])).max()
    assert err <= 2 * np.exp(-0.5) * 0.5 / SPLAT_TABLE_SIZE + 1e-7


@pytest.mark.parametrize("x, y", [(3, 2), (0, 0), (6, 5), (0, 3), (6, 1)])
def test_one_bright_sample_splats_the_discretised_gaussian(x, y):
    w, h = 7, 6
    film = TileFilm(start=0, count=w * h, num_objects=1, splat_size=(w, h))
    u, v = at_bins(0.3), at_bins(0.8)
    film.splat(np.array([y * w + x]), np.array([[u, v]]), np.ones(1, np.float32),
               np.array([[10.0], [20.0], [30.0]], np.float32), np.array([True]))  # fmt: skip
    assert film.splat_start == 0 and film.weight.shape == (w * h,)
    yy, xx = np.divmod(np.arange(w * h), w)
    expected = gauss(xx + 0.5 - (x + u)) * gauss(yy + 0.5 - (y + v))  # zero off the 5x5 window, no row wrap
    np.testing.assert_allclose(film.weight, expected, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(film.rgb, expected[:, None] * [10.0, 20.0, 30.0], rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(film.alpha, expected, rtol=1e-6, atol=1e-12)
    assert np.count_nonzero(film.weight) == (min(x + 1, w - 1) - max(x - 2, 0) + 1) * (min(y + 2, h - 1) - max(y - 1, 0) + 1)


def _random_samples(rng, pixels, spp):
    n = pixels * spp
    pixel = np.repeat(np.arange(pixels), spp)
    offset = at_bins(rng.random((n, 2)))
    rgb = rng.gamma(0.5, 2.0, (3, n)).astype(np.float32)
    hit = rng.random(n) < 0.7
    return pixel, offset, rgb, hit


def test_frame_of_tiles_equals_brute_force_in_any_arrival_order():
    w, h, spp = 9, 7, 5
    rng = np.random.default_rng(3)
    pixel, offset, rgb, hit = _random_samples(rng, w * h, spp)
    rgb *= np.exp(rng.normal(0.0, 12.0, rgb.shape)).astype(np.float32)  # fireflies: sums that depend on their order
    # tiles shorter than a row: up to 4 tiles' sums overlap a pixel
    bounds = [0, 4, 11, 17, 30, 31, 45, 63]
    outs = []
    for s, e in zip(bounds, bounds[1:], strict=False):  # a handful of tiles
        sel = (pixel >= s) & (pixel < e)
        tf = TileFilm(start=s, count=e - s, num_objects=1, splat_size=(w, h))
        tf.splat(pixel[sel] - s, offset[sel], np.ones(sel.sum(), np.float32), rgb[:, sel], hit[sel])
        outs.append((s, e - s, {"weight": tf.weight, "rgb": tf.rgb, "alpha": tf.alpha}))
    images, sums = [], []
    for order in ([0, 1, 2, 3, 4, 5, 6], [6, 5, 4, 3, 2, 1, 0], [3, 0, 6, 1, 5, 2, 4]):
        film = FrameFilm(w, h, frozenset({"beauty"}), 1, splat=True)
        for i in order:  # tiles arriving in another order
            film.add("beauty", *outs[i])
        images.append(film.result(None)["beauty"])
        sums.append(film.arrays["rgb"].tobytes() + film.arrays["weight"].tobytes())  # float64, before rounding
    assert all(img.tobytes() == images[0].tobytes() for img in images[1:])
    assert sums[1] == sums[0] and sums[2] == sums[0]
    py, px = np.divmod(pixel, w)
    values = np.vstack([rgb, hit[None, :].astype(np.float64)])
    expected, _ = brute_force(w, h, px + offset[:, 0], py + offset[:, 1], values)
    np.testing.assert_allclose(images[0].reshape(-1, 4), expected, rtol=2e-5, atol=1e-6)


def test_missing_tile_is_an_error():
    film = FrameFilm(4, 4, frozenset({"beauty"}), 1, splat=True)
    tf = TileFilm(start=8, count=8, num_objects=1, splat_size=(4, 4))
    film.add("beauty", 8, 8, {"weight": tf.weight, "rgb": tf.rgb, "alpha": tf.alpha})
    with pytest.raises(Exception, match="missing tiles"):
        film.result(None)


def test_unsorted_samples_give_the_sorted_result():
    rng = np.random.default_rng(4)
    pixel, offset, rgb, hit = _random_samples(rng, 12, 6)
    a = TileFilm(start=20, count=12, num_objects=1, guides=True, splat_size=(10, 6))
    b = TileFilm(start=20, count=12, num_objects=1, guides=True, splat_size=(10, 6))
    albedo, normal = rgb * 0.1, rgb * 0.2
    a.splat(pixel, offset, np.ones(pixel.shape[0], np.float32), rgb, hit, albedo, normal)
    perm = rng.permutation(pixel.shape[0])  # not pixel-major: the general path
    b.splat(pixel[perm], offset[perm], np.ones(perm.shape[0], np.float32), rgb[:, perm], hit[perm],
            albedo[:, perm], normal[:, perm])  # fmt: skip
    for name in ("weight", "rgb", "alpha", "albedo", "normal"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(a.albedo, 0.1 * a.rgb, rtol=1e-5)


def test_coverage_counts_the_pixels_own_samples():
    rng = np.random.default_rng(5)
    pixel, offset, rgb, hit = _random_samples(rng, 6, 8)
    obj = rng.integers(-1, 3, pixel.shape[0]).astype(np.int32)
    ones = np.ones(pixel.shape[0], np.float32)
    splat = TileFilm(start=0, count=6, num_objects=3, splat_size=(3, 2))
    splat.splat(pixel, offset, ones, rgb, obj >= 0)
    splat.add_coverage(pixel, obj, ones)
    box = TileFilm(start=0, count=6, num_objects=3)
    box.add(pixel, ones, rgb, obj >= 0)
    box.add_coverage(pixel, obj, ones)
    ids_s, cov_s = splat.coverage_ranks(3)
    ids_b, cov_b = box.coverage_ranks(3)
    np.testing.assert_array_equal(ids_s, ids_b)
    np.testing.assert_array_equal(cov_s, cov_b)
    own_hits = np.bincount(pixel, obj >= 0, minlength=6) / 8
    np.testing.assert_allclose(cov_s.sum(axis=1), own_hits, rtol=1e-6)


# ---------------------------------------------------------------------------------------------- real renders
needs_embree = pytest.mark.skipif(not has_embree, reason="embreex not installed")


@needs_embree
def test_constant_radiance_stays_constant_up_to_the_borders():
    far = ts.translate(0.0, 0.0, -1000.0) @ ts.scale(0.01)  # one tiny mesh far behind the camera
    dome = Light("/dome", "dome", np.eye(4), (0.7, 0.3, 2.5))
    frame = ts.frame_from_meshes([ts.box().transformed(far)], lights=(dome,))
    cam = ts.look_at_camera((0, -4, 0), (0, 0, 0), width=23, height=13, vertical_fov_deg=40)
    cfg = RenderConfig(spp=7, max_depth=2, filter="gaussian-splat", batch_size=7 * 17, aovs=frozenset({"beauty", "albedo"}))
    res = render_frame(frame, cam, cfg)
    np.testing.assert_allclose(res.beauty[..., :3], np.broadcast_to([0.7, 0.3, 2.5], (13, 23, 3)), rtol=2e-6)
    np.testing.assert_array_equal(res.beauty[..., 3], 0.0)
    np.testing.assert_array_equal(res.albedo, 0.0)


@needs_embree
def test_same_pixels_for_any_worker_count():
    frame, cam = ts.table_frame(0.0), ts.table_camera(48, 27)
    # tiles of 40 pixels: each pixel's splat sums come from up to four tiles
    base = dict(spp=6, max_depth=3, filter="gaussian-splat", batch_size=240, seed=3)
    results = [render_frame(frame, cam, RenderConfig(workers=w, **base)) for w in (1, 2, 3)]
    results.append(render_frame(frame, cam, RenderConfig(workers=2, parallel="thread", **base)))
    for r in results[1:]:
        for name in ("beauty", "albedo", "guide_normal", "crypto_ids", "crypto_coverage", "object_id", "mask"):
            a, b = getattr(results[0], name), getattr(r, name)
            assert (a is None and b is None) or a.tobytes() == b.tobytes(), name
    # against importance sampling of the same Gaussian: the same image up to noise, smoother per pixel
    gauss_img = render_frame(frame, cam, RenderConfig(workers=1, **{**base, "filter": "gaussian"})).beauty
    assert results[0].beauty[..., :3].mean() == pytest.approx(gauss_img[..., :3].mean(), rel=0.1)
    np.testing.assert_array_equal(results[0].object_id, render_frame(frame, cam, RenderConfig(**{**base, "filter": "box"})).object_id)


@needs_embree
def test_exr_records_the_filter_and_resume_redoes_other_filters(tmp_path):
    out = str(tmp_path / "r.####.exr")
    job = dict(scene=TABLE, output=out, spp=2, max_depth=2, workers=1, resolution=(64, 36), frames="30")
    (first,) = render_sequence(RenderJobConfig(filter="gaussian-splat", **job)).frames
    parts = read_exr(first.path)
    assert parts[aovs.PART_MASK].attributes[aovs.H_FILTER] == "gaussian-splat"
    beauty = parts[aovs.PART_BEAUTY]
    rgba = beauty.pixels.astype(np.float32)
    assert rgba.shape == (36, 64, 4) and np.isfinite(rgba).all() and rgba[..., :3].mean() > 0
    assert render_sequence(RenderJobConfig(filter="gaussian-splat", resume=True, **job)).frames[0].skipped
    assert not render_sequence(RenderJobConfig(filter="gaussian", resume=True, **job)).frames[0].skipped
