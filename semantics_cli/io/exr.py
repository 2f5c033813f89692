"""OpenEXR files as scenesem writes and reads them: the part model, multi-part I/O, exact UINT.

Owns :class:`ExrPart` (one homogeneous part: name, channels, pixels, storage type,
header attributes) and :class:`ExrPartHeader`, :func:`write_exr`, and the readers
:func:`read_exr`, :func:`read_exr_header`, :func:`read_exr_channels` and
:func:`read_exr_parts` (chosen parts and channels in one open), with the
storage rules below. Cryptomatte layers inside EXR parts are
:mod:`semantics_cli.io.cryptomatte_layers`; PNG and the any-format reader are
:mod:`semantics_cli.io.images`.

EXR files are written as one homogeneous part per storage type (``half``, ``float``,
``uint``): OpenImageIO's Python API converts a whole part through one buffer type,
so mixing UINT with HALF/FLOAT channels in one part cannot be written exactly, while
one part per type round-trips bit for bit (uint32 0..2**32-1 included). Every write
goes through :func:`semantics_cli.io.imagefile.write_subimages` (a temporary file in
the destination folder, which must exist, moved into place), so a reader never sees
a half-written file. Files carry no ``DateTime`` unless asked for, so equal inputs
give identical bytes.

Storage rules enforced here: ``uint`` parts hold uint32 arrays only and only take
lossless compressions; Cryptomatte IDs are FLOAT32 (HALF IDs resolve nothing); no
array is converted to a narrower type behind the caller's back.

Channel order: OpenEXR stores channels sorted by name and OpenImageIO re-groups
them on reading, so read parts may list channels in another order than written;
use :meth:`ExrPart.channel` / :meth:`ExrPart.select` to fetch by name.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from semantics_cli.errors import ImageError
from semantics_cli.io.exr_chunks import CHUNK_CODECS, ChunkReuse, plain_attribute, write_scanline_exr
from semantics_cli.io.imagefile import foreign_input_errors, oiio_error, open_input, write_subimages

__all__ = [
    "ChunkReuse",
    "ExrPart",
    "ExrPartHeader",
    "WRITERS",
    "check_codec_available",
    "cryptomatte_keys",
    "openexr_version",
    "read_exr",
    "read_exr_channels",
    "read_exr_header",
    "read_exr_parts",
    "write_exr",
]

AttributeValue = str | int | float

# storage type name -> (numpy dtype, OIIO type)
_STORAGE = {
    "half": (np.dtype(np.float16), oiio.TypeHalf),
    "float": (np.dtype(np.float32), oiio.TypeFloat),
    "uint": (np.dtype(np.uint32), oiio.TypeUInt),
}
_LOSSLESS_COMPRESSIONS = frozenset({"none", "rle", "zip", "zips", "piz", "zstd"})
#: Codecs newer than the OpenEXR format's first release: (OpenEXR version that reads and writes them)
_CODEC_SINCE = {"zstd": (3, 5)}
_LOSSY_COMPRESSIONS = frozenset({"pxr24", "b44", "b44a", "dwaa", "dwab"})
# Attributes OpenEXR/OpenImageIO own: callers may not set them, readers do not report them.
_RESERVED_ATTRIBUTES = frozenset(
    {
        "compression",
        "name",
        "channels",
        "type",
        "dataWindow",
        "displayWindow",
        "chunkCount",
        "tiles",
        "lineOrder",
        "version",
        "ImageDescription",
    }
)
_RESERVED_PREFIXES = ("oiio:",)
#: ``write_exr(writer=...)``: ``auto`` picks scenesem's own chunk writer where it applies, else OpenImageIO
WRITERS = ("auto", "scenesem", "openimageio")
_INT32_RANGE = (-(2**31), 2**31 - 1)

_CRYPTO_NAME_ATTRIBUTE = re.compile(r"^(?:exr/)?cryptomatte/([^/]+)/name$")


@dataclass(frozen=True, eq=False)
class ExrPart:
    """One homogeneous EXR part.

    Parameters
    ----------
    name : str
        Part name (``oiio:subimagename``), unique in a file.
    channels : tuple of str, length c
        Channel names, e.g. ``("R", "G", "B", "A")`` or ``("mask.w0", ...)``.
    pixels : (h, w, c) ndarray
        float16 for ``"half"``, float32 for ``"float"``, uint32 for ``"uint"``;
        nothing is converted, a wrong dtype raises.
    dtype : {"half", "float", "uint"}
        EXR storage type of every channel.
    attributes : dict[str, str | int | float]
        Header attributes. Ints must fit int32 and floats float32 (EXR's
        attribute types); values that would change raise.
    """

    name: str
    channels: tuple[str, ...]
    pixels: np.ndarray
    dtype: str
    attributes: dict[str, AttributeValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ImageError(f"EXR part name must be a non-empty string, got {self.name!r}")
        channels = tuple(self.channels)
        object.__setattr__(self, "channels", channels)
        where = f"EXR part {self.name!r}"
        if self.dtype not in _STORAGE:
            raise ImageError(f"{where}: dtype must be 'half', 'float' or 'uint', got {self.dtype!r}")
        if not channels or any(not isinstance(c, str) or not c for c in channels):
            raise ImageError(f"{where}: channel names must be non-empty strings, got {channels!r}")
        if len(set(channels)) != len(channels):
            raise ImageError(f"{where}: repeated channel names in {channels!r}")
        pixels = self.pixels
        if not isinstance(pixels, np.ndarray):
            raise ImageError(f"{where}: pixels must be a numpy array, got {type(pixels).__name__}")
        if pixels.ndim != 3 or pixels.shape[2] != len(channels) or pixels.shape[0] < 1 or pixels.shape[1] < 1:
            raise ImageError(f"{where}: pixels must be (h, w, {len(channels)}), got {pixels.shape}")
        wanted = _STORAGE[self.dtype][0]
        if pixels.dtype != wanted:
            raise ImageError(
                f"{where}: a {self.dtype!r} part needs {wanted} pixels, got {pixels.dtype} "
                "(convert explicitly if the values fit)"
            )
        object.__setattr__(self, "pixels", np.ascontiguousarray(pixels))
        object.__setattr__(self, "attributes", _checked_attributes(self.attributes, where))

    @property
    def height(self) -> int:
        """Image height in pixels."""
        return int(self.pixels.shape[0])

    @property
    def width(self) -> int:
        """Image width in pixels."""
        return int(self.pixels.shape[1])

    def channel(self, name: str) -> np.ndarray:
        """Pixels of one channel.

        Parameters
        ----------
        name : str
            A name in ``channels``.

        Returns
        -------
        values : (h, w) ndarray
            A view in the part's dtype.
        """
        if name not in self.channels:
            raise ImageError(
                f"EXR part {self.name!r} has no channel {name!r} (has {', '.join(self.channels)})"
            )
        return self.pixels[:, :, self.channels.index(name)]

    def select(self, names: Sequence[str]) -> np.ndarray:
        """Pixels of several channels in the given order.

        Parameters
        ----------
        names : sequence of str, length k

        Returns
        -------
        values : (h, w, k) ndarray
        """
        missing = [n for n in names if n not in self.channels]
        if missing:
            raise ImageError(
                f"EXR part {self.name!r} has no channel {missing[0]!r} (has {', '.join(self.channels)})"
            )
        return self.pixels[:, :, [self.channels.index(n) for n in names]]


@dataclass(frozen=True)
class ExrPartHeader:
    """Header of one EXR part, without pixels.

    Attributes
    ----------
    index : int
        Part (subimage) index in the file.
    name : str
        Part name, ``"part<index>"`` when the file gives none.
    width, height : int
        Data window size in pixels.
    channels : tuple of str
        Channel names in OpenImageIO's order.
    channel_types : tuple of str
        ``"half"``, ``"float"`` or ``"uint"`` per channel.
    compression : str
        E.g. ``"zip"``.
    attributes : dict[str, str | int | float]
        Scalar header attributes (vectors and matrices are left out, as are the
        reserved ones such as ``compression`` and ``oiio:*``).
    """

    index: int
    name: str
    width: int
    height: int
    channels: tuple[str, ...]
    channel_types: tuple[str, ...]
    compression: str
    attributes: dict[str, AttributeValue]


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def _is_reserved(name: str) -> bool:
    return name in _RESERVED_ATTRIBUTES or name.startswith(_RESERVED_PREFIXES)


def _checked_attributes(attributes: Mapping[str, object], where: str) -> dict[str, AttributeValue]:
    """Validate header attributes against EXR's string/int32/float32 attribute types."""
    if not isinstance(attributes, Mapping):
        raise ImageError(f"{where}: attributes must be a mapping, got {type(attributes).__name__}")
    checked: dict[str, AttributeValue] = {}
    for name, value in attributes.items():  # header attributes, a few dozen at most
        if not isinstance(name, str) or not name:
            raise ImageError(f"{where}: attribute names must be non-empty strings, got {name!r}")
        if _is_reserved(name):
            raise ImageError(f"{where}: attribute {name!r} is reserved for OpenEXR/OpenImageIO")
        if isinstance(value, bool | np.bool_):
            raise ImageError(f"{where}: attribute {name!r} is a bool; store it as int 0/1 or a string")
        if isinstance(value, str):
            checked[name] = value
        elif isinstance(value, int | np.integer):
            if not _INT32_RANGE[0] <= int(value) <= _INT32_RANGE[1]:
                raise ImageError(
                    f"{where}: attribute {name!r}={value} does not fit an EXR int (32-bit); use a string"
                )
            checked[name] = int(value)
        elif isinstance(value, float | np.floating):
            as_float32 = np.float32(value)
            if (
                isinstance(value, float | np.float64)
                and float(as_float32) != float(value)
                and np.isfinite(value)
            ):
                raise ImageError(
                    f"{where}: attribute {name!r}={value!r} is not exact as an EXR float (32-bit); "
                    "pass np.float32(...) to accept rounding, or a string"
                )
            checked[name] = float(as_float32)
        else:
            raise ImageError(f"{where}: attribute {name!r} has unsupported type {type(value).__name__}")
    return checked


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


