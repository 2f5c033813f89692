"""Motion vectors from surface points carried on their own triangle: the geometry of the ``motion`` AOV.

Pure numpy, no USD and no ray tracing: the pipeline (:mod:`semantics_cli.pipeline.motion`)
hands in the frames, cameras and pixel-centre hits; this module says where each
pixel's surface point is at another time and whether that frame sees it.

The key a point is carried by
-----------------------------
A pixel-centre hit at time t is ``(object, triangle index within that object,
barycentrics)`` (:class:`ObjectTriangles`): the object index is stable across
frames (``FrameScene.paths``), an object's triangles keep their order from
frame to frame as long as its topology does, and the barycentrics (Embree's
u, v: the point is ``(1 - u - v) a + u b + v c``) stay on the same triangle.
The neighbour frame's triangle is found through its own :class:`ObjectTriangles`,
so the key survives any reordering of the frame's triangle list (static groups
first, moving ones rebuilt, other objects appearing or disappearing). Code that
changes how a frame stores its triangles (instanced prototypes, refined
subdivision surfaces, skinning) keeps motion right by keeping
:meth:`ObjectTriangles.from_frame` and :func:`triangle_corners` true for it.

* Varying topology: an object whose triangle count differs between the two
  frames, or that is absent in the other one, has no carried point
  (``valid`` False); callers mark such pixels occluded with flow 0.
* Mirroring: a copy whose transform changes handedness between the frames has
  its winding flipped by the reader (``usd/geometry.py``: corners ``a, c, b``),
  so its barycentrics are swapped to stay on the same point.

Occlusion (:func:`occlusion`)
-----------------------------
A carried point is occluded in the other frame when it is behind that camera,
off its image, outside its clipping range, or hidden by another surface: the
other frame's pixel-centre hit in the pixel the point lands in is nearer than
the carried point's own surface along that same pixel-centre ray by more than
:data:`OCCLUSION_TOLERANCE` of its depth (the carried triangle's plane is
intersected with that ray, so a surface seen at a grazing angle is compared at
the same ray, not at the carried point half a pixel away). A pixel-centre hit on
the carried triangle itself is never an occluder.

This module is the tested reference; :mod:`semantics_cli.render.motion` runs the
same per-pixel arithmetic as compiled kernels when they are active.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene

#: Relative depth tolerance of the occlusion test: the other frame's surface must be nearer than the carried
#: point's surface (along the same pixel-centre ray) by more than this fraction of its depth to hide it. 1e-3 is
#: ten times the depth error of the float32 hits at the grazing angles a pixel-centre ray still resolves, and
#: what a tessellated curved surface (32 slices) deviates from the carried triangle's plane over a pixel.
OCCLUSION_TOLERANCE = 1e-3
#: |cos| of the angle between a pixel-centre ray and the carried triangle's plane normal below which the plane
#: is too grazing to intersect: the carried point's own depth is compared instead.
_GRAZING_COS = 1e-2


@dataclass(frozen=True)
class ObjectTriangles:
    """The ``(object, triangle index within the object)`` of every triangle of one frame, and back.

    Attributes
    ----------
    counts : (k,) int64
        Triangles per object.
    start : (k + 1,) int64
        ``order[start[o]:start[o + 1]]`` are object ``o``'s triangles.
    order : (t,) int64
        Triangle indices of the frame grouped by object, each object's in frame order.
    local : (t,) int64
        Each triangle's index within its object.
    """

    counts: np.ndarray
    start: np.ndarray
    order: np.ndarray
    local: np.ndarray

    @classmethod
    def from_frame(cls, frame: FrameScene) -> ObjectTriangles:
        """The table of ``frame`` (one stable sort of its ``tri_object``)."""
        tri_object = np.asarray(frame.tri_object, dtype=np.int64)
        counts = np.bincount(tri_object, minlength=frame.num_objects)[: frame.num_objects].astype(np.int64)
        start = np.zeros(frame.num_objects + 1, dtype=np.int64)
        np.cumsum(counts, out=start[1:])
        order = np.argsort(tri_object, kind="stable")
        local = np.empty_like(order)
        local[order] = np.arange(order.size, dtype=np.int64) - np.repeat(start[:-1], counts)
        return cls(counts, start, order, local)

    def triangle_of(self, objects: np.ndarray, local: np.ndarray) -> np.ndarray:
        """(n,) int64 frame triangle of each ``(object, local index)``; -1 where the object has no such triangle."""
        objects = np.asarray(objects, dtype=np.int64)
        local = np.asarray(local, dtype=np.int64)
        ok = (objects >= 0) & (objects < self.counts.size)
        ok[ok] &= (local[ok] >= 0) & (local[ok] < self.counts[objects[ok]])
        out = np.full(objects.shape, -1, dtype=np.int64)
        out[ok] = self.order[self.start[objects[ok]] + local[ok]]
        return out


def triangle_corners(frame: FrameScene, triangles: np.ndarray) -> np.ndarray:
    """(n, 3, 3) float64 world-space corners (a, b, c) of the frame's ``triangles`` (n,) int64 (all >= 0)."""
    return np.asarray(frame.vertices, dtype=np.float64)[np.asarray(frame.triangles)[triangles]]


