"""Broken renders fail verification, each with its one-line reason and the prims concerned.

Every broken render is made for real: an honest render of the bundled scene is read
with ``io.exr``, changed the way a broken pipeline would change it, and written back
as an EXR; then ``decode`` must fail it.
"""

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt  # noqa: E402, I001

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.io import exr
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode.sequence import DecodeConfig, decode_sequence
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from tests.conftest import TABLE

W, H = 192, 108
LEG = "/Table/OuterTable/Legs/Leg_03"


@pytest.fixture(scope="module")
def honest(tmp_path_factory):
    """Encodings (visible and exact) of frames 1 and 31 and their honest renders, which verify."""
    d = tmp_path_factory.mktemp("honest")
    for method in ("visible", "exact"):
        encode_scene(EncodeConfig(scene=TABLE, output=d / f"{method}.usda", frames="1,31", resolution=(W, H),
                                  bits=8, method=method))
        render_sequence(RenderJobConfig(scene=d / f"{method}.usda", output=str(d / f"{method}.####.exr"), spp=1,
                                        max_depth=1, aovs=("mask", "id", "depth")))
        rep = decode(d / f"{method}.usda", d / f"{method}.####.exr", d / f"{method}.####.json")
        assert rep.exit_code == 0, [f.line for f in rep.frames]
    return d


def decode(enc, renders, out, **kw):
    return decode_sequence(DecodeConfig(encoded=enc, renders=str(renders), output=str(out), **kw))


def decode_one(enc, render, out, t):
    rep = decode(enc, render, out, frames=repr(float(t)))
    (frame,) = rep.frames
    return frame, (json.loads(Path(frame.output).read_text()) if frame.output else None)


def object_index(part: exr.ExrPart, path: str) -> int:
    manifest = json.loads(part.attributes[aovs.H_ID_MANIFEST])
    return next(int(i) for i, p in manifest.items() if p == path)


def erase(src: Path, dst: Path, path: str) -> int:
    """Write ``src`` with every pixel of ``path`` set to background in the mask and id AOVs; returns the pixels."""
    parts = exr.read_exr(src)
    mask = parts[aovs.PART_MASK]
    ids = mask.pixels[..., mask.channels.index(aovs.ID_CHANNEL)]
    hit = ids == object_index(mask, path) + 1
    pixels = mask.pixels.copy()
    pixels[hit] = 0
    parts[aovs.PART_MASK] = dataclasses.replace(mask, pixels=pixels)
    exr.write_exr(dst, list(parts.values()))
    return int(hit.sum())


def test_honest_renders_have_no_recast_mismatch(honest):
    for method in ("visible", "exact"):
        for t in (1, 31):
            doc = json.loads((honest / f"{method}.{t:04d}.json").read_text())
            v = doc["verification"]
            assert v["status"] == "verified" and v["recast"]["mismatches"] == 0 and v["recast"]["samples"] == 4096
            assert v["provenance"]["layer_match"] is True and v["provenance"]["codes_match"] is True
            assert v["provenance"]["source_match"] is True and doc["provenance"]["spp"] == 1
            assert (v["erased"] is not None) == (method == "visible")


def test_erased_object_fails_with_visible_method(honest, tmp_path):
    n = erase(honest / "visible.0001.exr", tmp_path / "r.0001.exr", LEG)
    assert n > 0
    frame, doc = decode_one(honest / "visible.usda", tmp_path / "r.####.exr", tmp_path / "s.####.json", 1)
    v = doc["verification"]
    assert frame.status == "failed" and v["status"] == "failed"
    line = next(f for f in v["failures"] if "erased" in f)
    assert LEG in line and "exact :blocks show none of their pixels" in line
    assert [it["path"] for it in v["erased"]["items"]] == [LEG] and v["erased"]["blocks"] >= 1


def test_erased_object_fails_with_a_geometric_method(honest, tmp_path):
    ring = "/Table/OuterTable/OuterRing"
    n = erase(honest / "exact.0001.exr", tmp_path / "r.0001.exr", ring)
    assert n > 200
    frame, doc = decode_one(honest / "exact.usda", tmp_path / "r.####.exr", tmp_path / "s.####.json", 1)
    v = doc["verification"]
    assert frame.status == "failed"
    line = next(f for f in v["failures"] if "re-cast" in f)
    assert ring in line
    assert v["recast"]["mismatches"] > v["recast"]["tolerance"] and v["recast"]["items"][0]["path"] == ring
    # the re-cast samples that mismatch are pixels of the ring (the test's own pixel count bounds them)
    assert v["recast"]["mismatches"] <= n


