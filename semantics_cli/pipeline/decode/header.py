"""The header check: does a render belong to this encoding, resolution and frame?

Owns comparing a render's ``scenesem/*`` header attributes (encoding name, bits,
layout, block grid, frame) and its size with the encoding, with one-line errors
naming both sides. Keys a foreign renderer does not write are not compared.
"""

from __future__ import annotations

import math
from pathlib import Path

from semantics_cli.errors import DecodeError
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model import aovs
from semantics_cli.model.frames import frame_label
from semantics_cli.pipeline.decode.read import MaskImage


def check_header(path: Path, img: MaskImage, encoding: str | None, grid: BlockGrid, time: float | None,
                 subdivision_levels: str | None = None) -> dict:
    """Compare the render's ``scenesem/*`` header and size with the encoding.

    Header keys the render lacks (a foreign renderer) are not compared; the
    resolution always is.

    Parameters
    ----------
    path : Path
        The render (for messages).
    img : MaskImage
    encoding : str or None
        The encoding's name (None: stage-less, not compared).
    grid : BlockGrid
        The encoding's grid.
    time : float or None
        The frame expected (None: not compared).
    subdivision_levels : str or None
        :func:`~semantics_cli.model.subdiv.levels.levels_digest` of the frame's
        subdivision levels as the encoding recorded them (None: not compared):
        a render of another refined surface is refused.

    Returns
    -------
    header : dict
        What the header said (JSON ``verification.header``).

    Raises
    ------
    DecodeError
        One line naming both sides, e.g. "render was made for encoding 'a' (16 bits,
        32x32 blocks) at 1280x720, the encoding is 'cam' (16 bits, 32x32 blocks) at 1920x1080".
    """
    attrs = img.attributes
    found = {
        "encoding": attrs.get(aovs.H_ENCODING),
        "bits": _int_or_none(attrs.get(aovs.H_BITS)),
        "layout": attrs.get(aovs.H_LAYOUT),
        "cols": _int_or_none(attrs.get(aovs.H_COLS)),
        "rows": _int_or_none(attrs.get(aovs.H_ROWS)),
        "frame": _float_or_none(attrs.get(aovs.H_FRAME)),
        "resolution": [img.width, img.height],
    }
    expected = {"encoding": encoding, "bits": grid.bits, "layout": grid.layout, "cols": grid.cols, "rows": grid.rows}
    differs = [k for k, v in expected.items() if found[k] is not None and v is not None and found[k] != v]
    if differs or (img.width, img.height) != (grid.width, grid.height):

        def describe(d, w, h):
            name = repr(d["encoding"]) if d.get("encoding") not in (None, "?") else "an unnamed encoding"
            return f"{name} ({d['bits']} bits, {d['layout']}, {d['cols']}x{d['rows']} blocks) at {w}x{h}"

        if not any(found[k] is not None for k in expected):
            raise DecodeError(f"{path}: render is {img.width}x{img.height}, the encoding is {grid.width}x{grid.height}")
        shown = {k: (found[k] if found[k] is not None else "?") for k in expected}
        raise DecodeError(
            f"{path}: render was made for encoding {describe(shown, img.width, img.height)}, "
            f"the encoding is {describe(expected, grid.width, grid.height)}"
        )
    if time is not None and found["frame"] is not None and not math.isclose(found["frame"], time, abs_tol=1e-6):
        raise DecodeError(f"{path}: render is of frame {frame_label(found['frame'])}, expected frame {frame_label(time)}")
    rendered_levels = attrs.get(aovs.H_SUBDIVISION_LEVELS)
    if subdivision_levels is not None and rendered_levels is not None and str(rendered_levels) != subdivision_levels:
        raise DecodeError(f"{path}: render was made from subdivision surfaces refined to other levels "
                          f"({attrs.get(aovs.H_SUBDIVISION, '?')}) than the encoding's")
    return found


def _int_or_none(v) -> int | None:
    try:
        return None if v is None else int(v)
    except (TypeError, ValueError):
        return None


def _float_or_none(v) -> float | None:
    try:
        return None if v is None else float(v)
    except (TypeError, ValueError):
        return None
