"""The semantics JSON as text: its values made JSON-safe, and the deterministic document text.

Owns how :mod:`semantics_cli.pipeline.semantics.model` writes its documents:
non-finite floats become ``null`` (vectorised over arrays), matrices nested
lists, the camera a record, and :func:`dumps` the one serialisation (sorted
keys, no NaN, compact separators, a trailing newline) that makes a rerun's
bytes identical. :class:`BlockText` keeps a sequence's block-table text
between frames.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from semantics_cli.errors import DecodeError
from semantics_cli.model.camera import Camera


def frame_number(t: float) -> float | int:
    return int(t) if float(t).is_integer() else float(t)


def finite_or_none(v) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def float_list(a) -> list:
    return [finite_or_none(v) for v in np.asarray(a, dtype=np.float64).tolist()]


def float_rows(a: np.ndarray) -> list:
    a = np.asarray(a, dtype=np.float64)
    if np.all(np.isfinite(a)):
        return (a + 0.0).tolist()
    return nullable(a)


def nullable(a: np.ndarray) -> list:
    """A float array as (nested) lists with None where not finite (vectorised)."""
    a = np.asarray(a, dtype=np.float64) + 0.0
    obj = a.astype(object)
    obj[~np.isfinite(a)] = None
    return obj.tolist()


def matrix_rows(m: np.ndarray) -> list:
    return [float_list(row) for row in np.asarray(m, dtype=np.float64)]


def camera_record(cam: Camera) -> dict:
    return {
        "path": cam.path,
        "projection": cam.projection,
        "world_from_camera": matrix_rows(cam.world_from_cam),
        "projection_matrix": matrix_rows(cam.clip_from_cam),
        "focal_length": float(cam.focal_length),
        "horizontal_aperture": float(cam.horizontal_aperture),
        "vertical_aperture": float(cam.vertical_aperture),
        "horizontal_aperture_offset": float(cam.horizontal_offset),
        "vertical_aperture_offset": float(cam.vertical_offset),
        "clipping_range": [float(cam.near), float(cam.far)],
        "position": float_list(cam.position),
    }


# ---------------------------------------------------------------------- output
@dataclass
class BlockText:
    """The JSON text of a block table's fixed fields, kept by a sequence for its next frame."""

    key: tuple | None = None
    head: str = ""  # the fields sorted before "pairs_start"
    tail: str = ""  # and after it


#: Stands for the block table in the document until its text is put in (a string no stage can hold).
BLOCKS_TOKEN = "\x00blocks\x00"


def fragment(value) -> str:
    """One value as :func:`dumps` writes it inside a document."""
    return json.dumps(value, sort_keys=True, allow_nan=False, separators=(",", ":"), ensure_ascii=False)


def dumps(doc: dict) -> str:
    """Deterministic JSON text of a document (sorted keys, no NaN, trailing newline).

    Raises
    ------
    DecodeError
        The document holds a NaN or infinity (a bug: every such value must be null).
    """
    try:
        return json.dumps(doc, sort_keys=True, allow_nan=False, separators=(",", ":"), ensure_ascii=False) + "\n"
    except ValueError as exc:
        raise DecodeError(f"semantics JSON holds a non-finite number ({exc})") from exc

