"""Limits that speak: one warning per stage for subdivision surfaces (refined, or used as their cage) and for
ignored clearcoat."""

from pathlib import Path

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.model.subdiv.levels import SubdivisionOptions
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from semantics_cli.usd.stage import StageScene
from tests.conftest import TABLE

QUAD = """
        point3f[] points = [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)]
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
"""


def scene(d: Path, scheme_a: str, scheme_b: str, clearcoat: float) -> Path:
    path = d / "s.usda"
    path.write_text(f"""#usda 1.0
(
    defaultPrim = "World"
    startTimeCode = 1
    endTimeCode = 2
)
def Xform "World"
{{
    def Camera "Cam"
    {{
        double3 xformOp:translate = (0, 0, 6)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
    def DistantLight "Sun"
    {{
        float inputs:intensity = 3
    }}
    def Material "Coat"
    {{
        token outputs:surface.connect = </World/Coat/S.outputs:surface>
        def Shader "S"
        {{
            uniform token info:id = "UsdPreviewSurface"
            float inputs:clearcoat = {clearcoat}
            token outputs:surface
        }}
    }}
    def Mesh "A" (prepend apiSchemas = ["MaterialBindingAPI"])
    {{{QUAD}        {scheme_a}
        rel material:binding = </World/Coat>
        double3 xformOp:translate = (-1.2, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
    def Mesh "B" (prepend apiSchemas = ["MaterialBindingAPI"])
    {{{QUAD}        {scheme_b}
        rel material:binding = </World/Coat>
        double3 xformOp:translate = (1.2, 0, 0)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }}
}}
""")
    return path


def cage_lines(warnings):
    return [w for w in warnings if "control cage" in w]


def refined_lines(warnings):
    return [w for w in warnings if "refined to their limit surface" in w]


def test_subdivision_meshes_get_one_warning_per_stage(tmp_path):
    # one mesh leaves the scheme unauthored (USD's fallback: catmullClark), one authors loop
    src = scene(tmp_path, "", 'uniform token subdivisionScheme = "loop"', 0.0)
    (line,) = refined_lines(StageScene.open(src).warnings)
    assert line.startswith("/World/A and 1 more: ") and "catmullClark" in line and "1 px" in line
    report = encode_scene(EncodeConfig(scene=src, output=tmp_path / "e.usda", resolution=(32, 24)))
    assert len(refined_lines(report.warnings)) == 1 and not cage_lines(report.warnings)
    # --subdivision-level 0: the cages, said once
    (line,) = cage_lines(StageScene.open(src, subdivision=SubdivisionOptions(level=0)).warnings)
    assert line.startswith("/World/A and 1 more: ")
    report = encode_scene(EncodeConfig(scene=src, output=tmp_path / "c.usda", resolution=(32, 24), subdivision_level=0))
    assert len(cage_lines(report.warnings)) == 1 and not refined_lines(report.warnings)


def test_polygonal_meshes_and_the_bundled_scene_have_no_cage_warning(tmp_path):
    none = 'uniform token subdivisionScheme = "none"'
    for stage in (StageScene.open(scene(tmp_path, none, none, 0.0)), StageScene.open(TABLE)):
        assert cage_lines(stage.warnings) == [] and refined_lines(stage.warnings) == []


def test_clearcoat_is_rendered_without_a_warning(tmp_path):
    # the coat layer is part of the BSDF now (render/bsdf.py GlossyLobes): nothing to warn about
    none = 'uniform token subdivisionScheme = "none"'
    src = scene(tmp_path, none, none, 0.8)
    rep = render_sequence(RenderJobConfig(scene=src, output=str(tmp_path / "r.####.exr"), frames="1-2", spp=1,
                                          max_depth=1, resolution=(16, 12), aovs=("beauty",)))
    assert len(rep.frames) == 2
    assert not [w for w in rep.warnings if "clearcoat" in w]
    frame = StageScene.open(src).frame(1)
    assert any(abs(m.clearcoat - 0.8) < 1e-6 for m in frame.materials)
    plain = scene(tmp_path, none, none, 0.0)
    rep = render_sequence(RenderJobConfig(scene=plain, output=str(tmp_path / "p.####.exr"), frames="1", spp=1,
                                          max_depth=1, resolution=(16, 12), aovs=("beauty",)))
    assert not [w for w in rep.warnings if "clearcoat" in w]


def test_labels_that_cannot_be_read_are_a_warning(tmp_path):
    # usd-core before 24.11 has no pxr.UsdSemantics: a child process where that module cannot be imported
    import json
    import subprocess
    import sys

    script = f"""
import importlib.abc, json, sys
class NoUsdSemantics(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "pxr.UsdSemantics":
            raise ImportError("no UsdSemantics in this usd-core")
sys.meta_path.insert(0, NoUsdSemantics())
from semantics_cli.usd.stage import StageScene
st = StageScene.open({str(TABLE)!r})
print(json.dumps({{"warnings": st.warnings, "labels": [list(x) for x in st.frame(1).labels]}}))
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    lines = [w for w in out["warnings"] if "UsdSemantics" in w]
    assert len(lines) == 1 and "24.11" in lines[0] and "labels cannot be read" in lines[0]
    assert all(not labels for labels in out["labels"])
    # and with UsdSemantics (this usd-core) the same stage has labels and no such warning
    st = StageScene.open(TABLE)
    assert not [w for w in st.warnings if "UsdSemantics" in w] and any(st.frame(1).labels)
