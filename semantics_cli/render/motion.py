"""The motion AOV's per-pixel work: the hit points' projection, their carrying, flow and occlusion.

The reference is numpy, in :mod:`semantics_cli.model.motion` (carry, project,
occlusion as whole-array passes). Over the two million hit pixels of a 1080p
frame those passes and their (n, 3, 3) temporaries cost seconds, so when the
compiled kernels are active (:data:`semantics_cli.render.kernels.ACTIVE`, numba
through ``kernels._jit``: this module never imports numba) each direction is one
fused loop per pixel doing the same float64 arithmetic in the same order as the
reference: the flows agree to float64 rounding and the occlusion flags exactly
except for a depth tied with the tolerance to the last bit
(``tests/test_motion.py`` compares both).

* :func:`surface_pixels` - a frame's pixel-centre hit points (triangle, u, v)
  projected with its camera: pixel coordinates and depth;
* :func:`flow_towards` - those points carried to another frame's geometry,
  projected with its camera, flow and occlusion against its pixel-centre pass.

Both read a frame's triangles as ``FrameScene.vertices[FrameScene.triangles[prim]]``
and the hits' ``prim`` as an index into ``FrameScene.triangles`` (the ``hits``
centre pass). A frame that keeps instanced prototypes instead of a flattened
soup must give both the same meaning (a global triangle index per hit, and its
world corners), as :class:`~semantics_cli.model.motion.ObjectTriangles` and
:func:`~semantics_cli.model.motion.triangle_corners` do for the reference.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model import motion
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import kernels
from semantics_cli.render.kernels import _entry, _jit

_GRAZING_COS = 1e-2  # as model.motion._GRAZING_COS


def _camera_args(camera: Camera) -> tuple:
    """The camera as the kernels read it: cam_from_world (4, 4), then the projection scalars."""
    return (np.ascontiguousarray(camera.cam_from_world, dtype=np.float64), bool(camera.is_orthographic),
            float(camera.focal_length), float(camera.horizontal_aperture), float(camera.vertical_aperture),
            float(camera.horizontal_offset), float(camera.vertical_offset), float(camera.near), float(camera.far),
            int(camera.width), int(camera.height))


# ------------------------------------------------------------------------------------------ compiled kernels
@_jit(inline=True)
def _project(m, ortho, fl, ha, va, ho, vo, width, height, x, y, z):
    """World point -> (px, py, depth, in front), as Camera.project."""
    cx = m[0, 0] * x + m[0, 1] * y + m[0, 2] * z + m[0, 3]
    cy = m[1, 0] * x + m[1, 1] * y + m[1, 2] * z + m[1, 3]
    cz = m[2, 0] * x + m[2, 1] * y + m[2, 2] * z + m[2, 3]
    if ortho:  # APERTURE_UNIT = 0.1 scene units per aperture unit
        nx = (cx / 0.1 - ho) * (2.0 / ha)
        ny = (cy / 0.1 - vo) * (2.0 / va)
        valid = np.isfinite(nx) and np.isfinite(ny)
    else:
        w = -cz
        valid = w > 0.0
        sw = w if valid else 1.0
        nx = (fl * cx / sw - ho) * (2.0 / ha)
        ny = (fl * cy / sw - vo) * (2.0 / va)
        valid = valid and np.isfinite(nx) and np.isfinite(ny)
    if not valid:
        return 0.0, 0.0, -cz, False
    return (nx + 1.0) * (0.5 * width), (1.0 - ny) * (0.5 * height), -cz, True


@_entry
@_jit
def _surface_kernel(vertices, triangles, prim, bary, m, ortho, fl, ha, va, ho, vo, width, height, pixels, depth):
    """Per pixel: the barycentric point of its hit triangle, projected (pixels (n, 2), depth (n,): inf, 0 where
    ``prim`` is -1)."""
    for i in range(prim.shape[0]):
        t = prim[i]
        if t < 0:
            pixels[i, 0] = 0.0
            pixels[i, 1] = 0.0
            depth[i] = np.inf
            continue
        ia, ib, ic = triangles[t, 0], triangles[t, 1], triangles[t, 2]
        uu, vv = np.float64(bary[i, 0]), np.float64(bary[i, 1])
        x = vertices[ia, 0] + uu * (vertices[ib, 0] - vertices[ia, 0]) + vv * (vertices[ic, 0] - vertices[ia, 0])
        y = vertices[ia, 1] + uu * (vertices[ib, 1] - vertices[ia, 1]) + vv * (vertices[ic, 1] - vertices[ia, 1])
        z = vertices[ia, 2] + uu * (vertices[ib, 2] - vertices[ia, 2]) + vv * (vertices[ic, 2] - vertices[ia, 2])
        px, py, d, _ = _project(m, ortho, fl, ha, va, ho, vo, width, height, x, y, z)
        pixels[i, 0] = px
        pixels[i, 1] = py
        depth[i] = d


@_entry
@_jit
def _flow_kernel(src_tri_object, src_local, src_counts, dst_counts, dst_present, dst_start, dst_order, flip,
                 vertices, triangles, prim, bary, pixels, m, ortho, fl, ha, va, ho, vo, near, far, width, height,
                 other_depth, other_prim, tolerance, grazing, flow, occluded):
    """Per pixel: carry its hit to the other frame, project, flow and occlusion (model.motion's rules, fused);
    flow 0 and not occluded where ``prim`` is -1 (background)."""
    for i in range(prim.shape[0]):
        flow[i, 0] = 0.0
        flow[i, 1] = 0.0
        occluded[i] = 0.0
        t = prim[i]
        if t < 0:
            continue
        occluded[i] = 1.0
        obj = src_tri_object[t]
        if src_counts[obj] != dst_counts[obj] or not dst_present[obj]:
            continue  # varying topology or absent: no carried point
        local = src_local[t]
        if local < 0 or local >= dst_counts[obj]:
            continue
        tri = dst_order[dst_start[obj] + local]
        ia, ib, ic = triangles[tri, 0], triangles[tri, 1], triangles[tri, 2]
        if flip[obj]:
            ib, ic = ic, ib
        ax, ay, az = vertices[ia, 0], vertices[ia, 1], vertices[ia, 2]
        e1x, e1y, e1z = vertices[ib, 0] - ax, vertices[ib, 1] - ay, vertices[ib, 2] - az
        e2x, e2y, e2z = vertices[ic, 0] - ax, vertices[ic, 1] - ay, vertices[ic, 2] - az
        uu, vv = np.float64(bary[i, 0]), np.float64(bary[i, 1])
        x, y, z = ax + uu * e1x + vv * e2x, ay + uu * e1y + vv * e2y, az + uu * e1z + vv * e2z
        px, py, depth, front = _project(m, ortho, fl, ha, va, ho, vo, width, height, x, y, z)
        if not front:
            continue  # behind the camera: flow 0, occluded
        flow[i, 0] = px - pixels[i, 0]
        flow[i, 1] = py - pixels[i, 1]
        if not (px >= 0.0 and px < width and py >= 0.0 and py < height and depth >= near and depth <= far):
            continue  # off screen or outside the clipping range: occluded, flow kept
        q = np.int64(np.floor(py)) * width + np.int64(np.floor(px))
        if other_prim[q] == tri:
            occluded[i] = 0.0  # the other frame sees this very triangle there
            continue
        # the carried triangle's plane along pixel q's centre ray (camera space)
        qy, qx = q // width, q % width
        nxd = (qx + 0.5) * (2.0 / width) - 1.0
        nyd = 1.0 - (qy + 0.5) * (2.0 / height)
        fx = nxd * (0.5 * ha) + ho
        fy = nyd * (0.5 * va) + vo
        if ortho:
            ox, oy, oz = fx * 0.1, fy * 0.1, -near
            dx, dy, dz = 0.0, 0.0, -1.0
        else:
            rx, ry, rz = fx / fl, fy / fl, -1.0
            ox, oy, oz = rx * near, ry * near, rz * near
            rn = np.sqrt(rx * rx + ry * ry + rz * rz)
            dx, dy, dz = rx / rn, ry / rn, rz / rn
        cax = m[0, 0] * ax + m[0, 1] * ay + m[0, 2] * az + m[0, 3]
        cay = m[1, 0] * ax + m[1, 1] * ay + m[1, 2] * az + m[1, 3]
        caz = m[2, 0] * ax + m[2, 1] * ay + m[2, 2] * az + m[2, 3]
        wx, wy, wz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        nx = wx * m[0, 0] + wy * m[0, 1] + wz * m[0, 2]
        ny = wx * m[1, 0] + wy * m[1, 1] + wz * m[1, 2]
        nz = wx * m[2, 0] + wy * m[2, 1] + wz * m[2, 2]
        length = np.sqrt(nx * nx + ny * ny + nz * nz)
        denom = nx * dx + ny * dy + nz * dz
        surface = depth
        if abs(denom) > grazing * max(length, 1e-300) and length > 0.0:
            tt = (nx * (cax - ox) + ny * (cay - oy) + nz * (caz - oz)) / denom
            d = -(oz + tt * dz)
            if np.isfinite(d):
                surface = d
        occluded[i] = 1.0 if other_depth[q] < surface * (1.0 - tolerance) else 0.0


# ------------------------------------------------------------------------------------------------ the API
def surface_pixels(frame: FrameScene, camera: Camera, prim: np.ndarray,
                   bary: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every pixel's hit point (triangle ``prim`` (n,), -1 background, at ``bary`` (n, 2)) projected with ``camera``.

    Returns
    -------
    pixels : (n, 2) float64
        Continuous pixel coordinates (0 on background and behind a perspective camera).
    depth : (n,) float64
        Along the view axis, ``inf`` on background.
    """
    prim = np.ascontiguousarray(prim, dtype=np.int64).reshape(-1)
    bary = np.ascontiguousarray(bary).reshape(-1, 2)
    n = prim.size
    pixels = np.zeros((n, 2))
    depth = np.full(n, np.inf)
    if kernels.ACTIVE and n:
        m, ortho, fl, ha, va, ho, vo, _, _, w, h = _camera_args(camera)
        _surface_kernel(np.ascontiguousarray(frame.vertices, dtype=np.float64),
                        np.ascontiguousarray(frame.triangles, dtype=np.int64), prim, bary, m, ortho, fl, ha, va, ho,
                        vo, w, h, pixels, depth)
        return pixels, depth
    hit = np.flatnonzero(prim >= 0)
    points, _ = motion.surface_points(frame, prim[hit], bary[hit, 0], bary[hit, 1])
    pixels[hit], depth[hit], _ = camera.project(points)
    return pixels, depth


def flow_towards(src: FrameScene, src_tris: motion.ObjectTriangles, dst: FrameScene,
                 dst_tris: motion.ObjectTriangles, prim: np.ndarray, bary: np.ndarray, pixels: np.ndarray,
                 other_camera: Camera, other_depth: np.ndarray, other_prim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flow and occlusion of every pixel's hit in ``src`` (``prim`` (n,), -1 background, ``bary`` (n, 2),
    projected at ``pixels`` (n, 2)) towards ``dst``.

    The reference is :func:`semantics_cli.model.motion.carry` then
    :func:`~semantics_cli.model.motion.flow_and_occlusion`; ``other_depth``/``other_prim`` (h * w,) are
    ``dst``'s pixel-centre pass.

    Returns
    -------
    flow : (n, 2) float32
        0 on background and where the hit cannot be carried or lands behind the camera.
    occluded : (n,) float32
        0 or 1 (0 on background).
    """
    prim = np.ascontiguousarray(prim, dtype=np.int64).reshape(-1)
    bary = np.ascontiguousarray(bary).reshape(-1, 2)
    n = prim.size
    flow = np.zeros((n, 2), dtype=np.float32)
    occluded = np.zeros(n, dtype=np.float32)
    if kernels.ACTIVE and n:
        flip = np.ascontiguousarray(motion.mirrored(src) != motion.mirrored(dst))
        m, ortho, fl, ha, va, ho, vo, near, far, w, h = _camera_args(other_camera)
        _flow_kernel(np.ascontiguousarray(src.tri_object, dtype=np.int64), src_tris.local, src_tris.counts,
                     dst_tris.counts, np.ascontiguousarray(dst.present, dtype=np.bool_), dst_tris.start,
                     dst_tris.order, flip, np.ascontiguousarray(dst.vertices, dtype=np.float64),
                     np.ascontiguousarray(dst.triangles, dtype=np.int64), prim, bary,
                     np.ascontiguousarray(pixels, dtype=np.float64), m, ortho, fl, ha, va, ho, vo, near, far, w, h,
                     np.ascontiguousarray(other_depth, dtype=np.float64),
                     np.ascontiguousarray(other_prim, dtype=np.int64), motion.OCCLUSION_TOLERANCE, _GRAZING_COS,
                     flow, occluded)
        return flow, occluded
    hit = np.flatnonzero(prim >= 0)
    carried = motion.carry(src, src_tris, dst, dst_tris, prim[hit], bary[hit, 0], bary[hit, 1])
    result = motion.flow_and_occlusion(pixels[hit], other_camera, carried, other_depth, other_prim)
    flow[hit] = result.flow
    occluded[hit] = result.occluded
    return flow, occluded
