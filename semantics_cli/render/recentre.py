"""Float32 re-centring: tracing a frame far from the origin relative to a nearby point.

Embree traces in float32: a scene 1e6 units from the origin has its vertices and
ray origins rounded to 1/16 unit, enough to move edges by a pixel. The render
(``pipeline/render.py``) and ``encode --method visible``
(``frameblock/visible.py``) therefore trace a frame relative to
:func:`trace_origin` -- zero for ordinary scenes, so their geometry is passed on
untouched -- through :func:`recentre`. The origin depends on the frame's static
geometry only, so it is the same for every frame, for encode and render, and the
static acceleration structure is still built once.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene

#: Frames whose bounds centre lies further from the origin than this many times
#: their half extent are traced relative to that centre (6 bits of float32 lost).
RECENTRE_RATIO = 64.0


def trace_origin(frame: FrameScene) -> np.ndarray:
    """The point a frame is ray traced relative to, (3,) float64.

    The centre of the static objects' bounds (of every present object's when none
    is static), rounded to a multiple of the power of two at or above their half
    extent, so it is exact and stable; zero when that centre is within
    :data:`RECENTRE_RATIO` half extents of the origin (or nothing has bounds).
    """
    bounds = np.asarray(frame.bounds, dtype=np.float64).reshape(-1, 2, 3)
    present = np.asarray(frame.present, dtype=bool) & np.isfinite(bounds).all(axis=(1, 2))
    use = present & ~np.asarray(frame.dynamic, dtype=bool) if frame.dynamic is not None else present
    if not use.any():
        use = present
    if not use.any():
        return np.zeros(3)
    lo, hi = bounds[use, 0].min(axis=0), bounds[use, 1].max(axis=0)
    centre = 0.5 * (lo + hi)
    extent = float(0.5 * (hi - lo).max())
    reach = float(np.abs(centre).max())
    if not math.isfinite(reach) or reach <= RECENTRE_RATIO * extent:
        return np.zeros(3)
    pitch = 2.0 ** math.ceil(math.log2(extent)) if extent > 0 else 2.0 ** math.floor(math.log2(reach) - 20)
    return np.round(centre / pitch) * pitch


def _translated(m: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(..., 4, 4) transforms followed by a translation by ``-origin``."""
    out = np.array(m, dtype=np.float64)
    out[..., :3, 3] -= origin
    return out


def recentre(frame: FrameScene, camera: Camera, origin: np.ndarray) -> tuple[FrameScene, Camera]:
    """The frame and camera translated by ``-origin`` (the same objects when it is zero).

    Parameters
    ----------
    frame : FrameScene
        With its lights (they move too) and materials.
    camera : Camera
    origin : (3,) float64
        From :func:`trace_origin`.

    Returns
    -------
    frame, camera
        Image-space results (hits, depth, normals, shading) are unchanged.
    """
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    if not origin.any():
        return frame, camera
    lights = tuple(dataclasses.replace(li, world_from_light=_translated(li.world_from_light, origin))
                   for li in frame.lights)  # loop over lights (few)
    curves = tuple(dataclasses.replace(c, points=c.points - origin) for c in frame.curves)  # a few sets
    moved = dataclasses.replace(
        frame, vertices=np.asarray(frame.vertices, dtype=np.float64) - origin, bounds=frame.bounds - origin,
        world_from_object=_translated(frame.world_from_object, origin), lights=lights, curves=curves,
    )  # fmt: skip
    return moved, dataclasses.replace(camera, world_from_cam=_translated(camera.world_from_cam, origin))
