"""The lights a camera path's ray can cross on its way to its hit (numba, through ``render/jit``).

Sphere, rect and disk lights are transparent emitters a ray passes through
(``LightTable.hittable``): the fused bounce (``fused_kernels._bounces``) adds
what a ray crossed before its hit, weighted by MIS against light sampling, or
after glass against the caustic light paths. :func:`_crossing` is
``SphereLight.intersect`` / ``_PlanarLight.intersect`` for one ray (crossed,
the light-sampling pdf), :func:`_caustic_weight` ``CausticPaths.light_weight``;
their rows are ``fused.hittable_tables``'. Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import _F1
from semantics_cli.render.jit import _jit

_TWO_PI64 = 2.0 * np.pi
_SPHERE_TOWARD = np.float32(1e-6)
_SPHERE_MARGIN = np.float32(-1e-5)

#: Hittable light kinds of :func:`fused_kernels.trace_paths`' ``hit_kind`` table.
HIT_SPHERE, HIT_RECT, HIT_DISK = 0, 1, 2
#: Columns of the hittable lights' float64 rows (``fused.hittable_tables``).
HIT_F64 = 24


@_jit(inline=True)
def _crossing(kind, hit64, hit32, h, ox, oy, oz, dx, dy, dz, tmax):
    """``SphereLight.intersect`` / ``_PlanarLight.intersect`` of one ray with hittable light ``h`` (its rows of
    ``hit64`` / ``hit32``): (crossed, sampling pdf float64)."""
    if kind == HIT_SPHERE:
        # the float32 pre-test (``light_kernels.sphere_candidates``), then the float64 one
        px = ox - hit32[h, 0]
        py = oy - hit32[h, 1]
        pz = oz - hit32[h, 2]
        b = px * dx + py * dy + pz * dz
        cc = px * px + py * py + pz * pz
        if not (b < _SPHERE_TOWARD * np.sqrt(cc) and b * b - cc + hit32[h, 3] > _SPHERE_MARGIN * cc):
            return False, 0.0
        r2 = hit64[h, 3]
        qx = np.float64(ox) - hit64[h, 0]
        qy = np.float64(oy) - hit64[h, 1]
        qz = np.float64(oz) - hit64[h, 2]
        ex, ey, ez = np.float64(dx), np.float64(dy), np.float64(dz)
        bc = qx * ex + qy * ey + qz * ez
        ccc = qx * qx + qy * qy + qz * qz
        wx = qx - ex * bc
        wy = qy - ey * bc
        wz = qz - ez * bc
        disc = r2 - (wx * wx + wy * wy + wz * wz)
        t = -bc - np.sqrt(max(disc, 0.0))
        ok = disc >= 0 and ccc > r2 and t > 0 and t < tmax
        d2 = ccc if ok else 1.0
        sin2 = min(1.0, r2 / d2)
        omc = sin2 / (1.0 + np.sqrt(max(0.0, 1.0 - sin2)))
        return ok, 1.0 / (_TWO_PI64 * max(omc, 1e-300))
    nx, ny, nz = hit64[h, 4], hit64[h, 5], hit64[h, 6]
    denom = dx * nx + dy * ny + dz * nz
    front = denom > 0
    safe = denom if front else 1.0
    t = (hit64[h, 7] - (ox * nx + oy * ny + oz * nz)) / safe
    hit = front and t > 0 and t < tmax
    if hit:
        qx = ox + dx * t - hit64[h, 0]
        qy = oy + dy * t - hit64[h, 1]
        qz = oz + dz * t - hit64[h, 2]
        a = qx * hit64[h, 8] + qy * hit64[h, 9] + qz * hit64[h, 10]
        b = qx * hit64[h, 11] + qy * hit64[h, 12] + qz * hit64[h, 13]
        hit = (abs(a) <= 0.5 and abs(b) <= 0.5) if kind == HIT_RECT else a * a + b * b <= 1.0
    return hit, t * t / (hit64[h, 14] * safe)


@_jit(inline=True)
def _caustic_weight(kind, hit64, h, ox, oy, oz, dx, dy, dz, ratio):
    """``CausticPaths.light_weight`` of one ray hitting hittable light ``h`` (its row of ``hit64``) with ``ratio``."""
    if hit64[h, 16] <= 0.0:  # not a caustic light
        return _F1
    o0, o1, o2 = np.float64(ox), np.float64(oy), np.float64(oz)
    e0, e1, e2 = np.float64(dx), np.float64(dy), np.float64(dz)
    if kind == HIT_SPHERE:
        r = hit64[h, 15]
        q0, q1, q2 = o0 - hit64[h, 0], o1 - hit64[h, 1], o2 - hit64[h, 2]
        b = q0 * e0 + q1 * e1 + q2 * e2
        w0, w1, w2 = q0 - e0 * b, q1 - e1 * b, q2 - e2 * b
        disc = max(r * r - (w0 * w0 + w1 * w1 + w2 * w2), 0.0)
        t = -b - np.sqrt(disc)
        n0, n1, n2 = (q0 + e0 * t) / r, (q1 + e1 * t) / r, (q2 + e2 * t) / r
        cos_l = abs(n0 * e0 + n1 * e1 + n2 * e2)
    else:
        cos_l = abs(hit64[h, 4] * e0 + hit64[h, 5] * e1 + hit64[h, 6] * e2)
    inside = -e0 * hit64[h, 18] + -e1 * hit64[h, 19] + -e2 * hit64[h, 20] >= 1.0 - hit64[h, 21]
    x = hit64[h, 17] * ratio / max(cos_l, 1e-12) if inside else 0.0
    return np.float32(1.0 / (1.0 + x * x))
