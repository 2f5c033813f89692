"""Image input of ``scenesem decode``: the object evidence of one render.

Owns reading the mask, ``id.object`` and ``Z`` AOVs from scenesem's EXR, the float
preview, foreign PNG / TIFF / EXR shader colours and Cryptomatte layers into a
:class:`MaskImage`, and refusing (in one line) files that cannot hold the codes.

Where object pixels come from
-----------------------------
* scenesem's EXR (:mod:`semantics_cli.model.aovs`): the exact UINT ``mask`` part
  (``mask.R/G/B``, 32-bit words joined for n > 32) and, when present, the
  ``id.object`` channel that names each pixel's object (the ``scenesem/idManifest``
  header maps its values to prim paths), and the ``aux`` part's ``Z``.
* The float preview (``aux`` ``mask_preview.R/G/B``, the paper's shader colour
  ``code / (2^n - 1)``): FLOAT holds n <= 24, HALF n <= 11.
* Any PNG / TIFF / single-part EXR holding the shader colour: integer samples
  of b bits hold n <= b (``code = rint(v * (2^n - 1) / (2^b - 1))``), FLOAT
  n <= 24, HALF n <= 11. Narrower formats are refused, naming the limit.
* ``cryptomatte=LAYER``: a Cryptomatte layer whose names are prim paths (as
  Houdini Karma writes); a pixel belongs to the ID whose coverage (summed over
  the ranks holding it) is the largest, when that ID is not 0 and its coverage
  is positive. Without a stage, only image-space fields are written.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semantics_cli.errors import DecodeError, ImageError
from semantics_cli.io import cryptomatte_layers, exr, images
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode.codes import FLOAT_LIMITS, codes_from_samples
from semantics_cli.pipeline.semantics.model import SourceInfo

_FORMAT_NAMES = {"png": "PNG", "tiff": "TIFF", "openexr": "EXR"}


@dataclass
class MaskImage:
    """Object evidence read from one render.

    Attributes
    ----------
    width, height : int
    codes : (h, w, 3) uint32 or uint64, or None
        r, g, b per pixel (None for Cryptomatte); uint32 (possibly a view into
        the channels read) when every code fits one 32-bit word, else uint64.
    invalid : (h, w) bool or None
        Pixels whose stored value is no code (NaN, negative, above 1).
    ids : (h, w) uint32 or int64, or None
        The ``id.object`` AOV (object index + 1, 0 = background).
    id_paths : dict of int to str or None
        ``id.object - 1`` -> prim path (the ``scenesem/idManifest`` header).
    depth : (h, w) float32 or None
        The ``Z`` AOV.
    crypto : cryptomatte_layers.CryptoLayer or None
    attributes : dict
        The ``scenesem/*`` header attributes (empty for foreign files).
    source : semantics.model.SourceInfo
    words : (h, w, c) uint32 or None
        Every UINT channel read from the mask part, as stored (``codes`` and
        ``ids`` are views into it): runs of identical pixels are found over it.
    """

    width: int
    height: int
    codes: np.ndarray | None
    invalid: np.ndarray | None
    ids: np.ndarray | None
    id_paths: dict | None
    depth: np.ndarray | None
    crypto: cryptomatte_layers.CryptoLayer | None
    attributes: dict
    source: SourceInfo
    words: np.ndarray | None = None


def _exr_header_attributes(headers: list[exr.ExrPartHeader]) -> dict:
    """The ``scenesem/*`` attributes of a file (from its mask part, else the first part having them)."""
    ordered = sorted(headers, key=lambda h: h.name != aovs.PART_MASK)
    for header in ordered:  # loop over parts
        if aovs.H_ENCODING in header.attributes:
            return {k: v for k, v in header.attributes.items() if k.startswith("scenesem/")}
    return {}


def _find_channel_part(headers, channels, prefer: str | None = None):
    ordered = sorted(headers, key=lambda h: h.name != prefer)
    for header in ordered:  # loop over parts
        if all(c in header.channels for c in channels):
            return header
    return None


def _read_depth(path: Path, headers) -> np.ndarray | None:
    part = _find_channel_part(headers, [aovs.DEPTH_CHANNEL], aovs.PART_AUX)
    if part is None or part.channel_types[part.channels.index(aovs.DEPTH_CHANNEL)] == "uint":
        return None
    return exr.read_exr_channels(path, [aovs.DEPTH_CHANNEL], part=part.name)[:, :, 0].astype(np.float32)


def read_mask(path: str | Path, bits: int, cryptomatte_layer: str | bool | None = None) -> MaskImage:
    """Read the object evidence of one render (see the module docstring).

    Parameters
    ----------
    path : path-like
        EXR, PNG or TIFF.
    bits : int
        The encoding's n (decides which storages are exact).
    cryptomatte_layer : str, True or None
        Read this Cryptomatte layer (True: the only one) instead of the mask.

    Returns
    -------
    MaskImage

    Raises
    ------
    ImageError, DecodeError
        One line: missing, truncated or foreign file, no mask, too narrow a format.
    """
    path = Path(path)
    if not path.exists():
        raise ImageError(f"{path}: no such file")
    is_exr = path.suffix.lower() == ".exr"
    if cryptomatte_layer:
        headers = exr.read_exr_header(path)
        layer = cryptomatte_layers.read_cryptomatte(path, None if cryptomatte_layer is True else str(cryptomatte_layer))
        h, w = layer.ids.shape[:2]
        depth = _read_depth(path, headers)
        source = SourceInfo("cryptomatte", f"Cryptomatte layer {layer.name!r} ({layer.ranks} ranks)",
                            depth_aov=depth is not None, cryptomatte_layer=layer.name)
        return MaskImage(w, h, None, None, None, None, depth, layer, _exr_header_attributes(headers), source)
    if not is_exr:
        values, info = images.read_image_any(path)
        fmt = _FORMAT_NAMES.get(info.format_name, info.format_name.upper())
        return _image_mask(path, values, info, fmt, bits)
    headers = exr.read_exr_header(path)
    attributes = _exr_header_attributes(headers)
    names = list(aovs.mask_channels(bits))
    mask_part = next((hd for hd in headers if hd.name == aovs.PART_MASK), None)
    depth = _read_depth(path, headers)
    if mask_part is not None and all(c in mask_part.channels for c in names):
        types = {mask_part.channel_types[mask_part.channels.index(c)] for c in names}
        if types != {"uint"}:
            raise DecodeError(f"{path}: the mask channels are {'/'.join(sorted(types))}, expected UINT")
        wanted = names + ([aovs.ID_CHANNEL] if aovs.ID_CHANNEL in mask_part.channels else [])
        # read in the file's channel order (EXR sorts channels by name: id.object first): codes and ids are views
        stored = sorted(wanted, key=mask_part.channels.index)
        raw = exr.read_exr_channels(path, stored, part=mask_part.name)
        return _uint_mask(path, mask_part.name, stored, raw, bits, mask_part.attributes, attributes, depth)
    preview = _find_channel_part(headers, list(aovs.PREVIEW_CHANNELS), aovs.PART_AUX)
    if preview is not None:
        kinds = {preview.channel_types[preview.channels.index(c)] for c in aovs.PREVIEW_CHANNELS}
        values = exr.read_exr_channels(path, list(aovs.PREVIEW_CHANNELS), part=preview.name)
        if "half" in kinds:
            values = values.astype(np.float16)  # exact: the narrowest channel decides
        kind = "HALF" if "half" in kinds else "FLOAT"
        codes, invalid = codes_from_samples(values, bits, f"{path}: {kind} mask_preview channels")
        source = SourceInfo("mask_preview", f"EXR part {preview.name!r} {kind} mask_preview.R/G/B",
                            depth_aov=depth is not None)
        return MaskImage(preview.width, preview.height, codes, invalid, None, None, depth, None, attributes, source)
    if attributes:
        raise DecodeError(
            f"{path}: the render has no mask AOV (no {aovs.PART_MASK!r} part with {', '.join(names)}, "
            f"no mask_preview channels): render it with the mask AOV"
        )
    rgb = _find_channel_part(headers, ["R", "G", "B"])
    if rgb is None:
        raise DecodeError(f"{path}: no mask AOV, no mask_preview and no R, G, B channels to decode")
    kinds = {rgb.channel_types[rgb.channels.index(c)] for c in ("R", "G", "B")}
    if "uint" in kinds:
        raise DecodeError(f"{path}: UINT R, G, B channels are not a shader colour; write the mask as aovs.py describes")
    values = exr.read_exr_channels(path, ["R", "G", "B"], part=rgb.name)
    if "half" in kinds:
        values = values.astype(np.float16)
    kind = "HALF" if "half" in kinds else "FLOAT"
    codes, invalid = codes_from_samples(values, bits, f"{path}: {kind} EXR")
    source = SourceInfo("image", f"{kind} EXR part {rgb.name!r} R, G, B", depth_aov=depth is not None)
    return MaskImage(rgb.width, rgb.height, codes, invalid, None, None, depth, None, {}, source)


def _uint_mask(path: Path, part: str, channels: list[str], raw: np.ndarray, bits: int, part_attributes: dict,
               attributes: dict, depth: np.ndarray | None) -> MaskImage:
    """The MaskImage of a UINT mask part's channels ``raw`` (h, w, c) in the order ``channels``."""
    names = list(aovs.mask_channels(bits))
    column = {c: i for i, c in enumerate(channels)}
    cols = [column[c] for c in names]
    if aovs.mask_words(bits) == 1 and abs(cols[2] - cols[0]) == 2 and cols[1] == (cols[0] + cols[2]) // 2:
        # one word per channel, stored side by side: a view, no copy
        step = 1 if cols[2] > cols[0] else -1
        codes = raw[:, :, cols[0]: (cols[2] + step if cols[2] + step >= 0 else None): step]
    else:
        codes = aovs.join_words(raw[:, :, cols], bits)
    has_id = aovs.ID_CHANNEL in column
    ids = raw[:, :, column[aovs.ID_CHANNEL]] if has_id else None
    id_paths = _id_manifest(path, part_attributes) if has_id else None
    source = SourceInfo("mask", f"EXR part {part!r} UINT {', '.join(names)}", id_aov=has_id,
                        depth_aov=depth is not None)
    return MaskImage(raw.shape[1], raw.shape[0], codes, None, ids, id_paths, depth, None, attributes, source,
                     words=raw)


def mask_of_parts(path: str | Path, parts: list[exr.ExrPart], bits: int) -> MaskImage | None:
    """:func:`read_mask` of the parts just written to ``path``, without reading the file back.

    The same MaskImage (codes, ids, manifest, depth, header values as a reader
    gets them) as reading the file; None when the parts hold no UINT mask of
    ``bits`` bits (the caller reads the file).
    """
    path = Path(path)
    by_name = {p.name: p for p in parts}
    mask = by_name.get(aovs.PART_MASK)
    names = aovs.mask_channels(bits)
    if mask is None or mask.dtype != "uint" or not all(c in mask.channels for c in names):
        return None
    head = exr.attributes_as_read(mask.attributes)
    if aovs.H_ENCODING not in head:
        return None
    attributes = {k: v for k, v in head.items() if k.startswith("scenesem/")}
    depth = None
    aux = by_name.get(aovs.PART_AUX)
    if aux is not None and aovs.DEPTH_CHANNEL in aux.channels and aux.dtype != "uint":
        depth = aux.pixels[:, :, aux.channels.index(aovs.DEPTH_CHANNEL)].astype(np.float32)
    wanted = [c for c in mask.channels if c in names or c == aovs.ID_CHANNEL]
    raw = mask.pixels if list(mask.channels) == wanted else \
        np.ascontiguousarray(mask.pixels[:, :, [mask.channels.index(c) for c in wanted]])
    return _uint_mask(path, mask.name, wanted, raw, bits, head, attributes, depth)


def _image_mask(path: Path, values: np.ndarray, info: images.ImageInfo, fmt: str, bits: int) -> MaskImage:
    if values.shape[2] < 3:
        raise DecodeError(f"{path}: a {fmt} mask needs R, G, B channels, the file has {values.shape[2]}")
    dt = values.dtype
    if dt.kind == "u":
        sample_bits = min(dt.itemsize * 8, int(info.bits_per_sample) or dt.itemsize * 8)
        where = f"{path}: {sample_bits}-bit {fmt}"
        if bits > sample_bits:
            raise DecodeError(f"{where} holds masks of at most {sample_bits} bits; this encoding uses {bits}")
    elif dt.kind == "f":
        where = f"{path}: {FLOAT_LIMITS.get(dt.name, (dt.name.upper(),))[0]} {fmt}"
    else:
        where = f"{path}: {dt.name} {fmt}"
    codes, invalid = codes_from_samples(values[:, :, :3], bits, where)
    source = SourceInfo("image", where.split(": ", 1)[1] + " R, G, B")
    return MaskImage(int(info.width), int(info.height), codes, invalid, None, None, None, None, {}, source)


def _id_manifest(path: Path, attributes: dict) -> dict[int, str]:
    try:
        return aovs.id_manifest_of(attributes)
    except ValueError as exc:
        raise DecodeError(f"{path}: {exc}") from exc

