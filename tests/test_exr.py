"""EXR files: the part model, multi-part round trips, storage refusals and atomic writes."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from semantics_cli.errors import ImageError
from semantics_cli.io import cryptomatte as cm
from semantics_cli.io import cryptomatte_layers as layers
from semantics_cli.io import exr, images

H, W = 24, 40


def bits(a: np.ndarray) -> np.ndarray:
    """Raw bits, so float comparisons are exact (NaN and -0.0 included)."""
    return a.view({2: np.uint16, 4: np.uint32}[a.dtype.itemsize])


def random_ranks(rng, names, ranks=6):
    """(H, W, ranks) IDs of ``names`` or 0.0 (none), and coverage, 0 where the ID is 0."""
    objects = np.concatenate([[0.0], cm.id_float(names)]).astype(np.float32)
    ids = objects[rng.integers(0, len(objects), (H, W, ranks))]
    coverage = np.where(ids != 0, rng.random((H, W, ranks)) / ranks, 0).astype(np.float32)
    return ids, coverage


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
    crypto = layers.cryptomatte_part("CryptoObject", *random_ranks(rng, names), names)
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


def test_read_parts_chosen_channels_in_one_open(tmp_path, frame_parts):
    parts, _ = frame_parts
    path = tmp_path / "frame.exr"
    exr.write_exr(path, parts)
    got = exr.read_exr_parts(path, {"mask": ["mask.w2", "mask.w0"], "beauty": None, "absent": None})
    assert list(got) == ["mask", "beauty"]  # asked order; a missing part is left out
    assert got["mask"].channels == ("mask.w2", "mask.w0") and got["mask"].dtype == "uint"
    np.testing.assert_array_equal(got["mask"].pixels, parts[2].pixels[:, :, [2, 0]])
    assert json.loads(got["mask"].attributes["scenesem/semantics"])["/World/obj_7"]["tile"] == 7
    assert got["beauty"].pixels.dtype == np.float16
    np.testing.assert_array_equal(bits(got["beauty"].select(("R", "G", "B", "A"))), bits(parts[0].pixels))
    with pytest.raises(ImageError, match="channel 'Q' not found in part 'beauty'"):
        exr.read_exr_parts(path, {"beauty": ["Q"]})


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
    half = exr.ExrPart("C", ("C00.R", "C00.G"), ids, "half", layers.cryptomatte_attributes("C", ["a"]))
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


def test_atomic_write_in_an_unwritable_folder(tmp_path, frame_parts):
    # a folder beneath a regular file: no one, root included, can create files there
    parts, _ = frame_parts
    blocker = tmp_path / "file"
    blocker.write_bytes(b"x")
    with pytest.raises(ImageError, match="cannot write"):
        exr.write_exr(blocker / "f.exr", parts)
    with pytest.raises(ImageError, match="cannot write"):
        images.write_png(blocker / "f.png", np.zeros((2, 2, 3), np.uint8))
    assert sorted(os.listdir(tmp_path)) == ["file"] and blocker.read_bytes() == b"x"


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
    images.write_png(png, np.zeros((4, 4, 3), np.uint8))
    disguised = tmp_path / "preview.exr"
    disguised.write_bytes(png.read_bytes())
    with pytest.raises(ImageError, match="not an EXR file"):
        exr.read_exr(disguised)
    with pytest.raises(ImageError, match="not an EXR file"):
        layers.read_cryptomatte(disguised)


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
        images.read_image_any(path)
    exr.write_exr(path, parts)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageError):
        exr.read_exr(path)


# --- zstd (OpenEXR 3.5) ---------------------------------------------------------------------------


def test_zstd_round_trips_every_part_exactly(tmp_path, frame_parts):
    parts, _ = frame_parts
    path = tmp_path / "z.exr"
    exr.write_exr(path, parts, compression="zstd")
    assert {h.compression for h in exr.read_exr_header(path)} == {"zstd"}  # really zstd, no silent fallback
    back = exr.read_exr(path)
    for part in parts:
        np.testing.assert_array_equal(bits(back[part.name].select(part.channels)), bits(part.pixels))


def test_openexr_version_is_the_library_openimageio_writes_with():
    import OpenImageIO as oiio

    version = exr.openexr_version()
    assert len(version) >= 2 and version >= (3, 0)
    assert "OpenEXR " + ".".join(map(str, version)) in oiio.get_string_attribute("library_list")


def test_zstd_refused_with_an_older_openexr(tmp_path, frame_parts, monkeypatch):
    parts, _ = frame_parts
    monkeypatch.setattr(exr, "openexr_version", lambda: (3, 2, 4))
    with pytest.raises(ImageError, match=r"needs OpenEXR 3\.5 or newer; this OpenImageIO is built with OpenEXR 3\.2\.4"):
        exr.write_exr(tmp_path / "old.exr", parts, compression={"mask": "zstd", "*": "zip"})
    assert list(tmp_path.iterdir()) == []
    exr.check_codec_available("zip")  # the old codecs stay available
