"""EXR / PNG / TIFF I/O and Cryptomatte files, with real files written and read back."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest

from semantics_cli.errors import ImageError
from semantics_cli.io import cryptomatte as cm
from semantics_cli.io import exr

CORPUS = Path("/work/shared/corpus/cryptomatte")
needs_corpus = pytest.mark.skipif(
    not (CORPUS / "multichannel.exr").exists(), reason="Cryptomatte corpus absent"
)

H, W = 24, 40


def bits(a: np.ndarray) -> np.ndarray:
    """Raw bits, so float comparisons are exact (NaN and -0.0 included)."""
    return a.view({2: np.uint16, 4: np.uint32}[a.dtype.itemsize])


@pytest.fixture
def frame_parts():
    """Beauty HALF RGBA, aux FLOAT, mask UINT32 and a Cryptomatte FLOAT part."""
    rng = np.random.default_rng(0)
    beauty = rng.normal(0, 100, (H, W, 4)).astype(np.float16)
    beauty[0, 0] = [np.inf, -np.inf, np.float16(6.0e-8), -0.0]  # inf, subnormal, signed zero
    aux = rng.normal(0, 1e6, (H, W, 4)).astype(np.float32)
    aux[0, 0, 0] = np.float32(1.0e-42)  # float32 subnormal
    mask = rng.integers(0, 2**32, (H, W, 3), dtype=np.uint64).astype(np.uint32)
    mask[0, 0] = [0, 2**32 - 1, 2**31]
    mask[1, :, 0] = 2**32 - 1
    names = [f"/World/obj_{i}" for i in range(30)]
    object_ids = cm.id_float(names)
    pixel = np.repeat(np.arange(H * W), 8)
    sample_ids = object_ids[rng.integers(0, 30, pixel.size)]
    sample_ids[rng.random(pixel.size) < 0.2] = 0.0
    ids, coverage = cm.accumulate_ranks(pixel, sample_ids, rng.random(pixel.size), H * W, ranks=6)
    crypto = exr.cryptomatte_part("CryptoObject", ids.reshape(H, W, 6), coverage.reshape(H, W, 6), names)
    big_json = json.dumps({f"/World/obj_{i}": {"bits": list(range(i % 7)), "tile": i} for i in range(2000)})
    assert 70_000 < len(big_json) < 120_000
    parts = [
        exr.ExrPart(
            "beauty", ("R", "G", "B", "A"), beauty, "half", {"scenesem/frame": 12, "scenesem/fps": 24.0}
        ),
        exr.ExrPart("aux", ("Z", "N.x", "N.y", "N.z"), aux, "float", {"scenesem/exposure": np.float32(0.1)}),
        exr.ExrPart(
            "mask", ("mask.w0", "mask.w1", "mask.w2"), mask, "uint", {"scenesem/semantics": big_json}
        ),
        crypto,
    ]
    return parts, names


# --- round trips --------------------------------------------------------------------------------


def test_multipart_round_trip_is_exact(tmp_path, frame_parts):
    parts, names = frame_parts
    path = tmp_path / "frame.0012.exr"
    exr.write_exr(path, parts)
    back = exr.read_exr(path)
    assert list(back) == ["beauty", "aux", "mask", "CryptoObject"]
    for part in parts:
        got = back[part.name]
        assert got.dtype == part.dtype and got.pixels.dtype == part.pixels.dtype
        assert set(got.channels) == set(part.channels)
        np.testing.assert_array_equal(bits(got.select(part.channels)), bits(part.pixels))
        for key, value in part.attributes.items():
            assert got.attributes[key] == value
    assert back["mask"].pixels.dtype == np.uint32
    assert back["mask"].channel("mask.w1")[0, 0] == 2**32 - 1
    assert json.loads(back["mask"].attributes["scenesem/semantics"])["/World/obj_1999"]["tile"] == 1999
    assert back["aux"].attributes["scenesem/exposure"] == pytest.approx(0.1, rel=1e-7)
    assert [p for p in os.listdir(tmp_path)] == ["frame.0012.exr"]  # no temporary left


def test_header_without_pixels(tmp_path, frame_parts):
    parts, _ = frame_parts
    path = tmp_path / "frame.exr"
    exr.write_exr(path, parts, compression={"beauty": "piz", "*": "zips"})
    headers = exr.read_exr_header(path)
    assert [h.name for h in headers] == ["beauty", "aux", "mask", "CryptoObject"]
    assert [set(h.channel_types) for h in headers] == [{"half"}, {"float"}, {"uint"}, {"float"}]
    assert [h.compression for h in headers] == ["piz", "zips", "zips", "zips"]
    assert all((h.width, h.height) == (W, H) for h in headers)
    assert headers[3].channels[:4] == (
        "CryptoObject00.R",
        "CryptoObject00.G",
        "CryptoObject00.B",
        "CryptoObject00.A",
    )
    assert "DateTime" not in headers[0].attributes


def test_writes_are_deterministic(tmp_path, frame_parts):
    parts, _ = frame_parts
    exr.write_exr(tmp_path / "a.exr", parts)
    exr.write_exr(tmp_path / "b.exr", parts)
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()


def test_our_cryptomatte_reads_back(tmp_path, frame_parts):
    parts, names = frame_parts
    path = tmp_path / "frame.exr"
    exr.write_exr(path, parts)
    assert exr.list_cryptomatte_layers(path) == ["CryptoObject"]
    layer = exr.read_cryptomatte(path)  # the only layer
    crypto = parts[3]
    assert (
        layer.name == "CryptoObject"
        and layer.key == cm.layer_key("CryptoObject")
        and layer.part == "CryptoObject"
    )
    assert layer.ranks == 6 and layer.channel_suffixes == ("R", "G", "B", "A")
    np.testing.assert_array_equal(bits(layer.ids), bits(crypto.pixels[:, :, 0::2]))
    np.testing.assert_array_equal(bits(layer.coverage), bits(crypto.pixels[:, :, 1::2]))
    assert layer.manifest == cm.manifest(names)
    mattes = layer.mattes(names)
    assert mattes.shape == (30, H, W) and np.all(mattes.reshape(30, -1).max(axis=1) > 0)
    np.testing.assert_allclose(mattes.sum(axis=0), layer.coverage.sum(axis=-1), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(layer.matte(names[4]), mattes[4])


def test_read_channels_native_types(tmp_path, frame_parts):
    parts, _ = frame_parts
    path = tmp_path / "frame.exr"
    exr.write_exr(path, parts)
    mask = exr.read_exr_channels(path, ["mask.w2", "mask.w0"])
    assert mask.dtype == np.uint32 and mask.shape == (H, W, 2)
    np.testing.assert_array_equal(mask, parts[2].pixels[:, :, [2, 0]])
    half = exr.read_exr_channels(path, ["A"], part="beauty")
    assert half.dtype == np.float16
    with pytest.raises(ImageError, match="channel 'mask.w9' not found"):
        exr.read_exr_channels(path, ["mask.w9"])
    with pytest.raises(ImageError, match="not all in one part"):
        exr.read_exr_channels(path, ["R", "mask.w0"])
    with pytest.raises(ImageError, match="no part 'nope'"):
        exr.read_exr_channels(path, ["R"], part="nope")


def test_single_part_and_read_image_any(tmp_path):
    ids = np.arange(H * W, dtype=np.uint32).reshape(H, W, 1) * np.uint32(4_000_000)
    path = tmp_path / "ids.exr"
    exr.write_exr(path, [exr.ExrPart("ids", ("id",), ids, "uint")], compression="rle")
    pixels, info = exr.read_image_any(path)
    assert info.format_name == "openexr" and info.dtype == "uint32" and info.channels == ("id",)
    np.testing.assert_array_equal(pixels, ids)
    assert exr.read_exr(path)["ids"].pixels.dtype == np.uint32


def test_multipart_refused_by_read_image_any(tmp_path, frame_parts):
    parts, _ = frame_parts
    exr.write_exr(tmp_path / "f.exr", parts[:2])
    with pytest.raises(ImageError, match="several parts"):
        exr.read_image_any(tmp_path / "f.exr")


# --- refusals -----------------------------------------------------------------------------------


def test_dtype_and_attribute_checks():
    zeros32 = np.zeros((2, 3, 1), np.float32)
    with pytest.raises(ImageError, match="'uint' part needs uint32"):
        exr.ExrPart("m", ("m",), zeros32, "uint")
    with pytest.raises(ImageError, match="'uint' part needs uint32"):
        exr.ExrPart("m", ("m",), np.zeros((2, 3, 1), np.uint64), "uint")
    with pytest.raises(ImageError, match="'float' part needs float32"):
        exr.ExrPart("a", ("Z",), np.zeros((2, 3, 1), np.float64), "float")
    with pytest.raises(ImageError, match="'half' part needs float16"):
        exr.ExrPart("b", ("R",), zeros32, "half")
    with pytest.raises(ImageError, match=r"must be \(h, w, 2\)"):
        exr.ExrPart("a", ("Z", "Y"), zeros32, "float")
    with pytest.raises(ImageError, match="not exact as an EXR float"):
        exr.ExrPart("a", ("Z",), zeros32, "float", {"x": 0.1})
    with pytest.raises(ImageError, match="EXR int"):
        exr.ExrPart("a", ("Z",), zeros32, "float", {"x": 2**31})
    with pytest.raises(ImageError, match="reserved"):
        exr.ExrPart("a", ("Z",), zeros32, "float", {"compression": "zip"})
    strided = np.zeros((2, 6, 1), np.float32)[:, ::2]
    part = exr.ExrPart("a", ("Z",), strided, "float", {"x": np.float32(0.1), "n": 3, "s": "ok"})
    assert part.pixels.flags.c_contiguous


def test_lossy_compression_refused_for_ids_and_masks(tmp_path, frame_parts):
    parts, _ = frame_parts
    for codec in ("pxr24", "b44", "dwaa", "dwab"):
        with pytest.raises(ImageError, match="holds uint IDs/masks: lossy"):
            exr.write_exr(tmp_path / "m.exr", [parts[2]], compression=codec)
        with pytest.raises(ImageError, match="holds Cryptomatte IDs: lossy"):
            exr.write_exr(tmp_path / "c.exr", [parts[3]], compression=codec)
    with pytest.raises(ImageError, match="unknown EXR compression"):
        exr.write_exr(tmp_path / "x.exr", [parts[0]], compression="lzma")
    # Lossy is the caller's choice for the beauty, lossless stays for the rest.
    exr.write_exr(tmp_path / "ok.exr", parts, compression={"beauty": "dwaa", "*": "zip"})
    assert [h.compression for h in exr.read_exr_header(tmp_path / "ok.exr")][:2] == ["dwaa", "zip"]
    assert os.listdir(tmp_path) == ["ok.exr"]


def test_half_cryptomatte_part_refused(tmp_path):
    ids = np.zeros((2, 2, 2), np.float16)
    half = exr.ExrPart("C", ("C00.R", "C00.G"), ids, "half", exr.cryptomatte_attributes("C", ["a"]))
    with pytest.raises(ImageError, match="HALF ID channels cannot hold Cryptomatte IDs"):
        exr.write_exr(tmp_path / "h.exr", [half])


def test_atomic_write_leaves_nothing_on_failure(tmp_path, frame_parts):
    parts, _ = frame_parts
    with pytest.raises(ImageError, match="does not exist"):
        exr.write_exr(tmp_path / "missing" / "f.exr", parts)
    assert not (tmp_path / "missing").exists()
    # The destination is a directory: the final rename fails after OIIO wrote the temp file.
    (tmp_path / "taken.exr").mkdir()
    with pytest.raises(ImageError, match="cannot write"):
        exr.write_exr(tmp_path / "taken.exr", parts)
    assert sorted(os.listdir(tmp_path)) == ["taken.exr"] and not os.listdir(tmp_path / "taken.exr")
    with pytest.raises(ImageError, match="end in .exr"):
        exr.write_exr(tmp_path / "f.tif", parts)


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores directory permissions")
def test_atomic_write_in_read_only_directory(tmp_path, frame_parts):
    parts, _ = frame_parts
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        with pytest.raises(ImageError, match="cannot write"):
            exr.write_exr(locked / "f.exr", parts)
        with pytest.raises(ImageError, match="cannot write"):
            exr.write_png(locked / "f.png", np.zeros((2, 2, 3), np.uint8))
        assert os.listdir(locked) == []
    finally:
        locked.chmod(0o755)


def test_replacing_an_existing_file(tmp_path, frame_parts):
    parts, _ = frame_parts
    path = tmp_path / "f.exr"
    exr.write_exr(path, parts[:1])
    path.chmod(0o640)
    exr.write_exr(path, parts[1:3])
    assert [h.name for h in exr.read_exr_header(path)] == ["aux", "mask"]
    assert path.stat().st_mode & 0o777 == 0o640


def test_read_errors(tmp_path, frame_parts):
    parts, _ = frame_parts
    with pytest.raises(ImageError, match="no such file"):
        exr.read_exr(tmp_path / "absent.exr")
    text = tmp_path / "notes.exr"
    text.write_text("this is not an image\n" * 20)
    with pytest.raises(ImageError, match="cannot read image"):
        exr.read_exr(text)
    png = tmp_path / "preview.png"
    exr.write_png(png, np.zeros((4, 4, 3), np.uint8))
    disguised = tmp_path / "preview.exr"
    disguised.write_bytes(png.read_bytes())
    with pytest.raises(ImageError, match="not an EXR file"):
        exr.read_exr(disguised)
    with pytest.raises(ImageError, match="not an EXR file"):
        exr.read_cryptomatte(disguised)


def test_truncated_file_detected(tmp_path, frame_parts):
    parts, _ = frame_parts
    rng = np.random.default_rng(1)
    noisy = exr.ExrPart(
        "noise", ("n",), rng.integers(0, 2**32, (256, 256, 1), dtype=np.uint64).astype(np.uint32), "uint"
    )
    path = tmp_path / "t.exr"
    exr.write_exr(path, [noisy], compression="none")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageError, match="truncated or corrupt"):
        exr.read_exr(path)
    with pytest.raises(ImageError, match="truncated or corrupt"):
        exr.read_exr_channels(path, ["n"])
    with pytest.raises(ImageError, match="truncated or corrupt"):
        exr.read_image_any(path)
    exr.write_exr(path, parts)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageError):
        exr.read_exr(path)


# --- PNG / TIFF ---------------------------------------------------------------------------------


def test_png_round_trip_exact_with_alpha(tmp_path):
    rng = np.random.default_rng(4)
    rgba8 = rng.integers(0, 256, (H, W, 4), dtype=np.uint16).astype(np.uint8)
    rgba8[..., 3] = rng.integers(0, 3, (H, W)) * 127  # alpha 0, 127, 254: RGB must not be touched
    exr.write_png(tmp_path / "a.png", rgba8)
    pixels, info = exr.read_image_any(tmp_path / "a.png")
    assert info.format_name == "png" and info.dtype == "uint8" and pixels.shape == (H, W, 4)
    np.testing.assert_array_equal(pixels, rgba8)
    rgb16 = rng.integers(0, 2**16, (H, W, 3), dtype=np.uint32).astype(np.uint16)
    exr.write_png(tmp_path / "b.png", rgb16)
    pixels, info = exr.read_image_any(tmp_path / "b.png")
    assert pixels.dtype == np.uint16 and info.bits_per_sample == 16
    np.testing.assert_array_equal(pixels, rgb16)
    assert sorted(os.listdir(tmp_path)) == ["a.png", "b.png"]


def test_png_refuses_lossy_input(tmp_path):
    with pytest.raises(ImageError, match="uint8 or uint16"):
        exr.write_png(tmp_path / "f.png", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ImageError, match="uint8 or uint16"):
        exr.write_png(tmp_path / "f.png", np.zeros((2, 2, 3), np.uint32))
    with pytest.raises(ImageError, match=r"\(h, w, 4\)"):
        exr.write_png(tmp_path / "f.png", np.zeros((2, 2, 5), np.uint8))
    assert os.listdir(tmp_path) == []


def write_baseline_tiff(path: Path, rgb: np.ndarray) -> None:
    """Uncompressed little-endian RGB uint16 TIFF, written by hand (no image library)."""
    height, width, _ = rgb.shape
    data = rgb.astype("<u2").tobytes()
    bits_offset = 8 + len(data)
    ifd_offset = bits_offset + 6
    tags = [  # (tag, type, count, value): type 3 = SHORT, 4 = LONG
        (256, 4, 1, width),
        (257, 4, 1, height),
        (258, 3, 3, bits_offset),
        (259, 3, 1, 1),
        (262, 3, 1, 2),
        (273, 4, 1, 8),
        (277, 3, 1, 3),
        (278, 4, 1, height),
        (279, 4, 1, len(data)),
        (284, 3, 1, 1),
    ]
    ifd = struct.pack("<H", len(tags))
    for tag, kind, count, value in tags:
        packed = struct.pack("<HH", value, 0) if kind == 3 and count == 1 else struct.pack("<I", value)
        ifd += struct.pack("<HHI", tag, kind, count) + packed
    ifd += struct.pack("<I", 0)
    path.write_bytes(b"II*\x00" + struct.pack("<I", ifd_offset) + data + struct.pack("<3H", 16, 16, 16) + ifd)


def test_read_tiff_native_uint16(tmp_path):
    rgb = np.random.default_rng(9).integers(0, 2**16, (H, W, 3), dtype=np.uint32).astype(np.uint16)
    write_baseline_tiff(tmp_path / "m.tif", rgb)
    pixels, info = exr.read_image_any(tmp_path / "m.tif")
    assert info.format_name == "tiff" and pixels.dtype == np.uint16
    np.testing.assert_array_equal(pixels, rgb)


# --- Cryptomatte headers written by hand ----------------------------------------------------------


def patched_exr(tmp_path: Path, part: exr.ExrPart, old: bytes, new: bytes) -> Path:
    """Write ``part``, then swap an attribute name for one of the same length in the header."""
    path = tmp_path / "patched.exr"
    exr.write_exr(path, [part])
    data = path.read_bytes()
    assert data.count(old) == 1 and len(old) == len(new)
    path.write_bytes(data.replace(old, new))
    return path


def test_half_id_channels_refused_on_read(tmp_path):
    attributes = {f"cryptomatte/abc1234/{k}": v for k, v in {"nXme": "L", "hash": "MurmurHash3_32"}.items()}
    part = exr.ExrPart(
        "L", ("L00.R", "L00.G", "L00.B", "L00.A"), np.zeros((4, 4, 4), np.float16), "half", attributes
    )
    path = patched_exr(tmp_path, part, b"/abc1234/nXme\x00", b"/abc1234/name\x00")
    assert exr.list_cryptomatte_layers(path) == ["L"]
    with pytest.raises(ImageError, match="HALF ID channels cannot hold Cryptomatte IDs"):
        exr.read_cryptomatte(path)


def test_foreign_style_layer_with_exr_prefix_and_sidecar(tmp_path):
    rng = np.random.default_rng(8)
    names = ["left", "right"]
    ids = cm.id_float(names)[rng.integers(0, 2, (5, 6, 4))]
    cov = rng.random((5, 6, 4)).astype(np.float32) / 4
    channels = [f"asset{lv:02d}.{s}" for lv in range(2) for s in ("red", "green", "blue", "alpha")]
    pixels = np.zeros((5, 6, 8), np.float32)
    pixels[..., 0::2], pixels[..., 1::2] = ids, cov
    key = "exr/cryptomatte/1a2b3c4/"
    (tmp_path / "side").mkdir()
    (tmp_path / "side" / "asset.json").write_text(json.dumps(cm.manifest(names)))
    attributes = {
        key + "name": "asset",
        key + "hash": "MurmurHash3_32",
        key + "manif_file": "side/asset.json",
    }
    exr.write_exr(tmp_path / "f.exr", [exr.ExrPart("rgba", tuple(channels), pixels, "float", attributes)])
    layer = exr.read_cryptomatte(tmp_path / "f.exr", "asset")
    assert layer.channel_suffixes == ("red", "green", "blue", "alpha") and layer.ranks == 4
    assert layer.key == "1a2b3c4" and layer.manifest == cm.manifest(names)
    np.testing.assert_array_equal(bits(layer.ids), bits(ids))
    expected = np.where(ids == cm.id_float(["left"])[0], cov, 0).sum(axis=-1)
    np.testing.assert_allclose(layer.matte("left"), expected, rtol=1e-6)
    with pytest.raises(ImageError, match="no Cryptomatte layer 'object'"):
        exr.read_cryptomatte(tmp_path / "f.exr", "object")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"manif_file": "../asset.json"}, "without ./ or ../"),
        ({"manif_file": "./asset.json"}, "without ./ or ../"),
        ({"manif_file": "/tmp/asset.json"}, "without ./ or ../"),
        ({"manif_file": "asset.txt"}, "must be a .json path"),
        ({"manif_file": "absent.json"}, "cannot read sidecar manifest"),
        ({"manifest": '{"a": "nothex!!"}'}, "not 8 hex digits"),
        ({"manifest": "{not json"}, "not valid JSON"),
        ({"hash": "md5"}, "uses hash 'md5'"),
        ({"conversion": "uint32_to_half"}, "uses conversion"),
    ],
)
def test_bad_cryptomatte_headers(tmp_path, extra, message):
    attributes = {"cryptomatte/1a2b3c4/name": "asset"} | {
        f"cryptomatte/1a2b3c4/{k}": v for k, v in extra.items()
    }
    channels = ("asset00.R", "asset00.G", "asset00.B", "asset00.A")
    exr.write_exr(
        tmp_path / "f.exr", [exr.ExrPart("c", channels, np.zeros((3, 3, 4), np.float32), "float", attributes)]
    )
    with pytest.raises(ImageError, match=message):
        exr.read_cryptomatte(tmp_path / "f.exr")


def test_missing_rank_channels(tmp_path):
    attributes = {"cryptomatte/1a2b3c4/name": "asset"}
    channels = (
        "asset00.R",
        "asset00.G",
        "asset00.B",
        "asset00.A",
        "asset02.R",
        "asset02.G",
        "asset02.B",
        "asset02.A",
    )
    exr.write_exr(
        tmp_path / "f.exr", [exr.ExrPart("c", channels, np.zeros((3, 3, 8), np.float32), "float", attributes)]
    )
    with pytest.raises(ImageError, match="not numbered 00, 01"):
        exr.read_cryptomatte(tmp_path / "f.exr")


# --- other renderers' files ---------------------------------------------------------------------


@needs_corpus
def test_corpus_multichannel_layers_and_manifest():
    path = CORPUS / "multichannel.exr"
    assert exr.list_cryptomatte_layers(path) == ["crypto_asset", "crypto_material", "crypto_object"]
    with pytest.raises(ImageError, match="crypto_asset, crypto_material, crypto_object"):
        exr.read_cryptomatte(path)
    layer = exr.read_cryptomatte(path, "crypto_object")
    assert layer.key == "f834d0a" and layer.ranks == 6 and layer.ids.shape == (128, 128, 6)
    assert layer.channel_suffixes == ("R", "G", "B", "A") and len(layer.manifest) == 407
    names = list(layer.manifest)
    # Every manifest entry is what our hash gives for its name.
    assert cm.float_to_hex(cm.id_float(names)).tolist() == list(layer.manifest.values())
    # Every ID in the pixels is in the manifest (Arnold writes the background as 0.0 with coverage).
    present = np.unique(layer.ids.view(np.uint32))
    assert np.isin(
        present[present != 0], cm.hex_to_float(list(layer.manifest.values())).view(np.uint32)
    ).all()
    mattes = layer.mattes(names)
    background = cm.matte(layer.ids, layer.coverage, 0.0)
    np.testing.assert_allclose(mattes.sum(axis=0) + background, layer.coverage.sum(axis=-1), atol=1e-6)
    assert np.all(layer.coverage.sum(axis=-1) <= 1 + 1e-5)
    for name in ["/obj/box:polygons:1", "/obj/instance1:instances:0", "/obj/instance1:instances:1"]:
        m = layer.matte(name)
        assert m.sum() > 20 and m.max() > 0.9
    assert np.count_nonzero(mattes.reshape(407, -1).max(axis=1)) == 300
    assets = exr.read_cryptomatte(path, "crypto_asset")
    assert set(assets.manifest) == {"ball_asset", "toroidal_asset"}
    assert assets.matte("ball_asset").sum() > 1000 and assets.matte("toroidal_asset").sum() > 1000
    # The same file read as a plain EXR: one mixed HALF/FLOAT part, read exactly as float32.
    parts = exr.read_exr(path)
    assert (
        list(parts) == ["part0"]
        and parts["part0"].dtype == "float"
        and parts["part0"].pixels.shape == (128, 128, 56)
    )
    np.testing.assert_array_equal(
        bits(parts["part0"].select(["crypto_object00.R"])[..., 0]), bits(layer.ids[..., 0])
    )


@needs_corpus
def test_corpus_sidecar_manifest():
    layer = exr.read_cryptomatte(CORPUS / "sidecar_manifest.exr")
    sidecar = json.loads((CORPUS / "sidecar_manifest.crypto_asset.json").read_text())
    assert layer.name == "crypto_asset" and layer.manifest == sidecar and len(layer.manifest) == 8
    assert layer.channel_suffixes == ("red", "green", "blue", "alpha")
    assert cm.manifest(list(sidecar)) == sidecar
    for name in ["default", "leftAsset", "rightAsset"]:
        assert layer.matte(name).sum() > 100


@needs_corpus
def test_corpus_special_characters():
    layer = exr.read_cryptomatte(CORPUS / "special_chars.exr")
    names = list(layer.manifest)
    assert 'name containing a "quote"  ' in names and "name_containing/slash" in names and "равнина" in names
    assert cm.manifest(names) == layer.manifest
    assert all(layer.matte(name).sum() > 50 for name in names)
