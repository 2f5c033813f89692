"""scenesem's own EXR chunk writer against OpenImageIO's: header bytes, chunk contents, readers, chunk reuse."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from semantics_cli.errors import ImageError
from semantics_cli.io import cryptomatte_layers as layers
from semantics_cli.io import exr, exr_chunks

H, W = 37, 29  # two full 16-line zip chunks and a short one


def parse(path) -> tuple[int, bytes, list[tuple[int, int, bytes]]]:
    """(version field, the bytes before the offset tables, [(part, first line, stored bytes)]) of an EXR file.

    Read with the file format's layout (OpenEXR's "technical introduction"), not with the writer's code.
    """
    data = path.read_bytes()
    magic, version = struct.unpack("<ii", data[:8])
    assert magic == 20000630
    multipart = bool(version & 0x1000)
    pos, counts = 8, []
    while True:
        if multipart and data[pos] == 0:
            pos += 1
            break
        lines = height = None
        while True:
            end = data.index(b"\0", pos)
            name = data[pos:end]
            pos = end + 1
            if not name:
                break
            end = data.index(b"\0", pos)
            pos = end + 1
            (size,) = struct.unpack("<i", data[pos : pos + 4])
            value = data[pos + 4 : pos + 4 + size]
            pos += 4 + size
            if name == b"dataWindow":
                height = struct.unpack("<iiii", value)[3] + 1
            elif name == b"compression":
                lines = {0: 1, 2: 1, 3: 16}.get(value[0], 0)
        counts.append(-(-height // lines) if lines else 0)
        if not multipart:
            break
    head = data[:pos]
    offsets = np.frombuffer(data, "<u8", sum(counts), pos)
    chunks = []
    for off in offsets.tolist():
        if multipart:
            part, y, size = struct.unpack("<iii", data[off : off + 12])
            chunks.append((part, y, data[off + 12 : off + 12 + size]))
        else:
            y, size = struct.unpack("<ii", data[off : off + 8])
            chunks.append((0, y, data[off + 8 : off + 8 + size]))
    return version, head, chunks


def reference_zip_bytes(raw: bytes) -> bytes:
    """OpenEXR's zip pre-pass (ImfZip.cpp) written out byte by byte: the even/odd split, then the predictor."""
    split = bytearray(raw[0::2] + raw[1::2])
    previous = split[0]
    for i in range(1, len(split)):  # a short reference buffer
        current = split[i]
        split[i] = (current - previous + 128 + 256) % 256
        previous = current
    return bytes(split)


def unpacked(stored: bytes, raw_size: int, inflate) -> bytes:
    """What a reader gets from a stored zip chunk: the pre-pass bytes of a compressed one, raw bytes as they are."""
    return inflate(stored) if len(stored) < raw_size else stored


@pytest.fixture
def parts():
    rng = np.random.default_rng(7)
    beauty = rng.normal(0, 10, (H, W, 4)).astype(np.float16)
    beauty[0, 0] = [np.inf, -0.0, np.nan, np.float16(6.0e-8)]
    aux = rng.normal(0, 1e3, (H, W, 3)).astype(np.float32)
    aux[3:9] = 0.0  # runs that compress
    mask = rng.integers(0, 2**32, (H, W, 3), dtype=np.uint64).astype(np.uint32)
    mask[:20] = 7
    names = [f"/World/obj_{i}" for i in range(5)]
    ids = np.zeros((H, W, 2), np.float32)
    crypto = layers.cryptomatte_part("CryptoObject", ids, ids, names)
    return [
        exr.ExrPart("beauty", ("R", "G", "B", "A"), beauty, "half",
                    {"scenesem/frame": "12.0", "scenesem/spp": 16, "scenesem/clamp": 0.25, "scenesem/empty": ""}),
        exr.ExrPart("aux", ("Z", "N.X", "N.Y"), aux, "float",
                    {"scenesem/a/name/longer/than/thirty/one/bytes": "x", "scenesem/ünïcode": "é"}),
        exr.ExrPart("mask", ("mask.R", "mask.G", "id.object"), mask, "uint", {"scenesem/bits": 16}),
        crypto,
    ]  # fmt: skip


