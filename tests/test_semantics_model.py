"""semantics/model: the JSON document of one frame and its deterministic serialisation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semantics_cli.errors import DecodeError
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.pipeline.semantics import model as sem


def _semantics(codes: np.ndarray, bits: int) -> sem.FrameSemantics:
    grid = BlockGrid(bits, "seed", 32, 32) if bits <= 16 else BlockGrid(bits, "square", 256, 256)
    k = codes.shape[0]
    table = sem.ObjectTable(tuple(f"/o{i}" for i in range(k)), tuple(f"/o{i}" for i in range(k)), ((),) * k,
                            np.ones(k, bool), np.tile(np.eye(4), (k, 1, 1)), codes, bits,
                            bounds=np.tile([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], (k, 1, 1)))
    stats = sem.PixelStats(np.zeros(k, np.int64), np.zeros((k, 4), np.int64), np.zeros(k, bool))
    pairs = sem.BlockPairs(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0),
                           np.zeros(0), np.zeros(0, bool), np.zeros(0, np.int8), np.zeros(0, bool))
    return sem.FrameSemantics(1.0, "r.exr", grid, "cam", sem.SourceInfo("mask", "test"), None, table, stats, pairs,
                              sem.Verification(status="verified"), 10.0, np.ones(grid.num_blocks, np.int64))


def test_64_bit_codes_survive_json_as_integers_and_hex():
    codes = np.array([[2**64 - 1, 2**53 + 1, 1], [2**63, 0, 2**62 + 3]], dtype=np.uint64)
    text = sem.dumps(_semantics(codes, 64).to_dict())
    doc = json.loads(text)
    for o, code in zip(doc["objects"], codes.tolist(), strict=True):
        m = o["mask"]
        assert [m["r"], m["g"], m["b"]] == code
        assert [int(m[c + "_hex"], 16) for c in "rgb"] == code and all(len(m[c + "_hex"]) == 16 for c in "rgb")
    assert doc["objects"][0]["mask"]["r_hex"] == "f" * 16
    assert doc["objects"][0]["neighbours"] == [{"index": 1, "path": "/o1", "distance": 0.0, "gap": 0.0}]


def test_dumps_refuses_nan_and_is_stable():
    with pytest.raises(DecodeError, match="non-finite"):
        sem.dumps({"x": float("nan")})
    assert sem.dumps({"b": 1, "a": [1.5, None]}) == '{"a":[1.5,null],"b":1}\n'
