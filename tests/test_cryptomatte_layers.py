"""Cryptomatte layers in EXR files: ours read back, foreign producers, hand-made headers."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semantics_cli.errors import ImageError
from semantics_cli.io import cryptomatte as cm
from semantics_cli.io import cryptomatte_layers as layers
from semantics_cli.io import exr
from tests.conftest import CORPUS as SHARED_CORPUS

CORPUS = SHARED_CORPUS / "cryptomatte"
needs_corpus = pytest.mark.skipif(
    not (CORPUS / "multichannel.exr").exists(), reason="Cryptomatte corpus absent"
)

H, W = 24, 40


def bits(a: np.ndarray) -> np.ndarray:
    """Raw bits, so float comparisons are exact (NaN and -0.0 included)."""
    return a.view({2: np.uint16, 4: np.uint32}[a.dtype.itemsize])


@pytest.fixture
def frame_parts():
    """A HALF beauty, a UINT mask and our CryptoObject part (6 ranks of 30 objects)."""
    rng = np.random.default_rng(0)
    names = [f"/World/obj_{i}" for i in range(30)]
    objects = np.concatenate([[0.0], cm.id_float(names)]).astype(np.float32)
    ids = objects[rng.integers(0, len(objects), (H, W, 6))]  # 0.0: no object in that rank
    coverage = np.where(ids != 0, rng.random((H, W, 6)) / 6, 0).astype(np.float32)
    parts = [
        exr.ExrPart("beauty", ("R", "G", "B", "A"), np.zeros((H, W, 4), np.float16), "half"),
        exr.ExrPart("mask", ("mask.R",), np.zeros((H, W, 1), np.uint32), "uint"),
        layers.cryptomatte_part("CryptoObject", ids, coverage, names),
    ]
    return parts, names


def test_our_cryptomatte_reads_back(tmp_path, frame_parts):
    parts, names = frame_parts
    path = tmp_path / "frame.exr"
    exr.write_exr(path, parts)
    assert layers.list_cryptomatte_layers(path) == ["CryptoObject"]
    layer = layers.read_cryptomatte(path)  # the only layer
    crypto = parts[-1]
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
    assert layers.list_cryptomatte_layers(path) == ["L"]
    with pytest.raises(ImageError, match="HALF ID channels cannot hold Cryptomatte IDs"):
        layers.read_cryptomatte(path)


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
    layer = layers.read_cryptomatte(tmp_path / "f.exr", "asset")
    assert layer.channel_suffixes == ("red", "green", "blue", "alpha") and layer.ranks == 4
    assert layer.key == "1a2b3c4" and layer.manifest == cm.manifest(names)
    np.testing.assert_array_equal(bits(layer.ids), bits(ids))
    expected = np.where(ids == cm.id_float(["left"])[0], cov, 0).sum(axis=-1)
    np.testing.assert_allclose(layer.matte("left"), expected, rtol=1e-6)
    with pytest.raises(ImageError, match="no Cryptomatte layer 'object'"):
        layers.read_cryptomatte(tmp_path / "f.exr", "object")


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"manif_file": "../asset.json"}, "without ./ or ../"),
        ({"manif_file": "./asset.json"}, "without ./ or ../"),
        ({"manif_file": "/abs/asset.json"}, "without ./ or ../"),  # an absolute path is refused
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
        layers.read_cryptomatte(tmp_path / "f.exr")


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
        layers.read_cryptomatte(tmp_path / "f.exr")


# --- other renderers' files ---------------------------------------------------------------------


@needs_corpus
def test_corpus_multichannel_layers_and_manifest():
    path = CORPUS / "multichannel.exr"
    assert layers.list_cryptomatte_layers(path) == ["crypto_asset", "crypto_material", "crypto_object"]
    with pytest.raises(ImageError, match="crypto_asset, crypto_material, crypto_object"):
        layers.read_cryptomatte(path)
    layer = layers.read_cryptomatte(path, "crypto_object")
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
    assets = layers.read_cryptomatte(path, "crypto_asset")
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
    layer = layers.read_cryptomatte(CORPUS / "sidecar_manifest.exr")
    sidecar = json.loads((CORPUS / "sidecar_manifest.crypto_asset.json").read_text())
    assert layer.name == "crypto_asset" and layer.manifest == sidecar and len(layer.manifest) == 8
    assert layer.channel_suffixes == ("red", "green", "blue", "alpha")
    assert cm.manifest(list(sidecar)) == sidecar
    for name in ["default", "leftAsset", "rightAsset"]:
        assert layer.matte(name).sum() > 100


@needs_corpus
def test_corpus_special_characters():
    layer = layers.read_cryptomatte(CORPUS / "special_chars.exr")
    names = list(layer.manifest)
    assert 'name containing a "quote"  ' in names and "name_containing/slash" in names and "равнина" in names
    assert cm.manifest(names) == layer.manifest
    assert all(layer.matte(name).sum() > 50 for name in names)

