"""A group's opaque vertices in lanes (numba, through ``jit._jit``): NEE's contribution and the BSDF sample.

The fused bounce (``fused_kernels._bounces``) shades a group's hits lane by lane up
to what differs per lane in kind and in memory (the hit's decoding, its material's
inputs, glass, the light's choice and sample); what every diffuse or glossy vertex
then does is the same arithmetic on a few numbers, so it runs here over the
group's opaque vertices as structure-of-arrays lanes (rows ``V_*`` of ``q``,
vertices in columns, the rows ``LANES`` apart in one flat buffer) in one branch-free loop, which LLVM's loop vectoriser runs
``zmm``-wide on AVX-512: the shading frame and the glossy lobes' terms
(``light_kernels._shading_frame``), the light sample's contribution under MIS
(``_nee_contribution``), the BSDF sample (``bsdf_kernels.scatter_opaque``'s:
the cosine-weighted direction or the GGX visible normal's reflection) and its
weight and pdf. Both lobes are computed for every lane and the lane's kind picks
(a diffuse lane's glossy terms are discarded), so the loop has no branch to
mispredict; no fast-math, so ``vsqrtps`` / ``vdivps`` round like their scalar
forms and every lane's numbers are the per-vertex code's bit for bit. The sine
and cosine of the sample's angle are the libm's, taken before the loop
(:func:`disk_angles`): a call in the loop would keep it scalar.

Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import (
    _F0,
    _F1,
    _F2,
    _INV_PI,
    _TWO_PI,
    _basis,
    _glossy_eval,
    _lobe_terms,
    _max,
    _power_heuristic,
    _vndf_disk,
)
from semantics_cli.render.jit import _jit

#: Lanes of one group (``fused_lanes.GROUP``): a row's length in the flat buffers below. A compile-time row
#: length is what lets LLVM vectorise the loop: rows a constant apart are one range for its aliasing checks,
#: where rows of a 2-D array (a run-time stride) are one range each, and twelve output rows are more checks
#: than its vectoriser makes (measured: no packed instruction in the loop).
LANES = 64

#: Rows of the lanes' inputs ``q`` (float32, flat: row ``r`` of lane ``k`` at ``r * LANES + k``): the shading normal, the incoming ray's direction, the geometric
#: normal, the diffuse colour, F0, GGX alpha, 1 for a glossy vertex (0 diffuse), the light sample's direction,
#: radiance, pdf times its selection probability and the selection's inverse, the path throughput, the BSDF
#: sample's two uniforms and its lobe choice's, then the cosine and sine of ``2 pi u1`` (:func:`disk_angles`).
(V_N, V_D, V_G, V_DIF, V_F0, V_ALPHA, V_GLOSSY, V_L, V_LE, V_PL, V_INV_SEL, V_B, V_U, V_LOBE, V_CS,
 V_ROWS) = (0, 3, 6, 9, 12, 15, 16, 17, 20, 23, 24, 25, 28, 30, 31, 33)
#: Rows of the lanes' outputs (float32): NEE's contribution, 1 where its shadow ray is traced, the next ray's
#: direction, the BSDF weight (f cos / pdf, or the diffuse colour), its pdf, 1 where the path goes on.
O_C, O_OK, O_W, O_WT, O_PDF, O_ALIVE, O_ROWS = 0, 3, 4, 7, 10, 11, 12


@_jit(nrt=False)
def disk_angles(q, n):
    """Rows ``V_CS`` of the first ``n`` lanes of ``q`` (flat, ``LANES`` a row): the cosine and sine of
    ``2 pi u1`` (the libm's, float32)."""
    for k in range(n):
        phi = _TWO_PI * q[(V_U + 1) * LANES + k]
        q[V_CS * LANES + k] = np.cos(phi)
        q[(V_CS + 1) * LANES + k] = np.sin(phi)


@_jit(nrt=False)
def opaque_lanes(q, out, n):
    """The first ``n`` (<= ``LANES``) lanes of ``q`` (module docstring) into ``out`` (flat, ``O_ROWS`` rows of
    ``LANES``)."""
    for k in range(n):
        nx, ny, nz = q[V_N * LANES + k], q[(V_N + 1) * LANES + k], q[(V_N + 2) * LANES + k]
        glossy = q[V_GLOSSY * LANES + k] > _F0
        # ---- the shading frame and the lobes (``light_kernels._shading_frame``)
        tx, ty, tz, bx, by, bz = _basis(nx, ny, nz)
        vx, vy, vz = -q[V_D * LANES + k], -q[(V_D + 1) * LANES + k], -q[(V_D + 2) * LANES + k]
        wox = vx * tx + vy * ty + vz * tz
        woy = vx * bx + vy * by + vz * bz
        woz = vx * nx + vy * ny + vz * nz
        d0, d1, d2 = q[V_DIF * LANES + k], q[(V_DIF + 1) * LANES + k], q[(V_DIF + 2) * LANES + k]
        f00, f01, f02, alpha = q[V_F0 * LANES + k], q[(V_F0 + 1) * LANES + k], q[(V_F0 + 2) * LANES + k], q[V_ALPHA * LANES + k]
        p_spec, dp0, dp1, dp2, lam_o, inv4, pss, pdop = _lobe_terms(wox, woy, woz, d0, d1, d2, f00, f01, f02, alpha)
        gx, gy, gz = q[V_G * LANES + k], q[(V_G + 1) * LANES + k], q[(V_G + 2) * LANES + k]
        # ---- the light sample's contribution (``light_kernels._nee_contribution``)
        lx, ly, lz = q[V_L * LANES + k], q[(V_L + 1) * LANES + k], q[(V_L + 2) * LANES + k]
        wix = lx * tx + ly * ty + lz * tz
        wiy = lx * bx + ly * by + lz * bz
        wiz = lx * nx + ly * ny + lz * nz
        g0, g1, g2, g_pdf = _glossy_eval(wox, woy, woz, wix, wiy, wiz, f00, f01, f02, alpha, p_spec, dp0, dp1, dp2,
                                         lam_o, inv4, pss, pdop)
        l_pdf = _max(wiz, _F0) * _INV_PI
        pdf_b = g_pdf if glossy else l_pdf
        fc0 = g0 if glossy else d0 * l_pdf
        fc1 = g1 if glossy else d1 * l_pdf
        fc2 = g2 if glossy else d2 * l_pdf
        pl = q[V_PL * LANES + k]
        w = _power_heuristic(pl, pdf_b) if pl > _F0 else _F1
        w = w * q[V_INV_SEL * LANES + k]
        c0 = q[V_B * LANES + k] * fc0 * q[V_LE * LANES + k] * w
        c1 = q[(V_B + 1) * LANES + k] * fc1 * q[(V_LE + 1) * LANES + k] * w
        c2 = q[(V_B + 2) * LANES + k] * fc2 * q[(V_LE + 2) * LANES + k] * w
        ok = (lx * gx + ly * gy + lz * gz > _F0) and woz > _F0 and _max(_max(c0, c1), c2) > _F0
        out[O_C * LANES + k] = c0
        out[(O_C + 1) * LANES + k] = c1
        out[(O_C + 2) * LANES + k] = c2
        out[O_OK * LANES + k] = _F1 if ok else _F0
        # ---- the BSDF sample (``bsdf_kernels.scatter_opaque``)
        bu0 = q[V_U * LANES + k]
        rr = np.sqrt(bu0)
        six = rr * q[V_CS * LANES + k]
        siy = rr * q[(V_CS + 1) * LANES + k]
        siz = np.sqrt(_max(_F0, _F1 - bu0))
        hx, hy, hz = _vndf_disk(wox, woy, woz, alpha, six, siy)
        kk = _F2 * (wox * hx + woy * hy + woz * hz)
        spec = glossy and q[V_LOBE * LANES + k] < p_spec
        six = hx * kk - wox if spec else six
        siy = hy * kk - woy if spec else siy
        siz = hz * kk - woz if spec else siz
        g0, g1, g2, g_pdf = _glossy_eval(wox, woy, woz, six, siy, siz, f00, f01, f02, alpha, p_spec, dp0, dp1, dp2,
                                         lam_o, inv4, pss, pdop)
        pdf_b = g_pdf if glossy else siz * _INV_PI
        good = pdf_b > _F0
        inv_pdf = _F1 / (pdf_b if good else _F1)
        out[O_WT * LANES + k] = g0 * inv_pdf if glossy else d0
        out[(O_WT + 1) * LANES + k] = g1 * inv_pdf if glossy else d1
        out[(O_WT + 2) * LANES + k] = g2 * inv_pdf if glossy else d2
        wx = tx * six + bx * siy + nx * siz
        wy = ty * six + by * siy + ny * siz
        wz = tz * six + bz * siy + nz * siz
        out[O_W * LANES + k] = wx
        out[(O_W + 1) * LANES + k] = wy
        out[(O_W + 2) * LANES + k] = wz
        out[O_PDF * LANES + k] = pdf_b
        alive = good and (wx * gx + wy * gy + wz * gz > _F0) and woz > _F0
        out[O_ALIVE * LANES + k] = _F1 if alive else _F0


@_jit(inline=True)
def put3(a, r, k, x, y, z):
    """Rows ``r``..``r + 2`` of lane ``k`` of a flat lanes buffer set to (``x``, ``y``, ``z``)."""
    a[r * LANES + k] = x
    a[(r + 1) * LANES + k] = y
    a[(r + 2) * LANES + k] = z
