"""The fused bounce's per-hit material inputs (numba, through ``render.jit._jit``; ``render/fused_shading.py``).

:func:`shade_hit` is ``SurfaceShading.evaluate`` of one hit, inlined into
``fused_kernels.trace_paths`` right after the hit's material row is known:
the connected material's nodes evaluated at the hit (primvars interpolated
with the hit's barycentrics as ``shading.interpolate_primvar`` does; textures
through ``texture_kernels``' own lookup helpers, the footprint the path's ray
cone, ``texture_kernels._footprint``), each connection's channels and factor
written over the material's constant inputs, the BSDF derived
(``bsdf_kernels._derive_one``) into the scratch column, the shading normal
bent by a normal map (``texture_kernels._bend``). Float32 arithmetic in the
wavefront's order: the same numbers as the compiled ``texturing`` stage.
Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import _derive_one
from semantics_cli.render.jit import _jit
from semantics_cli.render.texture_kernels import _bend, _footprint, _map_rgba, _map_taps, _st_at_hit, _widen

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)


@_jit(inline=True)
def _node_rgba(q, prim, a, b, fp, tables):
    """RGBA of node ``q`` at a hit on triangle ``prim`` (barycentrics ``a``, ``b``; world footprint ``fp``, read when
    the frame follows cones). (Few arguments: Python passes a call of more than 30 as ``*args``, which numba's
    inliner refuses.)"""
    (_, has_fp, _, _, _, _, _, _, _, _, _, _,
     node_kind, node_ref, node_st, node_val, node_xf, node_det, node_wrap, node_scale, node_bias, node_stfb,
     tri_st, st_has, st_ratio, _, _, _, pv_corner, pv_has, pv_dim,
     texels, tex_unit, tex_chan, tex_lvl, tex_first, tex_full, lvl_w, lvl_h, lvl_off) = tables
    kind = node_kind[q]
    if kind == 1:  # a primvar: the three corners interpolated, the fallback past its components or unauthored
        j = node_ref[q]
        v0, v1, v2, v3 = node_val[q, 0], node_val[q, 1], node_val[q, 2], node_val[q, 3]
        if pv_has[j, prim]:
            d = pv_dim[j]
            w0 = _F1 - a - b
            row = pv_corner[j, prim]
            v0 = row[0] * w0 + row[4] * a + row[8] * b
            if d > 1:
                v1 = row[1] * w0 + row[5] * a + row[9] * b
            if d > 2:
                v2 = row[2] * w0 + row[6] * a + row[10] * b
            if d > 3:
                v3 = row[3] * w0 + row[7] * a + row[11] * b
        return v0, v1, v2, v3
    if kind == 2:  # a texture through an st primvar
        x = node_ref[q]
        s_ = node_st[q]
        s, t = _st_at_hit(tri_st[s_], st_has[s_], node_stfb[q], node_xf[q], prim, a, b)
        f = fp * st_ratio[s_, prim] * node_det[q] if has_fp else _F0
        l0 = tex_lvl[x]
        l1 = tex_lvl[x + 1]
        taps = _map_taps(lvl_w[l0:l1], lvl_h[l0:l1], lvl_off[l0:l1], tex_first[x], tex_full[x], s, t, f, has_fp,
                         node_wrap[q, 0], node_wrap[q, 1])
        r, g, bb, al = _map_rgba(texels, 0, tex_chan[x], tex_unit[x], taps)
        return (r * node_scale[q, 0] + node_bias[q, 0], g * node_scale[q, 1] + node_bias[q, 1],
                bb * node_scale[q, 2] + node_bias[q, 2], al * node_scale[q, 3] + node_bias[q, 3])
    return node_val[q, 0], node_val[q, 1], node_val[q, 2], node_val[q, 3]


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
def shade_hit(m, col, prim, a, b, t_hit, dx, dy, dz, gx, gy, gz, nx, ny, nz, front, cone_w, cone_s,
              mat_kind, diffuse_tab, f0_tab, alpha_tab, ior_tab, emission_tab, albedo_tab, tables):
    """The material column a hit on material row ``m`` reads and its shading normal: ``m`` and ``n`` as they
    are when the row has no connected input, else ``col`` (the scratch column, written here) and the normal
    bent by the row's normal map. ``cone_w``, ``cone_s``: the path's ray cone (read when the frame follows
    cones); ``tables``: ``fused_shading.shading_tables``."""
    floor, cones, starts, conn_node, conn_input = tables[0], tables[1], tables[3], tables[4], tables[5]
    conn_chan, conn_factor, conn_st, inputs, spec_wf, alpha_min = tables[6], tables[7], tables[8], tables[9], \
        tables[10], tables[11]
    tangent, bitangent, tangent_ok = tables[25], tables[26], tables[27]
    c0 = starts[m]
    c1 = starts[m + 1]
    if c0 == c1:
        return m, nx, ny, nz
    fp = _footprint(cone_w, cone_s, t_hit, dx, dy, dz, gx, gy, gz) if cones else _F0
    b0, b1, b2 = inputs[0, m], inputs[1, m], inputs[2, m]
    s0, s1, s2 = inputs[3, m], inputs[4, m], inputs[5, m]
    e0, e1, e2 = inputs[6, m], inputs[7, m], inputs[8, m]
    metallic, roughness, ior = inputs[9, m], inputs[10, m], inputs[11, m]
    coat, coat_r = inputs[12, m], inputs[13, m]
    last = -1
    v0 = v1 = v2 = v3 = _F0
    bend = -1
    x = y = z = _F0
    for j in range(c0, c1):
        q = conn_node[j]
        if q != last:  # connections sharing a node (sorted together) read it once
            v0, v1, v2, v3 = _node_rgba(q, prim, a, b, fp, tables)
            last = q
        p0 = _pick(conn_chan[j, 0], v0, v1, v2, v3) * conn_factor[j, 0]
        p1 = _pick(conn_chan[j, 1], v0, v1, v2, v3) * conn_factor[j, 1]
        p2 = _pick(conn_chan[j, 2], v0, v1, v2, v3) * conn_factor[j, 2]
        code = conn_input[j]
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
            bend = conn_st[j]
            x, y, z = p0, p1, p2
    glass = mat_kind[m] == 2
    (_, d0, d1, d2, f00, f01, f02, em0, em1, em2, alpha, eta, _, _) = _derive_one(
        b0, b1, b2, s0, s1, s2, e0, e1, e2, spec_wf[m], metallic, roughness, ior, coat, coat_r, glass, alpha_min)
    mat_kind[col] = mat_kind[m]
    diffuse_tab[0, col], diffuse_tab[1, col], diffuse_tab[2, col] = d0, d1, d2
    f0_tab[0, col], f0_tab[1, col], f0_tab[2, col] = f00, f01, f02
    emission_tab[0, col], emission_tab[1, col], emission_tab[2, col] = em0, em1, em2
    alpha_tab[col] = alpha
    ior_tab[col] = eta
    if glass:
        albedo_tab[0, col] = albedo_tab[1, col] = albedo_tab[2, col] = _F1
    else:
        albedo_tab[0, col] = min(d0 + f00, _F1)
        albedo_tab[1, col] = min(d1 + f01, _F1)
        albedo_tab[2, col] = min(d2 + f02, _F1)
    if bend >= 0 and tangent_ok[bend, prim]:
        nx, ny, nz = _bend(x, y, z, nx, ny, nz, gx, gy, gz, front, tangent[bend], bitangent[bend], prim, floor)
    return col, nx, ny, nz


@_jit(inline=True)
def widen(cone_w, cone_s, t_hit, kind, alpha, tables):
    """The path's next cone after its hit at ``t_hit`` on a material of ``kind`` and GGX ``alpha``
    (``path.widen_cones``: ``texture_kernels._widen``, the diffuse spread ``tables[2]``)."""
    return _widen(cone_w, cone_s, t_hit, kind, alpha, tables[2])
