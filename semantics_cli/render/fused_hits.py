"""The compiled per-ray loops' closest hits: soup triangles, instanced copies and native curves (numba, through ``render/jit``).

The fused bounce (``fused_kernels._bounces``) and the caustic light paths
(``light_path_kernels._vertex``) read Embree's hit record themselves; these
inline helpers are what they do there beyond a soup triangle's row:

* :func:`_closest` - the closest hit of a ray through the frame's parts in turn;
* :func:`_placed_point` - its interaction wherever it landed (a copy, a curve,
  the soup: :func:`_surface_point`);
* :func:`_decode` - the hit's surface row, its global copy (-1: not a copy) and
  whether it is a native curve hit, as ``embree.kernels._row`` folds them
  (geometry kinds ``KIND_SOUP`` / ``KIND_INSTANCES`` / ``KIND_ROWS`` /
  ``KIND_CURVES``, ``instID`` / ``instPrimID``), from the frame's parts' tables
  concatenated (``fused.placed_tables``);
* :func:`_instance_point` - a copy's world-space interaction, exactly
  ``kernels.instance_interact``'s arithmetic (the local point through the
  copy's transform, the normals through its normal matrix, renormalised, the
  geometric one face-forwarded, the shading one turned to its side);
* :func:`_curve_point` - a curve hit's, exactly ``Accelerator.curve_hits`` and
  ``curve_hits.curves_to_world``'s (the point ``o + t d``, Embree's normal
  ``Ng`` made unit, ``-d`` when it is zero, face-forwarded, no smoothing);
* :func:`_curve_row` - the triangle of the curve's own tessellation under a
  curve hit, where the frame needs it (``Accelerator.curve_triangles``): the
  same ray from just outside the hit inwards through the tessellation scenes.

Every helper reads tables by row index (no row views: the loops are compiled
without numba's runtime) and returns scalars. Nothing here imports numba itself.
numba's cache knows a kernel by its own file's contents only: a change here
reaches the cached ``_bounces`` / ``_vertex`` once their modules change too (or
their ``__pycache__`` entries go).
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import _F0, _F1
from semantics_cli.render.embree.kernels import KIND_CURVES, KIND_SOUP, _call3
from semantics_cli.render.embree.library import HIT_GEOM, HIT_INST, HIT_INST_PRIM, HIT_PRIM, INVALID_ID
from semantics_cli.render.jit import _jit
from semantics_cli.render.kernels import _EPS_LEN

_INVALID = np.uint32(INVALID_ID)
_ZERO = np.uint32(0)
_NO_COPY = np.int64(-1)
_QUARTER = np.float32(0.25)
_TWO = np.float32(2.0)


@_jit(inline=True)
def _store3(a, i, x, y, z):
    """Column ``i`` of a (3, n) table set to (``x``, ``y``, ``z``)."""
    a[0, i] = x
    a[1, i] = y
    a[2, i] = z


@_jit(inline=True)
def _vertex_normal(surf, prim, a, bb):
    """The vertex normals of row ``prim`` of the surface table interpolated at barycentrics (``a``, ``bb``)."""
    mx = surf[prim, 12] + surf[prim, 15] * a + surf[prim, 18] * bb
    my = surf[prim, 13] + surf[prim, 16] * a + surf[prim, 19] * bb
    mz = surf[prim, 14] + surf[prim, 17] * a + surf[prim, 20] * bb
    return mx, my, mz


@_jit(inline=True)
def _on_side(mx, my, mz, gx, gy, gz):
    """The shading normal ``m`` made unit and turned to the geometric normal ``g``'s side; ``g`` itself when ``m``
    is (nearly) zero."""
    length = np.sqrt(mx * mx + my * my + mz * mz)
    if length > _EPS_LEN:
        side = _F1 if mx * gx + my * gy + mz * gz >= _F0 else -_F1
        k = side / length
        return mx * k, my * k, mz * k
    return gx, gy, gz


@_jit(inline=True)
def _load(f, w, ox, oy, oz, dx, dy, dz, tfar):
    """One ray into the ``RTCRayHit`` record viewed as ``f`` (float32) and ``w`` (uint32)."""
    f[0] = ox
    f[1] = oy
    f[2] = oz
    f[3] = _F0  # tnear: the origins are offset off surfaces
    f[4] = dx
    f[5] = dy
    f[6] = dz
    f[7] = _F0  # time
    f[8] = tfar
    w[9] = _INVALID  # mask: every geometry
    w[10] = _ZERO
    w[11] = _ZERO
    w[HIT_PRIM] = _INVALID
    w[HIT_GEOM] = _INVALID
    w[HIT_INST] = _INVALID
    w[HIT_INST_PRIM] = _INVALID


@_jit(inline=True)
def _decode(w, rows, g0, geo_kind, geo_base, copy_base, copy_index):
    """(surface row, global copy or -1, native curve hit) of the hit in record ``w`` (uint32 view) of a part
    whose soup primitive -> row table is ``rows`` and whose top-level geometries start at ``g0`` of the
    concatenated ``geo_kind`` / ``geo_base`` / ``copy_base`` (``embree.kernels._row``)."""
    return _decode_ids(w[HIT_PRIM], w[HIT_GEOM], w[HIT_INST], w[HIT_INST_PRIM], rows, g0, geo_kind, geo_base,
                       copy_base, copy_index)


@_jit(inline=True)
def _decode_ids(prim, geom, inst, inst_prim, rows, g0, geo_kind, geo_base, copy_base, copy_index):
    """:func:`_decode` of a hit's ``primID``, ``geomID``, ``instID``, ``instPrimID`` (uint32; one record's or one
    packet lane's)."""
    p = np.int64(prim)
    if inst != _INVALID:
        g = g0 + np.int64(inst)
        return geo_base[g] + p, copy_index[copy_base[g] + np.int64(inst_prim)], False
    g = g0 + np.int64(geom)
    kind = geo_kind[g]
    if kind == KIND_SOUP:
        return rows[p], _NO_COPY, False
    if kind == KIND_CURVES:
        return rows[geo_base[g] + p], _NO_COPY, True
    return geo_base[g] + p, _NO_COPY, False


