"""Compiled kernels for the path tracer's hot loops (numba), chosen once per process.

The renderer's reference implementation is numpy, in the stage modules
(``sampling.py``, ``surface.py``, ``scatter.py``, ...). Where numpy spends
its time on many small whole-array passes and temporaries, this module offers
the same computation as one fused loop per element, compiled by numba when it
is installed (``pip install scenesem[jit]``). The stages ask :data:`ACTIVE`
and call the kernel or keep their numpy code; nothing else imports numba.

``SCENESEM_KERNELS`` selects the implementation when this module is first
imported (worker processes inherit it):

* ``auto`` (default): numba when it can be imported, else numpy;
* ``numba``: numba, and an error when it cannot be imported;
* ``numpy``: the reference, even with numba installed (numba is still imported
  then, so the tests can compare both in one process).

The kernels: the sampler's Sobol and hashed pairs; the camera paths (keys,
filter offsets, perspective rays); the Embree hand-over (ray rows, merged
hits); the compaction to the hits fused with the surface interactions; light
choice, light sampling and NEE of every light kind (a textured dome's luminance
sampling included), the sphere lights' crossing test, a textured dome seen by
escaped rays; BSDF sampling of the diffuse, glossy and dielectric kinds; the
next bounce's rays.

What stays the same: integer arithmetic (the sampler's hashes and Sobol
points, gathers, compaction) is bit-identical to numpy. Float32 arithmetic is
written in numpy's order (no fused multiply-add, no fast-math), so it matches
too, except where a kernel calls ``sin``/``cos`` (numpy's own SIMD float32
versions and the C library's differ by an ulp or so): the warps that use them
agree to a few float32 ulps and whole renders to float32 rounding, not bit for
bit (``tests/test_render_kernels.py`` states the measured differences). Either
way a render is a pure function of its seed: byte-identical for any worker count.

Compiled code is cached next to this file (``__pycache__``), or in numba's
per-user cache directory when the installation is read-only; without any
writable cache the kernels compile in every process. Compiling all of them
takes some 15-25 s on the first render of a machine (2-core AMD EPYC), loading
them from the cache about 0.4 s per process.
"""

from __future__ import annotations

import os

import numpy as np

from semantics_cli.errors import RenderError

#: Environment variable choosing the kernels: ``auto``, ``numba`` or ``numpy``.
ENV = "SCENESEM_KERNELS"
CHOICES = ("auto", "numba", "numpy")


def _select() -> tuple[str, object]:
    """(backend name, the numba module or None); numba is imported whenever it can be (the tests compare both)."""
    choice = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if choice not in CHOICES:
        raise RenderError(f"{ENV}={choice!r}: expected one of {', '.join(CHOICES)}")
    try:
        import numba
    except ImportError as exc:
        if choice == "numba":
            raise RenderError(f"{ENV}=numba but numba cannot be imported ({exc}): pip install 'scenesem[jit]'") from exc
        return "numpy", None
    return ("numpy" if choice == "numpy" else "numba"), numba


#: ``"numba"`` or ``"numpy"``: the implementation this process uses.
BACKEND, _numba = _select()
#: True when the stages call the compiled kernels (tests may switch it; worker processes read ``SCENESEM_KERNELS``).
ACTIVE = BACKEND == "numba"
#: True when the kernels below are compiled (numba is installed), whichever implementation is active.
COMPILED = _numba is not None


def _jit(fn=None, *, inline: bool = False):
    """``numba.njit`` with the on-disk cache when some cache directory is writable.

    ``inline``: numba inlines the function into its callers' code before LLVM sees it (what lets a loop
    around the sampler's integer hashing vectorise).
    """
    if fn is None:
        return lambda f: _jit(f, inline=inline)
    if _numba is None:
        return fn
    options = {"nogil": True, "error_model": "numpy", "inline": "always" if inline else "never"}
    try:
        return _numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # no writable cache location: compile per process
        return _numba.njit(cache=False, **options)(fn)