@pytest.mark.parametrize("codec", ["zip", "zips", "none", "zip:6"])
@pytest.mark.parametrize("which", ["one part", "four parts"])
def test_header_is_openimageio_s_byte_for_byte_and_every_chunk_holds_the_same_bytes(tmp_path, parts, codec, which):
    chosen = parts[2:3] if which == "one part" else parts
    exr.write_exr(tmp_path / "oiio.exr", chosen, codec, writer="openimageio")
    exr.write_exr(tmp_path / "own.exr", chosen, codec, writer="scenesem")
    v_ref, head_ref, chunks_ref = parse(tmp_path / "oiio.exr")
    v_own, head_own, chunks_own = parse(tmp_path / "own.exr")
    assert (v_own, head_own) == (v_ref, head_ref)  # flags (multi-part, long names), every attribute, same order
    assert [c[:2] for c in chunks_own] == [c[:2] for c in chunks_ref]
    lines = 16 if codec.startswith("zip:") or codec == "zip" else 1
    for (part, y, ours), (_, _, theirs) in zip(chunks_own, chunks_ref, strict=True):
        p = chosen[part]
        raw_size = min(lines, H - y) * W * p.pixels.shape[2] * p.pixels.dtype.itemsize
        if codec == "none":
            assert ours == theirs
        else:
            assert len(ours) <= raw_size
            # the same uncompressed bytes: OpenImageIO may store a tiny chunk raw that we deflate, or the reverse
            ref_raw = unpacked(theirs, raw_size, zlib.decompress)
            own_raw = unpacked(ours, raw_size, zlib.decompress)
            if len(ours) < raw_size and len(theirs) < raw_size:
                assert own_raw == ref_raw
    a, b = exr.read_exr(tmp_path / "oiio.exr"), exr.read_exr(tmp_path / "own.exr")
    assert list(a) == list(b)
    for name in a:
        assert a[name].channels == b[name].channels and a[name].attributes == b[name].attributes
        assert np.array_equal(a[name].pixels.view(np.uint8), b[name].pixels.view(np.uint8))
    assert exr.read_exr_header(tmp_path / "oiio.exr") == exr.read_exr_header(tmp_path / "own.exr")


def test_zip_chunk_is_openexr_s_pre_pass_then_zlib():
    rng = np.random.default_rng(3)
    raw = bytes(rng.integers(0, 4, 600, dtype=np.uint8))  # few values: it compresses
    for backend in ("libdeflate", "zlib") if exr_chunks.deflate_backend() == "libdeflate" else ("zlib",):
        stored = exr_chunks.zip_chunk(raw, level=4, backend=backend)
        assert len(stored) < len(raw)
        assert zlib.decompress(stored) == reference_zip_bytes(raw)
    noise = bytes(rng.integers(0, 256, 64, dtype=np.uint8))  # does not shrink: stored as it is
    assert exr_chunks.zip_chunk(noise) == noise


def test_the_openexr_package_reads_every_pixel(tmp_path, parts):
    openexr = pytest.importorskip("OpenEXR")
    exr.write_exr(tmp_path / "own.exr", parts, "zip", writer="scenesem")
    ours = exr.read_exr(tmp_path / "own.exr")
    with openexr.File(str(tmp_path / "own.exr"), separate_channels=True) as f:
        assert [p.name() for p in f.parts] == [p.name for p in parts]
        for part, written in zip(f.parts, parts, strict=True):
            assert sorted(part.channels) == sorted(written.channels)
            for name, channel in part.channels.items():
                assert np.array_equal(np.asarray(channel.pixels).view(np.uint8),
                                      np.ascontiguousarray(written.channel(name)).view(np.uint8))  # fmt: skip
        assert f.parts[0].header["scenesem/spp"] == 16 and f.parts[0].header["scenesem/frame"] == "12.0"
    assert ours["mask"].attributes["scenesem/bits"] == 16


def test_the_zlib_fallback_writes_a_file_that_reads_the_same(tmp_path, parts):
    exr_chunks.write_scanline_exr(tmp_path / "z.exr", parts, ["zip"] * len(parts), backend="zlib")
    exr.write_exr(tmp_path / "ref.exr", parts, "zip", writer="openimageio")
    a, b = exr.read_exr(tmp_path / "ref.exr"), exr.read_exr(tmp_path / "z.exr")
    for name in a:
        assert np.array_equal(a[name].pixels.view(np.uint8), b[name].pixels.view(np.uint8))
        assert a[name].attributes == b[name].attributes


def changed_part(part: exr.ExrPart, pixels: np.ndarray) -> exr.ExrPart:
    return exr.ExrPart(part.name, part.channels, pixels, part.dtype, part.attributes)


