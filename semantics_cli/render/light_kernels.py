"""Compiled light kernels (numba, through ``jit._jit``): light choice, sampling and NEE, domes, spheres.

Split out of :mod:`semantics_cli.render.kernels` (which re-exports every public kernel and the ``LIGHT_*``
constants, so ``lights.py`` and ``scatter.py`` keep reading them there): next-event estimation of every light
kind (a textured dome's luminance sampling included), a textured dome seen by escaped rays, the sphere
lights' crossing pre-test. The numpy reference is ``lights.py`` / ``scatter.py`` / ``environment.py``.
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
)
from semantics_cli.render.jit import _entry, _jit


@_jit(inline=True)
def _shading_frame(glossy, nx, ny, nz, dx, dy, dz, m, diffuse_tab, f0_tab, alpha_tab):
    """What NEE and BSDF sampling share at one vertex: the tangent frame about ``ns``, ``wo`` in it, the diffuse
    colour and (glossy) the lobes' terms (``bsdf_kernels._lobe_terms``; zeros for Lambert)."""
    tx, ty, tz, bx, by, bz = _basis(nx, ny, nz)
    vx, vy, vz = -dx, -dy, -dz
    wox = vx * tx + vy * ty + vz * tz
    woy = vx * bx + vy * by + vz * bz
    woz = vx * nx + vy * ny + vz * nz
    d0, d1, d2 = diffuse_tab[0, m], diffuse_tab[1, m], diffuse_tab[2, m]
    if glossy:
        f00, f01, f02, alpha = f0_tab[0, m], f0_tab[1, m], f0_tab[2, m], alpha_tab[m]
        lobes = _lobe_terms(wox, woy, woz, d0, d1, d2, f00, f01, f02, alpha)
    else:
        f00 = f01 = f02 = alpha = _F0
        lobes = (_F0, _F0, _F0, _F0, _F0, _F0, _F0, _F0)
    return (tx, ty, tz, bx, by, bz, wox, woy, woz, d0, d1, d2, f00, f01, f02, alpha), lobes


@_jit(inline=True)
def _nee_contribution(glossy, frame, lobes, nx, ny, nz, gx, gy, gz, b0, b1, b2, lx, ly, lz, le0, le1, le2, pl,
                      inv_sel):
    """:func:`_nee_vertex` from the vertex's :func:`_shading_frame`: (contribution x3, sends a shadow ray)."""
    tx, ty, tz, bx, by, bz, wox, woy, woz, d0, d1, d2, f00, f01, f02, alpha = frame
    wix = lx * tx + ly * ty + lz * tz
    wiy = lx * bx + ly * by + lz * bz
    wiz = lx * nx + ly * ny + lz * nz
    if glossy:
        p_spec, dp0, dp1, dp2, lam_o, inv4, pss, pdop = lobes
        fc0, fc1, fc2, pdf_b = _glossy_eval(wox, woy, woz, wix, wiy, wiz, f00, f01, f02, alpha, p_spec,
                                            dp0, dp1, dp2, lam_o, inv4, pss, pdop)
    else:
        pdf_b = _max(wiz, _F0) * _INV_PI
        fc0, fc1, fc2 = d0 * pdf_b, d1 * pdf_b, d2 * pdf_b
    w = _power_heuristic(pl, pdf_b) if pl > _F0 else _F1
    w = w * inv_sel
    c0 = b0 * fc0 * le0 * w
    c1 = b1 * fc1 * le1 * w
    c2 = b2 * fc2 * le2 * w
    ok = (lx * gx + ly * gy + lz * gz > _F0) and woz > _F0 and _max(_max(c0, c1), c2) > _F0
    return c0, c1, c2, ok


