"""Image I/O: multi-part EXR, PNG previews and Cryptomatte layers (the only OpenImageIO user).

EXR files are written as one homogeneous part per storage type (``half``, ``float``,
``uint``): OpenImageIO's Python API converts a whole part through one buffer type,
so mixing UINT with HALF/FLOAT channels in one part cannot be written exactly, while
one part per type round-trips bit for bit (uint32 0..2**32-1 included). Every write
goes to a temporary file in the destination directory and is moved into place with
``os.replace``, so a reader never sees a half-written file. Files carry no
``DateTime`` unless asked for, so equal inputs give identical bytes.

Storage rules enforced here: ``uint`` parts hold uint32 arrays only and only take
lossless compressions; Cryptomatte IDs are FLOAT32 (HALF IDs resolve nothing); no
array is converted to a narrower type behind the caller's back.

Channel order: OpenEXR stores channels sorted by name and OpenImageIO re-groups
them on reading, so read parts may list channels in another order than written;
use :meth:`ExrPart.channel` / :meth:`ExrPart.select` to fetch by name.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import re
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

import numpy as np
import OpenImageIO as oiio

from semantics_cli.errors import DecodeError, ImageError
from semantics_cli.io import cryptomatte

__all__ = [
    "CryptoLayer",
    "ExrPart",
    "ExrPartHeader",
    "ImageInfo",
    "cryptomatte_attributes",
    "cryptomatte_part",
    "cryptomatte_part_channels",
    "list_cryptomatte_layers",
    "read_cryptomatte",
    "read_exr",
    "read_exr_channels",
    "read_exr_header",
    "read_image_any",
    "write_exr",
    "write_png",
]

AttributeValue = str | int | float

# storage type name -> (numpy dtype, OIIO type)
_STORAGE = {
    "half": (np.dtype(np.float16), oiio.TypeHalf),
    "float": (np.dtype(np.float32), oiio.TypeFloat),
    "uint": (np.dtype(np.uint32), oiio.TypeUInt),
}
_LOSSLESS_COMPRESSIONS = frozenset({"none", "rle", "zip", "zips", "piz"})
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
_INT32_RANGE = (-(2**31), 2**31 - 1)

_CRYPTO_NAME_ATTRIBUTE = re.compile(r"^(?:exr/)?cryptomatte/([^/]+)/name$")
_CRYPTO_SUFFIXES = {
    "R": (("R", "G", "B", "A"), 0),
    "G": (("R", "G", "B", "A"), 1),
    "B": (("R", "G", "B", "A"), 2),
    "A": (("R", "G", "B", "A"), 3),
    "red": (("red", "green", "blue", "alpha"), 0),
    "green": (("red", "green", "blue", "alpha"), 1),
    "blue": (("red", "green", "blue", "alpha"), 2),
    "alpha": (("red", "green", "blue", "alpha"), 3),
}
_CRYPTO_HASH = "MurmurHash3_32"
_CRYPTO_CONVERSION = "uint32_to_float32"
_ACCEPTED_FORMATS = {"png": "PNG", "tiff": "TIFF", "openexr": "EXR"}
_UNASSOCIATED_ALPHA = "oiio:UnassociatedAlpha"  # keep RGB as stored, never (un)premultiply


# ---------------------------------------------------------------------------------------------
# Data classes
# ---------------------------------------------------------------------------------------------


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


@dataclass(frozen=True, eq=False)
class CryptoLayer:
    """A Cryptomatte layer read from an EXR.

    Attributes
    ----------
    name : str
        Layer name, e.g. ``"crypto_object"``.
    key : str
        Header key (``cryptomatte/<key>/...``).
    ids : (h, w, ranks) float32
        ID per rank, 0.0 where none.
    coverage : (h, w, ranks) float32
        Coverage per rank.
    manifest : dict[str, str]
        Name → 8 hex digits of the ID (empty when the file has none).
    channel_suffixes : tuple of str
        ``("R", "G", "B", "A")`` or ``("red", "green", "blue", "alpha")``.
    part : str
        Name of the EXR part holding the layer.
    """

    name: str
    key: str
    ids: np.ndarray
    coverage: np.ndarray
    manifest: dict[str, str]
    channel_suffixes: tuple[str, ...]
    part: str

    @property
    def ranks(self) -> int:
        """Number of ranks stored per pixel."""
        return int(self.ids.shape[2])

    def id_of(self, names: Sequence[str]) -> np.ndarray:
        """IDs of names: from the manifest when listed there, else by hashing.

        Parameters
        ----------
        names : sequence of str, length k

        Returns
        -------
        ids : (k,) float32
        """
        names = list(names)
        ids = cryptomatte.id_float(names)
        listed = [i for i, n in enumerate(names) if n in self.manifest]
        if listed:
            ids[listed] = cryptomatte.hex_to_float([self.manifest[names[i]] for i in listed])
        return ids

    def matte(self, name: str) -> np.ndarray:
        """Matte of one object name.

        Parameters
        ----------
        name : str

        Returns
        -------
        matte : (h, w) float32
        """
        return cryptomatte.matte(self.ids, self.coverage, self.id_of([name])[0])

    def mattes(self, names: Sequence[str]) -> np.ndarray:
        """Mattes of several object names.

        Parameters
        ----------
        names : sequence of str, length k

        Returns
        -------
        mattes : (k, h, w) float32
        """
        return cryptomatte.decode_layers(self.ids, self.coverage, self.id_of(names))


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def _one_line(message: str) -> str:
    return " ".join(message.split()) or "unknown OpenImageIO error"


def _oiio_error(obj: object | None = None) -> str:
    """Pending OpenImageIO error of ``obj`` (or the global one) as one line."""
    message = ""
    try:
        if obj is not None and getattr(obj, "has_error", False):
            message = obj.geterror()
        if not message:
            message = oiio.geterror()
    except UnicodeDecodeError:  # a corrupt file can put undecodable bytes into the message
        message = "OpenImageIO reported an error with undecodable text (corrupt file?)"
    return _one_line(message)


def _foreign_input_errors(fn):
    """Readers: turn what a corrupt file makes OpenImageIO raise into one-line ImageErrors."""

    @functools.wraps(fn)
    def wrapper(path, *args, **kwargs):
        try:
            return fn(path, *args, **kwargs)
        except ImageError:
            raise
        except (UnicodeDecodeError, ValueError, RuntimeError, OverflowError, TypeError, IndexError, KeyError) as exc:
            raise ImageError(f"{path}: unreadable or corrupt image ({type(exc).__name__})") from exc

    return wrapper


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
    if codec in _LOSSY_COMPRESSIONS:
        if part.dtype == "uint":
            raise ImageError(
                f"EXR part {part.name!r} holds uint IDs/masks: lossy compression {codec!r} is refused "
                f"(use {', '.join(sorted(_LOSSLESS_COMPRESSIONS))})"
            )
        if _crypto_keys(part.attributes):
            raise ImageError(
                f"EXR part {part.name!r} holds Cryptomatte IDs: lossy compression {codec!r} is refused "
                f"(use {', '.join(sorted(_LOSSLESS_COMPRESSIONS))})"
            )
    return f"{codec}:{level}" if level else codec


def _crypto_keys(attributes: Mapping[str, object]) -> dict[str, str]:
    """``{key: layer name}`` for every ``[exr/]cryptomatte/<key>/name`` attribute."""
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


def _new_file_mode(path: Path) -> int:
    """Permissions for a new file: the replaced file's, else 0o666 minus the umask."""
    with contextlib.suppress(OSError):
        return path.stat().st_mode & 0o7777
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _atomic_write(path: Path, suffix: str, emit: Callable[[str], None]) -> None:
    """Run ``emit(temp_path)`` then move the temp file onto ``path``; clean up on any failure."""
    parent = path.parent
    if not parent.is_dir():
        raise ImageError(f"cannot write {path}: directory {parent} does not exist")
    try:
        fd, temp = tempfile.mkstemp(prefix=f".{path.stem}.tmp-{os.getpid()}-", suffix=suffix, dir=parent)
    except OSError as exc:
        raise ImageError(f"cannot write {path}: {exc.strerror or exc}") from exc
    os.close(fd)
    try:
        emit(temp)
        os.chmod(temp, _new_file_mode(path))
        os.replace(temp, path)
    except ImageError:
        _remove_quietly(temp)
        raise
    except OSError as exc:
        _remove_quietly(temp)
        raise ImageError(f"cannot write {path}: {exc.strerror or exc}") from exc
    except BaseException:
        _remove_quietly(temp)
        raise


