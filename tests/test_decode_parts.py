"""Units of the decode package, one section per module (end-to-end decoding is in test_decode.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semantics_cli.errors import DecodeError
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.io import cryptomatte, cryptomatte_layers, exr
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode import pairs
from semantics_cli.pipeline.decode.attribute import attribute_crypto
from semantics_cli.pipeline.decode.codes import codes_from_samples, lookup_codes
from semantics_cli.pipeline.decode.files import default_index_path
from semantics_cli.pipeline.decode.read import MaskImage, read_mask
from semantics_cli.pipeline.decode.verify import filter_spill
from semantics_cli.pipeline.semantics.model import SourceInfo


# ----------------------- codes: exact codes from samples, codes to table rows
@pytest.mark.parametrize("bits", [4, 8])
def test_codes_from_8_bit_samples_are_exact(bits):
    codes = np.arange(2**bits, dtype=np.uint64)
    stored = np.rint(codes / (2**bits - 1) * 255).astype(np.uint8)  # what an 8-bit writer stores
    got, invalid = codes_from_samples(np.repeat(stored[:, None, None], 3, axis=2), bits, "x")
    assert invalid is None and (got[:, 0, 0] == codes).all()


@pytest.mark.parametrize(("dtype", "bits"), [(np.float32, 24), (np.float16, 11), (np.uint16, 12), (np.uint32, 32)])
def test_codes_from_samples_at_the_limit(dtype, bits):
    rng = np.random.default_rng(bits)
    codes = rng.integers(0, 2**bits, size=(50, 1, 3), dtype=np.uint64)
    codes[0, 0] = [0, 2**bits - 1, 1]
    if np.dtype(dtype).kind == "f":
        stored = (codes.astype(np.float64) / (2**bits - 1)).astype(dtype)
    else:
        top = np.iinfo(dtype).max
        stored = np.rint(codes.astype(np.float64) / (2**bits - 1) * top).astype(dtype)
    got, _ = codes_from_samples(stored, bits, "x")
    assert (got == codes).all()
    with pytest.raises(DecodeError, match=f"holds masks of at most {bits if np.dtype(dtype).kind == 'f' else np.dtype(dtype).itemsize * 8} bits"):
        codes_from_samples(stored, bits + 4 if np.dtype(dtype).kind == "f" else np.dtype(dtype).itemsize * 8 + 4, "x")


def test_codes_from_float_samples_flag_non_codes():
    v = np.array([[[0.5, 0.0, 1.0], [np.nan, 0.0, 0.0], [1.5, 0, 0], [-0.2, 0, 0]]], dtype=np.float32)
    _, invalid = codes_from_samples(v, 8, "x")
    assert invalid.tolist() == [[False, True, True, True]]


def test_lookup_codes_is_exact_with_crowded_slots():
    rng = np.random.default_rng(3)
    table = np.unique(rng.integers(0, 2**64, size=(5000, 3), dtype=np.uint64), axis=0)
    pick = rng.integers(0, table.shape[0], size=20000)
    codes = table[pick].copy()
    codes[::7, 1] ^= np.uint64(1 << 40)  # these are (almost surely) no table row
    got = lookup_codes(codes, table)
    brute = {tuple(row): i for i, row in enumerate(table.tolist())}
    expect = np.array([brute.get(tuple(c), -1) for c in codes.tolist()])  # test-side reference
    assert (got == expect).all() and (got[1::7] >= 0).all() and (got[::7] == -1).mean() > 0.99


# -------------------------------------------------- read: mask words from EXR
def test_64_bit_mask_words_read_back_exactly(tmp_path):
    codes = np.array([[[2**64 - 1, 2**63 + 5, 1], [0, 2**53 + 1, 2**40]]], dtype=np.uint64)
    part = exr.ExrPart(aovs.PART_MASK, aovs.mask_channels(64), aovs.split_words(codes, 64), "uint", {})
    exr.write_exr(tmp_path / "m.exr", [part])
    img = read_mask(tmp_path / "m.exr", 64)
    assert img.codes.dtype == np.uint64 and (img.codes == codes).all() and img.ids is None


# -------------------------- attribute: Cryptomatte coverage summed over ranks
def test_cryptomatte_attribution_sums_ranks():
    ids = cryptomatte.id_float(["/a", "/b", "/c"])
    layer = cryptomatte_layers.CryptoLayer("L", "k", np.zeros((2, 8, 4), np.float32), np.zeros((2, 8, 4), np.float32), {}, ("R",), "p")
    # pixel 0: /a 0.3 + 0.3 (two ranks) beats /b 0.4; pixel 1: /b wins; pixel 2: the background (0.0) wins
    layer.ids[0, 0] = [ids[1], ids[0], ids[0], 0]
    layer.coverage[0, 0] = [0.4, 0.3, 0.3, 0]
    layer.ids[0, 1] = [ids[1], ids[2], 0, 0]
    layer.coverage[0, 1] = [0.7, 0.3, 0, 0]
    layer.ids[0, 2] = [0, ids[2], 0, 0]
    layer.coverage[0, 2] = [0.6, 0.4, 0, 0]
    img = MaskImage(8, 2, None, None, None, None, None, layer, {}, SourceInfo("cryptomatte", ""))
    att = attribute_crypto(img, ids.view(np.uint32), ("/a", "/b", "/c"), BlockGrid(4, "seed", 8, 2))
    assert att.object_of_pixel[:3].tolist() == [0, 1, -1] and (att.object_of_pixel[3:] == -1).all()
    # per block: summed mattes / block pixels (block 0 is pixel 0, block 1 pixel 1, ...)
    assert att.crypto_keys.tolist() == [0 * 3 + 0, 0 * 3 + 1, 1 * 3 + 1, 1 * 3 + 2, 2 * 3 + 2]
    assert np.allclose(att.crypto_sums, [0.6, 0.4, 0.7, 0.3, 0.4])


# ------------------------------------------ pairs: (block, object) reductions
def test_pair_reduce_dense_and_sorted_paths_agree(monkeypatch):
    rng = np.random.default_rng(9)
    k, nb, n = 7, 50, 5000
    block = rng.integers(0, nb, n)
    obj = rng.choice([0, 2, 5], n)
    w = rng.random(n)
    z = rng.random(n)
    dense = pairs.pair_reduce(block, obj, k, nb, weights=w, mins=z)
    monkeypatch.setattr(pairs, "DENSE_PAIRS", 1)
    sparse = pairs.pair_reduce(block, obj, k, nb, weights=w, mins=z)
    keys = np.unique(block * k + obj)
    assert (dense[0] == keys).all() and (sparse[0] == keys).all()
    for a, b in zip(dense[1:], sparse[1:], strict=True):
        assert np.allclose(a, b)
    first = keys[0]
    here = block * k + obj == first
    assert dense[1][0] == here.sum() and np.isclose(dense[2][0], w[here].sum()) and dense[3][0] == z[here].min()


# ------------------------------------------- verify: Cryptomatte filter spill
def test_filter_spill_only_excuses_pixels_near_claimed_blocks():
    grid = BlockGrid(8, "seed", 160, 80)  # 16 x 8 blocks of 10 x 10 px
    codes = grid.encode_blocks([0]).reshape(1, 3)  # object 0 claims block (0, 0) only
    obj = np.full((80, 160), -1, np.int64)
    obj[0:10, 0:12] = 0  # spills 2 px into block (0, 1)
    obj[0:3, 40] = 0  # a far pixel: a real miss
    spill = filter_spill(grid, obj, pairs.claimed_keys(grid, codes), 1, reach=2).reshape(80, 160)
    assert spill[0:10, 10:12].all() and not spill[0:10, 0:10].any()
    assert not spill[0:3, 40].any()


# --------------------------------------------------- sequence: the index path
def test_default_index_path():
    assert default_index_path("out/sem/table.####.json") == Path("out/sem/table.index.jsonl")
    assert default_index_path("out/f%04d.json") == Path("out/f.index.jsonl")
    assert default_index_path("####.json") == Path("semantics.index.jsonl")
