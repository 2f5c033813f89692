"""Cryptomatte 1.2.0 in numpy: object IDs, manifests, per-pixel ranks and mattes.

An object's ID is the MurmurHash3_x86_32 (seed 0) of the UTF-8 bytes of its name,
turned into a float32 whose exponent is never 0 or 255 (so no denormal, inf, NaN or
zero: ``0.0`` means "no object"). A Cryptomatte layer stores, per pixel, the IDs of
the ``ranks`` objects that cover it most and their coverage (filter weight ×
opacity summed per ID and divided by the pixel's total weight), two ranks per RGBA
layer ``{name}00``, ``{name}01``, ….

This module is pure numpy; file I/O lives in :mod:`semantics_cli.io.exr`. Nothing here
loops over pixels, samples or names: hashing runs column-wise over all names at
once, accumulation and ranking use sorts, ``np.unique`` and ``np.bincount``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from semantics_cli.errors import DecodeError, RenderError

__all__ = [
    "CryptoAccumulator",
    "accumulate_ranks",
    "collisions",
    "decode_layers",
    "decode_sparse",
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

_ID_MASK = np.uint64(0xFFFFFFFF)
_PIXEL_SHIFT = np.uint64(32)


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


class CryptoAccumulator:
    """Per-(pixel, ID) coverage sums over several sample passes.

    Each :meth:`add` merges the pass into a sorted table of distinct
    ``(pixel, ID)`` keys, so memory is bounded by the number of distinct pairs
    (plus one pass), not by the number of samples. :meth:`finish` can be called
    at any time, any number of times.

    Parameters
    ----------
    num_pixels : int
        Number of pixels (``height * width``); pixel indices are row-major.
    """

    def __init__(self, num_pixels: int) -> None:
        if not 0 < int(num_pixels) < 2**32:
            raise RenderError(f"Cryptomatte accumulator needs 1 to 2**32 - 1 pixels, got {num_pixels}")
        self.num_pixels = int(num_pixels)
        self._total = np.zeros(self.num_pixels, dtype=np.float64)  # all weight, background included
        self._keys = np.zeros(0, dtype=np.uint64)  # pixel << 32 | ID bits, sorted, unique
        self._sums = np.zeros(0, dtype=np.float64)  # summed weight per key

    @property
    def num_pairs(self) -> int:
        """Number of distinct (pixel, object ID) pairs held."""
        return int(self._keys.size)

    def add(self, pixel_index: np.ndarray, ids: np.ndarray, weights: np.ndarray) -> None:
        """Add one pass of samples.

        Parameters
        ----------
        pixel_index : (s,) int
            Row-major pixel of each sample; repeats are summed.
        ids : (s,) float32
            Object ID of each sample; ``0.0`` is the background: it adds to the
            pixel's total weight but never takes a rank.
        weights : (s,) float
            Non-negative sample weight (filter weight × opacity × transmittance).
        """
        pixel = np.asarray(pixel_index)
        ids = np.asarray(ids)
        weights = np.asarray(weights, dtype=np.float64)
        if pixel.ndim != 1 or ids.shape != pixel.shape or weights.shape != pixel.shape:
            raise RenderError(
                f"Cryptomatte samples need equal 1-D arrays, got pixel_index {pixel.shape}, "
                f"ids {ids.shape}, weights {weights.shape}"
            )
        if ids.dtype != np.float32:
            raise RenderError(f"Cryptomatte sample ids must be float32 (from id_float), got {ids.dtype}")
        if pixel.size == 0:
            return
        if not np.issubdtype(pixel.dtype, np.integer):
            raise RenderError(f"Cryptomatte pixel_index must be integers, got {pixel.dtype}")
        if pixel.min() < 0 or pixel.max() >= self.num_pixels:
            raise RenderError(
                f"Cryptomatte pixel_index out of range [0, {self.num_pixels}): {pixel.min()}..{pixel.max()}"
            )
        if not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise RenderError("Cryptomatte sample weights must be finite and non-negative")
        pixel = pixel.astype(np.int64)
        self._total += np.bincount(pixel, weights=weights, minlength=self.num_pixels)
        foreground = ids != 0  # +0.0 and -0.0 are "no object"
        keys = (pixel[foreground].astype(np.uint64) << _PIXEL_SHIFT) | np.ascontiguousarray(
            ids[foreground]
        ).view(np.uint32).astype(np.uint64)
        self._keys, self._sums = _merge_keys(
            np.concatenate((self._keys, keys)), np.concatenate((self._sums, weights[foreground]))
        )

    def finish(self, ranks: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """Top-``ranks`` IDs and coverages per pixel.

        Parameters
        ----------
        ranks : int
            Ranks kept per pixel (6 = three RGBA layers).

        Returns
        -------
        ids : (num_pixels, ranks) float32
            IDs by decreasing coverage (ties: ascending ID bits); 0.0 where a
            pixel has fewer objects.
        coverage : (num_pixels, ranks) float32
            Coverage in [0, 1], each ID's weight over the pixel's total weight
            (background included, so a row sums to at most 1).
        """
        if int(ranks) < 1:
            raise RenderError(f"Cryptomatte needs at least 1 rank, got {ranks}")
        ranks = int(ranks)
        pixel = (self._keys >> _PIXEL_SHIFT).astype(np.int64)
        bits = (self._keys & _ID_MASK).astype(np.uint32)
        total = self._total[pixel]
        coverage64 = np.zeros(self._sums.size, dtype=np.float64)
        np.divide(self._sums, total, out=coverage64, where=total > 0)
        coverage = coverage64.astype(np.float32)  # rank on the values that will be stored
        # Rank within each pixel: pixel ascending, then stored coverage descending (the bits
        # of a non-negative float32 grow with its value, so invert them), then ID bits
        # ascending: keys are sorted by (pixel, ID bits) already and the sort is stable.
        rank_key = (pixel.astype(np.uint64) << _PIXEL_SHIFT) | (
            np.uint32(0xFFFFFFFF) - coverage.view(np.uint32)
        ).astype(np.uint64)
        order = np.argsort(rank_key, kind="stable")
        pixel_sorted = pixel[order]
        position = np.arange(order.size)
        run_start = np.ones(order.size, dtype=bool)
        run_start[1:] = pixel_sorted[1:] != pixel_sorted[:-1]
        rank = position - np.maximum.accumulate(np.where(run_start, position, 0))
        keep = rank < ranks
        out_ids = np.zeros((self.num_pixels, ranks), dtype=np.float32)
        out_coverage = np.zeros((self.num_pixels, ranks), dtype=np.float32)
        rows, cols = pixel_sorted[keep], rank[keep]
        out_ids[rows, cols] = bits[order][keep].view(np.float32)
        out_coverage[rows, cols] = coverage[order][keep]
        return out_ids, out_coverage


def _merge_keys(keys: np.ndarray, sums: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sort (pixel, ID) keys and add the sums of equal keys.

    Parameters
    ----------
    keys : (m,) uint64
        ``pixel << 32 | ID bits``; usually a few sorted runs (the table so far, then
        one pass in pixel order), which the stable sort (timsort/radix) merges fast.
    sums : (m,) float64

    Returns
    -------
    unique_keys : (u,) uint64
        Sorted, distinct.
    summed : (u,) float64
    """
    if keys.size == 0:
        return keys, sums
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    run_start = np.ones(sorted_keys.size, dtype=bool)
    run_start[1:] = sorted_keys[1:] != sorted_keys[:-1]
    starts = np.flatnonzero(run_start)
    return sorted_keys[starts], np.add.reduceat(sums[order], starts)


