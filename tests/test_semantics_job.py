"""What the semantics-only job (``--aovs mask,id``) writes and costs: no float preview, run-based
attribution equal to the per-pixel rules, the allocator and image-thread settings of worker processes."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.io.exr import read_exr, read_exr_header
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode.attribute import attribute_codes, value_runs
from semantics_cli.pipeline.decode.read import MaskImage, mask_of_parts, read_mask
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from semantics_cli.pipeline.semantics.model import SourceInfo
from semantics_cli.pipeline.semantics.raster import pixel_runs
from semantics_cli.pipeline.sheet import load_frame, write_sheet
from semantics_cli.usd import schema as S
from semantics_cli.usd.stage import StageScene
from tests.conftest import TABLE


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    d = tmp_path_factory.mktemp("job")
    enc = d / "t.usda"
    encode_scene(EncodeConfig(scene=TABLE, output=enc, bits=16, resolution=(160, 90), frames="1,61"))
    out = {}
    for name, kinds in (("ids", ("mask", "id")), ("prev", ("mask", "id", "preview"))):
        render_sequence(RenderJobConfig(scene=enc, output=str(d / f"{name}.####.exr"), aovs=kinds, workers=1))
        out[name] = d / f"{name}.0061.exr"
    return d, enc, out


def test_mask_id_job_writes_no_float_preview(renders):
    _, _, out = renders
    heads = {h.name: h for h in read_exr_header(out["ids"])}
    assert list(heads) == [aovs.PART_MASK]  # no aux part at all: nothing float was asked for
    assert heads[aovs.PART_MASK].compression == "zip"
    assert heads[aovs.PART_MASK].attributes[aovs.H_AOVS] == "mask,id"


def test_preview_aov_is_the_papers_shader_colour_of_the_stage_codes(renders):
    _, enc_path, out = renders
    parts = read_exr(out["prev"])
    enc = S.read_encoding(StageScene.open(enc_path).stage)
    f = enc.frames.index(61.0)
    mask = parts[aovs.PART_MASK]
    manifest = {int(k): v for k, v in json.loads(mask.attributes[aovs.H_ID_MANIFEST]).items()}
    row = {p: i for i, p in enumerate(enc.objects)}
    obj = mask.channel(aovs.ID_CHANNEL).astype(np.int64) - 1
    preview = parts[aovs.PART_AUX].select(aovs.PREVIEW_CHANNELS)
    assert preview.dtype == np.float32
    for i, path in manifest.items():  # each object's pixels: code / (2^16 - 1), computed here in float64
        want = (enc.codes[f][row[path]].astype(np.float64) / 65535.0).astype(np.float32)
        assert np.array_equal(preview[obj == i], np.broadcast_to(want, preview[obj == i].shape)), path
    assert not preview[obj < 0].any()
    # the mask pixels are the same with or without the preview
    same = read_exr(out["ids"])[aovs.PART_MASK]
    assert np.array_equal(same.pixels, mask.pixels)


def test_sheet_without_preview_shows_the_same_picture(renders, tmp_path):
    _, _, out = renders
    a, b = load_frame(out["ids"]), load_frame(out["prev"])
    assert np.array_equal(a.preview, b.preview)
    write_sheet(out["ids"], tmp_path / "a.png")
    write_sheet(out["prev"], tmp_path / "b.png")
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()


def test_read_mask_gives_the_codes_as_stored(renders):
    _, _, out = renders
    img = read_mask(out["ids"], 16)
    mask = read_exr(out["ids"])[aovs.PART_MASK]
    want = aovs.join_words(mask.select(aovs.mask_channels(16)), 16)
    assert img.codes.dtype == np.uint32 and np.array_equal(img.codes.astype(np.uint64), want)
    assert np.array_equal(img.ids, mask.channel(aovs.ID_CHANNEL).astype(np.int64))


# ------------------------------------------------------------------ attribution over runs
def _per_pixel_reference(img: MaskImage, codes: np.ndarray, paths: tuple):
    """The attribution rules pixel by pixel, written plainly: object per pixel and the four counts."""
    pix = img.codes.reshape(-1, 3).astype(np.uint64)
    ids = img.ids.reshape(-1)
    index = {p: i for i, p in enumerate(paths)}
    table_of = {0: -1} | {rid + 1: index.get(p, -2) for rid, p in img.id_paths.items()}
    obj = np.array([table_of.get(int(v), -2) for v in ids])
    known = {tuple(int(x) for x in c) for c in codes}
    expected = np.array([codes[o] if o >= 0 else np.zeros(3, np.uint64) for o in obj], dtype=np.uint64)
    bad = np.any(pix != expected, axis=1)
    foreign = bad & np.array([tuple(int(x) for x in c) not in known and bool(c.any()) for c in pix])
    mismatch = bad & ~foreign & (obj != -2)
    return obj, int(foreign.sum()), int(mismatch.sum()), int((obj == -2).sum())


@pytest.mark.parametrize("stored", [False, True], ids=["channels", "stored-words"])
def test_run_attribution_equals_the_per_pixel_rules(stored):
    rng = np.random.default_rng(7)
    h, w, k = 37, 53, 5
    codes = rng.integers(1, 1 << 16, size=(k, 3), dtype=np.uint64)
    codes[4] = codes[3]  # a shared code, told apart by the id AOV
    paths = tuple(f"/o{i}" for i in range(k))
    # blocks of one object along the rows, as a render makes them
    ids = np.repeat(rng.integers(0, k + 1, size=(h, 9)), 6, axis=1)[:, :w]
    ids[5, 10:20] = 9  # an id the manifest does not name: a foreign object
    table = np.concatenate([codes, np.zeros((1, 3), np.uint64)])
    pix = table[np.where(ids > 0, ids - 1, k).clip(0, k)]
    pix[ids == 9] = codes[0]
    pix[2, 3:7] = codes[1]  # another object's code on these pixels: a mismatch
    pix[8, 40] = [1, 2, 3]  # a code of no object: foreign
    pix[9, 0:4, 1] = 0  # a damaged channel: foreign when no object has it, else a mismatch
    manifest = {i: paths[i] for i in range(k)} | {8: "/elsewhere"}
    img = MaskImage(w, h, pix.astype(np.uint32), None, ids.astype(np.int64), manifest, None, None, {},
                    SourceInfo("mask", "test"))
    if stored:  # as read_mask gives them: views into the channels as the EXR stores them (id, B, G, R)
        words = np.ascontiguousarray(np.concatenate([ids[..., None], pix[..., ::-1]], axis=-1).astype(np.uint32))
        img = MaskImage(w, h, words[..., 3:0:-1], None, words[..., 0], manifest, None, None, {},
                        SourceInfo("mask", "test"), words=words)
    att = attribute_codes(img, codes, paths, 16)
    obj, foreign, mismatch, foreign_obj = _per_pixel_reference(img, codes, paths)
    assert np.array_equal(att.object_of_pixel, obj)
    # the object runs handed on are those pixel_runs finds in the object image
    for got, want in zip(att.runs, pixel_runs(att.object_of_pixel, w), strict=True):
        assert np.array_equal(got, want)
    ver = att.verification
    assert (ver.foreign_codes or {}).get("pixels", 0) == foreign and foreign > 0
    assert (ver.code_mismatches or {}).get("pixels", 0) == mismatch and mismatch > 0
    assert ver.foreign_objects["pixels"] == foreign_obj == 10


def test_value_runs_split_at_rows_and_changes():
    a = np.array([1, 1, 2, 2, 2, 2, 3, 3], dtype=np.uint32)
    b = np.array([0, 0, 0, 5, 5, 5, 5, 5], dtype=np.uint32)
    start, length = value_runs([a, b], width=4)
    # rows [0..3], [4..7]; changes of a at 2, 6; of b at 3
    assert start.tolist() == [0, 2, 3, 4, 6] and length.tolist() == [2, 1, 1, 2, 2]


@pytest.mark.parametrize("bits,layout,size", [(16, "seed", (193, 61)), (8, "square", (67, 35)), (4, "seed", (8, 8)),
                                              (4, "square", (9, 5))])
def test_block_runs_are_the_runs_cut_at_block_edges(bits, layout, size):
    """Object runs cut at the block edges: the pieces pixel_runs finds with the block image as cuts."""
    from semantics_cli.pipeline.decode.verify import block_runs

    grid = BlockGrid(bits, layout, *size)
    w, h = size
    rng = np.random.default_rng(bits)
    # long runs of few objects (some across several blocks), background -1 and foreign -2 among them
    obj = np.repeat(rng.integers(-2, 4, size=w * h // 7 + 1), rng.integers(1, 3 * w // 2 + 2, size=w * h // 7 + 1))
    obj = obj[: w * h]
    pb = grid.pixel_block_image.reshape(-1)
    block, length, who = block_runs(grid, *pixel_runs(obj, w))
    start, want_len, want_obj = pixel_runs(obj, w, cuts=pb)
    assert block.tolist() == pb[start].tolist() and length.tolist() == want_len.tolist()
    assert who.tolist() == want_obj.tolist()
    # and, per pixel: every pixel of an object is counted once in its own block
    mine = obj >= 0
    per_pixel = np.bincount(pb[mine] * 4 + obj[mine], minlength=grid.num_blocks * 4)
    assert np.array_equal(np.bincount(block * 4 + who, weights=length, minlength=grid.num_blocks * 4), per_pixel)
    assert (length > 0).all() and length.sum() == mine.sum() and block.size > pixel_runs(obj, w)[0].size


@pytest.mark.parametrize("bits,layout,size", [(16, "seed", (1920, 1080)), (8, "square", (641, 359)),
                                              (4, "seed", (8, 8)), (64, "seed", (4096, 2160))])
def test_block_pixel_counts_are_the_pixels_of_each_block(bits, layout, size):
    grid = BlockGrid(bits, layout, *size)
    counted = np.bincount(grid.pixel_block_image.reshape(-1), minlength=grid.num_blocks)
    assert np.array_equal(grid.block_pixel_counts, counted)
    assert grid.block_pixel_counts.sum() == size[0] * size[1]


# ------------------------------------------------------------------ process settings
def _child(code: str, env: dict | None = None) -> str:
    full = dict(os.environ)
    full.pop("SCENESEM_MALLOC", None)
    full.update(env or {})
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=full, capture_output=True, text=True,
                          check=True).stdout.strip()


_RSS_PROBE = """
    import numpy as np
    from semantics_cli.render.memory import tune_allocator
    def rss():
        return int(next(l for l in open('/proc/self/status') if l.startswith('VmRSS')).split()[1]) // 1024
    tuned = tune_allocator()
    a = np.ones(96 << 20, dtype=np.uint8)
    peak = rss()
    del a
    print(tuned, peak - rss())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator: Linux only")
