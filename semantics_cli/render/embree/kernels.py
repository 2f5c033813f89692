"""The ray streams: compiled loops (numba) calling Embree's ``rtcIntersect1`` / ``rtcOccluded1`` per ray.

Embree 4 has no stream API (``rtcIntersect1M`` is gone): a stream is a loop
over single-ray queries, here compiled, calling the C functions at the
addresses :mod:`semantics_cli.render.embree.library` found (an LLVM call
through a pointer: no ctypes, no Python, no GIL per ray). Each loop writes its
ray into one 16-byte aligned ``RTCRayHit`` record of its own (a loop per
thread, so threads of a pool trace in parallel) and folds the hit straight into
the caller's tables: a hit on the soup geometry maps its primitive to the
frame's triangle row; a hit on an instance array (``instID`` = the array,
``instPrimID`` = the copy) to the prototype's rows and the copy's global index.

Each public loop is a thin wrapper (it makes the record) around a loop compiled
without numba's runtime (``_jit(nrt=False)``: no array is reference-counted):
the counts numba could not prove away were two atomic operations per ray and
call, measured at a third of the pixel-centre pass's closest-object loop
(1280x720 camera rays of the glass table, 7.5 -> 11 M
rays/s on one thread of this machine kind).

Packets of 4, 8 or 16 rays (``rtcIntersect4/8/16``, ``rtcOccluded4/8/16``)
are here too, :func:`closest_prims_packets` and :func:`occluded_packets`, for
measuring (the Embree-only bound). On an AVX2 machine of this kind (Embree:
native 4- and 8-wide packets, 16 emulated) they traced fewer rays per second
than the single-ray loop on the renderer's rays (``scenesem bench --section
scale`` prints the rates), so these query loops trace ray by ray; with AVX-512
(native 16-wide) the fused bounce traces its rays in 16-wide packets
(``render/fused_lanes``; measured there).

Everything here compiles once and is cached like :mod:`semantics_cli.render.kernels`
(the function addresses are arguments, not constants, so the cache holds).
"""

from __future__ import annotations

import numpy as np

try:
    import numba
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic
except ImportError:  # pragma: no cover - depends on the environment
    numba = None

from semantics_cli.render.embree.library import (
    HIT_GEOM,
    HIT_INST,
    HIT_INST_PRIM,
    HIT_PRIM,
    INVALID_ID,
    RAYHIT_FLOATS,
)
from semantics_cli.render.jit import _jit

#: True when numba imported: the binding can trace (else the embreex reference path is used).
AVAILABLE = numba is not None

#: Geometry kinds of a traced scene's top level (``kind`` tables of the loops below). ``KIND_CURVES``: a native
#: curve geometry (``embree/curves.py``), whose segment ``prim`` maps to the surface row ``soup_rows[base + prim]``
#: (a triangle of the curve's own tessellation, so object, material and every per-row table hold for it).
KIND_SOUP, KIND_INSTANCES, KIND_ROWS, KIND_CURVES = 0, 1, 2, 3


if numba is not None:

    def _pointer_call(n_args):
        """An intrinsic calling the C function at an integer address with ``n_args`` pointer arguments."""

        def call(typingctx, fn, *args):
            sig = types.none(fn, *args)

            def codegen(context, builder, signature, llargs):
                p8 = ir.IntType(8).as_pointer()
                fnty = ir.FunctionType(ir.VoidType(), [p8] * n_args)
                target = builder.inttoptr(llargs[0], fnty.as_pointer())
                builder.call(target, [builder.inttoptr(a, p8) for a in llargs[1:]])
                return context.get_dummy_value()

            return sig, codegen

        return call

    @intrinsic
    def _call3(typingctx, fn, a, b, c):
        return _pointer_call(3)(typingctx, fn, a, b, c)

    @intrinsic
    def _call4(typingctx, fn, a, b, c, d):
        return _pointer_call(4)(typingctx, fn, a, b, c, d)

else:  # pragma: no cover - without numba nothing here is called

    def _call3(fn, a, b, c):
        raise RuntimeError("numba is required")

    def _call4(fn, a, b, c, d):
        raise RuntimeError("numba is required")


_INVALID = np.uint32(INVALID_ID)
_ZERO = np.uint32(0)
_F0 = np.float32(0.0)


