"""Per-frame triangle tables and the surface interaction at a hit.

:class:`SurfaceTable` precomputes, once per frame, everything a hit needs per
triangle (vertex and edges in float64, unit geometric normal, corner shading
normals, object, self-intersection offset) as ``(3, t)`` rows, so a hit costs
a few ``np.take`` gathers. Tables that accelerators gather from carry one
sentinel column at the end: index -1 (a miss) yields object -1 and a zero
normal without any masking.

Ray-origin offsets are scale-aware: a triangle's offset is
``RAY_OFFSET_RELATIVE`` times the largest absolute vertex coordinate of the
triangle, floored at ``RAY_OFFSET_EXTENT`` times the scene's bounding-box
diagonal. Embree intersects float32 copies of the triangles and of the
origins, whose rounding is below 2**-24 of those magnitudes; 2**-16 leaves a
factor of 256 (trimesh's ``_ray_offset_factor`` and pbrt's error bounds play
the same role). Every term scales with the scene, so a scene scaled by 1e-4 or
1e5 renders the same image. New rays leave from ``p + offset * ng`` on the
side of the geometric normal they travel to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.model.scene import FrameScene
from semantics_cli.render import vec

#: Origin offset relative to the triangle's coordinate magnitude.
RAY_OFFSET_RELATIVE = 2.0**-16
#: Floor of the offset relative to the scene's bounding-box diagonal.
RAY_OFFSET_EXTENT = 1e-7


@dataclass(frozen=True)
class SurfaceTable:
    """Per-triangle data of one frame (``t`` triangles; ``+1`` marks the sentinel column).

    Attributes
    ----------
    p0, e1, e2 : (3, t) float32
        First vertex and edges ``p1 - p0``, ``p2 - p0`` (world space), in float32
        like the triangles Embree intersects.
    ng : (3, t + 1) float32
        Unit geometric normal ``cross(e1, e2)``; sentinel zeros.
    tri_object : (t + 1,) int32
        Object index per triangle; sentinel -1.
    n0, dn1, dn2 : (3, t) float32 or None
        Corner shading normals ``n0``, ``n1 - n0``, ``n2 - n0`` (None: flat shading).
    offset : (t,) float32
        Self-intersection offset distance per triangle (world units).
    centre : (3,) float64
        Centre of the scene's bounding box.
    radius : float
        Half the bounding-box diagonal (> 0).
    """

    p0: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    ng: np.ndarray
    tri_object: np.ndarray
    n0: np.ndarray | None
    dn1: np.ndarray | None
    dn2: np.ndarray | None
    offset: np.ndarray
    centre: np.ndarray
    radius: float

    @classmethod
    def from_frame(cls, frame: FrameScene) -> SurfaceTable:
        """Build the table for ``frame`` (vectorised over triangles)."""
        tris = np.asarray(frame.triangles, dtype=np.int64).reshape(-1, 3)
        verts = np.asarray(frame.vertices, dtype=np.float64).reshape(-1, 3)
        t = tris.shape[0]
        pts = verts[tris]  # (t, 3, 3)
        e1 = (pts[:, 1] - pts[:, 0]).T
        e2 = (pts[:, 2] - pts[:, 0]).T
        ng = np.zeros((3, t + 1), dtype=np.float32)
        ng[:, :-1] = vec.normalize(vec.cross(e1, e2))
        p0 = np.ascontiguousarray(pts[:, 0].T, dtype=np.float32)
        e1 = np.ascontiguousarray(e1, dtype=np.float32)
        e2 = np.ascontiguousarray(e2, dtype=np.float32)
        tri_object = np.full(t + 1, -1, dtype=np.int32)
        tri_object[:-1] = np.asarray(frame.tri_object, dtype=np.int32)
        n0 = dn1 = dn2 = None
        if frame.normals is not None and t:
            nrm = np.asarray(frame.normals, dtype=np.float64)[tris]  # (t, 3, 3)
            n0 = np.ascontiguousarray(nrm[:, 0].T, dtype=np.float32)
            dn1 = np.ascontiguousarray((nrm[:, 1] - nrm[:, 0]).T, dtype=np.float32)
            dn2 = np.ascontiguousarray((nrm[:, 2] - nrm[:, 0]).T, dtype=np.float32)
        if t:
            flat = pts.reshape(-1, 3)
            lo, hi = flat.min(axis=0), flat.max(axis=0)
        else:
            lo = hi = np.zeros(3)
        centre = 0.5 * (lo + hi)
        radius = float(0.5 * np.linalg.norm(hi - lo))
        if not radius > 0.0:
            radius = max(float(np.abs(centre).max()), 1.0)
        magnitude = np.abs(pts).max(axis=(1, 2)) if t else np.zeros(0)
        offset = np.maximum(magnitude * RAY_OFFSET_RELATIVE, 2.0 * radius * RAY_OFFSET_EXTENT).astype(np.float32)
        return cls(p0, e1, e2, ng, tri_object, n0, dn1, dn2, offset, centre, radius)

    @property
    def num_triangles(self) -> int:
        return int(self.p0.shape[1])


@dataclass(frozen=True)
class Interaction:
    """Surface data at the hits of a batch of rays (every column is a hit).

    Attributes
    ----------
    p : (3, n) float32
        World-space hit points, interpolated on the float32 triangle. float32
        is safe here: its rounding (2**-24 of the coordinates) is 256 times
        smaller than the ray offsets.
    ng : (3, n) float32
        Unit geometric normal, flipped to the side the ray came from.
    ns : (3, n) float32
        Unit shading normal, flipped to the same side as ``ng``.
    front : (n,) bool
        The ray hit the triangle's front (counter-clockwise) side.
    offset : (n,) float32
        Self-intersection offset for rays leaving the hit.
    object : (n,) int32
        Object index.
    """

    p: np.ndarray
    ng: np.ndarray
    ns: np.ndarray
    front: np.ndarray
    offset: np.ndarray
    object: np.ndarray


def interact(
    table: SurfaceTable,
    prim: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    ng: np.ndarray,
    obj: np.ndarray,
    directions: np.ndarray,
) -> Interaction:
    """Surface interaction of rays ``directions`` (3, n) float32 at their hits.

    Parameters
    ----------
    table : SurfaceTable
    prim : (n,) int64
        Hit triangles (all valid).
    u, v : (n,) float32
        Barycentrics.
    ng : (3, n) float32
        Unit geometric normals of the hit triangles.
    obj : (n,) int32
        Hit objects.
    directions : (3, n) float32
        The rays' directions.
    """
    p = np.take(table.p0, prim, axis=1)
    p += np.take(table.e1, prim, axis=1) * u
    p += np.take(table.e2, prim, axis=1) * v
    front = vec.dot(directions, ng) < 0
    flip = np.where(front, np.float32(1.0), np.float32(-1.0))
    ng_ff = ng * flip
    if table.n0 is not None:
        ns = np.take(table.n0, prim, axis=1)
        ns += np.take(table.dn1, prim, axis=1) * u
        ns += np.take(table.dn2, prim, axis=1) * v
        length = vec.norm(ns)
        good = length > 1e-12
        # same side as the face-forwarded geometric normal
        side = np.where(vec.dot(ns, ng_ff) >= 0, np.float32(1.0), np.float32(-1.0))
        ns *= side / np.where(good, length, np.float32(1.0))
        if not good.all():
            ns = np.where(good, ns, ng_ff)
    else:
        ns = ng_ff
    return Interaction(p, ng_ff, ns, front, np.take(table.offset, prim), obj)