def _moved_leg_scene(d: Path) -> Path:
    """The bundled scene with one leg moved by a tenth of its width (measured here with BBoxCache)."""
    src = d / "table.usda"
    shutil.copy(TABLE, src)
    stage = Usd.Stage.Open(str(src))
    leg = stage.GetPrimAtPath(LEG)
    box = UsdGeom.BBoxCache(Usd.TimeCode(1), [UsdGeom.Tokens.default_]).ComputeWorldBound(leg).ComputeAlignedRange()
    width = box.GetSize()[0]
    UsdGeom.Xformable(leg).AddTranslateOp().Set(Gf.Vec3d(0.1 * width, 0, 0))
    stage.GetRootLayer().Save()
    assert Sdf.Layer.FindOrOpen(str(src)) is not None
    return src


def test_render_of_another_version_of_the_scene_fails(honest, tmp_path):
    src = _moved_leg_scene(tmp_path)
    encode_scene(EncodeConfig(scene=src, output=tmp_path / "enc.usda", frames="1,31", resolution=(W, H), bits=8,
                              method="visible"))
    frame, doc = decode_one(tmp_path / "enc.usda", honest / "visible.####.exr", tmp_path / "s.####.json", 1)
    v = doc["verification"]
    assert frame.status == "failed" and v["provenance"]["layer_match"] is False
    assert v["provenance"]["source_match"] is False
    assert any("another version of the scene" in f for f in v["failures"])


def test_re_encoding_that_adds_frames_keeps_earlier_renders_valid(honest, tmp_path):
    # a batch run adds frames: the layer changes, this frame's codes and the scene do not
    encode_scene(EncodeConfig(scene=TABLE, output=tmp_path / "enc.usda", frames="1,31,61", resolution=(W, H),
                              bits=8, method="visible"))
    frame, doc = decode_one(tmp_path / "enc.usda", honest / "visible.####.exr", tmp_path / "s.####.json", 1)
    v = doc["verification"]
    assert frame.status == "verified", v["failures"]
    assert v["provenance"] == {**v["provenance"], "layer_match": False, "source_match": True, "codes_match": True}
    assert any("re-encoded after this render" in n for n in v["notes"])


def test_render_of_another_encoding_fails(honest, tmp_path):
    encode_scene(EncodeConfig(scene=TABLE, output=tmp_path / "enc.usda", frames="1,31", resolution=(W, H), bits=8,
                              method="visible", layout="square"))
    frame, _ = decode_one(tmp_path / "enc.usda", honest / "visible.####.exr", tmp_path / "s.####.json", 1)
    # the header names another grid: the frame fails before any pixel is read
    assert frame.status == "failed" or frame.error
    assert "render was made for encoding" in frame.line


def test_codes_digest_mismatch_fails(honest, tmp_path):
    parts = exr.read_exr(honest / "exact.0001.exr")
    parts = {n: dataclasses.replace(p, attributes={**p.attributes, aovs.H_CODES_DIGEST: "0" * 16})
             for n, p in parts.items()}
    exr.write_exr(tmp_path / "r.0001.exr", list(parts.values()))
    frame, doc = decode_one(honest / "exact.usda", tmp_path / "r.####.exr", tmp_path / "s.####.json", 1)
    assert frame.status == "failed" and doc["verification"]["provenance"]["codes_match"] is False
    assert any("codes digest differs" in f for f in doc["verification"]["failures"])


def test_swapped_frame_fails(honest, tmp_path):
    # frame 31's render under frame 1's name: the header says so
    shutil.copy(honest / "exact.0031.exr", tmp_path / "r.0001.exr")
    frame, _ = decode_one(honest / "exact.usda", tmp_path / "r.####.exr", tmp_path / "s.####.json", 1)
    assert frame.error and "render is of frame 31, expected frame 1" in frame.line
    # and with its header rewritten to frame 1 (digests dropped): the re-cast rays see the moved parts
    parts = exr.read_exr(honest / "exact.0031.exr")
    strip = {aovs.H_FRAME: repr(1.0)}
    parts = {n: dataclasses.replace(p, attributes={**{k: v for k, v in p.attributes.items()
                                                      if k != aovs.H_CODES_DIGEST}, **strip})
             for n, p in parts.items()}
    exr.write_exr(tmp_path / "q.0001.exr", list(parts.values()))
    frame, doc = decode_one(honest / "exact.usda", tmp_path / "q.####.exr", tmp_path / "t.####.json", 1)
    v = doc["verification"]
    assert frame.status == "failed"
    assert any("re-cast" in f for f in v["failures"]), v["failures"]
    assert v["recast"]["mismatches"] > v["recast"]["tolerance"]