@_jit
def _record(align):
    """A zeroed buffer holding one aligned ray record of ``align`` bytes alignment: (buffer, offset)."""
    raw = np.zeros(RAYHIT_FLOATS * 4 * 16 + 2 * align, dtype=np.uint8)
    base = raw.ctypes.data
    return raw, (align - base % align) % align


@_jit(nrt=False)
def _load_ray(f, w, o, d, tfar, i):
    f[0] = o[i, 0]
    f[1] = o[i, 1]
    f[2] = o[i, 2]
    f[3] = _F0  # tnear: callers offset their origins off surfaces
    f[4] = d[i, 0]
    f[5] = d[i, 1]
    f[6] = d[i, 2]
    f[7] = _F0  # time
    f[8] = tfar[i]
    w[9] = _INVALID  # mask: every geometry
    w[10] = _ZERO  # id
    w[11] = _ZERO  # flags
    w[HIT_PRIM] = _INVALID
    w[HIT_GEOM] = _INVALID
    w[HIT_INST] = _INVALID
    w[HIT_INST_PRIM] = _INVALID


@_jit(nrt=False)
def _row(w, soup_rows, kind, base, copy_base, copy_index):
    """(surface row, global copy or -1) of the hit in record ``w`` (which hit something)."""
    prim = np.int64(w[HIT_PRIM])
    inst = w[HIT_INST]
    if inst != _INVALID:
        g = np.int64(inst)
        return base[g] + prim, copy_index[copy_base[g] + np.int64(w[HIT_INST_PRIM])]
    g = np.int64(w[HIT_GEOM])
    if kind[g] == KIND_SOUP:
        return soup_rows[prim], np.int64(-1)
    if kind[g] == KIND_CURVES:
        return soup_rows[base[g] + prim], np.int64(-1)
    return base[g] + prim, np.int64(-1)


@_jit
def intersect(fn, scene, o, d, tfar, first, prim, inst, t, u, v, soup_rows, kind, base, copy_base, copy_index):
    """Closest hits of rays ``o``, ``d`` (n, 3) float32 within ``tfar`` (n,) float32, folded into the frame's rows.

    ``tfar`` shrinks to each hit (a later scene traced with it finds only closer hits). ``first``: every ray is
    written (a miss: row -1, copy -1, t inf, u = v = 0); else only the rays that hit. ``prim`` (n,) int64 gets
    the surface row, ``inst`` (n,) int64 the global copy (-1: not instanced), ``t``, ``u``, ``v`` (n,) float32.
    The tables map the scene's geometries to rows: ``soup_rows`` (m,) the soup's primitive -> row,
    ``kind``/``base``/``copy_base`` (g,) per top-level geometry (``KIND_*``; its first surface row; where its
    copies start in ``copy_index``, which maps them to global copies).
    """
    raw, off = _record(16)
    _intersect(fn, scene, o, d, tfar, first, prim, inst, t, u, v, soup_rows, kind, base, copy_base, copy_index, raw,
               off)


@_jit(nrt=False)
def _intersect(fn, scene, o, d, tfar, first, prim, inst, t, u, v, soup_rows, kind, base, copy_base, copy_index, raw,
               off):
    f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
    w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
    ptr = raw.ctypes.data + off
    for i in range(o.shape[0]):
        _load_ray(f, w, o, d, tfar, i)
        _call3(fn, scene, ptr, 0)
        if w[HIT_GEOM] != _INVALID:
            row, copy = _row(w, soup_rows, kind, base, copy_base, copy_index)
            prim[i] = row
            inst[i] = copy
            t[i] = f[8]
            u[i] = f[15]
            v[i] = f[16]
            tfar[i] = f[8]
        elif first:
            prim[i] = -1
            inst[i] = -1
            t[i] = np.inf
            u[i] = _F0
            v[i] = _F0


@_jit
def intersect_curves(fn, scene, o, d, tfar, first, prim, inst, t, u, v, cng, soup_rows, kind, base, copy_base,
                     copy_index):
    """:func:`intersect` over a scene holding native curves: also ``cng`` (n, 3) float32, Embree's geometric
    normal (unnormalised, world space) of each curve hit, NaN for every other hit or miss written (a closer
    triangle found by a later part overwrites a curve hit's normal with NaN)."""
    raw, off = _record(16)
    _intersect_curves(fn, scene, o, d, tfar, first, prim, inst, t, u, v, cng, soup_rows, kind, base, copy_base,
                      copy_index, raw, off)