def _entry(dispatcher):
    """A kernel called from Python with views as well as whole arrays, compiled once for any memory layout.

    numba compiles one version per argument type, and a C-contiguous array and a strided view of one are
    different types: a kernel meeting both (the material kinds' column slices) would compile twice, the second
    time in the middle of some render. The first call compiles it with every array argument typed as any
    layout, then compiling stops and later calls convert to that signature (one that cannot, a read-only
    array say, compiles its own version).
    """
    if _numba is None:
        return dispatcher
    from numba.core import types

    def call(*args):
        if not dispatcher.signatures:
            sig = tuple(t.copy(layout="A") if isinstance(t, types.Array) else t
                        for t in (_numba.typeof(a) for a in args))
            dispatcher.compile(sig)
            dispatcher.disable_compile()
        try:
            return dispatcher(*args)
        except TypeError:  # no conversion to the compiled signature: compile this one too
            dispatcher.disable_compile(False)
            return dispatcher(*args)

    call.__name__ = call.__qualname__ = dispatcher.py_func.__name__
    call.__doc__ = dispatcher.py_func.__doc__
    call.dispatcher = dispatcher
    return call


_U64 = np.uint64
_M32 = np.uint64(0xFFFFFFFF)
_INV_2_24 = np.float32(1.0 / (1 << 24))


# ====================================================================== sampler
@_jit(inline=True)
def _mix32(x):
    """lowbias32 of a 32-bit value held in a uint64."""
    x ^= x >> _U64(16)
    x = (x * _U64(0x7FEB352D)) & _M32
    x ^= x >> _U64(15)
    x = (x * _U64(0x846CA68B)) & _M32
    x ^= x >> _U64(16)
    return x


@_jit(inline=True)
def _reverse32(x):
    x = ((x >> _U64(1)) & _U64(0x55555555)) | ((x & _U64(0x55555555)) << _U64(1))
    x = ((x >> _U64(2)) & _U64(0x33333333)) | ((x & _U64(0x33333333)) << _U64(2))
    x = ((x >> _U64(4)) & _U64(0x0F0F0F0F)) | ((x & _U64(0x0F0F0F0F)) << _U64(4))
    x = ((x >> _U64(8)) & _U64(0x00FF00FF)) | ((x & _U64(0x00FF00FF)) << _U64(8))
    return ((x >> _U64(16)) | (x << _U64(16))) & _M32


@_jit(inline=True)
def _laine_karras(x, seed):
    x = (x + seed) & _M32
    x ^= (x * _U64(0x6C50B47C)) & _M32
    x ^= (x * _U64(0xB82F1E52)) & _M32
    x ^= (x * _U64(0xC7AFE638)) & _M32
    x ^= (x * _U64(0x8D22F6E6)) & _M32
    return x


@_jit(inline=True)
def _sobol_one(k, key32, bits):
    """The Owen-scrambled Sobol pair of one path key: two float32 uniforms (``PathSampler.get2d``).

    ``bits`` (32,) uint64: the bit-reversed direction numbers of Sobol dimension 1, one per index bit (no
    table lookups: a loop of this vectorises).
    """
    pixel = k >> _U64(32)
    sample = k & _M32
    seed = _mix32(pixel ^ key32)
    index = _reverse32(_laine_karras(_reverse32(sample), seed))
    seed_x = _mix32(seed ^ _U64(0x68BC21EB))
    seed_y = _mix32(seed_x ^ _U64(0x02E5BE93))
    x = _reverse32(_laine_karras(index, seed_x))
    s1 = _U64(0)
    for b in range(32):
        s1 ^= bits[b] & (_U64(0) - ((index >> _U64(b)) & _U64(1)))
    y = _reverse32(_laine_karras(s1, seed_y))
    return np.float32(x >> _U64(8)) * _INV_2_24, np.float32(y >> _U64(8)) * _INV_2_24


@_jit
def sobol2d(keys, key32, bits):
    """Owen-scrambled Sobol pair of each path key (``sampling.PathSampler.get2d``'s Sobol branch).

    ``keys`` (n,) uint64 path keys, ``key32`` the pair key's low 32 bits (uint64), ``bits`` as in
    :func:`_sobol_one`; returns (n,) float32 twice.
    """
    n = keys.shape[0]
    u0 = np.zeros(n, dtype=np.float32)
    u1 = np.zeros(n, dtype=np.float32)
    for i in range(n):
        u0[i], u1[i] = _sobol_one(keys[i], key32, bits)
    return u0, u1


