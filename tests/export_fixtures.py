"""A small labelled stage rendered for real (encode, Embree render, decode), shared by the export and dataset tests.

Also the independent readers the tests compare against: masks from the EXR's
``id.object`` channel and manifest read directly, labels from the stage
through the UsdSemantics API.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.io import exr
from semantics_cli.model import aovs
from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from tests.usd_helpers import add_perspective_camera

from pxr import Gf, Usd, UsdGeom, UsdLux, UsdSemantics  # noqa: E402  isort: skip

W, H = 96, 64


def build_stage(path: Path) -> Path:
    """A table (labelled Xform) with a top (own label first) and a leg (inherits), a ball, an unlabelled box."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    add_perspective_camera(stage, "/World/cam", z=12, vertical_aperture=24.0)
    UsdLux.DistantLight.Define(stage, "/World/sun").CreateIntensityAttr(3.0)
    UsdLux.DomeLight.Define(stage, "/World/sky").CreateIntensityAttr(0.5)
    table = UsdGeom.Xform.Define(stage, "/World/Table")
    UsdSemantics.LabelsAPI.Apply(table.GetPrim(), "class").CreateLabelsAttr(["table"])

    def cube(path, size, pos, moves=0.0):
        c = UsdGeom.Cube.Define(stage, path)
        c.CreateSizeAttr(size)
        op = c.AddTranslateOp()
        op.Set(Gf.Vec3d(*pos), 1)
        op.Set(Gf.Vec3d(pos[0] + moves, pos[1], pos[2]), 2)
        c.AddRotateXYZOp().Set(Gf.Vec3f(15, 25, 0))
        return c.GetPrim()

    top = cube("/World/Table/Top", 2.0, (-2.0, 1.0, 0.0), moves=0.4)
    UsdSemantics.LabelsAPI.Apply(top, "class").CreateLabelsAttr(["tabletop", "furniture"])
    UsdSemantics.LabelsAPI.Apply(top, "material").CreateLabelsAttr(["wood"])
    cube("/World/Table/Leg", 0.8, (-2.0, -1.2, 0.5))  # no own label: "table" from its parent
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.CreateRadiusAttr(1.1)
    ball.AddTranslateOp().Set(Gf.Vec3d(2.0, 0.3, 0.0))
    UsdSemantics.LabelsAPI.Apply(ball.GetPrim(), "class").CreateLabelsAttr(["ball"])
    UsdSemantics.LabelsAPI.Apply(ball.GetPrim(), "material").CreateLabelsAttr(["rubber"])
    cube("/World/Box", 1.2, (0.3, -1.5, -1.0))  # no label anywhere
    cube("/World/Far", 1.0, (80.0, 0.0, 0.0))  # off-screen: never annotated
    stage.GetRootLayer().Save()
    return path


def make_run(tmp: Path) -> dict:
    """Encode, render (Embree, 2 spp) and decode frames 1 and 2 into ``tmp``; frame 2 strictly (ghosts fail it)."""
    src = build_stage(tmp / "scene.usda")
    encoded = tmp / "scene.encoded.usda"
    encode_scene(EncodeConfig(scene=src, output=encoded, bits=8, resolution=(W, H)))
    renders = str(tmp / "renders" / "scene.####.exr")
    render_sequence(RenderJobConfig(scene=encoded, output=renders, spp=2, max_depth=2))
    sem = str(tmp / "semantics" / "scene.####.json")
    decode_sequence(DecodeConfig(encoded=encoded, renders=renders, output=sem, frames="1"))
    decode_sequence(DecodeConfig(encoded=encoded, renders=renders, output=sem, frames="2", strict=True,
                                 index=tmp / "semantics" / "strict.jsonl"))
    docs = {t: json.loads(Path(sem.replace("####", f"{t:04d}")).read_text()) for t in (1, 2)}
    assert docs[1]["verification"]["status"] == "verified"
    assert docs[2]["verification"]["status"] == "failed"  # the strict decode: real ghosts, a real failure
    return {"tmp": tmp, "stage": src, "pattern": sem, "renders": renders, "docs": docs}


def id_masks(exr_path: Path) -> dict[str, np.ndarray]:
    """{prim path: (h, w) bool} straight from the EXR's id.object channel and its manifest header."""
    part = exr.read_exr(exr_path)[aovs.PART_MASK]
    ids = part.channel(aovs.ID_CHANNEL)
    manifest = json.loads(part.attributes[aovs.H_ID_MANIFEST])
    return {path: ids == int(i) + 1 for i, path in manifest.items()}


def usd_category(stage: Usd.Stage, path: str, taxonomy: str) -> str | None:
    """The object's own first label in ``taxonomy``, else its nearest ancestor's (UsdSemantics API)."""
    prim = stage.GetPrimAtPath(path)
    while prim and not prim.IsPseudoRoot():
        attr = UsdSemantics.LabelsAPI(prim, taxonomy).GetLabelsAttr()
        labels = attr.Get() if attr else None
        if labels:
            return str(labels[0])
        prim = prim.GetParent()
    return None