def cryptomatte_keys(attributes: Mapping[str, object]) -> dict[str, str]:
    """``{key: layer name}`` for every ``[exr/]cryptomatte/<key>/name`` attribute.

    A part with any holds Cryptomatte IDs, so the storage rules refuse HALF and lossy
    codecs for it; :mod:`semantics_cli.io.cryptomatte_layers` finds layers with it.
    """
    found: dict[str, str] = {}
    for name, value in attributes.items():
        match = _CRYPTO_NAME_ATTRIBUTE.match(name)
        if match and isinstance(value, str):
            found[match.group(1)] = value
    return found


def _spec_for(part: ExrPart, compression: str) -> oiio.ImageSpec:
    spec = oiio.ImageSpec(part.width, part.height, len(part.channels), _STORAGE[part.dtype][1])
    spec.channelnames = part.channels
    spec.attribute("oiio:subimagename", part.name)
    spec.attribute("compression", compression)
    if "DateTime" not in part.attributes:
        spec.attribute("DateTime", "")  # no write time in the header: identical inputs, identical bytes
    for name, value in part.attributes.items():
        spec.attribute(name, value)
    return spec


def open_exr(path: str | os.PathLike[str]) -> tuple[Path, oiio.ImageInput]:
    """Open an EXR for reading (any other format is refused); the caller closes it."""
    path, image_input = open_input(path)
    if image_input.format_name() != "openexr":
        found = image_input.format_name()
        image_input.close()
        raise ImageError(f"{path}: not an EXR file (it is {found})")
    return path, image_input


