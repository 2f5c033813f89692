"""``semantics_cli.dataset``: frames of real renders and semantics, read lazily, checked, without USD."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from export_fixtures import H, W, id_masks, make_run

import semantics_cli.dataset as dataset
from semantics_cli.errors import DatasetError
from semantics_cli.io import exr
from semantics_cli.model import aovs


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("dataset"))


def test_sources_all_give_the_frames_in_order(run):
    by_pattern = dataset.open(run["pattern"])
    assert len(by_pattern) == 2 and [f.frame for f in by_pattern] == [1.0, 2.0]
    by_index = dataset.open(run["tmp"] / "semantics")  # a decode's *.index.jsonl (frame 1 only)
    assert [f.json_path.name for f in by_index] == ["scene.0001.json"]
    one = dataset.open(run["pattern"].replace("####", "0002"))
    assert len(one) == 1 and one[0].frame == 2.0 and one[-1].status == "failed"
    assert [f.frame for f in by_pattern[1:]] == [2.0] and by_pattern[-1].json_path == one[0].json_path
    with pytest.raises(IndexError):
        by_pattern[2]
    with pytest.raises(DatasetError, match="no file matches"):
        dataset.open(str(run["tmp"] / "semantics" / "other.####.json"))
    with pytest.raises(DatasetError, match="no semantics index"):
        dataset.open(run["tmp"] / "renders")


def test_arrays_equal_the_exr_read_directly(run):
    for frame in dataset.open(run["pattern"]):
        path = Path(run["renders"].replace("####", f"{int(frame.frame):04d}"))
        parts = exr.read_exr(path)
        np.testing.assert_array_equal(frame.beauty, parts[aovs.PART_BEAUTY].select(aovs.BEAUTY_CHANNELS).astype(np.float32))
        assert frame.beauty.dtype == np.float32 and frame.beauty.shape == (H, W, 4)
        mask = parts[aovs.PART_MASK]
        np.testing.assert_array_equal(frame.mask, mask.select(("mask.R", "mask.G", "mask.B")).astype(np.uint64))
        masks = id_masks(path)
        objects = frame.semantics["objects"]
        assert frame.ids.shape == (H, W) and frame.ids.dtype == np.int32
        np.testing.assert_array_equal(frame.ids == -1, mask.channel(aovs.ID_CHANNEL) == 0)
        for o in objects:  # every object's pixels, by JSON index, equal the id AOV's by path
            np.testing.assert_array_equal(frame.ids == o["index"], masks.get(o["path"], np.zeros((H, W), bool)))
            np.testing.assert_array_equal(frame.object_mask(o["path"]), frame.ids == o["index"])
        visible = {p for p, m in masks.items() if m.any()}
        got = frame.object_masks()
        assert set(got) == visible and all(np.array_equal(got[p], masks[p]) for p in visible)
        assert frame.object_pixels.tolist() == [o["visible_pixels"] for o in objects]


def test_lazy_reads_only_what_is_asked(run, tmp_path):
    folder = tmp_path / "lazy"
    shutil.copytree(run["tmp"] / "semantics", folder / "semantics")
    shutil.copytree(run["tmp"] / "renders", folder / "renders")
    pattern = str(folder / "semantics" / "scene.####.json")
    frames = dataset.open(pattern)
    (folder / "semantics" / "scene.0002.json").write_text("{broken")  # after open: not read yet
    (folder / "renders" / "scene.0001.exr").unlink()
    assert len(frames) == 2 and frames[1].frame == 2.0  # from the file name, nothing read
    first = frames[0]
    assert first.semantics["frame"] == 1 and first.status == "verified"  # the JSON alone is readable
    with pytest.raises(DatasetError, match="render missing"):
        _ = first.beauty
    with pytest.raises(DatasetError, match="not JSON"):
        _ = frames[1].semantics


def test_disagreeing_render_and_foreign_json_raise(run, tmp_path):
    folder = tmp_path / "bad"
    shutil.copytree(run["tmp"] / "renders", folder / "renders")
    (folder / "semantics").mkdir()
    doc = run["docs"][1]
    ball = next(o for o in doc["objects"] if o["path"] == "/World/Ball")
    changed = json.loads(json.dumps(doc))
    changed["objects"][ball["index"]]["visible_pixels"] += 1
    (folder / "semantics" / "a.json").write_text(json.dumps(changed))
    with pytest.raises(DatasetError, match=r"/World/Ball has \d+ id pixels, the JSON says"):
        _ = dataset.open(folder / "semantics" / "a.json")[0].ids
    (folder / "semantics" / "b.json").write_text(json.dumps({"schema": "other/2", "objects": []}))
    with pytest.raises(DatasetError, match="not a scenesem semantics JSON"):
        _ = dataset.open(folder / "semantics" / "b.json")[0].semantics
    small = json.loads(json.dumps(doc))
    small["resolution"] = [W // 2, H]
    (folder / "semantics" / "c.json").write_text(json.dumps(small))
    with pytest.raises(DatasetError, match=f"the render is {W}x{H}"):
        _ = dataset.open(folder / "semantics" / "c.json")[0].beauty


def test_readme_example_runs_without_pxr(run):
    """The README's example, verbatim but for its folder, in a fresh interpreter: it works and never imports pxr."""
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"```python\n(import semantics_cli\.dataset.*?)```", readme, re.S)
    assert block, "README: the dataset example is missing"
    code = block.group(1)
    assert len(code.strip().splitlines()) == 5
    code = code.replace('"out/"', repr(str(run["tmp"] / "semantics")))
    probe = code + (
        "\nassert image.shape[2] == 4 and ids.ndim == 2 and all(m.shape == ids.shape for m in masks.values())"
        "\nimport sys; assert not [m for m in sys.modules if m == 'pxr' or m.startswith('pxr.')], 'pxr imported'"
        "\nprint('ok', len(masks))"
    )
    res = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("ok ")


