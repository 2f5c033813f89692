"""The peers section's reference store: keys that name what a reference depends on, files that round-trip."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from semantics_cli.tools.bench.references import ReferenceStore, frame_digest, own_references, source_digest

DATA = Path(__file__).resolve().parents[1] / "data" / "table.usda"


@pytest.fixture(scope="module")
def frames():
    from semantics_cli.usd.stage import StageScene

    st = StageScene.open(str(DATA))
    cam_path = st.cameras()[0]
    return (st.frame(30.0), st.camera(cam_path, 30.0, 64, 36), st.frame(30.0), st.frame(31.0),
            st.camera(cam_path, 30.0, 64, 48))


def test_frame_digest_names_the_frame_and_camera(frames):
    f30, cam, f30_again, f31, cam_wide = frames
    assert f30 is not f30_again
    assert frame_digest(f30, cam) == frame_digest(f30_again, cam)
    assert frame_digest(f30, cam) != frame_digest(f31, cam)  # the table is animated between 30 and 31
    assert frame_digest(f30, cam) != frame_digest(f30, cam_wide)
    moved = f30.vertices.copy()
    moved[0, 0] = np.nextafter(moved[0, 0], np.inf)  # one vertex, one ulp
    assert frame_digest(dataclasses.replace(f30, vertices=moved), cam) != frame_digest(f30, cam)
    # messages for the user are not inputs of a render
    noted = dataclasses.replace(f30, warnings=[*f30.warnings, "a note"])
    assert frame_digest(noted, cam) == frame_digest(f30, cam)


def test_source_digest_follows_file_contents(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.py").write_text("y = 2\n")
    (pkg / "notes.txt").write_text("not code")
    first = source_digest([pkg])
    (pkg / "notes.txt").write_text("changed, still not code")
    assert source_digest([pkg]) == first
    (pkg / "sub" / "b.py").write_text("y = 3\n")
    assert source_digest([pkg]) != first
    assert source_digest([pkg / "a.py"]) != source_digest([pkg])


def _key(**over):
    key = {"renderer": "scenesem", "code": "v1", "filter": "gaussian", "frame": "f", "resolution": [4, 2],
           "max_depth": 8, "half_spp": 8, "seeds": [1001, 2002]}
    return {**key, **over}


def test_store_round_trip_and_misses(tmp_path):
    store = ReferenceStore(tmp_path / "refs")
    img = np.random.default_rng(3).random((2, 4, 3))
    assert store.load(_key()) is None
    store.save(_key(), img, 12.5)
    got, secs = store.load(_key())
    assert np.array_equal(got, img) and got.dtype == img.dtype and secs == 12.5
    assert store.load(_key(code="v2")) is None
    assert store.load(_key(filter="box")) is None
    # a file under another key's name (a hash collision, a copied file) is never used
    shutil.copy(store.path(_key()), store.path(_key(max_depth=9)))
    assert store.load(_key(max_depth=9)) is None
    # an unreadable file is a miss, then overwritten
    store.path(_key(seeds=[1, 2])).write_bytes(b"not a zip")
    assert store.load(_key(seeds=[1, 2])) is None
    store.save(_key(seeds=[1, 2]), img, 1.0)
    assert store.load(_key(seeds=[1, 2])) is not None
    nothing = ReferenceStore(None)
    nothing.save(_key(), img, 1.0)
    assert nothing.load(_key()) is None and nothing.path(_key()) is None


def test_own_references_renders_once_interleaved(tmp_path):
    calls = []

    def renderer(name, scale):
        def render(spp, seed):
            calls.append((name, spp, seed))
            return np.full((2, 3), scale * seed + spp, dtype=np.float64), 0.25 * spp
        return render

    renders = {"a": renderer("a", 1.0), "b": renderer("b", 10.0)}
    store = ReferenceStore(tmp_path)

    def key_of(name):
        return _key(renderer=name)

    ref, secs, cached = own_references(store, renders, key_of, 8, (1001, 2002))
    assert calls == [("a", 8, 1001), ("b", 8, 1001), ("a", 8, 2002), ("b", 8, 2002)]
    assert cached == set()
    assert np.all(ref["a"] == 0.5 * (1001 + 2002) + 8) and np.all(ref["b"] == 5.0 * (1001 + 2002) + 8)
    assert secs == {"a": 4.0, "b": 4.0}
    calls.clear()
    again, secs2, cached2 = own_references(store, renders, key_of, 8, (1001, 2002))
    assert calls == [] and cached2 == {"a", "b"} and secs2 == secs
    assert all(np.array_equal(again[k], ref[k]) for k in ref)
    # a new renderer is rendered alone; the stored ones are read
    renders["c"] = renderer("c", 2.0)
    _, _, cached3 = own_references(store, renders, key_of, 8, (1001, 2002))
    assert cached3 == {"a", "b"} and calls == [("c", 8, 1001), ("c", 8, 2002)]
