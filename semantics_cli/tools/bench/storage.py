"""Section ``storage``: the largest N each mask storage round-trips exactly, found by trying.

Every n = 1..64 is written to and read back from real files (EXR UINT, FLOAT,
HALF; PNG 8 and 16 bit) as decode reads them; the measured limit is compared
with the one :mod:`semantics_cli.pipeline.decode` enforces (baseline: the UINT
mask part).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from semantics_cli.errors import DecodeError
from semantics_cli.io import exr, images
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode import codes_from_samples
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, pareto_mask

TITLE = "Mask storage: the largest N that round-trips exactly, found by trying (issue 5 §1)"


def _random_codes(rng: np.random.Generator, n: int, size: int) -> np.ndarray:
    """(size, size, 3) uint64 codes of ``n`` bits: edge values, single bits, then random words."""
    full = (1 << n) - 1
    flat = rng.integers(0, 1 << n, size=size * size * 3, dtype=np.uint64, endpoint=False) if n < 64 else \
        rng.integers(0, np.iinfo(np.uint64).max, size=size * size * 3, dtype=np.uint64, endpoint=True)
    special = [0, 1, full, full - 1, 1 << (n - 1), full >> 1] + [1 << b for b in range(n)]
    special = np.array(special, dtype=np.uint64)
    m = min(special.size, flat.size)
    flat[:m] = special[:m]
    return flat.reshape(size, size, 3)


def _decode_unit(values: np.ndarray, n: int) -> np.ndarray:
    """rint(v * (2^n - 1)) in float64 -> uint64, saturating where it leaves the uint64 range."""
    scaled = np.rint(values.astype(np.float64) * float((1 << n) - 1))
    ok = np.isfinite(scaled) & (scaled >= 0) & (scaled < 2.0**64)
    out = np.full(values.shape, np.iinfo(np.uint64).max, dtype=np.uint64)
    out[ok] = scaled[ok].astype(np.uint64)
    return out


def _storage_round_trip(kind: str, codes: np.ndarray, n: int, path: Path) -> tuple[np.ndarray, int]:
    """Write ``codes`` in one storage, read it back as decode does; returns (decoded, file bytes)."""
    full = float((1 << n) - 1)
    unit = codes.astype(np.float64) / full
    if kind == "EXR UINT":
        part = exr.ExrPart(aovs.PART_MASK, aovs.mask_channels(n), aovs.split_words(codes, n), "uint")
        exr.write_exr(path, [part])
        back = exr.read_exr(path)[aovs.PART_MASK].select(aovs.mask_channels(n))  # by name: EXR sorts channels
        out = aovs.join_words(back, n)
    elif kind in ("EXR FLOAT", "EXR HALF"):
        dtype, storage = (np.float32, "float") if kind == "EXR FLOAT" else (np.float16, "half")
        part = exr.ExrPart(aovs.PART_AUX, aovs.PREVIEW_CHANNELS, unit.astype(dtype), storage)
        exr.write_exr(path, [part])
        back = exr.read_exr(path)[aovs.PART_AUX].select(aovs.PREVIEW_CHANNELS)
        out = _decode_unit(back, n)
    else:  # PNG 8 / PNG 16
        dtype = np.uint8 if kind == "PNG 8-bit" else np.uint16
        top = float(np.iinfo(dtype).max)
        images.write_png(path, np.rint(unit * top).astype(dtype))
        back, _ = images.read_image_any(path)
        out = _decode_unit(back[..., :3].astype(np.float64) / top, n)
    return out, path.stat().st_size


def _decode_accepts(kind: str, n: int) -> bool:
    """Does semantics_cli.pipeline.decode accept this storage for n bits (its declared limit)?"""
    if kind == "EXR UINT":
        return True  # the UINT part holds 64 bits in two words (aovs.mask_words)
    dtype = {"EXR FLOAT": np.float32, "EXR HALF": np.float16, "PNG 8-bit": np.uint8, "PNG 16-bit": np.uint16}[kind]
    try:
        codes_from_samples(np.zeros((1, 1, 3), dtype=dtype), n, kind)
    except DecodeError:
        return False
    return True


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the storage limits into ``sec`` (see the module docstring)."""
    p = ctx.plan
    work = ctx.dir("storage")
    rng = np.random.default_rng(ctx.cfg.seed)
    kinds = (("EXR UINT", "exr"), ("EXR FLOAT", "exr"), ("EXR HALF", "exr"), ("PNG 8-bit", "png"), ("PNG 16-bit", "png"))
    table = Table(
        f"Largest N that round-trips exactly ({p.storage_size}×{p.storage_size} px × 3 random codes per n, "
        f"every n = 1..64 tried; baseline: EXR UINT)",
        ["storage", "largest exact N (multiple of 4)", "largest exact n (any)", "first failing N", "wrong codes there",
         "bytes/px at largest N", "decode accepts up to N", "agrees", "Pareto"],
    )
    points = []
    for kind, ext in kinds:  # loop over storages
        exact_ns, wrong_of, size_at = [], {}, {}
        for n in p.storage_bits:  # loop over bit counts (every n, not only the codec's multiples of 4)
            codes = _random_codes(rng, n, p.storage_size)
            out, nbytes = _storage_round_trip(kind, codes, n, work / f"{kind.replace(' ', '_')}.n{n}.{ext}")
            wrong_of[n] = float(np.mean(out != codes))
            ctx.record("storage", kind, f"wrong_fraction_n{n}", wrong_of[n], "")
            size_at[n] = nbytes
            if wrong_of[n] == 0.0:
                exact_ns.append(n)
        valid = [n for n in exact_ns if n % 4 == 0]  # the codec's N
        largest = max(valid) if valid else None
        largest_any = max(exact_ns) if exact_ns else None
        fails4 = [n for n in p.storage_bits if n % 4 == 0 and wrong_of[n] > 0]
        first_fail = fails4[0] if fails4 else None
        contiguous = largest_any is not None and exact_ns == [b for b in p.storage_bits if b <= largest_any]
        accepts = [n for n in p.storage_bits if n % 4 == 0 and _decode_accepts(kind, n)]
        limit = max(accepts) if accepts else None
        agrees = limit == largest
        ctx.record("storage", kind, "largest_exact_bits", largest, "bits")
        ctx.record("storage", kind, "largest_exact_bits_any_n", largest_any, "bits")
        ctx.record("storage", kind, "first_failing_bits", first_fail, "bits")
        ctx.record("storage", kind, "decode_accepts_up_to_bits", limit, "bits")
        ctx.record("storage", kind, "decode_limit_agrees", agrees, "")
        bpp = size_at[largest] / (p.storage_size**2) if largest else None
        ctx.record("storage", kind, "bytes_per_pixel_at_largest", bpp, "B")
        if not contiguous and largest_any is not None:
            sec.notes.append(f"{kind}: exact for n = {exact_ns}, not every n up to {largest_any}")
        points.append((bpp if bpp is not None else float("nan"), float(largest or 0)))
        table.rows.append([
            kind, str(largest) if largest else "none", str(largest_any) if largest_any else "none",
            str(first_fail) if first_fail else "— (all exact)",
            f"{100 * wrong_of[first_fail]:.1f}%" if first_fail else "—", fmt(bpp),
            str(limit) if limit else "none", "yes" if agrees else "**no**", "",
        ])  # fmt: skip
    front = pareto_mask(np.array(points), (True, False))
    for row, opt in zip(table.rows, front, strict=True):
        row[-1] = "★" if opt else ""
    table.notes += [
        "Written with semantics_cli.io (exr.write_exr / images.write_png, zip compression), read back with read_exr / "
        "read_image_any as decode does; float and PNG storages hold the paper's shader colour code/(2^N−1) "
        "(PNG: rounded to the 8/16-bit range) and decode as rint(v·(2^N−1)); UINT holds the code itself, two "
        "32-bit words per channel above N = 32.",
        "Codes per N: 0, 1, 2^N−1, 2^N−2, 2^(N−1), every single bit, then uniform random N-bit words.",
        "'decode accepts' = the limit semantics_cli.pipeline.decode enforces before decoding (codes_from_samples); "
        "'agrees' = it equals the measured largest exact N.",
        "★ = Pareto-optimal in (bytes/px ↓, largest exact N ↑); bytes/px of random codes (a worst case for compression).",
    ]
    sec.tables.append(table)
    sec.plot = {
        "file": "storage.png", "title": "Mask storage: size vs the largest exact N",
        "xlabel": "bytes per pixel (random codes, at the largest exact N)", "ylabel": "largest exact N (bits)",
        "xlog": False, "ylog": False,
        "series": [{"label": "storages", "x": [pt[0] for pt in points], "y": [pt[1] for pt in points],
                    "names": [k for k, _ in kinds], "pareto": [bool(v) for v in front]}],
    }  # fmt: skip

