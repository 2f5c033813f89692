"""A layer's authored time range, read as a stage reads its root layer's.

``UsdStage::HasAuthoredTimeCodeRange`` is true when the root layer authors both
``startTimeCode`` and ``endTimeCode``, or both of the deprecated ``startFrame`` and
``endFrame`` that USD still honours (then ``GetStartTimeCode``/``GetEndTimeCode`` return
them). Stages written before USD 0.8 (OpenUSD's own test assets among them) author
``startFrame``/``endFrame`` only; reading ``startTimeCode`` alone loses their range.
"""

from __future__ import annotations

from pathlib import Path

from pxr import Sdf, Tf

from semantics_cli.usd.diagnostics import trap


def layer_time_range(layer: Sdf.Layer) -> tuple[float, float] | None:
    """(start, end) the layer authors as a stage's root layer (timeCodes, else the legacy frames), else None."""
    if layer.HasStartTimeCode() and layer.HasEndTimeCode():
        return float(layer.startTimeCode), float(layer.endTimeCode)
    root = layer.pseudoRoot
    if root is not None and root.HasInfo("startFrame") and root.HasInfo("endFrame"):
        return float(root.GetInfo("startFrame")), float(root.GetInfo("endFrame"))
    return None


def authored_time_range(path: str | Path) -> tuple[float, float] | None:
    """The time range a USD file authors, as :attr:`~semantics_cli.usd.stage.StageScene.authored_range`, without composing the stage.

    A stage's range is its root layer's ``startTimeCode``/``endTimeCode`` (both
    must be authored), so reading that one layer is enough. None when either is
    missing or the file cannot be read (opening it later reports why).
    """
    with trap() as caught:
        try:
            layer = Sdf.Layer.FindOrOpen(str(path))
        except Tf.ErrorException:
            layer = None
        caught.Clear()
    return None if layer is None else layer_time_range(layer)