@_jit(inline=True)
def _nee_vertex(glossy, nx, ny, nz, gx, gy, gz, dx, dy, dz, m, diffuse_tab, f0_tab, alpha_tab, b0, b1, b2,
                lx, ly, lz, le0, le1, le2, pl, inv_sel):
    """One vertex of ``scatter.sample_light`` after the light's ``sample``: (contribution x3, sends a shadow ray)."""
    frame, lobes = _shading_frame(glossy, nx, ny, nz, dx, dy, dz, m, diffuse_tab, f0_tab, alpha_tab)
    return _nee_contribution(glossy, frame, lobes, nx, ny, nz, gx, gy, gz, b0, b1, b2, lx, ly, lz, le0, le1, le2,
                             pl, inv_sel)


# ---------------------------------------------------------------------- lights
#: Light kinds of :func:`nee_lights` (``lights._Light.kernel_params``).
LIGHT_DISTANT, LIGHT_POINT, LIGHT_SPHERE, LIGHT_RECT, LIGHT_DISK, LIGHT_DOME, LIGHT_ENV = range(7)
#: Lengths of a light's float64 and float32 parameter rows.
LIGHT_F64, LIGHT_F32 = 16, 20
_TWO_PI64 = 2.0 * np.pi
_TINY64 = 1e-300


@_jit(inline=True)
def _rect_or_disk(rect, u0, u1):
    """A rect or disk light's sample in its own plane, float64: ``u - 0.5`` for a rect, else
    ``sampling.concentric_disk`` of the unit disk (Shirley-Chiu)."""
    if rect:
        return np.float64(u0) - 0.5, np.float64(u1) - 0.5
    ca = 2.0 * np.float64(u0) - 1.0
    cb = 2.0 * np.float64(u1) - 1.0
    first = abs(ca) > abs(cb)
    r = ca if first else cb
    if ca == 0.0 and cb == 0.0:
        phi = 0.0
    elif first:
        phi = (np.pi / 4.0) * (cb / ca)
    else:
        phi = (np.pi / 2.0) - (np.pi / 4.0) * (ca / cb)
    return r * np.cos(phi), r * np.sin(phi)


@_jit(inline=True)
def _cone_local(u0, u1, omc_max):
    """``sampling.uniform_cone`` of one sample (float32)."""
    omc = u0 * omc_max
    sin_t = np.sqrt(_max(_F0, omc * (_F2 - omc)))
    phi = _TWO_PI * u1
    return sin_t * np.cos(phi), sin_t * np.sin(phi), _F1 - omc


