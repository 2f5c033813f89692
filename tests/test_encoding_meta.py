"""EncodingMeta: the one description of an encoding, as the layer stores it (read back through USD)."""

from pathlib import Path

import pytest
from pxr import Sdf, Vt  # noqa: I001  (conftest imported semantics_cli.usd first)

from semantics_cli.errors import SchemaError
from semantics_cli.model.encoding import LAYER_KEYS, EncodingMeta
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.usd.schema import META_PREFIX, encoding_meta
from tests.conftest import TABLE


def test_layer_keys_are_one_style():
    # camelCase, as USD's own keys: no underscores anywhere in the stored names
    assert all("_" not in key for key in LAYER_KEYS.values())
    assert len(set(LAYER_KEYS.values())) == len(LAYER_KEYS)


def test_encode_writes_every_field_and_reads_it_back(tmp_path):
    out = tmp_path / "e.usda"
    encode_scene(EncodeConfig(scene=TABLE, output=out, bits=8, frames="1,5", resolution=(64, 36), method="bbox"))
    layer = Sdf.Layer.FindOrOpen(str(out))
    stored = dict(layer.customLayerData)[META_PREFIX + "Camera"]
    assert set(stored) == set(LAYER_KEYS.values())  # nothing missing, nothing extra
    meta = encoding_meta(out)
    assert meta.name == "Camera" and meta.camera == "/Camera"
    assert meta.resolution == (64, 36) and (meta.width, meta.height) == (64, 36)
    assert (meta.bits, meta.layout, meta.method) == (8, "seed", "bbox")
    assert (meta.cols, meta.rows) == (16, 8) and (meta.section_rows, meta.section_cols) == (2, 4)  # 8 sections of 4x4 blocks
    assert meta.frames == (1.0, 5.0)
    assert meta.source == Path(TABLE).name and len(meta.source_sha256) == 64
    assert EncodingMeta.from_layer_dict(meta.name, meta.to_layer_dict()) == meta


def _layer_with(tmp_path, desc: dict) -> Path:
    layer = Sdf.Layer.CreateNew(str(tmp_path / "l.usda"))
    layer.customLayerData = {META_PREFIX + "cam": desc}
    layer.Save()
    return tmp_path / "l.usda"


def test_legacy_source_hash_key_still_reads(tmp_path):
    path = _layer_with(tmp_path, {"camera": "/c", "resolution": Vt.IntArray([8, 4]), "bits": 4,
                                  "source_sha256": "ab" * 32, "frames": Vt.DoubleArray([2.0])})
    meta = encoding_meta(path)
    assert meta.source_sha256 == "ab" * 32 and meta.frames == (2.0,)
    assert meta.layout == "seed" and meta.conform == "expand"  # defaults of keys the layer lacks


def test_damaged_description_is_one_line_schema_error(tmp_path):
    path = _layer_with(tmp_path, {"camera": "/c", "bits": 4})  # no resolution
    with pytest.raises(SchemaError, match="description of encoding 'cam' is damaged"):
        encoding_meta(path)