def test_tuned_allocator_keeps_freed_frame_buffers_for_reuse():
    tuned, released = _child(_RSS_PROBE).split()
    assert tuned == "True" and int(released) < 16  # a 96 MiB buffer stays in the heap for the next frame
    tuned, released = _child(_RSS_PROBE, {"SCENESEM_MALLOC": "system"}).split()
    assert tuned == "False" and int(released) > 80  # glibc's defaults: unmapped at once



_RENDER_FAULTS = """
    import resource
    from semantics_cli.render import RenderConfig, render_frame
    from semantics_cli.render import testscenes as ts
    from semantics_cli.render import memory
    frame, cam = ts.table_frame(0.0), ts.table_camera(160, 90)
    cfg = RenderConfig(spp=16, max_depth=4, batch_size=1 << 16, aovs=frozenset({"beauty"}))
    render_frame(frame, cam, cfg)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    render_frame(frame, cam, cfg)
    print(memory._tuned, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator: Linux only")
def test_render_frame_from_python_reuses_its_pass_buffers():
    """``render_frame`` called from Python (no CLI, no pool: the process's own allocator settings) tunes the
    allocator too, so a second frame's pass buffers (about 16 MB per 65,536-path pass here, four passes) come from
    the heap rather than as fresh pages: measured 82k minor faults and 0.18 s of system time per 640x360, 16-spp
    frame of the glass table before, 2.7k and 0.008 s after. Here: about 500 faults for the second frame, against
    about 8,000 with glibc's defaults (``SCENESEM_MALLOC=system``)."""
    tuned, faults = _child(_RENDER_FAULTS).split()
    assert tuned == "True" and int(faults) < 1500
    tuned, faults = _child(_RENDER_FAULTS, {"SCENESEM_MALLOC": "system"}).split()
    assert tuned == "False" and int(faults) > 3000

def test_worker_image_threads_are_set():
    out = _child("""
        import OpenImageIO as oiio
        from semantics_cli.io.imagefile import set_threads
        set_threads(1)
        print(oiio.get_int_attribute("threads"), oiio.get_int_attribute("exr_threads"))
    """)
    assert out == "1 1"


# ------------------------------------------------------------------ decoding the parts just written
def test_header_attributes_as_read_equal_the_file(tmp_path):
    from semantics_cli.io.exr import ExrPart, attributes_as_read, write_exr

    head = {"scenesem/clamp": np.float32(0.1), "scenesem/frame": 61.5, "scenesem/spp": 16, "scenesem/seed": np.int64(2**31 - 1),
            "scenesem/camera": "/Camera", "scenesem/zero": 0.0}
    part = ExrPart(aovs.PART_MASK, ("id.object",), np.zeros((2, 3, 1), np.uint32), "uint", head)
    write_exr(tmp_path / "h.exr", [part])
    back = read_exr_header(tmp_path / "h.exr")[0].attributes
    want = attributes_as_read(head)
    assert {k: back[k] for k in head} == want
    assert want["scenesem/clamp"] == float(np.float32(0.1)) != 0.1 and want["scenesem/seed"] == 2**31 - 1
    assert all(type(back[k]) is type(want[k]) for k in head)


@pytest.mark.parametrize("kinds,clamp", [(("mask", "id"), 0.0), (("mask", "id", "depth", "preview"), 0.1)])
def test_decoding_the_parts_written_equals_decoding_the_file(tmp_path, kinds, clamp):
    from semantics_cli.pipeline.decode import decode_frame_files
    from semantics_cli.pipeline.render import RenderSession

    enc = tmp_path / "t.usda"
    encode_scene(EncodeConfig(scene=TABLE, output=enc, bits=16, resolution=(96, 54), frames="1,40.5"))
    session = RenderSession(RenderJobConfig(scene=enc, output=str(tmp_path / "r.####.exr"), aovs=kinds,
                                            clamp=clamp, spp=1, workers=1))
    for t in (1.0, 40.5):
        res = session.render(t, keep_parts=True)
        assert res.parts is not None
        img = mask_of_parts(res.path, res.parts, 16)  # the parts really are decoded, not the file read back
        assert img is not None and img.words is res.parts[[p.name for p in res.parts].index("mask")].pixels
        assert img.source.depth_aov == ("depth" in kinds)
        ok_mem, mem = decode_frame_files(enc, res.path, str(tmp_path / "mem.####.json"), t, parts=res.parts)
        ok_file, from_file = decode_frame_files(enc, res.path, str(tmp_path / "file.####.json"), t)
        assert ok_mem and ok_file
        text_mem = mem.read_text().replace("mem.", "X.")
        assert text_mem == from_file.read_text().replace("file.", "X.")


def test_decoding_with_the_rendered_scene_equals_reading_the_stage(tmp_path):
    """A run task hands decode the FrameScene and accelerator it rendered with: the same JSON, no second read."""
    from semantics_cli.pipeline.decode import decode_frame_files, sequence
    from semantics_cli.pipeline.render import RenderSession

    enc = tmp_path / "t.usda"
    encode_scene(EncodeConfig(scene=TABLE, output=enc, bits=16, resolution=(96, 54), frames="1,40.5,80"))
    session = RenderSession(RenderJobConfig(scene=enc, output=str(tmp_path / "r.####.exr"), aovs=("mask", "id"),
                                            spp=1, workers=1))
    first = None
    for t in (1.0, 40.5, 80.0):
        res = session.render(t, keep_parts=True)
        assert res.scene is not None and res.scene.accel.frame is res.scene.traced
        first = first or res.scene
        sequence._FRAME_DECODERS.clear()
        ok_shared, shared = decode_frame_files(enc, res.path, str(tmp_path / "a.####.json"), t, parts=res.parts,
                                               scene=res.scene)
        seq = next(iter(sequence._FRAME_DECODERS.values()))
        assert seq.recaster.accel is None  # the render's accelerator was traced, none was built
        if t != 1.0:  # another frame's scene is not used for this one: the stage is read
            decode_frame_files(enc, res.path, str(tmp_path / "b.####.json"), t, parts=res.parts, scene=first)
            assert seq.recaster.accel is not None
        sequence._FRAME_DECODERS.clear()
        ok_file, from_file = decode_frame_files(enc, res.path, str(tmp_path / "c.####.json"), t)
        assert ok_shared and ok_file
        assert shared.read_bytes() == from_file.read_bytes()  # the JSON names the render, not itself
        if t != 1.0:
            assert (tmp_path / shared.name.replace("a.", "b.")).read_bytes() == shared.read_bytes()


def test_json_with_the_block_text_kept_equals_the_plain_dump(renders, monkeypatch):
    """to_json with one BlockText over frames (and a camera change) writes what dumps(to_dict()) writes."""
    import dataclasses

    from semantics_cli.pipeline.decode import decode_frame_files, sequence
    from semantics_cli.pipeline.semantics.model import BlockText, dumps

    d, enc, out = renders
    seen = []
    real = sequence._Sequence._semantics

    def keep(self, *args, **kwargs):
        seen.append(real(self, *args, **kwargs))
        return seen[-1]

    monkeypatch.setattr(sequence._Sequence, "_semantics", keep)
    for t in (1.0, 61.0):
        decode_frame_files(enc, d / f"ids.{int(t):04d}.exr", str(d / "bt.####.json"), t)
    first, second = seen
    shifted = first.camera.world_from_cam.copy()
    shifted[0, 3] += 0.25  # the camera 0.25 along x
    moved = dataclasses.replace(first.camera, world_from_cam=shifted)
    other = dataclasses.replace(second, camera=moved)
    cache = BlockText()
    texts = []
    for sem in (first, second, other, first):
        texts.append(sem.to_json(cache))
        assert texts[-1] == dumps(sem.to_dict())
    assert texts[0] != texts[1] != texts[2]  # the frames differ, and the moved camera's rays
    assert json.loads(texts[2])["blocks"]["centre_near_plane"] != json.loads(texts[1])["blocks"]["centre_near_plane"]
    assert (d / "bt.0061.json").read_text() == texts[1]