@_jit(inline=True)
def _light_sample(kind, tab64, tab32, j, px, py, pz, nx, ny, nz, u0, u1, env):
    """Light ``j``'s ``sample`` at one point (rows ``j`` of its parameter tables): (wi x3 float32, dist float64,
                                              le x3 float32, pdf float32).

    ``env``: the textured dome's arrays (:func:`_env_sample`; empty without one).
    """
    inf = np.inf
    if kind == LIGHT_ENV:
        wx, wy, wz, le0, le1, le2, pdf = _env_sample(tab64[j], tab32[j, 0] > _F0, env, u0, u1)
        return wx, wy, wz, inf, le0, le1, le2, pdf
    if kind == LIGHT_DISTANT:
        if tab32[j, 0] > _F0:
            l0, l1, l2 = _cone_local(u0, u1, tab32[j, 1])
            wx = tab32[j, 2] * l0 + tab32[j, 5] * l1 + tab32[j, 8] * l2
            wy = tab32[j, 3] * l0 + tab32[j, 6] * l1 + tab32[j, 9] * l2
            wz = tab32[j, 4] * l0 + tab32[j, 7] * l1 + tab32[j, 10] * l2
        else:
            wx, wy, wz = tab32[j, 11], tab32[j, 12], tab32[j, 13]
        return wx, wy, wz, inf, tab32[j, 14], tab32[j, 15], tab32[j, 16], _F0
    if kind == LIGHT_POINT:
        vx = tab64[j, 0] - np.float64(px)
        vy = tab64[j, 1] - np.float64(py)
        vz = tab64[j, 2] - np.float64(pz)
        d2 = max(vx * vx + vy * vy + vz * vz, _TINY64)
        dist = np.sqrt(d2)
        k = np.float32(1.0 / d2)
        return (np.float32(vx / dist), np.float32(vy / dist), np.float32(vz / dist), dist,
                tab32[j, 14] * k, tab32[j, 15] * k, tab32[j, 16] * k, _F0)
    if kind == LIGHT_SPHERE:
        vx = tab32[j, 0] - px
        vy = tab32[j, 1] - py
        vz = tab32[j, 2] - pz
        d2 = np.float64(vx * vx + vy * vy + vz * vz)
        r2 = tab64[j, 0] * tab64[j, 0]
        outside = d2 > r2
        safe_d2 = d2 if outside else 1.0
        d = np.sqrt(safe_d2)
        k = np.float32(1.0 / d)
        w0, w1, w2 = vx * k, vy * k, vz * k
        sin2 = min(1.0, r2 / safe_d2)
        omc = sin2 / (1.0 + np.sqrt(max(0.0, 1.0 - sin2)))
        l0, l1, l2 = _cone_local(u0, u1, np.float32(omc))
        tx, ty, tz, bx, by, bz = _basis(w0, w1, w2)
        wx = tx * l0 + bx * l1 + w0 * l2
        wy = ty * l0 + by * l1 + w1 * l2
        wz = tz * l0 + bz * l1 + w2 * l2
        omc_t = np.float64(u0) * omc
        cos_t = 1.0 - omc_t
        disc = r2 - safe_d2 * (omc_t * (2.0 - omc_t))
        dist = d * cos_t - np.sqrt(max(disc, 0.0))
        if not outside:
            return wx, wy, wz, 0.0, tab32[j, 14] * _F0, tab32[j, 15] * _F0, tab32[j, 16] * _F0, _F0
        e = np.float32(_TWO_PI64 * omc)
        pdf = np.float32(1.0 / (_TWO_PI64 * max(omc, _TINY64)))
        return wx, wy, wz, dist, tab32[j, 14] * e, tab32[j, 15] * e, tab32[j, 16] * e, pdf
    if kind == LIGHT_RECT or kind == LIGHT_DISK:
        a, b = _rect_or_disk(kind == LIGHT_RECT, u0, u1)
        vx = tab64[j, 3] * a + tab64[j, 6] * b + tab64[j, 0] - np.float64(px)
        vy = tab64[j, 4] * a + tab64[j, 7] * b + tab64[j, 1] - np.float64(py)
        vz = tab64[j, 5] * a + tab64[j, 8] * b + tab64[j, 2] - np.float64(pz)
        d2 = max(vx * vx + vy * vy + vz * vz, _TINY64)
        dist = np.sqrt(d2)
        vx, vy, vz = vx / dist, vy / dist, vz / dist
        cos_l = vx * tab64[j, 9] + vy * tab64[j, 10] + vz * tab64[j, 11]
        ok = cos_l > 0
        pdf = d2 / (tab64[j, 12] * (cos_l if ok else 1.0))
        k = np.float32(1.0 / pdf) if ok else _F0
        return (np.float32(vx), np.float32(vy), np.float32(vz), dist, tab32[j, 14] * k, tab32[j, 15] * k, tab32[j,
                16] * k,
                np.float32(pdf) if ok else _F0)
    # dome: cosine-weighted about the shading normal
    r = np.sqrt(u0)
    phi = _TWO_PI * u1
    l0 = r * np.cos(phi)
    l1 = r * np.sin(phi)
    l2 = np.sqrt(_max(_F0, _F1 - u0))
    tx, ty, tz, bx, by, bz = _basis(nx, ny, nz)
    wx = tx * l0 + bx * l1 + nx * l2
    wy = ty * l0 + by * l1 + ny * l2
    wz = tz * l0 + bz * l1 + nz * l2
    if l2 > _F0:
        pdf = l2 * _INV_PI
        k = _F1 / pdf
    else:
        pdf = _F0
        k = _F0
    return wx, wy, wz, inf, tab32[j, 14] * k, tab32[j, 15] * k, tab32[j, 16] * k, pdf