def _remove_quietly(temp: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(temp)


def _open_input(path: str | os.PathLike[str]) -> tuple[Path, oiio.ImageInput]:
    """Open any image, keeping stored values as they are (no alpha association)."""
    path = Path(path)
    if not path.exists():
        raise ImageError(f"{path}: no such file")
    if not path.is_file():
        raise ImageError(f"{path}: not a file")
    config = oiio.ImageSpec()
    config.attribute(_UNASSOCIATED_ALPHA, 1)
    image_input = oiio.ImageInput.open(str(path), config)
    if image_input is None:
        raise ImageError(f"{path}: cannot read image ({_oiio_error()})")
    return path, image_input


def _open_exr(path: str | os.PathLike[str]) -> tuple[Path, oiio.ImageInput]:
    path, image_input = _open_input(path)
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


def _read_headers(path: Path, image_input: oiio.ImageInput) -> list[ExrPartHeader]:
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
        raise ImageError(f"{path}: corrupt EXR header ({_oiio_error(image_input)})")
    names = [h.name for h in headers]
    if len(set(names)) != len(names):
        raise ImageError(f"{path}: repeated EXR part names {names}")
    return headers


def _read_pixels(
    path: Path, image_input: oiio.ImageInput, header: ExrPartHeader, begin: int, end: int, storage: str
) -> np.ndarray:
    """Channels ``[begin, end)`` of one part in a storage type; truncation raises."""
    typedesc = "half" if storage == "half" else _STORAGE[storage][1]
    pixels = image_input.read_image(header.index, 0, begin, end, typedesc)
    if pixels is None or image_input.has_error:
        reason = _oiio_error(image_input)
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
    path: str | os.PathLike[str], parts: Sequence[ExrPart], compression: str | Mapping[str, str] = "zip"
) -> None:
    """Write a (multi-part) EXR atomically.

    Parameters
    ----------
    path : path-like
        Destination, ending in ``.exr``; replaced atomically if it exists.
    parts : sequence of ExrPart
        At least one part, unique names, all the same width and height.
    compression : str or mapping of part name to str
        ``none``, ``rle``, ``zip``, ``zips``, ``piz`` (lossless) or ``pxr24``,
        ``b44``, ``b44a``, ``dwaa``, ``dwab`` (lossy; refused for uint parts and
        Cryptomatte parts), optionally ``codec:level``. A mapping picks per part
        name, with ``"*"`` as the default (else ``zip``).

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
        if part.dtype == "half" and _crypto_keys(part.attributes):
            raise ImageError(
                f"cannot write {path}: part {part.name!r} is HALF, and HALF ID channels cannot hold Cryptomatte IDs"
            )
    specs = [_spec_for(p, _resolve_compression(compression, p)) for p in parts]

    def emit(temp: str) -> None:
        image_output = oiio.ImageOutput.create(temp)
        if image_output is None:
            raise ImageError(f"cannot write {path}: {_oiio_error()}")
        try:
            ok = image_output.open(temp, specs) if len(specs) > 1 else image_output.open(temp, specs[0])
            if not ok:
                raise ImageError(f"cannot write {path}: {_oiio_error(image_output)}")
            for index, (part, spec) in enumerate(zip(parts, specs, strict=True)):  # loop over parts
                if index > 0 and not image_output.open(temp, spec, "AppendSubimage"):
                    raise ImageError(f"cannot write {path}: part {part.name!r}: {_oiio_error(image_output)}")
                if not image_output.write_image(part.pixels):
                    raise ImageError(f"cannot write {path}: part {part.name!r}: {_oiio_error(image_output)}")
        finally:
            closed = image_output.close()
        if not closed or image_output.has_error:
            raise ImageError(f"cannot write {path}: {_oiio_error(image_output)}")

    _atomic_write(path, ".exr", emit)


@_foreign_input_errors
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
    path, image_input = _open_exr(path)
    try:
        return _read_headers(path, image_input)
    finally:
        image_input.close()


@_foreign_input_errors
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
    path, image_input = _open_exr(path)
    try:
        parts: dict[str, ExrPart] = {}
        for header in _read_headers(path, image_input):  # loop over parts
            storage = _common_storage(path, header, header.channel_types)
            pixels = _read_pixels(path, image_input, header, 0, len(header.channels), storage)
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


@_foreign_input_errors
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
    path, image_input = _open_exr(path)
    try:
        headers = _read_headers(path, image_input)
        header = _find_part(path, headers, channels, part)
        index = [header.channels.index(c) for c in channels]
        storage = _common_storage(path, header, [header.channel_types[i] for i in index])
        begin, end = min(index), max(index) + 1
        block = _read_pixels(path, image_input, header, begin, end, storage)
        return np.ascontiguousarray(block[:, :, [i - begin for i in index]])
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


# ---------------------------------------------------------------------------------------------
# PNG / TIFF
# ---------------------------------------------------------------------------------------------


def write_png(path: str | os.PathLike[str], rgb: np.ndarray) -> None:
    """Write an 8- or 16-bit PNG atomically, values exactly as given.

    Parameters
    ----------
    path : path-like
        Destination ending in ``.png``.
    rgb : (h, w, 3 | 4) or (h, w) / (h, w, 1) uint8 or uint16
        RGB(A) or grey values; alpha is stored unassociated (RGB untouched).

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
    spec.attribute(_UNASSOCIATED_ALPHA, 1)

    def emit(temp: str) -> None:
        image_output = oiio.ImageOutput.create(temp)
        if image_output is None:
            raise ImageError(f"cannot write {path}: {_oiio_error()}")
        try:
            if not image_output.open(temp, spec):
                raise ImageError(f"cannot write {path}: {_oiio_error(image_output)}")
            if not image_output.write_image(pixels):
                raise ImageError(f"cannot write {path}: {_oiio_error(image_output)}")
        finally:
            closed = image_output.close()
        if not closed or image_output.has_error:
            raise ImageError(f"cannot write {path}: {_oiio_error(image_output)}")

    _atomic_write(path, ".png", emit)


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


