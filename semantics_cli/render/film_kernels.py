"""The tile film's per-pass sums in one compiled pass (numba through ``render.jit._jit``; ``render/film.py``).

``TileFilm.add`` and ``add_guides`` are, in numpy, one ``np.bincount`` per
component (weight, three colour channels, alpha, three albedo and three normal
components: up to eleven passes over the samples, each with a float64
temporary). :func:`pass_sums` makes the same sums in one pass: each component's
float64 products added in sample order into a zeroed row per component (a run of
one pixel's samples, as the pixel-major passes hold them, in registers), which
is what ``bincount`` does (it walks the samples in order, adding
``float64(w) * float64(value)`` to its pixel's float64 sum from 0.0), so the
film the caller adds them to is the same bit for bit. Nothing here imports
numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.jit import _jit


@_jit(nrt=False)
def pass_sums(pixel, weight, rgb, hit, albedo, normal, flags, out):
    """Per-pixel sums of one pass into ``out`` (11, k) float64, zeroed: row 0 the weights, 1-3 the weighted
    colour (``flags & 1``), 4 the weighted hits (``flags & 2``), 5-7 the weighted albedo and 8-10 the weighted
    normal (``flags & 4``). ``pixel`` (n,) int64 tile-local, ``weight`` (n,) float32, ``rgb``, ``albedo``,
    ``normal`` (3, n) float32 and ``hit`` (n,) bool (unused ones: any arrays of those types)."""
    with_rgb = (flags & 1) != 0
    with_hit = (flags & 2) != 0
    with_guides = (flags & 4) != 0
    n = pixel.shape[0]
    i = 0
    while i < n:  # a run of samples of one pixel (the passes are pixel-major) summed in registers, in order
        p = pixel[i]
        s0, s1, s2, s3, s4 = out[0, p], out[1, p], out[2, p], out[3, p], out[4, p]
        s5, s6, s7, s8, s9, s10 = out[5, p], out[6, p], out[7, p], out[8, p], out[9, p], out[10, p]
        while i < n and pixel[i] == p:
            w = np.float64(weight[i])
            s0 += w
            if with_rgb:
                s1 += w * np.float64(rgb[0, i])
                s2 += w * np.float64(rgb[1, i])
                s3 += w * np.float64(rgb[2, i])
            if with_hit:
                s4 += w * (1.0 if hit[i] else 0.0)
            if with_guides:
                s5 += w * np.float64(albedo[0, i])
                s6 += w * np.float64(albedo[1, i])
                s7 += w * np.float64(albedo[2, i])
                s8 += w * np.float64(normal[0, i])
                s9 += w * np.float64(normal[1, i])
                s10 += w * np.float64(normal[2, i])
            i += 1
        out[0, p], out[1, p], out[2, p], out[3, p], out[4, p] = s0, s1, s2, s3, s4
        out[5, p], out[6, p], out[7, p], out[8, p], out[9, p], out[10, p] = s5, s6, s7, s8, s9, s10
