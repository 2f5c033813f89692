"""``--method visible``: ray-cast block coverage, the ground truth.

A block holds an object when any of ``samples`` sub-pixel primary rays inside
the block hits that object first. The rays are the render's own primary rays
(``render.primary_hits``: the camera rays of ``render/camera.py``, traced by
the same accelerator on the same re-centred frame, ``render/recentre.py``), so
at one sample per pixel -- the pixel centre -- the result equals the blocks of
the render's mask/id AOV exactly.

Sub-pixel positions for ``samples > 1``: when ``samples`` is a perfect square s*s,
the centres of an s x s grid of strata; otherwise the first ``samples`` points of
the R2 low-discrepancy sequence (offset 0.5). The same positions are used in every
pixel, so the result is deterministic.
"""

from __future__ import annotations

import math

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import primary_hits
from semantics_cli.render.recentre import recentre, trace_origin

#: Rays cast per batch (bounds memory at any resolution and sample count).
RAY_BATCH = 1 << 20


def subpixel_offsets(samples: int) -> np.ndarray:
    """(samples, 2) float64 offsets inside the unit pixel."""
    if samples == 1:
        return np.array([[0.5, 0.5]])
    s = math.isqrt(samples)
    if s * s == samples:
        c = (np.arange(s) + 0.5) / s
        gx, gy = np.meshgrid(c, c)
        return np.stack([gx.ravel(), gy.ravel()], axis=1)
    g = 1.32471795724474602596  # plastic number
    a = np.array([1.0 / g, 1.0 / (g * g)])
    k = np.arange(1, samples + 1, dtype=np.float64)[:, None]
    return (0.5 + k * a[None, :]) % 1.0


def cover_visible(frame: FrameScene, camera: Camera, grid: BlockGrid, accel, samples: int = 1) -> np.ndarray:
    """(k, num_blocks) bool: blocks in which each object is hit by a primary ray.

    Parameters
    ----------
    frame : FrameScene
    camera : Camera
    grid : BlockGrid
    accel : Accelerator
        Updated here to the frame as traced (see ``render.recentre.recentre``).
    samples : int
        Sub-pixel rays per pixel.
    """
    frame, camera = recentre(frame, camera, trace_origin(frame))
    if getattr(accel, "frame", None) is not frame:
        accel.update(frame)
    covered = np.zeros((frame.num_objects, grid.num_blocks), dtype=bool)
    offsets = subpixel_offsets(samples)
    npix = camera.width * camera.height
    block_of_pixel = grid.pixel_block_image.reshape(-1)
    total = npix * samples
    for start in range(0, total, RAY_BATCH):
        idx = np.arange(start, min(total, start + RAY_BATCH), dtype=np.int64)
        pix, s = np.divmod(idx, samples)
        y, x = np.divmod(pix, camera.width)
        obj = primary_hits(frame, camera, accel, x + offsets[s, 0], y + offsets[s, 1])
        hit = obj >= 0
        covered[obj[hit], block_of_pixel[pix[hit]]] = True
    return covered
