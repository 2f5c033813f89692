"""Compiled kernels for the path tracer's hot loops (numba), chosen once per process.

The renderer's reference implementation is numpy, in the stage modules
(``sampling.py``, ``surface.py``, ``scatter.py``, ...). Where numpy spends
its time on many small whole-array passes and temporaries, this module offers
the same computation as one fused loop per element, compiled by numba when it
is installed (``pip install scenesem[jit]``). The stages ask :data:`ACTIVE`
and call the kernel or keep their numpy code; only :mod:`semantics_cli.render.jit` imports numba.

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
escaped rays (in :mod:`.light_kernels`); BSDF sampling of the diffuse, glossy
and dielectric kinds (in :mod:`.bsdf_kernels`); the next bounce's rays. The
sibling modules (those two, ``texture_kernels``, ``caustic_kernels``) compile
through :func:`semantics_cli.render.jit._jit` (re-exported here as ``_jit``) and never import numba
themselves; the
kernels of the first two are re-exported here, so the stages call
``kernels.<name>`` whichever module holds it.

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

import numpy as np

from semantics_cli.render import jit as _jitmod
from semantics_cli.render.bsdf_kernels import derive_columns, scatter_dielectric, scatter_opaque
from semantics_cli.render.jit import (  # re-exported: ENV, CHOICES, _jit, _entry
    CHOICES,
    ENV,
    _entry,
    _jit,
    _numba,
)
from semantics_cli.render.jit import _select as _select  # re-exported (the tests choose a backend through it)
from semantics_cli.render.light_kernels import (
    LIGHT_DISK,
    LIGHT_DISTANT,
    LIGHT_DOME,
    LIGHT_ENV,
    LIGHT_F32,
    LIGHT_F64,
    LIGHT_POINT,
    LIGHT_RECT,
    LIGHT_SPHERE,
    env_escaped,
    nee_lights,
    sphere_candidates,
)

#: ``"numba"`` or ``"numpy"``: the implementation this process uses.
BACKEND = _jitmod.BACKEND
#: True when the stages call the compiled kernels (tests may switch it; worker processes read ``SCENESEM_KERNELS``).
ACTIVE = BACKEND == "numba"
#: True when the kernels below are compiled (numba is installed), whichever implementation is active.
COMPILED = _numba is not None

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
    for lp in range(count):
        g = _U64(lp + start) << _U64(32)
        for j in range(spp):
            pixel[lp * spp + j] = lp
            keys[lp * spp + j] = g | _U64(j + first_sample)
    u0, u1 = sobol2d(keys, key32, bits)  # its own loop: that one vectorises
    _camera_rays(pixel, u0, u1, start, gaussian, knots, xs, dxs, width, height, lens, frame, org, dirs, tmax)
    return pixel, keys, org, dirs, tmax


@_jit(nrt=False)
def _camera_rays(pixel, u0, u1, start, gaussian, knots, xs, dxs, width, height, lens, frame, org, dirs, tmax):
    """:func:`camera_paths`' rays, compiled without numba's runtime (``render/jit._jit``: the filter tables
    passed to the inline filter per sample were counted twice per sample)."""
    n = pixel.shape[0]
    ha, va, ho, vo, focal, near, far = lens[0], lens[1], lens[2], lens[3], lens[4], lens[5], lens[6]
    sx = 2.0 / width
    sy = 2.0 / height
    near32 = np.float32(near)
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


@_jit
def hashed2d(keys, key64):
    """Two 24-bit uniforms from splitmix64 of ``keys ^ key64`` (the hashed branch of ``get2d``)."""
    n = keys.shape[0]
    u0 = np.zeros(n, dtype=np.float32)
    u1 = np.zeros(n, dtype=np.float32)
    for i in range(n):
        u0[i], u1[i] = _hashed_one(keys[i], key64)
    return u0, u1


@_jit(inline=True)
def _hashed_one(k, key64):
    """:func:`hashed2d` of one path key ``k``: splitmix64 of ``k ^ key64``, two 24-bit float32 uniforms."""
    x = k ^ key64
    x ^= x >> _U64(30)
    x *= _U64(0xBF58476D1CE4E5B9)
    x ^= x >> _U64(27)
    x *= _U64(0x94D049BB133111EB)
    x ^= x >> _U64(31)
    return np.float32(x >> _U64(40)) * _INV_2_24, np.float32((x >> _U64(8)) & _U64(0xFFFFFF)) * _INV_2_24


@_jit(inline=True)
def _uniforms(k, pair, pair_sobol, pair_keys, bits):
    """``PathSampler.get2d`` of pair ``pair`` for one path key ``k`` (the per-path loops' draw): two float32
    uniforms, :func:`_sobol_one` or :func:`_hashed_one`, whichever the pair uses (``pair_sobol``, ``pair_keys``:
    the sampler's pair tables)."""
    key = pair_keys[pair]
    if pair_sobol[pair]:
        return _sobol_one(k, key & _M32, bits)
    return _hashed_one(k, key)


_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_EPS_LEN = np.float32(1e-12)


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
def interact(surf, smooth, tri_object, tri_material, prim, u, v, directions):
    """Surface interactions at hits ``prim`` (``surface.interact`` plus the hit objects and materials).

    ``surf`` is :func:`pack_surfaces`' table, ``tri_object`` (t + 1,) int32 the triangles' objects,
    ``tri_material`` (t + 1,) int64 their material rows. Returns p, ng (face-forward), ns (3, n) float32;
    front (n,) bool; offset (n,) float32; object (n,) int32; material (n,) int64.
    """
    return interact_at(np.zeros(0, dtype=np.int64), False, surf, smooth, tri_object, tri_material, prim, u, v,
                       directions)[:7]


@_jit
def interact_at(order, has_order, surf, smooth, tri_object, tri_material, prim, u, v, directions):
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
        obj[i] = tri_object[t]
        material[i] = tri_material[t]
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


# the kernels of the sibling modules (bsdf_kernels, light_kernels) are re-exported above, so the stages keep calling
# ``kernels.<name>``
__all__ = [
    "CHOICES", "ENV", "LIGHT_DISK", "LIGHT_DISTANT", "LIGHT_DOME", "LIGHT_ENV", "LIGHT_F32", "LIGHT_F64", "LIGHT_POINT", "LIGHT_RECT",
    "LIGHT_SPHERE", "derive_columns", "env_escaped", "nee_lights", "scatter_dielectric", "scatter_opaque", "sphere_candidates",
]