@_foreign_input_errors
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
    path, image_input = _open_input(path)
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
            raise ImageError(f"{path}: cannot read image ({_oiio_error(image_input)})")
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
                f"{path}: cannot read pixels, the file is truncated or corrupt ({_oiio_error(image_input)})"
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


# ---------------------------------------------------------------------------------------------
# Cryptomatte
# ---------------------------------------------------------------------------------------------


def cryptomatte_part_channels(layer_name: str, ranks: int = 6) -> list[str]:
    """Channel names of a Cryptomatte layer: ``{name}00.R``, ``.G``, ``.B``, ``.A``, ``{name}01.R``, ….

    Parameters
    ----------
    layer_name : str
        E.g. ``"CryptoObject"``.
    ranks : int
        Ranks stored; two per RGBA layer (an odd count leaves the last B/A empty).

    Returns
    -------
    channels : list of str, length 4 * ceil(ranks / 2)
    """
    if not isinstance(layer_name, str) or not layer_name:
        raise ImageError(f"Cryptomatte layer name must be a non-empty string, got {layer_name!r}")
    if int(ranks) < 1:
        raise ImageError(f"Cryptomatte needs at least 1 rank, got {ranks}")
    layers = (int(ranks) + 1) // 2
    return [f"{layer_name}{layer:02d}.{suffix}" for layer in range(layers) for suffix in "RGBA"]