def barycentric_points(corners: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(n, 3) points ``(1 - u - v) a + u b + v c`` of (n, 3, 3) ``corners``."""
    u = np.asarray(u, dtype=np.float64)[:, None]
    v = np.asarray(v, dtype=np.float64)[:, None]
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    return a + u * (b - a) + v * (c - a)


def mirrored(frame: FrameScene) -> np.ndarray:
    """(k,) bool: whether each object's world transform mirrors (the reader flipped its triangles' winding)."""
    m = np.asarray(frame.world_from_object, dtype=np.float64)[:, :3, :3]
    with np.errstate(invalid="ignore"):
        return np.linalg.det(m) < 0.0


@dataclass(frozen=True)
class Carried:
    """Surface points of one frame carried to another (see :func:`carry`).

    Attributes
    ----------
    points : (n, 3) float64
        World-space position in the other frame (0 where not ``valid``).
    valid : (n,) bool
        The object exists in the other frame with the same triangle count.
    triangles : (n,) int64
        The carried triangle in the other frame (-1 where not ``valid``).
    corners : (n, 3, 3) float64
        Its world-space corners in the other frame, in the source frame's corner order.
    """

    points: np.ndarray
    valid: np.ndarray
    triangles: np.ndarray
    corners: np.ndarray


def carry(
    src: FrameScene, src_tris: ObjectTriangles, dst: FrameScene, dst_tris: ObjectTriangles,
    prim: np.ndarray, u: np.ndarray, v: np.ndarray,
) -> Carried:
    """Carry surface points of ``src`` (triangle ``prim`` at barycentrics ``u``, ``v``) to frame ``dst``.

    Parameters
    ----------
    src, dst : FrameScene
        The frame the points are on and the frame they are carried to (same object table).
    src_tris, dst_tris : ObjectTriangles
        Their tables (:meth:`ObjectTriangles.from_frame`).
    prim : (n,) int64
        Triangles of ``src`` (all >= 0).
    u, v : (n,) float
        Barycentrics on them.

    Returns
    -------
    Carried
    """
    prim = np.asarray(prim, dtype=np.int64)
    objects = np.asarray(src.tri_object, dtype=np.int64)[prim]
    local = src_tris.local[prim]
    same = (src_tris.counts[objects] == dst_tris.counts[objects]) & np.asarray(dst.present, dtype=bool)[objects]
    tri = np.where(same, dst_tris.triangle_of(objects, local), -1)
    valid = tri >= 0
    n = prim.size
    corners = np.zeros((n, 3, 3))
    points = np.zeros((n, 3))
    if valid.any():
        idx = np.flatnonzero(valid)
        c = triangle_corners(dst, tri[idx])
        flip = (mirrored(src) != mirrored(dst))[objects[idx]]
        c[flip] = c[flip][:, [0, 2, 1]]  # back in the source frame's corner order
        corners[idx] = c
        points[idx] = barycentric_points(c, np.asarray(u)[idx], np.asarray(v)[idx])
    return Carried(points, valid, tri, corners)


def surface_points(frame: FrameScene, prim: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-space hit points of ``frame``'s triangles ``prim`` (n,) at ``u``, ``v``, and those corners.

    Returns
    -------
    points : (n, 3) float64
    corners : (n, 3, 3) float64
    """
    corners = triangle_corners(frame, np.asarray(prim, dtype=np.int64))
    return barycentric_points(corners, u, v), corners


