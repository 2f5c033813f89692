"""Cryptomatte IDs, manifests, rank accumulation and mattes (pure numpy, no files)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semantics_cli.errors import DecodeError, RenderError
from semantics_cli.io import cryptomatte as cm

# Test vectors from the Cryptomatte 1.2.0 specification.
SPEC_VECTORS = [
    ("hello", 0x248BFA47, 6.07056271024e-17),
    ("cube", 0xD9682F08, -4.08461912519e15),
    ("sphere", 0x591E9A8D, 2.79018604383e15),
    ("plane", 0x2E2136B8, 3.66557617593e-11),
    ("torus", 0xF19C73FD, -1.54943624832e30),
]


def reference_murmur3_32(data: bytes) -> int:
    """Straight transcription of MurmurHash3_x86_32 (seed 0), one name at a time."""
    mask = 0xFFFFFFFF

    def rotl(x: int, r: int) -> int:
        return ((x << r) | (x >> (32 - r))) & mask

    h = 0
    body = len(data) // 4 * 4
    for i in range(0, body, 4):
        k = int.from_bytes(data[i : i + 4], "little")
        k = rotl((k * 0xCC9E2D51) & mask, 15) * 0x1B873593 & mask
        h = (rotl(h ^ k, 13) * 5 + 0xE6546B64) & mask
    tail = data[body:]
    if tail:
        k = int.from_bytes(tail, "little")
        h ^= rotl((k * 0xCC9E2D51) & mask, 15) * 0x1B873593 & mask
    h ^= len(data)
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & mask
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & mask
    return h ^ (h >> 16)


def reference_ranks(pixel, ids, weights, num_pixels, ranks):
    """Brute-force per-pixel dictionaries (loops are fine in a test reference)."""
    out_ids = np.zeros((num_pixels, ranks), np.float32)
    out_cov = np.zeros((num_pixels, ranks), np.float32)
    for p in range(num_pixels):
        total = 0.0
        per_id: dict[int, float] = {}
        for q, i, w in zip(pixel, ids, weights, strict=True):
            if q != p:
                continue
            total += w
            if i != 0:
                bits = int(np.float32(i).view(np.uint32))
                per_id[bits] = per_id.get(bits, 0.0) + w
        ranked = sorted(per_id.items(), key=lambda kv: (-np.float32(kv[1] / total), kv[0]))
        for r, (bits, w) in enumerate(ranked[:ranks]):
            out_ids[p, r] = np.uint32(bits).view(np.float32)
            out_cov[p, r] = w / total
    return out_ids, out_cov


# --- hashing -----------------------------------------------------------------------------------


def test_spec_test_vectors_hash_and_float():
    names = [n for n, _, _ in SPEC_VECTORS]
    hashes = cm.murmurhash3_32(names)
    assert hashes.dtype == np.uint32 and hashes.shape == (5,)
    assert hashes.tolist() == [h for _, h, _ in SPEC_VECTORS]
    ids = cm.id_float(names)
    assert ids.dtype == np.float32
    np.testing.assert_allclose(ids, [f for _, _, f in SPEC_VECTORS], rtol=1e-9)
    assert cm.float_to_hex(ids).tolist() == ["248bfa47", "d9682f08", "591e9a8d", "2e2136b8", "f19c73fd"]


def test_utf8_name_and_exponent_fix_vectors():
    assert int(cm.murmurhash3_32(["mädchen"])[0]) == 0x6A4E5613
    hashes = cm.murmurhash3_32(["obj45", "obj520"])
    assert hashes.tolist() == [0x00734D5C, 0x7FBB01ED]
    assert cm.float_to_hex(cm.id_float(["obj45", "obj520"])).tolist() == ["00f34d5c", "7f3b01ed"]


def test_vectorised_hash_matches_reference_on_awkward_names():
    rng = np.random.default_rng(7)
    names = [
        "",
        "a",
        "ab",
        "abc",
        "abcd",
        "abcde",
        "\x00",
        "a\x00",
        "\x00" * 9,
        "равнина" * 30,
        "🙂🙂",
        "x" * 1000,
    ]
    names += ["".join(chr(c) for c in rng.integers(0x20, 0x3000, rng.integers(0, 50))) for _ in range(300)]
    expected = [reference_murmur3_32(n.encode("utf-8")) for n in names]
    assert cm.murmurhash3_32(names).tolist() == expected
    assert cm.murmurhash3_32([]).shape == (0,)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.text(max_size=24), max_size=12))
def test_hash_matches_reference_property(names):
    assert cm.murmurhash3_32(names).tolist() == [reference_murmur3_32(n.encode("utf-8")) for n in names]


def test_hash_rejects_non_strings():
    with pytest.raises(TypeError, match="str names"):
        cm.murmurhash3_32(["ok", b"bytes"])


def test_hash_to_float_is_always_a_normal_nonzero_float():
    edge = np.array(
        [0, 1, 0x007FFFFF, 0x00800000, 0x7F800000, 0x7FFFFFFF, 0x80000000, 0xFF800000, 0xFFFFFFFF], np.uint32
    )
    rng = np.random.default_rng(0)
    hashes = np.concatenate([edge, rng.integers(0, 2**32, 100_000, dtype=np.uint64).astype(np.uint32)])
    ids = cm.hash_to_float(hashes)
    assert np.all(np.isfinite(ids)) and np.all(ids != 0)
    assert np.all(np.abs(ids) >= np.finfo(np.float32).tiny)
    exponent = (hashes >> 23) & 0xFF
    untouched = (exponent != 0) & (exponent != 255)
    np.testing.assert_array_equal(ids.view(np.uint32)[untouched], hashes[untouched])
    # Only bit 23 ever changes: 0 -> 1 and 255 -> 254.
    np.testing.assert_array_equal(
        ids.view(np.uint32) ^ hashes, np.where(untouched, 0, 1 << 23).astype(np.uint32)
    )


def test_hex_round_trip_and_rejects_bad_values():
    ids = cm.id_float([f"n{i}" for i in range(50)])
    hexes = cm.float_to_hex(ids)
    assert all(len(h) == 8 and h == h.lower() for h in hexes.tolist())
    np.testing.assert_array_equal(cm.hex_to_float(hexes).view(np.uint32), ids.view(np.uint32))
    assert cm.hex_to_float(["248BFA47"]).view(np.uint32)[0] == 0x248BFA47
    for bad in (["248bfa4"], ["248bfa477"], ["248bfa4g"], ["2ä8bfa47"]):
        with pytest.raises(DecodeError, match="8 hex digits"):
            cm.hex_to_float(bad)


def test_manifest_keeps_every_name_once():
    man = cm.manifest(["cube", "sphere", "cube"])
    assert man == {"cube": "d9682f08", "sphere": "591e9a8d"}


def test_collisions_reports_a_real_pair_by_name():
    # Found by hashing 300k names /World/obj_{i}; confirmed by the reference hash above.
    a, b = "/World/obj_10751", "/World/obj_96345"
    assert reference_murmur3_32(a.encode()) == reference_murmur3_32(b.encode()) == 0xC3635ED9
    names = ["/World/obj_1", a, "/World/obj_2", b, a]
    assert cm.collisions(names) == [(a, b)]
    man = cm.manifest(names)  # both names stay in the manifest: never merged
    assert man[a] == man[b] == "c3635ed9" and len(man) == 4
    assert cm.collisions([f"/World/obj_{i}" for i in range(10_000)]) == []
    assert cm.collisions(["x", "x", "x"]) == []


def test_exponent_fix_can_merge_two_hashes():
    # 0x00734d5c (exponent 0) and 0x00f34d5c (exponent 1) give the same float ID.
    ids = cm.hash_to_float(np.array([0x00734D5C, 0x00F34D5C], np.uint32))
    assert ids.view(np.uint32).tolist() == [0x00F34D5C, 0x00F34D5C]


def test_layer_key_matches_producers():
    # Keys found in the headers of the public sample files.
    assert cm.layer_key("crypto_asset") == "28322e9"
    assert cm.layer_key("crypto_material") == "bda530a"
    assert cm.layer_key("crypto_object") == "f834d0a"
    assert cm.layer_key("special_chars") == "fbb35e3"


# --- accumulation --------------------------------------------------------------------------------


def random_samples(rng, num_pixels, num_samples, num_objects):
    ids = np.concatenate([[0.0], cm.id_float([f"/obj{i}" for i in range(num_objects)])]).astype(np.float32)
    pixel = rng.integers(0, num_pixels, num_samples)
    sample_ids = ids[rng.integers(0, num_objects + 1, num_samples)]  # index 0 = background
    weights = rng.random(num_samples)
    return pixel, sample_ids, weights


def test_accumulate_ranks_matches_brute_force():
    rng = np.random.default_rng(3)
    pixel, ids, weights = random_samples(rng, 12, 400, 9)
    weights[::7] = 0.25  # equal weights -> coverage ties resolved by ID bits
    got_ids, got_cov = cm.accumulate_ranks(pixel, ids, weights, 12, ranks=4)
    ref_ids, ref_cov = reference_ranks(pixel, ids, weights, 12, 4)
    np.testing.assert_array_equal(got_ids.view(np.uint32), ref_ids.view(np.uint32))
    np.testing.assert_allclose(got_cov, ref_cov, rtol=1e-6, atol=1e-7)


def test_accumulate_ranks_duplicates_background_and_normalisation():
    a, b, c = cm.id_float(["a", "b", "c"])
    # pixel 0: a twice (0.3 + 0.3), b 0.2, background 0.2 ; pixel 2: only background ; pixel 3: c
    pixel = np.array([0, 0, 0, 0, 2, 3])
    ids = np.array([a, a, b, 0.0, 0.0, c], np.float32)
    weights = np.array([0.3, 0.3, 0.2, 0.2, 1.0, 2.0])
    out_ids, out_cov = cm.accumulate_ranks(pixel, ids, weights, 4, ranks=3)
    assert out_ids.shape == (4, 3) and out_ids.dtype == np.float32 and out_cov.dtype == np.float32
    np.testing.assert_array_equal(out_ids[0], [a, b, 0.0])
    np.testing.assert_allclose(out_cov[0], [0.6, 0.2, 0.0], rtol=1e-6)  # background keeps 0.2 of the weight
    np.testing.assert_array_equal(out_ids[1], 0)  # no samples
    np.testing.assert_array_equal(out_ids[2], 0)  # background only: no rank
    np.testing.assert_array_equal(out_cov[2], 0)
    np.testing.assert_allclose(out_cov[3], [1.0, 0.0, 0.0])


def test_accumulate_ranks_invariants_on_a_large_random_case():
    rng = np.random.default_rng(11)
    pixel, ids, weights = random_samples(rng, 5000, 200_000, 40)
    out_ids, out_cov = cm.accumulate_ranks(pixel, ids, weights, 5000, ranks=6)
    assert np.all(out_cov.sum(axis=1) <= 1 + 1e-6)
    assert np.all(np.diff(out_cov, axis=1) <= 0)  # descending
    assert np.all((out_ids == 0) == (out_cov == 0))
    # Each ID at most once per pixel.
    bits = np.sort(out_ids.view(np.uint32), axis=1)
    assert not np.any((bits[:, 1:] == bits[:, :-1]) & (bits[:, 1:] != 0))
    # With 40 objects over ~40 samples per pixel, all six ranks are used.
    assert np.count_nonzero(out_ids[:, 5]) > 4000


def test_streaming_accumulator_equals_one_batch_and_stays_compact():
    rng = np.random.default_rng(5)
    pixel, ids, weights = random_samples(rng, 300, 30_000, 12)
    one_ids, one_cov = cm.accumulate_ranks(pixel, ids, weights, 300)
    acc = cm.CryptoAccumulator(300)
    for chunk in np.array_split(np.arange(pixel.size), 7):  # seven sample passes
        acc.add(pixel[chunk], ids[chunk], weights[chunk])
    stream_ids, stream_cov = acc.finish(6)
    np.testing.assert_array_equal(stream_ids.view(np.uint32), one_ids.view(np.uint32))
    np.testing.assert_allclose(stream_cov, one_cov, rtol=1e-6)
    distinct = np.unique(np.stack([pixel[ids != 0], ids[ids != 0].view(np.uint32)]), axis=1).shape[1]
    assert acc.num_pairs == distinct
    for _ in range(5):  # more passes over the same pairs do not grow the table
        acc.add(pixel, ids, weights)
    assert acc.num_pairs == distinct
    again_ids, again_cov = acc.finish(6)
    np.testing.assert_array_equal(again_ids.view(np.uint32), one_ids.view(np.uint32))
    np.testing.assert_allclose(again_cov, one_cov, rtol=1e-6)


def test_accumulator_rejects_bad_samples():
    acc = cm.CryptoAccumulator(4)
    good_ids = cm.id_float(["a", "b"])
    with pytest.raises(RenderError, match="non-negative"):
        acc.add(np.array([0, 1]), good_ids, np.array([0.5, -0.1]))
    with pytest.raises(RenderError, match="out of range"):
        acc.add(np.array([0, 4]), good_ids, np.array([0.5, 0.5]))
    with pytest.raises(RenderError, match="float32"):
        acc.add(np.array([0, 1]), good_ids.astype(np.float64), np.array([0.5, 0.5]))
    with pytest.raises(RenderError, match="equal 1-D"):
        acc.add(np.array([0, 1, 2]), good_ids, np.array([0.5, 0.5]))
    assert acc.num_pairs == 0


# --- decoding ---------------------------------------------------------------------------------


def test_matte_sums_unsorted_and_repeated_ranks():
    a, b = cm.id_float(["a", "b"])
    ids = np.array([[[b, a, a], [0.0, 0.0, 0.0]]], np.float32)  # (1, 2, 3), ranks not sorted
    cov = np.array([[[0.5, 0.2, 0.1], [0.0, 0.0, 0.0]]], np.float32)
    m = cm.matte(ids, cov, a)
    assert m.shape == (1, 2) and m.dtype == np.float32
    np.testing.assert_allclose(m, [[0.3, 0.0]], rtol=1e-6)
    np.testing.assert_allclose(cm.matte(ids, cov, b), [[0.5, 0.0]])
    with pytest.raises(DecodeError, match="float32"):
        cm.matte(ids.astype(np.float64), cov, a)


def test_decode_layers_equals_per_id_mattes():
    rng = np.random.default_rng(2)
    pixel, ids, weights = random_samples(rng, 20 * 30, 20_000, 15)
    out_ids, out_cov = cm.accumulate_ranks(pixel, ids, weights, 600, ranks=6)
    ids3, cov3 = out_ids.reshape(20, 30, 6), out_cov.reshape(20, 30, 6)
    wanted = cm.id_float([f"/obj{i}" for i in (3, 0, 14, 3)] + ["/absent"])
    mattes = cm.decode_layers(ids3, cov3, wanted)
    assert mattes.shape == (5, 20, 30) and mattes.dtype == np.float32
    for k in range(5):
        np.testing.assert_allclose(mattes[k], cm.matte(ids3, cov3, wanted[k]), rtol=1e-6)
    assert mattes[0].max() > 0 and np.all(mattes[4] == 0)
    np.testing.assert_array_equal(mattes[0], mattes[3])
    # Everything an ID covers plus nothing else: the mattes of all objects sum to the ranked coverage.
    everything = cm.decode_layers(ids3, cov3, cm.id_float([f"/obj{i}" for i in range(15)])).sum(axis=0)
    np.testing.assert_allclose(everything, cov3.sum(axis=-1), rtol=1e-5, atol=1e-6)
    value_index, pixel_index, values = cm.decode_sparse(ids3, cov3, wanted)
    assert np.all(values > 0) and np.all(value_index != 3)  # repeats map to the first occurrence
    np.testing.assert_allclose(mattes.reshape(5, -1)[value_index, pixel_index], values)