@_jit(inline=True)
def _filter_offset(u, gaussian, knots, xs, dxs):
    """``film.PixelFilter.sample``'s offset along one axis (float64)."""
    if not gaussian:
        return np.float64(u)
    s = np.float64(u) * knots
    k = min(np.int64(s), knots - 1)
    s -= k
    return 0.5 + (xs[k] + dxs[k] * s)


@_jit
def camera_paths(start, count, spp, first_sample, key32, bits, gaussian, knots, xs, dxs, width, height, lens, frame):
    """``path.generate_camera_paths`` for a perspective camera: per sample (pixel-major) the tile-local pixel
    (n,) int64, path key (n,) uint64, ray origin and unit direction (3, n) float32 and extent (n,) float64.

    ``lens`` (8,) float64: horizontal and vertical aperture and offset, focal length, near, far;
    ``frame`` (4, 3) float32: camera x, y, z axes and origin in world space.
    """
    n = count * spp
    pixel = np.zeros(n, dtype=np.int64)
    keys = np.zeros(n, dtype=np.uint64)
    org = np.zeros((3, n), dtype=np.float32)
    dirs = np.zeros((3, n), dtype=np.float32)
    tmax = np.zeros(n, dtype=np.float64)
    ha, va, ho, vo, focal, near, far = lens[0], lens[1], lens[2], lens[3], lens[4], lens[5], lens[6]
    sx = 2.0 / width
    sy = 2.0 / height
    near32 = np.float32(near)
    for lp in range(count):
        g = _U64(lp + start) << _U64(32)
        for j in range(spp):
            pixel[lp * spp + j] = lp
            keys[lp * spp + j] = g | _U64(j + first_sample)
    u0, u1 = sobol2d(keys, key32, bits)  # its own loop: that one vectorises
    for i in range(n):
        lp = pixel[i]
        g = lp + start
        fu0, fu1 = u0[i], u1[i]
        y = g // width
        x = g - y * width
        px = x + _filter_offset(fu0, gaussian, knots, xs, dxs)
        py = y + _filter_offset(fu1, gaussian, knots, xs, dxs)
        fx = (px * sx - 1.0) * (0.5 * ha) + ho
        fy = (1.0 - py * sy) * (0.5 * va) + vo
        dx = fx / focal
        dy = fy / focal
        dx32 = np.float32(dx)
        dy32 = np.float32(dy)
        w0 = frame[0, 0] * dx32 + frame[1, 0] * dy32 - frame[2, 0]
        w1 = frame[0, 1] * dx32 + frame[1, 1] * dy32 - frame[2, 1]
        w2 = frame[0, 2] * dx32 + frame[1, 2] * dy32 - frame[2, 2]
        org[0, i] = w0 * near32 + frame[3, 0]
        org[1, i] = w1 * near32 + frame[3, 1]
        org[2, i] = w2 * near32 + frame[3, 2]
        inv = _F1 / np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        dirs[0, i] = w0 * inv
        dirs[1, i] = w1 * inv
        dirs[2, i] = w2 * inv
        tmax[i] = (far - near) * np.sqrt(dx * dx + dy * dy + 1.0)
    return pixel, keys, org, dirs, tmax


@_jit
def hashed2d(keys, key64):
    """Two 24-bit uniforms from splitmix64 of ``keys ^ key64`` (the hashed branch of ``get2d``)."""
    n = keys.shape[0]
    u0 = np.zeros(n, dtype=np.float32)
    u1 = np.zeros(n, dtype=np.float32)
    for i in range(n):
        x = keys[i] ^ key64
        x ^= x >> _U64(30)
        x *= _U64(0xBF58476D1CE4E5B9)
        x ^= x >> _U64(27)
        x *= _U64(0x94D049BB133111EB)
        x ^= x >> _U64(31)
        u0[i] = np.float32(x >> _U64(40)) * _INV_2_24
        u1[i] = np.float32((x >> _U64(8)) & _U64(0xFFFFFF)) * _INV_2_24
    return u0, u1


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


