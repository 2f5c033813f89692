"""Compiled texture lookups (numba, through ``kernels._jit``): one fused loop per lookup batch.

The reference is the numpy code of :mod:`semantics_cli.render.textures`
(``sample_numpy``); :func:`lookup` does the same per element: the mip level
from the footprint (the finer or the coarser of the two around it, chosen by
a hash of the coordinates with the fraction as probability), a bilinear read
(wrapped texel coordinates, ``texels * unit``; the 1x1 level reads its one
texel), RGBA expansion, ``* scale + bias``. Float32 arithmetic in numpy's
order; the level's ``log2`` may differ from numpy's SIMD one by an ulp, so a
lookup on a level boundary may pick the other level (``tests/test_textures.py``
states the agreement).
Nothing here imports numba itself: :func:`semantics_cli.render.kernels._jit`
compiles (and caches) it when numba is installed.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.kernels import _jit, _mix32  # _mix32: the sampler's lowbias32

#: Wrap modes as the kernel reads them.
WRAP_CODES = {"black": 0, "clamp": 1, "repeat": 2, "mirror": 3}
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_U64 = np.uint64
_HALF = np.float32(0.5)


@_jit(inline=True)
def _reduce(s, mode):
    """The coordinate brought into one period first (repeat: [0, 1), mirror: [0, 2)): no integer division later."""
    if mode == 2:
        return s - np.floor(s)
    if mode == 3:
        return s - np.float32(2.0) * np.floor(s * _HALF)
    return s


@_jit(inline=True)
def _wrap(i, size, mode):
    """(wrapped index, inside) of texel index ``i`` (from a reduced coordinate) on an axis of ``size`` texels."""
    if mode == 2:  # i in [-1, size]
        return (size - 1 if i < 0 else (0 if i >= size else i)), True
    if mode == 3:  # i in [-1, 2 size]
        p = i + 2 * size if i < 0 else (i - 2 * size if i >= 2 * size else i)
        return (2 * size - 1 - p) if p >= size else p, True
    inside = 0 <= i < size
    return min(max(i, 0), size - 1), (inside if mode == 0 else True)


@_jit(inline=True)
def _texel(texels, row, c, unit, ok):
    return np.float32(texels[row, c]) * unit if ok else _F0


@_jit(inline=True)
def _blend(texels, c, unit, r00, r10, r01, r11, k00, k10, k01, k11, fx, fy):
    """Channel ``c`` of a bilinear read (0 past the image's channels)."""
    if c >= texels.shape[1]:
        return _F0
    c00 = np.float32(texels[r00, c]) * unit if k00 else _F0
    c10 = np.float32(texels[r10, c]) * unit if k10 else _F0
    c01 = np.float32(texels[r01, c]) * unit if k01 else _F0
    c11 = np.float32(texels[r11, c]) * unit if k11 else _F0
    top = c00 + (c10 - c00) * fx
    bottom = c01 + (c11 - c01) * fx
    return top + (bottom - top) * fy


@_jit(inline=True)
def _taps(w, h, base, s, t, wrap_s, wrap_t):
    """A bilinear read's four texel rows, whether each lies inside the image, and the weights (fx, fy)."""
    x = _reduce(s, wrap_s) * np.float32(w) - _HALF
    y = (_F1 - _reduce(t, wrap_t)) * np.float32(h) - _HALF
    x0f = np.floor(x)
    y0f = np.floor(y)
    fx = x - x0f
    fy = y - y0f
    x0 = np.int64(x0f)
    y0 = np.int64(y0f)
    xa, ma = _wrap(x0, w, wrap_s)
    xb, mb = _wrap(x0 + 1, w, wrap_s)
    ya, na = _wrap(y0, h, wrap_t)
    yb, nb = _wrap(y0 + 1, h, wrap_t)
    r00 = base + ya * w + xa
    r10 = base + ya * w + xb
    r01 = base + yb * w + xa
    r11 = base + yb * w + xb
    k00, k10, k01, k11 = ma and na, mb and na, ma and nb, mb and nb
    return r00, r10, r01, r11, k00, k10, k01, k11, fx, fy


@_jit(inline=True)
def _bilinear(texels, unit, w, h, base, s, t, wrap_s, wrap_t):
    """One bilinear read: four channels (those past the image's are 0)."""
    r00, r10, r01, r11, k00, k10, k01, k11, fx, fy = _taps(w, h, base, s, t, wrap_s, wrap_t)
    return (_blend(texels, 0, unit, r00, r10, r01, r11, k00, k10, k01, k11, fx, fy),
            _blend(texels, 1, unit, r00, r10, r01, r11, k00, k10, k01, k11, fx, fy),
            _blend(texels, 2, unit, r00, r10, r01, r11, k00, k10, k01, k11, fx, fy),
            _blend(texels, 3, unit, r00, r10, r01, r11, k00, k10, k01, k11, fx, fy))


@_jit(inline=True)
def _level_choice(s, t):
    """A uniform in [0, 1) hashed from the lookup's coordinates (``textures.level_choice``)."""
    a = _U64(np.int64(np.floor(s * np.float32(1 << 20))) & 0xFFFFFFFF)
    b = _U64(np.int64(np.floor(t * np.float32(1 << 20))) & 0xFFFFFFFF)
    h = _mix32(a ^ _mix32(b ^ _U64(0x9E3779B9)))
    return np.float32(h >> _U64(8)) * np.float32(1.0 / (1 << 24))


@_jit(inline=True)
def _one(texels, unit, widths, heights, offsets, first_level, full, s, t, fp, has_footprint, wrap_s, wrap_t,
         scale, bias, out, i):
    """One lookup of :func:`lookup` into ``out[:, i]``."""
    c = texels.shape[1]
    top = widths.shape[0] - 1
    level = 0
    if has_footprint and top > 0:
        lod = np.log2(max(fp * full, np.float32(1e-30))) - np.float32(first_level)
        lod = min(max(lod, _F0), np.float32(top))
        level = np.int64(np.floor(lod))
        frac = lod - np.float32(level)
        if frac > _F0 and _level_choice(s, t) < frac:  # the finer or the coarser level, by the fraction
            level += 1
    if level == top and widths[top] == 1 and heights[top] == 1 and wrap_s != 0 and wrap_t != 0:  # one texel
        base = offsets[top]
        v0 = np.float32(texels[base, 0]) * unit
        v1 = np.float32(texels[base, min(1, c - 1)]) * unit
        v2 = np.float32(texels[base, min(2, c - 1)]) * unit
        v3 = np.float32(texels[base, min(3, c - 1)]) * unit
    else:
        v0, v1, v2, v3 = _bilinear(texels, unit, widths[level], heights[level], offsets[level], s, t, wrap_s,
                                   wrap_t)
    if c >= 3:
        r, g, b = v0, v1, v2
    else:
        r = g = b = v0
    a = (v1 if c == 2 else v3) if (c == 2 or c == 4) else _F1
    out[0, i] = r * scale[0] + bias[0]
    out[1, i] = g * scale[1] + bias[1]
    out[2, i] = b * scale[2] + bias[2]
    out[3, i] = a * scale[3] + bias[3]


@_jit
def lookup(texels, unit, widths, heights, offsets, first_level, full, s, t, footprint, has_footprint, wrap_s, wrap_t,
           scale, bias):
    """RGBA (4, n) float32 of one pyramid at texture coordinates ``s``, ``t`` (n,) float32 (``_sample``'s contract).

    ``footprint`` (n,) float32 st-space widths (read when ``has_footprint``); ``full`` float32 the full-size
    image's larger side; ``scale``, ``bias`` (4,) float32.
    """
    n = s.shape[0]
    out = np.zeros((4, n), dtype=np.float32)
    for i in range(n):
        _one(texels, unit, widths, heights, offsets, first_level, full, s[i], t[i],
             footprint[i] if has_footprint else _F0, has_footprint, wrap_s, wrap_t, scale, bias, out, i)
    return out


@_jit
def lookup_at(texels, unit, widths, heights, offsets, first_level, full, tri_st, has, ratio, fallback, m, prim, u,
              v, width, has_width, sel, wrap_s, wrap_t, scale, bias):
    """:func:`st_at`, the node's 2x3 transform ``m`` (6,) float32 and :func:`lookup` in one pass, at the hits
    ``sel`` (k,) of a batch: RGBA (4, k) float32. The footprint is scaled by ``sqrt(|det m|)`` as in
    ``FrameTextures.lookup``."""
    k = sel.shape[0]
    out = np.zeros((4, k), dtype=np.float32)
    det = np.float32(np.sqrt(abs(np.float64(m[0]) * np.float64(m[4]) - np.float64(m[1]) * np.float64(m[3]))))
    for j in range(k):
        i = sel[j]
        p = prim[i]
        if has[p]:
            a = u[i]
            b = v[i]
            w0 = _F1 - a - b
            s0 = tri_st[p, 0] * w0 + tri_st[p, 2] * a + tri_st[p, 4] * b
            t0 = tri_st[p, 1] * w0 + tri_st[p, 3] * a + tri_st[p, 5] * b
        else:
            s0 = fallback[0]
            t0 = fallback[1]
        s = m[0] * s0 + m[1] * t0 + m[2]
        t = m[3] * s0 + m[4] * t0 + m[5]
        fp = width[i] * ratio[p] * det if has_width else _F0
        _one(texels, unit, widths, heights, offsets, first_level, full, s, t, fp, has_width, wrap_s, wrap_t, scale,
             bias, out, j)
    return out


@_jit
def st_at(tri_st, has, ratio, fallback, prim, u, v, width, has_width):
    """Texture coordinates (2, n) and st-space footprints (n,) float32 at hits (``shading.StTables.at``).

    ``tri_st`` (t, 6) float32 corner coordinates per triangle, ``has`` (t,) bool, ``ratio`` (t,) float32
    st length per world length; ``fallback`` (2,) float32 where a triangle lacks the primvar.
    """
    n = prim.shape[0]
    st = np.zeros((2, n), dtype=np.float32)
    fp = np.zeros(n if has_width else 0, dtype=np.float32)
    for i in range(n):
        p = prim[i]
        if has[p]:
            a = u[i]
            b = v[i]
            w0 = _F1 - a - b
            st[0, i] = tri_st[p, 0] * w0 + tri_st[p, 2] * a + tri_st[p, 4] * b
            st[1, i] = tri_st[p, 1] * w0 + tri_st[p, 3] * a + tri_st[p, 5] * b
        else:
            st[0, i] = fallback[0]
            st[1, i] = fallback[1]
        if has_width:
            fp[i] = width[i] * ratio[p]
    return st, fp


@_jit
def bend_normals(values, part, ns, ng, front, tangent, bitangent, ok, prim, sel, floor):
    """``shading.apply_normal_map`` and ``keep_above`` at the hits ``sel`` of a batch, into ``ns`` (3, n) in place.

    ``values`` (3, k) tangent-space normals, hit ``sel[j]`` reading column ``part[j]``; ``tangent``,
    ``bitangent`` (3, t) float32 and ``ok`` (t,) bool per triangle; ``ns``, ``ng`` the batch's face-forward
    shading and geometric normals.
    """
    for j in range(sel.shape[0]):
        i = sel[j]
        q = part[j]
        p = prim[i]
        if not ok[p]:
            continue
        ox, oy, oz = _bend(values[0, q], values[1, q], values[2, q], ns[0, i], ns[1, i], ns[2, i], ng[0, i],
                           ng[1, i], ng[2, i], front[i], tangent[0, p], tangent[1, p], tangent[2, p],
                           bitangent[0, p], bitangent[1, p], bitangent[2, p], floor)
        ns[0, i] = ox
        ns[1, i] = oy
        ns[2, i] = oz


@_jit(inline=True)
def _bend(x, y, z, snx, sny, snz, gx, gy, gz, front, tx, ty, tz, qx, qy, qz, floor):
    """One hit of :func:`bend_normals` (its triangle's st derivatives ``t`` = dp/ds and ``q`` = dp/dt defined): the
    bent shading normal of tangent-space ``(x, y, z)`` about the face-forward shading normal ``sn`` and
    geometric normal ``g``."""
    side = _F1 if front else -_F1
    nx, ny, nz = snx * side, sny * side, snz * side
    d = tx * nx + ty * ny + tz * nz
    tx, ty, tz = tx - nx * d, ty - ny * d, tz - nz * d
    inv = _F1 / max(np.sqrt(tx * tx + ty * ty + tz * tz), np.float32(1e-20))
    tx, ty, tz = tx * inv, ty * inv, tz * inv
    cx, cy, cz = ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx
    handed = -_F1 if cx * qx + cy * qy + cz * qz < _F0 else _F1
    bx, by, bz = cx * handed, cy * handed, cz * handed
    ox = tx * x + bx * y + nx * z
    oy = ty * x + by * y + ny * z
    oz = tz * x + bz * y + nz * z
    length = np.sqrt(ox * ox + oy * oy + oz * oz)
    if length > np.float32(1e-12):
        ox, oy, oz = ox / length, oy / length, oz / length
    else:
        ox, oy, oz = nx, ny, nz
    ox, oy, oz = ox * side, oy * side, oz * side
    c = ox * gx + oy * gy + oz * gz
    if c < floor:
        ox, oy, oz = ox + gx * (floor - c), oy + gy * (floor - c), oz + gz * (floor - c)
        inv = _F1 / max(np.sqrt(ox * ox + oy * oy + oz * oz), np.float32(1e-20))
        ox, oy, oz = ox * inv, oy * inv, oz * inv
    return ox, oy, oz


@_jit
def lookup_group(texels, unit, widths, heights, offsets, first_level, full, tri_st, has, ratio, fallback, m, prim,
                 u, v, width, has_width, sel, wrap_s, wrap_t, chan_off, chan_cnt, scale, bias):
    """:func:`lookup_at` of several textures at once: images of the same size and mip levels read through the
    same texture coordinates, transform and wrap modes, whose texels are interleaved in one table (``texels``
    (n, C): texture ``j`` owns the columns ``chan_off[j] .. chan_off[j] + chan_cnt[j]``). The coordinates, the
    mip level and the four texels' rows are found once per hit; each texture's values are what
    :func:`lookup_at` returns for it alone, bit for bit. RGBA (T, 4, k) float32; ``scale``, ``bias`` (T, 4).
    """
    k = sel.shape[0]
    maps = chan_off.shape[0]
    out = np.zeros((maps, 4, k), dtype=np.float32)
    det = _transform_det(m)
    top = widths.shape[0] - 1
    levels = np.concatenate((widths, heights, offsets))  # ``_map_taps``' one level table
    for j in range(k):
        i = sel[j]
        p = prim[i]
        s, t = _st_at_hit(tri_st, p, has[p], fallback[0], fallback[1], m[0], m[1], m[2], m[3], m[4], m[5], u[i], v[i])
        fp = width[i] * ratio[p] * det if has_width else _F0
        taps = _map_taps(levels, 0, top + 1, 2 * (top + 1), top, first_level, full, s, t, fp, has_width, wrap_s,
                         wrap_t)
        for q in range(maps):
            r, g, bb, al = _map_rgba(texels, chan_off[q], chan_cnt[q], unit, taps)
            out[q, 0, j] = r * scale[q, 0] + bias[q, 0]
            out[q, 1, j] = g * scale[q, 1] + bias[q, 1]
            out[q, 2, j] = bb * scale[q, 2] + bias[q, 2]
            out[q, 3, j] = al * scale[q, 3] + bias[q, 3]
    return out


@_jit(inline=True)
def _transform_det(m):
    """``sqrt(|det|)`` of a 2x3 texture transform ``m`` (6,) float32, as float32 (the footprint's scale)."""
    return np.float32(np.sqrt(abs(np.float64(m[0]) * np.float64(m[4]) - np.float64(m[1]) * np.float64(m[3]))))


@_jit(inline=True)
def _st_at_hit(tri_st, p, has, fs, ft, m0, m1, m2, m3, m4, m5, a, b):
    """The texture coordinates (s, t) of row ``p`` of ``tri_st`` (its first six columns) at barycentrics (``a``,
    ``b``) (``fs``, ``ft`` where the row is not ``has``) under the 2x3 transform ``m``. (Scalars and one array:
    the fused bounce calls this per hit, where every array or view costs its reference counting.)"""
    if has:
        w0 = _F1 - a - b
        s0 = tri_st[p, 0] * w0 + tri_st[p, 2] * a + tri_st[p, 4] * b
        t0 = tri_st[p, 1] * w0 + tri_st[p, 3] * a + tri_st[p, 5] * b
    else:
        s0 = fs
        t0 = ft
    return m0 * s0 + m1 * t0 + m2, m3 * s0 + m4 * t0 + m5


@_jit(inline=True)
def _map_taps(levels, w0, h0, o0, top, first_level, full, s, t, fp, has_width, wrap_s, wrap_t):
    """The mip level of footprint ``fp`` (read when ``has_width``) and its bilinear read's texel rows and weights:
    ``(single, base, r00, r10, r01, r11, k00, k10, k01, k11, fx, fy)`` (``single``: the 1x1 level's one texel
    at row ``base``). The pyramid's levels 0 .. ``top``: widths from ``levels[w0]``, heights from
    ``levels[h0]``, first rows from ``levels[o0]`` on (one int64 array: every array an inline helper binds costs
    a reference count per call, which the fused bounce pays per hit)."""
    level = 0
    if has_width and top > 0:
        lod = np.log2(max(fp * full, np.float32(1e-30))) - np.float32(first_level)
        lod = min(max(lod, _F0), np.float32(top))
        level = np.int64(np.floor(lod))
        frac = lod - np.float32(level)
        if frac > _F0 and _level_choice(s, t) < frac:
            level += 1
    single = level == top and levels[w0 + top] == 1 and levels[h0 + top] == 1 and wrap_s != 0 and wrap_t != 0
    w = levels[w0 + level]
    h = levels[h0 + level]
    base = levels[o0 + level]
    if single:
        r00 = r10 = r01 = r11 = base
        k00 = k10 = k01 = k11 = True
        fx = fy = _F0
    else:
        r00, r10, r01, r11, k00, k10, k01, k11, fx, fy = _taps(w, h, base, s, t, wrap_s, wrap_t)
    return single, base, r00, r10, r01, r11, k00, k10, k01, k11, fx, fy


@_jit(inline=True)
def _map_rgba(texels, c0, c, unit, taps):
    """RGBA (before scale and bias) of the ``c`` channels from column ``c0`` of ``texels`` at :func:`_map_taps`'
    rows."""
    single, base, r00, r10, r01, r11, k00, k10, k01, k11, fx, fy = taps
    if single:
        v0 = np.float32(texels[base, c0]) * unit
        v1 = np.float32(texels[base, c0 + min(1, c - 1)]) * unit
        v2 = np.float32(texels[base, c0 + min(2, c - 1)]) * unit
        v3 = np.float32(texels[base, c0 + min(3, c - 1)]) * unit
    else:  # a bilinear blend per channel, the texel reads here (no helper binding ``texels`` per channel)
        v0 = _lerp2(np.float32(texels[r00, c0]) * unit if k00 else _F0,
                    np.float32(texels[r10, c0]) * unit if k10 else _F0,
                    np.float32(texels[r01, c0]) * unit if k01 else _F0,
                    np.float32(texels[r11, c0]) * unit if k11 else _F0, fx, fy)
        v1 = v2 = v3 = _F0
        if c > 1:
            v1 = _lerp2(np.float32(texels[r00, c0 + 1]) * unit if k00 else _F0,
                        np.float32(texels[r10, c0 + 1]) * unit if k10 else _F0,
                        np.float32(texels[r01, c0 + 1]) * unit if k01 else _F0,
                        np.float32(texels[r11, c0 + 1]) * unit if k11 else _F0, fx, fy)
        if c > 2:
            v2 = _lerp2(np.float32(texels[r00, c0 + 2]) * unit if k00 else _F0,
                        np.float32(texels[r10, c0 + 2]) * unit if k10 else _F0,
                        np.float32(texels[r01, c0 + 2]) * unit if k01 else _F0,
                        np.float32(texels[r11, c0 + 2]) * unit if k11 else _F0, fx, fy)
        if c > 3:
            v3 = _lerp2(np.float32(texels[r00, c0 + 3]) * unit if k00 else _F0,
                        np.float32(texels[r10, c0 + 3]) * unit if k10 else _F0,
                        np.float32(texels[r01, c0 + 3]) * unit if k01 else _F0,
                        np.float32(texels[r11, c0 + 3]) * unit if k11 else _F0, fx, fy)
    if c >= 3:
        r, g, bb = v0, v1, v2
    else:
        r = g = bb = v0
    al = (v1 if c == 2 else v3) if (c == 2 or c == 4) else _F1
    return r, g, bb, al


@_jit(inline=True)
def _lerp2(c00, c10, c01, c11, fx, fy):
    """A bilinear blend of four texel values (``_blend``'s arithmetic)."""
    top = c00 + (c10 - c00) * fx
    bottom = c01 + (c11 - c01) * fx
    return top + (bottom - top) * fy


# ---------------------------------------------------------------------- ray cones (textured frames)
@_jit
def hits_at(order, prim, u, v, t):
    """The hits' triangles, barycentrics and distances at the rays ``order`` (m,) of a batch, one pass (four
    ``np.take``)."""
    m = order.shape[0]
    p = np.zeros(m, dtype=prim.dtype)
    uu = np.zeros(m, dtype=u.dtype)
    vv = np.zeros(m, dtype=v.dtype)
    tt = np.zeros(m, dtype=t.dtype)
    for i in range(m):
        r = order[i]
        p[i] = prim[r]
        uu[i] = u[r]
        vv[i] = v[r]
        tt[i] = t[r]
    return p, uu, vv, tt


@_jit
def cone_footprint(width, spread, t, directions, ng):
    """``path.cone_footprint``: the cone's width at each hit over sqrt(|cos|) (n,) float32, numpy's arithmetic."""
    n = width.shape[0]
    out = np.zeros(n, dtype=np.float32)
    for i in range(n):
        out[i] = _footprint(width[i], spread[i], t[i], directions[0, i], directions[1, i], directions[2, i],
                            ng[0, i], ng[1, i], ng[2, i])
    return out


@_jit(inline=True)
def _footprint(width, spread, t, dx, dy, dz, gx, gy, gz):
    """One hit of :func:`cone_footprint`: the cone (``width``, ``spread``) at distance ``t`` along ``d``, over
    sqrt(|cos|) with the geometric normal ``g``."""
    w = width + spread * np.float32(t)
    c = abs(dx * gx + dy * gy + dz * gz)
    return w / np.sqrt(max(c, np.float32(1e-3)))


@_jit
def widen_cones(width, spread, t, kind_tab, alpha_tab, mat, diffuse_spread):
    """``path.widen_cones`` in place: the next rays' cones start at the hit, their spread grown by the lobe
    (Lambert ``diffuse_spread``, glossy twice the GGX alpha, glass none)."""
    for i in range(width.shape[0]):
        width[i], spread[i] = _widen(width[i], spread[i], t[i], kind_tab[mat[i]], alpha_tab[mat[i]], diffuse_spread)


@_jit(inline=True)
def _widen(width, spread, t, kind, alpha, diffuse_spread):
    """One path of :func:`widen_cones`: its next ray's cone (width, spread) after a hit at distance ``t`` on a
    material of ``kind`` and GGX ``alpha``."""
    width = width + spread * np.float32(t)
    if kind == 0:
        spread += diffuse_spread
    elif kind == 1:
        spread += np.float32(2.0) * alpha
    return width, spread