def _channel_type_name(path: Path, typedesc: oiio.TypeDesc) -> str:
    name = str(typedesc)
    if name not in _STORAGE:
        raise ImageError(f"{path}: unsupported EXR channel type {name}")
    return name


def _scalar_attributes(spec: oiio.ImageSpec) -> dict[str, AttributeValue]:
    attributes: dict[str, AttributeValue] = {}
    for attribute in spec.extra_attribs:  # header attributes, not pixels
        if _is_reserved(attribute.name):
            continue
        kind = str(attribute.type)
        if kind in ("string", "int", "float", "double", "uint"):
            attributes[attribute.name] = attribute.value
    return attributes


def part_headers(path: Path, image_input: oiio.ImageInput) -> list[ExrPartHeader]:
    """Headers of every part of an open EXR (:func:`read_exr_header` without the open)."""
    headers: list[ExrPartHeader] = []
    index = 0
    while image_input.seek_subimage(index, 0):  # loop over parts
        spec = image_input.spec()
        if spec.deep:
            raise ImageError(f"{path}: part {index} is a deep image, which is not supported")
        formats = list(spec.channelformats) or [spec.format] * spec.nchannels
        name = spec.getattribute("oiio:subimagename") or f"part{index}"
        headers.append(
            ExrPartHeader(
                index=index,
                name=str(name),
                width=int(spec.width),
                height=int(spec.height),
                channels=tuple(spec.channelnames),
                channel_types=tuple(_channel_type_name(path, f) for f in formats),
                compression=str(spec.getattribute("compression") or "none"),
                attributes=_scalar_attributes(spec),
            )
        )
        index += 1
    if image_input.has_error:
        raise ImageError(f"{path}: corrupt EXR header ({oiio_error(image_input)})")
    names = [h.name for h in headers]
    if len(set(names)) != len(names):
        raise ImageError(f"{path}: repeated EXR part names {names}")
    return headers