@_jit(inline=True)
def _nee_vertex(glossy, nx, ny, nz, gx, gy, gz, dx, dy, dz, m, diffuse_tab, f0_tab, alpha_tab, b0, b1, b2,
                lx, ly, lz, le0, le1, le2, pl, inv_sel):
    """One vertex of ``scatter.sample_light`` after the light's ``sample``: (contribution x3, sends a shadow ray)."""
    tx, ty, tz, bx, by, bz = _basis(nx, ny, nz)
    vx, vy, vz = -dx, -dy, -dz
    wox = vx * tx + vy * ty + vz * tz
    woy = vx * bx + vy * by + vz * bz
    woz = vx * nx + vy * ny + vz * nz
    d0, d1, d2 = diffuse_tab[0, m], diffuse_tab[1, m], diffuse_tab[2, m]
    wix = lx * tx + ly * ty + lz * tz
    wiy = lx * bx + ly * by + lz * bz
    wiz = lx * nx + ly * ny + lz * nz
    if glossy:
        f00, f01, f02, alpha = f0_tab[0, m], f0_tab[1, m], f0_tab[2, m], alpha_tab[m]
        p_spec, dp0, dp1, dp2, lam_o, inv4, pss, pdop = _lobe_terms(wox, woy, woz, d0, d1, d2, f00, f01, f02, alpha)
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


# ---------------------------------------------------------------------- lights
#: Light kinds of :func:`nee_lights` (``lights._Light.kernel_params``).
LIGHT_DISTANT, LIGHT_POINT, LIGHT_SPHERE, LIGHT_RECT, LIGHT_DISK, LIGHT_DOME, LIGHT_ENV = range(7)
#: Lengths of a light's float64 and float32 parameter rows.
LIGHT_F64, LIGHT_F32 = 16, 20
_TWO_PI64 = 2.0 * np.pi
_TINY64 = 1e-300


@_jit(inline=True)
def _cone_local(u0, u1, omc_max):
    """``sampling.uniform_cone`` of one sample (float32)."""
    omc = u0 * omc_max
    sin_t = np.sqrt(_max(_F0, omc * (_F2 - omc)))
    phi = _TWO_PI * u1
    return sin_t * np.cos(phi), sin_t * np.sin(phi), _F1 - omc


