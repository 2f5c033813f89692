"""Film accumulation with repeated pixels and Cryptomatte coverage ranks."""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.render import kernels
from semantics_cli.render.film import TileFilm


@pytest.mark.parametrize("compiled", [False, True])
def test_add_sums_repeated_pixels(monkeypatch, compiled):
    monkeypatch.setattr(kernels, "ACTIVE", compiled)
    film = TileFilm(start=100, count=4, num_objects=3)
    pixel = np.array([0, 0, 0, 2, 3, 3])
    w = np.array([1.0, 1.0, 0.5, 1.0, 2.0, 1.0], dtype=np.float32)
    rgb = np.arange(18, dtype=np.float32).reshape(3, 6)
    hit = np.array([True, False, True, True, False, False])
    film.add(pixel, w, rgb, hit)
    np.testing.assert_allclose(film.weight, [2.5, 0.0, 1.0, 3.0])
    np.testing.assert_allclose(film.rgb[0, 0], 0 * 1 + 1 * 1 + 2 * 0.5)
    np.testing.assert_allclose(film.rgb[3, 2], 2 * 16 + 1 * 17)
    np.testing.assert_allclose(film.alpha, [1.5, 0.0, 1.0, 0.0])


def test_coverage_ranks_sorted_background_excluded():
    film = TileFilm(start=0, count=3, num_objects=5)
    # pixel 0: objects 4,4,1,-1 ; pixel 1: all background ; pixel 2: 2,3,2,3,0 with weights
    pixel = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 2])
    obj = np.array([4, 4, 1, -1, -1, -1, 2, 3, 2, 3, 0])
    w = np.array([1, 1, 1, 1, 1, 1, 1, 2, 1, 1, 1], dtype=np.float32)
    film.add(pixel, w, None, obj >= 0)
    # coverage may arrive in several passes
    film.add_coverage(pixel[:5], obj[:5], w[:5])
    film.add_coverage(pixel[5:], obj[5:], w[5:])
    ids, cov = film.coverage_ranks(ranks=2)
    np.testing.assert_array_equal(ids[0], [4, 1])
    np.testing.assert_allclose(cov[0], [0.5, 0.25])
    np.testing.assert_array_equal(ids[1], [-1, -1])
    np.testing.assert_allclose(cov[1], [0.0, 0.0])
    np.testing.assert_array_equal(ids[2], [3, 2])  # 3/6 beats 2/6; object 0 (1/6) dropped at rank 2
    np.testing.assert_allclose(cov[2], [0.5, 2 / 6], rtol=1e-6)
    assert (cov.sum(axis=1) <= 1 + 1e-6).all()
    # ties break by object index
    tie = TileFilm(start=0, count=1, num_objects=9)
    p = np.zeros(4, dtype=np.int64)
    o = np.array([7, 2, 7, 2])
    tie.add(p, np.ones(4, np.float32), None, None)
    tie.add_coverage(p, o, np.ones(4, np.float32))
    ids, cov = tie.coverage_ranks(ranks=3)
    np.testing.assert_array_equal(ids[0], [2, 7, -1])


def _bincount_film(count, passes):
    """The sums ``TileFilm.add`` makes, from numpy's ``bincount`` directly (the reference of the compiled pass)."""
    weight, rgb, alpha = np.zeros(count), np.zeros((count, 3)), np.zeros(count)
    albedo, normal = np.zeros((count, 3)), np.zeros((count, 3))
    for pixel, w32, colour, hit, alb, nrm in passes:
        w = w32.astype(np.float64)
        weight += np.bincount(pixel, w, minlength=count)
        alpha += np.bincount(pixel, w * hit, minlength=count)
        for c in range(3):
            rgb[:, c] += np.bincount(pixel, w * colour[c], minlength=count)
            albedo[:, c] += np.bincount(pixel, w * alb[c], minlength=count)
            normal[:, c] += np.bincount(pixel, w * nrm[c], minlength=count)
    return weight, rgb, alpha, albedo, normal


@pytest.mark.skipif(not kernels.COMPILED, reason="numba is not installed (pip install scenesem[jit])")
def test_the_compiled_film_pass_makes_the_bincount_sums_bit_for_bit(monkeypatch):
    """``film_kernels.pass_sums``: the pass's float64 sums in sample order, added to the tile's as numpy's bincounts
    are: the same film, bit for bit, over several passes of shuffled, repeated pixels with weights and radiance
    over many magnitudes (float64 sums whose order matters); the guides with and without the beauty."""
    monkeypatch.setattr(kernels, "ACTIVE", True)
    rng = np.random.default_rng(7)
    count = 300
    passes = []
    for _ in range(3):  # three passes
        n = 5000
        pixel = rng.integers(0, count, n)
        w = rng.random(n, dtype=np.float32) * np.float32(1.7)
        colour = (rng.random((3, n), dtype=np.float32) * np.float32(10.0) ** rng.integers(-6, 7, (3, n))).astype(
            np.float32)
        hit = rng.random(n) < 0.6
        alb = rng.random((3, n), dtype=np.float32)
        nrm = rng.standard_normal((3, n)).astype(np.float32)
        passes.append((pixel, w, colour, hit, alb, nrm))
    film = TileFilm(start=0, count=count, num_objects=1, guides=True)
    for pixel, w, colour, hit, alb, nrm in passes:
        film.add(pixel, w, colour, hit, alb, nrm)
    for got, want in zip((film.weight, film.rgb, film.alpha, film.albedo, film.normal),
                         _bincount_film(count, passes), strict=True):
        np.testing.assert_array_equal(got, want)
    guides_only = TileFilm(start=0, count=count, num_objects=1, guides=True)
    for pixel, w, _, _, alb, nrm in passes:
        guides_only.add_guides(pixel, w, alb, nrm)
    np.testing.assert_array_equal(guides_only.albedo, film.albedo)
    np.testing.assert_array_equal(guides_only.normal, film.normal)
    assert not guides_only.weight.any() and not guides_only.rgb.any()  # the guides add nothing else
