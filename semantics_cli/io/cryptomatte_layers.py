"""Cryptomatte layers in EXR files: channel names, header attributes, reading any producer's layer.

Owns how a Cryptomatte 1.2 layer is laid out in an EXR: rank channels
``{name}00.R/G/B/A``, ``{name}01...`` (two ranks per RGBA quadruple, ID in R/B,
coverage in G/A; ``.red/.green/.blue/.alpha`` accepted on reading), the
``[exr/]cryptomatte/<key>/name|hash|conversion|manifest|manif_file`` header
attributes, building a FLOAT32 :class:`~semantics_cli.io.exr.ExrPart` for one
layer (:func:`cryptomatte_part`) and reading one back as a :class:`CryptoLayer`
(:func:`read_cryptomatte`), embedded or sidecar manifest included.

The hashing, ID and matte maths are :mod:`semantics_cli.io.cryptomatte` (pure
numpy); the EXR reading and writing are :mod:`semantics_cli.io.exr`.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from semantics_cli.errors import DecodeError, ImageError
from semantics_cli.io import cryptomatte
from semantics_cli.io.exr_part import AttributeValue, ExrPart, ExrPartHeader, cryptomatte_keys
from semantics_cli.io.exr_read import open_exr, part_headers, part_pixels, read_exr_header
from semantics_cli.io.imagefile import foreign_input_errors
from semantics_cli.model.aovs import CRYPTO_RANKS

__all__ = [
    "CryptoLayer",
    "cryptomatte_attributes",
    "cryptomatte_part",
    "cryptomatte_part_channels",
    "list_cryptomatte_layers",
    "read_cryptomatte",
]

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


def cryptomatte_part_channels(layer_name: str, ranks: int = CRYPTO_RANKS) -> list[str]:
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
        Rank IDs, e.g. the render film's coverage ranks as float IDs.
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
        for key, name in cryptomatte_keys(header.attributes).items():  # loop over layers
            fields: dict[str, AttributeValue] = {}
            for prefix in (f"cryptomatte/{key}/", f"exr/cryptomatte/{key}/"):
                fields.update(
                    {a[len(prefix) :]: v for a, v in header.attributes.items() if a.startswith(prefix)}
                )
            layers.append(_LayerHeader(name, key, header, fields))
    return layers


@foreign_input_errors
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


@foreign_input_errors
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
    path, image_input = open_exr(path)
    try:
        layers = _layer_headers(part_headers(path, image_input))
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
        block = part_pixels(path, image_input, chosen.part, begin, end, "float")
        ids = np.ascontiguousarray(block[:, :, [i - begin for i in id_channels]])
        coverage = np.ascontiguousarray(block[:, :, [i - begin for i in coverage_channels]])
        return CryptoLayer(chosen.name, chosen.key, ids, coverage, manifest, style, chosen.part.name)
    finally:
        image_input.close()
