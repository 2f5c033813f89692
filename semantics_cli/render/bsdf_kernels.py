"""Compiled BSDF kernels (numba, through ``jit._jit``): the float32 helpers and BSDF sampling.

Split out of :mod:`semantics_cli.render.kernels` (which re-exports every public kernel, so the stages keep
calling ``kernels.scatter_opaque`` and ``kernels.scatter_dielectric``): the diffuse + GGX lobes' evaluation and
sampling and the smooth dielectric's Fresnel choice, with the scalar helpers the light kernels
(:mod:`.light_kernels`) share. The numpy reference is ``bsdf.py`` / ``scatter.py``; what stays the same and
what may differ by an ulp is said in ``kernels``' docstring. Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.jit import _entry, _jit

# ====================================================================== float32 helpers
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_F2 = np.float32(2.0)
_HALF = np.float32(0.5)
_QUARTER = np.float32(0.25)
_EPS_COS = np.float32(1e-6)
_EPS_LEN = np.float32(1e-12)
_EPS_H = np.float32(1e-7)
_PI = np.float32(np.pi)
_INV_PI = np.float32(1.0 / np.pi)
_TWO_PI = np.float32(2.0 * np.pi)
_P_LO = np.float32(0.1)
_P_HI = np.float32(0.9)
_LUM_R = np.float32(0.2126)
_LUM_G = np.float32(0.7152)
_LUM_B = np.float32(0.0722)


@_jit(inline=True)
def _max(a, b):
    """``np.maximum`` of two scalars (NaN propagates)."""
    return a if (a >= b or a != a) else b


@_jit(inline=True)
def _min(a, b):
    """``np.minimum`` of two scalars (NaN propagates)."""
    return a if (a <= b or a != a) else b


@_jit(inline=True)
def _basis(nx, ny, nz):
    """``sampling.orthonormal_basis`` of one unit normal: (tx, ty, tz, bx, by, bz)."""
    sign = _F1 if nz >= _F0 else -_F1
    a = -_F1 / (sign + nz)
    b_ = nx * ny * a
    return _F1 + sign * nx * nx * a, sign * b_, -sign * nx, b_, sign + ny * ny * a, -ny


@_jit(inline=True)
def _schlick(f0, m5):
    return f0 + (_F1 - f0) * m5


@_jit(inline=True)
def _m5(cos):
    m = _min(_max(_F1 - cos, _F0), _F1)
    m2 = m * m
    return m2 * m2 * m


@_jit(inline=True)
def _ggx_lambda(cos, alpha):
    c2 = _max(cos * cos, _EPS_LEN)
    tan2 = (_F1 - c2) / c2
    return _HALF * (np.sqrt(_F1 + alpha * alpha * tan2) - _F1)


@_jit(inline=True)
def _lobe_terms(wox, woy, woz, d0, d1, d2, f00, f01, f02, alpha):
    """``bsdf.GlossyLobes.__init__`` at one vertex.

    Returns (p_spec, diffuse_over_pi x3, lam_o, inv_4cos_o, pdf_spec_scale, p_diffuse_over_pi).
    """
    cos_o = _max(woz, _EPS_COS)
    m5 = _m5(cos_o)
    fo0 = _schlick(f00, m5)
    fo1 = _schlick(f01, m5)
    fo2 = _schlick(f02, m5)
    dw0 = d0 * (_F1 - fo0)
    dw1 = d1 * (_F1 - fo1)
    dw2 = d2 * (_F1 - fo2)
    spec = _LUM_R * fo0 + _LUM_G * fo1 + _LUM_B * fo2
    diff = _LUM_R * dw0 + _LUM_G * dw1 + _LUM_B * dw2
    total = spec + diff
    p = spec / total if total > _F0 else _F0
    if spec > _F0 and diff > _F0:
        p = _min(_max(p, _P_LO), _P_HI)
    lam_o = _ggx_lambda(cos_o, alpha)
    inv_4cos_o = _QUARTER / cos_o
    pdf_spec_scale = inv_4cos_o / (_F1 + lam_o)
    return (p, dw0 * _INV_PI, dw1 * _INV_PI, dw2 * _INV_PI, lam_o, inv_4cos_o, pdf_spec_scale,
            (_F1 - p) * _INV_PI)


@_jit(inline=True)
def _glossy_eval(wox, woy, woz, wix, wiy, wiz, f00, f01, f02, alpha, p_spec, dp0, dp1, dp2, lam_o,
                 inv_4cos_o, pdf_spec_scale, p_diffuse_over_pi):
    """``bsdf.GlossyLobes.eval`` at one vertex: (f_cos x3, pdf)."""
    up = wiz > _F0
    cos_i = _max(wiz, _EPS_COS)
    hx = wox + wix
    hy = woy + wiy
    hz = woz + wiz
    inv = _F1 / _max(np.sqrt(hx * hx + hy * hy + hz * hz), _EPS_LEN)
    hx *= inv
    hy *= inv
    hz *= inv
    a2 = alpha * alpha
    ch = _max(hz, _F0)
    c2 = ch * ch
    den = c2 * (a2 - _F1) + _F1
    d = a2 / (_PI * den * den)
    g2 = _F1 / (_F1 + lam_o + _ggx_lambda(cos_i, alpha))
    m5 = _m5(wix * hx + wiy * hy + wiz * hz)
    k = d * g2 * inv_4cos_o
    mask = _F1 if up else _F0
    fc0 = (_schlick(f00, m5) * k + dp0 * cos_i) * mask
    fc1 = (_schlick(f01, m5) * k + dp1 * cos_i) * mask
    fc2 = (_schlick(f02, m5) * k + dp2 * cos_i) * mask
    pdf = p_spec * pdf_spec_scale * d + p_diffuse_over_pi * cos_i
    return fc0, fc1, fc2, (pdf if up else _F0)


@_jit(inline=True)
def _power_heuristic(a, b):
    a2 = a * a
    den = a2 + b * b
    return a2 / den if den > _F0 else _F0


# ====================================================================== BSDF sampling
@_jit(inline=True)
def _vndf(wox, woy, woz, alpha, u0, u1):
    """``bsdf._vndf_sample`` at one vertex."""
    r = np.sqrt(u0)
    phi = _TWO_PI * u1
    return _vndf_disk(wox, woy, woz, alpha, r * np.cos(phi), r * np.sin(phi))


@_jit(inline=True)
def _vndf_disk(wox, woy, woz, alpha, p1, p2):
    """:func:`_vndf` from its point ``(p1, p2)`` on the unit disk (``sqrt(u0)`` times the cosine and sine of
    ``2 pi u1``: the cosine-weighted diffuse sample's first two coordinates, which a caller may share)."""
    vx = alpha * wox
    vy = alpha * woy
    vz = woz
    inv_len = _F1 / np.sqrt(vx * vx + vy * vy + vz * vz)
    vx, vy, vz = vx * inv_len, vy * inv_len, vz * inv_len
    lensq = vx * vx + vy * vy
    if lensq > _F0:
        inv = _F1 / np.sqrt(lensq)
        t1x = -vy * inv
        t1y = vx * inv
    else:
        t1x = _F1
        t1y = _F0
    t2x = -vz * t1y
    t2y = vz * t1x
    t2z = vx * t1y - vy * t1x
    s = _HALF * (_F1 + vz)
    p2 = (_F1 - s) * np.sqrt(_max(_F0, _F1 - p1 * p1)) + s * p2
    p3 = np.sqrt(_max(_F0, _F1 - p1 * p1 - p2 * p2))
    hx = alpha * (p1 * t1x + p2 * t2x + p3 * vx)
    hy = alpha * (p1 * t1y + p2 * t2y + p3 * vy)
    hz = _max(p2 * t2z + p3 * vz, _EPS_H)
    inv_h = _F1 / np.sqrt(hx * hx + hy * hy + hz * hz)
    return hx * inv_h, hy * inv_h, hz * inv_h


@_jit(inline=True)
def _advance_path(beta, prev_pdf, prev_ns, has_prev_ns, i, w0, w1, w2, ok, pdf, nx, ny, nz):
    """Path state after a scattering at vertex ``i``: throughput × weight (zeroed when not ``ok``), pdf, normal."""
    mask = _F1 if ok else _F0
    beta[0, i] = beta[0, i] * w0 * mask
    beta[1, i] = beta[1, i] * w1 * mask
    beta[2, i] = beta[2, i] * w2 * mask
    prev_pdf[i] = pdf
    if has_prev_ns:
        prev_ns[0, i] = nx
        prev_ns[1, i] = ny
        prev_ns[2, i] = nz


@_entry
@_jit
def scatter_opaque(glossy, ns, ng, directions, mat, diffuse_tab, f0_tab, alpha_tab, u_lobe, u0, u1,
                   beta, prev_pdf, prev_ns, has_prev_ns):
    """BSDF sampling at diffuse/glossy vertices (``scatter.scatter_diffuse`` / ``scatter_glossy``).

    Updates ``beta`` (3, n), ``prev_pdf`` (n,) and (``has_prev_ns``) ``prev_ns``
    (3, n) in place; returns the world directions (3, n) float32 and ``good`` (n,) bool.
    """
    n = ns.shape[1]
    out = np.zeros((3, n), dtype=np.float32)
    good = np.zeros(n, dtype=np.bool_)
    _scatter_opaque(glossy, ns, ng, directions, mat, diffuse_tab, f0_tab, alpha_tab, u_lobe, u0, u1, beta, prev_pdf,
                    prev_ns, has_prev_ns, out, good)
    return out, good


@_jit(nrt=False)
def _scatter_opaque(glossy, ns, ng, directions, mat, diffuse_tab, f0_tab, alpha_tab, u_lobe, u0, u1, beta, prev_pdf,
                    prev_ns, has_prev_ns, out, good):
    """:func:`scatter_opaque`'s loop, compiled without numba's runtime (``render/jit._jit``: no array is
    reference-counted; the tables handed to the inline helpers were, per element)."""
    n = ns.shape[1]
    for i in range(n):
        nx, ny, nz = ns[0, i], ns[1, i], ns[2, i]
        tx, ty, tz, bx, by, bz = _basis(nx, ny, nz)
        m = mat[i]
        d0, d1, d2 = diffuse_tab[0, m], diffuse_tab[1, m], diffuse_tab[2, m]
        a = u0[i]
        b = u1[i]
        r = np.sqrt(a)
        phi = _TWO_PI * b
        wix = r * np.cos(phi)
        wiy = r * np.sin(phi)
        wiz = np.sqrt(_max(_F0, _F1 - a))
        vx, vy, vz = -directions[0, i], -directions[1, i], -directions[2, i]
        wox = vx * tx + vy * ty + vz * tz
        woy = vx * bx + vy * by + vz * bz
        woz = vx * nx + vy * ny + vz * nz
        if glossy:
            f00, f01, f02, alpha = f0_tab[0, m], f0_tab[1, m], f0_tab[2, m], alpha_tab[m]
            p_spec, dp0, dp1, dp2, lam_o, inv4, pss, pdop = _lobe_terms(wox, woy, woz, d0, d1, d2, f00, f01, f02,
                                                                        alpha)
            if u_lobe[i] < p_spec:
                hx, hy, hz = _vndf(wox, woy, woz, alpha, a, b)
                k = _F2 * (wox * hx + woy * hy + woz * hz)
                wix = hx * k - wox
                wiy = hy * k - woy
                wiz = hz * k - woz
            fc0, fc1, fc2, pdf = _glossy_eval(wox, woy, woz, wix, wiy, wiz, f00, f01, f02, alpha, p_spec,
                                              dp0, dp1, dp2, lam_o, inv4, pss, pdop)
            ok = pdf > _F0
            inv_pdf = _F1 / (pdf if ok else _F1)
            w0, w1, w2 = fc0 * inv_pdf, fc1 * inv_pdf, fc2 * inv_pdf
        else:
            pdf = wiz * _INV_PI
            ok = pdf > _F0
            w0, w1, w2 = d0, d1, d2
        ox = tx * wix + bx * wiy + nx * wiz
        oy = ty * wix + by * wiy + ny * wiz
        oz = tz * wix + bz * wiy + nz * wiz
        ok = ok and (ox * ng[0, i] + oy * ng[1, i] + oz * ng[2, i] > _F0) and woz > _F0
        _advance_path(beta, prev_pdf, prev_ns, has_prev_ns, i, w0, w1, w2, ok, pdf, nx, ny, nz)
        out[0, i] = ox
        out[1, i] = oy
        out[2, i] = oz
        good[i] = ok


@_jit(inline=True)
def _dielectric(wox, woy, woz, nx, ny, nz, eta, u):
    """``bsdf.dielectric_sample`` at one vertex: (wi x3, scale, refracted)."""
    cos_i = _min(_max(wox * nx + woy * ny + woz * nz, _EPS_COS), _F1)
    sin2_t = (_F1 - cos_i * cos_i) / (eta * eta)
    tir = sin2_t >= _F1
    cos_t = np.sqrt(_max(_F0, _F1 - sin2_t))
    r_par = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    f = _HALF * (r_par * r_par + r_perp * r_perp)
    refl = _F1 if tir else f
    refracted = u >= refl
    inv_eta = _F1 / eta
    k = cos_i * inv_eta - cos_t if refracted else _F2 * cos_i
    a = -inv_eta if refracted else -_F1
    wx = wox * a + nx * k
    wy = woy * a + ny * k
    wz = woz * a + nz * k
    inv = _F1 / np.sqrt(wx * wx + wy * wy + wz * wz)
    return wx * inv, wy * inv, wz * inv, (inv_eta * inv_eta if refracted else _F1), refracted


@_entry
@_jit
def scatter_dielectric(ns, ng, front, directions, mat, ior_tab, u, beta, prev_pdf, prev_ns, has_prev_ns,
                       eta_scale, has_eta_scale):
    """Smooth dielectric vertices (``scatter.scatter_dielectric``): updates the path state in place.

    Returns the next directions (3, n) float32, ``alive`` (n,) bool and ``side`` (n,) float32.
    """
    n = ns.shape[1]
    out = np.zeros((3, n), dtype=np.float32)
    alive = np.zeros(n, dtype=np.bool_)
    side_out = np.zeros(n, dtype=np.float32)
    _scatter_dielectric(ns, ng, front, directions, mat, ior_tab, u, beta, prev_pdf, prev_ns, has_prev_ns, eta_scale,
                        has_eta_scale, out, alive, side_out)
    return out, alive, side_out


@_jit(nrt=False)
def _scatter_dielectric(ns, ng, front, directions, mat, ior_tab, u, beta, prev_pdf, prev_ns, has_prev_ns, eta_scale,
                        has_eta_scale, out, alive, side_out):
    """:func:`scatter_dielectric`'s loop, compiled without numba's runtime (``render/jit._jit``: no array is
    reference-counted; the tables handed to the inline helpers were, per element)."""
    n = ns.shape[1]
    for i in range(n):
        ior = ior_tab[mat[i]]
        eta = ior if front[i] else _F1 / ior
        wox, woy, woz = -directions[0, i], -directions[1, i], -directions[2, i]
        nx, ny, nz = ns[0, i], ns[1, i], ns[2, i]
        gx, gy, gz = ng[0, i], ng[1, i], ng[2, i]
        wx, wy, wz, scale, refracted = _dielectric(wox, woy, woz, nx, ny, nz, eta, u[i])
        side = wx * gx + wy * gy + wz * gz
        if (side >= _F0) if refracted else (side <= _F0):
            wx, wy, wz, scale, refracted = _dielectric(wox, woy, woz, gx, gy, gz, eta, u[i])
            side = wx * gx + wy * gy + wz * gz
        ok = (side < _F0) if refracted else (side > _F0)
        _advance_path(beta, prev_pdf, prev_ns, has_prev_ns, i, scale, scale, scale, ok, _F0, nx, ny, nz)
        if has_eta_scale and refracted:
            eta_scale[i] = eta_scale[i] * (eta * eta)
        out[0, i] = wx
        out[1, i] = wy
        out[2, i] = wz
        alive[i] = ok
        side_out[i] = _F1 if side >= _F0 else -_F1


# ====================================================================== per-hit BSDF parameters
_KIND_LAMBERT, _KIND_GLOSSY, _KIND_GLASS = 0, 1, 2


@_jit(inline=True)
def _clip01(x):
    return _min(_max(x, _F0), _F1)


@_jit(inline=True)
def _derive_one(b0, b1, b2, s0, s1, s2, e0, e1, e2, spec, metallic, roughness, ior, clearcoat, clearcoat_roughness,
                glass, alpha_min):
    """One column of :func:`derive_columns` from its inputs (float32; ``glass``: a glass column): (kind int8,
    diffuse 0-2, f0 0-2, emission 0-2, alpha, eta, coat, coat_alpha)."""
    e = ior if ior > _F0 else np.float32(1.5)
    alpha = _max(roughness * roughness, alpha_min)
    coat_alpha = _max(clearcoat_roughness * clearcoat_roughness, alpha_min)
    metal = _clip01(metallic)
    g = (e - _F1) / (e + _F1)
    f0d = g * g
    b0, b1, b2 = _clip01(b0), _clip01(b1), _clip01(b2)
    em0, em1, em2 = _max(e0, _F0), _max(e1, _F0), _max(e2, _F0)
    d0 = d1 = d2 = f00 = f01 = f02 = _F0
    if not glass:
        if spec:
            f00, f01, f02 = _clip01(s0), _clip01(s1), _clip01(s2)
            d0, d1, d2 = b0, b1, b2
        else:
            f00 = (_F1 - metal) * f0d + metal * b0
            f01 = (_F1 - metal) * f0d + metal * b1
            f02 = (_F1 - metal) * f0d + metal * b2
            d0, d1, d2 = (_F1 - metal) * b0, (_F1 - metal) * b1, (_F1 - metal) * b2
    positive = f00 > _F0 or f01 > _F0 or f02 > _F0
    k = _clip01(clearcoat) if not glass else _F0
    if glass:
        kind = np.int8(_KIND_GLASS)
    elif positive or k > _F0:
        kind = np.int8(_KIND_GLOSSY)
    else:
        kind = np.int8(_KIND_LAMBERT)
    return kind, d0, d1, d2, f00, f01, f02, em0, em1, em2, alpha, e, k, coat_alpha


@_jit
def derive_columns(base, specular, emissive, specular_workflow, metallic, roughness, ior, clearcoat,
                   clearcoat_roughness, kind, alpha_min, head, rows, per_hit):
    """``bsdf.derive`` in float32, one column at a time (the textured hits' BSDF table): (kind int8, diffuse,
    f0, emission (3, h + n), alpha, eta, coat, coat_alpha (h + n,)) float32, the same numbers as numpy's.

    ``kind`` (n,) marks glass columns (``KIND_GLASS``); ``alpha_min`` float32 is ``bsdf.ALPHA_MIN``.
    ``head`` = (kind, diffuse, f0, emission, alpha, ior, coat, coat_alpha) of ``h`` columns copied first
    (the frame's own rows, ``shading._appended``'s layout; h = 0: none). Input ``f`` (in the order of the
    arguments, ``base`` .. ``clearcoat_roughness``) is read per hit (column ``j``) where ``per_hit[f]``, else
    per material (column ``rows[j]``: an input no connection drives is never gathered per hit).
    """
    n = kind.shape[0]
    h0 = head[4].shape[0]
    out_kind = np.zeros(h0 + n, dtype=np.int8)
    diffuse = np.zeros((3, h0 + n), dtype=np.float32)
    f0 = np.zeros((3, h0 + n), dtype=np.float32)
    emission = np.zeros((3, h0 + n), dtype=np.float32)
    alpha = np.zeros(h0 + n, dtype=np.float32)
    eta = np.zeros(h0 + n, dtype=np.float32)
    coat = np.zeros(h0 + n, dtype=np.float32)
    coat_alpha = np.zeros(h0 + n, dtype=np.float32)
    for i in range(h0):
        out_kind[i] = head[0][i]
        for c in range(3):
            diffuse[c, i] = head[1][c, i]
            f0[c, i] = head[2][c, i]
            emission[c, i] = head[3][c, i]
        alpha[i] = head[4][i]
        eta[i] = head[5][i]
        coat[i] = head[6][i]
        coat_alpha[i] = head[7][i]
    for j in range(n):
        o = h0 + j
        row = rows[j]
        i0 = j if per_hit[0] else row
        i1 = j if per_hit[1] else row
        i2 = j if per_hit[2] else row
        i3 = j if per_hit[3] else row
        i4 = j if per_hit[4] else row
        i5 = j if per_hit[5] else row
        i6 = j if per_hit[6] else row
        i7 = j if per_hit[7] else row
        i8 = j if per_hit[8] else row
        (out_kind[o], diffuse[0, o], diffuse[1, o], diffuse[2, o], f0[0, o], f0[1, o], f0[2, o], emission[0, o],
         emission[1, o], emission[2, o], alpha[o], eta[o], coat[o], coat_alpha[o]) = _derive_one(
            base[0, i0], base[1, i0], base[2, i0], specular[0, i1], specular[1, i1], specular[2, i1],
            emissive[0, i2], emissive[1, i2], emissive[2, i2], specular_workflow[i3], metallic[i4], roughness[i5],
            ior[i6], clearcoat[i7], clearcoat_roughness[i8], kind[j] == _KIND_GLASS, alpha_min)
    return out_kind, diffuse, f0, emission, alpha, eta, coat, coat_alpha