def part_pixels(
    path: Path, image_input: oiio.ImageInput, header: ExrPartHeader, begin: int, end: int, storage: str
) -> np.ndarray:
    """Channels ``[begin, end)`` of one part in a storage type; truncation raises."""
    typedesc = "half" if storage == "half" else _STORAGE[storage][1]
    pixels = image_input.read_image(header.index, 0, begin, end, typedesc)
    if pixels is None or image_input.has_error:
        reason = oiio_error(image_input)
        raise ImageError(
            f"{path}: cannot read pixels of part {header.name!r}, the file is truncated or corrupt ({reason})"
        )
    pixels = np.asarray(pixels)
    expected = (header.height, header.width, end - begin)
    if pixels.size != int(np.prod(expected)):
        raise ImageError(f"{path}: part {header.name!r} gave {pixels.shape} pixels, expected {expected}")
    pixels = pixels.reshape(expected)
    wanted = _STORAGE[storage][0]
    if pixels.dtype != wanted:
        raise ImageError(f"{path}: part {header.name!r} read as {pixels.dtype}, expected {wanted}")
    return np.ascontiguousarray(pixels)


def _common_storage(path: Path, header: ExrPartHeader, channel_types: Sequence[str]) -> str:
    """One numpy-exact storage type for a set of channels (half+float read as float)."""
    kinds = set(channel_types)
    if len(kinds) == 1:
        return kinds.pop()
    if "uint" in kinds:
        raise ImageError(
            f"{path}: part {header.name!r} mixes uint with {'/'.join(sorted(kinds - {'uint'}))} channels; "
            "read them separately with read_exr_channels"
        )
    return "float"  # half values are exact in float32


# ---------------------------------------------------------------------------------------------
# EXR
# ---------------------------------------------------------------------------------------------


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


@foreign_input_errors
def read_exr_header(path: str | os.PathLike[str]) -> list[ExrPartHeader]:
    """Headers of every part of an EXR, without reading pixels.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    headers : list of ExrPartHeader
        In file order.

    Raises
    ------
    ImageError
        Missing file, not an EXR, unsupported or corrupt header.
    """
    path, image_input = open_exr(path)
    try:
        return part_headers(path, image_input)
    finally:
        image_input.close()


@foreign_input_errors
def read_exr(path: str | os.PathLike[str]) -> dict[str, ExrPart]:
    """Read every part of an EXR, each in its native type.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    parts : dict[str, ExrPart]
        By part name, in file order. ``uint`` parts come back uint32, ``float``
        float32, ``half`` float16; a foreign part mixing HALF and FLOAT comes back
        as ``float`` (exact).

    Raises
    ------
    ImageError
        Missing file, not an EXR, truncated or corrupt data, or a part that mixes
        uint with float channels (use :func:`read_exr_channels`).
    """
    path, image_input = open_exr(path)
    try:
        parts: dict[str, ExrPart] = {}
        for header in part_headers(path, image_input):  # loop over parts
            storage = _common_storage(path, header, header.channel_types)
            pixels = part_pixels(path, image_input, header, 0, len(header.channels), storage)
            parts[header.name] = ExrPart(
                header.name, header.channels, pixels, storage, _writable(header.attributes)
            )
        return parts
    finally:
        image_input.close()


def _writable(attributes: Mapping[str, AttributeValue]) -> dict[str, AttributeValue]:
    """Attributes as read, coerced to what ExrPart accepts (EXR floats are float32 already)."""
    out: dict[str, AttributeValue] = {}
    for name, value in attributes.items():
        if isinstance(value, float):
            out[name] = np.float32(value)
        elif isinstance(value, int) and not _INT32_RANGE[0] <= value <= _INT32_RANGE[1]:
            out[name] = str(value)
        else:
            out[name] = value
    return out


def attributes_as_read(attributes: Mapping[str, AttributeValue]) -> dict[str, AttributeValue]:
    """The header attributes a reader of the written file gets back: floats through float32, big ints as text.

    What :func:`write_exr` stores for ``attributes`` (see :func:`_writable`), as
    Python values, so a consumer of the parts just written sees what it would
    see reading the file.
    """
    out: dict[str, AttributeValue] = {}
    for name, value in _writable(attributes).items():
        if isinstance(value, np.floating):
            out[name] = float(np.float32(value))
        elif isinstance(value, np.integer):
            out[name] = int(value)
        else:
            out[name] = value
    return out


