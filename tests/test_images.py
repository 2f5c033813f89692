"""PNG writing and the any-format reader (PNG, TIFF, single-part EXR), with real files."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest

from semantics_cli.errors import ImageError
from semantics_cli.io import exr, images

H, W = 24, 40


# --- EXR through the any-format reader ----------------------------------------------------------


def test_single_part_and_read_image_any(tmp_path):
    ids = np.arange(H * W, dtype=np.uint32).reshape(H, W, 1) * np.uint32(4_000_000)
    path = tmp_path / "ids.exr"
    exr.write_exr(path, [exr.ExrPart("ids", ("id",), ids, "uint")], compression="rle")
    pixels, info = images.read_image_any(path)
    assert info.format_name == "openexr" and info.dtype == "uint32" and info.channels == ("id",)
    np.testing.assert_array_equal(pixels, ids)
    assert exr.read_exr(path)["ids"].pixels.dtype == np.uint32


def test_multipart_refused_by_read_image_any(tmp_path):
    parts = [
        exr.ExrPart("beauty", ("R", "G", "B", "A"), np.zeros((H, W, 4), np.float16), "half"),
        exr.ExrPart("aux", ("Z",), np.zeros((H, W, 1), np.float32), "float"),
    ]
    exr.write_exr(tmp_path / "f.exr", parts)
    with pytest.raises(ImageError, match="several parts"):
        images.read_image_any(tmp_path / "f.exr")


# --- PNG / TIFF ---------------------------------------------------------------------------------


def test_png_round_trip_exact_with_alpha(tmp_path):
    rng = np.random.default_rng(4)
    rgba8 = rng.integers(0, 256, (H, W, 4), dtype=np.uint16).astype(np.uint8)
    rgba8[..., 3] = rng.integers(0, 3, (H, W)) * 127  # alpha 0, 127, 254: RGB must not be touched
    images.write_png(tmp_path / "a.png", rgba8)
    pixels, info = images.read_image_any(tmp_path / "a.png")
    assert info.format_name == "png" and info.dtype == "uint8" and pixels.shape == (H, W, 4)
    np.testing.assert_array_equal(pixels, rgba8)
    rgb16 = rng.integers(0, 2**16, (H, W, 3), dtype=np.uint32).astype(np.uint16)
    images.write_png(tmp_path / "b.png", rgb16)
    pixels, info = images.read_image_any(tmp_path / "b.png")
    assert pixels.dtype == np.uint16 and info.bits_per_sample == 16
    np.testing.assert_array_equal(pixels, rgb16)
    assert sorted(os.listdir(tmp_path)) == ["a.png", "b.png"]


def test_png_compression_and_filter_keep_pixels(tmp_path):
    rng = np.random.default_rng(5)
    smooth = np.broadcast_to(np.arange(W, dtype=np.uint8)[None, :, None] * 5, (H, W, 3)).copy()
    noisy = rng.integers(0, 256, (H, W, 3), dtype=np.uint16).astype(np.uint8)
    sizes = {}
    for name, rgb in (("smooth", smooth), ("noisy", noisy)):
        for level, filt in ((0, "none"), (4, "sub"), (9, "all"), (None, None)):
            path = tmp_path / f"{name}.{level}.{filt}.png"
            images.write_png(path, rgb, compression=level, png_filter=filt)
            np.testing.assert_array_equal(images.read_image_any(path)[0], rgb)
            sizes[name, level] = path.stat().st_size
    assert sizes["smooth", 0] > sizes["smooth", 9]  # level 0 stores, 9 compresses: the option is applied
    with pytest.raises(ImageError, match="zlib level"):
        images.write_png(tmp_path / "x.png", noisy, compression=12)
    with pytest.raises(ImageError, match="PNG filter"):
        images.write_png(tmp_path / "x.png", noisy, png_filter="best")


def test_png_refuses_lossy_input(tmp_path):
    with pytest.raises(ImageError, match="uint8 or uint16"):
        images.write_png(tmp_path / "f.png", np.zeros((2, 2, 3), np.float32))
    with pytest.raises(ImageError, match="uint8 or uint16"):
        images.write_png(tmp_path / "f.png", np.zeros((2, 2, 3), np.uint32))
    with pytest.raises(ImageError, match=r"\(h, w, 4\)"):
        images.write_png(tmp_path / "f.png", np.zeros((2, 2, 5), np.uint8))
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
    pixels, info = images.read_image_any(tmp_path / "m.tif")
    assert info.format_name == "tiff" and pixels.dtype == np.uint16
    np.testing.assert_array_equal(pixels, rgb)