@_jit(nrt=False)
def _intersect_curves(fn, scene, o, d, tfar, first, prim, inst, t, u, v, cng, soup_rows, kind, base, copy_base,
                      copy_index, raw, off):
    f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
    w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
    ptr = raw.ctypes.data + off
    nan = np.float32(np.nan)
    for i in range(o.shape[0]):
        _load_ray(f, w, o, d, tfar, i)
        _call3(fn, scene, ptr, 0)
        if w[HIT_GEOM] != _INVALID:
            row, copy = _row(w, soup_rows, kind, base, copy_base, copy_index)
            prim[i] = row
            inst[i] = copy
            t[i] = f[8]
            u[i] = f[15]
            v[i] = f[16]
            tfar[i] = f[8]
            curve = w[HIT_INST] == _INVALID and kind[np.int64(w[HIT_GEOM])] == KIND_CURVES
            cng[i, 0] = f[12] if curve else nan
            cng[i, 1] = f[13] if curve else nan
            cng[i, 2] = f[14] if curve else nan
        elif first:
            prim[i] = -1
            inst[i] = -1
            t[i] = np.inf
            u[i] = _F0
            v[i] = _F0
            cng[i, 0] = nan
            cng[i, 1] = nan
            cng[i, 2] = nan


@_jit
def closest_objects(fn, scene, o, d, tfar, first, out, soup_rows, kind, base, copy_base, copy_index, row_object,
                    copy_object):
    """Object (n,) int32 of each ray's closest hit into ``out`` (``first``: misses get -1; else only hits are
    written); ``tfar`` shrinks to the hits. ``row_object`` gives a row's object, ``copy_object`` a copy's."""
    raw, off = _record(16)
    _closest_objects(fn, scene, o, d, tfar, first, out, soup_rows, kind, base, copy_base, copy_index, row_object,
                     copy_object, raw, off)


@_jit(nrt=False)
def _closest_objects(fn, scene, o, d, tfar, first, out, soup_rows, kind, base, copy_base, copy_index, row_object,
                     copy_object, raw, off):
    f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
    w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
    ptr = raw.ctypes.data + off
    for i in range(o.shape[0]):
        _load_ray(f, w, o, d, tfar, i)
        _call3(fn, scene, ptr, 0)
        if w[HIT_GEOM] != _INVALID:
            row, copy = _row(w, soup_rows, kind, base, copy_base, copy_index)
            out[i] = copy_object[copy] if copy >= 0 else row_object[row]
            tfar[i] = f[8]
        elif first:
            out[i] = -1


@_jit
def occluded(fn, scene, o, d, tfar, blocked):
    """Set ``blocked[i]`` for every ray not yet blocked that something occludes within ``(0, tfar)``."""
    raw, off = _record(16)
    _occluded(fn, scene, o, d, tfar, blocked, raw, off)


@_jit(nrt=False)
def _occluded(fn, scene, o, d, tfar, blocked, raw, off):
    f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
    w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
    ptr = raw.ctypes.data + off
    for i in range(o.shape[0]):
        if blocked[i]:
            continue
        _load_ray(f, w, o, d, tfar, i)
        _call3(fn, scene, ptr, 0)
        if f[8] < _F0:  # Embree 4 sets tfar to -inf on occlusion
            blocked[i] = True


@_jit
def closest_prims(fn, scene, o, d, tfar):
    """Primitive id (n,) int32 of each ray's closest hit in a one-geometry scene (-1: miss); ``tfar`` shrinks."""
    raw, off = _record(16)
    f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
    w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
    ptr = raw.ctypes.data + off
    out = np.full(o.shape[0], -1, dtype=np.int32)
    for i in range(o.shape[0]):
        _load_ray(f, w, o, d, tfar, i)
        _call3(fn, scene, ptr, 0)
        if w[HIT_GEOM] != _INVALID:
            out[i] = np.int32(w[HIT_PRIM])
            tfar[i] = f[8]
    return out


