"""A textured dome: radiance looked up in a latitude-longitude image, importance-sampled by its luminance.

This is the numpy reference (``kernels.py`` has the compiled twins:
``_env_sample``, ``_env_lookup``, ``env_escaped``). Conventions
(:mod:`semantics_cli.model.environment`, UsdLux / OpenEXR): in the dome's
frame a direction ``d`` has polar angle ``theta = acos(d_y)`` and longitude
``lon = atan2(d_x, d_z)``; its image coordinates are ``u = (pi - lon) / 2 pi``
(0 at the left edge, +Z at 1/2, +X at 1/4) and ``v = theta / pi`` (0 at the top
row). The dome's frame is ``Q``, the orthogonal factor of its
``world_from_light`` (rotations and mirrors; translation and scale do not
matter at infinity): ``d_world = Q d_dome``.

Radiance: ``Le(d) = radiance * bilinear(pixels, u, v)``, texel centres at
``((c + 1/2) / w, (r + 1/2) / h)``, wrapping around in ``u`` and clamped at
the poles in ``v``.

Sampling (pbrt's piecewise-constant 2D distribution over the image): texel
``(r, c)`` is chosen with probability proportional to
``weight[r, c] = L~[r, c] * sin(theta_r)``, then a point uniformly inside it,
so the density in ``(u, v)`` is ``p_uv = weight[r, c] * w * h / sum(weight)``
and in solid angle ``p(d) = p_uv / (2 pi^2 sin theta)`` (the Jacobian of the
map, ``d omega = 2 pi^2 sin theta du dv``). ``L~`` is the luminance of the
brightest of the texel and its eight neighbours: the bilinear radiance inside
a texel mixes it with its neighbours, so a dark texel beside the sun would
otherwise be sampled far below its radiance (a firefly); with the maximum,
``Le / p`` is bounded everywhere. ``theta_r`` is the row centre's.
``sampling = "uniform"`` samples the sphere uniformly instead (``p = 1 / 4 pi``:
the baseline the luminance sampling is measured against).

The tables are built once per image and sampling mode and cached on the image
(``EnvironmentImage.derived``), so every frame and every light using one file
share them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model.environment import EnvironmentImage

_LUMA = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
#: ``DomeLight`` sampling modes: by luminance (the default) or uniform over the sphere (a baseline).
SAMPLINGS = ("luminance", "uniform")
_TWO_PI2 = 2.0 * np.pi * np.pi
_INV_4PI = 1.0 / (4.0 * np.pi)


@dataclass(frozen=True)
class EnvironmentTables:
    """The sampling tables of one image (cached on it).

    Attributes
    ----------
    height, width : int
    marginal : (h + 1,) float64
        Cumulative row probabilities (0 ... 1).
    conditional : (h * (w + 1),) float64
        Per row, its cumulative column probabilities (0 ... 1) plus the row number: one
        ascending array, so one ``searchsorted`` finds every sample's column.
    pdf_uv : (h, w) float32
        Density of the texel in image coordinates (``p_uv``).
    mean_rgb : (3,) float64
        Mean of the image over the sphere (solid-angle weighted).
    """

    height: int
    width: int
    marginal: np.ndarray
    conditional: np.ndarray
    pdf_uv: np.ndarray
    mean_rgb: np.ndarray


def luminance(pixels: np.ndarray) -> np.ndarray:
    """(h, w) float32 Rec. 709 luminance of (h, w, 3) linear RGB."""
    return (pixels @ _LUMA).astype(np.float32)


def neighbourhood_max(a: np.ndarray) -> np.ndarray:
    """Each texel's maximum over its 3 x 3 neighbours (columns wrap around, rows are clamped at the poles)."""
    m = np.maximum(a, np.maximum(np.roll(a, 1, axis=1), np.roll(a, -1, axis=1)))
    up = np.concatenate([m[:1], m[:-1]], axis=0)
    down = np.concatenate([m[1:], m[-1:]], axis=0)
    return np.maximum(m, np.maximum(up, down))


