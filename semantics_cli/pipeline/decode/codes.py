"""Mask codes: exact codes from stored shader-colour samples, and codes to table rows.

Owns the storage limits (which sample types hold n-bit codes exactly: unsigned
integers of b bits hold n <= b, FLOAT n <= 24, HALF n <= 11, DOUBLE n <= 53) and
the exact hashed lookup of pixel codes (or Cryptomatte IDs) in an object table.
"""

from __future__ import annotations

import math

import numpy as np

from semantics_cli.errors import DecodeError

#: Float storage -> largest n whose codes survive code / (2^n - 1) and rint(v * (2^n - 1))
FLOAT_LIMITS = {"float16": ("HALF", 11), "float32": ("FLOAT", 24), "float64": ("DOUBLE", 53)}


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
    if dt.kind == "f" and dt.name in FLOAT_LIMITS:
        _, limit = FLOAT_LIMITS[dt.name]
        if bits > limit:
            raise DecodeError(f"{where} holds masks of at most {limit} bits; this encoding uses {bits}")
        scaled = values.astype(np.float64) * float(full)
        ok = np.isfinite(scaled) & (scaled > -0.5) & (scaled < full + 0.5)
        codes = np.rint(np.where(ok, scaled, 0.0)).astype(np.uint64)
        invalid = ~np.all(ok, axis=-1)
        return codes, (invalid if invalid.any() else None)
    raise DecodeError(f"{where}: {dt.name} samples cannot hold mask codes (use unsigned integer or float storage)")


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

