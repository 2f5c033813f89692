"""The `decode`, `show` and `corpus` commands on real files, and decode's exact-set checks.

Commands run through click's CliRunner (the installed entry point's code); every
broken input must give one line, exit 1, no traceback and no output file.
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pxr import Sdf, Vt  # noqa: E402, I001

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.cli.app import cli
from semantics_cli.io.images import read_image_any
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from tests.conftest import TABLE

LEG = "/Table/OuterTable/Legs/Leg_03"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    d = tmp_path_factory.mktemp("clitools")
    encode_scene(EncodeConfig(scene=TABLE, output=d / "enc.usda", frames="1", resolution=(160, 90), bits=8))
    render_sequence(RenderJobConfig(scene=d / "enc.usda", output=str(d / "r.####.exr"), spp=1, max_depth=1))
    return d


def one_line_error(res) -> str:
    assert res.exit_code == 1, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    text = res.output.strip()
    assert "Traceback" not in text
    return text


# ---------------------------------------------------------------- decode
def test_decode_cli_verifies_and_writes_the_json(rendered, tmp_path):
    res = CliRunner().invoke(cli, ["decode", str(rendered / "enc.usda"), str(rendered / "r.####.exr"),
                                   "-o", str(tmp_path / "s.####.json")])
    assert res.exit_code == 0, res.output
    assert "1/1 frames verified" in res.output or "verified" in res.output
    doc = json.loads((tmp_path / "s.0001.json").read_text())
    assert doc["verification"]["status"] == "verified" and doc["provenance"]["spp"] == 1
    assert [json.loads(x)["status"] for x in (tmp_path / "s.index.jsonl").read_text().splitlines()] == ["verified"]


def test_decode_cli_missing_render_is_one_line(rendered, tmp_path):
    res = CliRunner().invoke(cli, ["decode", str(rendered / "enc.usda"), str(tmp_path / "none.####.exr"),
                                   "-o", str(tmp_path / "s.####.json")])
    text = one_line_error(res)
    assert "missing" in text and not (tmp_path / "s.0001.json").exists()


def test_decode_cli_foreign_stage_is_one_line(tmp_path):
    res = CliRunner().invoke(cli, ["decode", str(TABLE), str(tmp_path / "r.####.exr"), "-o",
                                   str(tmp_path / "s.####.json")])
    text = one_line_error(res)
    assert len(text.splitlines()) == 1 and "encoding" in text
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ show
def test_show_cli_writes_the_sheet(rendered, tmp_path):
    out = tmp_path / "sheet.png"
    res = CliRunner().invoke(cli, ["show", str(rendered / "r.0001.exr"), "-o", str(out), "--prim", LEG])
    assert res.exit_code == 0, res.output
    assert res.output.strip() == f"wrote {out} (324x184)"
    px, _ = read_image_any(out)
    assert px.shape[:2] == (184, 324)


@pytest.mark.parametrize("args, words", [
    (["--prim", "/No/Such"], "not in this frame"),
    ([], "no such file"),
])
def test_show_cli_bad_input_is_one_line(rendered, tmp_path, args, words):
    frame = rendered / "r.0001.exr" if args else tmp_path / "missing.exr"
    out = tmp_path / "sheet.png"
    res = CliRunner().invoke(cli, ["show", str(frame), "-o", str(out), *args])
    text = one_line_error(res)
    assert words in text.lower() and len(text.splitlines()) == 1
    assert not out.exists()


# ------------------------------------------------------- the exact set
def _edit_blocks(src: Path, dst: Path, path: str, edit) -> list[int]:
    """Copy the encoded layer with ``edit(blocks)`` applied to ``path``'s :blocks at frame 1."""
    shutil.copy(src, dst)
    layer = Sdf.Layer.FindOrOpen(str(dst))
    attr = layer.GetAttributeAtPath(f"{path}.frameblock:Camera:blocks")
    blocks = [int(b) for b in layer.QueryTimeSample(attr.path, 1.0)]
    new = edit(blocks)
    layer.SetTimeSample(attr.path, 1.0, Vt.UIntArray(new))
    layer.Save()
    return new


