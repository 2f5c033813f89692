"""``--camera auto``: a camera that frames the stage's bounds, for stages without one.

The camera looks at the centre of the world bounds (the union over the encoded
frames) from a fixed, documented direction: azimuth 35 degrees from the +Z axis
towards +X (for a Y-up stage; for a Z-up stage from -Y towards +X) and 25 degrees
of elevation above the ground plane, i.e. an elevated three-quarter view. The
lens is 35 mm on a 36 mm wide film; the bounding sphere fills 90 % of the
narrower field of view. Clipping planes hug the sphere. The camera is written
into the encoded layer as a ``UsdGeom.Camera`` at :data:`AUTO_CAMERA_PATH`, so
render and decode use the very same one; ``render --camera auto`` of a stage
that was never encoded frames it the same way (:func:`union_bounds` over the
rendered frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from semantics_cli.errors import SceneError
from semantics_cli.model.camera import Camera

AUTO_CAMERA_PATH = "/ScenesemAutoCamera"
AZIMUTH_DEG = 35.0
ELEVATION_DEG = 25.0
FOCAL_LENGTH = 35.0
HORIZONTAL_APERTURE = 36.0
FILL = 0.9


@dataclass(frozen=True)
class AutoCamera:
    """Plain description of the framing camera (USD camera units)."""

    world_from_cam: np.ndarray  # (4, 4) float64, column vectors
    focal_length: float
    horizontal_aperture: float
    vertical_aperture: float
    near: float
    far: float


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_cam of a camera at ``eye`` looking at ``target`` (-Z forward, +Y up)."""
    forward = target - eye
    forward = forward / np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-12:
        right = np.cross(forward, np.roll(up, 1))
    right = right / np.linalg.norm(right)
    true_up = np.cross(right, forward)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, -forward, eye
    return m


def frame_bounds(bounds: np.ndarray, up_axis: str, width: int, height: int) -> AutoCamera:
    """The auto camera for world bounds (2, 3) at the image aspect ``width / height``."""
    bounds = np.asarray(bounds, dtype=np.float64)
    if bounds.shape != (2, 3) or not np.isfinite(bounds).all() or (bounds[1] < bounds[0]).any():
        raise SceneError("--camera auto needs finite geometry to frame, and the stage has none")
    centre = bounds.mean(axis=0)
    radius = 0.5 * float(np.linalg.norm(bounds[1] - bounds[0]))
    radius = max(radius, 1e-9 * max(1.0, float(np.abs(centre).max())), 1e-30)
    az, el = math.radians(AZIMUTH_DEG), math.radians(ELEVATION_DEG)
    if up_axis.upper() == "Z":
        up = np.array([0.0, 0.0, 1.0])
        direction = np.array([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])
    else:
        up = np.array([0.0, 1.0, 0.0])
        direction = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
    ha = HORIZONTAL_APERTURE
    va = ha * height / width
    half_fov = math.atan(0.5 * min(ha, va) / FOCAL_LENGTH)
    distance = radius / (math.sin(half_fov) * FILL)
    eye = centre + direction * distance
    near = max(distance - 1.5 * radius, distance * 1e-4)
    far = distance + 1.5 * radius
    # USD stores these as float: round now so encode sees what render will read back
    f32 = [float(np.float32(v)) for v in (FOCAL_LENGTH, ha, va, near, far)]
    return AutoCamera(look_at(eye, centre, up), *f32)


def union_bounds(stage, times: list[float]) -> np.ndarray:
    """World bounds (2, 3) of every present object of ``stage`` (its ``frame(t).bounds``) over ``times``."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for t in times:  # loop over frames
        b = stage.frame(t).bounds
        ok = np.isfinite(b).all(axis=(1, 2))
        if ok.any():
            lo = np.minimum(lo, b[ok, 0].min(axis=0))
            hi = np.maximum(hi, b[ok, 1].max(axis=0))
    return np.stack([lo, hi])


def as_camera(auto: AutoCamera, width: int, height: int) -> Camera:
    """``auto`` as the :class:`~semantics_cli.model.camera.Camera` of a ``width`` x ``height`` image."""
    return Camera(
        AUTO_CAMERA_PATH, auto.world_from_cam, "perspective", auto.focal_length,
        auto.horizontal_aperture, auto.vertical_aperture, 0.0, 0.0, auto.near, auto.far,
        width, height,
    )  # fmt: skip
