"""The fused bounce's per-hit material inputs (numba, through ``render.jit._jit``; ``render/fused_shading.py``).

:func:`shade_hit` is ``SurfaceShading.evaluate`` of one hit, the reference
of the groups of hits that the camera paths and the caustic light paths
evaluate together (``fused_shading_lanes``: the same numbers; the tests call
it per hit as :func:`shade_hit_apart`):
the connected material's nodes evaluated at the hit (primvars interpolated
with the hit's barycentrics as ``shading.interpolate_primvar`` does; textures
through ``texture_kernels``' own lookup helpers, ``_st_at_hit``, ``_map_taps``
and ``_map_rgba``, the footprint the path's ray cone, ``_footprint``), each
connection's channels and factor written over the material's constant
inputs, the BSDF derived (``bsdf_kernels._derive_one``) into the scratch
column, the shading normal bent by a normal map (``texture_kernels._bend``).
Float32 arithmetic in the wavefront's order: the same numbers as the compiled
``texturing`` stage.

The tables are four arrays (``fused_shading.shading_tables``): ``ints``
(int64) and ``flts`` (float32) hold every small table as a section starting
where ``ints``' header (:data:`HEADER` entries, ``H_*``) says, ``tri`` the
per-triangle rows, ``texels`` every texture. Few arrays on purpose: numba
counts references to every array a function holds, and in code called per
hit those atomic counts cost more than the lookups (with a table each, some
80 per hit, 1.8 us). Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import _derive_one
from semantics_cli.render.jit import _jit
from semantics_cli.render.texture_kernels import _bend, _footprint, _map_rgba, _map_taps, _st_at_hit, _widen

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)

#: ``ints``' header: scalars, then where each section of ``ints`` (int64) or ``flts`` (float32) starts.
(H_T, H_STROWS, H_M, H_CONES,
 H_STARTS, H_CNODE, H_CINPUT, H_CCHAN, H_CST, H_SPEC, H_NKIND, H_NREF, H_NST, H_NWRAP, H_TCHAN, H_TLVL, H_TFIRST,
 H_LW, H_LH, H_LO, H_PVDIM, H_NGRP, H_TC0, H_TEND,
 H_FACTOR, H_INPUTS, H_NVAL, H_NXF, H_NDET, H_NSCALE, H_NBIAS, H_NSTFB, H_TUNIT, H_TFULL, H_SCALARS) = range(35)
HEADER = 35


@_jit(inline=True)
def _pick(c, v0, v1, v2, v3):
    if c == 0:
        return v0
    if c == 1:
        return v1
    if c == 2:
        return v2
    return v3


@_jit(inline=True)
def primvar_at(tri, r, d, a, b, v0, v1, v2, v3):
    """A primvar's ``d`` channels at barycentrics (``a``, ``b``) from row ``r``'s corner values (columns 0-3, 4-7,
    8-11 of ``tri``), the rest of (``v0`` .. ``v3``) kept (``shading.interpolate_primvar``)."""
    w0 = _F1 - a - b
    v0 = tri[r, 0] * w0 + tri[r, 4] * a + tri[r, 8] * b
    if d > 1:
        v1 = tri[r, 1] * w0 + tri[r, 5] * a + tri[r, 9] * b
    if d > 2:
        v2 = tri[r, 2] * w0 + tri[r, 6] * a + tri[r, 10] * b
    if d > 3:
        v3 = tri[r, 3] * w0 + tri[r, 7] * a + tri[r, 11] * b
    return v0, v1, v2, v3


@_jit(inline=True)
def shade_hit(m, col, prim, a, b, t_hit, dx, dy, dz, gx, gy, gz, nx, ny, nz, front, cone_w, cone_s,
              mat_kind, block, ints, flts, tri, texels):
    """The material column a hit on material row ``m`` reads and its shading normal: ``m`` and ``n`` as they
    are when the row has no connected input, else ``col`` (the scratch column, written here) and the normal
    bent by the row's normal map. ``cone_w``, ``cone_s``: the path's ray cone (read when the frame follows
    cones); ``mat_kind`` the material kinds and ``block`` the float32 material tables
    (``fused_shading.scratch_materials``); ``ints``, ``flts``, ``tri``, ``texels``: ``fused_shading.shading_tables``
    (all of them best ``jit._unowned``: no reference counts per hit)."""
    c0 = ints[ints[H_STARTS] + m]
    c1 = ints[ints[H_STARTS] + m + 1]
    if c0 == c1:  # (callers test :func:`connected` first)
        return m, nx, ny, nz
    t = ints[H_T]
    has_fp = ints[H_CONES] != 0
    fp = _footprint(cone_w, cone_s, t_hit, dx, dy, dz, gx, gy, gz) if has_fp else _F0
    mm = ints[H_M]
    k = ints[H_INPUTS] + m
    b0, b1, b2 = flts[k], flts[k + mm], flts[k + 2 * mm]
    s0, s1, s2 = flts[k + 3 * mm], flts[k + 4 * mm], flts[k + 5 * mm]
    e0, e1, e2 = flts[k + 6 * mm], flts[k + 7 * mm], flts[k + 8 * mm]
    metallic, roughness, ior = flts[k + 9 * mm], flts[k + 10 * mm], flts[k + 11 * mm]
    coat, coat_r = flts[k + 12 * mm], flts[k + 13 * mm]
    last = -1
    last_group = -1
    taps = (False, np.int64(0), np.int64(0), np.int64(0), np.int64(0), np.int64(0), False, False, False, False,
            _F0, _F0)
    v0 = v1 = v2 = v3 = _F0
    bend = -1
    x = y = z = _F0
    for j in range(c0, c1):
        q = ints[ints[H_CNODE] + j]
        if q != last:  # connections sharing a node (sorted together) read it once
            kind = ints[ints[H_NKIND] + q]
            ref = ints[ints[H_NREF] + q]
            # (the nodes' code is here rather than in helpers: every array a helper binds costs two calls into
            # numba's reference counting per hit)
            if kind == 2:  # a texture through an st primvar: its group's rows found once
                group = ints[ints[H_NGRP] + q]
                if group != last_group:
                    r = ints[ints[H_NST] + q] * t + prim
                    xf = ints[H_NXF] + 6 * q
                    fb = ints[H_NSTFB] + 2 * q
                    s, tt = _st_at_hit(tri, r, tri[r, 6] > _F0, flts[fb], flts[fb + 1], flts[xf], flts[xf + 1],
                                       flts[xf + 2], flts[xf + 3], flts[xf + 4], flts[xf + 5], a, b)
                    f = fp * tri[r, 7] * flts[ints[H_NDET] + q] if has_fp else _F0
                    l0 = ints[ints[H_TLVL] + ref]
                    wrap = ints[H_NWRAP] + 2 * q
                    taps = _map_taps(ints, ints[H_LW] + l0, ints[H_LH] + l0, ints[H_LO] + l0,
                                     ints[ints[H_TEND] + ref] - l0 - 1, ints[ints[H_TFIRST] + ref],
                                     flts[ints[H_TFULL] + ref], s, tt, f, has_fp, ints[wrap], ints[wrap + 1])
                    last_group = group
                v0, v1, v2, v3 = _map_rgba(texels, ints[ints[H_TC0] + ref], ints[ints[H_TCHAN] + ref],
                                           flts[ints[H_TUNIT] + ref], taps)
                sc = ints[H_NSCALE] + 4 * q
                bi = ints[H_NBIAS] + 4 * q
                v0, v1 = v0 * flts[sc] + flts[bi], v1 * flts[sc + 1] + flts[bi + 1]
                v2, v3 = v2 * flts[sc + 2] + flts[bi + 2], v3 * flts[sc + 3] + flts[bi + 3]
            else:  # a constant, or a primvar's fallback
                v = ints[H_NVAL] + 4 * q
                v0, v1, v2, v3 = flts[v], flts[v + 1], flts[v + 2], flts[v + 3]
                r = ints[H_STROWS] + ref * t + prim
                if kind == 1 and tri[r, 12] > _F0:  # a primvar (``shading.interpolate_primvar``)
                    v0, v1, v2, v3 = primvar_at(tri, r, ints[ints[H_PVDIM] + ref], a, b, v0, v1, v2, v3)
            last = q
        ch = ints[H_CCHAN] + 3 * j
        fa = ints[H_FACTOR] + 3 * j
        p0 = _pick(ints[ch], v0, v1, v2, v3) * flts[fa]
        p1 = _pick(ints[ch + 1], v0, v1, v2, v3) * flts[fa + 1]
        p2 = _pick(ints[ch + 2], v0, v1, v2, v3) * flts[fa + 2]
        code = ints[ints[H_CINPUT] + j]
        if code == 0:
            b0, b1, b2 = p0, p1, p2
        elif code == 1:
            s0, s1, s2 = p0, p1, p2
        elif code == 2:
            e0, e1, e2 = p0, p1, p2
        elif code == 3:
            metallic = p0
        elif code == 4:
            roughness = p0
        elif code == 5:
            ior = p0
        elif code == 6:
            coat = p0
        elif code == 7:
            coat_r = p0
        else:  # a normal map (bends only through a texture's st derivatives)
            bend = ints[ints[H_CST] + j]
            x, y, z = p0, p1, p2
    glass = mat_kind[m] == 2
    sc = ints[H_SCALARS]
    (_, d0, d1, d2, f00, f01, f02, em0, em1, em2, alpha, eta, _, _) = _derive_one(
        b0, b1, b2, s0, s1, s2, e0, e1, e2, ints[ints[H_SPEC] + m] != 0, metallic, roughness, ior, coat, coat_r,
        glass, flts[sc + 2])
    mat_kind[col] = mat_kind[m]
    block[0, col], block[1, col], block[2, col] = d0, d1, d2  # diffuse
    block[3, col], block[4, col], block[5, col] = f00, f01, f02  # f0
    block[6, col] = alpha
    block[7, col] = eta
    block[8, col], block[9, col], block[10, col] = em0, em1, em2  # emission
    if glass:  # the first-hit albedo (``MaterialTable.first_hit_albedo``)
        block[11, col] = block[12, col] = block[13, col] = _F1
    else:
        block[11, col] = min(d0 + f00, _F1)
        block[12, col] = min(d1 + f01, _F1)
        block[13, col] = min(d2 + f02, _F1)
    r = bend * t + prim
    if bend >= 0 and tri[r, 14] > _F0:
        nx, ny, nz = _bend(x, y, z, nx, ny, nz, gx, gy, gz, front, tri[r, 8], tri[r, 9], tri[r, 10], tri[r, 11],
                           tri[r, 12], tri[r, 13], flts[sc])
    return col, nx, ny, nz


@_jit(nrt=False)
def shade_hit_apart(m, col, prim, a, b, t_hit, dx, dy, dz, gx, gy, gz, nx, ny, nz, front, cone_w, cone_s,
                    mat_kind, block, ints, flts, tri, texels):
    """:func:`shade_hit` as a kernel of its own, callable per hit (from Python too): the lanes' reference in
    ``tests/test_render_fused_textures.py`` (a textured hit costs what it does inlined: 169-186 against 175-188 ns,
    measured alone on the textures bench's 0.93 M camera hits)."""
    return shade_hit(m, col, prim, a, b, t_hit, dx, dy, dz, gx, gy, gz, nx, ny, nz, front, cone_w, cone_s,
                     mat_kind, block, ints, flts, tri, texels)


@_jit(inline=True)
def connected(m, ints):
    """Material row ``m`` has connected inputs (:func:`shade_hit` has something to do: test this first, it binds
    one array where ``shade_hit`` binds six)."""
    return ints[ints[H_STARTS] + m] != ints[ints[H_STARTS] + m + 1]


@_jit(inline=True)
def widen(cone_w, cone_s, t_hit, kind, alpha, diffuse_spread):
    """The path's next cone after its hit at ``t_hit`` on a material of ``kind`` and GGX ``alpha``
    (``path.widen_cones``: ``texture_kernels._widen``; ``diffuse_spread``: ``path.DIFFUSE_CONE_SPREAD``)."""
    return _widen(cone_w, cone_s, t_hit, kind, alpha, diffuse_spread)
