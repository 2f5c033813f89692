"""Middlebury ``.flo`` optical-flow files (the format Sintel, RAFT, PWC-Net and OpenCV's ``readOpticalFlow`` read).

Layout, little-endian: float32 magic 202021.25 (the bytes ``PIEH``), int32 width,
int32 height, then ``height`` rows of ``width`` (u, v) float32 pairs, u = x to the
right, v = y down, in pixels. Values above 1e9 mean "unknown" by the format's
convention; scenesem writes its flow as rendered (0 where it cannot be carried:
the occlusion image says which pixels to trust).
"""

from __future__ import annotations

import os

import numpy as np

from semantics_cli.errors import OutputError
from semantics_cli.io.atomic import atomic_output

#: The float32 that opens every ``.flo`` file.
FLO_MAGIC = 202021.25


def flo_bytes(flow: np.ndarray) -> bytes:
    """The ``.flo`` file of (h, w, 2) flow (u right, v down, pixels)."""
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise OutputError(f"a .flo file holds (h, w, 2) flow, got shape {flow.shape}")
    h, w = flow.shape[:2]
    head = np.array([FLO_MAGIC], dtype="<f4").tobytes() + np.array([w, h], dtype="<i4").tobytes()
    return head + np.ascontiguousarray(flow, dtype="<f4").tobytes()


def write_flo(path: str | os.PathLike[str], flow: np.ndarray) -> None:
    """Write (h, w, 2) flow as a ``.flo`` file, atomically."""
    data = flo_bytes(flow)
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
