"""scenesem's own EXR writer: scanline parts compressed chunk by chunk, unchanged chunks reused.

What :func:`semantics_cli.io.exr.write_exr` uses for ``zip`` (16 scanlines per
chunk), ``zips`` (1) and ``none`` when every header attribute is one OpenImageIO
writes as it is (:func:`plain_attribute`); every other case goes through
OpenImageIO. The files are OpenEXR 2.0 scanline images, single-part or
multi-part, with the header OpenImageIO writes for the same parts attribute for
attribute (the same names, types and values, in OpenEXR's sorted order: tested
byte for byte); only the compressed chunk bytes differ from OpenImageIO's when
the deflate level or library does.

EXR's zip compression of a chunk (OpenEXR ``ImfZip.cpp``): the chunk's
uncompressed bytes — each scanline's channels in name order, each channel's
pixels as little-endian values — are split into their even and odd bytes
(``b0 b2 b4 ...`` then ``b1 b3 b5 ...``), each byte after the first is replaced
by its difference to the one before plus 128 (mod 256), and the result is
deflated into a zlib stream; a chunk that does not shrink is stored as it is
(readers tell by its size). The split and the differences are numpy over every
chunk that needs compressing at once; the deflate runs per chunk (68 calls for
a 1080-line image) through libdeflate (the ``deflate`` package, the library
OpenEXR itself compresses with), or the standard library's zlib where that
package is missing.

Reuse (:class:`ChunkReuse`): a caller writing one image after another (a
render session's frames) passes the same :class:`ChunkReuse` to each write. It
keeps, per part name, a copy of the last pixels written and their compressed
chunks; a chunk whose pixels are bit-identical to the last write's (same part
name, size, channels, type and codec) keeps its compressed bytes, and only the
others are compressed again — a still camera's static rows cost a comparison,
not a compression. Deflate is deterministic, so a file written with reuse has
the same bytes as one written without.

Single-threaded on purpose: ``scenesem run`` runs one worker process per core.
"""

from __future__ import annotations

import re
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semantics_cli.errors import ImageError
from semantics_cli.io.atomic import atomic_output

try:  # libdeflate: 2.5x zlib's speed at level 1, with the size zlib reaches at level 4
    import deflate as _libdeflate
except ImportError:  # pragma: no cover - a declared dependency; zlib writes the same format
    _libdeflate = None

__all__ = [
    "CHUNK_CODECS",
    "ChunkReuse",
    "DEFAULT_ZIP_LEVEL",
    "deflate_backend",
    "plain_attribute",
    "write_scanline_exr",
    "zip_chunk",
]

#: Codecs this writer handles -> (EXR compression id, scanlines per chunk)
CHUNK_CODECS = {"none": (0, 1), "zips": (2, 1), "zip": (3, 16)}
#: deflate level of ``zip``/``zips`` without ``:level``: libdeflate's level 1 writes a 1080p mask part within
#: 2 % of OpenEXR's own zip size (its level 4) in 0.8x its time, and 0.3x OpenImageIO's write
DEFAULT_ZIP_LEVEL = 1
#: EXR pixel type ids and bytes per value
_PIXEL_TYPE = {"uint": (0, 4), "half": (1, 2), "float": (2, 4)}
_VERSION = 2
_TILED, _LONG_NAMES, _MULTIPART = 0x200, 0x400, 0x1000
_MAGIC = 20000630
#: Attribute names OpenImageIO writes unchanged: namespaced (``scenesem/frame``, ``cryptomatte/<key>/name``).
#: Plain names may be translated (``Copyright`` -> ``owner``, ``DateTime`` -> ``capDate``) and ``prefix:``
#: names are other formats' or OpenImageIO's own, so a part with any of those is written by OpenImageIO.
_PLAIN_NAME = re.compile(r"^[^\s:/]+(?:/[^\s:/]+)+$")


def plain_attribute(name: str) -> bool:
    """Whether OpenImageIO writes header attribute ``name`` under that name (so this writer can too)."""
    return bool(_PLAIN_NAME.match(name))


def deflate_backend() -> str:
    """``"libdeflate"`` (the ``deflate`` package) or ``"zlib"`` (the standard library): what :func:`zip_chunk` uses."""
    return "libdeflate" if _libdeflate is not None else "zlib"


