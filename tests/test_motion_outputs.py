"""Where users read the motion AOV: export flow (.flo, occlusion PNGs), the dataset API, show, the semantics JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

import semantics_cli.dataset as dataset
from semantics_cli.io import exr
from semantics_cli.io.images import read_image_any
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from semantics_cli.pipeline.sheet import contact_sheet, flow_colours, load_frame
from semantics_cli.tools.export.flow import FlowConfig, export_flow
from tests.motion_oracle import (
    HEIGHT,
    WIDTH,
    build_motion_stage,
    oracle_project,
    oracle_triangles,
    oracle_view_projection,
)

from pxr import Usd  # noqa: E402  isort: skip


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("motion_outputs")
    src = build_motion_stage(tmp / "m.usda")
    encoded = tmp / "m.encoded.usda"
    encode_scene(EncodeConfig(scene=src, output=encoded, bits=8, resolution=(WIDTH, HEIGHT), camera="/Cam"))
    renders = str(tmp / "renders" / "m.####.exr")
    render_sequence(RenderJobConfig(scene=encoded, output=renders, spp=1, max_depth=1,
                                    aovs=("beauty", "mask", "id", "depth", "motion")))
    sem = str(tmp / "semantics" / "m.####.json")
    decode_sequence(DecodeConfig(encoded=encoded, renders=renders, output=sem))
    return {"tmp": tmp, "stage": src, "renders": renders, "pattern": sem}


def _exr(run, t):
    part = exr.read_exr(run["renders"].replace("####", f"{t:04d}"))[aovs.PART_AUX]
    return {c: part.channel(c) for c in aovs.MOTION_CHANNELS}


def read_flo(path):
    """An independent Middlebury .flo reader (the format's spec: magic, width, height, u/v float32 rows)."""
    raw = path.read_bytes()
    magic = np.frombuffer(raw[:4], "<f4")[0]
    w, h = np.frombuffer(raw[4:12], "<i4")
    assert magic == np.float32(202021.25) and raw[:4] == b"PIEH"
    assert len(raw) == 12 + 8 * int(w) * int(h)
    return np.frombuffer(raw[12:], "<f4").reshape(int(h), int(w), 2)


def test_export_flow_writes_flo_and_occlusion_equal_to_the_exr(run, tmp_path):
    out = tmp_path / "flow"
    report = export_flow(FlowConfig(source=run["pattern"], output=out, include_unverified=True))
    assert report.frames == 3 and report.pairs == 4 and report.held == 2  # frame 1 backward, frame 3 forward
    manifest = json.loads((out / "flow.json").read_text())
    assert manifest["convention"] == aovs.FLOW_CONVENTION
    pairs = {(p["frame"], p["direction"]): p for p in manifest["pairs"]}
    assert set(pairs) == {(1.0, "forward"), (2.0, "forward"), (2.0, "backward"), (3.0, "backward")}
    for (t, direction), rec in pairs.items():
        ch = _exr(run, int(t))
        side = "flow_fwd" if direction == "forward" else "flow_bwd"
        want = np.stack([ch[f"{side}.X"], ch[f"{side}.Y"]], axis=-1)
        np.testing.assert_array_equal(read_flo(out / rec["flow"]), want)
        occ, _ = read_image_any(out / rec["occlusion"])
        np.testing.assert_array_equal(occ.reshape(HEIGHT, WIDTH) == 255, ch[f"{side}.occluded"] == 1.0)
        assert set(np.unique(occ)) <= {0, 255}
        assert rec["to"] == (t + 1 if direction == "forward" else t - 1)
        assert (out / rec["image"]).is_file() and (out / rec["image_to"]).is_file()
    assert not (out / "backward" / "m.0001.flo").exists() and not (out / "forward" / "m.0003.flo").exists()
    # an earlier export is replaced; a foreign non-empty folder is refused
    export_flow(FlowConfig(source=run["pattern"], output=out, include_unverified=True))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("x")
    from semantics_cli.errors import OutputError

    with pytest.raises(OutputError, match="not an earlier flow export"):
        export_flow(FlowConfig(source=run["pattern"], output=tmp_path / "other"))


def test_export_flow_cli(run, tmp_path):
    from click.testing import CliRunner

    from semantics_cli.cli.app import cli

    result = CliRunner().invoke(cli, ["export", "flow", run["pattern"], "-o", str(tmp_path / "f"),
                                       "--include-unverified", "--no-images"])
    assert result.exit_code == 0, result.output
    assert "exported 4 flow pair(s) of 3 frame(s)" in result.output
    assert not any((tmp_path / "f" / "images").iterdir())
    result = CliRunner().invoke(cli, ["export", "flow", "--help"])
    assert result.exit_code == 0 and "Examples" in result.output


def test_dataset_frames_have_flow_and_triplets(run):
    frames = dataset.open(run["pattern"])
    f2 = frames[1]
    ch = _exr(run, 2)
    assert f2.has_flow
    np.testing.assert_array_equal(f2.flow_fwd, np.stack([ch["flow_fwd.X"], ch["flow_fwd.Y"]], -1))
    np.testing.assert_array_equal(f2.flow_bwd, np.stack([ch["flow_bwd.X"], ch["flow_bwd.Y"]], -1))
    np.testing.assert_array_equal(f2.occluded_fwd, ch["flow_fwd.occluded"] == 1.0)
    np.testing.assert_array_equal(f2.occluded_bwd, ch["flow_bwd.occluded"] == 1.0)
    assert f2.flow_times == (3.0, 1.0) and frames[0].flow_times == (2.0, None)
    triplets = list(dataset.triplets(run["pattern"], include_unverified=True))
    assert [(a.frame, b.frame, c.frame) for a, b, c, _ in triplets] == [(1.0, 2.0, 3.0)]
    assert triplets[0].step == 1.0 and triplets[0].current.semantics["frame"] == 2
    assert list(dataset.triplets(frames, step=2.0, include_unverified=True)) == []
    assert [f.status for f in frames] == ["verified"] * 3
    assert len(list(dataset.triplets(run["pattern"]))) == 1


def test_semantics_json_has_each_objects_screen_motion(run):
    stage = Usd.Stage.Open(str(run["stage"]))
    doc = json.loads(open(run["pattern"].replace("####", "0002")).read())
    assert doc["motion"] == {"step": 1.0, "fwd_time": 3.0, "bwd_time": 1.0}
    ch = _exr(run, 2)
    ids = exr.read_exr(run["renders"].replace("####", "0002"))[aovs.PART_MASK]
    manifest = aovs.id_manifest_of(ids.attributes)
    id_of = {p: i + 1 for i, p in manifest.items()}
    corners, paths = oracle_triangles(stage, 2)
    corners3, _ = oracle_triangles(stage, 3)
    vp2, vp3 = oracle_view_projection(stage, 2), oracle_view_projection(stage, 3)
    checked = 0
    for o in doc["objects"]:
        m = o["motion"]
        mine = (ids.channel(aovs.ID_CHANNEL) == id_of.get(o["path"], -1)) & (ch["flow_fwd.occluded"] == 0)
        assert m["flow_fwd_pixels"] == int(mine.sum())
        if mine.any():
            want = [ch["flow_fwd.X"][mine].astype(np.float64).mean(), ch["flow_fwd.Y"][mine].astype(np.float64).mean()]
            np.testing.assert_allclose(m["flow_fwd"], want, rtol=1e-9, atol=1e-9)
        else:
            assert m["flow_fwd"] is None
        rows = paths == o["path"]
        if rows.any():  # the bounds centre of its triangles at 2 and 3, projected by USD's own frusta
            c2 = 0.5 * (corners[rows].reshape(-1, 3).min(0) + corners[rows].reshape(-1, 3).max(0))
            c3 = 0.5 * (corners3[rows].reshape(-1, 3).min(0) + corners3[rows].reshape(-1, 3).max(0))
            (p2,), _ = oracle_project(c2[None], vp2)
            (p3,), _ = oracle_project(c3[None], vp3)
            np.testing.assert_allclose(m["bounds_flow_fwd"], p3 - p2, atol=2e-3)
            checked += 1
    assert checked >= 6
    doc1 = json.loads(open(run["pattern"].replace("####", "0001")).read())
    assert doc1["motion"]["bwd_time"] is None
    assert all(o["motion"]["flow_bwd"] is None and o["motion"]["bounds_flow_bwd"] is None for o in doc1["objects"])


def test_show_adds_a_colour_wheel_flow_panel(run):
    path = run["renders"].replace("####", "0002")
    inp = load_frame(path)
    assert inp.flow is not None
    with_flow = contact_sheet(inp)
    from dataclasses import replace

    without = contact_sheet(replace(inp, flow=None, occluded=None))
    assert with_flow.shape[1] > without.shape[1]  # 3 + 2 panels instead of 2 x 2
    # the fifth panel (second row, second column) is the flow in the colour wheel, occluded pixels halved
    panel = with_flow[HEIGHT + 4: 2 * HEIGHT + 4, WIDTH + 4: 2 * WIDTH + 4]
    ch = _exr(run, 2)
    flow = np.stack([ch["flow_fwd.X"], ch["flow_fwd.Y"]], -1)
    visible = ch["flow_fwd.occluded"] == 0
    want = flow_colours(flow, float(np.hypot(flow[..., 0], flow[..., 1])[visible].max()))
    want[~visible] //= 2
    r = max(4, min(HEIGHT, WIDTH) // 8)
    away = np.ones((HEIGHT, WIDTH), bool)
    away[: 2 * r + 4, : 2 * r + 4] = False  # the wheel key in the corner
    np.testing.assert_array_equal(panel[away], want[away])


def test_colour_wheel_is_middleburys():
    """Baker et al.'s wheel: zero is white, right red, down yellow, left cyan, up blue-violet; beyond the
    normalising length the hue is kept at 75 %."""
    c = flow_colours(np.array([[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [2.0, 0.0]]]), 1.0)[0]
    assert c[0].tolist() == [255, 255, 255]
    assert c[1].tolist() == [255, 0, 0]
    assert c[2].tolist() == [255, 229, 0]  # between RY's 13th and 14th colours: (255, 221) and (255, 238)
    assert c[3][0] < 40 and c[3][1] > 200 and c[3][2] > 200  # cyan
    assert c[4][2] == 255 and c[4][1] == 0  # blue-violet
    assert c[5].tolist() == [191, 0, 0]
