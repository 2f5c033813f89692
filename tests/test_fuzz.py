"""Bad input does not get in: mutated .usda text and mutated EXR bytes end in a result or one clear error.

Bounded in count and time (hypothesis ``max_examples`` and a per-example deadline).
"""

import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from semantics_cli.errors import ScenesemError
from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene

SEED_USDA = """#usda 1.0
(
    startTimeCode = 1
    endTimeCode = 2
    upAxis = "Y"
)
def Camera "Cam"
{
    float focalLength = 35
    float horizontalAperture = 36
    float verticalAperture = 20.25
    double3 xformOp:translate = (0, 0, 8)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}
def Xform "World"
{
    def Mesh "quad"
    {
        int[] faceVertexCounts = [4, 3]
        int[] faceVertexIndices = [0, 1, 2, 3, 0, 2, 4]
        point3f[] points = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0), (0, 2, 1)]
        double3 xformOp:translate.timeSamples = {1: (0, 0, 0), 2: (1, 0, 0)}
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def Sphere "ball"
    {
        double radius = 0.5
    }
}
"""

TOKENS = ["(", ")", "[", "]", "{", "}", "=", '"', "nan", "inf", "-1e308", "1e400", "def", "over", "Mesh", ",",
          "\n", "#usda 1.0", "points", "faceVertexIndices", "-2147483648", "999999999", "\x00", "é", "}}}"]


@st.composite
def mutated_text(draw):
    text = SEED_USDA
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["delete", "insert", "replace", "duplicate"]))
        i = draw(st.integers(0, len(text)))
        j = min(len(text), i + draw(st.integers(0, 40)))
        if kind == "delete":
            text = text[:i] + text[j:]
        elif kind == "insert":
            text = text[:i] + draw(st.sampled_from(TOKENS)) + text[i:]
        elif kind == "replace":
            text = text[:i] + draw(st.sampled_from(TOKENS)) + text[j:]
        else:
            text = text[:j] + text[i:j] + text[j:]
    return text


@settings(max_examples=60, deadline=20000, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=mutated_text())
def test_mutated_usda_encode(tmp_path_factory, text):
    d = tmp_path_factory.mktemp("fz")
    src = d / "s.usda"
    src.write_text(text, encoding="utf-8", errors="surrogateescape")
    out = d / "o.usda"
    try:
        rep = encode_scene(EncodeConfig(scene=src, output=out, resolution=(64, 36), bits=4))
    except ScenesemError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg.strip() and "Traceback" not in msg
        assert not out.exists()
    else:
        assert out.exists() and rep.frames
    assert not [p for p in d.iterdir() if p.name.startswith(".")]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    d = tmp_path_factory.mktemp("fzexr")
    src = d / "s.usda"
    src.write_text(SEED_USDA)
    enc = d / "e.usda"
    encode_scene(EncodeConfig(scene=src, output=enc, resolution=(48, 27), bits=8, frames="1"))
    render_sequence(RenderJobConfig(scene=enc, output=str(d / "r.####.exr"), spp=1, max_depth=2, workers=1))
    return enc, (d / "r.0001.exr").read_bytes()


@settings(max_examples=40, deadline=20000, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), flips=st.integers(1, 64), cut=st.one_of(st.none(), st.floats(0.0, 1.0)))
def test_mutated_exr_decode(tmp_path_factory, rendered, seed, flips, cut):
    enc, data = rendered
    rng = random.Random(seed)
    buf = bytearray(data)
    for _ in range(flips):
        buf[rng.randrange(len(buf))] = rng.randrange(256)
    if cut is not None:
        buf = buf[: int(len(buf) * cut)]
    d = tmp_path_factory.mktemp("fzd")
    (d / "r.0001.exr").write_bytes(bytes(buf))
    try:
        rep = decode_sequence(DecodeConfig(encoded=enc, renders=str(d / "r.####.exr"), output=str(d / "s.####.json")))
    except ScenesemError as exc:
        assert str(exc) and "Traceback" not in str(exc)
        return
    assert len(rep.frames) == 1
    f = rep.frames[0]
    if f.error:
        assert "\n" not in f.error
        assert not (d / "s.0001.json").exists()
    else:
        assert Path(f.output).exists()
    assert not [p for p in d.iterdir() if p.name.startswith(".")]
