"""Tonemaps of the COCO export: the fast table paths equal the closed-form float64 formulas."""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.tools.export.tonemap import OPERATORS, curve, tonemap_srgb8


def srgb8(v: np.ndarray) -> np.ndarray:
    v = np.clip(v, 0, 1)
    return np.round(255 * np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)).astype(np.uint8)


def closed_form(x: np.ndarray, op: str, stops: float) -> np.ndarray:
    """The documented operators, written out again (NaN -> 0, +inf -> white)."""
    x = np.asarray(x, np.float64)
    y = np.where(np.isnan(x), 0.0, np.maximum(x, 0.0)) * 2.0**stops
    with np.errstate(over="ignore", invalid="ignore"):
        v = {"clamp": np.minimum(y, 1.0), "reinhard": y / (1 + y),
             "aces": np.minimum(y * (2.51 * y + 0.03) / (y * (2.43 * y + 0.59) + 0.14), 1.0)}[op]  # fmt: skip
    return srgb8(np.where(np.isinf(y) | np.isnan(v), 1.0, v))


SAMPLES = np.concatenate([
    np.random.default_rng(0).normal(0, 1, 20000), np.random.default_rng(1).exponential(4, 20000),
    np.logspace(-9, 9, 4000), [0.0, -0.0, 1.0, 0.0031308, 1e-45, -5.0, np.inf, -np.inf, np.nan, 3e38],
]).astype(np.float32)  # fmt: skip


@pytest.mark.parametrize("op", OPERATORS)
@pytest.mark.parametrize("stops", [0.0, -2.5, 3.0])
def test_float_and_half_paths_equal_the_formula(op, stops):
    got = tonemap_srgb8(SAMPLES.reshape(-1, 1, 1), op, stops).reshape(-1)
    np.testing.assert_array_equal(got, closed_form(SAMPLES, op, stops))
    with np.errstate(over="ignore"):
        half = SAMPLES.astype(np.float16)
    np.testing.assert_array_equal(tonemap_srgb8(half.reshape(-1, 1, 1), op, stops).reshape(-1),
                                  closed_form(half, op, stops))


def test_known_values():
    x = np.array([[[0.0, 0.5, 1.0]]], np.float32)
    assert tonemap_srgb8(x, "clamp").tolist() == [[[0, 188, 255]]]  # sRGB(0.5) = 0.7354 -> 188
    assert tonemap_srgb8(x, "reinhard").tolist() == [[[0, 156, 188]]]  # 0.5 -> 1/3, 1 -> 1/2
    assert tonemap_srgb8(x, "clamp", exposure=1.0)[0, 0, 1] == 255  # 0.5 * 2 = 1
    assert float(curve(np.array([1e30]), "aces")[0]) == 1.0
    with pytest.raises(ValueError, match="unknown tonemap"):
        tonemap_srgb8(x, "filmic")
    with pytest.raises(ValueError, match="float16 or float32"):
        tonemap_srgb8(x.astype(np.float64), "clamp")
