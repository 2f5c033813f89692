"""Primary rays: the one camera model every pass uses.

Beauty samples, the pixel-centre AOV pass and ``primary_hits`` (``encode
--method visible``) all go through :func:`rays_through`, so their hits agree
exactly for the same pixel coordinates. It evaluates the same formulas as
``scene.Camera.rays`` (origins on the near plane, unit directions, ``tmax``
to the far plane) written for ``(3, n)`` structure-of-arrays float32 output
(what Embree consumes), which saves the (n, 3) float64 temporaries and
transposes; ``tests/test_render_camera.py`` checks both agree to float32
precision.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model.camera import APERTURE_UNIT, Camera
from semantics_cli.render.rays import RayBatch


def generate_camera_rays(camera: Camera, pixel_index: np.ndarray, offsets: np.ndarray) -> RayBatch:
    """Rays through pixel ``pixel_index`` at sub-pixel ``offsets``.

    Parameters
    ----------
    camera : Camera
    pixel_index : (n,) int64
        Row-major ``y * width + x``.
    offsets : (n, 2) float64 or (2,) float64
        Position inside the pixel from its top-left corner (0.5, 0.5 is the centre).

    Returns
    -------
    RayBatch
        (3, n) float32 origins and unit directions, (n,) float64 tmax.
    """
    pixel_index = np.asarray(pixel_index, dtype=np.int64)
    y, x = np.divmod(pixel_index, camera.width)
    offsets = np.asarray(offsets, dtype=np.float64)
    if offsets.ndim == 1:
        return rays_through(camera, x + offsets[0], y + offsets[1], pixel_index)
    return rays_through(camera, x + offsets[:, 0], y + offsets[:, 1], pixel_index)


def rays_through(camera: Camera, px: np.ndarray, py: np.ndarray, pixel_index: np.ndarray) -> RayBatch:
    """Rays through continuous pixel coordinates ``px, py`` (n,) float64 (x right, y down).

    Same model as ``Camera.rays``: film point ``f = ndc * aperture / 2 + offset``;
    perspective rays leave the near plane along ``(f / focal_length, -1)``,
    orthographic ones leave ``(f * APERTURE_UNIT, -near)`` along -Z; ``tmax`` is
    ``(far - near) / |d_z|`` for the unit camera-space direction ``d``. The film
    mapping is float64; origins and directions are float32 (Embree's precision).

    Returns
    -------
    RayBatch
        (3, n) float32 origins and unit directions, (n,) float64 tmax.
    """
    px = np.asarray(px, dtype=np.float64)
    py = np.asarray(py, dtype=np.float64)
    n = px.shape[0]
    fx = (px * (2.0 / camera.width) - 1.0) * (0.5 * camera.horizontal_aperture) + camera.horizontal_offset
    fy = (1.0 - py * (2.0 / camera.height)) * (0.5 * camera.vertical_aperture) + camera.vertical_offset
    m = np.asarray(camera.world_from_cam, dtype=np.float64)
    ex, ey, ez, origin = (m[:3, i : i + 1].astype(np.float32) for i in range(4))
    if camera.is_orthographic:
        origins = ex * (fx * APERTURE_UNIT).astype(np.float32)
        origins += ey * (fy * APERTURE_UNIT).astype(np.float32)
        origins += ez * np.float32(-camera.near) + origin
        d = -m[:3, 2]
        d = d / np.linalg.norm(d)
        directions = np.ascontiguousarray(np.broadcast_to(d.astype(np.float32).reshape(3, 1), (3, n)))
        tmax = np.full(n, camera.far - camera.near)
    else:
        dx = fx / camera.focal_length
        dy = fy / camera.focal_length
        world = ex * dx.astype(np.float32)
        world += ey * dy.astype(np.float32)
        world -= ez
        origins = world * np.float32(camera.near)
        origins += origin
        world *= np.float32(1.0) / np.sqrt(world[0] * world[0] + world[1] * world[1] + world[2] * world[2])
        directions = world
        tmax = (camera.far - camera.near) * np.sqrt(dx * dx + dy * dy + 1.0)
    return RayBatch(origins, directions, tmax, np.asarray(pixel_index, dtype=np.int64))