@_entry
@_jit
def nee_lights(glossy, p, ns, ng, offset, directions, mat, diffuse_tab, f0_tab, alpha_tab, beta, lu0, lu1, u_select,
               kinds, f64, f32, cdf, select32, inv_select, shorten, env):
    """``scatter.sample_light`` whole: choose a light, sample it, weight the contribution, make the shadow rays.

    ``env`` is ``lights.LightTable.env_kernel_tables()`` (the textured dome's arrays, empty without one).

    Returns the shadow rays of the vertices that can add light: ``rows`` (m,)
    int64 (ascending), ``origins`` (3, m) float32, ``directions`` (3, m)
    float32, ``tmax`` (m,) float64, ``contribution`` (3, m) float32.
    """
    n = p.shape[1]
    rows = np.zeros(n, dtype=np.int64)
    org = np.zeros((3, n), dtype=np.float32)
    wis = np.zeros((3, n), dtype=np.float32)
    tmax = np.zeros(n, dtype=np.float64)
    con = np.zeros((3, n), dtype=np.float32)
    m = _nee_lights(glossy, p, ns, ng, offset, directions, mat, diffuse_tab, f0_tab, alpha_tab, beta, lu0, lu1,
                    u_select, kinds, f64, f32, cdf, select32, inv_select, shorten, env, rows, org, wis, tmax, con)
    return rows[:m], org[:, :m], wis[:, :m], tmax[:m], con[:, :m]


@_jit(nrt=False)
def _nee_lights(glossy, p, ns, ng, offset, directions, mat, diffuse_tab, f0_tab, alpha_tab, beta, lu0, lu1, u_select,
                kinds, f64, f32, cdf, select32, inv_select, shorten, env, rows, org, wis, tmax, con):
    """:func:`nee_lights`'s loop, compiled without numba's runtime (``render/jit._jit``: no array is
    reference-counted; the tables handed to the inline helpers were, per element)."""
    n = p.shape[1]
    count = kinds.shape[0]
    m = 0
    for i in range(n):
        j = 0
        if count > 1:
            u = np.float64(u_select[i])
            while j < count and cdf[j] <= u:
                j += 1
            if j > count - 1:
                j = count - 1
        px, py, pz = p[0, i], p[1, i], p[2, i]
        nx, ny, nz = ns[0, i], ns[1, i], ns[2, i]
        wx, wy, wz, dist, le0, le1, le2, pdf = _light_sample(kinds[j], f64, f32, j, px, py, pz, nx, ny, nz,
                                                              lu0[i], lu1[i], env)
        gx, gy, gz = ng[0, i], ng[1, i], ng[2, i]
        c0, c1, c2, ok = _nee_vertex(
            glossy, nx, ny, nz, gx, gy, gz, directions[0, i], directions[1, i], directions[2, i], mat[i],
            diffuse_tab, f0_tab, alpha_tab, beta[0, i], beta[1, i], beta[2, i], wx, wy, wz, le0, le1, le2,
            pdf * select32[j], inv_select[j])
        if ok:
            rows[m] = i
            o = offset[i]
            org[0, m] = px + gx * o
            org[1, m] = py + gy * o
            org[2, m] = pz + gz * o
            wis[0, m] = wx
            wis[1, m] = wy
            wis[2, m] = wz
            tmax[m] = dist * shorten if np.isfinite(dist) else np.inf
            con[0, m] = c0
            con[1, m] = c1
            con[2, m] = c2
            m += 1
    return m


# ---------------------------------------------------------------------- textured dome
# ``environment.EnvironmentMap`` one direction at a time. ``env`` = (pixels (h*w, 3) float32, marginal (h+1,)
# float64, conditional (h*(w+1),) float64, pdf_uv (h*w,) float32, radiance (3,) float32, dims (2,) int64 h, w);
# a light row holds the dome frame ``Q`` (float64 [0:9], row-major) and the uniform flag (float32 [0]).
_PI64 = np.pi
_TWO_PI2_64 = 2.0 * np.pi * np.pi
_INV_4PI32 = np.float32(1.0 / (4.0 * np.pi))
_FOUR_PI32 = np.float32(4.0 * np.pi)


