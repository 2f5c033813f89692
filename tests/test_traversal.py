"""usd/traversal through StageScene: which prims are objects (visibility, purpose, activation).

Real USD stages built in temp dirs (and corpus scenes when present).
"""

import numpy as np
from pxr import UsdGeom

from semantics_cli.usd.stage import StageScene
from tests import usd_helpers as H


# ------------------------------------------------------ visibility, purpose
def test_visibility_inherited_and_animated(tmp_path):
    stage, path = H.new_stage(tmp_path)
    parent = UsdGeom.Xform.Define(stage, "/Blink")
    vis = parent.CreateVisibilityAttr()
    vis.Set(UsdGeom.Tokens.inherited, 1)
    vis.Set(UsdGeom.Tokens.invisible, 2)
    vis.Set(UsdGeom.Tokens.inherited, 3)
    H.add_cube_mesh(stage, "/Blink/Child/Cube")
    hidden = UsdGeom.Xform.Define(stage, "/Hidden")
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    H.add_cube_mesh(stage, "/Hidden/Cube")
    UsdGeom.Cube.Define(stage, "/Plain")
    stage.Save()
    s = StageScene.open(path)
    assert s.objects == ("/Blink/Child/Cube", "/Plain")  # statically hidden subtree pruned
    assert [s.frame(t).present.tolist() for t in (1, 2, 3)] == [[True, True], [False, True], [True, True]]
    fs = s.frame(2)
    assert not np.any(fs.tri_object == 0) and np.isnan(fs.bounds[0]).all()
    assert fs.dynamic.tolist() == [True, False]


def test_purpose_guide_and_proxy_pruned(tmp_path):
    stage, path = H.new_stage(tmp_path)
    for name, purpose in (("Default", None), ("Render", "render"), ("Guide", "guide"), ("Proxy", "proxy")):
        x = UsdGeom.Xform.Define(stage, f"/{name}")
        if purpose:
            x.CreatePurposeAttr(purpose)
        UsdGeom.Sphere.Define(stage, f"/{name}/Ball")
    stage.Save()
    assert StageScene.open(path).objects == ("/Default/Ball", "/Render/Ball")


def test_inactive_prims_skipped(tmp_path):
    stage, path = H.new_stage(tmp_path)
    UsdGeom.Cube.Define(stage, "/On")
    UsdGeom.Cube.Define(stage, "/Off/Cube")
    stage.GetPrimAtPath("/Off").SetActive(False)
    stage.Save()
    assert StageScene.open(path).objects == ("/On",)
