"""`scenesem render` on the bundled scene: the mask AOV against the encoding, resume after a kill."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.io.exr import read_exr
from semantics_cli.model import aovs
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from semantics_cli.usd import schema as S
from semantics_cli.usd.stage import StageScene
from tests.conftest import TABLE


@pytest.fixture(scope="module")
def visible_render(tmp_path_factory):
    d = tmp_path_factory.mktemp("rj")
    enc = d / "vis.usda"
    encode_scene(EncodeConfig(scene=TABLE, output=enc, bits=16, method="visible", resolution=(192, 108), frames="1,37"))
    rep = render_sequence(RenderJobConfig(scene=enc, output=str(d / "r.####.exr"), spp=2, max_depth=2, workers=1))
    return d, enc, rep


def test_mask_aov_equals_stage_masks_and_visible_blocks(visible_render):
    d, enc_path, rep = visible_render
    assert [f.path.name for f in rep.frames] == ["r.0001.exr", "r.0037.exr"]
    st = StageScene.open(enc_path)
    enc = S.read_encoding(st.stage)
    grid = BlockGrid(16, "seed", 192, 108)
    for f, t in enumerate(enc.frames):
        parts = read_exr(d / f"r.{int(t):04d}.exr")
        mask = parts[aovs.PART_MASK]
        codes = aovs.join_words(mask.select(aovs.mask_channels(16)), 16)
        obj = mask.channel(aovs.ID_CHANNEL).astype(np.int64) - 1
        manifest = {int(k): v for k, v in json.loads(mask.attributes[aovs.H_ID_MANIFEST]).items()}
        enc_index = {p: i for i, p in enumerate(enc.objects)}
        row = np.array([enc_index[manifest[i]] for i in range(len(manifest))])
        hit = obj >= 0
        # every pixel carries exactly the stage's code of the object the id AOV names
        assert np.array_equal(codes[hit], enc.codes[f][row[obj[hit]]])
        assert not codes[~hit].any()
        # and visible@1 blocks are exactly the blocks of each object's pixels
        pb = grid.pixel_block_image
        for i in range(len(manifest)):
            seen = np.unique(pb[obj == i])
            assert np.array_equal(seen, np.sort(enc.blocks[f][row[i]])), manifest[i]


def test_render_killed_mid_frame_then_resume(tmp_path):
    enc = tmp_path / "e.usda"
    encode_scene(EncodeConfig(scene=TABLE, output=enc, bits=8, resolution=(320, 180), frames="1-3"))
    out = tmp_path / "r"
    cmd = [str(Path(sys.executable).with_name("scenesem")), "render", str(enc), "-o", str(out / "t.####.exr"),
           "--spp", "24", "--max-depth", "3", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and not list(out.glob("t.*.exr")):
        time.sleep(0.02)
    time.sleep(0.3)  # into the next frame
    assert proc.poll() is None, "finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = sorted(p.name for p in out.glob("t.*.exr"))
    assert 1 <= len(finished) < 3
    for name in finished:
        read_exr(out / name)  # whole files only under final names
    before = {n: (out / n).read_bytes() for n in finished}
    res = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"kept {len(finished)} existing" in res.stdout
    assert sorted(p.name for p in out.glob("t.*.exr")) == ["t.0001.exr", "t.0002.exr", "t.0003.exr"]
    assert all((out / n).read_bytes() == b for n, b in before.items())
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_resume_redoes_a_corrupt_frame(visible_render, tmp_path):
    d, enc, _ = visible_render
    out = tmp_path / "c"
    out.mkdir()
    good = (d / "r.0001.exr").read_bytes()
    (out / "r.0001.exr").write_bytes(good[: len(good) // 2])  # truncated
    rep = render_sequence(RenderJobConfig(scene=enc, output=str(out / "r.####.exr"), spp=2, max_depth=2, workers=1,
                                          resume=True, frames="1"))
    assert [f.skipped for f in rep.frames] == [False]
    assert (out / "r.0001.exr").read_bytes() == good  # same seed, same pixels, same bytes


def test_resume_removes_temps_of_dead_renders_only(visible_render, tmp_path):
    from semantics_cli.io.atomic import TEMP_TAG

    d, enc, _ = visible_render
    out = tmp_path / "s"
    out.mkdir()
    (out / "r.0001.exr").write_bytes((d / "r.0001.exr").read_bytes())
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = out / f".r.0002.exr.{dead.pid}.0123abcd.{TEMP_TAG}.exr"
    live = out / f".r.0002.exr.{os.getpid()}.0123abcd.{TEMP_TAG}.exr"
    stale.write_bytes(b"half a frame")
    live.write_bytes(b"being written")
    rep = render_sequence(RenderJobConfig(scene=enc, output=str(out / "r.####.exr"), spp=2, max_depth=2, workers=1,
                                          resume=True, frames="1"))
    assert not stale.exists() and live.exists()
    assert any("removed 1 temporary file" in n for n in rep.notes)


def _resume(enc, out, **kw):
    cfg = dict(spp=2, max_depth=2, workers=1, resume=True, frames="1")
    cfg.update(kw)
    (res,) = render_sequence(RenderJobConfig(scene=enc, output=str(out / "r.####.exr"), **cfg)).frames
    head = read_exr(res.path)[aovs.PART_MASK].attributes
    return res.skipped, head


@pytest.mark.parametrize("change, header", [
    (dict(spp=8), (aovs.H_SPP, 8)),
    (dict(seed=7), (aovs.H_SEED, "7")),
    (dict(max_depth=3), (aovs.H_MAX_DEPTH, 3)),
    (dict(clamp=4.0), (aovs.H_CLAMP, "4.0")),
    (dict(filter="box"), (aovs.H_FILTER, "box")),
    (dict(traversal="fast"), (aovs.H_TRAVERSAL, "fast")),
    (dict(light_paths=1.0), (aovs.H_LIGHT_PATHS, "1.0")),
    (dict(manifold_nee=True), (aovs.H_MANIFOLD_NEE, "1")),
])
def test_resume_redoes_a_frame_made_with_other_settings(visible_render, tmp_path, change, header):
    d, enc, _ = visible_render
    out = tmp_path / "p"
    out.mkdir()
    (out / "r.0001.exr").write_bytes((d / "r.0001.exr").read_bytes())
    assert _resume(enc, out)[0] is True  # same settings: kept
    skipped, head = _resume(enc, out, **change)
    assert skipped is False and head[header[0]] == header[1]
    assert _resume(enc, out, **change)[0] is True  # and now kept under the new settings


def test_resume_redoes_a_frame_of_a_re_encoded_layer(visible_render, tmp_path):
    d, enc, _ = visible_render
    layer = tmp_path / "vis.usda"
    layer.write_bytes(enc.read_bytes())
    out = tmp_path / "p"
    out.mkdir()
    (out / "r.0001.exr").write_bytes((d / "r.0001.exr").read_bytes())
    assert _resume(layer, out)[0] is True  # a copy of the layer: the same bytes, kept
    before = read_exr(out / "r.0001.exr")[aovs.PART_MASK].attributes[aovs.H_LAYER_DIGEST]
    encode_scene(EncodeConfig(scene=TABLE, output=layer, bits=8, method="visible", resolution=(192, 108),
                              frames="1,37"))
    skipped, head = _resume(layer, out)
    assert skipped is False and head[aovs.H_BITS] == 8 and head[aovs.H_LAYER_DIGEST] != before
    from semantics_cli.io.digest import file_sha256

    assert head[aovs.H_LAYER_DIGEST] == file_sha256(layer)


def test_compression_changes_the_file_not_a_pixel_nor_the_semantics(visible_render, tmp_path):
    from semantics_cli.io.exr import read_exr_header
    from semantics_cli.pipeline.decode import decode_frame_files

    _, enc, _ = visible_render
    files, jsons = {}, {}
    for codec in ("zip", "zstd", "none"):
        out = tmp_path / codec
        (res,) = render_sequence(RenderJobConfig(scene=enc, output=str(out / "r.####.exr"), spp=2, max_depth=2,
                                                 workers=1, frames="37", compression=codec)).frames
        assert {h.compression for h in read_exr_header(res.path)} == {codec}
        files[codec] = read_exr(res.path)
        ok, path = decode_frame_files(encoded=enc, exr=res.path, output=str(out / "s.####.json"), time=37.0)
        assert ok
        jsons[codec] = path.read_bytes()
    assert jsons["zstd"] == jsons["none"] == jsons["zip"]
    zipped = files["zip"]
    for codec in ("zstd", "none"):
        ours = files[codec]
        assert list(ours) == list(zipped)
        for name, part in zipped.items():  # every part's pixels bit for bit, and its header attributes
            a, b = np.ascontiguousarray(ours[name].select(part.channels)), np.ascontiguousarray(part.pixels)
            assert a.dtype == b.dtype and np.array_equal(a.view(np.uint8), b.view(np.uint8)), name
            layout = {"openexr:chunkCount"}  # chunks of 1 (none), 16 (zip) or 32 (zstd) scanlines
            assert {k: v for k, v in ours[name].attributes.items() if k not in layout} == {
                k: v for k, v in part.attributes.items() if k not in layout}
    with pytest.raises(Exception, match="unknown EXR compression 'lzw'"):
        render_sequence(RenderJobConfig(scene=enc, output=str(tmp_path / "x.####.exr"), compression="lzw"))
    assert not (tmp_path / "x.0001.exr").exists()


def test_resume_keeps_a_frame_written_with_another_codec(visible_render, tmp_path):
    d, enc, _ = visible_render
    out = tmp_path / "p"
    out.mkdir()
    (out / "r.0001.exr").write_bytes((d / "r.0001.exr").read_bytes())
    assert _resume(enc, out, compression="zstd")[0] is True  # the same pixels: nothing to redo
    assert (out / "r.0001.exr").read_bytes() == (d / "r.0001.exr").read_bytes()


def test_still_camera_hint_from_the_stage(tmp_path):
    """A camera whose transform is time-sampled is not still, one that is not is (the render session tells its
    accelerator; test_fast_paths checks that the hint changes when static hits are kept, never an id)."""
    from pxr import Gf, UsdGeom

    from semantics_cli.pipeline.render import RenderSession, plan_render, still_camera
    from tests.usd_helpers import add_cube_mesh, add_perspective_camera, new_stage

    stage, path = new_stage(tmp_path)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(3)
    UsdGeom.Xform.Define(stage, "/World")
    add_cube_mesh(stage, "/World/still")
    moving = add_cube_mesh(stage, "/World/moving", translate=(1.5, 0, 0))
    moving.GetOrderedXformOps()[0].Set(Gf.Vec3d(1.5, 0.5, 0), 2)
    cam = add_perspective_camera(stage, "/cam", 6.0, 24.0)
    stage.GetRootLayer().Save()
    st = StageScene.open(path)
    cfg = RenderJobConfig(scene=path, output=str(tmp_path / "r.####.exr"), resolution=(96, 64), spp=1,
                          aovs=("id",), workers=1, frames="1-3")
    assert still_camera(st, plan_render(st, cfg)[0]) is True
    assert RenderSession(cfg).accel.expect_still_rays is True
    cam.GetOrderedXformOps()[0].Set(Gf.Vec3d(0, 0, 6.0), 1)
    cam.GetOrderedXformOps()[0].Set(Gf.Vec3d(0.3, 0, 6.0), 3)
    stage.GetRootLayer().Save()
    st = StageScene.open(path)
    assert still_camera(st, plan_render(st, cfg)[0]) is False
    assert still_camera(st, plan_render(st, replace(cfg, frames="2"))[0]) is False  # one frame: nothing to keep
    assert RenderSession(cfg).accel.expect_still_rays is False


def test_albedo_without_beauty_is_refused_before_any_frame(tmp_path):
    """The albedo AOV is averaged over the beauty's samples: asked for alone it used to be left out of every
    frame without a word."""
    from semantics_cli.errors import RenderError

    out = str(tmp_path / "r.####.exr")
    with pytest.raises(RenderError, match="add beauty"):
        render_sequence(RenderJobConfig(scene=TABLE, output=out, frames="1", aovs=("albedo", "mask", "id"),
                                        resolution=(32, 18), workers=1))
    assert not any(tmp_path.iterdir())


def test_light_paths_option_reaches_the_renderer(tmp_path):
    """``--light-paths``: the bundled frame's caustics (its bulb through the glass rings) traced by light paths
    or not. The rate is in the header; 0 renders the camera paths alone (another beauty, the same id AOV), and
    the same rate gives the same pixels."""
    from click.testing import CliRunner

    from semantics_cli.cli.app import cli

    beauty = {}
    for rate in ("0", "0.25", "0.25"):
        out = tmp_path / f"r{rate}" / "t.####.exr"
        if out.parent.exists():
            out = tmp_path / f"again{rate}" / "t.####.exr"
        res = CliRunner().invoke(cli, ["render", str(TABLE), "-o", str(out), "--frames", "30", "--spp", "4",
                                        "--resolution", "96x54", "--aovs", "beauty,id", "--workers", "1",
                                        "--light-paths", rate])
        assert res.exit_code == 0, res.output
        parts = read_exr(Path(str(out).replace("####", "0030")))
        head = parts[aovs.PART_BEAUTY].attributes
        assert head[aovs.H_LIGHT_PATHS] == repr(float(rate))
        others = {k: p.pixels for k, p in parts.items() if k != aovs.PART_BEAUTY}
        beauty.setdefault(rate, []).append((parts[aovs.PART_BEAUTY].pixels, others))
    (off,), (on, again) = beauty["0"], beauty["0.25"]
    assert not np.array_equal(off[0], on[0])  # the light paths' deposits
    assert off[1].keys() == on[1].keys() and off[1]
    assert all(np.array_equal(off[1][k], on[1][k]) for k in off[1])  # ids: one ray per pixel centre
    assert np.array_equal(on[0], again[0])
    bad = CliRunner().invoke(cli, ["render", str(TABLE), "-o", str(tmp_path / "x.####.exr"), "--light-paths", "-1"])
    assert bad.exit_code == 2 and "light-paths" in bad.output


def test_camera_auto_renders_a_stage_without_a_camera_as_its_encoding_does(tmp_path):
    """``render --camera auto`` of a stage that was never encoded frames it as ``encode --camera auto`` does:
    the same pixels as rendering the encoded layer (whose camera prim render reads back through USD), and the
    same object ids. Without the option the stage without a camera is refused in one line that names it."""
    from click.testing import CliRunner
    from pxr import UsdGeom

    from semantics_cli.cli.app import cli
    from tests.usd_helpers import add_cube_mesh, new_stage

    stage, src = new_stage(tmp_path)
    UsdGeom.Xform.Define(stage, "/World")
    add_cube_mesh(stage, "/World/a")
    add_cube_mesh(stage, "/World/b", translate=(2.5, 0.5, -1.0))
    stage.GetRootLayer().Save()
    common = ["--frames", "0", "--spp", "2", "--resolution", "64x36", "--aovs", "beauty,id", "--workers", "1"]
    run = CliRunner().invoke
    refused = run(cli, ["render", str(src), "-o", str(tmp_path / "x" / "r.####.exr"), *common])
    assert refused.exit_code == 1 and "--camera auto" in refused.output and not (tmp_path / "x").exists()
    direct = run(cli, ["render", str(src), "-o", str(tmp_path / "d" / "r.####.exr"), "--camera", "auto", *common])
    assert direct.exit_code == 0, direct.output
    enc = tmp_path / "enc.usda"
    assert run(cli, ["encode", str(src), "-o", str(enc), "--camera", "auto", "--frames", "0",
                     "--resolution", "64x36"]).exit_code == 0
    via = run(cli, ["render", str(enc), "-o", str(tmp_path / "e" / "r.####.exr"), *common])
    assert via.exit_code == 0, via.output
    a, b = read_exr(tmp_path / "d" / "r.0000.exr"), read_exr(tmp_path / "e" / "r.0000.exr")
    assert np.array_equal(a[aovs.PART_BEAUTY].pixels, b[aovs.PART_BEAUTY].pixels)
    ids = [k for k in a if k != aovs.PART_BEAUTY]
    assert ids and all(np.array_equal(a[k].pixels, b[k].pixels) for k in ids)
    assert len(np.unique(a[ids[0]].pixels)) >= 3  # both cubes and the background are in the frame


def test_manifold_nee_option_reaches_the_renderer(tmp_path):
    """``--manifold-nee``: the bundled frame's floor seen through its glass rings and lit through them gets the
    chains' light (another beauty, the same id AOV), the header says so, and the console says which path ran."""
    from click.testing import CliRunner

    from semantics_cli.cli.app import cli

    parts = {}
    for flag in ((), ("--manifold-nee",)):
        out = tmp_path / f"r{len(flag)}" / "t.####.exr"
        res = CliRunner().invoke(cli, ["render", str(TABLE), "-o", str(out), "--frames", "30", "--spp", "2",
                                        "--resolution", "64x36", "--aovs", "beauty,id", "--workers", "1", *flag])
        assert res.exit_code == 0, res.output
        assert ("--manifold-nee: manifold NEE through glass" in res.output) == bool(flag)
        parts[bool(flag)] = read_exr(Path(str(out).replace("####", "0030")))
    assert parts[True][aovs.PART_BEAUTY].attributes[aovs.H_MANIFOLD_NEE] == "1"
    assert parts[False][aovs.PART_BEAUTY].attributes[aovs.H_MANIFOLD_NEE] == "0"
    assert not np.array_equal(parts[True][aovs.PART_BEAUTY].pixels, parts[False][aovs.PART_BEAUTY].pixels)
    ids = [k for k in parts[True] if k != aovs.PART_BEAUTY]
    assert ids and all(np.array_equal(parts[True][k].pixels, parts[False][k].pixels) for k in ids)
