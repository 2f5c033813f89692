"""A group's hits on connected materials in lanes (numba, through ``render.jit._jit``): the fused bounce's textures.

:func:`shade_lanes` is :func:`fused_shading_kernels.shade_hit` of up to
:data:`LANES` hits at once, the same numbers bit for bit: the fused bounce
(``fused_kernels._bounces``) queues a group's hits on connected materials after
their interactions, and this evaluates them material by material (a group of
one material where the caller wrote it; else each material's hits copied into
the first columns of the work rows), in flat rows ``LANES`` apart as
``vertex_lanes`` keeps them, every step a loop over the material's hits: the
constant inputs, the ray cone's footprint; per texture group the texture
coordinates, the mip level's ``log2`` (a libm call: a loop of its own), the
level (``texture_kernels._map_taps``' coin flip between the two around it), the
level's size and first row, the bilinear taps; per texture its reads
(``_map_rgba``'s); per connection its channel picks; then the BSDF derivation
(``bsdf_kernels._derive_one``), the triangles' st derivatives and the normal
map's bend (``texture_kernels._bend``). The tables are decoded once per
material and group rather than once per hit. A loop that reads a table by an
index it computed (triangle rows, levels, texels) stays scalar (LLVM cannot
bound those reads against the rows the loop writes), so such reads are loops of
their own and the arithmetic between them runs in loops over the work rows
alone, which LLVM vectorises (``zmm``-wide on AVX-512); no fast-math, so every
lane rounds as the per-hit code does.

Measured alone on the textures bench's camera hits (230,400 hits on one
material, three 1024^2 maps read through one texture group, 64 a group; the
three alternated 21 times in one process; best / median ns per hit):
``shade_hit`` 151 / 194, this module with one loop per step 99 / 120, with the
indexed reads apart and a one-material group in place 54 / 80; the hits in a
random order 144 / 157, 95 / 106, 50 / 57. Where no black wrap mode can put a tap outside the image, the
reads wait on no inside flag (the texel reads are some 57 % of the lanes' time, sampled by ``perf``): 47-51 /
49-81 -> 44-48 / 48-74 ns per hit in pixel order, 49-52 / 61-68 -> 48-50 / 56-60 in a random order (two runs).

The caller writes hit ``c``'s inputs into column ``c`` of ``lf`` / ``li``
(rows ``L_*`` / ``LI_*``; both ``W_ROWS`` / ``WI_ROWS`` rows long), reads its
material from column ``li[LI_COL]`` of the material tables
(``fused_shading.scratch_materials(lanes=LANES)``: a column per lane) and its
bent normal from rows ``L_N`` of ``lf`` (:func:`bent_normal`). Nothing here
imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import _derive_one
from semantics_cli.render.fused_shading_kernels import (
    H_CCHAN,
    H_CINPUT,
    H_CNODE,
    H_CONES,
    H_CST,
    H_FACTOR,
    H_INPUTS,
    H_LH,
    H_LO,
    H_LW,
    H_M,
    H_NBIAS,
    H_NDET,
    H_NGRP,
    H_NKIND,
    H_NREF,
    H_NSCALE,
    H_NST,
    H_NSTFB,
    H_NVAL,
    H_NWRAP,
    H_NXF,
    H_PVDIM,
    H_SCALARS,
    H_SPEC,
    H_STARTS,
    H_STROWS,
    H_T,
    H_TC0,
    H_TCHAN,
    H_TEND,
    H_TFIRST,
    H_TFULL,
    H_TLVL,
    H_TUNIT,
    _pick,
    primvar_at,
)
from semantics_cli.render.jit import _jit
from semantics_cli.render.texture_kernels import _bend, _footprint, _lerp2, _level_choice, _st_at_hit, _taps
from semantics_cli.render.vertex_lanes import LANES

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_L = LANES

#: The caller's float32 rows (``lf``: flat, row ``r`` of hit ``c`` at ``r * LANES + c``): barycentrics, distance,
#: direction, geometric and shading normals (the shading normal overwritten with the bent one), the ray cone
#: (width, spread).
L_A, L_B, L_T, L_D, L_G, L_N, L_CW, L_CS, L_ROWS = 0, 1, 2, 3, 6, 9, 12, 13, 14
#: The caller's int64 rows (``li``, flat): material row, triangle, front side (0/1), the material column to write.
LI_M, LI_PRIM, LI_FRONT, LI_COL, LI_ROWS = 0, 1, 2, 3, 4
#: Work rows (``wf`` float32, flat): the caller's rows of one material's hits (0 .. L_ROWS - 1), then texture
#: coordinates, the group's footprint, bilinear weights, a node's RGBA, the 14 BSDF inputs (``shade_hit``'s
#: order: base 3, specular 3, emissive 3, metallic, roughness, ior, coat, coat roughness), a normal map's
#: tangent-space normal, the cone's footprint, the level's log2, the derived columns (``BLOCK_ROWS``' order).
W_S, W_TT, W_FP, W_FX, W_FY, W_V, W_IN, W_X, W_FB, W_LOD, W_OUT = 14, 15, 16, 17, 18, 19, 23, 37, 40, 41, 42
W_TB = 56
W_ROWS = 63
#: Work int rows (``wi`` int64, flat): the caller's rows of one material's hits (0 .. LI_ROWS - 1), each one's
#: caller column, the bilinear taps' texel rows, their inside flags (bits), whether the level is the single texel,
#: the level's first texel row, the caller's columns done, the mip level and its width and height.
WI_POS, WI_R, WI_K, WI_SINGLE, WI_BASE, WI_DONE, WI_LEVEL, WI_W, WI_H, WI_ROWS = 4, 5, 9, 13, 14, 15, 16, 17, 18, 19
#: Where each input code (``fused_shading``'s ``INPUT_CODES`` 0-7) writes in the ``W_IN`` rows.
_SLOT = (0, 3, 6, 9, 10, 11, 12, 13)


@_jit(nrt=False)
def shade_lanes(count, lf, li, wf, wi, mat_kind, block, ints, flts, tri, texels):
    """Evaluate the ``count`` hits in the first columns of ``lf`` / ``li`` (module docstring): material by
    material, each material's hits copied into the first columns of the work rows (loops from 0: what lets LLVM
    see the indices non-negative and vectorise them).

    One call site of the inlined :func:`_material_run` for both cases (a group of one material evaluated where
    the caller wrote it; else one material's hits at a time in the work rows): every site is a copy of the
    whole evaluation for numba to type and LLVM to compile, and with two this kernel took 147 s of a first
    render's compile (2-core AVX-512 EPYC, 2026-12-25)."""
    m = li[LI_M * _L]
    uniform = True
    for u in range(1, count):
        if li[LI_M * _L + u] != m:
            uniform = False
    if not uniform:
        for u in range(count):
            wi[WI_DONE * _L + u] = 0
    u = 0
    while u < count:
        if uniform:  # one material (the usual group): evaluated where the caller wrote it
            k, rf, ri = count, lf, li
            u = count
        else:
            if wi[WI_DONE * _L + u] != 0:
                u += 1
                continue
            m = li[LI_M * _L + u]
            k = 0
            for v in range(u, count):
                if wi[WI_DONE * _L + v] == 0 and li[LI_M * _L + v] == m:
                    wi[WI_POS * _L + k] = v
                    wi[WI_DONE * _L + v] = 1
                    k += 1
            for r in range(L_ROWS):
                for x in range(k):
                    wf[r * _L + x] = lf[r * _L + wi[WI_POS * _L + x]]
            for r in range(LI_ROWS):
                for x in range(k):
                    wi[r * _L + x] = li[r * _L + wi[WI_POS * _L + x]]
            rf, ri = wf, wi
            u += 1
        _material_run(m, k, rf, ri, mat_kind, block, ints, flts, tri, texels)
        if not uniform:
            for x in range(k):  # the bent normals back in the caller's columns
                p = wi[WI_POS * _L + x]
                lf[L_N * _L + p] = wf[L_N * _L + x]
                lf[(L_N + 1) * _L + p] = wf[(L_N + 1) * _L + x]
                lf[(L_N + 2) * _L + p] = wf[(L_N + 2) * _L + x]


@_jit(inline=True)
def _levels_taps(k, wf, wi, ints, lw, lh, lo, top, first, full, has_fp, ws, wt):
    """``texture_kernels._map_taps`` of the run's hits: the level's log2 in a loop of its own (a libm call keeps a
    loop scalar), the rest in one loop."""
    if has_fp and top > 0:
        for u in range(k):
            wf[W_LOD * _L + u] = np.log2(max(wf[W_FP * _L + u] * full, np.float32(1e-30))) - np.float32(first)
    for u in range(k):  # the level (vectorised)
        level = 0
        if has_fp and top > 0:
            lod = min(max(wf[W_LOD * _L + u], _F0), np.float32(top))
            level = np.int64(np.floor(lod))
            frac = lod - np.float32(level)
            if frac > _F0 and _level_choice(wf[W_S * _L + u], wf[W_TT * _L + u]) < frac:
                level += 1
        wi[WI_LEVEL * _L + u] = level
    for u in range(k):  # its size and first row (indexed reads)
        level = np.uint64(wi[WI_LEVEL * _L + u])
        wi[WI_W * _L + u] = ints[lw + level]
        wi[WI_H * _L + u] = ints[lh + level]
        wi[WI_BASE * _L + u] = ints[lo + level]
    one = ints[np.uint64(lw + top)] == 1 and ints[np.uint64(lh + top)] == 1 and ws != 0 and wt != 0
    for u in range(k):  # the bilinear taps (vectorised)
        base = wi[WI_BASE * _L + u]
        r00, r10, r01, r11, k00, k10, k01, k11, fx, fy = _taps(wi[WI_W * _L + u], wi[WI_H * _L + u], base,
                                                               wf[W_S * _L + u], wf[W_TT * _L + u], ws, wt)
        single = one and wi[WI_LEVEL * _L + u] == top
        if single:
            r00 = r10 = r01 = r11 = base
            k00 = k10 = k01 = k11 = True
            fx = fy = _F0
        wi[WI_SINGLE * _L + u] = 1 if single else 0
        wi[WI_R * _L + u] = r00
        wi[(WI_R + 1) * _L + u] = r10
        wi[(WI_R + 2) * _L + u] = r01
        wi[(WI_R + 3) * _L + u] = r11
        wi[WI_K * _L + u] = (1 if k00 else 0) | (2 if k10 else 0) | (4 if k01 else 0) | (8 if k11 else 0)
        wf[W_FX * _L + u] = fx
        wf[W_FY * _L + u] = fy


@_jit(inline=True)
def _read(texels, r, c, unit, ok):
    return np.float32(texels[np.uint64(r), np.uint64(c)]) * unit if ok else _F0


@_jit(inline=True)
def _reads(k, wf, wi, texels, c0, c, unit, sc0, sc1, sc2, sc3, bi0, bi1, bi2, bi3, inside):
    """``texture_kernels._map_rgba`` of the run's hits at their taps, scaled and biased, into rows ``W_V``;
    ``inside`` (a constant where it is inlined): no tap can lie outside the image (no black wrap), so no read
    waits on its flag."""
    for u in range(k):
        if inside:
            k00 = k10 = k01 = k11 = True
        else:
            kb = wi[WI_K * _L + u]
            k00, k10, k01, k11 = (kb & 1) != 0, (kb & 2) != 0, (kb & 4) != 0, (kb & 8) != 0
        r00, r10, r01, r11 = wi[WI_R * _L + u], wi[(WI_R + 1) * _L + u], wi[(WI_R + 2) * _L + u], wi[(WI_R + 3) * _L + u]
        fx, fy = wf[W_FX * _L + u], wf[W_FY * _L + u]
        if wi[WI_SINGLE * _L + u] != 0:
            base = wi[WI_BASE * _L + u]
            v0 = np.float32(texels[base, c0]) * unit
            v1 = np.float32(texels[base, c0 + min(1, c - 1)]) * unit
            v2 = np.float32(texels[base, c0 + min(2, c - 1)]) * unit
            v3 = np.float32(texels[base, c0 + min(3, c - 1)]) * unit
        else:
            v0 = _lerp2(_read(texels, r00, c0, unit, k00), _read(texels, r10, c0, unit, k10),
                        _read(texels, r01, c0, unit, k01), _read(texels, r11, c0, unit, k11), fx, fy)
            v1 = v2 = v3 = _F0
            if c > 1:
                v1 = _lerp2(_read(texels, r00, c0 + 1, unit, k00), _read(texels, r10, c0 + 1, unit, k10),
                            _read(texels, r01, c0 + 1, unit, k01), _read(texels, r11, c0 + 1, unit, k11), fx, fy)
            if c > 2:
                v2 = _lerp2(_read(texels, r00, c0 + 2, unit, k00), _read(texels, r10, c0 + 2, unit, k10),
                            _read(texels, r01, c0 + 2, unit, k01), _read(texels, r11, c0 + 2, unit, k11), fx, fy)
            if c > 3:
                v3 = _lerp2(_read(texels, r00, c0 + 3, unit, k00), _read(texels, r10, c0 + 3, unit, k10),
                            _read(texels, r01, c0 + 3, unit, k01), _read(texels, r11, c0 + 3, unit, k11), fx, fy)
        if c >= 3:
            r, g, bb = v0, v1, v2
        else:
            r = g = bb = v0
        al = (v1 if c == 2 else v3) if (c == 2 or c == 4) else _F1
        wf[W_V * _L + u] = r * sc0 + bi0
        wf[(W_V + 1) * _L + u] = g * sc1 + bi1
        wf[(W_V + 2) * _L + u] = bb * sc2 + bi2
        wf[(W_V + 3) * _L + u] = al * sc3 + bi3


@_jit(inline=True)
def _material_run(m, n, wf, wi, mat_kind, block, ints, flts, tri, texels):
    """``shade_hit`` of the ``n`` hits in the work rows' first columns, all on material row ``m``, step by step
    over the hits (module docstring)."""
    c0 = ints[ints[H_STARTS] + m]
    c1 = ints[ints[H_STARTS] + m + 1]
    t = ints[H_T]
    has_fp = ints[H_CONES] != 0
    mm = ints[H_M]
    kin = ints[H_INPUTS] + m
    for x in range(14):  # the material's constant inputs (b, s, e, metallic, roughness, ior, coat, coat_r)
        c = flts[kin + x * mm]
        for u in range(n):
            wf[(W_IN + x) * _L + u] = c
    if has_fp:
        for u in range(n):
            wf[W_FB * _L + u] = _footprint(
                wf[L_CW * _L + u], wf[L_CS * _L + u], wf[L_T * _L + u], wf[L_D * _L + u], wf[(L_D + 1) * _L + u],
                wf[(L_D + 2) * _L + u], wf[L_G * _L + u], wf[(L_G + 1) * _L + u], wf[(L_G + 2) * _L + u])
    last = -1
    last_group = -1
    bend = -1
    ws = wt = 0
    for j in range(c0, c1):
        q = ints[ints[H_CNODE] + j]
        if q != last:  # connections sharing a node (sorted together) read it once
            kind = ints[ints[H_NKIND] + q]
            ref = ints[ints[H_NREF] + q]
            if kind == 2:  # a texture: its group's coordinates, level and taps once
                group = ints[ints[H_NGRP] + q]
                if group != last_group:
                    row = ints[ints[H_NST] + q] * t
                    xf = ints[H_NXF] + 6 * q
                    fb = ints[H_NSTFB] + 2 * q
                    det = flts[ints[H_NDET] + q]
                    fs, ft = flts[fb], flts[fb + 1]
                    m0, m1, m2 = flts[xf], flts[xf + 1], flts[xf + 2]
                    m3, m4, m5 = flts[xf + 3], flts[xf + 4], flts[xf + 5]
                    for u in range(n):
                        r = np.uint64(row + wi[LI_PRIM * _L + u])
                        s, tt = _st_at_hit(tri, r, tri[r, 6] > _F0, fs, ft, m0, m1, m2, m3, m4, m5,
                                           wf[L_A * _L + u], wf[L_B * _L + u])
                        wf[W_S * _L + u] = s
                        wf[W_TT * _L + u] = tt
                        wf[W_FP * _L + u] = wf[W_FB * _L + u] * tri[r, 7] * det if has_fp else _F0
                    l0 = ints[ints[H_TLVL] + ref]
                    wrap = ints[H_NWRAP] + 2 * q
                    ws, wt = ints[wrap], ints[wrap + 1]
                    lw, lh, lo = ints[H_LW] + l0, ints[H_LH] + l0, ints[H_LO] + l0
                    top = ints[ints[H_TEND] + ref] - l0 - 1
                    first, full = ints[ints[H_TFIRST] + ref], flts[ints[H_TFULL] + ref]
                    if ws == 2 and wt == 2:  # repeat (the usual case), its wrap code known to the compiler
                        _levels_taps(n, wf, wi, ints, lw, lh, lo, top, first, full, has_fp, 2, 2)
                    else:
                        _levels_taps(n, wf, wi, ints, lw, lh, lo, top, first, full, has_fp, ws, wt)
                    last_group = group
                sc = ints[H_NSCALE] + 4 * q
                bi = ints[H_NBIAS] + 4 * q
                tc0, tch, unit = ints[ints[H_TC0] + ref], ints[ints[H_TCHAN] + ref], flts[ints[H_TUNIT] + ref]
                if ws != 0 and wt != 0:  # no black wrap: every tap inside
                    _reads(n, wf, wi, texels, tc0, tch, unit, flts[sc], flts[sc + 1], flts[sc + 2], flts[sc + 3],
                           flts[bi], flts[bi + 1], flts[bi + 2], flts[bi + 3], True)
                else:
                    _reads(n, wf, wi, texels, tc0, tch, unit, flts[sc], flts[sc + 1], flts[sc + 2], flts[sc + 3],
                           flts[bi], flts[bi + 1], flts[bi + 2], flts[bi + 3], False)
            else:  # a constant, or a primvar's fallback
                v = ints[H_NVAL] + 4 * q
                f0, f1, f2, f3 = flts[v], flts[v + 1], flts[v + 2], flts[v + 3]
                row = ints[H_STROWS] + ref * t
                d = ints[ints[H_PVDIM] + ref]
                for u in range(n):
                    v0, v1, v2, v3 = f0, f1, f2, f3
                    r = np.uint64(row + wi[LI_PRIM * _L + u])
                    if kind == 1 and tri[r, 12] > _F0:  # a primvar (``shading.interpolate_primvar``)
                        v0, v1, v2, v3 = primvar_at(tri, r, d, wf[L_A * _L + u], wf[L_B * _L + u], v0, v1, v2, v3)
                    wf[W_V * _L + u] = v0
                    wf[(W_V + 1) * _L + u] = v1
                    wf[(W_V + 2) * _L + u] = v2
                    wf[(W_V + 3) * _L + u] = v3
            last = q
        ch = ints[H_CCHAN] + 3 * j
        fa = ints[H_FACTOR] + 3 * j
        k0, k1, k2 = ints[ch], ints[ch + 1], ints[ch + 2]
        fa0, fa1, fa2 = flts[fa], flts[fa + 1], flts[fa + 2]
        code = ints[ints[H_CINPUT] + j]
        if code < 8:
            slot = W_IN + _SLOT[code]
            three = code < 3
        else:  # a normal map (bends only through a texture's st derivatives)
            slot = W_X
            three = True
            bend = ints[ints[H_CST] + j]
        for u in range(n):
            v0, v1, v2, v3 = wf[W_V * _L + u], wf[(W_V + 1) * _L + u], wf[(W_V + 2) * _L + u], wf[(W_V + 3) * _L + u]
            wf[slot * _L + u] = _pick(k0, v0, v1, v2, v3) * fa0
        if three:
            for u in range(n):
                v0, v1, v2, v3 = wf[W_V * _L + u], wf[(W_V + 1) * _L + u], wf[(W_V + 2) * _L + u], wf[
                    (W_V + 3) * _L + u]
                wf[(slot + 1) * _L + u] = _pick(k1, v0, v1, v2, v3) * fa1
                wf[(slot + 2) * _L + u] = _pick(k2, v0, v1, v2, v3) * fa2
    glass = mat_kind[m] == 2
    spec = ints[ints[H_SPEC] + m] != 0
    sc = ints[H_SCALARS]
    amin = flts[sc + 2]
    for u in range(n):
        (_, d0, d1, d2, f00, f01, f02, em0, em1, em2, alpha, eta, _, _) = _derive_one(
            wf[W_IN * _L + u], wf[(W_IN + 1) * _L + u], wf[(W_IN + 2) * _L + u], wf[(W_IN + 3) * _L + u],
            wf[(W_IN + 4) * _L + u], wf[(W_IN + 5) * _L + u], wf[(W_IN + 6) * _L + u], wf[(W_IN + 7) * _L + u],
            wf[(W_IN + 8) * _L + u], spec, wf[(W_IN + 9) * _L + u], wf[(W_IN + 10) * _L + u],
            wf[(W_IN + 11) * _L + u], wf[(W_IN + 12) * _L + u], wf[(W_IN + 13) * _L + u], glass, amin)
        o = W_OUT * _L + u
        wf[o], wf[o + _L], wf[o + 2 * _L] = d0, d1, d2
        wf[o + 3 * _L], wf[o + 4 * _L], wf[o + 5 * _L] = f00, f01, f02
        wf[o + 6 * _L], wf[o + 7 * _L] = alpha, eta
        wf[o + 8 * _L], wf[o + 9 * _L], wf[o + 10 * _L] = em0, em1, em2
        if glass:  # the first-hit albedo (``MaterialTable.first_hit_albedo``)
            wf[o + 11 * _L] = wf[o + 12 * _L] = wf[o + 13 * _L] = _F1
        else:
            wf[o + 11 * _L] = min(d0 + f00, _F1)
            wf[o + 12 * _L] = min(d1 + f01, _F1)
            wf[o + 13 * _L] = min(d2 + f02, _F1)
    km = mat_kind[m]
    for u in range(n):
        col = np.uint64(wi[LI_COL * _L + u])  # (a column index >= 0: no wrap-around in the addresses)
        mat_kind[col] = km
        for r in range(14):
            block[r, col] = wf[(W_OUT + r) * _L + u]
    if bend >= 0:
        row = bend * t
        floor = flts[sc]
        for u in range(n):  # the triangles' st derivatives (indexed reads)
            r = np.uint64(row + wi[LI_PRIM * _L + u])
            for c in range(7):
                wf[(W_TB + c) * _L + u] = tri[r, np.uint64(8 + c)]
        for u in range(n):  # the bend (vectorised)
            nx, ny, nz = wf[L_N * _L + u], wf[(L_N + 1) * _L + u], wf[(L_N + 2) * _L + u]
            bx, by, bz = _bend(wf[W_X * _L + u], wf[(W_X + 1) * _L + u], wf[(W_X + 2) * _L + u], nx, ny, nz,
                               wf[L_G * _L + u], wf[(L_G + 1) * _L + u], wf[(L_G + 2) * _L + u],
                               wi[LI_FRONT * _L + u] != 0, wf[W_TB * _L + u], wf[(W_TB + 1) * _L + u],
                               wf[(W_TB + 2) * _L + u], wf[(W_TB + 3) * _L + u], wf[(W_TB + 4) * _L + u],
                               wf[(W_TB + 5) * _L + u], floor)
            ok = wf[(W_TB + 6) * _L + u] > _F0
            wf[L_N * _L + u] = bx if ok else nx
            wf[(L_N + 1) * _L + u] = by if ok else ny
            wf[(L_N + 2) * _L + u] = bz if ok else nz


@_jit(inline=True)
def queue(lf, li, c, a, b, t, dx, dy, dz, gx, gy, gz, nx, ny, nz, cone_w, cone_s, m, prim, front, col):
    """Hit ``c``'s inputs into column ``c`` of ``lf`` / ``li`` (what ``shade_hit`` takes of it; ``col``: the
    material column its BSDF is derived into)."""
    lf[L_A * _L + c] = a
    lf[L_B * _L + c] = b
    lf[L_T * _L + c] = t
    lf[L_D * _L + c], lf[(L_D + 1) * _L + c], lf[(L_D + 2) * _L + c] = dx, dy, dz
    lf[L_G * _L + c], lf[(L_G + 1) * _L + c], lf[(L_G + 2) * _L + c] = gx, gy, gz
    lf[L_N * _L + c], lf[(L_N + 1) * _L + c], lf[(L_N + 2) * _L + c] = nx, ny, nz
    lf[L_CW * _L + c] = cone_w
    lf[L_CS * _L + c] = cone_s
    li[LI_M * _L + c] = m
    li[LI_PRIM * _L + c] = prim
    li[LI_FRONT * _L + c] = 1 if front else 0
    li[LI_COL * _L + c] = col


@_jit(inline=True)
def bent_normal(lf, c):
    """Hit ``c``'s shading normal after :func:`shade_lanes` (bent by its normal map, if any)."""
    return lf[L_N * _L + c], lf[(L_N + 1) * _L + c], lf[(L_N + 2) * _L + c]
