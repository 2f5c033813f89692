"""Linear HDR beauty -> 8-bit sRGB: the tonemap operators of ``scenesem export``.

Every operator works per channel on the linear value scaled by the exposure,
``y = max(x * 2**exposure, 0)`` (NaN counts as 0, +inf as the operator's
white), and maps it into [0, 1]; the result is sRGB-encoded (IEC 61966-2-1:
``12.92 v`` up to 0.0031308, else ``1.055 v**(1/2.4) - 0.055``) and rounded to
8 bits, ``round(255 s)``.

``clamp``
    ``min(y, 1)``: values above 1 clip (what ``scenesem show`` displays).
``reinhard``
    ``y / (1 + y)`` (Reinhard et al. 2002, the simple global form, per channel):
    never clips, compresses highlights, darkens mid-tones.
``aces``
    Narkowicz's fit of the ACES filmic curve (2015),
    ``y (2.51 y + 0.03) / (y (2.43 y + 0.59) + 0.14)`` clipped to 1, without
    the fit's 0.6 pre-exposure: a filmic toe and shoulder, more contrast.

The mapping is exact w.r.t. the float64 formula above, and fast: a HALF beauty
goes through a 65,536-entry table of every half value; a FLOAT beauty through
the 255 float32 thresholds where the 8-bit output steps up (found by bisection
on the float bit patterns, which order non-negative floats), looked up by the
top 18 bits of each pattern plus one comparison with the threshold inside its
bucket (a sorted search when a bucket holds several).
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["OPERATORS", "curve", "tonemap_srgb8"]

OPERATORS = ("clamp", "reinhard", "aces")


def curve(x: np.ndarray, operator: str, exposure: float = 0.0) -> np.ndarray:
    """The operator on linear values, float64 in [0, 1] (the reference the fast paths match)."""
    if operator not in OPERATORS:
        raise ValueError(f"unknown tonemap operator {operator!r} (use {', '.join(OPERATORS)})")
    x = np.asarray(x, dtype=np.float64)
    y = np.where(np.isnan(x), 0.0, np.maximum(x, 0.0)) * (2.0 ** float(exposure))
    white = ~(y <= 1e12)  # +inf, and values where every operator is 1 in float64 (avoids overflow)
    y = np.where(white, 0.0, y)
    if operator == "clamp":
        v = np.minimum(y, 1.0)
    elif operator == "reinhard":
        v = y / (1.0 + y)
    else:
        v = np.minimum(y * (2.51 * y + 0.03) / (y * (2.43 * y + 0.59) + 0.14), 1.0)
    return np.where(white, 1.0, v)


def _srgb8(v: np.ndarray) -> np.ndarray:
    v = np.clip(v, 0.0, 1.0)
    s = np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)
    return np.round(s * 255.0).astype(np.uint8)


def _reference(x: np.ndarray, operator: str, exposure: float) -> np.ndarray:
    return _srgb8(curve(x, operator, exposure))


@functools.lru_cache(maxsize=8)
def _half_table(operator: str, exposure: float) -> np.ndarray:
    every_half = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16)
    return _reference(every_half, operator, exposure)


@functools.lru_cache(maxsize=8)
def _float_thresholds(operator: str, exposure: float) -> np.ndarray:
    """(255,) int32: the smallest non-negative float32 bit pattern giving output >= k, k = 1..255."""
    levels = np.arange(1, 256)
    lo = np.zeros(255, np.int64)  # output(lo) < k, or lo = 0
    hi = np.full(255, 0x7F800000, np.int64)  # +inf: output 255 >= k
    for _ in range(32):  # bisection over the 2**31 bit patterns
        mid = (lo + hi) // 2
        out = _reference(mid.astype(np.int32).view(np.float32), operator, exposure)
        up = out >= levels
        hi = np.where(up, mid, hi)
        lo = np.where(up, lo, mid)
    zero_ok = _reference(np.zeros(1, np.float32), operator, exposure)[0] >= levels
    return np.where(zero_ok, 0, hi).astype(np.int32)


_BUCKET_SHIFT = 13  # 2**18 buckets of 2**13 consecutive non-negative float32 patterns


@functools.lru_cache(maxsize=8)
def _float_buckets(operator: str, exposure: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Per bucket: the output at its first pattern and the one threshold inside it (None: some hold several)."""
    thresholds = _float_thresholds(operator, exposure)
    starts = np.arange(1 << (31 - _BUCKET_SHIFT), dtype=np.int64) << _BUCKET_SHIFT
    base = np.searchsorted(thresholds, starts, side="right").astype(np.uint8)
    inside = thresholds[(thresholds & ((1 << _BUCKET_SHIFT) - 1)) != 0]
    buckets = inside >> _BUCKET_SHIFT
    if np.unique(buckets).size != buckets.size:
        return None
    inner = np.full(starts.size, np.iinfo(np.int32).max, np.int32)
    inner[buckets] = inside
    return base, inner


def tonemap_srgb8(rgb: np.ndarray, operator: str = "clamp", exposure: float = 0.0) -> np.ndarray:
    """Tonemap a linear beauty to 8-bit sRGB.

    Parameters
    ----------
    rgb : (h, w, c) float16 or float32
        Linear values; c channels are mapped independently (pass RGB only).
    operator : {"clamp", "reinhard", "aces"}
    exposure : float
        Stops: the values are multiplied by ``2**exposure`` first.

    Returns
    -------
    (h, w, c) uint8
    """
    if operator not in OPERATORS:
        raise ValueError(f"unknown tonemap operator {operator!r} (use {', '.join(OPERATORS)})")
    rgb = np.asarray(rgb)
    if rgb.dtype == np.float16:
        return _half_table(operator, exposure)[rgb.view(np.uint16)]
    if rgb.dtype != np.float32:
        raise ValueError(f"tonemap takes float16 or float32 pixels, got {rgb.dtype}")
    bits = np.ascontiguousarray(rgb).view(np.int32)
    table = _float_buckets(operator, exposure)
    if table is None:
        out = np.searchsorted(_float_thresholds(operator, exposure), bits, side="right").astype(np.uint8)
    else:
        base, inner = table
        bucket = np.maximum(bits, 0) >> _BUCKET_SHIFT
        out = base[bucket] + (bits >= inner[bucket])
        out[bits < 0] = 0  # negative values (sign bit set)
    out[np.isnan(rgb)] = _reference(np.zeros(1), operator, exposure)[0]
    return out