@_jit(inline=True)
def _packet_ray(f, w, width, j, o, d, tfar, i):
    """Ray ``i`` of rows ``o``, ``d``, ``tfar`` into lane ``j`` of a ``width``-wide ``RTCRayN`` (``f`` / ``w``)."""
    for c in range(3):
        f[c * width + j] = o[i, c]
        f[(4 + c) * width + j] = d[i, c]
    f[3 * width + j] = _F0
    f[7 * width + j] = _F0
    f[8 * width + j] = tfar[i]
    w[9 * width + j] = _INVALID
    w[10 * width + j] = _ZERO
    w[11 * width + j] = _ZERO


@_jit
def closest_prims_packets(fn, scene, o, d, tfar, width):
    """:func:`closest_prims` through ``rtcIntersect4/8/16`` (``fn`` of the matching ``width``), for measuring.

    ``RTCRayHitN`` is structure-of-arrays: 12 ray fields then Ng xyz, u, v, primID, geomID, instID,
    instPrimID, ``width`` lanes each; the ``valid`` lanes (-1) follow it.
    """
    raw, off = _record(64)
    ray_words = 12 * width
    words = ray_words + 9 * width
    f = raw[off:off + words * 4].view(np.float32)
    w = raw[off:off + words * 4].view(np.uint32)
    valid = raw[off + words * 4:off + words * 4 + 4 * width].view(np.int32)
    ptr = raw.ctypes.data + off
    n = o.shape[0]
    out = np.full(n, -1, dtype=np.int32)
    for s in range(0, n, width):
        m = min(width, n - s)
        for j in range(width):
            valid[j] = -1 if j < m else 0
            _packet_ray(f, w, width, j, o, d, tfar, s + j if j < m else s)
            for c in range(5, 9):
                w[ray_words + c * width + j] = _INVALID
        _call4(fn, raw.ctypes.data + off + words * 4, scene, ptr, 0)
        for j in range(m):
            if w[ray_words + 6 * width + j] != _INVALID:
                out[s + j] = np.int32(w[ray_words + 5 * width + j])
                tfar[s + j] = f[8 * width + j]
    return out


@_jit
def occluded_packets(fn, scene, o, d, tfar, blocked, width):
    """:func:`occluded` through ``rtcOccluded4/8/16`` (``fn`` of the matching ``width``) on ``width`` rays at a
    time, the lanes already blocked left out (``RTCRayN``: the 12 ray fields, ``width`` lanes each; the ``valid``
    lanes after it)."""
    raw, off = _record(64)
    words = 12 * width
    f = raw[off:off + words * 4].view(np.float32)
    w = raw[off:off + words * 4].view(np.uint32)
    valid = raw[off + words * 4:off + words * 4 + 4 * width].view(np.int32)
    ptr = raw.ctypes.data + off
    n = o.shape[0]
    for s in range(0, n, width):
        m = min(width, n - s)
        lanes = 0
        for j in range(width):
            on = j < m and not blocked[s + j]
            valid[j] = -1 if on else 0
            lanes += 1 if on else 0
            _packet_ray(f, w, width, j, o, d, tfar, s + j if j < m else s)
        if lanes == 0:
            continue
        _call4(fn, raw.ctypes.data + off + words * 4, scene, ptr, 0)
        for j in range(m):
            if f[8 * width + j] < _F0:
                blocked[s + j] = True


@_jit
def intersect_normals(fn, scene, o, d, tfar, prim, geom, t, ng):
    """Closest hits with Embree's own hit record: primitive and geometry ids (n,) int64 (-1: miss), distance
    (n,) float32 (inf on a miss), geometric normal (n, 3) float32 (unnormalised; curves' in world space)."""
    raw, off = _record(16)
    _intersect_normals(fn, scene, o, d, tfar, prim, geom, t, ng, raw, off)


@_jit(nrt=False)
def _intersect_normals(fn, scene, o, d, tfar, prim, geom, t, ng, raw, off):
    f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
    w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
    ptr = raw.ctypes.data + off
    for i in range(o.shape[0]):
        _load_ray(f, w, o, d, tfar, i)
        _call3(fn, scene, ptr, 0)
        if w[HIT_GEOM] != _INVALID:
            prim[i] = np.int64(w[HIT_PRIM])
            geom[i] = np.int64(w[HIT_GEOM])
            t[i] = f[8]
            ng[i, 0] = f[12]
            ng[i, 1] = f[13]
            ng[i, 2] = f[14]
            tfar[i] = f[8]
