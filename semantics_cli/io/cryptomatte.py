"""Cryptomatte 1.2.0 maths in numpy: object IDs, manifests, collisions and mattes.

An object's ID is the MurmurHash3_x86_32 (seed 0) of the UTF-8 bytes of its name,
turned into a float32 whose exponent is never 0 or 255 (so no denormal, inf, NaN or
zero: ``0.0`` means "no object"). A Cryptomatte layer stores, per pixel, the IDs of
the ``ranks`` objects that cover it most and their coverage (filter weight ×
opacity summed per ID and divided by the pixel's total weight), two ranks per RGBA
layer ``{name}00``, ``{name}01``, ….

Owns the MurmurHash3 of names, the ``uint32_to_float32`` ID conversion, the
manifest's hex spelling, ID collisions, layer header keys, and mattes from rank
arrays. The ranks themselves are accumulated by the render film
(:mod:`semantics_cli.render.film`); how a layer sits in an EXR (channels, header
attributes, reading) is :mod:`semantics_cli.io.cryptomatte_layers`.

This module is pure numpy (no OpenImageIO). Nothing here loops over pixels or
names: hashing runs column-wise over all names at once, mattes use
``np.unique``, ``np.searchsorted`` and ``np.bincount``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from semantics_cli.errors import DecodeError

__all__ = [
    "collisions",
    "decode_layers",
    "float_to_hex",
    "hash_to_float",
    "hex_to_float",
    "id_float",
    "layer_key",
    "manifest",
    "matte",
    "murmurhash3_32",
]

# MurmurHash3_x86_32 constants
_C1 = np.uint32(0xCC9E2D51)
_C2 = np.uint32(0x1B873593)
_M = np.uint32(5)
_N = np.uint32(0xE6546B64)
_F1 = np.uint32(0x85EBCA6B)
_F2 = np.uint32(0xC2B2AE35)

_HEX_DIGITS = np.frombuffer(b"0123456789abcdef", dtype=np.uint8)
_NIBBLE_SHIFTS = np.arange(28, -1, -4, dtype=np.uint32)  # most significant nibble first
_HEX_VALUE = np.full(256, 255, dtype=np.uint8)  # ASCII code -> nibble value, 255 = invalid
_HEX_VALUE[np.frombuffer(b"0123456789", dtype=np.uint8)] = np.arange(10, dtype=np.uint8)
_HEX_VALUE[np.frombuffer(b"abcdef", dtype=np.uint8)] = np.arange(10, 16, dtype=np.uint8)
_HEX_VALUE[np.frombuffer(b"ABCDEF", dtype=np.uint8)] = np.arange(10, 16, dtype=np.uint8)


def _rotl32(x: np.ndarray, r: int) -> np.ndarray:
    """Rotate uint32 lanes left by ``r`` bits."""
    return (x << np.uint32(r)) | (x >> np.uint32(32 - r))


def _mix_block(k: np.ndarray) -> np.ndarray:
    """MurmurHash3 per-block scramble of uint32 lanes (``k *= c1; rotl 15; k *= c2``)."""
    return _rotl32(k * _C1, 15) * _C2


def murmurhash3_32(names: Sequence[str]) -> np.ndarray:
    """MurmurHash3_x86_32 (seed 0) of the UTF-8 bytes of each name.

    The names are packed into a zero-padded ``(n, 4 * (max_blocks + 1))`` byte
    matrix and hashed column by column (one numpy step per 4-byte block, over every
    name still that long), so the cost is proportional to the total byte count.

    Parameters
    ----------
    names : sequence of str, length n
        Object or layer names; any Unicode, NUL characters included.

    Returns
    -------
    hashes : (n,) uint32
        The 32-bit hashes, e.g. ``"hello"`` → ``0x248bfa47``.
    """
    names = list(names)
    bad = [type(name).__name__ for name in names if not isinstance(name, str)]
    if bad:
        raise TypeError(f"murmurhash3_32 needs str names, got {bad[0]}")
    n = len(names)
    if n == 0:
        return np.zeros(0, dtype=np.uint32)
    encoded = [name.encode("utf-8") for name in names]
    lengths = np.fromiter((len(b) for b in encoded), dtype=np.int64, count=n)
    nblocks = lengths // 4
    # Longest names first: block column j only touches rows [0, count(nblocks > j)).
    order = np.argsort(-nblocks, kind="stable")
    lengths_sorted = lengths[order]
    nblocks_sorted = nblocks[order]
    width = 4 * (int(nblocks_sorted[0]) + 1)  # one spare word holds every tail
    flat = np.frombuffer(b"".join(encoded[i] for i in order), dtype=np.uint8)
    # Scatter byte k of name i to flat position i * width + k of a zero matrix.
    starts = np.cumsum(lengths_sorted) - lengths_sorted
    padded = np.zeros(n * width, dtype=np.uint8)
    padded[np.repeat(np.arange(n) * width - starts, lengths_sorted) + np.arange(flat.size)] = flat
    padded = padded.reshape(n, width)
    words = padded.view("<u4").astype(np.uint32)  # (n, width / 4) little-endian blocks

    h = np.zeros(n, dtype=np.uint32)
    max_blocks = int(nblocks_sorted[0])
    # rows_active[j] = number of names with more than j full blocks (a prefix, longest first)
    rows_active = np.searchsorted(-nblocks_sorted, -np.arange(max_blocks), side="left")
    for j in range(max_blocks):  # loop over 4-byte block columns, vectorised over names
        rows = int(rows_active[j])
        hj = h[:rows] ^ _mix_block(words[:rows, j])
        h[:rows] = _rotl32(hj, 13) * _M + _N
    # Tail: the 0-3 bytes after the last block; padding is zero, so the word at
    # column nblocks is exactly tail[0] | tail[1] << 8 | tail[2] << 16, and an empty
    # tail scrambles to 0, which leaves h unchanged as the reference code does.
    tail = words[np.arange(n), nblocks_sorted]
    h ^= _mix_block(tail)
    h ^= lengths_sorted.astype(np.uint32)
    # Finalisation mix (fmix32).
    h ^= h >> np.uint32(16)
    h *= _F1
    h ^= h >> np.uint32(13)
    h *= _F2
    h ^= h >> np.uint32(16)
    hashes = np.zeros(n, dtype=np.uint32)
    hashes[order] = h
    return hashes


def hash_to_float(hashes: np.ndarray) -> np.ndarray:
    """Cryptomatte ``uint32_to_float32`` conversion of hashes to IDs.

    If a hash's exponent bits ``(h >> 23) & 255`` are 0 or 255, bit 23 is toggled
    (0 → 1, 255 → 254), so no ID is zero, denormal, infinite or NaN.

    Parameters
    ----------
    hashes : (...) uint32 array or int
        MurmurHash3 values.

    Returns
    -------
    ids : (...) float32
        Float IDs of the same shape; their bits are the fixed hashes.
    """
    h = np.asarray(hashes, dtype=np.uint32, order="C")
    exponent = (h >> np.uint32(23)) & np.uint32(0xFF)
    fix = (exponent == 0) | (exponent == 0xFF)
    bits = h ^ (fix.astype(np.uint32) << np.uint32(23))
    return bits.view(np.float32)


def float_to_hex(ids: np.ndarray) -> np.ndarray:
    """Manifest spelling of IDs: 8 lowercase hex digits of the float32 bits.

    Parameters
    ----------
    ids : (...) float32 array or float
        Cryptomatte IDs (other float dtypes are rounded to float32 first).

    Returns
    -------
    hexes : (...) <U8 str array
        E.g. ``6.07056271e-17`` → ``"248bfa47"``.
    """
    values = np.asarray(ids, dtype=np.float32, order="C")
    bits = values.view(np.uint32)
    nibbles = (bits[..., None] >> _NIBBLE_SHIFTS) & np.uint32(0xF)
    ascii_digits = np.ascontiguousarray(_HEX_DIGITS[nibbles])  # (..., 8) uint8
    return ascii_digits.view("S8")[..., 0].astype("<U8")


def hex_to_float(hexes: Sequence[str] | np.ndarray) -> np.ndarray:
    """Parse manifest hex strings (8 hex digits of the float bits) into float32 IDs.

    Parameters
    ----------
    hexes : (n,) sequence of str
        Manifest values such as ``"248bfa47"`` (upper case accepted).

    Returns
    -------
    ids : (n,) float32
        The IDs whose bits the strings spell.

    Raises
    ------
    DecodeError
        If a value is not exactly 8 hex digits.
    """
    text = np.asarray(hexes, dtype=str).ravel()
    if text.size == 0:
        return np.zeros(0, dtype=np.float32)
    lengths = np.strings.str_len(text)
    if np.any(lengths != 8):
        bad = text[np.flatnonzero(lengths != 8)[0]]
        raise DecodeError(f"Cryptomatte manifest value {bad!r} is not 8 hex digits")
    try:
        raw = text.astype("S8")
    except UnicodeEncodeError as exc:
        raise DecodeError(f"Cryptomatte manifest value is not 8 hex digits: {exc.object!r}") from exc
    digits = _HEX_VALUE[raw.view(np.uint8).reshape(-1, 8)]
    invalid = np.any(digits == 255, axis=1)
    if np.any(invalid):
        raise DecodeError(
            f"Cryptomatte manifest value {text[np.flatnonzero(invalid)[0]]!r} is not 8 hex digits"
        )
    bits = np.bitwise_or.reduce(digits.astype(np.uint32) << _NIBBLE_SHIFTS, axis=1)
    return bits.astype(np.uint32).view(np.float32)


def id_float(names: Sequence[str]) -> np.ndarray:
    """Cryptomatte float IDs of names (hash, then exponent fix).

    Parameters
    ----------
    names : sequence of str, length n

    Returns
    -------
    ids : (n,) float32
    """
    return hash_to_float(murmurhash3_32(names))


def manifest(names: Sequence[str]) -> dict[str, str]:
    """Cryptomatte manifest ``{name: 8 lowercase hex digits of the ID}``.

    Parameters
    ----------
    names : sequence of str
        Repeated names appear once. Colliding IDs are not merged: each name keeps
        its own entry (check :func:`collisions`).

    Returns
    -------
    manifest : dict[str, str]
    """
    unique_names = list(dict.fromkeys(names))
    return dict(zip(unique_names, float_to_hex(id_float(unique_names)).tolist(), strict=True))


def collisions(names: Sequence[str]) -> list[tuple[str, str]]:
    """Pairs of distinct names whose float IDs are equal.

    Two names collide when their fixed float bits match (which includes hashes
    that differ only in bit 23 when one exponent was 0 or 255).

    Parameters
    ----------
    names : sequence of str
        Repeated occurrences of one name are not collisions.

    Returns
    -------
    pairs : list of (str, str)
        Every colliding pair once, in order of first appearance.
    """
    unique_names = list(dict.fromkeys(names))
    if len(unique_names) < 2:
        return []
    bits = id_float(unique_names).view(np.uint32)
    _, inverse, counts = np.unique(bits, return_inverse=True, return_counts=True)
    shared = counts[inverse] > 1
    if not np.any(shared):
        return []
    members = np.flatnonzero(shared)
    members = members[np.argsort(inverse[members], kind="stable")]
    groups = np.split(members, np.flatnonzero(np.diff(inverse[members])) + 1)
    groups.sort(key=lambda g: int(g[0]))
    pairs: list[tuple[str, str]] = []
    for group in groups:  # loop over collision groups, a handful at most
        for a in range(len(group)):
            pairs.extend((unique_names[group[a]], unique_names[group[b]]) for b in range(a + 1, len(group)))
    return pairs


def layer_key(layer_name: str) -> str:
    """Header key of a layer: the first 7 hex digits of its name's MurmurHash3.

    Parameters
    ----------
    layer_name : str
        E.g. ``"crypto_object"`` → ``"f834d0a"``.

    Returns
    -------
    key : str
        7 lowercase hex digits, used as ``cryptomatte/<key>/...``.
    """
    return f"{int(murmurhash3_32([layer_name])[0]):08x}"[:7]


def _check_rank_arrays(ids: np.ndarray, coverage: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ids = np.asarray(ids)
    coverage = np.asarray(coverage)
    if ids.ndim != 3 or ids.shape != coverage.shape:
        raise DecodeError(
            f"Cryptomatte ids and coverage must both be (h, w, ranks), got {ids.shape} and {coverage.shape}"
        )
    if ids.dtype != np.float32:
        raise DecodeError(f"Cryptomatte ids must be float32, got {ids.dtype}")
    return np.ascontiguousarray(ids), coverage


def matte(ids: np.ndarray, coverage: np.ndarray, id_value: float | np.floating) -> np.ndarray:
    """Matte of one ID: its coverage summed over every rank (ranks need not be sorted).

    Parameters
    ----------
    ids : (h, w, ranks) float32
    coverage : (h, w, ranks) float
    id_value : float32
        The object's ID (:func:`id_float` or the manifest).

    Returns
    -------
    matte : (h, w) float32
    """
    ids, coverage = _check_rank_arrays(ids, coverage)
    target = np.float32(id_value).view(np.uint32)
    hit = ids.view(np.uint32) == target
    return np.where(hit, coverage, 0).sum(axis=-1, dtype=np.float64).astype(np.float32)


def decode_layers(ids: np.ndarray, coverage: np.ndarray, id_values: np.ndarray) -> np.ndarray:
    """Dense mattes of many IDs at once.

    Parameters
    ----------
    ids : (h, w, ranks) float32
    coverage : (h, w, ranks) float
    id_values : (k,) float32
        IDs wanted (repeats allowed); the output has ``k * h * w`` floats.

    Returns
    -------
    mattes : (k, h, w) float32
        ``mattes[i]`` equals ``matte(ids, coverage, id_values[i])``.
    """
    ids, coverage = _check_rank_arrays(ids, coverage)
    wanted = np.ascontiguousarray(id_values, dtype=np.float32).ravel()
    h, w = ids.shape[:2]
    num_pixels = h * w
    mattes = np.zeros((wanted.size, num_pixels), dtype=np.float32)
    if wanted.size == 0 or num_pixels == 0:
        return mattes.reshape(wanted.size, h, w)
    # Sparse first: every (wanted ID, pixel) pair some rank holds, its coverage summed over ranks.
    unique_wanted, first, repeat_of = np.unique(wanted.view(np.uint32), return_index=True, return_inverse=True)
    flat_bits = ids.reshape(num_pixels, -1).view(np.uint32)
    slot = np.minimum(np.searchsorted(unique_wanted, flat_bits), unique_wanted.size - 1)
    hit = unique_wanted[slot] == flat_bits
    pixel = np.broadcast_to(np.arange(num_pixels, dtype=np.int64)[:, None], flat_bits.shape)[hit]
    key = slot[hit].astype(np.int64) * num_pixels + pixel
    unique_key, inverse = np.unique(key, return_inverse=True)
    summed = np.bincount(inverse, weights=coverage.reshape(num_pixels, -1)[hit].astype(np.float64))
    mattes[first[unique_key // num_pixels], unique_key % num_pixels] = summed.astype(np.float32)
    # Repeated wanted values share the first occurrence's row.
    return mattes[first[repeat_of]].reshape(wanted.size, h, w)