@_jit(inline=True)
def _light_sample(kind, tab64, tab32, j, px, py, pz, nx, ny, nz, u0, u1, env):
    """Light ``j``'s ``sample`` at one point (rows ``j`` of its parameter tables): (wi x3 float32, dist float64, le x3 float32, pdf float32).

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
        if kind == LIGHT_RECT:
            a = np.float64(u0) - 0.5
            b = np.float64(u1) - 0.5
        else:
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
            a = r * np.cos(phi)
            b = r * np.sin(phi)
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
        return (np.float32(vx), np.float32(vy), np.float32(vz), dist, tab32[j, 14] * k, tab32[j, 15] * k, tab32[j, 16] * k,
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
    count = kinds.shape[0]
    rows = np.zeros(n, dtype=np.int64)
    org = np.zeros((3, n), dtype=np.float32)
    wis = np.zeros((3, n), dtype=np.float32)
    tmax = np.zeros(n, dtype=np.float64)
    con = np.zeros((3, n), dtype=np.float32)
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
    return rows[:m], org[:, :m], wis[:, :m], tmax[:m], con[:, :m]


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


@_jit(inline=True)
def _vndf(wox, woy, woz, alpha, u0, u1):
    """``bsdf._vndf_sample`` at one vertex."""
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
    r = np.sqrt(u0)
    phi = _TWO_PI * u1
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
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
            p_spec, dp0, dp1, dp2, lam_o, inv4, pss, pdop = _lobe_terms(wox, woy, woz, d0, d1, d2, f00, f01, f02, alpha)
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
    return out, good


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
    return out, alive, side_out


# ====================================================================== surfaces
#: Columns of :func:`pack_surfaces`' rows: p0, e1, e2, ng, n0, dn1, dn2 (3 each), offset, padding.
SURFACE_COLUMNS = 24


def pack_surfaces(p0, e1, e2, ng, n0, dn1, dn2, offset) -> np.ndarray:
    """A frame's triangle table (``surface.SurfaceTable``) as one (t + 1, 24) float32 row per triangle.

    One hit then reads two cache lines instead of one per attribute row (21 of them). ``n0`` None: flat
    shading (the shading normal columns hold the geometric normal and zeros). Row ``t`` is the sentinel.
    """
    t = p0.shape[1]
    rows = np.zeros((t + 1, SURFACE_COLUMNS), dtype=np.float32)
    smooth = n0 is not None
    for k, a in enumerate((p0, e1, e2, ng[:, :t], n0 if smooth else ng[:, :t], dn1 if smooth else None,
                           dn2 if smooth else None)):  # seven attributes
        if a is not None:
            rows[:t, 3 * k:3 * k + 3] = a.T
    rows[:t, 21] = offset
    return rows


@_jit
def interact(surf, smooth, tri_object, object_material, prim, u, v, directions):
    """Surface interactions at hits ``prim`` (``surface.interact`` plus the hit objects and materials).

    ``surf`` is :func:`pack_surfaces`' table, ``tri_object`` (t + 1,) int32 the triangles' objects. Returns p, ng (face-forward), ns (3, n) float32;
    front (n,) bool; offset (n,) float32; object (n,) int32; material (n,) int64.
    """
    return interact_at(np.zeros(0, dtype=np.int64), False, surf, smooth, tri_object, object_material, prim, u, v,
                       directions)[:7]


@_jit
def interact_at(order, has_order, surf, smooth, tri_object, object_material, prim, u, v, directions):
    """:func:`interact` at the rays ``order`` (m,) of a batch (all when not ``has_order``): the compaction to the
    hits and the interactions in one pass. Also returns the gathered ray directions (3, m) float32."""
    n = order.shape[0] if has_order else prim.shape[0]
    dirs = np.zeros((3, n if has_order else 0), dtype=np.float32)
    p = np.zeros((3, n), dtype=np.float32)
    ngo = np.zeros((3, n), dtype=np.float32)
    nso = np.zeros((3, n), dtype=np.float32)
    front = np.zeros(n, dtype=np.bool_)
    offset = np.zeros(n, dtype=np.float32)
    obj = np.zeros(n, dtype=np.int32)
    material = np.zeros(n, dtype=np.int64)
    for i in range(n):
        r = order[i] if has_order else i
        t = prim[r]
        a = u[r]
        b = v[r]
        row = surf[t]
        for c in range(3):
            p[c, i] = row[c] + row[3 + c] * a + row[6 + c] * b
        gx, gy, gz = row[9], row[10], row[11]
        dx, dy, dz = directions[0, r], directions[1, r], directions[2, r]
        if has_order:
            dirs[0, i] = dx
            dirs[1, i] = dy
            dirs[2, i] = dz
        f = dx * gx + dy * gy + dz * gz < _F0
        flip = _F1 if f else -_F1
        gx, gy, gz = gx * flip, gy * flip, gz * flip
        ngo[0, i] = gx
        ngo[1, i] = gy
        ngo[2, i] = gz
        sx, sy, sz = gx, gy, gz
        if smooth:
            mx = row[12] + row[15] * a + row[18] * b
            my = row[13] + row[16] * a + row[19] * b
            mz = row[14] + row[17] * a + row[20] * b
            length = np.sqrt(mx * mx + my * my + mz * mz)
            if length > _EPS_LEN:
                side = _F1 if mx * gx + my * gy + mz * gz >= _F0 else -_F1
                k = side / length
                sx, sy, sz = mx * k, my * k, mz * k
        nso[0, i] = sx
        nso[1, i] = sy
        nso[2, i] = sz
        front[i] = f
        offset[i] = row[21]
        o = tri_object[t]
        obj[i] = o
        material[i] = object_material[o]
    return p, ngo, nso, front, offset, obj, material, dirs


# ====================================================================== compaction
@_jit
def _take1(a, index):
    out = np.zeros(index.shape[0], dtype=a.dtype)
    for j in range(index.shape[0]):
        out[j] = a[index[j]]
    return out


@_jit
def _take3(a, index):
    out = np.zeros((3, index.shape[0]), dtype=a.dtype)
    for c in range(3):
        for j in range(index.shape[0]):
            out[c, j] = a[c, index[j]]
    return out


@_jit
def hit_order(prim, obj, object_kind, multi):
    """The rays that hit, grouped by material kind (a stable counting sort) when ``multi``: ``counts`` (3,)
    int64 hits per kind (all in kind 0 unless ``multi``) and ``order`` (m,) int64."""
    n = prim.shape[0]
    counts = np.zeros(3, dtype=np.int64)
    for i in range(n):
        if prim[i] >= 0:
            counts[object_kind[obj[i]] if multi else 0] += 1
    order = np.zeros(counts[0] + counts[1] + counts[2], dtype=np.int64)
    fill = np.zeros(3, dtype=np.int64)
    fill[1] = counts[0]
    fill[2] = counts[0] + counts[1]
    for i in range(n):
        if prim[i] >= 0:
            k = object_kind[obj[i]] if multi else 0
            order[fill[k]] = i
            fill[k] += 1
    return counts, order


@_jit
def gather_paths(order, live, has_live, slot, keys, beta, radiance, prev_pdf, prev_ns, has_ns, eta_scale, has_eta):
    """The path state of rays ``order`` (ray ``i`` is path ``live[i]`` when ``has_live``), one tight loop per
    array (two memory streams each: faster than one loop over all of them); absent fields come back empty."""
    rows = order
    if has_live:
        rows = np.zeros(order.shape[0], dtype=np.int64)
        for j in range(order.shape[0]):
            rows[j] = live[order[j]]
    return (_take1(slot, rows), _take1(keys, rows), _take3(beta, rows), _take3(radiance, rows),
            _take1(prev_pdf, rows), _take3(prev_ns, rows) if has_ns else np.zeros((3, 0), dtype=np.float32),
            _take1(eta_scale, rows) if has_eta else np.zeros(0, dtype=np.float32))


@_jit
def gather_hits(order, directions, t, prim, obj, u, v, ng):
    """Directions and hit fields of rays ``order``."""
    return (_take3(directions, order), _take1(t, order), _take1(prim, order), _take1(obj, order),
            _take1(u, order), _take1(v, order), _take3(ng, order))


@_jit
def spawn_rays(alive, p, ng, offset, side, directions, slot, radiance, sample_radiance):
    """``path.spawn_next_bounce``: ended paths write their radiance to their sample slots; the survivors'
    indices (m,) int64, ray origins ``p + ng * (offset * side)`` and directions (3, m) float32."""
    n = alive.shape[0]
    m = 0
    for i in range(n):
        if alive[i]:
            m += 1
    live = np.zeros(m, dtype=np.int64)
    org = np.zeros((3, m), dtype=np.float32)
    dirs = np.zeros((3, m), dtype=np.float32)
    j = 0
    for i in range(n):
        if alive[i]:
            live[j] = i
            k = offset[i] * side[i]
            for c in range(3):
                org[c, j] = p[c, i] + ng[c, i] * k
                dirs[c, j] = directions[c, i]
            j += 1
        else:
            s = slot[i]
            for c in range(3):
                sample_radiance[c, s] = radiance[c, i]
    return live, org, dirs


# ====================================================================== Embree glue
@_entry
@_jit
def ray_rows(origins, directions, tmax, far):
    """(3, n) origins and directions and (n,) or (1,) float64 extents -> Embree's (n, 3) float32 rows and
    float32 extents clipped to ``far`` (``accel_embree._rows`` and ``_extent`` in one pass)."""
    n = origins.shape[1]
    o = np.zeros((n, 3), dtype=np.float32)
    d = np.zeros((n, 3), dtype=np.float32)
    t = np.zeros(n, dtype=np.float32)
    one = tmax.shape[0] == 1
    for i in range(n):
        for c in range(3):
            o[i, c] = np.float32(origins[c, i])
            d[i, c] = np.float32(directions[c, i])
        x = tmax[0 if one else i]
        t[i] = np.float32(x if x <= far or x != x else far)
    return o, d, t


@_jit
def merge_hits(first, prim, t, u, v, prim_id, geom_id, tfar, pu, pv, global_index):
    """Fold one Embree part's closest hits into ``prim`` (n,) int64, ``t``, ``u``, ``v`` (n,) float32 in place.

    The first part sets every ray (a miss: triangle -1, t inf); a later part, traced with extents clipped
    to the hits so far, overwrites the rays it hit (``Accelerator.intersect``).
    """
    last = global_index.shape[0] - 1
    for i in range(prim_id.shape[0]):
        miss = geom_id[i] == -1
        if first or not miss:
            q = prim_id[i]
            prim[i] = global_index[q if q >= 0 else last]
            t[i] = np.inf if miss else tfar[i]
            u[i] = pu[i]
            v[i] = pv[i]


@_jit
def hit_tables(prim, tri_object, ng_tab):
    """Object (n,) int32 and geometric normal (3, n) float32 of hit triangles ``prim`` (-1: the sentinel column)."""
    n = prim.shape[0]
    obj = np.zeros(n, dtype=np.int32)
    ng = np.zeros((3, n), dtype=np.float32)
    last = ng_tab.shape[1] - 1
    for i in range(n):
        g = prim[i]
        k = g if g >= 0 else last
        obj[i] = tri_object[k]
        ng[0, i] = ng_tab[0, k]
        ng[1, i] = ng_tab[1, k]
        ng[2, i] = ng_tab[2, k]
    return obj, ng


# ====================================================================== instanced copies
@_jit
def instance_interact(order, has_order, surf, smooth, inst, prim, u, v, directions, xf, nxf, inst_offset,
                      inst_object, object_material, p, ngo, nso, front, offset, obj, material):
    """Turn :func:`interact_at`'s outputs at hits on instanced copies (``inst[r] >= 0``) into world-space ones,
    in place (``surface.to_world``): ``p = M p_local + t``, normals through the copy's normal matrix ``nxf``
    (renormalised, the geometric one face-forwarded to the world direction, the shading one to its side), the
    copy's offset, object and material. ``xf`` (c, 12), ``nxf`` (c, 9) float32 as in ``surface.InstanceTable``."""
    n = order.shape[0] if has_order else prim.shape[0]
    for i in range(n):
        r = order[i] if has_order else i
        c = inst[r]
        if c < 0:
            continue
        t = prim[r]
        a = u[r]
        b = v[r]
        row = surf[t]
        lx = row[0] + row[3] * a + row[6] * b
        ly = row[1] + row[4] * a + row[7] * b
        lz = row[2] + row[5] * a + row[8] * b
        m = xf[c]
        for k in range(3):
            p[k, i] = m[4 * k] * lx + m[4 * k + 1] * ly + m[4 * k + 2] * lz + m[4 * k + 3]
        q = nxf[c]
        gx = q[0] * row[9] + q[1] * row[10] + q[2] * row[11]
        gy = q[3] * row[9] + q[4] * row[10] + q[5] * row[11]
        gz = q[6] * row[9] + q[7] * row[10] + q[8] * row[11]
        length = np.sqrt(gx * gx + gy * gy + gz * gz)
        k = _F1 / length if length > _F0 else _F0
        gx, gy, gz = gx * k, gy * k, gz * k
        f = directions[0, r] * gx + directions[1, r] * gy + directions[2, r] * gz < _F0
        flip = _F1 if f else -_F1
        gx, gy, gz = gx * flip, gy * flip, gz * flip
        ngo[0, i] = gx
        ngo[1, i] = gy
        ngo[2, i] = gz
        sx, sy, sz = gx, gy, gz
        if smooth:
            mx = row[12] + row[15] * a + row[18] * b
            my = row[13] + row[16] * a + row[19] * b
            mz = row[14] + row[17] * a + row[20] * b
            wx = q[0] * mx + q[1] * my + q[2] * mz
            wy = q[3] * mx + q[4] * my + q[5] * mz
            wz = q[6] * mx + q[7] * my + q[8] * mz
            length = np.sqrt(wx * wx + wy * wy + wz * wz)
            if length > _EPS_LEN:
                side = _F1 if wx * gx + wy * gy + wz * gz >= _F0 else -_F1
                k = side / length
                sx, sy, sz = wx * k, wy * k, wz * k
        nso[0, i] = sx
        nso[1, i] = sy
        nso[2, i] = sz
        front[i] = f
        offset[i] = inst_offset[c]
        o = inst_object[c]
        obj[i] = o
        material[i] = object_material[o]