@_jit(inline=True)
def _env_uv(q, x, y, z):
    """``environment.direction_to_uv`` of one world direction: (u, v, sin theta) float64."""
    lx = q[0] * x + q[3] * y + q[6] * z
    ly = q[1] * x + q[4] * y + q[7] * z
    lz = q[2] * x + q[5] * y + q[8] * z
    length = np.sqrt(lx * lx + ly * ly + lz * lz)
    if not length > 0.0:
        length = 1.0
    lx, ly, lz = lx / length, ly / length, lz / length
    v = np.arccos(min(max(ly, -1.0), 1.0)) / _PI64
    u = 0.5 - np.arctan2(lx, lz) / (2.0 * _PI64)
    if u >= 1.0:
        u -= 1.0
    return u, v, np.sqrt(lx * lx + lz * lz)


@_jit(inline=True)
def _env_lookup(env, u, v):
    """``environment.lookup`` (bilinear, u wraps, v clamped) times the radiance: (r, g, b) float32."""
    pixels, radiance, dims = env[0], env[4], env[5]
    h, w = dims[0], dims[1]
    s = u * w - 0.5
    t = v * h - 0.5
    c0f = np.floor(s)
    r0f = np.floor(t)
    fs = np.float32(s - c0f)
    ft = np.float32(t - r0f)
    c0 = np.int64(c0f) % w
    c1 = (c0 + 1) % w
    r0 = np.int64(r0f)
    r1 = min(max(r0 + 1, 0), h - 1)
    r0 = min(max(r0, 0), h - 1)
    a, b, c, d = r0 * w + c0, r0 * w + c1, r1 * w + c0, r1 * w + c1
    out0 = _bilerp(pixels[a, 0], pixels[b, 0], pixels[c, 0], pixels[d, 0], fs, ft) * radiance[0]
    out1 = _bilerp(pixels[a, 1], pixels[b, 1], pixels[c, 1], pixels[d, 1], fs, ft) * radiance[1]
    out2 = _bilerp(pixels[a, 2], pixels[b, 2], pixels[c, 2], pixels[d, 2], fs, ft) * radiance[2]
    return out0, out1, out2


@_jit(inline=True)
def _bilerp(a, b, c, d, fs, ft):
    top = a + (b - a) * fs
    bottom = c + (d - c) * fs
    return top + (bottom - top) * ft


