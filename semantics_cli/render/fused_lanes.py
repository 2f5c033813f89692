"""Lanes of paths for the fused bounce: a group's closest hits and shadow rays traced together (numba, ``render/jit``).

``fused_kernels._bounces`` works through each bounce's live paths in groups
of :data:`GROUP` lanes: :func:`closest_group` traces the group's rays (each
through the frame's parts in turn, as ``fused_hits._closest`` does one ray),
the bounce shades every lane from the hits it left in the group's buffers and
queues each lane's shadow ray, and :func:`occluded_group` traces the queue.
``width`` picks how: 1 calls ``rtcIntersect1`` / ``rtcOccluded1`` per ray
(exactly ``_closest`` and the per-ray shadow test, so the fused render is
what it was path for path: the reference), :data:`PACKET_LANES` calls
``rtcIntersect16`` / ``rtcOccluded16`` on 16 neighbouring lanes at a time
(Embree's packet traversal: the same primitives and distances; the
barycentrics and ``Ng`` of a packet lane can differ from the single ray's in
the last bit, Embree's SIMD intersection rounding differently, so a path may
differ in its last digits; ``tests/test_fused_lanes.py``).

The packet record is ``RTCRayHit16`` (64-byte aligned, structure of arrays:
word ``k`` of lane ``j`` at ``k * 16 + j``) with the ``valid`` lanes (-1)
after it; invalid lanes are left alone by Embree. Nothing here imports numba.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import _F0
from semantics_cli.render.embree.kernels import _call3, _call4, _record
from semantics_cli.render.embree.library import INVALID_ID, PACKET_LANES
from semantics_cli.render.fused_hits import _closest, _decode_ids, _load
from semantics_cli.render.jit import _jit
from semantics_cli.render.vertex_lanes import LANES

#: Lanes per group: the rays of a bounce traced together (a multiple of :data:`PACKET_LANES`), and shaded
#: together (``vertex_lanes``).
GROUP = LANES

_L = PACKET_LANES
_RAY = 12 * _L  # words of the ray part of ``RTCRayHit16``
_WORDS = 21 * _L
_INVALID = np.uint32(INVALID_ID)
_ZERO = np.uint32(0)
# the hit fields' first words in ``RTCRayHit16``: Ng xyz, u, v, primID, geomID, instID, instPrimID
_NG = _RAY
_U, _V, _PRIM, _GEOM, _INST, _INST_PRIM = (_RAY + k * _L for k in range(3, 9))
_TFAR = 8 * _L

#: Rows of a group's integer hit buffer ``hi`` (4, GROUP) int64 and float one ``hf`` (HF_ROWS, GROUP) float32
#: (the last row a scratch cell of the bounce's).
HI_HIT, HI_PRIM, HI_COPY, HI_CURVE = 0, 1, 2, 3
HF_T, HF_A, HF_B, HF_CX, HF_TOUCH, HF_ROWS = 0, 1, 2, 3, 6, 7


@_jit
def packet_record():
    """A zeroed buffer holding one 64-byte aligned ``RTCRayHit16`` and its ``valid`` lanes: (buffer, offset)."""
    return _record(64)


@_jit(inline=True)
def _views(pk, pk_off):
    """The packet record in ``pk`` at ``pk_off`` as float32 and uint32 words, its ``valid`` lanes, and the
    addresses of the record and of the lanes (what ``rtcIntersect16`` / ``rtcOccluded16`` take)."""
    pf = pk[pk_off:pk_off + _WORDS * 4].view(np.float32)
    pw = pk[pk_off:pk_off + _WORDS * 4].view(np.uint32)
    valid = pk[pk_off + _WORDS * 4:pk_off + (_WORDS + _L) * 4].view(np.int32)
    pptr = pk.ctypes.data + pk_off
    return pf, pw, valid, pptr, pptr + _WORDS * 4


@_jit(inline=True)
def _lane(pf, pw, j, ox, oy, oz, dx, dy, dz, tfar):
    """One ray into lane ``j`` of the packet viewed as ``pf`` (float32) and ``pw`` (uint32), its hit cleared."""
    pf[j] = ox
    pf[_L + j] = oy
    pf[2 * _L + j] = oz
    pf[3 * _L + j] = _F0  # tnear: the origins are offset off surfaces
    pf[4 * _L + j] = dx
    pf[5 * _L + j] = dy
    pf[6 * _L + j] = dz
    pf[7 * _L + j] = _F0  # time
    pf[_TFAR + j] = tfar
    pw[9 * _L + j] = _INVALID  # mask: every geometry
    pw[10 * _L + j] = _ZERO
    pw[11 * _L + j] = _ZERO
    _clear(pw, j)


@_jit(inline=True)
def _clear(pw, j):
    pw[_PRIM + j] = _INVALID
    pw[_GEOM + j] = _INVALID
    pw[_INST + j] = _INVALID
    pw[_INST_PRIM + j] = _INVALID


@_jit(inline=True)
def closest_group(width, fn_closest, fn_closest16, scene_row, scenes, parts, f, w, ptr, pk, pk_off, live, g0, gn,
                  state_o, state_d, stf, rows0, rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last,
                  hi, hf, order):
    """The closest hits of lanes ``live[g0:g0 + gn]`` (paths; their rays ``state_o``, ``state_d``, ``stf``) into
    column ``j`` of ``hi`` (hit, surface row, global copy, native curve) and ``hf`` (t, barycentrics, Embree's
    normal), as ``fused_hits._closest`` returns them; ``scenes[scene_row, q]`` for each of ``parts`` parts.
    Packets take the lanes by their directions' octants (:func:`octant_order` into ``order``)."""
    if width == 1:
        for j in range(gn):
            i = live[g0 + j]
            hit, prim, copy, curve, t, a, bb, cx, cy, cz = _closest(
                fn_closest, scene_row, scenes, parts, f, w, ptr, state_o[0, i], state_o[1, i], state_o[2, i],
                state_d[0, i], state_d[1, i], state_d[2, i], stf[i], rows0, rows1, geo_off, geo_kind, geo_base,
                copy_base, copy_index, last)
            _keep(hi, hf, j, hit, prim, copy, curve, t, a, bb, cx, cy, cz)
        return
    pf, pw, valid, pptr, vptr = _views(pk, pk_off)
    inf = np.float32(np.inf)
    for j in range(gn):
        i = live[g0 + j]
        order[j] = _octant(state_d[0, i], state_d[1, i], state_d[2, i])
    octant_order(order, gn)
    for s in range(0, gn, _L):
        m = min(_L, gn - s)
        for j in range(_L):
            if j < m:
                i = live[g0 + order[s + j]]
                _lane(pf, pw, j, state_o[0, i], state_o[1, i], state_o[2, i], state_d[0, i], state_d[1, i],
                      state_d[2, i], stf[i])
                valid[j] = -1
                _keep(hi, hf, order[s + j], False, np.int64(last), np.int64(-1), False, inf, _F0, _F0, _F0, _F0,
                      _F0)
            else:
                valid[j] = 0
        for q in range(parts):
            if q > 0:  # the later parts see each lane clipped to its hit so far (Embree shrank its tfar)
                for j in range(m):
                    _clear(pw, j)
            _call4(fn_closest16, vptr, scenes[scene_row, q], pptr, 0)
            for j in range(m):
                if pw[_GEOM + j] != _INVALID:
                    if q == 0:  # (a table picked by a conditional expression would be counted per ray)
                        prim, copy, curve = _decode_ids(pw[_PRIM + j], pw[_GEOM + j], pw[_INST + j],
                                                        pw[_INST_PRIM + j], rows0, geo_off[0], geo_kind, geo_base,
                                                        copy_base, copy_index)
                    else:
                        prim, copy, curve = _decode_ids(pw[_PRIM + j], pw[_GEOM + j], pw[_INST + j],
                                                        pw[_INST_PRIM + j], rows1, geo_off[1], geo_kind, geo_base,
                                                        copy_base, copy_index)
                    _keep(hi, hf, order[s + j], True, prim, copy, curve, pf[_TFAR + j], pf[_U + j], pf[_V + j],
                          pf[_NG + j], pf[_NG + _L + j], pf[_NG + 2 * _L + j])