@_jit(inline=True)
def _instance_point(surf, prim, a, bb, dx, dy, dz, smooth, xf, nxf, c):
    """``kernels.instance_interact`` of one hit on copy ``c`` at its prototype's row ``prim``, barycentrics
    (``a``, ``bb``): ``(px, py, pz, gx, gy, gz, nx, ny, nz, front)`` in world space."""
    lx = surf[prim, 0] + surf[prim, 3] * a + surf[prim, 6] * bb
    ly = surf[prim, 1] + surf[prim, 4] * a + surf[prim, 7] * bb
    lz = surf[prim, 2] + surf[prim, 5] * a + surf[prim, 8] * bb
    px = xf[c, 0] * lx + xf[c, 1] * ly + xf[c, 2] * lz + xf[c, 3]
    py = xf[c, 4] * lx + xf[c, 5] * ly + xf[c, 6] * lz + xf[c, 7]
    pz = xf[c, 8] * lx + xf[c, 9] * ly + xf[c, 10] * lz + xf[c, 11]
    r9, r10, r11 = surf[prim, 9], surf[prim, 10], surf[prim, 11]
    gx = nxf[c, 0] * r9 + nxf[c, 1] * r10 + nxf[c, 2] * r11
    gy = nxf[c, 3] * r9 + nxf[c, 4] * r10 + nxf[c, 5] * r11
    gz = nxf[c, 6] * r9 + nxf[c, 7] * r10 + nxf[c, 8] * r11
    length = np.sqrt(gx * gx + gy * gy + gz * gz)
    k = _F1 / length if length > _F0 else _F0
    gx, gy, gz = gx * k, gy * k, gz * k
    front = dx * gx + dy * gy + dz * gz < _F0
    flip = _F1 if front else -_F1
    gx, gy, gz = gx * flip, gy * flip, gz * flip
    nx, ny, nz = gx, gy, gz
    if smooth:
        mx, my, mz = _vertex_normal(surf, prim, a, bb)
        wx = nxf[c, 0] * mx + nxf[c, 1] * my + nxf[c, 2] * mz
        wy = nxf[c, 3] * mx + nxf[c, 4] * my + nxf[c, 5] * mz
        wz = nxf[c, 6] * mx + nxf[c, 7] * my + nxf[c, 8] * mz
        nx, ny, nz = _on_side(wx, wy, wz, gx, gy, gz)
    return px, py, pz, gx, gy, gz, nx, ny, nz, front