def _code_of(enc_path: Path, path: str):
    layer = Sdf.Layer.FindOrOpen(str(enc_path))
    return [int(layer.QueryTimeSample(Sdf.Path(f"{path}.frameblock:Camera:{c}"), 1.0)) for c in "rgb"]


def test_blocks_the_code_does_not_claim_fail(rendered, tmp_path):
    from semantics_cli.frameblock.codec import BlockGrid

    grid = BlockGrid(8, "seed", 160, 90)
    r, g, b = _code_of(rendered / "enc.usda", LEG)
    ri, gi, bi = grid.bit_indices(grid.block_rows, grid.block_cols)
    claimed = ((r >> ri) & 1) & ((g >> gi) & 1) & ((b >> bi) & 1)
    foreign = int(np.flatnonzero(claimed == 0)[0])  # a block the leg's code does not claim (the test's own decode)
    enc = tmp_path / "enc.usda"
    _edit_blocks(rendered / "enc.usda", enc, LEG, lambda bl: sorted(set(bl) | {foreign}))
    res = CliRunner().invoke(cli, ["decode", str(enc), str(rendered / "r.####.exr"), "-o",
                                   str(tmp_path / "s.####.json")])
    assert res.exit_code == 1
    v = json.loads((tmp_path / "s.0001.json").read_text())["verification"]
    assert v["status"] == "failed" and v["exact_set"]["not_claimed"] == 1
    assert v["exact_set"]["items"] == [{"index": v["exact_set"]["items"][0]["index"], "path": LEG,
                                        "block_count": 1, "blocks": [foreign]}]
    assert any("blocks its r, g, b do not claim" in f for f in v["failures"])


def test_visible_blocks_outside_the_exact_set_are_a_note(rendered, tmp_path):
    enc = tmp_path / "enc.usda"
    # the leg's first visible block, read from the honest decode of the test's own JSON
    res = CliRunner().invoke(cli, ["decode", str(rendered / "enc.usda"), str(rendered / "r.####.exr"), "-o",
                                   str(tmp_path / "h.####.json")])
    assert res.exit_code == 0
    honest = json.loads((tmp_path / "h.0001.json").read_text())
    k = next(o["index"] for o in honest["objects"] if o["path"] == LEG)
    bo = honest["block_objects"]
    seen = [b for b, o, p in zip(bo["block"], bo["object"], bo["pixels"], strict=True) if o == k and p > 0]
    assert seen
    _edit_blocks(rendered / "enc.usda", enc, LEG, lambda bl: [b for b in bl if b != seen[0]])
    res = CliRunner().invoke(cli, ["decode", str(enc), str(rendered / "r.####.exr"), "-o",
                                   str(tmp_path / "s.####.json")])
    v = json.loads((tmp_path / "s.0001.json").read_text())["verification"]
    # an exact (geometric) encoding: a visible pair outside :blocks is a remark; the block is still claimed
    assert v["exact_set"]["visible_outside"] == 1 and v["exact_set"]["not_claimed"] == 0
    assert any("lie outside the encoding's exact :blocks" in n for n in v["notes"])
    # the layer was edited after the render (same scene, same codes): a note too, the frame verifies
    assert v["provenance"]["layer_match"] is False and any("re-encoded after this render" in n for n in v["notes"])
    assert v["status"] == "verified" and res.exit_code == 0


# ----------------------------------------------------------------- corpus
CAMERA = """    def Camera "Cam"
    {
        double3 xformOp:translate = (0, 0, 6)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
"""
CUBE = """    def Cube "Box"
    {
        double size = 1
    }
"""


SPOTS = "".join(f"""    def SphereLight "Spot{i}" (prepend apiSchemas = ["ShapingAPI"])
    {{
        float inputs:shaping:cone:angle = 30
        double3 xformOp:translate = ({i}, 2, 2)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
""" for i in range(3))


def _stage(path: Path, body: str) -> None:
    path.write_text(f'#usda 1.0\n(\n    defaultPrim = "World"\n)\ndef Xform "World"\n{{\n{body}}}\n')