@_jit(inline=True)
def _keep(hi, hf, j, hit, prim, copy, curve, t, a, bb, cx, cy, cz):
    hi[HI_HIT, j] = 1 if hit else 0
    hi[HI_PRIM, j] = prim
    hi[HI_COPY, j] = copy
    hi[HI_CURVE, j] = 1 if curve else 0
    hf[HF_T, j] = t
    hf[HF_A, j] = a
    hf[HF_B, j] = bb
    hf[HF_CX, j] = cx
    hf[HF_CX + 1, j] = cy
    hf[HF_CX + 2, j] = cz


@_jit(inline=True)
def occluded_group(width, fn_occluded, fn_occluded16, scene_row, scenes, parts, f, w, ptr, pk, pk_off, so, st, ns,
                   blocked, order):
    """Whether each of the ``ns`` queued shadow rays (origins and directions ``so`` (6, GROUP) float32, extents
    ``st``) is blocked in any of ``parts`` parts (``scenes[scene_row, q]``: the frame's shadow scenes are row 2)
    into ``blocked``: a ray blocked in one part is not traced in the next. Packets take the rays by their
    directions' octants (``order``)."""
    if width == 1:
        for s in range(ns):
            hit = False
            for q in range(parts):
                if not hit:
                    _load(f, w, so[0, s], so[1, s], so[2, s], so[3, s], so[4, s], so[5, s], st[s])
                    _call3(fn_occluded, scenes[scene_row, q], ptr, 0)
                    hit = f[8] < _F0  # Embree 4 sets tfar to -inf on occlusion
            blocked[s] = hit
        return
    pf, pw, valid, pptr, vptr = _views(pk, pk_off)
    for j in range(ns):
        order[j] = _octant(so[3, j], so[4, j], so[5, j])
    octant_order(order, ns)
    for s in range(0, ns, _L):
        m = min(_L, ns - s)
        for j in range(_L):
            if j < m:
                r = order[s + j]
                _lane(pf, pw, j, so[0, r], so[1, r], so[2, r], so[3, r], so[4, r], so[5, r], st[r])
                blocked[r] = False
        for q in range(parts):
            lanes = 0
            for j in range(_L):
                on = j < m and not blocked[order[s + j]]
                valid[j] = -1 if on else 0
                lanes += 1 if on else 0
            if lanes == 0:
                break
            _call4(fn_occluded16, vptr, scenes[scene_row, q], pptr, 0)
            for j in range(m):
                if pf[_TFAR + j] < _F0:
                    blocked[order[s + j]] = True


@_jit(inline=True)
def _octant(dx, dy, dz):
    """The octant (0..7) of a direction: its components' signs."""
    return (1 if dx > _F0 else 0) + (2 if dy > _F0 else 0) + (4 if dz > _F0 else 0)


@_jit(inline=True)
def octant_order(order, n):
    """``order[:n]`` holds octants (0..7); make it the lanes 0..n-1 sorted by octant, stably (a counting sort
    through the buffer's tail ``order[GROUP:]``, 2 * GROUP + 8 entries in all): neighbouring lanes of one
    octant share a packet, whose rays Embree's traversal then visits alike (measured on the glass table's
    recorded rays in groups of 64: +5 % closest-hit, +16 % occlusion rays/s with 16-wide packets)."""
    base = order.shape[0] - 8
    for c in range(8):
        order[base + c] = 0
    for j in range(n):
        order[base + order[j]] += 1
    at = 0
    for c in range(8):
        k = order[base + c]
        order[base + c] = at
        at += k
    for j in range(n):
        c = order[j]
        order[GROUP + order[base + c]] = j
        order[base + c] += 1
    for j in range(n):
        order[j] = order[GROUP + j]