def build_tables(image: EnvironmentImage) -> EnvironmentTables:
    """The luminance-sampling tables of ``image`` (cached on it under ``"luminance"``)."""
    cached = image.derived.get("luminance")
    if cached is not None:
        return cached
    if image.pixels is None:
        raise RenderError(f"environment {image.path}: no pixels (a stub reached the renderer)")
    h, w = image.shape
    lum = luminance(image.pixels).astype(np.float64)
    sin_rows = np.sin(np.pi * (np.arange(h) + 0.5) / h)
    weight = neighbourhood_max(lum) * sin_rows[:, None]
    row = weight.sum(axis=1)
    total = float(row.sum())
    if not total > 0.0:
        weight = np.broadcast_to(sin_rows[:, None], (h, w)).copy()  # a black image: sample by solid angle
        row = weight.sum(axis=1)
        total = float(row.sum())
    marginal = np.concatenate([[0.0], np.cumsum(row) / total])
    marginal[-1] = 1.0
    cum = np.cumsum(np.where(row[:, None] > 0, weight, 1.0), axis=1)  # a row of weight 0 (never chosen): uniform
    cond = np.concatenate([np.zeros((h, 1)), cum / cum[:, -1:]], axis=1)
    cond[:, -1] = 1.0
    conditional = (cond + np.arange(h)[:, None]).ravel()
    pdf_uv = (weight * (w * h / total)).astype(np.float32)
    mean_rgb = (image.pixels.astype(np.float64) * sin_rows[:, None, None]).sum(axis=(0, 1)) / (sin_rows.sum() * w)
    tables = EnvironmentTables(h, w, marginal, conditional, pdf_uv, mean_rgb)
    image.derived["luminance"] = tables
    return tables


def dome_frame(world_from_light: np.ndarray) -> np.ndarray:
    """(3, 3) float64 ``Q``: the orthogonal factor (polar decomposition) of the dome's linear part."""
    m = np.asarray(world_from_light, dtype=np.float64)[:3, :3]
    if not np.isfinite(m).all():
        return np.eye(3)
    u, s, vt = np.linalg.svd(m)
    if not s.min() > 0.0:
        return np.eye(3)
    return u @ vt


