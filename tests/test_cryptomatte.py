"""Cryptomatte IDs, manifests, collisions and mattes (pure numpy, no files)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semantics_cli.errors import DecodeError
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


def random_ranks(rng, height, width, ranks, num_objects):
    """Rank arrays as a film gives them: IDs of ``/obj<i>`` or 0.0, coverage 0 where the ID is 0."""
    objects = np.concatenate([[0.0], cm.id_float([f"/obj{i}" for i in range(num_objects)])]).astype(np.float32)
    ids = objects[rng.integers(0, num_objects + 1, (height, width, ranks))]  # index 0 = no object
    coverage = np.where(ids != 0, rng.random((height, width, ranks)) / ranks, 0).astype(np.float32)
    return ids, coverage


def test_decode_layers_equals_per_id_mattes():
    rng = np.random.default_rng(2)
    ids3, cov3 = random_ranks(rng, 20, 30, 6, 15)
    wanted = cm.id_float([f"/obj{i}" for i in (3, 0, 14, 3)] + ["/absent"])
    mattes = cm.decode_layers(ids3, cov3, wanted)
    assert mattes.shape == (5, 20, 30) and mattes.dtype == np.float32
    for k in range(5):
        np.testing.assert_allclose(mattes[k], cm.matte(ids3, cov3, wanted[k]), rtol=1e-6)
    assert mattes[0].max() > 0 and np.all(mattes[4] == 0)
    np.testing.assert_array_equal(mattes[0], mattes[3])  # repeats share the first occurrence's row
    # Everything an ID covers plus nothing else: the mattes of all objects sum to the ranked coverage.
    everything = cm.decode_layers(ids3, cov3, cm.id_float([f"/obj{i}" for i in range(15)])).sum(axis=0)
    np.testing.assert_allclose(everything, cov3.sum(axis=-1), rtol=1e-5, atol=1e-6)
    assert cm.decode_layers(ids3, cov3, np.zeros(0, np.float32)).shape == (0, 20, 30)
