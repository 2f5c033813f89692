"""Images other than scenesem's EXR frames: the PNG writer and the any-format reader.

Owns :func:`write_png` (8/16-bit previews, contact sheets, masks as PNG; values
exactly as given, alpha unassociated) and :func:`read_image_any`, which reads a
PNG, TIFF or single-part EXR in its native dtype for the decoder's image input.
Multi-part EXR is :mod:`semantics_cli.io.exr`. Writes go through
:func:`semantics_cli.io.imagefile.write_subimages` (atomic; the folder must exist).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from semantics_cli.errors import ImageError
from semantics_cli.io.imagefile import (
    UNASSOCIATED_ALPHA,
    foreign_input_errors,
    oiio_error,
    open_input,
    write_subimages,
)

__all__ = ["PNG_FILTERS", "ImageInfo", "read_image_any", "write_png"]

_ACCEPTED_FORMATS = {"png": "PNG", "tiff": "TIFF", "openexr": "EXR"}


@dataclass(frozen=True)
class ImageInfo:
    """What :func:`read_image_any` found.

    Attributes
    ----------
    format_name : str
        ``"png"``, ``"tiff"`` or ``"openexr"``.
    width, height : int
    channels : tuple of str
    dtype : str
        Numpy dtype name of the returned pixels (``"uint8"``, ``"uint16"``, ``"uint32"``,
        ``"float16"``, ``"float32"`` ...).
    bits_per_sample : int
        Significant bits the file stores per sample.
    """

    format_name: str
    width: int
    height: int
    channels: tuple[str, ...]
    dtype: str
    bits_per_sample: int


#: libpng's row filter flags (OpenImageIO's ``png:filter``): which filters zlib may choose from
PNG_FILTERS = {"none": 0x08, "sub": 0x10, "up": 0x20, "avg": 0x40, "paeth": 0x80, "all": 0xF8}


def write_png(
    path: str | os.PathLike[str], rgb: np.ndarray, compression: int | None = None, png_filter: str | None = None
) -> None:
    """Write an 8- or 16-bit PNG atomically, values exactly as given.

    Parameters
    ----------
    path : path-like
        Destination ending in ``.png``.
    rgb : (h, w, 3 | 4) or (h, w) / (h, w, 1) uint8 or uint16
        RGB(A) or grey values; alpha is stored unassociated (RGB untouched).
    compression : int or None
        zlib level 0..9 (None: OpenImageIO's default, 6). Lower is faster and larger;
        the pixels are lossless at every level.
    png_filter : str or None
        Row filter(s) zlib may use, a key of :data:`PNG_FILTERS` (None: libpng's
        adaptive choice). Noisy renders compress best without filters: ``"none"`` at
        level 4 writes a 1920x1080 path-traced frame about 4x faster than the
        defaults and smaller.

    Raises
    ------
    ImageError
        Wrong dtype or shape, or the file cannot be written.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ImageError(f"cannot write {path}: a PNG path must end in .png")
    pixels = np.asarray(rgb)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.ndim != 3 or pixels.shape[2] not in (1, 3, 4) or pixels.shape[0] < 1 or pixels.shape[1] < 1:
        raise ImageError(
            f"cannot write {path}: PNG pixels must be (h, w), (h, w, 1), (h, w, 3) or (h, w, 4), got {pixels.shape}"
        )
    if pixels.dtype not in (np.uint8, np.uint16):
        raise ImageError(
            f"cannot write {path}: PNG holds uint8 or uint16, got {pixels.dtype} (convert explicitly)"
        )
    pixels = np.ascontiguousarray(pixels)
    height, width, nchannels = pixels.shape
    spec = oiio.ImageSpec(width, height, nchannels, oiio.UINT8 if pixels.dtype == np.uint8 else oiio.UINT16)
    spec.attribute(UNASSOCIATED_ALPHA, 1)
    if compression is not None:
        if not (isinstance(compression, int) and 0 <= compression <= 9):
            raise ImageError(f"cannot write {path}: PNG compression must be a zlib level 0..9, got {compression!r}")
        spec.attribute("png:compressionLevel", compression)
    if png_filter is not None:
        if png_filter not in PNG_FILTERS:
            raise ImageError(f"cannot write {path}: PNG filter must be one of {', '.join(PNG_FILTERS)}, got {png_filter!r}")
        spec.attribute("png:filter", PNG_FILTERS[png_filter])
    write_subimages(path, [spec], [pixels])


_NUMPY_OF_TYPE = {
    "uint8": np.uint8,
    "uint16": np.uint16,
    "uint": np.uint32,
    "int8": np.int8,
    "int16": np.int16,
    "int": np.int32,
    "half": np.float16,
    "float": np.float32,
    "double": np.float64,
}


@foreign_input_errors
def read_image_any(path: str | os.PathLike[str]) -> tuple[np.ndarray, ImageInfo]:
    """Read a PNG, TIFF or single-part EXR in its native dtype, values as stored.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    pixels : (h, w, c) ndarray
        uint8/uint16/uint32/float16/float32... as stored (HALF mixed with FLOAT in
        one EXR part comes back float32). Alpha is never (un)premultiplied.
    info : ImageInfo

    Raises
    ------
    ImageError
        Missing file, another format (e.g. lossy JPEG), multi-part / multi-page
        files, mixed channel types that no single dtype holds exactly, truncation.
    """
    path, image_input = open_input(path)
    try:
        format_name = image_input.format_name()
        if format_name not in _ACCEPTED_FORMATS:
            raise ImageError(
                f"{path}: {format_name} images are not accepted (PNG, TIFF or single-part EXR only)"
            )
        if image_input.seek_subimage(1, 0):
            raise ImageError(
                f"{path}: has several {'parts' if format_name == 'openexr' else 'pages'}; use read_exr for multi-part EXR"
            )
        image_input.geterror()  # the failed probe for a second subimage is not an error
        if not image_input.seek_subimage(0, 0):
            raise ImageError(f"{path}: cannot read image ({oiio_error(image_input)})")
        spec = image_input.spec()
        formats = {str(f) for f in (list(spec.channelformats) or [spec.format])}
        if len(formats) > 1:
            if formats == {"half", "float"}:
                formats = {"float"}
            else:
                raise ImageError(
                    f"{path}: channels mix {', '.join(sorted(formats))}; no single dtype holds them exactly"
                )
        kind = formats.pop()
        if kind not in _NUMPY_OF_TYPE:
            raise ImageError(f"{path}: unsupported channel type {kind}")
        typedesc = {"uint": oiio.TypeUInt, "float": oiio.TypeFloat, "half": "half"}.get(kind, kind)
        pixels = image_input.read_image(0, 0, 0, spec.nchannels, typedesc)
        if pixels is None or image_input.has_error:
            raise ImageError(
                f"{path}: cannot read pixels, the file is truncated or corrupt ({oiio_error(image_input)})"
            )
        pixels = np.ascontiguousarray(np.asarray(pixels).reshape(spec.height, spec.width, spec.nchannels))
        wanted = np.dtype(_NUMPY_OF_TYPE[kind])
        if pixels.dtype != wanted:
            raise ImageError(f"{path}: read as {pixels.dtype}, expected {wanted}")
        bits = int(spec.getattribute("oiio:BitsPerSample") or wanted.itemsize * 8)
        info = ImageInfo(
            format_name, int(spec.width), int(spec.height), tuple(spec.channelnames), wanted.name, bits
        )
        return pixels, info
    finally:
        image_input.close()
