"""semantics/records: the objects' JSON text written column-wise equals dumps of the dict records, byte for byte."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.pipeline.semantics import geometry, records
from semantics_cli.pipeline.semantics import model as sem
from semantics_cli.pipeline.semantics.motion import ObjectMotion


def _frame(k: int, seed: int, bits: int = 12, motion: bool = True, crypto: bool = False) -> sem.FrameSemantics:
    """A frame of k objects holding every case a record has: unnamed and unanchored objects, labels and
    taxonomies shorter than the table, absent objects, non-finite transforms and bounds, -0.0, tiny and huge
    values, codes wider than bits / 4 hex digits, a code shared by more than MAX_SHARED_PATHS objects, block
    pairs of every kind, cut neighbour lists, motion with missing sides."""
    rng = np.random.default_rng(seed)
    grid = BlockGrid(bits, "seed", 64, 48)
    paths = tuple(None if i % 17 == 5 else f"/World/Obj_{i}/Ünïcode \"q\"" if i % 11 == 3 else f"/World/o{i}"
                  for i in range(k))
    anchors = tuple(None if i % 7 == 2 else p for i, p in enumerate(paths))
    labels = tuple(("chair", "wood") if i % 3 else ("lamp",) for i in range(k - 4))
    tax = tuple(((("class", ("chair", "furniture")),) if i % 2 else (("class", ("lamp",)), ("style", ("x",))))
                for i in range(k - 7))
    present = rng.random(k) > 0.1
    wfo = np.tile(np.eye(4), (k, 1, 1))
    wfo[:, :3, :3] = rng.normal(size=(k, 3, 3))
    wfo[:, :3, 3] = rng.uniform(-30, 30, (k, 3))
    wfo[1, 0, 3] = -0.0
    wfo[2, 0, 3] = 1e-300
    wfo[4, 1, 3] = 1.5e17
    wfo[6] = np.nan  # missing from the stage
    centres = rng.uniform(-5, 5, (k, 3))
    centres[: k // 4] = np.round(centres[: k // 4])  # equal distances: ties broken by index
    half = rng.uniform(0.1, 1.0, (k, 1, 3))
    bounds = np.concatenate([centres[:, None] - half, centres[:, None] + half], axis=1)
    bounds[8] = np.nan  # no geometry
    codes = rng.integers(0, 2**(bits + 2), (k, 3)).astype(np.uint64)
    table = sem.ObjectTable(paths, anchors, labels, present, wfo, codes, bits,
                            crypto_ids=rng.integers(0, 2**32, k).astype(np.uint32) if crypto else None,
                            bounds=bounds, taxonomies=tax)
    visible = rng.integers(0, 50, k)
    has_loose = rng.random(k) > 0.2
    loose = rng.uniform(-3, 70, (k, 4))
    loose[3, 2] = np.inf
    unocc = visible + rng.integers(0, 30, k)
    unocc[::9] = 0
    stats = sem.PixelStats(visible, rng.integers(0, 60, (k, 4)), visible > 0, loose, has_loose, unocc)
    m = 5 * k
    pb = np.sort(rng.integers(0, grid.num_blocks, m))
    pairs = sem.BlockPairs(pb, rng.integers(0, k, m), rng.integers(0, 9, m), rng.random(m), rng.random(m),
                           rng.random(m) > 0.3, rng.integers(0, 3, m).astype(np.int8), rng.random(m) > 0.5)
    shares = [list(range(10, 10 + 40)), [60, 3, 61], [k - 1, k - 2]] if k > 61 else [[k - 1, k - 2]]
    mot = None
    if motion:
        flow = {s: rng.normal(size=(k, 2)) for s in ("fwd", "bwd")}
        flow["fwd"][::5] = np.nan
        bnd = {s: rng.normal(size=(k, 2)) for s in ("fwd", "bwd")}
        bnd["bwd"][1::4, 1] = np.nan
        mot = ObjectMotion(flow, {s: rng.integers(0, 100, k) for s in ("fwd", "bwd")}, bnd, 1.0, 2.0, None)
    return sem.FrameSemantics(1.0, "r.exr", grid, "cam", sem.SourceInfo("mask", "test"), None, table, stats, pairs,
                              sem.Verification(status="verified"), 3.0, np.ones(grid.num_blocks, np.int64),
                              shares=shares, motion=mot)


def _both(frame: sem.FrameSemantics, chunk: int) -> tuple[str, str]:
    tf = frame._transforms()
    cols = frame._columns(tf)
    paths = records.paths_text(frame.objects.paths)
    text = ",".join(records.records_text(cols, c0, min(cols.size, c0 + chunk), paths)
                    for c0 in range(0, cols.size, chunk))
    return text, records.dicts_text(list(records.object_dicts(cols)))


@pytest.mark.parametrize(("k", "seed", "bits", "motion", "crypto", "chunk"), [
    (120, 0, 12, True, False, 4096), (120, 1, 16, False, True, 7), (300, 2, 8, True, True, 64), (12, 3, 12, False, False, 1),
])  # fmt: skip
def test_column_text_equals_the_dict_records(k, seed, bits, motion, crypto, chunk):
    text, want = _both(_frame(k, seed, bits, motion, crypto), chunk)
    assert text == want
    recs = json.loads(f"[{text}]")
    assert len(recs) == k and [r["index"] for r in recs] == list(range(k))
    if k > 60:
        member = recs[12]  # a member of the 40-object group: 32 of the others listed, 39 counted
        assert member["shares_code_count"] == 39 and len(member["shares_code_with"]) == records.MAX_SHARED_PATHS
        assert recs[12]["path"] not in member["shares_code_with"]


def test_the_document_text_equals_the_dump_of_its_dict():
    frame = _frame(200, 4)
    assert frame.to_json() == sem.dumps(frame.to_dict())


def test_neighbour_batches_and_grids_agree_with_brute_force(monkeypatch):
    """Small candidate batches (many per block of queries) and clustered points (queries answered in later,
    wider grids) give the brute force's nearest 32, ties by index."""
    rng = np.random.default_rng(7)
    pos = np.concatenate([rng.uniform(0, 10, (900, 3)), rng.uniform(40, 41, (100, 3)), np.round(rng.uniform(0, 4, (200, 3)))])
    present = rng.random(pos.shape[0]) > 0.05
    monkeypatch.setattr(geometry, "CANDIDATE_BUDGET", 997)
    table = geometry.neighbour_table(pos, present, 25.0, 32)
    for i in range(0, pos.shape[0], 7):  # test-side reference on every 7th object
        a, z = table.start[i], table.start[i + 1]
        if not present[i]:
            assert a == z
            continue
        d = np.linalg.norm(pos - pos[i], axis=1)
        ok = np.flatnonzero(present & (d <= 25.0) & (np.arange(pos.shape[0]) != i))
        want = ok[np.lexsort((ok, d[ok]))]
        assert table.index[a:z].tolist() == want[:32].tolist()
        assert table.cut[i] == (want.size > 32)
        assert np.array_equal(table.distance[a:z], d[want[:32]])