def _deflate(data, level: int, backend: str) -> bytes:
    if backend == "libdeflate":
        return _libdeflate.zlib_compress(data, max(1, min(int(level), 12)))
    return zlib.compress(data, max(1, min(int(level), 9)))


def _zip_prepared(raw: np.ndarray) -> np.ndarray:
    """EXR's zip pre-pass over rows of chunk bytes: even/odd byte split, then the +128 byte differences.

    Parameters
    ----------
    raw : (n, L) uint8, L even
        The uncompressed bytes of n chunks of one size.

    Returns
    -------
    (n, L) uint8
    """
    words = raw.view("<u2")  # EXR values are 2 or 4 bytes, so a chunk has an even length
    half = words.shape[1]
    split = np.zeros((raw.shape[0], raw.shape[1] + 1), dtype=np.uint8)  # a zero before each row's first byte
    np.bitwise_and(words, 0xFF, out=split[:, 1 : half + 1], casting="unsafe")  # the even bytes
    np.right_shift(words, 8, out=split[:, half + 1 :], casting="unsafe")  # the odd bytes
    out = np.subtract(split[:, 1:], split[:, :-1])  # uint8: mod 256; the first byte minus the zero is itself
    out += 128
    out[:, 0] -= 128  # the first byte is stored as it is
    return out


def zip_chunk(raw: bytes | np.ndarray, level: int = DEFAULT_ZIP_LEVEL, backend: str | None = None) -> bytes:
    """One chunk as EXR's zip stores it: the compressed stream, or ``raw`` itself when that is not smaller.

    Parameters
    ----------
    raw : bytes or uint8 ndarray
        The chunk's uncompressed bytes (scanlines, channels in name order, little-endian values).
    level : int
        Deflate level.
    backend : {"libdeflate", "zlib"} or None
        None: :func:`deflate_backend`.
    """
    data = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, bytes | bytearray) else raw.ravel()
    packed = _deflate(_zip_prepared(data[None, :])[0], level, backend or deflate_backend())
    return packed if len(packed) < data.size else data.tobytes()