@_jit(inline=True)
def _curve_point(ox, oy, oz, dx, dy, dz, t, cx, cy, cz):
    """A native curve hit at distance ``t`` along the ray with Embree's (unnormalised) normal ``c``:
    ``(px, py, pz, gx, gy, gz, nx, ny, nz, front)``, the shading normal the geometric one."""
    length = np.sqrt(cx * cx + cy * cy + cz * cz)
    if length > _F0:
        ux, uy, uz = cx / length, cy / length, cz / length
    else:
        ux, uy, uz = -dx, -dy, -dz
    px = ox + t * dx
    py = oy + t * dy
    pz = oz + t * dz
    front = dx * ux + dy * uy + dz * uz < _F0
    flip = _F1 if front else -_F1
    gx, gy, gz = ux * flip, uy * flip, uz * flip
    return px, py, pz, gx, gy, gz, gx, gy, gz, front


@_jit(inline=True)
def _curve_row(fn_closest, f, w, ptr, px, py, pz, gx, gy, gz, front, prim, tess_scenes, tess_off, tess_rows,
               curve_radius, tri_object):
    """``Accelerator.curve_hits``' tessellation triangle under the curve hit at ``p`` (its face-forwarded normal
    ``g``, ``front``) whose curve row is ``prim``: the row hit by the ray from ``p + eps n`` along ``-n``
    (``n`` the unit normal before face-forwarding, ``eps`` a quarter of the curve's radius) within
    ``eps + 2 r`` through each tessellation scene in turn (``tess_scenes``, their primitive -> row tables
    ``tess_rows[tess_off[k]:]``), when it is a triangle of the same object; else ``prim``. No scenes: ``prim``.
    Returns (row, u, v): the barycentrics on that triangle, 0 and 0 on ``prim`` (what texture and primvar
    lookups read)."""
    obj = tri_object[prim]
    r = curve_radius[obj]
    eps = _QUARTER * r
    ux, uy, uz = (gx, gy, gz) if front else (-gx, -gy, -gz)
    ox = px + ux * eps
    oy = py + uy * eps
    oz = pz + uz * eps
    tfar = eps + _TWO * r
    row = np.int64(-1)
    u = _F0
    v = _F0
    for k in range(tess_scenes.shape[0]):
        _load(f, w, ox, oy, oz, -ux, -uy, -uz, tfar)
        _call3(fn_closest, tess_scenes[k], ptr, 0)
        if w[HIT_GEOM] != _INVALID:
            row = tess_rows[tess_off[k] + np.int64(w[HIT_PRIM])]
            tfar = f[8]
            u = f[15]
            v = f[16]
    if row >= 0 and tri_object[row] == obj:
        return row, u, v
    return prim, _F0, _F0


@_jit(inline=True)
def _surface_point(surf, prim, a, bb, dx, dy, dz, smooth):
    """A hit's interaction from its triangle's row ``prim`` of the surface table at barycentrics (``a``, ``bb``), as
    ``surface_interactions`` does: the point, the geometric normal facing the ray, the shading normal (the
    interpolated vertex normals turned to the geometric side when ``smooth``, else the geometric one) and
    whether the ray hit the front side. ``(px, py, pz, gx, gy, gz, nx, ny, nz, front)``.

    The table and the row index, not a row view: a view made per ray costs an atomic reference count up and
    down (numba's runtime), measured at a quarter of the fused bounce's time."""
    px = surf[prim, 0] + surf[prim, 3] * a + surf[prim, 6] * bb
    py = surf[prim, 1] + surf[prim, 4] * a + surf[prim, 7] * bb
    pz = surf[prim, 2] + surf[prim, 5] * a + surf[prim, 8] * bb
    gx, gy, gz = surf[prim, 9], surf[prim, 10], surf[prim, 11]
    front = dx * gx + dy * gy + dz * gz < _F0
    flip = _F1 if front else -_F1
    gx, gy, gz = gx * flip, gy * flip, gz * flip
    nx, ny, nz = gx, gy, gz
    if smooth:
        mx, my, mz = _vertex_normal(surf, prim, a, bb)
        nx, ny, nz = _on_side(mx, my, mz, gx, gy, gz)
    return px, py, pz, gx, gy, gz, nx, ny, nz, front