def cryptomatte_attributes(layer_name: str, names: Sequence[str]) -> dict[str, str]:
    """Cryptomatte header attributes of a layer, with an embedded manifest.

    Parameters
    ----------
    layer_name : str
    names : sequence of str
        Every object name the layer may hold (e.g. USD prim paths).

    Returns
    -------
    attributes : dict[str, str]
        ``cryptomatte/<key>/name``, ``/hash`` (``MurmurHash3_32``), ``/conversion``
        (``uint32_to_float32``) and ``/manifest`` (JSON ``{name: hex}``), with
        ``<key>`` = :func:`semantics_cli.io.cryptomatte.layer_key`.
    """
    if not isinstance(layer_name, str) or not layer_name:
        raise ImageError(f"Cryptomatte layer name must be a non-empty string, got {layer_name!r}")
    prefix = f"cryptomatte/{cryptomatte.layer_key(layer_name)}/"
    manifest_json = json.dumps(
        cryptomatte.manifest(names), ensure_ascii=False, separators=(",", ":"), sort_keys=True
    )
    return {
        prefix + "name": layer_name,
        prefix + "hash": _CRYPTO_HASH,
        prefix + "conversion": _CRYPTO_CONVERSION,
        prefix + "manifest": manifest_json,
    }


def cryptomatte_part(layer_name: str, ids: np.ndarray, coverage: np.ndarray, names: Sequence[str]) -> ExrPart:
    """A FLOAT32 EXR part holding one Cryptomatte layer.

    Parameters
    ----------
    layer_name : str
        Layer and part name.
    ids : (h, w, ranks) float32
        Rank IDs, e.g. ``CryptoAccumulator.finish(ranks).reshape(h, w, ranks)``.
    coverage : (h, w, ranks) float32
        Rank coverages.
    names : sequence of str
        Object names for the manifest.

    Returns
    -------
    part : ExrPart
        ``dtype="float"``, channels from :func:`cryptomatte_part_channels`,
        attributes from :func:`cryptomatte_attributes`.
    """
    ids = np.asarray(ids)
    coverage = np.asarray(coverage)
    if ids.ndim != 3 or ids.shape != coverage.shape:
        raise ImageError(
            f"Cryptomatte ids and coverage must both be (h, w, ranks), got {ids.shape} and {coverage.shape}"
        )
    if ids.dtype != np.float32 or coverage.dtype != np.float32:
        raise ImageError(
            f"Cryptomatte ids and coverage must be float32, got {ids.dtype} and {coverage.dtype}"
        )
    height, width, ranks = ids.shape
    channels = cryptomatte_part_channels(layer_name, ranks)
    pixels = np.zeros((height, width, len(channels)), dtype=np.float32)
    pixels[:, :, 0 : 2 * ranks : 2] = ids  # R, B: IDs of ranks 2k, 2k+1
    pixels[:, :, 1 : 2 * ranks : 2] = coverage  # G, A: their coverage
    return ExrPart(layer_name, tuple(channels), pixels, "float", cryptomatte_attributes(layer_name, names))