def test_pixels_painted_into_a_foreign_block_fail(honest, tmp_path):
    parts = exr.read_exr(honest / "exact.0001.exr")
    mask = parts[aovs.PART_MASK]
    idx = object_index(mask, LEG)
    ids = mask.pixels[..., mask.channels.index(aovs.ID_CHANNEL)]
    src = np.argwhere(ids == idx + 1)[0]
    pixels = mask.pixels.copy()
    pixels[0, 0] = pixels[src[0], src[1]]  # the leg's code and id in the top-left corner (sky)
    parts[aovs.PART_MASK] = dataclasses.replace(mask, pixels=pixels)
    exr.write_exr(tmp_path / "r.0001.exr", list(parts.values()))
    frame, doc = decode_one(honest / "exact.usda", tmp_path / "r.####.exr", tmp_path / "s.####.json", 1)
    v = doc["verification"]
    assert frame.status == "failed"
    assert any("blocks their codes do not claim" in f for f in v["failures"])
    assert [it["path"] for it in v["misses"]["items"]] == [LEG] and v["misses"]["items"][0]["blocks"] == [0]


def test_damaged_provenance_values_are_null_not_a_crash(honest, tmp_path):
    parts = exr.read_exr(honest / "exact.0001.exr")
    bad = {aovs.H_SPP: "many", aovs.H_CLAMP: "nan", aovs.H_SEED: "x"}
    parts = {n: dataclasses.replace(p, attributes={**p.attributes, **bad}) for n, p in parts.items()}
    exr.write_exr(tmp_path / "r.0001.exr", list(parts.values()))
    frame, doc = decode_one(honest / "exact.usda", tmp_path / "r.####.exr", tmp_path / "s.####.json", 1)
    assert frame.status == "verified", doc["verification"]["failures"]
    assert doc["provenance"]["spp"] is None and doc["provenance"]["clamp"] is None and doc["provenance"]["seed"] is None
    assert doc["provenance"]["max_depth"] == 1


TWO_IN_ONE_BLOCK = """#usda 1.0
(
    defaultPrim = "World"
)
def Xform "World"
{
    def Camera "Cam"
    {
        token projection = "orthographic"
        float horizontalAperture = 64
        float verticalAperture = 32
        double3 xformOp:translate = (0, 0, 10)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def Mesh "A"
    {
        uniform token subdivisionScheme = "none"
        point3f[] points = [(-3.18, 1.42, 0), (-3.02, 1.42, 0), (-3.02, 1.58, 0), (-3.18, 1.58, 0)]
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
    }
    def Mesh "B"
    {
        uniform token subdivisionScheme = "none"
        point3f[] points = [(-2.98, 1.42, 0), (-2.82, 1.42, 0), (-2.82, 1.58, 0), (-2.98, 1.58, 0)]
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
    }
}
"""


@pytest.mark.parametrize("with_id", [False, True])
def test_objects_sharing_a_code_are_not_called_erased(tmp_path, with_id):
    # two quads in one 4x4-pixel block (0.1 unit per pixel): both claim block 0 only, so they share one code;
    # without the id AOV the pixels of both go to one of them, and the other's block is not an erasure
    src = tmp_path / "two.usda"
    src.write_text(TWO_IN_ONE_BLOCK)
    encode_scene(EncodeConfig(scene=src, output=tmp_path / "enc.usda", resolution=(64, 32), bits=8,
                              method="visible"))
    render_sequence(RenderJobConfig(scene=tmp_path / "enc.usda", output=str(tmp_path / "r.####.exr"), spp=1,
                                    max_depth=1, aovs=("mask", "depth")))
    if not with_id:  # the mask alone, as a tool that writes no id AOV would leave it
        parts = exr.read_exr(tmp_path / "r.0000.exr")
        mask = parts[aovs.PART_MASK]
        keep = [i for i, c in enumerate(mask.channels) if c != aovs.ID_CHANNEL]
        parts[aovs.PART_MASK] = dataclasses.replace(mask, channels=tuple(mask.channels[i] for i in keep),
                                                    pixels=np.ascontiguousarray(mask.pixels[..., keep]))
        exr.write_exr(tmp_path / "r.0000.exr", list(parts.values()))
    rep = decode(tmp_path / "enc.usda", tmp_path / "r.####.exr", tmp_path / "s.####.json")
    (frame,) = rep.frames
    doc = json.loads(Path(frame.output).read_text())
    v = doc["verification"]
    assert v["shared_codes"]["count"] == 1 and v["erased"]["blocks"] == 0
    assert frame.status == "verified", v["failures"]
    assert [o["blocks"]["claimed"] for o in doc["objects"]] == [1, 1]


