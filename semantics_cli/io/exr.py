"""OpenEXR files as scenesem writes and reads them: the entry point, and the writer with its codec rules.

:func:`write_exr` writes a (multi-part) EXR atomically, choosing per part the
codec (:func:`check_codec_available`, :func:`openexr_version`) and the writer:
scenesem's own chunk writer (:mod:`semantics_cli.io.exr_chunks`) where it
applies (:func:`own_writer_applies`), else OpenImageIO through
:func:`semantics_cli.io.imagefile.write_subimages` (a temporary file in the
destination folder, which must exist, moved into place), so a reader never sees
a half-written file. Files carry no ``DateTime`` unless asked for, so equal
inputs give identical bytes. Storage rules enforced here: ``uint`` parts and
Cryptomatte parts only take lossless compressions, and Cryptomatte IDs are never
HALF (HALF IDs resolve nothing).

This module also hands on the rest of the EXR API, so callers import everything
from here: the part model (:class:`ExrPart`, :class:`ExrPartHeader`,
:func:`cryptomatte_keys`, :func:`attributes_as_read`: :mod:`semantics_cli.io.exr_part`)
and the readers (:func:`read_exr`, :func:`read_exr_header`,
:func:`read_exr_channels`, :func:`read_exr_parts`: :mod:`semantics_cli.io.exr_read`).
Cryptomatte layers inside EXR parts are :mod:`semantics_cli.io.cryptomatte_layers`;
PNG and the any-format reader are :mod:`semantics_cli.io.images`.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import OpenImageIO as oiio

from semantics_cli.errors import ImageError
from semantics_cli.io.exr_chunks import CHUNK_CODECS, ChunkReuse, plain_attribute, write_scanline_exr
from semantics_cli.io.exr_part import (
    STORAGE,
    AttributeValue,
    ExrPart,
    ExrPartHeader,
    attributes_as_read,
    cryptomatte_keys,
)
from semantics_cli.io.exr_read import (
    read_exr,
    read_exr_channels,
    read_exr_header,
    read_exr_parts,
)
from semantics_cli.io.imagefile import write_subimages

__all__ = [
    "AttributeValue",
    "ChunkReuse",
    "ExrPart",
    "ExrPartHeader",
    "WRITERS",
    "attributes_as_read",
    "check_codec_available",
    "cryptomatte_keys",
    "openexr_version",
    "own_writer_applies",
    "read_exr",
    "read_exr_channels",
    "read_exr_header",
    "read_exr_parts",
    "write_exr",
]

_LOSSLESS_COMPRESSIONS = frozenset({"none", "rle", "zip", "zips", "piz", "zstd"})
#: Codecs newer than the OpenEXR format's first release: (OpenEXR version that reads and writes them)
_CODEC_SINCE = {"zstd": (3, 5)}
_LOSSY_COMPRESSIONS = frozenset({"pxr24", "b44", "b44a", "dwaa", "dwab"})
#: ``write_exr(writer=...)``: ``auto`` picks scenesem's own chunk writer where it applies, else OpenImageIO
WRITERS = ("auto", "scenesem", "openimageio")


def write_exr(
    path: str | os.PathLike[str],
    parts: Sequence[ExrPart],
    compression: str | Mapping[str, str] = "zip",
    reuse: ChunkReuse | None = None,
    writer: str = "auto",
) -> None:
    """Write a (multi-part) EXR atomically.

    ``zip``, ``zips`` and ``none`` parts whose attribute names are namespaced
    (``scenesem/...``, ``cryptomatte/...``) are written by scenesem's own chunk
    writer (:mod:`semantics_cli.io.exr_chunks`: the header OpenImageIO would
    write, chunks deflated by libdeflate, unchanged chunks of the previous write
    reused through ``reuse``); everything else by OpenImageIO. Either way every
    pixel and header attribute reads back the same.

    Parameters
    ----------
    path : path-like
        Destination, ending in ``.exr``; replaced atomically if it exists.
    parts : sequence of ExrPart
        At least one part, unique names, all the same width and height.
    compression : str or mapping of part name to str
        ``none``, ``rle``, ``zip``, ``zips``, ``piz``, ``zstd`` (lossless; ``zstd``
        needs OpenEXR 3.5 to write and to read) or ``pxr24``,
        ``b44``, ``b44a``, ``dwaa``, ``dwab`` (lossy; refused for uint parts and
        Cryptomatte parts), optionally ``codec:level`` (``zip:1`` .. ``zip:12``
        for the deflate level; ``zip`` alone is level 1 with scenesem's writer).
        A mapping picks per part name, with ``"*"`` as the default (else ``zip``).
    reuse : ChunkReuse or None
        Kept between the writes of a sequence: chunks whose pixels equal the
        previous write's (same part name, size, channels, type, codec) are not
        compressed again. Only scenesem's writer uses it.
    writer : {"auto", "scenesem", "openimageio"}
        ``auto``: scenesem's writer where it applies (above), else OpenImageIO;
        ``scenesem`` refuses parts it cannot write; ``openimageio`` always
        writes through OpenImageIO.

    Raises
    ------
    ImageError
        On invalid parts or options, or if the file cannot be written (nothing
        is left behind: no partial file, no temporary file).
    """
    path = Path(path)
    if path.suffix.lower() != ".exr":
        raise ImageError(f"cannot write {path}: an EXR path must end in .exr")
    parts = list(parts)
    if not parts:
        raise ImageError(f"cannot write {path}: no EXR parts given")
    bad = [type(p).__name__ for p in parts if not isinstance(p, ExrPart)]
    if bad:
        raise ImageError(f"cannot write {path}: parts must be ExrPart, got {bad[0]}")
    names = [p.name for p in parts]
    if len(set(names)) != len(names):
        raise ImageError(f"cannot write {path}: repeated part names {names}")
    sizes = {(p.height, p.width) for p in parts}
    if len(sizes) != 1:
        raise ImageError(f"cannot write {path}: parts differ in size {sorted(sizes)}")
    for part in parts:
        if part.dtype == "half" and cryptomatte_keys(part.attributes):
            raise ImageError(
                f"cannot write {path}: part {part.name!r} is HALF, and HALF ID channels cannot hold Cryptomatte IDs"
            )
    codecs = [_resolve_compression(compression, p) for p in parts]
    if writer not in WRITERS:
        raise ImageError(f"unknown EXR writer {writer!r} (use one of {', '.join(WRITERS)})")
    own = writer != "openimageio" and own_writer_applies(parts, codecs)
    if writer == "scenesem" and not own:
        raise ImageError(f"cannot write {path} with scenesem's EXR writer: it writes {', '.join(CHUNK_CODECS)} "
                         "parts with namespaced attribute names only")
    if own:
        write_scanline_exr(path, parts, codecs, reuse)
        return
    specs = [_spec_for(p, c) for p, c in zip(parts, codecs, strict=True)]
    write_subimages(path, specs, [p.pixels for p in parts], [p.name for p in parts])


def own_writer_applies(parts: Sequence[ExrPart], codecs: Sequence[str]) -> bool:
    """Whether scenesem's chunk writer writes these parts (codecs as resolved, e.g. ``zip`` or ``zip:4``)."""
    return all(c.partition(":")[0] in CHUNK_CODECS for c in codecs) and all(
        plain_attribute(name) for p in parts for name in p.attributes
    )


def _resolve_compression(compression: str | Mapping[str, str], part: ExrPart) -> str:
    """Compression for one part, refusing lossy codecs on integer and ID parts."""
    if isinstance(compression, Mapping):
        chosen = compression.get(part.name, compression.get("*", "zip"))
    else:
        chosen = compression
    if not isinstance(chosen, str):
        raise ImageError(f"EXR compression must be a string, got {chosen!r}")
    codec, _, level = chosen.partition(":")
    codec = codec.lower()
    if codec not in _LOSSLESS_COMPRESSIONS | _LOSSY_COMPRESSIONS:
        raise ImageError(
            f"unknown EXR compression {chosen!r} (use one of {', '.join(sorted(_LOSSLESS_COMPRESSIONS | _LOSSY_COMPRESSIONS))})"
        )
    if level and not level.isdigit():
        raise ImageError(f"EXR compression level must be an integer, got {chosen!r}")
    check_codec_available(codec)
    if codec in _LOSSY_COMPRESSIONS:
        if part.dtype == "uint":
            raise ImageError(
                f"EXR part {part.name!r} holds uint IDs/masks: lossy compression {codec!r} is refused "
                f"(use {', '.join(sorted(_LOSSLESS_COMPRESSIONS))})"
            )
        if cryptomatte_keys(part.attributes):
            raise ImageError(
                f"EXR part {part.name!r} holds Cryptomatte IDs: lossy compression {codec!r} is refused "
                f"(use {', '.join(sorted(_LOSSLESS_COMPRESSIONS))})"
            )
    return f"{codec}:{level}" if level else codec


def check_codec_available(codec: str) -> None:
    """Raise ImageError when this OpenImageIO's OpenEXR is too old to write ``codec`` (e.g. zstd before 3.5)."""
    since = _CODEC_SINCE.get(codec.partition(":")[0].lower())
    if since is not None and openexr_version() < since:
        have = ".".join(map(str, openexr_version())) or "unknown"
        raise ImageError(f"EXR compression {codec!r} needs OpenEXR {'.'.join(map(str, since))} or newer; this "
                         f"OpenImageIO is built with OpenEXR {have} (use zip)")


def openexr_version() -> tuple[int, ...]:
    """Version of the OpenEXR library this OpenImageIO writes with, e.g. (3, 5, 2); () when it does not say."""
    listed = oiio.get_string_attribute("library_list")
    m = re.search(r"openexr:OpenEXR (\d+)\.(\d+)(?:\.(\d+))?", listed)
    return tuple(int(g) for g in m.groups() if g is not None) if m else ()


def _spec_for(part: ExrPart, compression: str) -> oiio.ImageSpec:
    spec = oiio.ImageSpec(part.width, part.height, len(part.channels), STORAGE[part.dtype][1])
    spec.channelnames = part.channels
    spec.attribute("oiio:subimagename", part.name)
    spec.attribute("compression", compression)
    if "DateTime" not in part.attributes:
        spec.attribute("DateTime", "")  # no write time in the header: identical inputs, identical bytes
    for name, value in part.attributes.items():
        spec.attribute(name, value)
    return spec