@dataclass(frozen=True)
class _LayerHeader:
    name: str
    key: str
    part: ExrPartHeader
    attributes: dict[str, AttributeValue]  # the layer's own fields: name, hash, conversion, manifest...


def _layer_headers(headers: list[ExrPartHeader]) -> list[_LayerHeader]:
    layers: list[_LayerHeader] = []
    for header in headers:  # loop over parts
        for key, name in _crypto_keys(header.attributes).items():  # loop over layers
            fields: dict[str, AttributeValue] = {}
            for prefix in (f"cryptomatte/{key}/", f"exr/cryptomatte/{key}/"):
                fields.update(
                    {a[len(prefix) :]: v for a, v in header.attributes.items() if a.startswith(prefix)}
                )
            layers.append(_LayerHeader(name, key, header, fields))
    return layers


@_foreign_input_errors
def list_cryptomatte_layers(path: str | os.PathLike[str]) -> list[str]:
    """Names of the Cryptomatte layers an EXR declares (``cryptomatte/*/name``).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    names : list of str
        In header order.
    """
    return [layer.name for layer in _layer_headers(read_exr_header(path))]


def _load_manifest(path: Path, layer: _LayerHeader) -> dict[str, str]:
    fields = layer.attributes
    where = f"{path}: Cryptomatte layer {layer.name!r}"
    if "manifest" in fields:
        text, source = fields["manifest"], "manifest attribute"
    elif "manif_file" in fields:
        relative = fields["manif_file"]
        if not isinstance(relative, str) or not relative.endswith(".json"):
            raise ImageError(f"{where}: sidecar manifest {relative!r} must be a .json path")
        posix = PurePosixPath(relative.replace("\\", "/"))
        if (
            posix.is_absolute()
            or Path(relative).is_absolute()
            or any(p in (".", "..") for p in posix.parts)
            or relative.startswith("./")
        ):
            raise ImageError(
                f"{where}: sidecar manifest {relative!r} must be relative to the EXR, without ./ or ../"
            )
        sidecar = path.parent.joinpath(*posix.parts)
        try:
            text = sidecar.read_text(encoding="utf-8")
        except OSError as exc:
            raise ImageError(
                f"{where}: cannot read sidecar manifest {sidecar} ({exc.strerror or exc})"
            ) from exc
        source = f"sidecar manifest {sidecar}"
    else:
        return {}
    try:
        data = json.loads(text) if isinstance(text, str) else None
    except json.JSONDecodeError as exc:
        raise ImageError(f"{where}: {source} is not valid JSON ({exc.msg} at line {exc.lineno})") from exc
    if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
        raise ImageError(f"{where}: {source} must be a JSON object of name to hex string")
    try:
        ids = cryptomatte.hex_to_float(list(data.values()))
    except DecodeError as exc:
        raise ImageError(f"{where}: {source}: {exc}") from exc
    return dict(zip(data.keys(), cryptomatte.float_to_hex(ids).tolist(), strict=True))