def test_reuse_compresses_only_the_chunks_whose_pixels_changed_and_gives_the_same_bytes(tmp_path, parts):
    mask, aux = parts[2], parts[1]
    reuse = exr.ChunkReuse()
    exr.write_exr(tmp_path / "f1.exr", [aux, mask], reuse=reuse)
    assert (reuse.compressed, reuse.reused) == (6, 0)  # 3 chunks per part
    m2 = mask.pixels.copy()
    m2[17, 3, 1] ^= 1  # chunk 1 of the mask
    a2 = aux.pixels.copy()
    a2[36, 0, 2] = -a2[36, 0, 2]  # the short last chunk of aux
    a2[5, 5, 0] = -0.0  # was 0.0: equal as floats, other bits (chunk 0)
    second = [changed_part(aux, a2), changed_part(mask, m2)]
    exr.write_exr(tmp_path / "f2.exr", second, reuse=reuse)
    assert (reuse.compressed, reuse.reused) == (6 + 3, 3)
    exr.write_exr(tmp_path / "f2_fresh.exr", second)  # without reuse: the same file
    assert (tmp_path / "f2.exr").read_bytes() == (tmp_path / "f2_fresh.exr").read_bytes()
    back = exr.read_exr(tmp_path / "f2.exr")
    assert np.array_equal(back["mask"].select(mask.channels), m2)  # read back in the file's (sorted) order
    assert np.array_equal(back["aux"].select(aux.channels).view(np.uint32), a2.view(np.uint32))
    exr.write_exr(tmp_path / "f3.exr", second, reuse=reuse)  # nothing changed
    assert (reuse.compressed, reuse.reused) == (9, 9)
    assert (tmp_path / "f3.exr").read_bytes() == (tmp_path / "f2.exr").read_bytes()


def test_reuse_starts_over_when_a_part_s_layout_or_codec_changes(tmp_path, parts):
    mask = parts[2]
    reuse = exr.ChunkReuse()
    exr.write_exr(tmp_path / "a.exr", [mask], reuse=reuse)
    exr.write_exr(tmp_path / "b.exr", [mask], "zip:6", reuse=reuse)  # another level: other bytes
    renamed = exr.ExrPart("mask", ("mask.R", "mask.B", "id.object"), mask.pixels, "uint", mask.attributes)
    exr.write_exr(tmp_path / "c.exr", [renamed], "zip:6", reuse=reuse)
    assert (reuse.compressed, reuse.reused) == (9, 0)
    exr.write_exr(tmp_path / "c_fresh.exr", [renamed], "zip:6")
    assert (tmp_path / "c.exr").read_bytes() == (tmp_path / "c_fresh.exr").read_bytes()
    assert sorted(exr.read_exr(tmp_path / "c.exr")["mask"].channels) == ["id.object", "mask.B", "mask.R"]


def test_names_openimageio_translates_and_other_codecs_go_through_openimageio(tmp_path, parts):
    mask = parts[2]
    renamed = exr.ExrPart("mask", mask.channels, mask.pixels, "uint", {"Copyright": "me", "scenesem/x": 1})
    assert not exr.own_writer_applies([renamed], ["zip"])
    assert not exr.own_writer_applies([mask], ["piz"])
    assert exr.own_writer_applies([mask], ["zip:3"])
    exr.write_exr(tmp_path / "c.exr", [renamed])  # auto: OpenImageIO, which stores Copyright as EXR's owner
    assert parse(tmp_path / "c.exr")[1].count(b"owner\0string\0") == 1
    assert exr.read_exr_header(tmp_path / "c.exr")[0].attributes["Copyright"] == "me"
    with pytest.raises(ImageError, match="scenesem's EXR writer"):
        exr.write_exr(tmp_path / "p.exr", [mask], "piz", writer="scenesem")
    with pytest.raises(ImageError, match="unknown EXR writer"):
        exr.write_exr(tmp_path / "p.exr", [mask], writer="fast")
    exr.write_exr(tmp_path / "p.exr", [mask], "piz")
    assert exr.read_exr_header(tmp_path / "p.exr")[0].compression == "piz"


def test_a_failed_write_leaves_nothing(tmp_path, parts):
    with pytest.raises(ImageError, match="does not exist"):
        exr.write_exr(tmp_path / "missing" / "a.exr", parts, writer="scenesem")
    assert list(tmp_path.iterdir()) == []


def test_one_pixel_and_one_line_images(tmp_path):
    for h, w in ((1, 1), (1, 300), (17, 1)):
        px = (np.arange(h * w * 2, dtype=np.uint32).reshape(h, w, 2) * 2654435761).astype(np.uint32)
        part = exr.ExrPart("mask", ("a", "b"), px, "uint")
        exr.write_exr(tmp_path / "x.exr", [part], writer="scenesem")
        assert np.array_equal(exr.read_exr(tmp_path / "x.exr")["mask"].select(("a", "b")), px)