def plane_depths(camera: Camera, pixel: np.ndarray, corners: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Depth (along the view axis) where each pixel centre's ray meets the plane of its triangle.

    Parameters
    ----------
    camera : Camera
    pixel : (n,) int64
        Row-major pixel index (``y * width + x``).
    corners : (n, 3, 3) float64
        World-space triangle per pixel.
    fallback : (n,) float64
        Depth used where the ray grazes the plane (or the triangle is degenerate).

    Returns
    -------
    (n,) float64
    """
    ys, xs = np.divmod(np.asarray(pixel, dtype=np.int64), camera.width)
    o_cam, d_cam = camera.rays_cam(xs + 0.5, ys + 0.5)
    m = camera.cam_from_world
    a = corners[:, 0] @ m[:3, :3].T + m[:3, 3]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]) @ m[:3, :3].T
    length = np.linalg.norm(normal, axis=1)
    denom = np.einsum("ij,ij->i", normal, d_cam)
    ok = np.abs(denom) > _GRAZING_COS * np.maximum(length, 1e-300)
    t = np.einsum("ij,ij->i", normal, a - o_cam) / np.where(ok, denom, 1.0)
    depth = -(o_cam[:, 2] + t * d_cam[:, 2])
    return np.where(ok & (length > 0) & np.isfinite(depth), depth, fallback)


def bounds_centres(frame: FrameScene) -> np.ndarray:
    """(k, 3) float64 centres of the objects' world bounds; NaN for an object absent from the frame."""
    b = np.asarray(frame.bounds, dtype=np.float64)
    c = 0.5 * (b[:, 0] + b[:, 1])
    c[~np.asarray(frame.present, dtype=bool)] = np.nan
    return c


@dataclass(frozen=True)
class Flow:
    """One direction of motion for n surface points (see :func:`flow_and_occlusion`).

    Attributes
    ----------
    flow : (n, 2) float64
        Pixels, x right, y down: projected position in the other frame minus in this one (0 where unusable).
    occluded : (n,) bool
    """

    flow: np.ndarray
    occluded: np.ndarray


def occlusion(
    camera: Camera, carried: Carried, pixels: np.ndarray, depth: np.ndarray, in_front: np.ndarray,
    other_depth: np.ndarray, other_prim: np.ndarray,
) -> np.ndarray:
    """Whether each carried point is hidden in the other frame (see the module docstring).

    Parameters
    ----------
    camera : Camera
        The other frame's camera.
    carried : Carried
    pixels : (n, 2) float64
        The carried points projected by ``camera`` (continuous pixel coordinates).
    depth : (n,) float64
        Their depth along ``camera``'s view axis.
    in_front : (n,) bool
        Projectable (in front of a perspective camera).
    other_depth : (h * w,) float64
        The other frame's pixel-centre depth (``inf`` on background).
    other_prim : (h * w,) int64
        The other frame's pixel-centre triangle (-1 on background).

    Returns
    -------
    (n,) bool
    """
    w, h = camera.width, camera.height
    px, py = pixels[:, 0], pixels[:, 1]
    seen = carried.valid & in_front & (px >= 0) & (px < w) & (py >= 0) & (py < h)
    seen &= (depth >= camera.near) & (depth <= camera.far)
    idx = np.flatnonzero(seen)
    q = np.floor(py[idx]).astype(np.int64) * w + np.floor(px[idx]).astype(np.int64)
    own = other_prim[q] == carried.triangles[idx]
    surface = plane_depths(camera, q, carried.corners[idx], depth[idx])
    hidden = ~own & (other_depth[q] < surface * (1.0 - OCCLUSION_TOLERANCE))
    occluded = ~seen
    occluded[idx] = hidden
    return occluded


def flow_and_occlusion(
    pixels: np.ndarray, other_camera: Camera, carried: Carried, other_depth: np.ndarray, other_prim: np.ndarray,
) -> Flow:
    """Flow from this frame to the other one, and its occlusion, for surface points carried there.

    Parameters
    ----------
    pixels : (n, 2) float64
        The points' projection in this frame (continuous pixel coordinates).
    other_camera : Camera
    carried : Carried
        The points in the other frame (:func:`carry`).
    other_depth, other_prim : (h * w,) arrays
        The other frame's pixel-centre depth and triangle (see :func:`occlusion`).

    Returns
    -------
    Flow
        Points that cannot be carried (varying topology, absent object) or land
        behind the other camera have flow 0 and are occluded.
    """
    proj, depth, in_front = other_camera.project(carried.points)
    usable = carried.valid & in_front
    flow = np.where(usable[:, None], proj - pixels, 0.0)
    occluded = occlusion(other_camera, carried, proj, depth, in_front, other_depth, other_prim)
    return Flow(flow, occluded)