def accumulate_ranks(
    pixel_index: np.ndarray,
    ids: np.ndarray,
    weights: np.ndarray,
    num_pixels: int,
    ranks: int = 6,
) -> tuple[np.ndarray, np.ndarray]:
    """Cryptomatte ranks from one batch of samples (see :class:`CryptoAccumulator`).

    Parameters
    ----------
    pixel_index : (s,) int
        Row-major pixel of each sample; repeats are summed.
    ids : (s,) float32
        Object ID per sample, ``0.0`` for background (counted in the weight only).
    weights : (s,) float
        Non-negative filter weight × opacity per sample.
    num_pixels : int
        ``height * width``.
    ranks : int
        Ranks kept per pixel.

    Returns
    -------
    ids : (num_pixels, ranks) float32
        IDs by decreasing coverage, 0.0 where unused.
    coverage : (num_pixels, ranks) float32
        Normalised coverage; each row sums to at most 1.
    """
    accumulator = CryptoAccumulator(num_pixels)
    accumulator.add(pixel_index, ids, weights)
    return accumulator.finish(ranks)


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


def decode_sparse(
    ids: np.ndarray, coverage: np.ndarray, id_values: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coverage of many IDs at once, as sparse (ID, pixel, coverage) triples.

    Parameters
    ----------
    ids : (h, w, ranks) float32
    coverage : (h, w, ranks) float
    id_values : (k,) float32
        IDs wanted (repeats allowed).

    Returns
    -------
    value_index : (m,) int64
        Index into ``id_values`` (the first of equal values).
    pixel_index : (m,) int64
        Row-major pixel.
    coverage : (m,) float32
        Coverage summed over ranks; each (value, pixel) pair appears once.
    """
    ids, coverage = _check_rank_arrays(ids, coverage)
    wanted = np.ascontiguousarray(id_values, dtype=np.float32).ravel().view(np.uint32)
    num_pixels = ids.shape[0] * ids.shape[1]
    if wanted.size == 0 or num_pixels == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy(), np.zeros(0, dtype=np.float32)
    unique_wanted, first = np.unique(wanted, return_index=True)
    flat_bits = ids.reshape(num_pixels, -1).view(np.uint32)
    slot = np.minimum(np.searchsorted(unique_wanted, flat_bits), unique_wanted.size - 1)
    hit = unique_wanted[slot] == flat_bits
    pixel = np.broadcast_to(np.arange(num_pixels, dtype=np.int64)[:, None], flat_bits.shape)[hit]
    key = slot[hit].astype(np.int64) * num_pixels + pixel
    unique_key, inverse = np.unique(key, return_inverse=True)
    summed = np.bincount(inverse, weights=coverage.reshape(num_pixels, -1)[hit].astype(np.float64))
    return (
        first[unique_key // num_pixels].astype(np.int64),
        unique_key % num_pixels,
        summed.astype(np.float32),
    )


def decode_layers(ids: np.ndarray, coverage: np.ndarray, id_values: np.ndarray) -> np.ndarray:
    """Dense mattes of many IDs at once.

    Parameters
    ----------
    ids : (h, w, ranks) float32
    coverage : (h, w, ranks) float
    id_values : (k,) float32
        IDs wanted; the output has ``k * h * w`` floats, so for many IDs on large
        images prefer :func:`decode_sparse`.

    Returns
    -------
    mattes : (k, h, w) float32
        ``mattes[i]`` equals ``matte(ids, coverage, id_values[i])``.
    """
    ids, coverage = _check_rank_arrays(ids, coverage)
    wanted = np.ascontiguousarray(id_values, dtype=np.float32).ravel()
    h, w = ids.shape[:2]
    value_index, pixel_index, values = decode_sparse(ids, coverage, wanted)
    mattes = np.zeros((wanted.size, h * w), dtype=np.float32)
    mattes[value_index, pixel_index] = values
    # Repeated wanted values share the first occurrence's row.
    bits = wanted.view(np.uint32)
    _, first, inverse = np.unique(bits, return_index=True, return_inverse=True)
    mattes = mattes[first[inverse]]
    return mattes.reshape(wanted.size, h, w)