# ---------------------------------------------------------------------------------------------- layout
@dataclass(frozen=True)
class _Layout:
    """How one part's pixels are cut into chunks."""

    height: int
    width: int
    channels: tuple[str, ...]
    dtype: str
    codec: str
    level: int

    @property
    def lines(self) -> int:
        return CHUNK_CODECS[self.codec][1]

    @property
    def count(self) -> int:
        return -(-self.height // self.lines)

    @property
    def order(self) -> list[int]:
        """Channel indices in the order EXR stores them (names sorted as UTF-8 bytes)."""
        return sorted(range(len(self.channels)), key=lambda i: self.channels[i].encode())

    def rows(self, chunks: np.ndarray) -> np.ndarray:
        """The scanlines of ``chunks`` (all full, or the last one alone), chunk after chunk."""
        return (chunks[:, None] * self.lines + np.arange(self.lines)).ravel()


def _raw_chunks(pixels: np.ndarray, layout: _Layout, chunks: np.ndarray) -> np.ndarray:
    """(n, L) uint8: the uncompressed bytes of ``chunks`` of equal size (scanline, channel, pixel)."""
    rows = layout.rows(chunks)
    rows = rows[rows < layout.height]
    whole = rows.size == layout.height  # every scanline: slices, not a gather
    planar = np.zeros((rows.size, len(layout.channels), layout.width), dtype=pixels.dtype.newbyteorder("<"))
    for k, channel in enumerate(layout.order):  # loop over channels (EXR stores them one after another)
        planar[:, k, :] = pixels[:, :, channel] if whole else pixels[rows, :, channel]
    return planar.reshape(chunks.size, -1).view(np.uint8)


def _compressed(pixels: np.ndarray, layout: _Layout, chunks: np.ndarray, backend: str) -> list[bytes]:
    """The stored bytes of ``chunks`` (ascending), the full ones prepared together, the short last one alone."""
    if chunks.size == 0:
        return []
    last = layout.count - 1
    short = layout.height % layout.lines != 0 and chunks[-1] == last
    groups = [chunks[:-1], chunks[-1:]] if short else [chunks]
    out: list[bytes] = []
    for group in groups:  # at most two groups (the full chunks, the short last one)
        if group.size == 0:
            continue
        raw = _raw_chunks(pixels, layout, group)
        if layout.codec == "none":
            out.extend(bytes(r) for r in raw)  # loop over chunks
            continue
        prepared = _zip_prepared(raw)
        for i in range(group.size):  # loop over chunks: one deflate call each
            packed = _deflate(prepared[i], layout.level, backend)
            out.append(packed if len(packed) < raw.shape[1] else raw[i].tobytes())
    return out


@dataclass
class _Kept:
    layout: _Layout
    pixels: np.ndarray  # a copy of the last pixels written
    chunks: list[bytes]


@dataclass
class ChunkReuse:
    """The last write's pixels and compressed chunks per part name, for the next write to reuse.

    Pass one instance to every :func:`write_scanline_exr` (or
    :func:`~semantics_cli.io.exr.write_exr`) of a sequence; see the module
    docstring. ``reused`` and ``compressed`` count chunks over its lifetime.
    """

    parts: dict[str, _Kept] = field(default_factory=dict)
    reused: int = 0
    compressed: int = 0

    def chunks_of(self, name: str, pixels: np.ndarray, layout: _Layout, backend: str) -> list[bytes]:
        """The stored chunks of a part, compressing only those that differ from the last write's."""
        kept = self.parts.get(name)
        if kept is None or kept.layout != layout:
            chunks = _compressed(pixels, layout, np.arange(layout.count), backend)
            self.parts[name] = _Kept(layout, pixels.copy(), chunks)
            self.compressed += layout.count
            return list(chunks)
        bits = np.dtype(f"u{pixels.dtype.itemsize}")  # compared as bits: -0.0 is not 0.0, a NaN is itself
        changed_rows = np.not_equal(pixels.view(bits), kept.pixels.view(bits)).reshape(layout.height, -1).any(axis=1)
        starts = np.arange(0, layout.height, layout.lines)
        changed = np.flatnonzero(np.logical_or.reduceat(changed_rows, starts))
        fresh = _compressed(pixels, layout, changed, backend)
        for i, packed in zip(changed.tolist(), fresh, strict=True):  # loop over the changed chunks
            kept.chunks[i] = packed
        rows = np.flatnonzero(changed_rows)
        kept.pixels[rows] = pixels[rows]
        self.compressed += changed.size
        self.reused += layout.count - changed.size
        return list(kept.chunks)


# ---------------------------------------------------------------------------------------------- header
def _attribute(name: str, kind: str, payload: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(payload)) + payload


def _value(name: str, value) -> tuple[str, bytes] | None:
    """(EXR type, payload) of a header attribute as OpenImageIO writes it; None: not written (an empty string)."""
    if isinstance(value, str):
        return ("string", value.encode()) if value else None
    if isinstance(value, bool | np.bool_):
        raise ImageError(f"EXR attribute {name!r} is a bool")
    if isinstance(value, int | np.integer):
        return "int", struct.pack("<i", int(value))
    if isinstance(value, float | np.floating):
        return "float", np.float32(value).tobytes()
    raise ImageError(f"EXR attribute {name!r} has unsupported type {type(value).__name__}")


def _channel_list(layout: _Layout) -> bytes:
    kind = _PIXEL_TYPE[layout.dtype][0]
    entry = struct.pack("<iB3xii", kind, 0, 1, 1)  # pixel type, pLinear, reserved, x/y sampling
    return b"".join(layout.channels[i].encode() + b"\0" + entry for i in layout.order) + b"\0"


def _header(name: str, layout: _Layout, attributes: Mapping[str, object], multipart: bool) -> tuple[bytes, bool]:
    """One part's header (attributes in OpenEXR's sorted order, no terminator) and whether it needs long names."""
    box = struct.pack("<iiii", 0, 0, layout.width - 1, layout.height - 1)
    entries: dict[str, tuple[str, bytes]] = {}
    for key, value in attributes.items():  # a few dozen header attributes
        got = _value(key, value)
        if got is not None:
            entries[key] = got
    entries.update({
        "channels": ("chlist", _channel_list(layout)),
        "compression": ("compression", bytes([CHUNK_CODECS[layout.codec][0]])),
        "dataWindow": ("box2i", box),
        "displayWindow": ("box2i", box),
        "lineOrder": ("lineOrder", b"\0"),
        "name": ("string", name.encode()),
        "pixelAspectRatio": ("float", struct.pack("<f", 1.0)),
        "screenWindowCenter": ("v2f", struct.pack("<ff", 0.0, 0.0)),
        "screenWindowWidth": ("float", struct.pack("<f", 1.0)),
    })  # fmt: skip
    if multipart:
        entries["type"] = ("string", b"scanlineimage")
        entries["chunkCount"] = ("int", struct.pack("<i", layout.count))
    ordered = sorted(entries, key=str.encode)
    long_names = any(len(k.encode()) > 31 for k in ordered) or any(len(c.encode()) > 31 for c in layout.channels)
    return b"".join(_attribute(k, *entries[k]) for k in ordered), long_names


# ---------------------------------------------------------------------------------------------- file
def write_scanline_exr(
    path: Path,
    parts: Sequence,
    codecs: Sequence[str],
    reuse: ChunkReuse | None = None,
    backend: str | None = None,
) -> None:
    """Write ExrParts as a scanline EXR (multi-part when there are several), atomically.

    Parameters
    ----------
    path : Path
        Destination; its folder must exist.
    parts : sequence of :class:`semantics_cli.io.exr.ExrPart`
        Checked by the caller (unique names, one size, storage rules) and with
        plain attribute names only (:func:`plain_attribute`).
    codecs : sequence of str, one per part
        ``none``, ``zips`` or ``zip``, optionally ``:level`` (deflate level).
    reuse : ChunkReuse or None
        The previous write's chunks to reuse where pixels are unchanged.
    backend : {"libdeflate", "zlib"} or None
        None: :func:`deflate_backend`.

    Raises
    ------
    ImageError
        ``cannot write <path>: ...``; nothing is left behind.
    """
    backend = backend or deflate_backend()
    multipart = len(parts) > 1
    headers: list[bytes] = []
    chunk_lists: list[list[bytes]] = []
    layouts: list[_Layout] = []
    long_names = False
    for part, spec in zip(parts, codecs, strict=True):  # loop over parts
        codec, _, level = spec.partition(":")
        layout = _Layout(part.height, part.width, tuple(part.channels), part.dtype, codec,
                         int(level) if level else DEFAULT_ZIP_LEVEL)  # fmt: skip
        if reuse is not None:
            chunks = reuse.chunks_of(part.name, part.pixels, layout, backend)
        else:
            chunks = _compressed(part.pixels, layout, np.arange(layout.count), backend)
        header, long_part = _header(part.name, layout, part.attributes, multipart)
        headers.append(header + b"\0")
        chunk_lists.append(chunks)
        layouts.append(layout)
        long_names |= long_part
    flags = _VERSION | (_LONG_NAMES if long_names else 0) | (_MULTIPART if multipart else 0)
    head = struct.pack("<ii", _MAGIC, flags) + b"".join(headers) + (b"\0" if multipart else b"")
    prefix = 12 if multipart else 8  # [part number,] first scanline, data size
    offset = len(head) + 8 * sum(layout.count for layout in layouts)
    tables: list[bytes] = []
    bodies: list[bytes] = []
    for index, (layout, chunks) in enumerate(zip(layouts, chunk_lists, strict=True)):  # loop over parts
        sizes = np.array([len(c) for c in chunks], dtype=np.int64)
        starts = offset + np.concatenate([[0], np.cumsum(sizes + prefix)[:-1]])
        tables.append(starts.astype("<u8").tobytes())
        offset = int(starts[-1] + prefix + sizes[-1])
        lines = np.arange(layout.count, dtype=np.int64) * layout.lines
        for y, chunk in zip(lines.tolist(), chunks, strict=True):  # loop over chunks
            bodies.append(struct.pack("<iii", index, y, len(chunk)) if multipart else struct.pack("<ii", y, len(chunk)))
            bodies.append(chunk)
    with atomic_output(path, error=ImageError, create_parents=False) as tmp:
        with open(tmp, "xb") as fh:
            fh.write(head)
            fh.writelines(tables)
            fh.writelines(bodies)