def _rank_channels(path: Path, layer: _LayerHeader) -> tuple[tuple[str, ...], list[int], list[int]]:
    """Suffix style and the part's channel indices of every rank's ID and coverage."""
    pattern = re.compile(rf"^{re.escape(layer.name)}(\d\d)\.([A-Za-z]+)$")
    slots: dict[tuple[int, int], int] = {}
    styles: set[tuple[str, ...]] = set()
    for index, channel in enumerate(layer.part.channels):  # loop over channel names
        match = pattern.match(channel)
        if match and match.group(2) in _CRYPTO_SUFFIXES:
            style, slot = _CRYPTO_SUFFIXES[match.group(2)]
            styles.add(style)
            slots[(int(match.group(1)), slot)] = index
    where = f"{path}: Cryptomatte layer {layer.name!r}"
    if not slots:
        raise ImageError(f"{where} has no {layer.name}00.R/G/B/A channels in part {layer.part.name!r}")
    if len(styles) > 1:
        raise ImageError(f"{where} mixes .R/.G/.B/.A with .red/.green/.blue/.alpha channels")
    levels = sorted({level for level, _ in slots})
    if levels != list(range(len(levels))):
        raise ImageError(f"{where}: rank layers {levels} are not numbered 00, 01, ... without gaps")
    missing = [(lv, s) for lv in levels for s in range(4) if (lv, s) not in slots]
    if missing:
        style = next(iter(styles))
        lv, s = missing[0]
        raise ImageError(f"{where}: channel {layer.name}{lv:02d}.{style[s]} is missing")
    id_channels = [slots[(lv, s)] for lv in levels for s in (0, 2)]
    coverage_channels = [slots[(lv, s)] for lv in levels for s in (1, 3)]
    return next(iter(styles)), id_channels, coverage_channels