@_jit(inline=True)
def _closest(fn_closest, scene_row, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, tfar, rows0, rows1, geo_off,
             geo_kind, geo_base, copy_base, copy_index, last):
    """The closest hit of one ray through each of ``parts`` parts in turn (``scenes[scene_row, q]``), the later
    ones clipped to the hits so far (``engine``): ``(hit, prim, copy, curve, t, a, bb, cx, cy, cz)`` - the surface
    row, the global copy (-1), whether a native curve, the distance (inf: a miss), the barycentrics and Embree's
    geometric normal (a curve's)."""
    hit = False
    prim = np.int64(last)
    copy = np.int64(-1)
    curve = False
    t = np.float32(np.inf)
    a = _F0
    bb = _F0
    cx, cy, cz = _F0, _F0, _F0
    for q in range(parts):
        _load(f, w, ox, oy, oz, dx, dy, dz, tfar)
        _call3(fn_closest, scenes[scene_row, q], ptr, 0)
        if w[HIT_GEOM] != _INVALID:
            hit = True
            if q == 0:  # (a table picked by a conditional expression would be counted per ray)
                prim, copy, curve = _decode(w, rows0, geo_off[0], geo_kind, geo_base, copy_base, copy_index)
            else:
                prim, copy, curve = _decode(w, rows1, geo_off[1], geo_kind, geo_base, copy_base, copy_index)
            t = f[8]
            tfar = f[8]
            a = f[15]
            bb = f[16]
            cx, cy, cz = f[12], f[13], f[14]
    return hit, prim, copy, curve, t, a, bb, cx, cy, cz


@_jit(inline=True)
def _placed_point(copy, curve, surf, prim, a, bb, ox, oy, oz, dx, dy, dz, t, cx, cy, cz, smooth, xf, nxf,
                  inst_offset, fn_closest, f, w, ptr, tess_scenes, tess_off, tess_rows, curve_radius, tri_object):
    """A closest hit's interaction wherever it landed: a copy's in world space through its transform
    (:func:`_instance_point`, its offset), a curve's (:func:`_curve_point`, its tessellation row found by
    :func:`_curve_row`), else the soup triangle's (:func:`_surface_point`); ``(px, py, pz, gx, gy, gz, nx, ny,
    nz, front, offset, prim, a, bb)`` with the row and barycentrics the hit's material and inputs are read at."""
    if copy >= 0:
        px, py, pz, gx, gy, gz, nx, ny, nz, front = _instance_point(surf, prim, a, bb, dx, dy, dz, smooth, xf, nxf,
                                                                    copy)
        offset = inst_offset[copy]
    elif curve:
        px, py, pz, gx, gy, gz, nx, ny, nz, front = _curve_point(ox, oy, oz, dx, dy, dz, t, cx, cy, cz)
        prim, a, bb = _curve_row(fn_closest, f, w, ptr, px, py, pz, gx, gy, gz, front, prim, tess_scenes, tess_off,
                                 tess_rows, curve_radius, tri_object)
        offset = surf[prim, 21]
    else:
        px, py, pz, gx, gy, gz, nx, ny, nz, front = _surface_point(surf, prim, a, bb, dx, dy, dz, smooth)
        offset = surf[prim, 21]
    return px, py, pz, gx, gy, gz, nx, ny, nz, front, offset, prim, a, bb
