"""``scenesem decode``: read renders back, verify their masks, write per-frame semantics.

Per frame: read the object pixels of the render, check them against the
encoding, compute the frame's semantics (:mod:`semantics_cli.pipeline.semantics`) and
write them as JSON (atomically); at the end write a JSON Lines index of the whole
sequence. A frame that cannot be decoded (missing, truncated or foreign file, a
render made for another encoding or resolution, a mask format too narrow for the
encoding's bits) is recorded with one line and the run goes on.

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

Verification (counts plus capped lists of prims and blocks)
-----------------------------------------------------------
* foreign codes: non-zero pixel codes that are no object's code at the frame;
* code mismatches: with the id AOV, pixels whose code is another object's
  (or background pixels carrying a code);
* foreign objects: id AOV values or Cryptomatte IDs the encoding does not know;
* misses: pixels in a block their object's code does not claim;
* ghosts: claimed blocks where the object shows no pixel, split into
  ``occluded`` (in the exact ``:blocks`` set: hidden, or between pixel centres)
  and ``ambiguity`` (only the OR of bits claims them);
* exact set: blocks in ``:blocks`` the code does not claim (never, for an honest
  encoding), and visible blocks outside ``:blocks`` (a remark);
* shared codes: objects with one code, told apart by the id AOV when present.

A frame fails on foreign codes, code mismatches, foreign objects, misses or an
exact-set disagreement, and with ``strict`` on any ghost.
"""

from __future__ import annotations

import json
import math
import os
import re
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semantics_cli.errors import DecodeError, ImageError
from semantics_cli.frameblock.codec import LAYOUTS, BlockGrid, check_bits
from semantics_cli.io import cryptomatte, cryptomatte_layers, exr, images
from semantics_cli.model import aovs
from semantics_cli.model.frames import expand_pattern, has_frame_placeholder, parse_frames
from semantics_cli.pipeline import semantics as sem

#: ``progress(n, total=None, info=None)``: n more frames done; ``total`` once, first.
Progress = Callable[..., None]

#: Largest (objects x blocks) table built densely by the pair reductions.
DENSE_PAIRS = 1 << 25

_PLACEHOLDER = re.compile(r"#+(?:\.#+)?|%0?\d*d")

# float storage -> largest n whose codes survive code / (2^n - 1) and rint(v * (2^n - 1))
_FLOAT_LIMITS = {"float16": ("HALF", 11), "float32": ("FLOAT", 24), "float64": ("DOUBLE", 53)}
_FORMAT_NAMES = {"png": "PNG", "tiff": "TIFF", "openexr": "EXR"}


# ---------------------------------------------------------------------- config
@dataclass(frozen=True)
class DecodeConfig:
    """Options of one decode run (see ``scenesem decode --help``).

    Attributes
    ----------
    encoded : Path or None
        The encoded stage (a layer written by ``scenesem encode``). None decodes
        Cryptomatte renders without a stage (image-space fields only).
    renders : str
        Render file pattern (``####`` etc., see :func:`semantics_cli.model.frames.expand_pattern`).
    output : str
        Semantics JSON pattern.
    name : str or None
        Encoding name (default: the only one).
    frames : str or None
        Frame spec (default: every encoded frame).
    cutoff : float
        Neighbour distance cutoff, scene units.
    strict : bool
        Ghost blocks fail a frame.
    cryptomatte : str, True or None
        Decode this Cryptomatte layer (True: the file's only layer) instead of the mask AOV.
    bits, layout, resolution
        Grid of a stage-less decode (resolution defaults to the image's); with a
        stage they must agree with the encoding when given.
    index : Path or None
        The sequence index (default: ``<output stem>.index.jsonl`` beside the outputs).
    """

    encoded: Path | None
    renders: str
    output: str
    name: str | None = None
    frames: str | None = None
    cutoff: float = 100.0
    strict: bool = False
    cryptomatte: str | bool | None = None
    bits: int | None = None
    layout: str | None = None
    resolution: tuple[int, int] | None = None
    index: Path | None = None


@dataclass
class FrameOutcome:
    """What happened to one frame.

    Attributes
    ----------
    time : float
        Time code.
    render : str
        The image read.
    output : str or None
        The JSON written (None when the frame could not be decoded).
    status : str
        ``"verified"``, ``"failed"`` or ``"unverified"`` (stage-less).
    error : str or None
        One line when the frame could not be decoded at all.
    failures : list of str
        One line per failed verification check.
    summary : dict
        Verification counts (:meth:`semantics_cli.pipeline.semantics.Verification.summary`).
    seconds : dict of str to float
        ``read`` (image and header), ``scene`` (stage frame and camera), ``verify``
        (attribution and checks), ``semantics`` (per-object statistics and the
        document), ``write`` (JSON text and the atomic write).
    """

    time: float
    render: str
    output: str | None
    status: str
    error: str | None = None
    failures: list[str] = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    @property
    def line(self) -> str:
        """One line for the user: the error, the failures, or the status."""
        label = f"frame {_label(self.time)}"
        if self.error:
            return f"{label}: {self.error}"
        if self.failures:
            return f"{label}: " + "; ".join(self.failures)
        return f"{label}: {self.status}"

    def index_record(self) -> dict:
        return {
            "frame": sem._frame_number(self.time),
            "time_code": float(self.time),
            "render": self.render,
            "output": self.output,
            "status": self.status,
            "error": self.error,
            "failures": list(self.failures),
            "summary": dict(self.summary),
        }


@dataclass
class DecodeReport:
    """What a decode run did.

    Attributes
    ----------
    encoding : str or None
    grid : dict or None
        :meth:`semantics_cli.frameblock.codec.BlockGrid.describe` of the encoding (None stage-less).
    frames : list of FrameOutcome
    index : Path or None
    strict : bool
    warnings : list of str
    total_seconds : float
    """

    encoding: str | None
    grid: dict | None
    frames: list[FrameOutcome] = field(default_factory=list)
    index: Path | None = None
    strict: bool = False
    warnings: list[str] = field(default_factory=list)
    total_seconds: float = 0.0

    @property
    def failed(self) -> list[FrameOutcome]:
        return [f for f in self.frames if f.status == "failed"]

    @property
    def exit_code(self) -> int:
        """0 when every frame decoded and verified (or was stage-less); 1 otherwise.

        With ``strict``, ghost blocks already mark their frame failed.
        """
        return 1 if self.failed else 0

    def summary_lines(self) -> list[str]:
        """What the CLI prints: warnings, one line per failed frame, then a total.

        Returns
        -------
        lines : list of str
        """
        lines = [f"warning: {w}" for w in self.warnings]
        lines.extend(f.line for f in self.failed)
        n = len(self.frames)
        verified = sum(f.status == "verified" for f in self.frames)
        unverified = sum(f.status == "unverified" for f in self.frames)
        ghosts = sum(f.summary.get("ghost_occluded", 0) + f.summary.get("ghost_ambiguity", 0) for f in self.frames)
        parts = [f"{verified} verified"]
        if unverified:
            parts.append(f"{unverified} decoded without verification (no stage)")
        parts.append(f"{len(self.failed)} failed")
        what = f"decoded {n} frame{'s' if n != 1 else ''}" + (f" of encoding {self.encoding!r}" if self.encoding else "")
        lines.append(f"{what}: {', '.join(parts)}; {ghosts} ghost blocks"
                     f"{' (failing under --strict)' if self.strict and ghosts else ''}; index {self.index}")
        return lines