@_foreign_input_errors
def read_cryptomatte(path: str | os.PathLike[str], layer: str | None = None) -> CryptoLayer:
    """Read one Cryptomatte layer (any producer) from an EXR.

    Layers are found by scanning ``[exr/]cryptomatte/*/name`` attributes; rank
    channels ``{name}NN.R/.G/.B/.A`` or ``.red/.green/.blue/.alpha`` give ranks
    ``2·NN`` (ID in R, coverage in G) and ``2·NN + 1`` (B, A).

    Parameters
    ----------
    path : path-like
    layer : str or None
        Layer name; None is allowed when the file holds exactly one layer.

    Returns
    -------
    layer : CryptoLayer

    Raises
    ------
    ImageError
        No such layer / several layers and ``layer=None`` (the message lists
        them), HALF ID channels, unknown hash or conversion, a bad manifest or
        sidecar path, missing channels, truncated file.
    """
    path, image_input = _open_exr(path)
    try:
        layers = _layer_headers(_read_headers(path, image_input))
        names = [found.name for found in layers]
        if not layers:
            raise ImageError(f"{path}: no Cryptomatte layer (no cryptomatte/*/name attribute)")
        if layer is None:
            if len(layers) > 1:
                raise ImageError(f"{path}: several Cryptomatte layers, choose one of: {', '.join(names)}")
            chosen = layers[0]
        else:
            matching = [found for found in layers if found.name == layer]
            if not matching:
                raise ImageError(f"{path}: no Cryptomatte layer {layer!r} (layers: {', '.join(names)})")
            if len(matching) > 1:
                raise ImageError(f"{path}: Cryptomatte layer {layer!r} is declared {len(matching)} times")
            chosen = matching[0]
        where = f"{path}: Cryptomatte layer {chosen.name!r}"
        hash_name = chosen.attributes.get("hash", _CRYPTO_HASH)
        conversion = chosen.attributes.get("conversion", _CRYPTO_CONVERSION)
        if hash_name != _CRYPTO_HASH:
            raise ImageError(f"{where} uses hash {hash_name!r}, only {_CRYPTO_HASH} is supported")
        if conversion != _CRYPTO_CONVERSION:
            raise ImageError(
                f"{where} uses conversion {conversion!r}, only {_CRYPTO_CONVERSION} is supported"
            )
        style, id_channels, coverage_channels = _rank_channels(path, chosen)
        types = chosen.part.channel_types
        half_ids = [chosen.part.channels[i] for i in id_channels if types[i] == "half"]
        if half_ids:
            raise ImageError(
                f"{where}: {half_ids[0]} is HALF, and HALF ID channels cannot hold Cryptomatte IDs (need FLOAT32)"
            )
        uint_channels = [
            chosen.part.channels[i] for i in id_channels + coverage_channels if types[i] == "uint"
        ]
        if uint_channels:
            raise ImageError(f"{where}: {uint_channels[0]} is UINT, Cryptomatte channels are FLOAT32")
        manifest = _load_manifest(path, chosen)
        wanted = id_channels + coverage_channels
        begin, end = min(wanted), max(wanted) + 1
        # The range may cover other channels (even uint ones); they are read as float and dropped.
        block = _read_pixels(path, image_input, chosen.part, begin, end, "float")
        ids = np.ascontiguousarray(block[:, :, [i - begin for i in id_channels]])
        coverage = np.ascontiguousarray(block[:, :, [i - begin for i in coverage_channels]])
        return CryptoLayer(chosen.name, chosen.key, ids, coverage, manifest, style, chosen.part.name)
    finally:
        image_input.close()
