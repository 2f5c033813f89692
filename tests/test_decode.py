"""``scenesem decode`` end to end: real USD stages, real encodes, real EXR/PNG files.

Renders are made by ray casting pixel centres through the encoding's camera
(``Camera.pixel_centre_rays``, the renderer's own primary rays) against the
stage's triangles with a vectorised Moller-Trumbore test, then written with
:func:`semantics_cli.io.exr.write_exr` following :mod:`semantics_cli.model.aovs`.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from conftest import CORPUS, ROOT

import semantics_cli.usd
from semantics_cli.errors import DecodeError, ScenesemError
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.io import cryptomatte, cryptomatte_layers, exr, images
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence, read_mask
from semantics_cli.pipeline.decode.attribute import attribute_crypto
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.semantics.model import SCHEMA_VERSION
from semantics_cli.usd import schema as usd_schema
from semantics_cli.usd.stage import StageScene
from tests.usd_helpers import add_perspective_camera

# pxr must load after semantics_cli.usd (it registers the schema plugin); this
# statement keeps the import sorter from moving pxr above it
PLUGIN_DIR = semantics_cli.usd.SCHEMA_DIR

from pxr import Gf, Sdf, Usd, UsdGeom, UsdSemantics  # noqa: E402

SCHEMA = json.loads((ROOT / "schemas" / "semantics.schema.json").read_text())
VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)
CRYPTO = CORPUS / "cryptomatte"
W, H = 128, 96

# name, size, position at frame 1 (moves +0.3 x per frame), labels
CUBES = [
    ("a", 1.0, (-2.0, 0.0, 0.0), ["chair"]),
    ("b", 1.5, (2.0, 1.0, -2.0), []),
    ("front", 0.8, (2.4, 1.3, 1.0), []),  # hides part of b
    ("c", 0.6, (0.5, -1.5, 1.0), []),
    ("gone", 1.0, (60.0, 0.0, 0.0), []),  # off-screen: code 0
]


# ------------------------------------------------------------------ helpers
def make_stage(path: Path, cubes=CUBES, frames=(1, 2)) -> Path:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(frames[0])
    stage.SetEndTimeCode(frames[-1])
    UsdGeom.Xform.Define(stage, "/World")
    add_perspective_camera(stage, "/World/cam", z=10, vertical_aperture=27.0)
    for name, size, pos, labels in cubes:
        cube = UsdGeom.Cube.Define(stage, f"/World/{name}")
        cube.CreateSizeAttr(size)
        op = cube.AddTranslateOp()
        for t in frames:
            op.Set(Gf.Vec3d(pos[0] + 0.3 * (t - frames[0]), pos[1], pos[2]), t)
        cube.AddRotateXYZOp().Set(Gf.Vec3f(10, 20, 30))
        if labels:
            UsdSemantics.LabelsAPI.Apply(cube.GetPrim(), "class").CreateLabelsAttr(labels)
    stage.GetRootLayer().Save()
    return path


def encode(src: Path, out: Path, bits=8, layout="seed", resolution=(W, H)) -> Path:
    encode_scene(EncodeConfig(scene=src, output=out, bits=bits, layout=layout, resolution=resolution))
    return out


def raycast(frame, camera, chunk=2048):
    """Object (frame index, -1 none) and depth of every pixel-centre ray; (h*w,) each."""
    o, d, tmax = camera.pixel_centre_rays()
    tris = frame.vertices[frame.triangles]
    v0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    n = o.shape[0]
    obj = np.full(n, -1, dtype=np.int64)
    depth = np.full(n, np.inf)
    for s in range(0, n, chunk):  # chunks of rays
        oo, dd, tm = o[s : s + chunk, None, :], d[s : s + chunk, None, :], tmax[s : s + chunk, None]
        p = np.cross(dd, e2[None])
        det = np.einsum("ntk,tk->nt", p, e1)
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        sv = oo - v0[None]
        u = np.einsum("ntk,ntk->nt", sv, p) * inv
        q = np.cross(sv, e1[None])
        v = np.einsum("ntk,ntk->nt", np.broadcast_to(dd, q.shape), q) * inv
        t = np.einsum("tk,ntk->nt", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t <= tm)
        t = np.where(hit, t, np.inf)
        j = np.argmin(t, axis=1)
        best = t[np.arange(t.shape[0]), j]
        got = np.isfinite(best)
        obj[s : s + chunk] = np.where(got, frame.tri_object[j], -1)
        pts = oo[:, 0] + np.where(got, best, 0.0)[:, None] * dd[:, 0]
        depth[s : s + chunk] = np.where(got, -camera.to_camera(pts)[:, 2], np.inf)
    return obj, depth


class Render:
    """A ray-cast frame of an encoded stage, in the encoding's object table order."""

    def __init__(self, enc_path: Path, t: float):
        ss = StageScene.open(enc_path)
        enc = usd_schema.read_encoding(ss.stage)
        meta = enc.meta
        self.enc, self.t = enc, t
        self.width, self.height = meta.resolution
        self.bits = meta.bits
        cam = ss.camera(meta.camera, t, self.width, self.height, meta.conform)
        frame = ss.frame(t)
        obj_f, depth = raycast(frame, cam)
        table = {p: i for i, p in enumerate(enc.objects)}
        to_table = np.array([table[p] for p in frame.paths])
        self.frame_paths = frame.paths
        self.obj_frame = obj_f.reshape(self.height, self.width)
        self.obj = np.where(obj_f >= 0, to_table[np.maximum(obj_f, 0)], -1).reshape(self.height, self.width)
        self.codes = np.zeros((self.height * self.width, 3), np.uint64)
        hit = obj_f >= 0
        self.codes[hit] = enc.codes[enc.frame_index(t)][self.obj.reshape(-1)[hit]]
        self.codes = self.codes.reshape(self.height, self.width, 3)
        self.depth = depth.astype(np.float32).reshape(self.height, self.width)
        self.camera = cam

    def headers(self, **override) -> dict:
        m = self.enc.meta
        h = {aovs.H_VERSION: aovs.FORMAT_VERSION, aovs.H_ENCODING: self.enc.name, aovs.H_BITS: self.bits,
             aovs.H_LAYOUT: m.layout, aovs.H_COLS: m.cols, aovs.H_ROWS: m.rows,
             aovs.H_FRAME: repr(float(self.t)), aovs.H_CAMERA: m.camera}
        h.update(override)
        return h

    def write_exr(self, path: Path, mask=True, ids=True, preview="float", codes=None, headers=None, crypto=False):
        codes = self.codes if codes is None else codes
        head = self.headers() if headers is None else headers
        parts = []
        aux_ch, aux = [aovs.DEPTH_CHANNEL], [self.depth[..., None]]
        if preview:
            aux_ch += list(aovs.PREVIEW_CHANNELS)
            aux.append((codes.astype(np.float64) / (2**self.bits - 1)).astype(np.float32))
        parts.append(exr.ExrPart(aovs.PART_AUX, tuple(aux_ch), np.concatenate(aux, axis=2), "float", dict(head)))
        if preview == "half":
            parts[0] = exr.ExrPart(aovs.PART_AUX, tuple(aux_ch), np.concatenate(aux, axis=2).astype(np.float16),
                                   "half", dict(head))
        ch, planes = [], []
        if mask:
            ch += list(aovs.mask_channels(self.bits))
            planes.append(aovs.split_words(codes, self.bits))
        if ids:
            ch.append(aovs.ID_CHANNEL)
            planes.append((self.obj_frame + 1).astype(np.uint32)[..., None])
        if ch:
            mh = dict(head)
            mh[aovs.H_ID_MANIFEST] = aovs.id_manifest_json(self.frame_paths)
            parts.append(exr.ExrPart(aovs.PART_MASK, tuple(ch), np.concatenate(planes, axis=2).astype(np.uint32),
                                     "uint", mh))
        if crypto:
            parts.append(self.crypto_part())
        exr.write_exr(path, parts)
        return path

    def crypto_part(self, names=None):
        names = list(self.enc.objects) if names is None else names
        ids = np.zeros((self.height, self.width, 6), np.float32)
        cov = np.zeros_like(ids)
        hit = self.obj >= 0
        ids[..., 0][hit] = cryptomatte.id_float(names)[self.obj[hit]]
        cov[..., 0][hit] = 1.0
        return cryptomatte_layers.cryptomatte_part(aovs.CRYPTO_LAYER, ids, cov, names)

    def counts(self) -> np.ndarray:
        return np.bincount(self.obj[self.obj >= 0], minlength=len(self.enc.objects))


