"""FrameBlockAPI: registration, generated files, exact 64-bit round trips through .usda and .usdc."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom  # noqa: I001  (semantics_cli.usd registers the plugin first)

from semantics_cli.errors import SchemaError
from semantics_cli.model.encoding import EncodingMeta
from semantics_cli.usd import SCHEMA_DIR
from semantics_cli.usd import schema as S


def _source(tmp_path: Path) -> Path:
    src = tmp_path / "src.usda"
    stage = Usd.Stage.CreateNew(str(src))
    UsdGeom.Sphere.Define(stage, "/World/a")
    UsdGeom.Cube.Define(stage, "/World/b")
    UsdGeom.Xform.Define(stage, "/World/inst")
    stage.GetRootLayer().Save()
    return src


def _encoding(bits=64, frames=(1.0, 2.0, 3.0)):
    rng = np.random.default_rng(7)
    objects = ("/World/a", "/World/b", "/World/inst/m0", "/World/inst/sub/m1")
    anchors = ("/World/a", "/World/b", "/World/inst", "/World/inst")
    codes = rng.integers(0, 2**63, size=(len(frames), 4, 3), dtype=np.uint64) * np.uint64(2) + np.uint64(1)
    codes[0, 0] = [2**64 - 1, 2**64 - 1, 2**63]  # the extremes
    blocks = [[np.sort(rng.choice(65536, size=5, replace=False)).astype(np.uint32) for _ in objects] for _ in frames]
    blocks[1][2] = np.zeros(0, np.uint32)  # an object covering nothing
    meta = EncodingMeta("cam", camera="/cam", resolution=(1920, 1080), bits=bits, layout="seed", cols=128, rows=512)
    return S.Encoding("cam", meta, list(frames), objects, anchors, codes, blocks)


def test_schema_registered_and_applied():
    assert S.schema_registered()
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/p", "Xform")
    assert prim.ApplyAPI(S.API_NAME, "cam")
    assert prim.HasAPI(S.API_NAME, "cam")
    n = prim.GetAttribute(S.attr_name("cam", "n"))
    assert n.Get() == 8  # schema fallback
    assert n.GetTypeName() == Sdf.ValueTypeNames.Int


@pytest.mark.parametrize("ext", [".usda", ".usdc"])
def test_round_trip_exact(tmp_path, ext):
    src = _source(tmp_path)
    before = src.read_bytes()
    enc = _encoding()
    out = tmp_path / "sub" / f"enc{ext}"
    S.write_encoding(src, out, enc)
    assert src.read_bytes() == before  # the user's file is never modified
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp left
    stage = Usd.Stage.Open(str(out))
    assert stage.GetRootLayer().subLayerPaths[0] == "../src.usda"
    back = S.read_encoding(stage, "cam")
    order = [back.objects.index(p) for p in enc.objects]
    assert back.frames == enc.frames
    assert np.array_equal(back.codes[:, order], enc.codes)
    assert back.codes.dtype == np.uint64 and int(back.codes[0, order[0], 0]) == 2**64 - 1
    for f in range(3):
        for k, j in enumerate(order):
            assert np.array_equal(back.blocks[f][j], enc.blocks[f][k])
    assert back.meta.bits == 64 and back.meta.resolution == (1920, 1080)
    prim = stage.GetPrimAtPath("/World/a")
    assert prim.HasAPI(S.API_NAME, "cam")
    assert prim.GetAttribute(S.attr_name("cam", "n")).Get() == 64


def test_several_encodings_and_errors(tmp_path):
    src = _source(tmp_path)
    e1 = _encoding()
    S.write_encoding(src, tmp_path / "one.usda", e1)
    e2 = _encoding()
    e2.name = "side"
    S.write_encoding(tmp_path / "one.usda", tmp_path / "two.usda", e2)
    stage = Usd.Stage.Open(str(tmp_path / "two.usda"))
    assert set(S.list_encodings(stage)) == {"cam", "side"}
    with pytest.raises(SchemaError, match="several encodings"):
        S.read_encoding(stage)
    with pytest.raises(SchemaError, match="no encoding named"):
        S.read_encoding(stage, "nope")
    plain = Usd.Stage.Open(str(src))
    with pytest.raises(SchemaError, match="no frameblock encoding"):
        S.read_encoding(plain)


def test_generated_schema_is_current(tmp_path):
    pytest.importorskip("jinja2")
    from semantics_cli.usd.genschema import generate

    generate(SCHEMA_DIR / "schema.usda", tmp_path)
    for name in ("generatedSchema.usda", "plugInfo.json"):
        assert (tmp_path / name).read_text() == (SCHEMA_DIR / name).read_text(), name


def test_without_plugin_is_a_clear_error(tmp_path):
    src = _source(tmp_path)
    S.write_encoding(src, tmp_path / "enc.usda", _encoding())
    code = (
        "import sys, os\n"
        "from pxr import Usd\n"  # pxr first, and its schema registry built before our plugin
        "Usd.SchemaRegistry().FindAppliedAPIPrimDefinition('CollectionAPI')\n"
        "from semantics_cli.usd import schema as S\n"
        "from semantics_cli.errors import SchemaError\n"
        "s = Usd.Stage.Open(sys.argv[1])\n"
        "try:\n"
        "    S.read_encoding(s)\n"
        "except SchemaError as e:\n"
        "    print('ERR', e)\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "PXR_PLUGINPATH_NAME"}
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path / "enc.usda")], capture_output=True, text=True, env=env)
    out = res.stdout.strip()
    assert out.startswith("ERR") and "not registered" in out and "PXR_PLUGINPATH_NAME" in out, (out, res.stderr)
