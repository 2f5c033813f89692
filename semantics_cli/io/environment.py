"""Dome-light environment images, read once per process as linear float32 RGB.

Owns :func:`read_environment`: any image :mod:`semantics_cli.io.source_images`
reads (the textures' reader: files, members of ``.usdz`` packages; EXR and
Radiance HDR as stored, in linear float; 8- and 16-bit images such as PNG,
JPEG or TIFF decoded from sRGB unless the file says it is linear), its R, G and B channels
(a grey image is repeated into all three, alpha is dropped), as an
:class:`~semantics_cli.model.environment.EnvironmentImage` whose row 0 is the
file's top row (OpenImageIO's order, the latitude-longitude map's +pi/2).
Negative and non-finite texels are read as 0 and counted
(``EnvironmentImage.repaired``), for the caller to say so.

The images of a process live in one cache keyed by the file's resolved path,
size and modification time, so every frame of a sequence (and every light
naming the file) shares one copy; at most :data:`CACHE_IMAGES` are kept, the
least recently used dropped first.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from semantics_cli.errors import ImageError
from semantics_cli.io.imagefile import write_subimages
from semantics_cli.io.source_images import package_file, read_source, srgb_to_linear
from semantics_cli.model.environment import EnvironmentImage

__all__ = ["CACHE_IMAGES", "read_environment", "srgb_to_linear", "write_environment"]

#: Environment images a process keeps (one per dome of the frames it renders, usually one).
CACHE_IMAGES = 4
_CACHE: OrderedDict[str, EnvironmentImage] = OrderedDict()  # one copy per process (see the module docstring)


def read_environment(path: str | os.PathLike[str]) -> EnvironmentImage:
    """The environment image at ``path`` (the process's cached copy when the file has not changed).

    Parameters
    ----------
    path : path-like
        The image file, or a package member ``package.usdz[member.exr]`` (USD's resolved form; read by
        :mod:`semantics_cli.io.source_images`, as textures are).

    Raises
    ------
    ImageError
        The file is missing, not an image, or unreadable (one line naming it).
    """
    name = str(path)
    outer = package_file(name)
    try:
        st = outer.stat()
    except OSError:
        raise ImageError(f"{outer}: no such file") from None
    key = f"{outer.resolve()}{name[len(str(outer)):]}|{st.st_size}|{st.st_mtime_ns}"
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    try:
        pixels, layout = _read_rgb(name)
    except OSError as exc:
        raise ImageError(f"{name}: cannot read image ({exc})") from None
    bad = ~np.isfinite(pixels) | (pixels < 0)
    repaired = int(np.count_nonzero(bad.any(axis=2)))
    if repaired:
        pixels[bad] = 0.0
    image = EnvironmentImage(key, name, pixels, layout=layout, repaired=repaired)
    _CACHE[key] = image
    while len(_CACHE) > CACHE_IMAGES:
        _CACHE.popitem(last=False)
    return image


def _read_rgb(key: str) -> tuple[np.ndarray, str]:
    """(h, w, 3) float32 linear RGB of the image's first subimage, and its layout ('' if the file says none).

    The layout is OpenImageIO's ``textureformat`` (an EXR's ``envmap`` attribute, or what ``maketx`` wrote):
    ``"latlong"`` or ``"cube"``. Raises OSError with a one-line reason.
    """
    pixels, info = read_source(key)
    names = info.names
    if all(c in names for c in "RGB"):
        rgb = pixels[..., [names.index("R"), names.index("G"), names.index("B")]]
    elif info.channels >= 3:
        rgb = pixels[..., :3]
    else:  # grey (and alpha)
        rgb = np.repeat(pixels[..., :1], 3, axis=2)
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    if info.integer_bits and not info.linear:
        rgb = srgb_to_linear(rgb)
    return rgb, info.layout


def write_environment(path: str | os.PathLike[str], pixels: np.ndarray, half: bool = True) -> None:
    """Write (h, w, 3) linear RGB as a latitude-longitude EXR, atomically (HALF, or FLOAT with ``half=False``).

    The file says its layout (``textureformat`` "LatLong Environment", an EXR's ``envmap``).
    """
    rgb = np.ascontiguousarray(pixels, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ImageError(f"{path}: environment pixels must be (h, w, 3), got {rgb.shape}")
    spec = oiio.ImageSpec(rgb.shape[1], rgb.shape[0], 3, oiio.HALF if half else oiio.FLOAT)
    spec.channelnames = ("R", "G", "B")
    spec.attribute("compression", "zip")
    spec.attribute("textureformat", "LatLong Environment")
    write_subimages(Path(path), [spec], [rgb.astype(np.float16) if half else rgb])