def load_valid(path, thin=False) -> dict:
    """Parse a semantics JSON and validate it against the schema.

    ``thin`` validates the column tables on their first 1024 rows only (jsonschema
    in Python takes seconds over 65536-row columns; every row has the same type).
    """
    doc = json.loads(Path(path).read_text())
    checked = doc
    if thin:
        checked = json.loads(json.dumps(doc))
        for table in ("blocks", "block_objects"):
            for key, col in checked[table].items():
                if isinstance(col, list):
                    checked[table][key] = col[:1024]
    errors = sorted(VALIDATOR.iter_errors(checked), key=lambda e: list(e.path))
    assert not errors, f"{path}: {errors[0].message} at {list(errors[0].path)}"
    return doc


def check_outputs(report, thin=False):
    """Every JSON a decode wrote validates against the schema; returns them by frame."""
    docs = {}
    for f in report.frames:
        if f.output is not None:
            docs[f.time] = load_valid(f.output, thin)
    return docs


def run(enc, renders, out, **kw):
    cfg = DecodeConfig(encoded=enc, renders=str(renders), output=str(out), **kw)
    return decode_sequence(cfg)


# ---------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("scene")
    src = make_stage(d / "src.usda")
    enc = encode(src, d / "enc8.usda", bits=8)
    renders = {t: Render(enc, t) for t in (1.0, 2.0)}
    for t, r in renders.items():
        r.write_exr(d / f"r.{int(t):04d}.exr")
    return {"dir": d, "src": src, "enc": enc, "renders": renders, "pattern": d / "r.####.exr"}


def copy_renders(scene, dst: Path) -> Path:
    for t in scene["renders"]:
        shutil.copy(scene["dir"] / f"r.{int(t):04d}.exr", dst / f"r.{int(t):04d}.exr")
    return dst / "r.####.exr"