def direction_to_uv(q: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image coordinates ``u``, ``v`` in [0, 1] and ``sin theta`` (n,) float64 of world directions ``d`` (3, n)."""
    x, y, z = (q.T @ np.asarray(d, dtype=np.float64))
    length = np.sqrt(x * x + y * y + z * z)
    length = np.where(length > 0, length, 1.0)
    x, y, z = x / length, y / length, z / length
    v = np.arccos(np.clip(y, -1.0, 1.0)) / np.pi
    u = 0.5 - np.arctan2(x, z) / (2.0 * np.pi)
    u = np.where(u >= 1.0, u - 1.0, u)
    return u, v, np.sqrt(x * x + z * z)


def lookup(pixels: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3, n) float32 bilinear lookup of (h, w, 3) ``pixels`` at ``u``, ``v`` (n,) (u wraps, v is clamped)."""
    h, w = pixels.shape[:2]
    s = np.asarray(u, dtype=np.float64) * w - 0.5
    t = np.asarray(v, dtype=np.float64) * h - 0.5
    c0 = np.floor(s)
    r0 = np.floor(t)
    fs = (s - c0).astype(np.float32)
    ft = (t - r0).astype(np.float32)
    c0 = c0.astype(np.int64) % w
    c1 = (c0 + 1) % w
    r1 = np.clip(r0.astype(np.int64) + 1, 0, h - 1)
    r0 = np.clip(r0.astype(np.int64), 0, h - 1)
    flat = pixels.reshape(-1, 3)
    a = np.take(flat, r0 * w + c0, axis=0)
    b = np.take(flat, r0 * w + c1, axis=0)
    c = np.take(flat, r1 * w + c0, axis=0)
    d = np.take(flat, r1 * w + c1, axis=0)
    fs, ft = fs[:, None], ft[:, None]
    top = a + (b - a) * fs
    bottom = c + (d - c) * fs
    return np.ascontiguousarray((top + (bottom - top) * ft).T, dtype=np.float32)


class EnvironmentMap:
    """A dome's texture ready for lookups and sampling (numpy reference).

    Parameters
    ----------
    image : EnvironmentImage
        With pixels.
    radiance : (3,) float64
        The light's ``intensity * 2^exposure * color`` (multiplies the texture).
    world_from_light : (4, 4) float64
        The dome's orientation (pole offset included).
    sampling : {"luminance", "uniform"}
    """

    def __init__(self, image: EnvironmentImage, radiance, world_from_light: np.ndarray, sampling: str = "luminance"):
        if sampling not in SAMPLINGS:
            raise RenderError(f"unknown dome sampling {sampling!r}; expected one of {', '.join(SAMPLINGS)}")
        self.image = image
        self.pixels = image.pixels
        self.radiance = np.asarray(radiance, dtype=np.float32).reshape(3, 1)
        self.q = dome_frame(world_from_light)
        self.uniform = sampling == "uniform"
        self.tables = build_tables(image)

    @property
    def mean_luminance(self) -> float:
        """Mean luminance of the radiance over the sphere."""
        return float(_LUMA.astype(np.float64) @ (self.tables.mean_rgb * self.radiance.ravel()))

    def emitted(self, d: np.ndarray) -> np.ndarray:
        """Radiance (3, n) float32 arriving from world directions ``d`` (3, n)."""
        u, v, _ = direction_to_uv(self.q, d)
        return lookup(self.pixels, u, v) * self.radiance

    def pdf(self, d: np.ndarray) -> np.ndarray:
        """Solid-angle density (n,) float32 of :meth:`sample` for world directions ``d`` (3, n)."""
        if self.uniform:
            return np.full(d.shape[1], _INV_4PI, dtype=np.float32)
        u, v, sin_t = direction_to_uv(self.q, d)
        return self._pdf_at(u, v, sin_t)

    def _pdf_at(self, u: np.ndarray, v: np.ndarray, sin_t: np.ndarray) -> np.ndarray:
        t = self.tables
        r = np.minimum((v * t.height).astype(np.int64), t.height - 1)
        c = np.minimum((u * t.width).astype(np.int64), t.width - 1)
        p_uv = t.pdf_uv[r, c].astype(np.float64)
        ok = sin_t > 0
        return np.where(ok, p_uv / (_TWO_PI2 * np.where(ok, sin_t, 1.0)), 0.0).astype(np.float32)

    def sample(self, u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Directions for uniforms ``u0``, ``u1`` (n,) float32.

        Returns
        -------
        wi : (3, n) float32
            Unit world directions.
        le_over_pdf : (3, n) float32
            ``Le(wi) / pdf`` (0 where the pdf is 0).
        pdf : (n,) float32
            Solid-angle density.
        """
        if self.uniform:
            z = 1.0 - 2.0 * np.asarray(u0, dtype=np.float64)
            r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
            phi = 2.0 * np.pi * np.asarray(u1, dtype=np.float64)
            d = np.stack([r * np.cos(phi), r * np.sin(phi), z])
            le = self.emitted(d)
            pdf = np.full(d.shape[1], _INV_4PI, dtype=np.float32)
            return d.astype(np.float32), le * np.float32(4.0 * np.pi), pdf
        t = self.tables
        h, w = t.height, t.width
        a = np.asarray(u0, dtype=np.float64)
        b = np.asarray(u1, dtype=np.float64)
        row = np.clip(np.searchsorted(t.marginal, a, side="right") - 1, 0, h - 1)
        lo, hi = t.marginal[row], t.marginal[row + 1]
        v = (row + np.clip((a - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)) / h
        k = np.searchsorted(t.conditional, b + row, side="right") - 1
        col = np.clip(k - row * (w + 1), 0, w - 1)
        base = row * (w + 1) + col
        lo, hi = t.conditional[base] - row, t.conditional[base + 1] - row
        u = (col + np.clip((b - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)) / w
        theta = np.pi * v
        lon = np.pi - 2.0 * np.pi * u
        sin_t = np.sin(theta)
        local = np.stack([sin_t * np.sin(lon), np.cos(theta), sin_t * np.cos(lon)])
        wi = (self.q @ local).astype(np.float32)
        p_uv = t.pdf_uv[row, col].astype(np.float64)
        ok = (sin_t > 0) & (p_uv > 0)
        pdf = np.where(ok, p_uv / (_TWO_PI2 * np.where(ok, sin_t, 1.0)), 0.0)
        le = lookup(self.pixels, u, v) * self.radiance
        inv = np.where(ok, 1.0 / np.where(ok, pdf, 1.0), 0.0).astype(np.float32)
        return wi, le * inv, pdf.astype(np.float32)