@_jit(inline=True)
def _search_right(arr, lo, hi, x):
    """``np.searchsorted(arr[lo:hi], x, side="right") + lo``: the first index in [lo, hi) whose value exceeds x."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if arr[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@_jit(inline=True)
def _env_pdf(env, u, v, sin_t):
    """Solid-angle density (float32) of the luminance sampling at image coordinates ``u``, ``v``."""
    pdf_uv, dims = env[3], env[5]
    h, w = dims[0], dims[1]
    r = min(np.int64(v * h), h - 1)
    c = min(np.int64(u * w), w - 1)
    if not sin_t > 0.0:
        return _F0
    return np.float32(np.float64(pdf_uv[r * w + c]) / (_TWO_PI2_64 * sin_t))


@_jit(inline=True)
def _env_sample(q, uniform, env, u0, u1):
    """``EnvironmentMap.sample`` of one pair: (wi x3, le/pdf x3, pdf) float32."""
    if uniform:
        z = 1.0 - 2.0 * np.float64(u0)
        r = np.sqrt(max(0.0, 1.0 - z * z))
        phi = 2.0 * _PI64 * np.float64(u1)
        x, y = r * np.cos(phi), r * np.sin(phi)
        u, v, _ = _env_uv(q, x, y, z)
        le0, le1, le2 = _env_lookup(env, u, v)
        return (np.float32(x), np.float32(y), np.float32(z), le0 * _FOUR_PI32, le1 * _FOUR_PI32, le2 * _FOUR_PI32,
                _INV_4PI32)
    marginal, conditional, pdf_uv, dims = env[1], env[2], env[3], env[5]
    h, w = dims[0], dims[1]
    a = np.float64(u0)
    b = np.float64(u1)
    row = min(max(_search_right(marginal, 0, h + 1, a) - 1, 0), h - 1)
    lo, hi = marginal[row], marginal[row + 1]
    frac = (a - lo) / (hi - lo if hi > lo else 1.0)
    v = (row + min(max(frac, 0.0), 1.0)) / h
    start = row * (w + 1)
    k = _search_right(conditional, start, start + w + 1, b + row) - 1
    col = min(max(k - start, 0), w - 1)
    lo, hi = conditional[start + col] - row, conditional[start + col + 1] - row
    frac = (b - lo) / (hi - lo if hi > lo else 1.0)
    u = (col + min(max(frac, 0.0), 1.0)) / w
    theta = _PI64 * v
    lon = _PI64 - 2.0 * _PI64 * u
    sin_t = np.sin(theta)
    lx, ly, lz = sin_t * np.sin(lon), np.cos(theta), sin_t * np.cos(lon)
    wx = np.float32(q[0] * lx + q[1] * ly + q[2] * lz)
    wy = np.float32(q[3] * lx + q[4] * ly + q[5] * lz)
    wz = np.float32(q[6] * lx + q[7] * ly + q[8] * lz)
    p_uv = np.float64(pdf_uv[row * w + col])
    if not (sin_t > 0.0 and p_uv > 0.0):
        return wx, wy, wz, _F0, _F0, _F0, _F0
    pdf = p_uv / (_TWO_PI2_64 * sin_t)
    le0, le1, le2 = _env_lookup(env, u, v)
    inv = np.float32(1.0 / pdf)
    return wx, wy, wz, le0 * inv, le1 * inv, le2 * inv, np.float32(pdf)


@_entry
@_jit
def env_escaped(directions, q, uniform, env):
    """The textured dome seen along ``directions`` (3, n): radiance (3, n) float32 and the solid-angle pdf (n,)
    float32 of its light sampling (``EnvironmentMap.emitted`` and ``pdf``, for ``path.handle_escaped``)."""
    n = directions.shape[1]
    out = np.zeros((3, n), dtype=np.float32)
    pdf = np.zeros(n, dtype=np.float32)
    for i in range(n):
        u, v, sin_t = _env_uv(q, np.float64(directions[0, i]), np.float64(directions[1, i]),
                              np.float64(directions[2, i]))
        out[0, i], out[1, i], out[2, i] = _env_lookup(env, u, v)
        pdf[i] = _INV_4PI32 if uniform else _env_pdf(env, u, v, sin_t)
    return out, pdf


@_jit
def sphere_candidates(o, d, c0, c1, c2, r2):
    """``lights.SphereLight.intersect``'s float32 pre-test in one pass: the rays ``o`` (3, n), ``d`` (3, n) that
    may cross the sphere (centre ``c0..c2`` float32, ``r2`` float32 squared radius), as (m,) int64 ascending."""
    n = o.shape[1]
    out = np.zeros(n, dtype=np.int64)
    m = 0
    for i in range(n):
        ox = o[0, i] - c0
        oy = o[1, i] - c1
        oz = o[2, i] - c2
        b = ox * d[0, i] + oy * d[1, i] + oz * d[2, i]
        cc = ox * ox + oy * oy + oz * oz
        if b < _SPHERE_TOWARD * np.sqrt(cc) and b * b - cc + r2 > _SPHERE_MARGIN * cc:
            out[m] = i
            m += 1
    return out[:m]


_SPHERE_TOWARD = np.float32(1e-6)
_SPHERE_MARGIN = np.float32(-1e-5)
