"""``scenesem export coco`` end to end on a labelled stage: real encode, Embree render, decode, then the COCO API.

Expected values come from elsewhere than the exporter: masks from the EXR's
``id.object`` channel and its manifest read directly, labels from the stage
through the UsdSemantics API, bboxes from ``np.nonzero`` of those masks, the
PNG from the closed-form sRGB formula, and pycocotools for everything COCO.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from export_fixtures import H, W, id_masks, make_run, usd_category
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO

from semantics_cli.cli.app import cli
from semantics_cli.errors import DatasetError, OutputError
from semantics_cli.io import exr, images
from semantics_cli.model import aovs
from semantics_cli.tools.export.coco import UNLABELED, CocoConfig, export_coco

from pxr import Usd  # noqa: E402  isort: skip

# pycocotools 2.0.11's annToMask passes copy=False to a numpy 2 __array__ (harmless; its own warning)
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation doesn't accept a copy keyword")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("coco"))


def export(run, name, **kw) -> tuple[Path, object]:
    out = run["tmp"] / name
    source = kw.pop("source") if "source" in kw else run["pattern"]
    report = export_coco(CocoConfig(source=source, output=out, workers=kw.pop("workers", 1), **kw))
    return out, report


def load_coco(out: Path) -> COCO:
    return COCO(str(out / "annotations.json"))


def test_coco_api_masks_bboxes_categories_equal_the_id_aov_and_usd(run):
    out, report = export(run, "all", include_unverified=True)
    coco = load_coco(out)
    stage = Usd.Stage.Open(str(run["stage"]))
    assert report.images == 2 and len(coco.imgs) == 2
    seen_categories = set()
    for img in coco.imgs.values():
        exr_path = (out / img["exr_file"]).resolve()
        assert exr_path == Path(run["renders"].replace("####", f"{int(img['frame']):04d}")).resolve()
        masks = id_masks(exr_path)
        visible = {p for p, m in masks.items() if m.any()}
        anns = coco.loadAnns(coco.getAnnIds(imgIds=[img["id"]]))
        assert {a["attributes"]["prim_path"] for a in anns} == visible  # one per visible object, none else
        assert "/World/Far" not in visible and "/World/Box" in visible and "/World/Table/Leg" in visible
        for a in anns:
            path = a["attributes"]["prim_path"]
            got = coco.annToMask(a).astype(bool)
            np.testing.assert_array_equal(got, masks[path])
            ys, xs = np.nonzero(masks[path])
            assert a["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
            assert a["area"] == masks[path].sum() == mask_utils.area(a["segmentation"])
            assert a["iscrowd"] == 0
            expected = usd_category(stage, path, "class") or UNLABELED
            assert coco.cats[a["category_id"]]["name"] == expected
            seen_categories.add(expected)
    assert {"tabletop", "table", "ball", UNLABELED} <= seen_categories  # own label, inherited, plain, none
    assert sorted(c["name"] for c in coco.cats.values()) == sorted({"tabletop", "table", "ball", UNLABELED})


def test_images_are_the_tonemapped_beauty(run):
    out, _ = export(run, "reinhard", tonemap="reinhard", exposure=1.0, include_unverified=True)
    coco = load_coco(out)
    for img in coco.imgs.values():
        beauty = exr.read_exr(out / img["exr_file"])[aovs.PART_BEAUTY].select(("R", "G", "B"))
        y = np.maximum(beauty.astype(np.float64), 0) * 2.0
        v = y / (1 + y)
        srgb = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
        png, info = images.read_image_any(out / "images" / img["file_name"])
        assert info.dtype == "uint8" and png.shape == (H, W, 3) and (img["width"], img["height"]) == (W, H)
        np.testing.assert_array_equal(png, np.round(srgb * 255).astype(np.uint8))
        assert png.max() > 0


def test_unverified_frames_are_skipped_and_counted(run):
    out, report = export(run, "verified")
    coco = load_coco(out)
    assert [img["frame"] for img in coco.imgs.values()] == [1.0]
    assert report.skipped == {"failed": 1} and "skipped 1 failed frame(s)" in report.summary()
    assert sorted(os.listdir(out / "images")) == ["scene.0001.png"]


def test_taxonomy_and_skip_unlabeled(run):
    out, report = export(run, "material", taxonomy="material", skip_unlabeled=True, include_unverified=True)
    coco = load_coco(out)
    names = {coco.cats[a["category_id"]]["name"]: a["attributes"]["prim_path"] for a in coco.anns.values()}
    assert names == {"wood": "/World/Table/Top", "rubber": "/World/Ball"}
    assert {c["supercategory"] for c in coco.cats.values()} == {"material"}
    # the leg and the box have no material label: skipped and counted (2 per frame)
    assert report.unlabeled_skipped == 4 and "4 unlabeled object(s) skipped" in report.summary()


def test_blocks_keep_the_tile_semantics(run):
    out, _ = export(run, "blocks", blocks=True, include_unverified=True)
    coco = load_coco(out)
    for img in coco.imgs.values():
        doc = run["docs"][int(img["frame"])]
        fb = img["frameblocks"]
        assert (fb["cols"], fb["rows"], fb["bits"]) == (doc["cols"], doc["rows"], 8)
        assert fb["bounds"] == doc["blocks"]["bounds"] and len(fb["start"]) == doc["blocks"]["count"] + 1
        masks = id_masks((out / img["exr_file"]).resolve())
        ann_path = {a["id"]: a["attributes"]["prim_path"] for a in coco.imgToAnns[img["id"]]}
        for b in range(doc["blocks"]["count"]):  # a few dozen blocks: brute force per block
            x0, y0, x1, y1 = fb["bounds"][b]
            lo, hi = fb["start"][b], fb["start"][b + 1]
            got = {ann_path[a]: n for a, n in zip(fb["annotation_ids"][lo:hi], fb["pixels"][lo:hi], strict=True)}
            expect = {p: int(m[y0:y1, x0:x1].sum()) for p, m in masks.items() if m[y0:y1, x0:x1].any()}
            assert got == expect


def test_run_folder_source_and_two_workers_give_the_same_dataset(run, tmp_path):
    # a run-style folder: semantics/index.jsonl with absolute paths that moved (found beside the index)
    folder = tmp_path / "moved-run"
    shutil.copytree(run["tmp"] / "semantics", folder / "semantics")
    shutil.copytree(run["tmp"] / "renders", folder / "renders")
    lines = [json.dumps({"frame": t, "json": f"/nowhere/scene.{t:04d}.json", "status": "done"}) for t in (1, 2)]
    lines.append(json.dumps({"frame": 3, "json": None, "status": "error", "error": "worker lost"}))
    (folder / "semantics" / "index.jsonl").write_text("\n".join(lines) + "\n")
    a, rep_a = export({"tmp": tmp_path}, "one", source=str(folder), include_unverified=True, blocks=True)
    b, rep_b = export({"tmp": tmp_path}, "two", source=str(folder), include_unverified=True, blocks=True, workers=2)
    assert rep_a.failed_in_run == 1 and "1 frame(s) failed in the run" in rep_a.summary()
    assert rep_b.workers == 2
    assert (a / "annotations.json").read_bytes() == (b / "annotations.json").read_bytes()
    for name in os.listdir(a / "images"):
        assert (a / "images" / name).read_bytes() == (b / "images" / name).read_bytes()


def test_cli_exports_and_reports(run, tmp_path):
    out = tmp_path / "cli"
    res = CliRunner().invoke(cli, ["export", "coco", run["pattern"], "-o", str(out), "--tonemap", "aces"])
    assert res.exit_code == 0, res.output
    assert "exported 1 images" in res.output and "skipped 1 failed frame(s)" in res.output
    assert len(load_coco(out).imgs) == 1
    again = CliRunner().invoke(cli, ["export", "coco", run["pattern"], "-o", str(out), "--include-unverified"])
    assert again.exit_code == 0, again.output  # an earlier export is replaced
    assert len(load_coco(out).imgs) == 2 and sorted(os.listdir(out)) == ["annotations.json", "images"]
    help_text = CliRunner().invoke(cli, ["export", "coco", "--help"]).output
    assert "pycocotools" in help_text and "Examples" in help_text


# ------------------------------------------------------------------ bad input
def bad_case(run, tmp_path, kind: str) -> Path:
    """A copy of frame 1 broken one way; returns the JSON pattern."""
    folder = tmp_path / kind
    shutil.copytree(run["tmp"] / "renders", folder / "renders")
    (folder / "semantics").mkdir()
    src = Path(run["pattern"].replace("####", "0001"))
    doc = json.loads(src.read_text())
    if kind == "foreign":
        doc = {"images": [], "annotations": []}  # somebody else's JSON
    elif kind == "missing-render":
        (folder / "renders" / "scene.0001.exr").unlink()
    elif kind == "manifest":
        # the render's manifest names another object set: rewrite the mask part's header
        path = folder / "renders" / "scene.0001.exr"
        parts = exr.read_exr(path)
        mask = parts[aovs.PART_MASK]
        manifest = json.loads(mask.attributes[aovs.H_ID_MANIFEST])
        manifest = {k: v.replace("/World/Ball", "/World/Other") for k, v in manifest.items()}
        attrs = dict(mask.attributes, **{aovs.H_ID_MANIFEST: json.dumps(manifest)})
        parts[aovs.PART_MASK] = exr.ExrPart(mask.name, mask.channels, mask.pixels, mask.dtype, attrs)
        exr.write_exr(path, list(parts.values()))
    (folder / "semantics" / "scene.0001.json").write_text(json.dumps(doc))
    return folder


@pytest.mark.parametrize("kind, message", [
    ("foreign", "not a scenesem semantics JSON"),
    ("missing-render", "render missing"),
    ("manifest", "/World/Ball has 0 id pixels"),
])  # fmt: skip
def test_bad_input_one_line_exit_1_nothing_written(run, tmp_path, kind, message):
    folder = bad_case(run, tmp_path, kind)
    pattern = str(folder / "semantics" / "scene.####.json")
    out = tmp_path / f"out-{kind}"
    res = CliRunner().invoke(cli, ["export", "coco", pattern, "-o", str(out)])
    assert res.exit_code == 1, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1 and "Traceback" not in res.output
    assert not out.exists()  # created by the export, removed with everything in it
    # an earlier export in the folder survives a failed one untouched
    good, _ = export(run, f"keep-{kind}")
    before = {p: (good / p).read_bytes() for p in ["annotations.json", "images/scene.0001.png"]}
    with pytest.raises(DatasetError, match=message):
        export_coco(CocoConfig(source=pattern, output=good, workers=1))
    assert {p: (good / p).read_bytes() for p in before} == before
    assert sorted(os.listdir(good)) == ["annotations.json", "images"]  # no staging folder left


def test_refuses_a_folder_that_is_not_an_export(run, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    with pytest.raises(OutputError, match="notes.txt"):
        export_coco(CocoConfig(source=run["pattern"], output=tmp_path / "mine", workers=1))
    assert os.listdir(tmp_path / "mine") == ["notes.txt"]
    with pytest.raises(DatasetError, match="no frame to export"):
        export_coco(CocoConfig(source=run["pattern"].replace("####", "0002"), output=tmp_path / "none", workers=1))
    assert not (tmp_path / "none").exists()


def test_json_without_taxonomies_uses_its_flat_labels(run, tmp_path):
    """A semantics JSON written before `taxonomies` existed: the first flat label, whatever the taxonomy."""
    folder = tmp_path / "old"
    shutil.copytree(run["tmp"] / "renders", folder / "renders")
    (folder / "semantics").mkdir()
    doc = json.loads(json.dumps(run["docs"][1]))
    for o in doc["objects"]:
        del o["taxonomies"]
    (folder / "semantics" / "scene.0001.json").write_text(json.dumps(doc))
    out, report = export({"tmp": tmp_path}, "old-out", source=str(folder / "semantics" / "scene.0001.json"))
    coco = load_coco(out)
    flat = {o["path"]: (o["labels"] or [UNLABELED])[0] for o in doc["objects"]}
    assert all(coco.cats[a["category_id"]]["name"] == flat[a["attributes"]["prim_path"]] for a in coco.anns.values())
    assert report.flat_label_frames == 1 and "used their flat labels" in report.summary()
