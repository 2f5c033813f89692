"""The EXR part model: :class:`ExrPart`, :class:`ExrPartHeader`, the storage types and the header-attribute rules.

An EXR file as scenesem writes it is one homogeneous part per storage type
(``half``, ``float``, ``uint``): OpenImageIO's Python API converts a whole part
through one buffer type, so mixing UINT with HALF/FLOAT channels in one part
cannot be written exactly, while one part per type round-trips bit for bit
(uint32 0..2**32-1 included). :class:`ExrPart` checks that when it is made: the
pixels' dtype is the storage type's (nothing is converted to a narrower type
behind the caller's back), and header attributes fit EXR's string, int32 and
float32 attribute types (:func:`writable_attributes` and
:func:`attributes_as_read` say what a reader of the written file gets back).
Attributes OpenEXR and OpenImageIO own (``compression``, ``oiio:*``, ...) are
reserved. :func:`cryptomatte_keys` finds the Cryptomatte layers a part's header
declares (their IDs are FLOAT32: the writer refuses HALF and lossy codecs for them).

Channel order: OpenEXR stores channels sorted by name and OpenImageIO re-groups
them on reading, so read parts may list channels in another order than written;
use :meth:`ExrPart.channel` / :meth:`ExrPart.select` to fetch by name.

Writing is :mod:`semantics_cli.io.exr`, reading :mod:`semantics_cli.io.exr_read`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import OpenImageIO as oiio

from semantics_cli.errors import ImageError

__all__ = [
    "AttributeValue",
    "ExrPart",
    "ExrPartHeader",
    "STORAGE",
    "attributes_as_read",
    "cryptomatte_keys",
    "is_reserved",
    "writable_attributes",
]

AttributeValue = str | int | float

#: storage type name -> (numpy dtype, OIIO type)
STORAGE = {
    "half": (np.dtype(np.float16), oiio.TypeHalf),
    "float": (np.dtype(np.float32), oiio.TypeFloat),
    "uint": (np.dtype(np.uint32), oiio.TypeUInt),
}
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
        if self.dtype not in STORAGE:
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
        wanted = STORAGE[self.dtype][0]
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


def is_reserved(name: str) -> bool:
    return name in _RESERVED_ATTRIBUTES or name.startswith(_RESERVED_PREFIXES)


def _checked_attributes(attributes: Mapping[str, object], where: str) -> dict[str, AttributeValue]:
    """Validate header attributes against EXR's string/int32/float32 attribute types."""
    if not isinstance(attributes, Mapping):
        raise ImageError(f"{where}: attributes must be a mapping, got {type(attributes).__name__}")
    checked: dict[str, AttributeValue] = {}
    for name, value in attributes.items():  # header attributes, a few dozen at most
        if not isinstance(name, str) or not name:
            raise ImageError(f"{where}: attribute names must be non-empty strings, got {name!r}")
        if is_reserved(name):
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


def writable_attributes(attributes: Mapping[str, AttributeValue]) -> dict[str, AttributeValue]:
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

    What :func:`write_exr` stores for ``attributes`` (see :func:`writable_attributes`), as
    Python values, so a consumer of the parts just written sees what it would
    see reading the file.
    """
    out: dict[str, AttributeValue] = {}
    for name, value in writable_attributes(attributes).items():
        if isinstance(value, np.floating):
            out[name] = float(np.float32(value))
        elif isinstance(value, np.integer):
            out[name] = int(value)
        else:
            out[name] = value
    return out
