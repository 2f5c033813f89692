"""A DomeLight's environment texture and orientation, read for ``shading.read_lights``.

Owns what UsdLux says about a dome's texture (the ``DomeLight`` and
``DomeLight_1`` schema docs):

* ``inputs:texture:file`` is resolved by USD's asset resolution (relative to the
  layer that authors it, inside ``.usdz`` packages) and read once per process by
  :func:`semantics_cli.io.environment.read_environment`; a missing or unreadable
  file leaves the dome its constant colour, with a warning naming the light and
  the file.
* ``inputs:texture:format``: ``latlong`` and ``automatic`` (a latitude-longitude
  map unless the file says it is a cube map) are rendered; ``angular``,
  ``mirroredBall`` and ``cubeMapVerticalCross`` are refused with a warning naming
  the light (the dome keeps its constant colour).
* Orientation: OpenEXR's latitude-longitude convention in the light's frame
  (:mod:`semantics_cli.model.environment`): the top of the image is the dome's +Y
  pole, its middle +Z. A ``DomeLight_1`` whose ``poleAxis`` is ``Z``, or
  ``scene`` on a Z-up stage, is first turned by +90 degrees about X (its +Y pole to
  +Z), as UsdImaging's ``domeLight_1Adapter`` does; ``DomeLight`` never is. The
  light's transform (rotation and mirroring; translation and scale do not
  matter at infinity) turns it after that.
"""

from __future__ import annotations

import numpy as np
from pxr import Sdf, Usd, UsdGeom  # the package __init__ registered our plugin first

from semantics_cli.errors import ScenesemError
from semantics_cli.model.environment import EnvironmentImage

#: ``inputs:texture:format`` values that are rendered.
RENDERED_FORMATS = ("automatic", "latlong")
#: The +90 degree turn about X a Z-pole DomeLight_1 gets (column vectors: +Y -> +Z, +Z -> -Y).
Z_POLE_OFFSET = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def pole_offset(prim: Usd.Prim) -> np.ndarray:
    """(4, 4) float64 turn applied to the dome before its transform: identity, or :data:`Z_POLE_OFFSET`."""
    if str(prim.GetTypeName()) != "DomeLight_1":
        return np.eye(4)
    attr = prim.GetAttribute("poleAxis")
    axis = str(attr.Get()) if attr and attr.Get() is not None else "scene"
    if axis == "scene":
        axis = str(UsdGeom.GetStageUpAxis(prim.GetStage())).upper()
    return Z_POLE_OFFSET.copy() if axis == "Z" else np.eye(4)


def dome_texture(prim: Usd.Prim, time: Usd.TimeCode, warnings: list[str]) -> EnvironmentImage | None:
    """The dome's texture to render, or None (no texture authored, or one that cannot be used: warned).

    Parameters
    ----------
    prim : Usd.Prim
        A DomeLight or DomeLight_1.
    time : Usd.TimeCode
    warnings : list of str
        Receives one line naming the light when its texture is not used.
    """
    from semantics_cli.io.environment import read_environment

    path = str(prim.GetPath())
    attr = prim.GetAttribute("inputs:texture:file")
    asset = attr.Get(time) if attr else None
    if not isinstance(asset, Sdf.AssetPath) or not asset.path:
        return None
    fmt_attr = prim.GetAttribute("inputs:texture:format")
    fmt = str(fmt_attr.Get(time)) if fmt_attr and fmt_attr.Get(time) is not None else "automatic"
    if fmt not in RENDERED_FORMATS:
        warnings.append(f"{path}: dome texture {asset.path!r} has inputs:texture:format {fmt!r}, which is not "
                        "supported (only latlong); using the light's constant color")
        return None
    resolved = asset.resolvedPath
    if not resolved:
        warnings.append(f"{path}: dome texture {asset.path!r} cannot be found; using the light's constant color")
        return None
    try:
        image = read_environment(resolved)  # a file, or a member of a .usdz package (``pkg.usdz[sky.exr]``)
    except ScenesemError as exc:
        warnings.append(f"{path}: dome texture {asset.path!r} cannot be read ({exc}); using the light's constant color")
        return None
    if fmt == "automatic" and image.layout == "cube":
        warnings.append(f"{path}: dome texture {asset.path!r} is a cube map, which is not supported (only latlong); "
                        "using the light's constant color")
        return None
    if image.repaired:
        warnings.append(f"{path}: dome texture {asset.path!r} has {image.repaired} negative or non-finite texel(s), "
                        "rendered as black")
    return image
