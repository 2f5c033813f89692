"""Images a scene references (material textures, dome environments): opened, described, read as linear floats.

Owns the one reader both :mod:`semantics_cli.io.textures` and
:mod:`semantics_cli.io.environment` build on:

* A key is a file path, or ``package.usdz[member]`` for a file inside a USDZ
  package (USD's resolved form of a package-relative asset path, nested
  packages as ``outer.usdz[inner.usdz[member]]``): the member is read with
  :mod:`zipfile` (USDZ members are stored, never compressed) and decoded by
  OpenImageIO from a temporary copy, removed on close.
* Every format OpenImageIO reads (PNG 8/16-bit, JPEG incl. CMYK, which it turns
  into RGB, TGA, TIFF, EXR, HDR, ...), stored values kept (alpha is never
  (un)premultiplied), as float32 of the stored values (integer formats in
  [0, 1]).
* :func:`srgb_to_linear`, the one sRGB decode (IEC 61966-2-1).

Failures are :class:`OSError` with a one-line reason that does not name the
key (the callers name the texture, the light or the file in their own words).
"""

from __future__ import annotations

import io
import os
import re
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from semantics_cli.io.imagefile import UNASSOCIATED_ALPHA, oiio_error

__all__ = ["SourceInfo", "package_file", "probe", "read_info", "read_source", "srgb_to_linear"]

_PACKAGED = re.compile(r"^(?P<package>.+?\.usdz)\[(?P<member>.+)\]$", re.IGNORECASE)
_WRAP_NAMES = {"black": "black", "clamp": "clamp", "periodic": "repeat", "mirror": "mirror"}


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """The sRGB transfer function undone (IEC 61966-2-1), element-wise on values in [0, 1]; float32."""
    v = np.asarray(values, dtype=np.float32)
    return np.where(v <= np.float32(0.04045), v / np.float32(12.92),
                    ((v + np.float32(0.055)) / np.float32(1.055)) ** np.float32(2.4)).astype(np.float32)


def package_file(key: str) -> Path:
    """The file on disk that holds ``key``: the outermost package of a package member, else the key itself."""
    m = _PACKAGED.match(str(key))
    return Path(m.group("package") if m is not None else str(key))


@dataclass(frozen=True)
class SourceInfo:
    """What an image's header says.

    Attributes
    ----------
    width, height, channels : int
    names : tuple of str
        Channel names, upper-cased, without their layer prefix (``R``, ``G``, ``B``, ``A``, ``Y`` ...).
    integer_bits : int
        8, 16 or 32 for integer formats, 0 for float ones.
    wrap : (str, str) or None
        The file's ``wrapmodes`` (``black``, ``clamp``, ``repeat``, ``mirror``), None when it says none.
    layout : str
        OpenImageIO's ``textureformat`` (an EXR's ``envmap``, what ``maketx`` wrote): ``"latlong"``, ``"cube"``
        or ``""``.
    linear : bool
        The file says its values are linear (``oiio:ColorSpace``).
    """

    width: int
    height: int
    channels: int
    names: tuple[str, ...]
    integer_bits: int
    wrap: tuple[str, str] | None
    layout: str
    linear: bool


class _Opened:
    """A key opened for reading (a package member through a temporary copy, removed on close)."""

    def __init__(self, key: str):
        self._tmp: str | None = None
        self.input = None
        path = key
        m = _PACKAGED.match(key)
        if m is not None:
            path = self._extract(m.group("package"), m.group("member"))
        if not Path(path).is_file():
            self.close()
            raise OSError("no such file" if not Path(path).exists() else "not a file")
        config = oiio.ImageSpec()
        config.attribute(UNASSOCIATED_ALPHA, 1)
        self.input = oiio.ImageInput.open(path, config)
        if self.input is None:
            self.close()
            raise OSError(oiio_error())

    def _extract(self, package: str, member: str) -> str:
        source: str | bytes = package  # the package's path, then the bytes of a package inside it
        while True:  # loop over nested packages (one or two)
            inner = _PACKAGED.match(member)
            with zipfile.ZipFile(source if isinstance(source, str) else io.BytesIO(source)) as zf:
                data = zf.read(inner.group("package") if inner is not None else member)
            if inner is None:
                break
            source, member = data, inner.group("member")
        fd, self._tmp = tempfile.mkstemp(suffix=Path(member).suffix, prefix="scenesem-image-")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        return self._tmp

    def close(self) -> None:
        if self.input is not None:
            self.input.close()
            self.input = None
        if self._tmp is not None:
            try:
                os.unlink(self._tmp)
            except OSError:
                pass
            self._tmp = None


def _open(key: str) -> _Opened:
    try:
        return _Opened(str(key))
    except (OSError, KeyError, zipfile.BadZipFile, RuntimeError, ValueError) as exc:
        raise OSError(str(exc) or type(exc).__name__) from None


def _info(spec) -> SourceInfo:
    fmt = str(spec.format)
    bits = 8 if fmt in ("uint8", "int8") else 16 if fmt in ("uint16", "int16") else 32 if fmt in ("uint32", "int32") else 0
    wrap = None
    modes = spec.get_string_attribute("wrapmodes")
    if modes:
        parts = [_WRAP_NAMES.get(p.strip(), "") for p in modes.split(",")]
        parts = (parts + parts)[:2]
        if all(parts):
            wrap = (parts[0], parts[1])
    texture_format = str(spec.getattribute("textureformat") or "").lower()
    layout = "latlong" if "latlong" in texture_format else "cube" if "cube" in texture_format else ""
    space = str(spec.getattribute("oiio:ColorSpace") or "").lower()
    names = tuple(str(n).split(".")[-1].upper() for n in spec.channelnames)
    return SourceInfo(int(spec.width), int(spec.height), int(spec.nchannels), names, bits, wrap, layout,
                      "lin" in space)


def probe(key: str) -> str | None:
    """None when ``key`` opens as an image, else a one-line reason (missing file, not an image, ...)."""
    try:
        opened = _open(key)
    except OSError as exc:
        return str(exc)
    opened.close()
    return None


def read_info(key: str) -> SourceInfo:
    """The header of an image key (raises OSError with a one-line reason)."""
    opened = _open(key)
    try:
        return _info(opened.input.spec())
    finally:
        opened.close()


def read_source(key: str) -> tuple[np.ndarray, SourceInfo]:
    """(h, w, c) float32 of the stored values of the key's first subimage (row 0 at the top), and its header.

    Raises OSError with a one-line reason when the image cannot be read (also what a corrupt file makes
    OpenImageIO raise).
    """
    opened = _open(key)
    try:
        info = _info(opened.input.spec())
        try:
            pixels = opened.input.read_image(0, 0, 0, info.channels, "float")
        except (UnicodeDecodeError, ValueError, RuntimeError, OverflowError, TypeError, IndexError) as exc:
            raise OSError(f"unreadable or corrupt image ({type(exc).__name__})") from None
        if pixels is None:
            raise OSError(oiio_error(opened.input))
    finally:
        opened.close()
    return np.asarray(pixels, dtype=np.float32).reshape(info.height, info.width, info.channels), info
