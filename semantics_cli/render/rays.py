"""Structure-of-arrays ray and hit batches: the renderer's queues.

A :class:`RayBatch` holds parallel arrays, one column per ray; ``take(index)``
compacts every field at once, which is how the wavefront loop drops finished
paths (the shrinking ``live`` index of trimesh's ray queries). A
:class:`HitBatch` is what an accelerator answers for a batch of rays.

Layout: 3-vectors are ``(3, n)`` arrays (one contiguous row per component,
see ``vec.py``). Ray extents are float64; origins, hit points, directions
and normals are float32 (safe: float32 rounding stays far below the
scale-aware ray offsets of ``surface.py``, and Embree consumes float32). A miss has ``prim == -1``, ``object == -1`` and ``t == inf``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


def _take(a: np.ndarray, index: np.ndarray) -> np.ndarray:
    return np.take(a, index, axis=-1) if index.dtype != bool else a[..., index]


@dataclass(frozen=True)
class RayBatch:
    """Rays in flight.

    Attributes
    ----------
    origins : (3, n) float64 or float32
        World-space ray origins (already offset off the surface they leave).
    directions : (3, n) float32
        World-space unit directions.
    tmax : (n,) float64
        Largest accepted hit distance along each ray (``inf`` for none).
    pixel_index : (n,) int64
        Row-major pixel index ``y * width + x`` the ray contributes to.
    """

    origins: np.ndarray
    directions: np.ndarray
    tmax: np.ndarray
    pixel_index: np.ndarray

    def __len__(self) -> int:
        return int(self.pixel_index.shape[0])

    def take(self, index: np.ndarray) -> RayBatch:
        """Rays ``index`` (int indices or a boolean mask) of every field."""
        return RayBatch(**{f.name: _take(getattr(self, f.name), np.asarray(index)) for f in fields(self)})


@dataclass(frozen=True)
class HitBatch:
    """Closest hits of a batch of rays.

    Attributes
    ----------
    t : (n,) float32
        Hit distance along the ray; ``inf`` on a miss.
    prim : (n,) int64
        Index of the hit triangle in ``FrameScene.triangles``; -1 on a miss.
    object : (n,) int32
        Object index of the hit triangle (``FrameScene.tri_object``); -1 on a miss.
    u, v : (n,) float32
        Barycentrics: the hit point is ``(1 - u - v) * p0 + u * p1 + v * p2``.
    ng : (3, n) float32
        Unit geometric normal ``cross(p1 - p0, p2 - p0)`` (front side of a
        counter-clockwise triangle); zeros on a miss.
    inst : (n,) int64 or None
        Global copy of an instanced prototype the ray hit (``surface.InstanceTable``), -1 elsewhere; then
        ``prim`` is the prototype's (local-space) triangle row and ``ng`` the world normal. None: the
        accelerator traced no instances.
    p : (3, n) float32 or None
        World hit points of hits on native curves (the ray's ``o + t d``), NaN in every other column; then
        ``ng`` is Embree's unit geometric normal of the curve there and ``prim``, ``u``, ``v`` a triangle of
        the curve's tessellation under the hit and its barycentrics (so every per-row table holds). None: no
        native curve was hit (``render/curve_hits.py`` makes the interactions of these columns).
    """

    t: np.ndarray
    prim: np.ndarray
    object: np.ndarray
    u: np.ndarray
    v: np.ndarray
    ng: np.ndarray
    inst: np.ndarray | None = None
    p: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.prim.shape[0])

    @property
    def hit(self) -> np.ndarray:
        """(n,) bool: the ray hit a triangle."""
        return self.prim >= 0

    def take(self, index: np.ndarray) -> HitBatch:
        """Hits ``index`` (int indices or a boolean mask) of every field."""
        index = np.asarray(index)
        return HitBatch(**{f.name: None if getattr(self, f.name) is None else _take(getattr(self, f.name), index)
                           for f in fields(self)})