# ------------------------------------------------------------------- tests
def test_honest_sequence_verifies(scene, tmp_path):
    calls = []
    cfg = DecodeConfig(encoded=scene["enc"], renders=str(scene["pattern"]), output=str(tmp_path / "s.####.json"))
    report = decode_sequence(cfg, progress=lambda n=1, total=None, info=None: calls.append((n, total)))
    assert calls == [(0, 2), (1, None), (1, None)]
    assert report.exit_code == 0, [f.line for f in report.frames]
    assert [f.status for f in report.frames] == ["verified", "verified"]
    docs = check_outputs(report)
    for t, doc in docs.items():
        r = scene["renders"][t]
        assert doc["schema"] == SCHEMA_VERSION and doc["frame"] == int(t) and doc["time_code"] == t
        assert doc["resolution"] == [W, H] and (doc["cols"], doc["rows"]) == (16, 8)
        objs = {o["path"]: o for o in doc["objects"]}
        counts = r.counts()
        assert [o["visible_pixels"] for o in doc["objects"]] == counts.tolist()
        assert sum(counts) == doc["verification"]["object_pixels"] > 0
        # tight boxes = brute force
        for o in doc["objects"]:
            ys, xs = np.nonzero(r.obj == o["index"])
            expect = [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1] if xs.size else None
            assert o["bbox_tight"] == expect
        # occlusion: b is partly behind "front"; front is unoccluded; gone is off-screen
        assert 0.05 < objs["/World/b"]["occlusion"] < 1
        assert objs["/World/front"]["occlusion"] == 0.0
        assert objs["/World/gone"]["visible_pixels"] == 0 and objs["/World/gone"]["occlusion"] is None
        assert objs["/World/gone"]["bbox_loose"] is None and objs["/World/gone"]["mask"]["r"] == 0
        loose, tight = objs["/World/b"]["bbox_loose"], objs["/World/b"]["bbox_tight"]
        assert loose[0] <= tight[0] and loose[1] <= tight[1] and loose[2] >= tight[2] - 1 and loose[3] >= tight[3] - 1
        # transforms as authored
        a = objs["/World/a"]
        assert np.allclose(a["translate"], [-2.0 + 0.3 * (t - 1), 0, 0])
        assert np.allclose(a["rotate_xyz"], [10, 20, 30]) and np.allclose(a["scale"], 1)
        assert a["labels"] == ["chair"] and objs["/World/b"]["labels"] == []
        assert a["taxonomies"] == {"class": ["chair"]} and objs["/World/b"]["taxonomies"] == {}
        lo, hi = np.array(a["world_bounds"])
        assert np.all(lo < a["translate"]) and np.all(np.array(a["translate"]) < hi) and np.all(hi - lo < 1.8)
        # neighbours: symmetric, within the cutoff, nearest first
        for o in doc["objects"]:
            dists = [n["distance"] for n in o["neighbours"]]
            assert dists == sorted(dists) and all(x <= 100.0 for x in dists)
            for nb in o["neighbours"]:
                back = doc["objects"][nb["index"]]["neighbours"]
                assert any(x["index"] == o["index"] and x["distance"] == nb["distance"] for x in back)
        # the pair table: d, depth, coverage against a direct computation
        bo, blocks = doc["block_objects"], doc["blocks"]
        assert bo["count"] == len(bo["block"]) == blocks["pairs_start"][-1]
        pb = (np.arange(H)[:, None] * 8 // H) * 16 + (np.arange(W)[None, :] * 16 // W)
        for row in range(bo["count"]):  # test-side check of every pair (few)
            b, o = bo["block"][row], bo["object"][row]
            here = (pb == b) & (r.obj == o)
            assert bo["pixels"][row] == int(here.sum())
            assert bo["coverage"][row] == pytest.approx(here.sum() / (pb == b).sum())
            if here.any():
                assert bo["nearest_depth"][row] == pytest.approx(float(r.depth[here].min()), rel=1e-6)
                assert bo["visible"][row] and bo["claimed"][row] and bo["ghost"][row] is None
            else:
                assert bo["nearest_depth"][row] is None and bo["ghost"][row] in ("occluded", "ambiguity")
            x0, y0, x1, y1 = blocks["bounds"][b]
            origin, _, _ = r.camera.rays(np.array([(x0 + x1) / 2]), np.array([(y0 + y1) / 2]))
            pos = np.array(doc["objects"][o]["centre"])
            assert bo["d"][row] == pytest.approx(float(np.linalg.norm(pos - origin[0])), rel=1e-9)
            assert bo["ray_distance"][row] <= bo["d"][row] + 1e-12
        # a code claims exactly its blocks
        ghosts = doc["verification"]["ghosts"]
        assert ghosts["occluded"] + ghosts["ambiguity"] == sum(g is not None for g in bo["ghost"])
    lines = Path(report.index).read_text().splitlines()
    assert report.index == tmp_path / "s.index.jsonl"
    assert [json.loads(x)["status"] for x in lines] == ["verified", "verified"]


def test_tampered_pixels_are_foreign_codes(scene, tmp_path):
    r = scene["renders"][1.0]
    codes = r.codes.copy()
    ys, xs = np.nonzero(r.obj == -1)
    pick = np.arange(7) * 97 % ys.size
    codes[ys[pick], xs[pick]] = [0xAB, 0x01, 0x80]  # no object has this code
    r.write_exr(tmp_path / "r.0001.exr", codes=codes)
    report = run(scene["enc"], tmp_path / "r.####.exr", tmp_path / "s.####.json", frames="1")
    assert report.exit_code == 1
    (f,) = report.frames
    assert f.status == "failed" and f.summary["foreign_code_pixels"] == 7
    assert "7 pixels carry 1 codes of no object" in f.line
    doc = check_outputs(report)[1.0]
    item = doc["verification"]["foreign_codes"]["items"][0]
    assert (item["r"], item["g"], item["b"], item["pixels"]) == ("ab", "01", "80", 7)


def test_id_aov_catches_swapped_codes(scene, tmp_path):
    r = scene["renders"][1.0]
    k_a = r.enc.objects.index("/World/a")
    k_c = r.enc.objects.index("/World/c")
    codes = r.codes.copy()
    on_a = r.obj == k_a
    codes[on_a] = r.enc.codes[0][k_c]  # a's pixels painted with c's (valid) code
    r.write_exr(tmp_path / "r.0001.exr", codes=codes)
    report = run(scene["enc"], tmp_path / "r.####.exr", tmp_path / "s.####.json", frames="1")
    (f,) = report.frames
    assert f.summary["code_mismatch_pixels"] == int(on_a.sum()) and f.summary["foreign_code_pixels"] == 0
    doc = check_outputs(report)[1.0]
    assert doc["verification"]["code_mismatches"]["items"] == [{"index": k_a, "path": "/World/a", "pixels": int(on_a.sum())}]
    assert report.exit_code == 1


def test_stage_changed_after_encoding_gives_misses(tmp_path):
    src = make_stage(tmp_path / "src.usda")
    enc = encode(src, tmp_path / "enc.usda")
    layer = Sdf.Layer.FindOrOpen(str(src))  # move c by 1.5 units after encoding
    attr = layer.GetAttributeAtPath("/World/c.xformOp:translate")
    for t in layer.ListTimeSamplesForPath(attr.path):
        v = layer.QueryTimeSample(attr.path, t)
        layer.SetTimeSample(attr.path, t, Gf.Vec3d(v[0] + 1.5, v[1] + 1.0, v[2]))
    layer.Save()
    Render(enc, 1.0).write_exr(tmp_path / "r.0001.exr")
    report = run(enc, tmp_path / "r.####.exr", tmp_path / "s.####.json", frames="1")
    (f,) = report.frames
    assert report.exit_code == 1 and f.summary["missed_pixels"] > 0
    assert "blocks their codes do not claim" in f.line
    doc = check_outputs(report)[1.0]
    misses = doc["verification"]["misses"]
    assert [m["path"] for m in misses["items"]] == ["/World/c"]
    assert misses["items"][0]["pixels"] == misses["pixels"] == f.summary["missed_pixels"]
    c = next(o for o in doc["objects"] if o["path"] == "/World/c")
    assert c["blocks"]["missed"] == misses["pairs"] > 0


def test_dropped_frame_fails_with_one_line(scene, tmp_path):
    pattern = copy_renders(scene, tmp_path)
    (tmp_path / "r.0002.exr").unlink()
    report = run(scene["enc"], pattern, tmp_path / "s.####.json")
    assert report.exit_code == 1
    ok, missing = report.frames
    assert ok.status == "verified" and (tmp_path / "s.0001.json").exists()
    assert missing.status == "failed" and missing.output is None and not (tmp_path / "s.0002.json").exists()
    assert missing.line == f"frame 2: render {tmp_path / 'r.0002.exr'} is missing"
    index = [json.loads(x) for x in report.index.read_text().splitlines()]
    assert [i["status"] for i in index] == ["verified", "failed"] and index[1]["error"].endswith("is missing")


def test_truncated_file_fails_with_one_line(scene, tmp_path):
    pattern = copy_renders(scene, tmp_path)
    data = (tmp_path / "r.0001.exr").read_bytes()
    (tmp_path / "r.0001.exr").write_bytes(data[: len(data) // 2])
    report = run(scene["enc"], pattern, tmp_path / "s.####.json")
    bad, good = report.frames
    assert report.exit_code == 1 and good.status == "verified"
    assert bad.status == "failed" and bad.error and "\n" not in bad.error and "Traceback" not in bad.error
    assert str(tmp_path / "r.0001.exr") in bad.error


def test_png_masks_limits(scene, tmp_path):
    r = scene["renders"][1.0]
    images.write_png(tmp_path / "p.0001.png", r.codes.astype(np.uint8))  # n = 8: value == code
    report = run(scene["enc"], tmp_path / "p.####.png", tmp_path / "s.####.json", frames="1")
    assert report.exit_code == 0, report.frames[0].line
    doc = check_outputs(report)[1.0]
    assert doc["source"]["kind"] == "image" and doc["source"]["detail"].startswith("8-bit PNG")
    assert doc["source"]["id_aov"] is False and doc["source"]["depth_aov"] is False
    assert [o["visible_pixels"] for o in doc["objects"]] == r.counts().tolist()
    assert all(v is None for v in doc["block_objects"]["nearest_depth"])
    # the same scene encoded with 16 bits: 8-bit PNG refused, 16-bit PNG accepted
    enc16 = encode(scene["src"], tmp_path / "enc16.usda", bits=16)
    r16 = Render(enc16, 1.0)
    images.write_png(tmp_path / "q.0001.png", (r16.codes & np.uint64(0xFF)).astype(np.uint8))
    report = run(enc16, tmp_path / "q.####.png", tmp_path / "t.####.json", frames="1")
    (f,) = report.frames
    assert report.exit_code == 1 and f.output is None
    assert f.error.endswith("8-bit PNG holds masks of at most 8 bits; this encoding uses 16")
    images.write_png(tmp_path / "w.0001.png", r16.codes.astype(np.uint16))
    report = run(enc16, tmp_path / "w.####.png", tmp_path / "u.####.json", frames="1")
    assert report.exit_code == 0, report.frames[0].line
    assert check_outputs(report)[1.0]["source"]["detail"].startswith("16-bit PNG")


def test_preview_channels_limits(scene, tmp_path):
    r = scene["renders"][1.0]
    r.write_exr(tmp_path / "r.0001.exr", mask=False, ids=False, preview="float")
    report = run(scene["enc"], tmp_path / "r.####.exr", tmp_path / "s.####.json", frames="1")
    assert report.exit_code == 0, report.frames[0].line
    doc = check_outputs(report)[1.0]
    assert doc["source"]["kind"] == "mask_preview" and doc["source"]["depth_aov"]
    assert [o["visible_pixels"] for o in doc["objects"]] == r.counts().tolist()
    enc16 = encode(scene["src"], tmp_path / "enc16.usda", bits=16)
    Render(enc16, 1.0).write_exr(tmp_path / "h.0001.exr", mask=False, ids=False, preview="half")
    report = run(enc16, tmp_path / "h.####.exr", tmp_path / "t.####.json", frames="1")
    assert "HALF mask_preview channels holds masks of at most 11 bits; this encoding uses 16" in report.frames[0].error


def test_render_for_another_encoding_or_resolution(scene, tmp_path):
    r = scene["renders"][1.0]
    small = exr.ExrPart(aovs.PART_MASK, aovs.mask_channels(8), np.zeros((48, 64, 3), np.uint32), "uint",
                        r.headers(**{aovs.H_ENCODING: "other"}))
    exr.write_exr(tmp_path / "r.0001.exr", [small])
    report = run(scene["enc"], tmp_path / "r.####.exr", tmp_path / "s.####.json", frames="1")
    (f,) = report.frames
    assert f.status == "failed" and "\n" not in f.error
    assert "render was made for encoding 'other' (8 bits, seed, 16x8 blocks) at 64x48, " \
           "the encoding is 'cam' (8 bits, seed, 16x8 blocks) at 128x96" in f.error
    images.write_png(tmp_path / "p.0001.png", np.zeros((48, 64, 3), np.uint8))
    report = run(scene["enc"], tmp_path / "p.####.png", tmp_path / "s.####.json", frames="1")
    assert report.frames[0].error.endswith("render is 64x48, the encoding is 128x96")
    # a render of frame 2 named as frame 1
    shutil.copy(scene["dir"] / "r.0002.exr", tmp_path / "x.0001.exr")
    report = run(scene["enc"], tmp_path / "x.####.exr", tmp_path / "s.####.json", frames="1")
    assert report.frames[0].error.endswith("render is of frame 2, expected frame 1")


def test_decoding_is_deterministic(scene, tmp_path):
    (tmp_path / "one").mkdir()
    (tmp_path / "two").mkdir()
    run(scene["enc"], scene["pattern"], tmp_path / "one" / "s.####.json")
    run(scene["enc"], scene["pattern"], tmp_path / "two" / "s.####.json")
    for name in ("s.0001.json", "s.0002.json"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()
    one = [json.loads(x) for x in (tmp_path / "one" / "s.index.jsonl").read_text().splitlines()]
    two = [json.loads(x) for x in (tmp_path / "two" / "s.index.jsonl").read_text().splitlines()]
    for a, b in zip(one, two, strict=True):
        assert {**a, "output": None} == {**b, "output": None}


def test_strict_fails_on_ghosts(scene, tmp_path):
    lax = run(scene["enc"], scene["pattern"], tmp_path / "a.####.json")
    ghosts = [f.summary["ghost_occluded"] + f.summary["ghost_ambiguity"] for f in lax.frames]
    assert lax.exit_code == 0 and all(g > 0 for g in ghosts)
    strict = run(scene["enc"], scene["pattern"], tmp_path / "b.####.json", strict=True)
    assert strict.exit_code == 1
    for f, g in zip(strict.frames, ghosts, strict=True):
        assert f.status == "failed" and f"{g} ghost blocks" in f.line and "--strict" in f.line
    check_outputs(strict)


def test_shared_codes_told_apart_by_the_id_aov(tmp_path):
    # two small cubes inside one 8x12-pixel block get one code
    cubes = [("left", 0.14, (0.15, 0.45, 0.0), []), ("right", 0.14, (0.45, 0.45, 0.0), []), ("big", 1.0, (-2.0, -1.0, 0.0), [])]
    enc = encode(make_stage(tmp_path / "src.usda", cubes, frames=(1,)), tmp_path / "enc.usda")
    r = Render(enc, 1.0)
    kl, kr = r.enc.objects.index("/World/left"), r.enc.objects.index("/World/right")
    assert (r.enc.codes[0][kl] == r.enc.codes[0][kr]).all() and r.counts()[kl] > 0 and r.counts()[kr] > 0
    r.write_exr(tmp_path / "r.0001.exr")
    report = run(enc, tmp_path / "r.####.exr", tmp_path / "s.####.json")
    assert report.exit_code == 0
    doc = check_outputs(report)[1.0]
    shared = doc["verification"]["shared_codes"]
    assert shared["count"] == 1 and shared["items"][0]["resolved_by_id"] is True
    assert sorted(shared["items"][0]["paths"]) == ["/World/left", "/World/right"]
    assert [o["visible_pixels"] for o in doc["objects"]] == r.counts().tolist()
    assert doc["objects"][kl]["shares_code_with"] == ["/World/right"] and doc["objects"][kl]["shares_code_count"] == 1
    # a large group (a million instances in few codes) lists its first 32 others and counts them all
    from types import SimpleNamespace

    from semantics_cli.pipeline.semantics.records import MAX_SHARED_PATHS, _share_groups, _shared_indices

    paths = [f"/p{j}" for j in range(100)]
    group, rank, head, size = _share_groups([list(range(99, -1, -1))], 100)
    cols = SimpleNamespace(share_group=group, share_rank=rank, share_head=head)
    listed = _shared_indices(cols, slice(5, 6))[0]
    assert [paths[j] for j in listed] == [p for p in paths if p != "/p5"][:MAX_SHARED_PATHS] == \
        paths[:5] + paths[6:MAX_SHARED_PATHS + 1]
    assert size.tolist() == [100] and _shared_indices(cols, slice(50, 51))[0].tolist() == list(range(32))
    # without an id AOV (PNG) the group goes to its first object, and the JSON says so
    images.write_png(tmp_path / "p.0001.png", r.codes.astype(np.uint8))
    report = run(enc, tmp_path / "p.####.png", tmp_path / "t.####.json")
    doc = check_outputs(report)[1.0]
    assert doc["verification"]["shared_codes"]["items"][0]["resolved_by_id"] is False
    assert any("share one code" in n for n in doc["verification"]["notes"])
    first, second = sorted([kl, kr])
    vis = [o["visible_pixels"] for o in doc["objects"]]
    assert vis[first] == r.counts()[kl] + r.counts()[kr] and vis[second] == 0


def test_cryptomatte_render_with_stage(scene, tmp_path):
    r = scene["renders"][1.0]
    exr.write_exr(tmp_path / "k.0001.exr", [r.crypto_part()])  # a foreign renderer: no scenesem headers
    report = run(scene["enc"], tmp_path / "k.####.exr", tmp_path / "s.####.json", frames="1", cryptomatte=True)
    assert report.exit_code == 0, report.frames[0].line
    doc = check_outputs(report)[1.0]
    assert doc["source"]["kind"] == "cryptomatte" and doc["source"]["cryptomatte_layer"] == aovs.CRYPTO_LAYER
    assert [o["visible_pixels"] for o in doc["objects"]] == r.counts().tolist()
    assert all(o["mask"] is not None and len(o["cryptomatte_id"]) == 8 for o in doc["objects"])
    bo = doc["block_objects"]
    cov = [c for c, p in zip(bo["coverage"], bo["pixels"], strict=True) if p]
    assert cov and all(0 < c <= 1 for c in cov)
    # an unknown prim in the layer is a foreign object
    names = list(r.enc.objects)
    names[r.enc.objects.index("/World/c")] = "/World/intruder"
    exr.write_exr(tmp_path / "k.0001.exr", [r.crypto_part(names)])
    report = run(scene["enc"], tmp_path / "k.####.exr", tmp_path / "s.####.json", frames="1", cryptomatte=True)
    (f,) = report.frames
    assert f.status == "failed" and f.summary["foreign_object_pixels"] == r.counts()[r.enc.objects.index("/World/c")]
    items = check_outputs(report)[1.0]["verification"]["foreign_objects"]["items"]
    assert items[0]["name"] == "/World/intruder"


@pytest.mark.skipif(not (CRYPTO / "multichannel.exr").exists(), reason="Cryptomatte samples not present")
def test_cryptomatte_corpus_stage_less(tmp_path):
    path = CRYPTO / "multichannel.exr"
    layer = cryptomatte_layers.read_cryptomatte(path, "crypto_object")
    names = sorted(layer.manifest)
    report = decode_sequence(DecodeConfig(encoded=None, renders=str(path), output=str(tmp_path / "m.json"),
                                          cryptomatte="crypto_object", bits=8))
    assert report.exit_code == 0 and report.frames[0].status == "unverified"
    doc = load_valid(tmp_path / "m.json")
    assert doc["camera"] is None and doc["encoding"] is None and doc["resolution"] == [128, 128]
    by_name = {o["path"]: o for o in doc["objects"]}
    assert [o["path"] for o in doc["objects"][: len(names)]] == names
    # the decoder's pixel sets against the mattes computed from the manifest names
    img = read_mask(path, 8, "crypto_object")
    ids = layer.id_of(names).view(np.uint32)
    att = attribute_crypto(img, ids, tuple(names), BlockGrid(8, "seed", 128, 128))
    obj = att.object_of_pixel.reshape(128, 128)
    mattes = layer.mattes(names)  # (k, h, w)
    strong = mattes > 0.5
    assert strong.any()
    for i in np.unique(np.nonzero(strong)[0]):  # names with strong pixels
        assert (obj[strong[i]] == i).all(), names[i]
    # exactly: a pixel goes to the name whose matte is the largest (ties to the first), when positive
    best = np.argmax(mattes, axis=0)
    expect = np.where(mattes.max(axis=0) > 0, best, -1)
    background = cryptomatte.matte(layer.ids, layer.coverage, 0.0)  # Arnold's background ID 0 with coverage
    expect = np.where(background >= mattes.max(axis=0), -1, expect)
    assert (obj == expect).all()
    counts = np.bincount(obj[obj >= 0], minlength=len(names))
    assert [by_name[n]["visible_pixels"] for n in names] == counts.tolist()
    # per block: summed matte / block pixels
    bo = doc["block_objects"]
    row = int(np.argmax(bo["coverage"]))
    b, o = bo["block"][row], bo["object"][row]
    x0, y0, x1, y1 = doc["blocks"]["bounds"][b]
    assert bo["coverage"][row] == pytest.approx(float(mattes[o, y0:y1, x0:x1].sum()) / ((x1 - x0) * (y1 - y0)), rel=1e-5)


@pytest.mark.skipif(not (CRYPTO / "multichannel.exr").exists(), reason="Cryptomatte samples not present")
def test_cryptomatte_several_layers_need_a_name(tmp_path):
    report = decode_sequence(DecodeConfig(encoded=None, renders=str(CRYPTO / "multichannel.exr"),
                                          output=str(tmp_path / "m.json"), cryptomatte=True, bits=8))
    (f,) = report.frames
    assert report.exit_code == 1 and "several Cryptomatte layers" in f.error and "crypto_object" in f.error


def test_64_bit_masks_reach_the_json_intact(tmp_path):
    # 64 bits need 256x256 blocks: the square layout at 256x256 has one-pixel blocks
    cubes = [("wide", 1.0, (3.5, 0.0, 0.0), []), ("mid", 1.0, (0.0, 0.0, 0.0), [])]
    enc = encode(make_stage(tmp_path / "src.usda", cubes, frames=(1,)), tmp_path / "enc.usda", bits=64,
                 layout="square", resolution=(256, 256))
    r = Render(enc, 1.0)
    big = r.enc.codes[0].max()
    assert int(big) > 2**53  # precondition: a code a float64 cannot hold
    r.write_exr(tmp_path / "r.0001.exr", preview=None)
    report = run(enc, tmp_path / "r.####.exr", tmp_path / "s.####.json")
    assert report.exit_code == 0, report.frames[0].line
    doc = check_outputs(report, thin=True)[1.0]
    assert doc["blocks"]["count"] == len(doc["blocks"]["bits"]) == 65536
    for o, code in zip(doc["objects"], r.enc.codes[0], strict=True):
        m = o["mask"]
        assert [m["r"], m["g"], m["b"]] == [int(c) for c in code]
        assert [int(m["r_hex"], 16), int(m["g_hex"], 16), int(m["b_hex"], 16)] == [int(c) for c in code]
        assert len(m["r_hex"]) == 16
    assert [o["visible_pixels"] for o in doc["objects"]] == r.counts().tolist()


def test_frame_not_encoded_and_bad_inputs(scene, tmp_path):
    report = run(scene["enc"], scene["pattern"], tmp_path / "s.####.json", frames="1,5")
    assert report.frames[1].error.startswith("frame 5 was not encoded (encoding 'cam' holds 2 frames")
    with pytest.raises(ScenesemError, match="needs a frame placeholder"):
        run(scene["enc"], scene["dir"] / "r.0001.exr", tmp_path / "s.json")
    with pytest.raises(ScenesemError, match="no frameblock encoding"):
        run(scene["src"], scene["pattern"], tmp_path / "s.####.json")
    with pytest.raises(ScenesemError, match="disagrees with encoding"):
        run(scene["enc"], scene["pattern"], tmp_path / "s.####.json", bits=16)
    with pytest.raises(ScenesemError, match="--cryptomatte"):
        decode_sequence(DecodeConfig(encoded=None, renders=str(scene["pattern"]), output=str(tmp_path / "x.json")))


def test_decodes_what_the_renderer_writes(scene, tmp_path):
    """The renderer's own arrays and EXR writer (render_frame + render_job.build_parts)."""
    from semantics_cli.pipeline.render import RenderJobConfig, build_parts, plan_render
    from semantics_cli.render import RenderConfig, render_frame

    stage = StageScene.open(scene["enc"])
    job = RenderJobConfig(scene=scene["enc"], output=str(tmp_path / "r.####.exr"), spp=4, max_depth=0)
    plan, _ = plan_render(stage, job)
    for f, t in enumerate(plan.times):  # two frames
        frame = stage.frame(t)
        camera = stage.camera(plan.camera, t, plan.width, plan.height, plan.conform)
        codes = plan.code_rows[f]
        result = render_frame(frame, camera, RenderConfig(spp=4, max_depth=0), object_masks=codes)
        exr.write_exr(tmp_path / f"r.{int(t):04d}.exr", build_parts(result, plan, job, t, stage.objects, codes))
    report = run(scene["enc"], tmp_path / "r.####.exr", tmp_path / "s.####.json")
    assert report.exit_code == 0, [f.line for f in report.frames]
    docs = check_outputs(report)
    for t, doc in docs.items():
        assert doc["source"]["kind"] == "mask" and doc["source"]["id_aov"] and doc["source"]["depth_aov"]
        assert doc["verification"]["header"]["codes_digest_match"] is True
        assert [o["visible_pixels"] for o in doc["objects"]] == scene["renders"][t].counts().tolist()
    # the same files through their Cryptomatte layer (anti-aliased coverage from 4 samples)
    report = run(scene["enc"], tmp_path / "r.####.exr", tmp_path / "c.####.json", cryptomatte=aovs.CRYPTO_LAYER)
    assert report.exit_code == 0, [f.line for f in report.frames]
    for t, doc in check_outputs(report).items():
        vis = np.array([o["visible_pixels"] for o in doc["objects"]])
        ref = scene["renders"][t].counts()
        assert np.abs(vis - ref).sum() <= 0.2 * ref.sum() and (vis[ref > 50] > 0).all()


def test_decode_frame_files_for_run(scene, tmp_path):
    from semantics_cli.pipeline.decode import decode_frame_files

    out = str(tmp_path / "j.####.json")
    ok, path = decode_frame_files(scene["enc"], scene["dir"] / "r.0002.exr", out, 2.0)
    assert ok and path == tmp_path / "j.0002.json" and load_valid(path)["frame"] == 2
    stamp = path.stat().st_mtime_ns
    ok, again = decode_frame_files(scene["enc"], scene["dir"] / "r.0002.exr", out, 2.0, resume=True)
    assert ok and again == path and path.stat().st_mtime_ns == stamp  # kept, not decoded again
    with pytest.raises(DecodeError, match="frame 1: render .* is missing"):
        decode_frame_files(scene["enc"], tmp_path / "none.exr", out, 1.0)
    with pytest.raises(DecodeError, match="render is of frame 2, expected frame 1"):
        decode_frame_files(scene["enc"], scene["dir"] / "r.0002.exr", out, 1.0)


def test_summary_lines(scene, tmp_path):
    pattern = copy_renders(scene, tmp_path)
    (tmp_path / "r.0002.exr").unlink()
    report = run(scene["enc"], pattern, tmp_path / "s.####.json")
    lines = report.summary_lines()
    assert lines[-2] == f"frame 2: render {tmp_path / 'r.0002.exr'} is missing"
    ghosts = report.frames[0].summary["ghost_occluded"] + report.frames[0].summary["ghost_ambiguity"]
    assert lines[-1] == (f"decoded 2 frames of encoding 'cam': 1 verified, 1 failed; {ghosts} ghost blocks; "
                         f"index {tmp_path / 's.index.jsonl'}")


def test_gzip_output_holds_the_same_json_and_resumes(scene, tmp_path):
    import gzip

    from semantics_cli.pipeline.decode import decode_frame_files, read_semantics

    plain = tmp_path / "p"
    small = tmp_path / "p" / "gz"
    run(scene["enc"], scene["pattern"], plain / "s.####.json")
    rep = run(scene["enc"], scene["pattern"], small / "s.####.json.gz")
    assert rep.exit_code == 0 and (small / "s.index.jsonl").exists()
    for t in (1, 2):
        raw = (small / f"s.{t:04d}.json.gz").read_bytes()
        assert raw[:2] == b"\x1f\x8b" and len(raw) < (plain / f"s.{t:04d}.json").stat().st_size / 2
        a, b = json.loads(gzip.decompress(raw)), json.loads((plain / f"s.{t:04d}.json").read_text())
        assert a.pop("render") != b.pop("render") and a == b  # only the relative render path differs
        assert read_semantics(small / f"s.{t:04d}.json.gz") == json.loads(gzip.decompress(raw))
    first = [(small / f"s.{t:04d}.json.gz").read_bytes() for t in (1, 2)]
    (small / "s.0001.json.gz").unlink()
    (small / "s.0002.json.gz").unlink()
    assert run(scene["enc"], scene["pattern"], small / "s.####.json.gz").exit_code == 0
    assert [(small / f"s.{t:04d}.json.gz").read_bytes() for t in (1, 2)] == first  # deterministic gzip bytes
    before = (small / "s.0001.json.gz").stat().st_mtime_ns
    ok, path = decode_frame_files(encoded=scene["enc"], exr=scene["dir"] / "r.0001.exr",
                                  output=str(small / "s.####.json.gz"), time=1.0, resume=True)
    assert ok and path.stat().st_mtime_ns == before  # kept: read back through gzip
