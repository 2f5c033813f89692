"""Cut-outs and coverage in the fused bounce: closest hits and shadow rays past absent surfaces (numba, ``render/jit``).

``render/cutout.py``'s :class:`~semantics_cli.render.cutout.CutoutAccelerator`
per ray, for ``fused_kernels._bounces`` (tables:
``fused_presence.cutout_tables``). The lanes' entry points are inlined into
the bounce; the rounds past absent surfaces of a group's lanes
(:func:`_closest_past`, :func:`_occluded_past`, with :func:`_onward` and
:func:`_through` inlined into them) are kernels of their own that it calls once
per group on frames with cut-outs, compiled apart rather than into the bounce
(inlined, they made the bounce a function whose compile took about twice as
long: numba's passes grow faster than a function). Not per ray: a call passes every
array as its struct of fields by value, and the rounds' ~20 tables made a
called :func:`_onward` cost about 200 ns per continued ray (measured: the test's
cut-out layers rendered 1.3x slower); the caustic light paths, whose rays are
few, call :func:`through_apart` instead:

* :func:`closest_lanes` - a group's closest hits (``fused_lanes.closest_group``
  when the frame has no cut-outs); with cut-outs the first closest hit (ray by
  ray, ``fused_hits._closest``, or the group's packets, ``closest_group``),
  and while it is on a cut-out or coverage surface that is not there
  (:func:`_absent`: the opacity at the hit, :func:`_opacity`, against the
  threshold, or against the path's chance), the ray traced on from just past
  it (the hit point pushed to the far side of the triangle by its ray offset,
  the remaining extent), ray by ray, at most :data:`MAX_LAYERS` rounds, the
  last hit kept after them (``exhausted``); distances add up as the wrapper's do;
* :func:`occluded_lanes` - the queued shadow rays (``fused_lanes.occluded_group``
  without cut-outs); with them through the opaque objects' scene first (any
  hit blocks; ``occluded_group``, in packets where the frame traces them),
  then ray by ray through the cut-out objects' scene with the same rounds,
  blocked when a surface that is there lies within the ray's extent.

A coverage surface's chance is the spare number of the path's roulette pair at
the bounce (``path_stages.intersect``), a shadow ray's that turned by one half
(``scatter.trace_shadow_rays``), and each round turns it on by the golden
ratio (``CutoutAccelerator._continue``). The opacity is the lookup
``Presence.opacity`` makes: the finest mip level kept (no footprint), through
``texture_kernels``' own helpers; float32 arithmetic in the wrapper's order,
so the hits are the wavefront's bit for bit. ``counts`` (2,) int64 gathers the
rays continued (once per round) and the rays exhausted, the wrapper's
counters. Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import _F0, _F1
from semantics_cli.render.fused_hits import _closest
from semantics_cli.render.fused_lanes import (
    HF_A,
    HF_B,
    HF_CX,
    HF_T,
    HI_COPY,
    HI_CURVE,
    HI_HIT,
    HI_PRIM,
    _keep,
    closest_group,
    occluded_group,
)
from semantics_cli.render.fused_shading_kernels import _pick, primvar_at
from semantics_cli.render.jit import _jit
from semantics_cli.render.kernels import _uniforms
from semantics_cli.render.texture_kernels import _map_rgba, _map_taps, _st_at_hit

#: Rounds a ray may be continued past absent surfaces (``cutout.MAX_LAYERS``).
MAX_LAYERS = 32
_GOLDEN = np.float32(0.6180339887)  # ``cutout._GOLDEN``
_HALF = np.float32(0.5)
_INF = np.float32(np.inf)
_NO_COPY = np.int64(-1)


@_jit(inline=True)
def _spare(k, pair, pair_sobol, pair_keys, bits):
    """The second uniform of pair ``pair`` for path key ``k`` (``kernels._uniforms``' second number)."""
    return _uniforms(k, pair, pair_sobol, pair_keys, bits)[1]


@_jit(inline=True)
def _opacity(pm, prim, a, b, pm_i, pm_f, n_i, n_f, tx_i, tx_f, levels, tri, texels):
    """``Presence.opacity`` of one hit on row ``prim`` at barycentrics (``a``, ``b``) of presence material ``pm``:
    its constant opacity, or its connection's channel (times the factor) of the node's value there (a texture's
    finest level, a primvar interpolated, a constant)."""
    q = pm_i[pm, 1]
    if q < 0:
        return pm_f[pm, 1]
    kind = n_i[q, 0]
    v0, v1, v2, v3 = n_f[q, 0], n_f[q, 1], n_f[q, 2], n_f[q, 3]
    if kind == 2:  # a texture through an st primvar (``FrameTextures.lookup`` without a footprint)
        r = n_i[q, 2] + prim
        s, t = _st_at_hit(tri, r, tri[r, 6] > _F0, n_f[q, 18], n_f[q, 19], n_f[q, 4], n_f[q, 5], n_f[q, 6],
                          n_f[q, 7], n_f[q, 8], n_f[q, 9], a, b)
        p = n_i[q, 1]
        taps = _map_taps(levels, tx_i[p, 2], tx_i[p, 3], tx_i[p, 4], tx_i[p, 5], tx_i[p, 6], tx_f[p, 1], s, t, _F0,
                         False, n_i[q, 3], n_i[q, 4])
        v0, v1, v2, v3 = _map_rgba(texels, tx_i[p, 1], tx_i[p, 0], tx_f[p, 0], taps)
        v0, v1 = v0 * n_f[q, 10] + n_f[q, 14], v1 * n_f[q, 11] + n_f[q, 15]
        v2, v3 = v2 * n_f[q, 12] + n_f[q, 16], v3 * n_f[q, 13] + n_f[q, 17]
    elif kind == 1:  # a primvar (``shading.interpolate_primvar``; its fallback where the row does not author it)
        r = n_i[q, 1] + prim
        if tri[r, 12] > _F0:
            v0, v1, v2, v3 = primvar_at(tri, r, n_i[q, 2], a, b, v0, v1, v2, v3)
    return _pick(pm_i[pm, 2], v0, v1, v2, v3) * pm_f[pm, 2]


@_jit(inline=True)
def _absent(pm, prim, a, b, chance, layer, pm_i, pm_f, n_i, n_f, tx_i, tx_f, levels, tri, texels):
    """``Presence.absent`` of one hit in round ``layer``: a cut-out below its threshold, or a coverage surface
    whose opacity the ray's ``chance`` (turned by the golden ratio per round) reaches."""
    op = _opacity(pm, prim, a, b, pm_i, pm_f, n_i, n_f, tx_i, tx_f, levels, tri, texels)
    if pm_i[pm, 0] == 1:
        return op < pm_f[pm, 0]
    x = chance + np.float32(layer) * _GOLDEN
    return x - np.floor(x) >= op


@_jit(inline=True)
def _through(fn_closest, scene_row, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, tfar, ext, far, rows0, rows1,
             geo_off, geo_kind, geo_base, copy_base, copy_index, last, surf, chance, tabs, counts):
    """The closest hit of one ray that is there (``CutoutAccelerator._continue`` of one ray; ``ext`` float64 its
    extent, ``tfar`` that as Embree reads it; ``tabs`` the presence tables, :func:`_tables`): ``fused_hits._closest``'s
    tuple. (Under 30 arguments: a call with more is made through a tuple of them, which numba cannot inline.)"""
    first = _closest(fn_closest, scene_row, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, tfar, rows0, rows1,
                     geo_off, geo_kind, geo_base, copy_base, copy_index, last)
    return _onward(first, fn_closest, scene_row, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, ext, far, rows0,
                   rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last, surf, chance, tabs, counts)


@_jit(nrt=False)
def through_apart(fn_closest, scene_row, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, tfar, ext, far, rows0,
                  rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last, surf, chance, tabs, counts):
    """:func:`_through` as a kernel of its own, for the caustic light paths' vertices (``light_path_kernels``): one
    compiled copy for their first hits and camera connections on frames with cut-outs, where two inlined copies
    made most of that kernel's compile time (a call costs about 200 ns for its ~20 tables by value, on light-path
    rays of frames with both glass and cut-outs only)."""
    return _through(fn_closest, scene_row, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, tfar, ext, far, rows0,
                    rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last, surf, chance, tabs, counts)


@_jit(inline=True)
def _onward(first, fn_closest, scene_row, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, ext, far, rows0, rows1,
            geo_off, geo_kind, geo_base, copy_base, copy_index, last, surf, chance, tabs, counts):
    """:func:`_through` from the ray's first closest hit ``first`` (``fused_hits._closest``'s tuple, however it was
    traced): while the hit is on a surface that is absent there, the ray traced on from just past it."""
    hit, prim, copy, curve, t, a, bb, cx, cy, cz = first
    row_pm, pm_i, pm_f, n_i, n_f, tx_i, tx_f, levels, tri, texels = tabs
    layer = 0
    while hit and pm_i[row_pm[prim], 0] > 0:  # (copies' rows are always there)
        if not _absent(row_pm[prim], prim, a, bb, chance, layer, pm_i, pm_f, n_i, n_f, tx_i, tx_f, levels, tri,
                       texels):
            break
        if layer == MAX_LAYERS - 1:  # the last round's hit is kept
            counts[1] += 1
            break
        counts[0] += 1
        px = surf[prim, 0] + surf[prim, 3] * a + surf[prim, 6] * bb
        py = surf[prim, 1] + surf[prim, 4] * a + surf[prim, 7] * bb
        pz = surf[prim, 2] + surf[prim, 5] * a + surf[prim, 8] * bb
        gx, gy, gz = surf[prim, 9], surf[prim, 10], surf[prim, 11]
        side = _F1 if dx * gx + dy * gy + dz * gz > _F0 else -_F1
        k = side * surf[prim, 21]
        rest = max(ext - np.float64(t), 0.0)
        tf = np.float32(rest if rest <= far or rest != rest else far)
        h2, p2, c2, v2, t2, a2, b2, x2, y2, z2 = _closest(fn_closest, scene_row, scenes, parts, f, w, ptr,
                                                          px + gx * k, py + gy * k, pz + gz * k, dx, dy, dz, tf,
                                                          rows0, rows1, geo_off, geo_kind, geo_base, copy_base,
                                                          copy_index, last)
        if h2:
            prim, copy, curve, t, a, bb, cx, cy, cz = p2, c2, v2, t + t2, a2, b2, x2, y2, z2
        else:
            hit, prim, copy, curve, t, a, bb, cx, cy, cz = (False, np.int64(last), _NO_COPY, False, _INF, _F0, _F0,
                                                            _F0, _F0, _F0)
        layer += 1
    return hit, prim, copy, curve, t, a, bb, cx, cy, cz


@_jit(inline=True)
def _tables(cut):
    """The presence tables of ``cut`` (``fused_presence.cutout_tables``): presence material per row, the presence
    materials', nodes' and pyramids' tables, the levels, the per-triangle rows, the texels."""
    return cut[2], cut[3], cut[4], cut[5], cut[6], cut[7], cut[8], cut[9], cut[10], cut[11]


@_jit(inline=True)
def closest_lanes(width, fn_closest, fn_closest16, depth, scenes, parts, f, w, ptr, pk, pk_off, live, g0, gn,
                  state_o, state_d, stf, rows0, rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last, hi,
                  hf, rays, cut):
    """``fused_lanes.closest_group`` of the rays of bounce ``depth`` (the camera rays' scenes at 0, the later
    rays' after) with the frame's cut-outs (``cut``: ``fused_presence.cutout_tables``; off: ``closest_group``
    itself): each lane's closest hit that is there. Ray by ray (``width`` 1: :func:`_through`), or the group's
    first hits in packets (``closest_group``) and each lane whose hit is on a cut-out or coverage surface taken on
    ray by ray from there (:func:`_onward`); at ``depth`` 0 the camera ray's extent is ``tmax`` (float64), later
    ones have none. ``rays``: the paths' keys, ``tmax``, Embree's largest extent, the surface rows, the pair
    tables (``kernels._uniforms``), ``counts`` and the packets' lane order buffer (``fused_lanes.octant_order``).
    (The cut-out rounds are a kernel of their own, :func:`_closest_past`, called once per group: inlined, they made
    the fused bounce's compile much longer.)"""
    scene_row = 0 if depth == 0 else 1
    if not cut[0] or width > 1:
        closest_group(width, fn_closest, fn_closest16, scene_row, scenes, parts, f, w, ptr, pk, pk_off, live, g0, gn,
                      state_o, state_d, stf, rows0, rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last,
                      hi, hf, rays[8])
    if cut[0]:
        _closest_past(width, fn_closest, depth, scene_row, scenes, parts, f, w, ptr, live, g0, gn, state_o, state_d,
                      stf, rows0, rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last, hi, hf, rays, cut)


@_jit(nrt=False)
def _closest_past(width, fn_closest, depth, scene_row, scenes, parts, f, w, ptr, live, g0, gn, state_o, state_d,
                  stf, rows0, rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last, hi, hf, rays, cut):
    """:func:`closest_lanes` of a frame with cut-outs after its packets (``width`` 16) or in their place (1)."""
    blend = cut[1]
    tabs = _tables(cut)
    row_pm, pm_i = tabs[0], tabs[1]
    keys, tmax, far, surf, pair_sobol, pair_keys, bits, counts, _ = rays
    pair = 1 + depth * 4 + 3  # the roulette pair (``sampling.pair_index(depth, PAIR_ROULETTE)``)
    for j in range(gn):
        i = live[g0 + j]
        if width > 1:  # the packet's hit: on ray by ray only from a surface that may be absent
            prim = hi[HI_PRIM, j]
            if hi[HI_HIT, j] == 0 or pm_i[row_pm[prim], 0] <= 0:
                continue
            first = (True, prim, hi[HI_COPY, j], hi[HI_CURVE, j] != 0, hf[HF_T, j], hf[HF_A, j], hf[HF_B, j],
                     hf[HF_CX, j], hf[HF_CX + 1, j], hf[HF_CX + 2, j])
        else:
            first = _closest(fn_closest, scene_row, scenes, parts, f, w, ptr, state_o[0, i], state_o[1, i],
                             state_o[2, i], state_d[0, i], state_d[1, i], state_d[2, i], stf[i], rows0, rows1,
                             geo_off, geo_kind, geo_base, copy_base, copy_index, last)
        chance = _spare(keys[i], pair, pair_sobol, pair_keys, bits) if blend else _F0
        ext = tmax[i] if depth == 0 else np.inf
        hit, prim, copy, curve, t, a, bb, cx, cy, cz = _onward(
            first, fn_closest, scene_row, scenes, parts, f, w, ptr, state_o[0, i], state_o[1, i], state_o[2, i],
            state_d[0, i], state_d[1, i], state_d[2, i], ext, far, rows0, rows1, geo_off, geo_kind, geo_base,
            copy_base, copy_index, last, surf, chance, tabs, counts)
        _keep(hi, hf, j, hit, prim, copy, curve, t, a, bb, cx, cy, cz)


@_jit(inline=True)
def occluded_lanes(width, fn_occluded, fn_occluded16, scenes, parts, f, w, ptr, pk, pk_off, so, st, ns, blocked,
                   fn_closest, depth, sidx, sx, last, rays, cut):
    """``fused_lanes.occluded_group`` with the frame's cut-outs (off: ``occluded_group`` itself): each queued
    shadow ray of bounce ``depth`` (path ``sidx``, float64 extent ``sx``) through the opaque objects' scenes
    (``occluded_group``: in packets with ``width`` 16), then, unblocked, the cut-out objects' with the rounds
    (``CutoutAccelerator.occluded``; ``rays`` as :func:`closest_lanes` reads it), ray by ray (a kernel of its own,
    :func:`_occluded_past`, as :func:`_closest_past` is)."""
    if not cut[0]:
        occluded_group(width, fn_occluded, fn_occluded16, 2, scenes, parts, f, w, ptr, pk, pk_off, so, st, ns,
                       blocked, rays[8])
    else:
        _occluded_past(width, fn_occluded, fn_occluded16, f, w, ptr, pk, pk_off, so, st, ns, blocked, fn_closest,
                       depth, sidx, sx, last, rays, cut)


@_jit(nrt=False)
def _occluded_past(width, fn_occluded, fn_occluded16, f, w, ptr, pk, pk_off, so, st, ns, blocked, fn_closest, depth,
                   sidx, sx, last, rays, cut):
    """:func:`occluded_lanes` of a frame with cut-outs."""
    blend = cut[1]
    tabs = _tables(cut)
    keys, _, far, surf, pair_sobol, pair_keys, bits, counts, _ = rays
    opaque, cut_scenes, cut_parts, cut_rows0, cut_rows1 = cut[12], cut[13], cut[14], cut[15], cut[16]
    cut_off, cut_kind, cut_base, cut_copy_base, cut_copies = cut[17], cut[18], cut[19], cut[20], cut[21]
    occluded_group(width, fn_occluded, fn_occluded16, 0, opaque, opaque.shape[1], f, w, ptr, pk, pk_off, so, st, ns,
                   blocked, rays[8])
    pair = 1 + depth * 4 + 3
    for s in range(ns):
        hit = blocked[s]
        if not hit:
            chance = _F0
            if blend:  # the path's spare turned by one half
                x = _spare(keys[sidx[s]], pair, pair_sobol, pair_keys, bits) + _HALF
                chance = x - np.floor(x)
            h, _, _, _, t, _, _, _, _, _ = _through(
                fn_closest, 0, cut_scenes, cut_parts, f, w, ptr, so[0, s], so[1, s], so[2, s], so[3, s], so[4, s],
                so[5, s], st[s], sx[s], far, cut_rows0, cut_rows1, cut_off, cut_kind, cut_base, cut_copy_base,
                cut_copies, last, surf, chance, tabs, counts)
            hit = h and np.float64(t) < sx[s]
        blocked[s] = hit
