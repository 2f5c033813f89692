"""Reading EXR files: headers, whole files, chosen channels and chosen parts, each in its native type.

:func:`read_exr_header` (every part's header, no pixels), :func:`read_exr` (every
part), :func:`read_exr_channels` (named channels of one part) and
:func:`read_exr_parts` (chosen channels of chosen parts in one open), over the
open-file helpers :func:`open_exr`, :func:`part_headers` and :func:`part_pixels`
that :mod:`semantics_cli.io.cryptomatte_layers` shares. Parts come back as
:class:`~semantics_cli.io.exr_part.ExrPart`: ``uint`` as uint32, ``float`` as
float32, ``half`` as float16, a foreign part mixing HALF and FLOAT as float32
(exact); a part mixing uint with float channels is read a channel set at a
time. Every reader opens the file through OpenImageIO, refuses anything but an
EXR, and turns a truncated or corrupt file into one :class:`ImageError` line.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from semantics_cli.errors import ImageError
from semantics_cli.io.exr_part import (
    STORAGE,
    AttributeValue,
    ExrPart,
    ExrPartHeader,
    is_reserved,
    writable_attributes,
)
from semantics_cli.io.imagefile import foreign_input_errors, oiio_error, open_input

__all__ = [
    "open_exr",
    "part_headers",
    "part_pixels",
    "read_exr",
    "read_exr_channels",
    "read_exr_header",
    "read_exr_parts",
]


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
    if name not in STORAGE:
        raise ImageError(f"{path}: unsupported EXR channel type {name}")
    return name


def _scalar_attributes(spec: oiio.ImageSpec) -> dict[str, AttributeValue]:
    attributes: dict[str, AttributeValue] = {}
    for attribute in spec.extra_attribs:  # header attributes, not pixels
        if is_reserved(attribute.name):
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
    typedesc = "half" if storage == "half" else STORAGE[storage][1]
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
    wanted = STORAGE[storage][0]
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
                header.name, header.channels, pixels, storage, writable_attributes(header.attributes)
            )
        return parts
    finally:
        image_input.close()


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
            parts[name] = ExrPart(name, tuple(channels), block, storage, writable_attributes(header.attributes))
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
