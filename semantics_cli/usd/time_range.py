"""A layer's authored time range, read as a stage reads its root layer's.

``UsdStage::HasAuthoredTimeCodeRange`` is true when the root layer authors both
``startTimeCode`` and ``endTimeCode``, or both of the deprecated ``startFrame`` and
``endFrame`` that USD still honours (then ``GetStartTimeCode``/``GetEndTimeCode`` return
them). Stages written before USD 0.8 (OpenUSD's own test assets among them) author
``startFrame``/``endFrame`` only; reading ``startTimeCode`` alone loses their range.
"""

from __future__ import annotations

from pxr import Sdf


def layer_time_range(layer: Sdf.Layer) -> tuple[float, float] | None:
    """(start, end) the layer authors as a stage's root layer (timeCodes, else the legacy frames), else None."""
    if layer.HasStartTimeCode() and layer.HasEndTimeCode():
        return float(layer.startTimeCode), float(layer.endTimeCode)
    root = layer.pseudoRoot
    if root is not None and root.HasInfo("startFrame") and root.HasInfo("endFrame"):
        return float(root.GetInfo("startFrame")), float(root.GetInfo("endFrame"))
    return None
