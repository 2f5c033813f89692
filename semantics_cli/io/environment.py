"""Dome-light environment images, read once per process as linear float32 RGB.

Owns :func:`read_environment`: any image OpenImageIO reads (EXR and Radiance
HDR as stored, in linear float; 8- and 16-bit images such as PNG, JPEG or TIFF
decoded from sRGB unless the file says it is linear), its R, G and B channels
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
import tempfile
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from semantics_cli.errors import ImageError
from semantics_cli.io.imagefile import foreign_input_errors, oiio_error, open_input, write_subimages
from semantics_cli.model.environment import EnvironmentImage

__all__ = ["CACHE_IMAGES", "read_environment", "srgb_to_linear", "write_environment"]

#: Environment images a process keeps (one per dome of the frames it renders, usually one).
CACHE_IMAGES = 4
_CACHE: OrderedDict[str, EnvironmentImage] = OrderedDict()  # one copy per process (see the module docstring)


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """The sRGB transfer function undone (IEC 61966-2-1), element-wise on values in [0, 1]."""
    v = np.asarray(values, dtype=np.float32)
    return np.where(v <= np.float32(0.04045), v / np.float32(12.92),
                    ((v + np.float32(0.055)) / np.float32(1.055)) ** np.float32(2.4)).astype(np.float32)


def read_environment(path: str | os.PathLike[str], read_bytes: Callable[[], bytes] | None = None) -> EnvironmentImage:
    """The environment image at ``path`` (the process's cached copy when the file has not changed).

    Parameters
    ----------
    path : path-like
        The image file; with ``read_bytes``, a package-relative path ``package.usdz[member.exr]``.
    read_bytes : callable, optional
        Returns the member's bytes (USD's asset resolver opens packages); called only when the
        package changed since it was last read.

    Raises
    ------
    ImageError
        The file is missing, not an image, or unreadable (one line naming it).
    """
    name = str(path)
    outer = Path(name.split("[", 1)[0]) if read_bytes is not None else Path(name)
    try:
        st = outer.stat()
    except OSError:
        raise ImageError(f"{outer}: no such file") from None
    key = f"{outer.resolve()}{name[len(str(outer)):]}|{st.st_size}|{st.st_mtime_ns}"
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    if read_bytes is None:
        pixels, layout = _read_rgb(outer)
    else:
        suffix = Path(name.rstrip("]").rsplit("[", 1)[-1]).suffix
        with tempfile.TemporaryDirectory() as tmp:  # OpenImageIO reads files: the member is unpacked once
            member = Path(tmp) / f"environment{suffix}"
            member.write_bytes(read_bytes())
            pixels, layout = _read_rgb(member)
    bad = ~np.isfinite(pixels) | (pixels < 0)
    repaired = int(np.count_nonzero(bad.any(axis=2)))
    if repaired:
        pixels[bad] = 0.0
    image = EnvironmentImage(key, name, pixels, layout=layout, repaired=repaired)
    _CACHE[key] = image
    while len(_CACHE) > CACHE_IMAGES:
        _CACHE.popitem(last=False)
    return image


@foreign_input_errors
def _read_rgb(path: Path) -> tuple[np.ndarray, str]:
    """(h, w, 3) float32 linear RGB of the file's first subimage, and its layout ('' if the file says none).

    The layout is OpenImageIO's ``textureformat`` (an EXR's ``envmap`` attribute, or what ``maketx`` wrote):
    ``"latlong"`` or ``"cube"``.
    """
    path, image_input = open_input(path)
    try:
        spec = image_input.spec()
        names = [str(n).split(".")[-1].upper() for n in spec.channelnames]
        pixels = image_input.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None:
            raise ImageError(f"{path}: cannot read image ({oiio_error(image_input)})")
        texture_format = str(spec.getattribute("textureformat") or "").lower()  # an EXR's envmap, maketx's
        layout = "latlong" if "latlong" in texture_format else "cube" if "cube" in texture_format else ""
        space = str(spec.getattribute("oiio:ColorSpace") or "").lower()
        integer = spec.format.basetype not in (oiio.HALF, oiio.FLOAT, oiio.DOUBLE)
    finally:
        image_input.close()
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    if all(c in names for c in "RGB"):
        rgb = pixels[..., [names.index("R"), names.index("G"), names.index("B")]]
    elif spec.nchannels >= 3:
        rgb = pixels[..., :3]
    else:  # grey (and alpha)
        rgb = np.repeat(pixels[..., :1], 3, axis=2)
    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    if integer and "lin" not in space:
        rgb = srgb_to_linear(rgb)
    return rgb, layout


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