@foreign_input_errors
def read_exr_channels(
    path: str | os.PathLike[str], channels: Sequence[str], part: str | int | None = None
) -> np.ndarray:
    """Read named channels of one EXR part in their native type.

    Parameters
    ----------
    path : path-like
    channels : sequence of str, length k
        Channel names, returned in this order.
    part : str, int or None
        Part name or index; None picks the first part holding every channel.

    Returns
    -------
    pixels : (h, w, k) ndarray
        uint32, float32 or float16 (HALF mixed with FLOAT comes back float32).

    Raises
    ------
    ImageError
        Channel or part not found, uint mixed with float channels, truncated file.
    """
    channels = list(channels)
    if not channels:
        raise ImageError(f"{path}: no channels requested")
    path, image_input = open_exr(path)
    try:
        headers = part_headers(path, image_input)
        header = _find_part(path, headers, channels, part)
        index = [header.channels.index(c) for c in channels]
        storage = _common_storage(path, header, [header.channel_types[i] for i in index])
        begin, end = min(index), max(index) + 1
        block = part_pixels(path, image_input, header, begin, end, storage)
        if index == list(range(begin, end)):  # asked in the file's order: no reordering copy
            return block
        return np.ascontiguousarray(block[:, :, [i - begin for i in index]])
    finally:
        image_input.close()


@foreign_input_errors
def read_exr_parts(
    path: str | os.PathLike[str], wanted: Mapping[str, Sequence[str] | None]
) -> dict[str, ExrPart]:
    """Read chosen channels of chosen parts in one open, each part in its native type.

    Parameters
    ----------
    path : path-like
    wanted : mapping of part name to sequence of str or None
        The channels to read of each part (None: all of them); a part missing
        from the file is left out of the result, a channel missing from a
        present part raises.

    Returns
    -------
    parts : dict[str, ExrPart]
        By part name, in the order of ``wanted``, with the part's header
        attributes; channels in the order asked for (None: the file's order).

    Raises
    ------
    ImageError
        Missing file, not an EXR, a missing channel, uint mixed with float
        channels in one request, truncated or corrupt data.
    """
    path, image_input = open_exr(path)
    try:
        headers = {h.name: h for h in part_headers(path, image_input)}
        parts: dict[str, ExrPart] = {}
        for name, channels in wanted.items():  # loop over the requested parts (a few)
            header = headers.get(name)
            if header is None:
                continue
            channels = list(header.channels if channels is None else channels)
            missing = next((c for c in channels if c not in header.channels), None)
            if missing is not None:
                raise ImageError(f"{path}: channel {missing!r} not found in part {name!r}")
            index = [header.channels.index(c) for c in channels]
            storage = _common_storage(path, header, [header.channel_types[i] for i in index])
            begin, end = min(index), max(index) + 1
            block = part_pixels(path, image_input, header, begin, end, storage)
            if [i - begin for i in index] != list(range(end - begin)):
                block = np.ascontiguousarray(block[:, :, [i - begin for i in index]])
            parts[name] = ExrPart(name, tuple(channels), block, storage, _writable(header.attributes))
        return parts
    finally:
        image_input.close()


def _find_part(
    path: Path, headers: list[ExrPartHeader], channels: list[str], part: str | int | None
) -> ExrPartHeader:
    if part is None:
        for header in headers:
            if all(c in header.channels for c in channels):
                return header
        everything = {c for h in headers for c in h.channels}
        missing = next((c for c in channels if c not in everything), None)
        if missing is not None:
            raise ImageError(f"{path}: channel {missing!r} not found")
        raise ImageError(f"{path}: channels {channels} are not all in one part")
    if isinstance(part, int):
        if not 0 <= part < len(headers):
            raise ImageError(f"{path}: no part {part} (the file has {len(headers)})")
        header = headers[part]
    else:
        found = [h for h in headers if h.name == part]
        if not found:
            raise ImageError(f"{path}: no part {part!r} (parts: {', '.join(h.name for h in headers)})")
        header = found[0]
    missing = next((c for c in channels if c not in header.channels), None)
    if missing is not None:
        raise ImageError(f"{path}: channel {missing!r} not found in part {header.name!r}")
    return header