def test_a_copied_folder_reads_its_own_files_not_the_originals(run, tmp_path):
    """Indexes record absolute paths: a copy of a run folder used to read the original's JSONs and renders."""
    copy = tmp_path / "copy"
    shutil.copytree(run["tmp"], copy)
    frames = dataset.open(copy / "semantics")
    assert len(frames) == 1 and frames[0].json_path.parent == copy / "semantics"
    assert frames[0].render_path.parent == copy / "renders"
    in_place = dataset.open(run["tmp"] / "semantics")  # the original still reads its own
    assert in_place[0].json_path.parent.resolve() == (run["tmp"] / "semantics").resolve()


def test_gzip_compressed_semantics_read_like_plain_ones(run, tmp_path):
    """``decode -o 'x.####.json.gz'`` writes gzip-compressed semantics (``decode.write_semantics``); a dataset of
    such files reads the same documents, by pattern and one by one, and a damaged stream is refused in one line."""
    import gzip

    from semantics_cli.pipeline.decode import write_semantics

    plain = dataset.open(run["pattern"])
    for frame in plain:
        text = frame.json_path.read_text(encoding="utf-8")
        write_semantics(tmp_path / frame.json_path.name.replace(".json", ".json.gz"), text)
    pattern = str(tmp_path / Path(run["pattern"]).name.replace(".json", ".json.gz"))
    packed = dataset.open(pattern)
    assert [f.frame for f in packed] == [f.frame for f in plain]
    for a, b in zip(plain, packed, strict=True):
        assert b.json_path.suffix == ".gz"
        assert dataset.read_semantics(b.json_path) == dataset.read_semantics(a.json_path)
        assert gzip.decompress(b.json_path.read_bytes()) == a.json_path.read_bytes()
    bad = tmp_path / "bad.json.gz"
    bad.write_bytes(gzip.compress(b'{"schema": 1}')[:-6])
    with pytest.raises(DatasetError, match="damaged gzip"):
        dataset.read_semantics(bad)