def test_corpus_cli_on_stages_made_here(tmp_path):
    folder = tmp_path / "corpus"
    (folder / "sub").mkdir(parents=True)
    _stage(folder / "good.usda", CAMERA + CUBE)  # no light: the renderer lights it with a white dome (a warning)
    _stage(folder / "lit.usda", CAMERA + CUBE + SPOTS)  # three lights whose shaping is not rendered
    _stage(folder / "sub" / "nocamera.usda", CUBE)  # framed by --camera auto
    _stage(folder / "empty.usda", CAMERA)  # nothing to render
    (folder / "broken.usda").write_text("#usda 1.0\ndef Xform {")  # does not parse
    (folder / "notes.txt").write_text("not a stage")
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["corpus", str(folder), "--out", str(out), "--spp", "1",
                                   "--resolution", "32x18"])
    assert res.exit_code == 0, res.output  # refusals are fine, no crash
    verdicts = {Path(r["path"]).name: r["verdict"] for r in json.loads((out / "results.json").read_text())}
    assert verdicts == {"good.usda": "ok", "lit.usda": "ok", "nocamera.usda": "ok", "empty.usda": "no-geometry",
                        "broken.usda": "refused"}
    steps = {Path(r["path"]).name: [s["step"] for s in r["steps"]]
             for r in json.loads((out / "results.json").read_text())}
    methods = ("bbox", "edges", "exact", "visible")
    assert steps["good.usda"] == ["info", *(f"encode:{m}" for m in methods),
                                  *(f"{s}:{m}" for m in methods for s in ("render", "decode"))]
    md = (out / "report.md").read_text()
    assert "| `good.usda` | ok |" in md and "Verdicts: no-geometry 1, ok 3, refused 1" in md
    # what was approximated, per stage, each once: in results.json, report.md and on the console
    approx = {Path(r["path"]).name: r["approximated"] for r in json.loads((out / "results.json").read_text())}
    shaped = "3 prims: light shaping (cone, focus, IES) is not supported; ignored (/World/Spot0, /World/Spot1, /World/Spot2)"
    assert approx["lit.usda"] == [shaped]
    assert len(approx["good.usda"]) == 1 and approx["good.usda"][0].startswith("scene has no usable light")
    assert approx["empty.usda"] == [] and approx["broken.usda"] == []
    assert "## What was approximated" in md and f"  - {shaped}" in md and "| 1 warning(s) |" in md
    assert res.output.count(f"approximated: {shaped}") == 1


def test_corpus_stages_differing_in_suffix_keep_their_own_outputs(tmp_path):
    """``Box.usda`` beside ``Box.usdc`` (a ``.usda`` and the package or crate made of it: the texture tests ship
    both) used to share one output folder, the second stage's encodings and renders replacing the first's."""
    from pxr import Sdf

    folder = tmp_path / "corpus"
    folder.mkdir()
    _stage(folder / "Box.usda", CAMERA + CUBE)
    _stage(tmp_path / "sphere.usda", CAMERA + CUBE.replace("Cube", "Sphere").replace("double size = 1",
                                                                                  "double radius = 0.5"))
    Sdf.Layer.FindOrOpen(str(tmp_path / "sphere.usda")).Export(str(folder / "Box.usdc"))
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["corpus", str(folder), "--out", str(out), "--spp", "1", "--resolution", "32x18"])
    assert res.exit_code == 0, res.output
    for suffix in ("usda", "usdc"):
        work = out / f"Box_{suffix}"
        for method in ("bbox", "edges", "exact", "visible"):
            # each encoding sublayers its own stage, and its render and semantics sit beside it
            layer = Sdf.Layer.FindOrOpen(str(work / f"{method}.usda"))
            assert list(layer.subLayerPaths)[0].endswith(f"Box.{suffix}")
            assert (work / f"{method}.0000.exr").is_file()
            sem = json.loads((work / f"{method}.0000.json").read_text())
            assert sem["verification"]["status"] == "verified"


def test_corpus_cli_missing_folder_is_one_line(tmp_path):
    res = CliRunner().invoke(cli, ["corpus", str(tmp_path / "none"), "--out", str(tmp_path / "out")])
    text = one_line_error(res)
    assert "not found" in text and not (tmp_path / "out").exists()