# ----------------------------------------------------------------- mask input
@dataclass
class MaskImage:
    """Object evidence read from one render.

    Attributes
    ----------
    width, height : int
    codes : (h, w, 3) uint64 or None
        r, g, b per pixel (None for Cryptomatte).
    invalid : (h, w) bool or None
        Pixels whose stored value is no code (NaN, negative, above 1).
    ids : (h, w) int64 or None
        The ``id.object`` AOV (object index + 1, 0 = background).
    id_paths : dict of int to str or None
        ``id.object - 1`` -> prim path (the ``scenesem/idManifest`` header).
    depth : (h, w) float32 or None
        The ``Z`` AOV.
    crypto : cryptomatte_layers.CryptoLayer or None
    attributes : dict
        The ``scenesem/*`` header attributes (empty for foreign files).
    source : semantics.SourceInfo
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
    source: sem.SourceInfo


def codes_from_samples(values: np.ndarray, bits: int, where: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Shader-colour samples ``code / (2^n - 1)`` -> exact codes, refusing narrow storage.

    Parameters
    ----------
    values : (h, w, 3) uint8, uint16, uint32, float16, float32 or float64
        Integer samples are normalised by their type's maximum.
    bits : int
        The encoding's n.
    where : str
        Storage name for messages, e.g. ``"8-bit PNG"`` (the limit is appended).

    Returns
    -------
    codes : (h, w, 3) uint64
    invalid : (h, w) bool or None
        Float pixels that hold no code (non-finite, below 0 or above 1).

    Raises
    ------
    DecodeError
        The storage cannot hold n-bit codes exactly, or is a signed integer type.
    """
    dt = values.dtype
    full = (1 << bits) - 1
    if dt.kind == "u":
        sample_bits = dt.itemsize * 8
        if bits > sample_bits:
            raise DecodeError(f"{where} holds masks of at most {sample_bits} bits; this encoding uses {bits}")
        v = values.astype(np.uint64)
        if bits == sample_bits:
            return v, None
        top = np.uint64((1 << sample_bits) - 1)
        return (v * np.uint64(full) + top // np.uint64(2)) // top, None
    if dt.kind == "f" and dt.name in _FLOAT_LIMITS:
        _, limit = _FLOAT_LIMITS[dt.name]
        if bits > limit:
            raise DecodeError(f"{where} holds masks of at most {limit} bits; this encoding uses {bits}")
        scaled = values.astype(np.float64) * float(full)
        ok = np.isfinite(scaled) & (scaled > -0.5) & (scaled < full + 0.5)
        codes = np.rint(np.where(ok, scaled, 0.0)).astype(np.uint64)
        invalid = ~np.all(ok, axis=-1)
        return codes, (invalid if invalid.any() else None)
    raise DecodeError(f"{where}: {dt.name} samples cannot hold mask codes (use unsigned integer or float storage)")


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
        source = sem.SourceInfo("cryptomatte", f"Cryptomatte layer {layer.name!r} ({layer.ranks} ranks)",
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
        has_id = aovs.ID_CHANNEL in mask_part.channels
        wanted = names + ([aovs.ID_CHANNEL] if has_id else [])
        raw = exr.read_exr_channels(path, wanted, part=mask_part.name)
        codes = aovs.join_words(raw[:, :, : len(names)], bits)
        ids = raw[:, :, len(names)].astype(np.int64) if has_id else None
        id_paths = _id_manifest(path, mask_part.attributes) if has_id else None
        source = sem.SourceInfo("mask", f"EXR part {mask_part.name!r} UINT {', '.join(names)}", id_aov=has_id,
                                depth_aov=depth is not None)
        return MaskImage(mask_part.width, mask_part.height, codes, None, ids, id_paths, depth, None, attributes, source)
    preview = _find_channel_part(headers, list(aovs.PREVIEW_CHANNELS), aovs.PART_AUX)
    if preview is not None:
        kinds = {preview.channel_types[preview.channels.index(c)] for c in aovs.PREVIEW_CHANNELS}
        values = exr.read_exr_channels(path, list(aovs.PREVIEW_CHANNELS), part=preview.name)
        if "half" in kinds:
            values = values.astype(np.float16)  # exact: the narrowest channel decides
        kind = "HALF" if "half" in kinds else "FLOAT"
        codes, invalid = codes_from_samples(values, bits, f"{path}: {kind} mask_preview channels")
        source = sem.SourceInfo("mask_preview", f"EXR part {preview.name!r} {kind} mask_preview.R/G/B",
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
    source = sem.SourceInfo("image", f"{kind} EXR part {rgb.name!r} R, G, B", depth_aov=depth is not None)
    return MaskImage(rgb.width, rgb.height, codes, invalid, None, None, depth, None, {}, source)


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
        where = f"{path}: {_FLOAT_LIMITS.get(dt.name, (dt.name.upper(),))[0]} {fmt}"
    else:
        where = f"{path}: {dt.name} {fmt}"
    codes, invalid = codes_from_samples(values[:, :, :3], bits, where)
    source = sem.SourceInfo("image", where.split(": ", 1)[1] + " R, G, B")
    return MaskImage(int(info.width), int(info.height), codes, invalid, None, None, None, None, {}, source)


def _id_manifest(path: Path, attributes: dict) -> dict[int, str]:
    text = attributes.get(aovs.H_ID_MANIFEST)
    if text is None:
        raise DecodeError(f"{path}: the id.object AOV has no {aovs.H_ID_MANIFEST} header naming its objects")
    try:
        data = json.loads(text)
        return {int(k): str(v) for k, v in data.items()}
    except (TypeError, ValueError, AttributeError) as exc:
        raise DecodeError(f"{path}: the {aovs.H_ID_MANIFEST} header is not a JSON object of index to path") from exc


# --------------------------------------------------------------- header check
def check_header(path: Path, img: MaskImage, encoding: str | None, grid: BlockGrid, time: float | None) -> dict:
    """Compare the render's ``scenesem/*`` header and size with the encoding.

    Header keys the render lacks (a foreign renderer) are not compared; the
    resolution always is.

    Parameters
    ----------
    path : Path
        The render (for messages).
    img : MaskImage
    encoding : str or None
        The encoding's name (None: stage-less, not compared).
    grid : BlockGrid
        The encoding's grid.
    time : float or None
        The frame expected (None: not compared).

    Returns
    -------
    header : dict
        What the header said (JSON ``verification.header``).

    Raises
    ------
    DecodeError
        One line naming both sides, e.g. "render was made for encoding 'a' (16 bits,
        32x32 blocks) at 1280x720, the encoding is 'cam' (16 bits, 32x32 blocks) at 1920x1080".
    """
    attrs = img.attributes
    found = {
        "encoding": attrs.get(aovs.H_ENCODING),
        "bits": _int_or_none(attrs.get(aovs.H_BITS)),
        "layout": attrs.get(aovs.H_LAYOUT),
        "cols": _int_or_none(attrs.get(aovs.H_COLS)),
        "rows": _int_or_none(attrs.get(aovs.H_ROWS)),
        "frame": _float_or_none(attrs.get(aovs.H_FRAME)),
        "resolution": [img.width, img.height],
    }
    expected = {"encoding": encoding, "bits": grid.bits, "layout": grid.layout, "cols": grid.cols, "rows": grid.rows}
    differs = [k for k, v in expected.items() if found[k] is not None and v is not None and found[k] != v]
    if differs or (img.width, img.height) != (grid.width, grid.height):

        def describe(d, w, h):
            name = repr(d["encoding"]) if d.get("encoding") not in (None, "?") else "an unnamed encoding"
            return f"{name} ({d['bits']} bits, {d['layout']}, {d['cols']}x{d['rows']} blocks) at {w}x{h}"

        if not any(found[k] is not None for k in expected):
            raise DecodeError(f"{path}: render is {img.width}x{img.height}, the encoding is {grid.width}x{grid.height}")
        shown = {k: (found[k] if found[k] is not None else "?") for k in expected}
        raise DecodeError(
            f"{path}: render was made for encoding {describe(shown, img.width, img.height)}, "
            f"the encoding is {describe(expected, grid.width, grid.height)}"
        )
    if time is not None and found["frame"] is not None and not math.isclose(found["frame"], time, abs_tol=1e-6):
        raise DecodeError(f"{path}: render is of frame {_label(found['frame'])}, expected frame {_label(time)}")
    return found


def _int_or_none(v) -> int | None:
    try:
        return None if v is None else int(v)
    except (TypeError, ValueError):
        return None


def _float_or_none(v) -> float | None:
    try:
        return None if v is None else float(v)
    except (TypeError, ValueError):
        return None


# --------------------------------------------------------------- code lookup
_K1, _K2, _K3, _K4 = (np.uint64(0x9E3779B97F4A7C15), np.uint64(0xC2B2AE3D27D4EB4F),
                      np.uint64(0x165667B19E3779F9), np.uint64(0xFF51AFD7ED558CCD))  # fmt: skip


def _hash_codes(codes: np.ndarray) -> np.ndarray:
    """(n, c) uint64 -> (n,) uint64 mixed hash (collisions are resolved by exact comparison)."""
    h = codes[:, 0] * _K1
    for c, mult in zip(range(1, codes.shape[1]), (_K2, _K3), strict=False):  # at most 3 columns
        h ^= (codes[:, c] * mult) ^ (codes[:, c] >> np.uint64(29 + 2 * c))
    h ^= h >> np.uint64(33)
    h *= _K4
    h ^= h >> np.uint64(29)
    return h


def lookup_codes(codes: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Row of ``table`` equal to each code, exactly, without sorting the codes.

    A hash of each row picks one candidate table row through a lookup table of
    about 8m slots; rows whose slot several table rows share are settled exactly
    with ``np.unique`` (few).

    Parameters
    ----------
    codes : (n, c) uint64
        c <= 3 columns (r, g, b codes, or c = 1 for Cryptomatte IDs).
    table : (m, c) uint64
        Distinct rows.

    Returns
    -------
    index : (n,) int64
        -1 where the code is not in the table.
    """
    n, m = codes.shape[0], table.shape[0]
    out = np.full(n, -1, dtype=np.int64)
    if n == 0 or m == 0:
        return out
    slot_bits = min(24, max(4, math.ceil(math.log2(8 * m))))
    shift = np.uint64(64 - slot_bits)
    slot_t = (_hash_codes(table) >> shift).astype(np.int64)
    slot_p = (_hash_codes(codes) >> shift).astype(np.int64)
    lut = np.full(1 << slot_bits, -1, dtype=np.int64)
    lut[slot_t] = np.arange(m)
    cand = lut[slot_p]
    ok = (cand >= 0) & np.all(table[np.maximum(cand, 0)] == codes, axis=1)
    out[ok] = cand[ok]
    crowded = np.bincount(slot_t, minlength=1 << slot_bits) > 1
    redo = np.flatnonzero(~ok & crowded[slot_p])
    if redo.size:  # codes sharing a slot with another table row: exact merge of the few left
        both = np.concatenate([table, codes[redo]])
        _, inv = np.unique(both, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        row_of = np.full(int(inv.max()) + 1, -1, dtype=np.int64)
        row_of[inv[:m]] = np.arange(m)
        out[redo] = row_of[inv[m:]]
    return out


# ------------------------------------------------------------ pair reductions
def pair_reduce(block: np.ndarray, obj: np.ndarray, k: int, nb: int, weights=None, mins=None):
    """Group (block, object) samples: counts, weight sums and minima per distinct pair.

    Parameters
    ----------
    block, obj : (n,) int64
    k, nb : int
        Objects and blocks.
    weights : (n,) float, optional
    mins : (n,) float, optional

    Returns
    -------
    keys : (m,) int64
        ``block * k + obj``, sorted.
    counts : (m,) int64
    sums : (m,) float64 or None
    minima : (m,) float64 or None
    """
    if block.size == 0:
        z = np.zeros(0)
        return np.zeros(0, np.int64), np.zeros(0, np.int64), (z if weights is not None else None), \
            (z.copy() if mins is not None else None)
    present = np.bincount(obj, minlength=k) > 0
    objs = np.flatnonzero(present)
    kv = objs.size
    if kv * nb <= DENSE_PAIRS:
        compact = np.zeros(k, dtype=np.int64)
        compact[objs] = np.arange(kv)
        ckey = block * kv + compact[obj]
        counts = np.bincount(ckey, minlength=kv * nb)
        nz = np.flatnonzero(counts)
        keys = (nz // kv) * k + objs[nz % kv]
        sums = np.bincount(ckey, weights=weights, minlength=kv * nb)[nz] if weights is not None else None
        minima = None
        if mins is not None:
            buf = np.full(kv * nb, np.inf)
            np.minimum.at(buf, ckey, mins)
            minima = buf[nz]
        return keys, counts[nz], sums, minima
    keys, inv = np.unique(block * k + obj, return_inverse=True)
    counts = np.bincount(inv, minlength=keys.size)
    sums = np.bincount(inv, weights=weights, minlength=keys.size) if weights is not None else None
    minima = None
    if mins is not None:
        minima = np.full(keys.size, np.inf)
        np.minimum.at(minima, inv, mins)
    return keys, counts, sums, minima


def _member(sorted_keys: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(found (n,) bool, position (n,) int64) of ``query`` in ``sorted_keys``."""
    if sorted_keys.size == 0:
        return np.zeros(query.size, dtype=bool), np.zeros(query.size, dtype=np.int64)
    pos = np.minimum(np.searchsorted(sorted_keys, query), sorted_keys.size - 1)
    return sorted_keys[pos] == query, pos


#: Cryptomatte coverage is filtered: a renderer's pixel filter spreads an object's ID
#: up to its radius beyond the geometry (scenesem's Gaussian: 1.5 px; common production
#: filters up to 2 px). A Cryptomatte pixel in a block its object's code does not claim
#: is a *filter spill*, not a miss, when a claimed block of that object lies within this
#: many pixels (Chebyshev distance). Spills are counted in the notes.
CRYPTO_FILTER_REACH = 2


def filter_spill(grid: BlockGrid, object_of_pixel: np.ndarray, ckeys: np.ndarray, k: int,
                 reach: int = CRYPTO_FILTER_REACH) -> np.ndarray:
    """(h*w,) bool: attributed pixels outside their object's claimed blocks but within ``reach`` px of one.

    Parameters
    ----------
    grid : BlockGrid
    object_of_pixel : (h*w,) int
        Table index per pixel (< 0: none).
    ckeys : (m,) int64
        Sorted ``block * k + obj`` claimed keys.
    k : int
    reach : int
        Pixels.
    """
    flat = object_of_pixel.reshape(-1)
    spill = np.zeros(flat.size, dtype=bool)
    pix = np.flatnonzero(flat >= 0)
    if pix.size == 0 or ckeys.size == 0:
        return spill
    obj = flat[pix].astype(np.int64)
    own, _ = _member(ckeys, grid.pixel_block_image.reshape(-1)[pix] * k + obj)
    cand, oc = pix[~own], obj[~own]
    y, x = np.divmod(cand, grid.width)
    near = np.zeros(cand.size, dtype=bool)
    for dy in range(-reach, reach + 1):  # loop over the (2 reach + 1)^2 offsets, not over pixels
        yy = np.clip(y + dy, 0, grid.height - 1)
        for dx in range(-reach, reach + 1):
            xx = np.clip(x + dx, 0, grid.width - 1)
            hit, _ = _member(ckeys, grid.pixel_block(xx, yy) * k + oc)
            near |= hit
    spill[cand[near]] = True
    return spill


def claimed_keys(grid: BlockGrid, codes: np.ndarray) -> np.ndarray:
    """Sorted ``block * k + obj`` of every block each code claims.

    Parameters
    ----------
    grid : BlockGrid
    codes : (k, 3) uint64

    Returns
    -------
    keys : (m,) int64
    """
    k = codes.shape[0]
    chunk = max(1, (1 << 24) // grid.num_blocks)
    parts = [np.zeros(0, np.int64)]
    for start in range(0, k, chunk):  # chunks of objects
        o, b = np.nonzero(grid.decode(codes[start : start + chunk]))
        parts.append(b.astype(np.int64) * k + (o + start))
    return np.sort(np.concatenate(parts))


def exact_keys(blocks: list[np.ndarray], k: int) -> np.ndarray:
    """Sorted unique ``block * k + obj`` of the encoding's exact ``:blocks`` lists.

    Parameters
    ----------
    blocks : list of k (m_i,) uint32
        Block indices per object.
    k : int

    Returns
    -------
    keys : (m,) int64
    """
    sizes = np.array([b.size for b in blocks], dtype=np.int64)
    if sizes.sum() == 0:
        return np.zeros(0, np.int64)
    obj = np.repeat(np.arange(k, dtype=np.int64), sizes)
    blk = np.concatenate([np.asarray(b, dtype=np.int64) for b in blocks])
    return np.unique(blk * k + obj)


# ------------------------------------------------------------- attribution
@dataclass
class Attribution:
    """Per-pixel object of a render and the pixel-level checks.

    ``object_of_pixel`` is the table index, -1 for background, -2 for pixels of
    no known object (foreign codes / IDs).
    """

    object_of_pixel: np.ndarray
    verification: sem.Verification
    shares: list = field(default_factory=list)
    crypto_keys: np.ndarray | None = None
    crypto_sums: np.ndarray | None = None


def _hex_code(code, bits: int) -> dict:
    digits = max(1, bits // 4)
    return {"r": f"{int(code[0]):0{digits}x}", "g": f"{int(code[1]):0{digits}x}", "b": f"{int(code[2]):0{digits}x}"}


def _shared_groups(codes: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[list[int]]]:
    """Distinct codes, the first object of each, and the groups of objects sharing a non-zero code."""
    uniq, first, inv = np.unique(codes, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    sizes = np.bincount(inv, minlength=uniq.shape[0])
    nonzero = np.any(uniq != 0, axis=1)
    groups = []
    for u in np.flatnonzero((sizes > 1) & nonzero):  # loop over shared codes (few)
        groups.append(np.flatnonzero(inv == u).tolist())
    return uniq, first, groups


def attribute_codes(img: MaskImage, codes: np.ndarray, paths: tuple, bits: int) -> Attribution:
    """Object per pixel from the mask (and the id AOV), with the code checks.

    Parameters
    ----------
    img : MaskImage
    codes : (k, 3) uint64
        The encoding's codes at this frame, table order.
    paths : tuple of str, length k
    bits : int

    Returns
    -------
    Attribution
    """
    k = codes.shape[0]
    pix = img.codes.reshape(-1, 3)
    n = pix.shape[0]
    ver = sem.Verification()
    invalid = img.invalid.reshape(-1) if img.invalid is not None else np.zeros(n, dtype=bool)
    uniq, first, groups = _shared_groups(codes) if k else (np.zeros((0, 3), np.uint64), np.zeros(0, np.int64), [])
    if img.ids is not None:
        raw = img.ids.reshape(-1)
        index = {p: i for i, p in enumerate(paths)}
        top = max(int(raw.max(initial=0)), max(img.id_paths, default=-1) + 1)
        table_of_id = np.full(top + 1, -2, dtype=np.int64)  # id value -> table index
        table_of_id[0] = -1
        for rid, path in img.id_paths.items():  # loop over the render's objects
            if 0 <= rid < top:
                table_of_id[rid + 1] = index.get(path, -2)
        obj = table_of_id[raw]
        # the code each pixel must carry: its object's, zero on background (row k)
        row_of_id = np.where(table_of_id >= 0, table_of_id, k)
        expected = np.concatenate([codes, np.zeros((1, 3), np.uint64)])[row_of_id[raw]]
        bad = pix != expected
        differs = np.flatnonzero(bad[:, 0] | bad[:, 1] | bad[:, 2] | invalid)
        sub = pix[differs]
        found = lookup_codes(sub, uniq)
        sub_foreign = invalid[differs] | ((found < 0) & np.any(sub != 0, axis=1))
        foreign = np.zeros(n, dtype=bool)
        foreign[differs] = sub_foreign
        mm = differs[~sub_foreign & (obj[differs] != -2)]
        # foreign objects: id values the encoding does not know
        fo = np.flatnonzero(obj == -2) if (table_of_id == -2).any() else np.zeros(0, np.int64)
        if fo.size:
            vals, cnt = np.unique(raw[fo], return_counts=True)
            items = [{"name": img.id_paths.get(int(v) - 1), "id": int(v), "pixels": int(c)}
                     for v, c in zip(vals.tolist(), cnt.tolist(), strict=True)]  # distinct foreign ids (few)
            ver.foreign_objects = {"pixels": int(fo.size), **sem.capped(items, len(items))}
        if mm.size:
            who = np.where(obj[mm] >= 0, obj[mm], k)  # k: background
            cnt = np.bincount(who, minlength=k + 1)
            items = [{"index": int(i) if i < k else None, "path": paths[i] if i < k else None, "pixels": int(cnt[i])}
                     for i in np.flatnonzero(cnt).tolist()]  # objects with mismatches
            ver.code_mismatches = {"pixels": int(mm.size), **sem.capped(items, len(items))}
        resolved = True
    else:
        nonzero = np.any(pix != 0, axis=1)
        found = lookup_codes(pix, uniq)
        foreign = invalid | ((found < 0) & nonzero)
        obj = np.where(nonzero & (found >= 0), first[np.maximum(found, 0)] if k else -1, -1)
        obj = np.where(foreign, -2, obj).astype(np.int64)
        resolved = False
        if groups:
            ver.notes.append(
                f"{len(groups)} groups of objects share one code and there is no id AOV: their pixels are "
                "attributed to the first object of each group"
            )
    fp = np.flatnonzero(foreign)
    if fp.size:
        fcodes, cnt = np.unique(pix[fp], axis=0, return_counts=True)
        order = np.argsort(-cnt, kind="stable")[: sem.LIST_CAP]
        items = [{**_hex_code(fcodes[i], bits), "pixels": int(cnt[i])} for i in order.tolist()]  # capped list
        ver.foreign_codes = {"pixels": int(fp.size), "count": int(fcodes.shape[0]), "items": items,
                             "more": int(fcodes.shape[0]) - len(items)}
    share_items = [{"paths": [paths[i] for i in g], **_hex_code(codes[g[0]], bits), "resolved_by_id": resolved}
                   for g in groups]  # loop over shared codes (few)
    ver.shared_codes = sem.capped(share_items, len(share_items))
    return Attribution(obj.astype(np.int64, copy=False), ver, groups)


def attribute_crypto(img: MaskImage, table_ids: np.ndarray, paths: tuple, grid: BlockGrid) -> Attribution:
    """Object per pixel from a Cryptomatte layer: the ID with the largest summed coverage.

    Parameters
    ----------
    img : MaskImage
        With ``crypto`` set.
    table_ids : (k,) uint32
        Cryptomatte ID bits of each table object.
    paths : tuple of str or None, length k
    grid : BlockGrid

    Returns
    -------
    Attribution
        With the per-(block, object) summed mattes in ``crypto_keys`` / ``crypto_sums``.
    """
    layer = img.crypto
    h, w, r = layer.ids.shape
    n = h * w
    k = table_ids.size
    cov_px = layer.coverage.reshape(n, r)
    used = np.flatnonzero((cov_px > 0).any(axis=0))  # ranks holding any coverage (NaN compares False)
    r = max(int(used.size), 1)
    used = used if used.size else np.zeros(1, np.int64)
    ids = np.ascontiguousarray(layer.ids.reshape(n, -1).view(np.uint32)[:, used].T)  # (r, n): rank rows
    cov = np.ascontiguousarray(cov_px[:, used].T, dtype=np.float32)
    positive = cov > 0
    cov[~positive] = 0.0
    # an ID's coverage is summed over every rank holding it; producers rarely repeat an
    # ID in one pixel, so only pixels with several covered ranks are looked at
    total = cov
    multi = np.flatnonzero(positive.sum(axis=0) >= 2)
    if multi.size:
        sub, sub_pos = ids[:, multi], positive[:, multi]
        repeats = np.zeros(multi.size, dtype=bool)
        for i in range(r):  # loop over rank pairs
            for j in range(i + 1, r):
                repeats |= (sub[i] == sub[j]) & sub_pos[i] & sub_pos[j]
        rows = multi[repeats]
        if rows.size:
            same = (ids[:, None, rows] == ids[None, :, rows]).astype(np.float64)
            total = cov.astype(np.float64)
            total[:, rows] = np.einsum("ijn,jn->in", same, cov[:, rows].astype(np.float64))
    best = np.argmax(total, axis=0)
    cols = np.arange(n)
    win = ids[best, cols]
    attributed = (win != 0) & (total[best, cols] > 0)
    ver = sem.Verification()
    # table objects of every covered (rank, pixel) entry; colliding IDs go to the first object
    uniq, first = np.unique(table_ids, return_index=True)
    entries = np.flatnonzero(positive.reshape(-1))
    entry_obj = np.full(entries.size, -1, dtype=np.int64)
    if k and entries.size:
        found = lookup_codes(ids.reshape(-1)[entries].astype(np.uint64)[:, None], uniq.astype(np.uint64)[:, None])
        entry_obj = np.where(found >= 0, first[np.maximum(found, 0)], -1)
    obj_of_rank = np.full(r * n, -1, dtype=np.int32)
    obj_of_rank[entries] = entry_obj
    win_obj = obj_of_rank[best * n + cols]
    obj = np.where(attributed, np.where(win_obj >= 0, win_obj, -2), -1).astype(np.int64)
    fo = np.flatnonzero(obj == -2)
    if fo.size:
        vals, cnt = np.unique(win[fo], return_counts=True)
        names = {v: n_ for n_, v in layer.manifest.items()}
        items = [{"name": names.get(f"{v:08x}"), "id": f"{v:08x}", "pixels": int(c)}
                 for v, c in zip(vals.tolist(), cnt.tolist(), strict=True)]  # distinct foreign IDs
        items.sort(key=lambda it: -it["pixels"])
        ver.foreign_objects = {"pixels": int(fo.size), **sem.capped(items, len(items))}
    # hash collisions between table objects: they cannot be told apart
    _, inv = np.unique(table_ids, return_inverse=True)
    inv = inv.reshape(-1)
    sizes = np.bincount(inv, minlength=uniq.size)
    for u in np.flatnonzero(sizes > 1).tolist():  # colliding IDs (few)
        members = np.flatnonzero(inv == u).tolist()
        ver.notes.append(f"Cryptomatte IDs collide for {', '.join(str(paths[i]) for i in members)}: "
                         f"their pixels are attributed to {paths[members[0]]}")
    # per (block, object): the summed mattes
    keys = sums = None
    if k:
        known = entry_obj >= 0
        hit = entries[known]
        blocks = grid.pixel_block_image.reshape(-1)[hit % n]
        keys, _, sums, _ = pair_reduce(blocks, entry_obj[known], k, grid.num_blocks,
                                       weights=cov.reshape(-1)[hit].astype(np.float64))
    return Attribution(obj, ver, [], keys, sums)


# ---------------------------------------------------------------- block pairs
def build_pairs(
    grid: BlockGrid,
    att: Attribution,
    k: int,
    depth: np.ndarray | None,
    codes: np.ndarray | None,
    exact: list[np.ndarray] | None,
    paths: tuple,
    strict: bool,
) -> tuple[sem.BlockPairs, np.ndarray]:
    """The (block, object) table and the block-level checks (filled into ``att.verification``).

    Parameters
    ----------
    grid : BlockGrid
    att : Attribution
    k : int
    depth : (h, w) float or None
    codes : (k, 3) uint64 or None
        None: nothing to verify against (stage-less).
    exact : list of k (m,) uint32 or None
    paths : tuple, length k
    strict : bool

    Returns
    -------
    pairs : semantics.BlockPairs
    block_pixels : (num_blocks,) int64
    """
    nb = grid.num_blocks
    pb = grid.pixel_block_image.reshape(-1)
    block_pixels = np.bincount(pb, minlength=nb).astype(np.int64)
    obj = att.object_of_pixel
    sel = np.flatnonzero(obj >= 0)
    zsel = None
    if depth is not None:
        zsel = depth.reshape(-1)[sel].astype(np.float64)
        zsel = np.where(np.isfinite(zsel), zsel, np.inf)
    vkeys, vcount, _, vzmin = pair_reduce(pb[sel], obj[sel], k, nb, mins=zsel)
    ver = att.verification
    ver.object_pixels = int(sel.size)
    ver.background_pixels = int(np.count_nonzero(obj == -1))
    parts = [vkeys]
    ckeys = claimed = None
    if codes is not None:
        ckeys = claimed_keys(grid, codes)
        parts.append(ckeys)
    if att.crypto_keys is not None:
        parts.append(att.crypto_keys)
    keys = np.unique(np.concatenate(parts)) if len(parts) > 1 else vkeys
    blk, ob = keys // max(k, 1), keys % max(k, 1)
    is_vis, vpos = _member(vkeys, keys)
    pixels = np.where(is_vis, vcount[vpos] if vkeys.size else 0, 0).astype(np.int64)
    zmin = np.where(is_vis, vzmin[vpos], np.nan) if vzmin is not None and vkeys.size else np.full(keys.size, np.nan)
    zmin = np.where(np.isfinite(zmin), zmin, np.nan)
    if att.crypto_keys is not None:
        has_c, cpos = _member(att.crypto_keys, keys)
        csum = np.where(has_c, att.crypto_sums[cpos] if att.crypto_keys.size else 0.0, 0.0)
        coverage = csum / block_pixels[blk]
        visible = is_vis | (csum > 0)
    else:
        coverage = pixels / block_pixels[blk]
        visible = is_vis
    ghost = np.zeros(keys.size, dtype=np.int8)
    if codes is not None:
        claimed, _ = _member(ckeys, keys)
        ekeys = exact_keys(exact, k) if exact is not None else np.zeros(0, np.int64)
        in_exact, _ = _member(ekeys, keys)
        g = claimed & ~visible
        ghost[g & in_exact] = sem.GHOST_OCCLUDED
        ghost[g & ~in_exact] = sem.GHOST_AMBIGUITY
        miss_vis, miss_pixels = is_vis, pixels
        if att.crypto_keys is not None:
            # filtered Cryptomatte IDs reach past the geometry: spills near a claimed block are no misses
            spill = filter_spill(grid, obj, ckeys, k)
            if spill.any():
                keep = np.flatnonzero((obj >= 0) & ~spill)
                k2, c2, _, _ = pair_reduce(pb[keep], obj[keep], k, nb)
                miss_vis, pos2 = _member(k2, keys)
                miss_pixels = np.where(miss_vis, c2[pos2] if k2.size else 0, 0).astype(np.int64)
                ver.notes.append(
                    f"{int(spill.sum())} Cryptomatte pixels lie within {CRYPTO_FILTER_REACH} px of a block their "
                    "object claims (pixel-filter spill), not counted as misses"
                )
        _block_checks(ver, grid, keys, blk, ob, miss_pixels, claimed, miss_vis, ghost, ekeys, ckeys, k, paths, strict)
    pairs = sem.BlockPairs(blk, ob, pixels, coverage, zmin, claimed, ghost, visible)
    return pairs, block_pixels


def _block_checks(ver, grid, keys, blk, ob, pixels, claimed, is_vis, ghost, ekeys, ckeys, k, paths, strict) -> None:
    # misses: visible pairs the code does not claim
    missed = is_vis & ~claimed
    mp = np.bincount(ob[missed], weights=pixels[missed], minlength=k).astype(np.int64)
    mb = np.bincount(ob[missed], minlength=k)
    items = []
    for i in np.flatnonzero(mb)[: sem.LIST_CAP].tolist():  # objects with misses (capped)
        bl = blk[missed & (ob == i)]
        items.append({"index": i, "path": paths[i], "pixels": int(mp[i]), "block_count": int(bl.size),
                      "blocks": bl[: sem.LIST_CAP].tolist()})
    ver.misses = {"pixels": int(mp.sum()), "pairs": int(missed.sum()), "count": int(np.count_nonzero(mb)),
                  "items": items, "more": int(np.count_nonzero(mb)) - len(items)}
    # ghosts
    go = np.bincount(ob[ghost == sem.GHOST_OCCLUDED], minlength=k)
    ga = np.bincount(ob[ghost == sem.GHOST_AMBIGUITY], minlength=k)
    gobj = np.flatnonzero(go + ga)
    gitems = [{"index": i, "path": paths[i], "occluded": int(go[i]), "ambiguity": int(ga[i])}
              for i in gobj[: sem.LIST_CAP].tolist()]  # capped
    ver.ghosts = {"occluded": int(go.sum()), "ambiguity": int(ga.sum()), "count": int(gobj.size),
                  "items": gitems, "more": int(gobj.size) - len(gitems)}
    # exact-set disagreements
    in_claim, _ = _member(ckeys, ekeys)
    bad = ekeys[~in_claim]
    bobj = bad % max(k, 1)
    bcount = np.bincount(bobj, minlength=k)
    eitems = []
    for i in np.flatnonzero(bcount)[: sem.LIST_CAP].tolist():  # capped
        bl = bad[bobj == i] // k
        eitems.append({"index": i, "path": paths[i], "block_count": int(bl.size), "blocks": bl[: sem.LIST_CAP].tolist()})
    in_exact, _ = _member(ekeys, keys[is_vis])
    ver.exact_set = {"not_claimed": int(bad.size), "visible_outside": int(np.count_nonzero(~in_exact)),
                     "count": int(np.count_nonzero(bcount)), "items": eitems,
                     "more": int(np.count_nonzero(bcount)) - len(eitems)}
    # the verdict
    fails = ver.failures
    if ver.foreign_codes["pixels"]:
        fails.append(f"{ver.foreign_codes['pixels']} pixels carry {ver.foreign_codes['count']} codes of no object "
                     "(a stale encoding or a tampered render)")
    if ver.code_mismatches["pixels"]:
        fails.append(f"{ver.code_mismatches['pixels']} pixels carry another object's code than their id AOV names")
    if ver.foreign_objects["pixels"]:
        fails.append(f"{ver.foreign_objects['pixels']} pixels show {ver.foreign_objects['count']} objects "
                     "the encoding does not know")
    if ver.misses["pixels"]:
        fails.append(f"{ver.misses['pixels']} pixels of {ver.misses['count']} objects lie in {ver.misses['pairs']} "
                     "blocks their codes do not claim (the scene changed after encoding?)")
    if ver.exact_set["not_claimed"]:
        fails.append(f"the encoding's :blocks list {ver.exact_set['not_claimed']} blocks its r, g, b do not claim "
                     "(a corrupt encoding)")
    if strict and ver.ghost_total:
        fails.append(f"{ver.ghost_total} ghost blocks ({ver.ghosts['occluded']} occluded, "
                     f"{ver.ghosts['ambiguity']} codec ambiguity) under --strict")
    if ver.exact_set["visible_outside"]:
        ver.notes.append(f"{ver.exact_set['visible_outside']} visible (block, object) pairs lie outside the "
                         "encoding's exact :blocks")
    ver.status = "failed" if fails else "verified"


# -------------------------------------------------------------------- driver
def _label(t: float) -> str:
    return str(int(t)) if float(t).is_integer() else f"{t:g}"


def default_index_path(output: str) -> Path:
    """``<dir>/<output name without placeholders>.index.jsonl`` for an output pattern."""
    p = Path(output)
    stem = _PLACEHOLDER.sub("", p.name)
    if stem.lower().endswith(".json"):
        stem = stem[:-5]
    stem = re.sub(r"[._-]{2,}", ".", stem).strip("._- ") or "semantics"
    return p.parent / f"{stem}.index.jsonl"


class _Sequence:
    """What every frame of one run shares: the stage, the encoding, the grid."""

    def __init__(self, cfg: DecodeConfig):
        self.cfg = cfg
        self.stage = None
        self.enc = None
        self.grid: BlockGrid | None = None
        self.warnings: list[str] = []
        if cfg.layout is not None and cfg.layout not in LAYOUTS:
            raise DecodeError(f"--layout must be one of {', '.join(LAYOUTS)}, got {cfg.layout!r}")
        if cfg.bits is not None:
            check_bits(cfg.bits)
        if not (isinstance(cfg.cutoff, int | float) and math.isfinite(cfg.cutoff) and cfg.cutoff >= 0):
            raise DecodeError(f"--cutoff must be a finite distance >= 0, got {cfg.cutoff!r}")
        if cfg.encoded is not None:
            self._open_stage()
        else:
            if not cfg.cryptomatte:
                raise DecodeError(
                    "without an encoded stage, decode reads Cryptomatte renders only (pass --cryptomatte): "
                    "the mask AOV is verified against the stage's codes"
                )
            if cfg.bits is None:
                raise DecodeError("without an encoded stage, give the grid's --bits (and --layout)")
            try:
                if cfg.frames is not None:
                    self.times = parse_frames(cfg.frames, 0.0, 0.0)
                elif has_frame_placeholder(cfg.renders):
                    raise DecodeError("without an encoded stage, give --frames for a render pattern with ####")
                else:
                    self.times = [0.0]
            except ValueError as exc:
                raise DecodeError(str(exc)) from exc
        if len(self.times) > 1:
            for what, pattern in (("render", cfg.renders), ("output", cfg.output)):
                if not has_frame_placeholder(pattern):
                    raise DecodeError(f"the {what} pattern {pattern!r} needs a frame placeholder (####) "
                                      f"for {len(self.times)} frames")
        self._grids: dict[tuple[int, int], BlockGrid] = {}

    def _open_stage(self) -> None:
        from semantics_cli.usd import schema as usd_schema
        from semantics_cli.usd.stage import StageScene

        cfg = self.cfg
        self.stage = StageScene.open(cfg.encoded)
        self.enc = usd_schema.read_encoding(self.stage.stage, cfg.name)
        meta = self.enc.meta
        self.grid = BlockGrid(meta.bits, meta.layout, meta.width, meta.height)
        self.camera_path = meta.camera
        self.conform = meta.conform
        g = self.grid
        for opt, given, have in (("--bits", cfg.bits, g.bits), ("--layout", cfg.layout, g.layout),
                                 ("--resolution", tuple(cfg.resolution) if cfg.resolution else None, (g.width, g.height))):
            if given is not None and given != have:
                raise DecodeError(f"{opt} {given} disagrees with encoding {self.enc.name!r} ({have})")
        if not self.enc.frames:
            raise DecodeError(f"encoding {self.enc.name!r} holds no frames")
        try:
            if cfg.frames is None:
                self.times = list(self.enc.frames)
            else:
                self.times = parse_frames(cfg.frames, self.enc.frames[0], self.enc.frames[-1])
        except ValueError as exc:
            raise DecodeError(str(exc)) from exc

    def grid_for(self, width: int, height: int) -> BlockGrid:
        if self.grid is not None:
            return self.grid
        cfg = self.cfg
        if cfg.resolution is not None and tuple(cfg.resolution) != (width, height):
            raise DecodeError(f"render is {width}x{height}, --resolution says {cfg.resolution[0]}x{cfg.resolution[1]}")
        key = (width, height)
        if key not in self._grids:
            self._grids[key] = BlockGrid(int(cfg.bits), cfg.layout or "seed", width, height)
        return self._grids[key]

    # --------------------------------------------------------------- frames
    def decode_frame(self, t: float) -> FrameOutcome:
        cfg = self.cfg
        render = expand_pattern(cfg.renders, t)
        out_path = expand_pattern(cfg.output, t)
        seconds: dict[str, float] = {}
        outcome = FrameOutcome(t, render, None, "failed", seconds=seconds)
        t0 = _time.perf_counter()
        f_index = None
        if self.enc is not None:
            try:
                f_index = self.enc.frame_index(t)
            except KeyError:
                outcome.error = (f"frame {_label(t)} was not encoded (encoding {self.enc.name!r} holds "
                                 f"{len(self.enc.frames)} frames, {_label(self.enc.frames[0])}.."
                                 f"{_label(self.enc.frames[-1])})")
                return outcome
        if not Path(render).exists():
            outcome.error = f"render {render} is missing"
            return outcome
        bits = self.grid.bits if self.grid is not None else int(cfg.bits)
        try:
            img = read_mask(render, bits, cfg.cryptomatte)
            grid = self.grid_for(img.width, img.height)
            header = check_header(Path(render), img, self.enc.name if self.enc else None, grid,
                                  t if self.enc is not None else None)
        except (ImageError, DecodeError) as exc:
            outcome.error = str(exc)
            return outcome
        seconds["read"] = _time.perf_counter() - t0
        # the JSON names its image relative to itself, so moved or re-run outputs stay identical
        render_ref = Path(os.path.relpath(Path(render).resolve(), Path(out_path).resolve().parent)).as_posix()
        try:
            doc_sem = self._semantics(t, f_index, render_ref, img, grid, header, seconds)
        except (ImageError, DecodeError) as exc:
            outcome.error = str(exc)
            return outcome
        ver = doc_sem.verification
        t3 = _time.perf_counter()
        try:
            doc = doc_sem.to_dict()
        except DecodeError as exc:  # e.g. too many neighbours for the cutoff
            outcome.error = str(exc)
            return outcome
        seconds["semantics"] = seconds.get("semantics", 0.0) + _time.perf_counter() - t3
        t4 = _time.perf_counter()
        sem.write_text_atomic(out_path, sem.dumps(doc))
        seconds["write"] = _time.perf_counter() - t4
        outcome.output = out_path
        outcome.status = ver.status
        outcome.failures = list(ver.failures)
        outcome.summary = ver.summary()
        return outcome

    def _semantics(self, t, f_index, render, img: MaskImage, grid: BlockGrid, header: dict, seconds) -> sem.FrameSemantics:
        cfg = self.cfg
        frame = camera = None
        t1 = _time.perf_counter()
        if self.enc is not None:
            enc = self.enc
            paths = enc.objects
            k = len(paths)
            codes = enc.codes[f_index]
            exact = enc.blocks[f_index] if enc.blocks else None
            frame = self.stage.frame(t)
            camera = self.stage.camera(self.camera_path, t, grid.width, grid.height, self.conform)
            where = {p: i for i, p in enumerate(frame.paths)}
            frame_of_table = np.array([where.get(p, -1) for p in paths], dtype=np.int64)  # loop over objects
            table_of_frame = np.full(frame.num_objects, -1, dtype=np.int64)
            table_of_frame[frame_of_table[frame_of_table >= 0]] = np.flatnonzero(frame_of_table >= 0)
            exists = frame_of_table >= 0
            wfo = np.full((k, 4, 4), np.nan)
            wfo[exists] = frame.world_from_object[frame_of_table[exists]]
            present = np.zeros(k, dtype=bool)
            present[exists] = frame.present[frame_of_table[exists]]
            labels = tuple(tuple(frame.labels[j]) if j >= 0 and j < len(frame.labels) else () for j in frame_of_table)
            bounds = np.full((k, 2, 3), np.nan)
            bounds[exists] = frame.bounds[frame_of_table[exists]]
            table = sem.ObjectTable(paths, tuple(enc.anchors), labels, present, wfo, codes, grid.bits, bounds=bounds)
            missing = [p for p, e in zip(paths, exists, strict=True) if not e]
        else:
            codes = exact = None
            table = self._crypto_table(img)
            k = table.size
            paths = table.paths
            missing = []
        seconds["scene"] = _time.perf_counter() - t1
        t2 = _time.perf_counter()
        if img.crypto is not None:
            if table.crypto_ids is None:
                table.crypto_ids = img.crypto.id_of(list(paths)).view(np.uint32)
            att = attribute_crypto(img, table.crypto_ids, paths, grid)
            if codes is not None:  # Cryptomatte names are unique per object
                _, _, groups = _shared_groups(codes) if k else (None, None, [])
                att.shares = groups
                items = [{"paths": [paths[i] for i in g], **_hex_code(codes[g[0]], grid.bits), "resolved_by_id": True}
                         for g in groups]  # shared codes (few)
                att.verification.shared_codes = sem.capped(items, len(items))
        else:
            att = attribute_codes(img, codes, paths, grid.bits)
        ver = att.verification
        ver.header = header
        if missing:
            ver.notes.append(f"{len(missing)} encoded objects are no longer on the stage (e.g. {missing[0]})")
        header_digest = img.attributes.get(aovs.H_CODES_DIGEST)
        if header_digest is not None and codes is not None:
            # the renderer may list objects in the stage's order or the encoding's
            stage_order = np.zeros((frame.num_objects, 3), dtype=np.uint64)
            ok_rows = table_of_frame >= 0
            stage_order[ok_rows] = codes[table_of_frame[ok_rows]]
            match = header_digest in (aovs.codes_digest(codes), aovs.codes_digest(stage_order))
            header["codes_digest_match"] = bool(match)
            if not match:
                ver.notes.append("the render's codes digest differs from the encoding's: it was rendered from another encode")
        pairs, block_pixels = build_pairs(grid, att, k, img.depth, codes, exact, paths, cfg.strict)
        if codes is None:
            ver.status = "unverified"
            ver.failures.clear()
        obj_px = att.object_of_pixel
        tight, has_tight = sem.pixel_bboxes(obj_px, k, grid.width, grid.height)
        visible = np.bincount(pairs.obj, weights=pairs.pixels, minlength=k).astype(np.int64)
        stats = sem.PixelStats(visible, tight, has_tight)
        seconds["verify"] = _time.perf_counter() - t2
        t3 = _time.perf_counter()
        if frame is not None:
            stats.loose, stats.has_loose = sem.loose_bboxes(frame, camera, table_of_frame, k)
            stats.unoccluded = sem.unoccluded_pixels(frame, camera, table_of_frame, k, obj_px, (tight, has_tight))
        seconds["semantics"] = _time.perf_counter() - t3
        return sem.FrameSemantics(
            time=t, render=render, grid=grid, encoding=self.enc.name if self.enc else None, source=img.source,
            camera=camera, objects=table, stats=stats, pairs=pairs, verification=ver, cutoff=float(cfg.cutoff),
            block_pixels=block_pixels, shares=att.shares,
        )

    def _crypto_table(self, img: MaskImage) -> sem.ObjectTable:
        """Stage-less objects: every manifest name, then IDs the image holds that no name explains."""
        layer = img.crypto
        names = sorted(layer.manifest)
        ids = cryptomatte.hex_to_float([layer.manifest[n] for n in names]).view(np.uint32) if names \
            else np.zeros(0, np.uint32)
        cov = layer.coverage.reshape(-1)
        seen = np.unique(layer.ids.reshape(-1).view(np.uint32)[(cov > 0) & np.isfinite(cov)])
        seen = seen[seen != 0]
        extra = seen[~np.isin(seen, ids)]
        paths = tuple(names) + (None,) * extra.size
        all_ids = np.concatenate([ids, extra]).astype(np.uint32)
        k = len(paths)
        return sem.ObjectTable(paths, (None,) * k, ((),) * k, np.ones(k, dtype=bool), None, None,
                               int(self.cfg.bits), all_ids)


#: One decoder kept per worker process for :func:`decode_frame_files` (stage, encoding, grid).
_FRAME_DECODERS: dict[tuple, _Sequence] = {}


def decode_frame_files(
    encoded: Path,
    exr: Path,
    output: str,
    time: float,
    name: str | None = None,
    cutoff: float = 100.0,
    strict: bool = False,
    resume: bool = False,
    cryptomatte: str | bool | None = None,
) -> tuple[bool, Path]:
    """Decode one rendered frame into its JSON (the per-frame task of ``scenesem run``).

    The opened stage and encoding are kept for the next call with the same
    arguments (one entry per process), so a worker opens the stage once.

    Parameters
    ----------
    encoded : Path
        The encoded stage.
    exr : Path
        The render of frame ``time``.
    output : str
        Semantics JSON path or pattern (``####`` is replaced by the frame).
    time : float
        Time code.
    name, cutoff, strict, cryptomatte
        As in :class:`DecodeConfig`.
    resume : bool
        Keep an existing JSON made from this render (same render path and time
        code, newer than the render) instead of decoding again.

    Returns
    -------
    verified : bool
        The frame passed verification.
    json_path : Path

    Raises
    ------
    ScenesemError
        The frame could not be decoded (missing, truncated or foreign render...),
        or the stage / encoding cannot be read.
    """
    out = Path(expand_pattern(str(output), time))
    exr = Path(exr)
    if resume and out.exists() and exr.exists() and out.stat().st_mtime_ns >= exr.stat().st_mtime_ns:
        try:
            doc = json.loads(out.read_text(encoding="utf-8"))
            ref = Path(os.path.relpath(exr.resolve(), out.resolve().parent)).as_posix()
            if doc.get("schema") == sem.SCHEMA_VERSION and doc.get("render") == ref \
                    and float(doc.get("time_code")) == float(time):
                return doc["verification"]["status"] == "verified", out
        except (OSError, ValueError, TypeError, KeyError, AttributeError):
            pass  # not a usable earlier result: decode again
    encoded = Path(encoded)
    key = (str(encoded.resolve()), encoded.stat().st_mtime_ns if encoded.exists() else 0, name, float(cutoff),
           bool(strict), cryptomatte)
    cfg = DecodeConfig(encoded=encoded, renders=str(exr), output=str(out), name=name, frames=repr(float(time)),
                       cutoff=cutoff, strict=strict, cryptomatte=cryptomatte)
    seq = _FRAME_DECODERS.get(key)
    if seq is None:
        _FRAME_DECODERS.clear()
        seq = _FRAME_DECODERS[key] = _Sequence(cfg)
    seq.cfg = cfg  # this frame's files; stage, encoding and grid are shared
    outcome = seq.decode_frame(float(time))
    if outcome.error:
        raise DecodeError(outcome.line)
    return outcome.status == "verified", out


def decode_sequence(cfg: DecodeConfig, progress: Progress | None = None) -> DecodeReport:
    """Decode every selected frame, write its semantics JSON and the sequence index.

    Parameters
    ----------
    cfg : DecodeConfig
    progress : callable, optional
        Called ``progress(0, total=N)`` once, then ``progress(1)`` per frame.

    Returns
    -------
    DecodeReport
        Per-frame outcomes; ``exit_code`` is 1 when any frame failed.

    Raises
    ------
    ScenesemError
        The stage or its encoding cannot be read, or the options are inconsistent
        (bad patterns, frames, grid). Per-frame problems never raise.
    """
    t_start = _time.perf_counter()
    seq = _Sequence(cfg)
    index_path = Path(cfg.index) if cfg.index is not None else default_index_path(cfg.output)
    report = DecodeReport(seq.enc.name if seq.enc else None, seq.grid.describe() if seq.grid else None,
                          index=index_path, strict=cfg.strict)
    if progress:
        progress(0, total=len(seq.times))
    for t in seq.times:  # loop over frames
        report.frames.append(seq.decode_frame(t))
        if progress:
            progress(1)
    if seq.stage is not None:
        report.warnings = list(dict.fromkeys(seq.stage.warnings))
    lines = "".join(sem.dumps(f.index_record()) for f in report.frames)
    sem.write_text_atomic(index_path, lines)
    report.total_seconds = _time.perf_counter() - t_start
    return report