def test_recast_object_query_equals_primary_hits():
    """The re-cast's object-only query hits what primary_hits (intersect) hits, static and moving objects alike."""
    from semantics_cli.pipeline.decode.checks import Recaster, cast_pixel_centres
    from semantics_cli.render import make_accelerator
    from semantics_cli.render.integrator import primary_hits
    from semantics_cli.usd.stage import StageScene

    stage = StageScene.open(TABLE)
    cam_path = stage.cameras()[0]
    rec = Recaster()
    w, h = 320, 180
    pix = rec.sample(w, h)
    y, x = np.divmod(pix, w)
    accel = make_accelerator()
    for t in (1.0, 37.0, 90.5):
        frame, cam = stage.frame(t), stage.camera(cam_path, t, w, h, "expand")
        got = cast_pixel_centres(frame, cam, accel, x + 0.5, y + 0.5)
        want = primary_hits(frame, cam, make_accelerator(), x + 0.5, y + 0.5)
        assert got.dtype == np.int32 and np.array_equal(got, want)
        assert np.unique(want).size > 10  # many objects seen


# ------------------------------------------------------------------ nested scatter through an internal reference
def _scatter_landscape(path: Path, rocks: int = 160, fields: int = 3) -> Path:
    """A scattered landscape of the shape of arnold-usd's test_0237, built with the USD API.

    ``/World/Assets/geo`` holds a ground ("mountain") and a PointInstancer of ``rocks`` tiny
    rocks (sub-pixel at the test's resolution, many sharing one block); ``/World/Field`` is a
    PointInstancer whose prototype *internally references* ``/World/Assets/geo``, so every field
    copy holds a nested instancer; ``/World/Stash`` references the group too but is invisible.
    The time range starts at 1009. Anchors of the encoding (the ground, the inner instancer)
    are inside the referenced group, so their opinions reach the prototype and the stash.
    """
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1009)
    stage.SetEndTimeCode(1012)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 6, 22))
    cam.AddRotateXOp().Set(-18.0)
    geo = "/World/Assets/geo"
    ground = UsdGeom.Mesh.Define(stage, f"{geo}/Mountain")
    ground.CreatePointsAttr([(-4, 0, -4), (4, 0, -4), (4, 0.6, 4), (-4, 0.6, 4)])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    ground.CreateSubdivisionSchemeAttr("none")
    scatter = UsdGeom.PointInstancer.Define(stage, f"{geo}/RockScatter")
    rock = UsdGeom.Mesh.Define(stage, f"{geo}/RockScatter/Prototypes/Rock")
    s = 0.03  # a 6 cm rock: a fifth of a pixel at 192 x 108
    rock.CreatePointsAttr([(x * s, y * s + s, z * s) for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)])
    rock.CreateFaceVertexCountsAttr([4] * 6)
    rock.CreateFaceVertexIndicesAttr([0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5])
    rock.CreateSubdivisionSchemeAttr("none")
    scatter.CreatePrototypesRel().SetTargets([rock.GetPath()])
    rng = np.random.default_rng(1009)
    xz = rng.uniform(-3.5, 3.5, (rocks, 2))
    pos = np.stack([xz[:, 0], 0.3 + 0.075 * xz[:, 1], xz[:, 1]], axis=1).astype(np.float32)  # on the slope
    scatter.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(pos))
    scatter.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(rocks, np.int32)))
    field = UsdGeom.PointInstancer.Define(stage, "/World/Field")
    patch = stage.DefinePrim("/World/Field/Prototypes/Patch", "Xform")
    patch.GetReferences().AddInternalReference(Sdf.Path(geo))
    field.CreatePrototypesRel().SetTargets([patch.GetPath()])
    field.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(8.5 * (i - fields // 2), 0, -9) for i in range(fields)]))
    field.CreateProtoIndicesAttr(Vt.IntArray([0] * fields))
    stash = stage.DefinePrim("/World/Stash", "Xform")
    stash.GetReferences().AddInternalReference(Sdf.Path(geo))
    UsdGeom.Imageable(stash).CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def landscape(tmp_path_factory):
    """The landscape encoded (visible, frame 1009) and rendered honestly (mask and id at pixel centres)."""
    d = tmp_path_factory.mktemp("landscape")
    src = _scatter_landscape(d / "landscape.usda")
    encode_scene(EncodeConfig(scene=src, output=d / "enc.usda", frames="1009", resolution=(W, H), bits=8,
                              method="visible"))
    render_sequence(RenderJobConfig(scene=d / "enc.usda", output=str(d / "r.####.exr"), spp=1, max_depth=1,
                                    aovs=("mask", "id")))
    return d


def test_encoding_objects_are_the_stage_objects_not_their_referenced_copies(landscape):
    from semantics_cli.usd import schema as usd_schema
    from semantics_cli.usd.stage import StageScene

    enc = usd_schema.read_encoding(StageScene.open(landscape / "enc.usda").stage)
    # the objects as USD itself lists them: the ground and each rock, in place and per field copy
    stage = Usd.Stage.Open(str(landscape / "landscape.usda"))
    scatter = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Assets/geo/RockScatter"))
    rocks = len(scatter.GetPositionsAttr().Get())
    fields = len(UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Field")).GetPositionsAttr().Get())
    want = {"/World/Assets/geo/Mountain"} | {f"/World/Assets/geo/RockScatter/instance_{j}/Rock" for j in range(rocks)}
    for i in range(fields):
        base = f"/World/Field/instance_{i}/Patch"
        want |= {f"{base}/Mountain"} | {f"{base}/RockScatter/instance_{j}/Rock" for j in range(rocks)}
    assert len(enc.objects) == len(set(enc.objects)) == len(want) and set(enc.objects) == want
    # the referencing prims compose the anchors' opinions (the leak the encoding must not read as objects)
    encoded = Usd.Stage.Open(str(landscape / "enc.usda"))
    for leaked in ("/World/Field/Prototypes/Patch/Mountain", "/World/Stash/RockScatter"):
        assert f"{usd_schema.API_NAME}:{enc.name}" in encoded.GetPrimAtPath(leaked).GetAppliedSchemas()


def test_nested_scatter_through_a_reference_verifies(landscape):
    rep = decode(landscape / "enc.usda", landscape / "r.####.exr", landscape / "s.####.json", cutoff=0.2)
    (frame,) = rep.frames
    doc = json.loads(Path(frame.output).read_text())
    v = doc["verification"]
    assert frame.status == "verified", v["failures"]
    assert v["erased"]["blocks"] == 0 and v["recast"]["mismatches"] == 0
    assert not any("no longer on the stage" in n for n in v["notes"])
    # the shape the check has to cope with: many sub-pixel rocks, several of them sharing one code
    seen = [o for o in doc["objects"] if "/RockScatter/" in o["path"] and o["visible_pixels"] > 0]
    assert len(seen) > 100 and v["shared_codes"]["count"] > 10
    assert doc["frame"] == 1009


def test_erased_nested_rock_fails(landscape, tmp_path):
    parts = exr.read_exr(landscape / "r.1009.exr")
    manifest = json.loads(parts[aovs.PART_MASK].attributes[aovs.H_ID_MANIFEST])
    ids = parts[aovs.PART_MASK].pixels[..., parts[aovs.PART_MASK].channels.index(aovs.ID_CHANNEL)]
    values, counts = np.unique(ids[ids > 0], return_counts=True)
    nested = [(c, manifest[str(v - 1)]) for v, c in zip(values.tolist(), counts.tolist(), strict=True)
              if manifest[str(v - 1)].startswith("/World/Field/instance_1/Patch/RockScatter/")]
    rock = max(nested)[1]
    n = erase(landscape / "r.1009.exr", tmp_path / "r.1009.exr", rock)
    assert n > 0
    rep = decode(landscape / "enc.usda", tmp_path / "r.####.exr", tmp_path / "s.####.json", cutoff=0.2)
    (frame,) = rep.frames
    v = json.loads(Path(frame.output).read_text())["verification"]
    assert frame.status == "failed"
    line = next(f for f in v["failures"] if "erased" in f)
    assert rock in line and [it["path"] for it in v["erased"]["items"]] == [rock]
