"""UsdGeom.Points through StageScene.frame and the renderer: spheres of their widths, objects like any gprim."""

import numpy as np
import pytest
from pxr import Usd, UsdGeom, Vt

from semantics_cli.model.mesh import Tessellation
from semantics_cli.render import RenderConfig, has_embree, render_frame
from semantics_cli.usd.stage import StageScene
from tests.test_curves_stage import _pixel_centres, _top_camera


def test_points_are_spheres_of_their_widths(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "p.usda"))
    p = UsdGeom.Points.Define(stage, "/Dots")
    p.CreatePointsAttr([(0, 0, 0), (3, 0, 0), (0, 5, 0)])
    p.CreateWidthsAttr([1.0, 2.0, 0.0])
    p.SetWidthsInterpolation("vertex")
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "p.usda")
    f = scene.frame(0.0)
    assert scene.objects == ("/Dots",) and f.curve_tris is None and f.curves == ()
    t = Tessellation()
    assert f.triangles.shape[0] == 2 * 2 * t.slices * (t.stacks - 1)  # the zero-width point draws nothing
    r = np.linalg.norm(f.vertices - np.where((f.vertices[:, :1] > 1.5), [[3, 0, 0]], [[0, 0, 0]]), axis=1)
    assert np.allclose(np.sort(np.unique(np.round(r, 9))), [0.5, 1.0])
    assert np.allclose(f.bounds[0], [[-0.5, -1.0, -1.0], [4.0, 1.0, 1.0]])
    # the tessellation is said once per stage, with what a point costs
    (note,) = [w for w in scene.warnings if "Points are drawn" in w]
    assert note.startswith("/Dots: ") and f"{2 * t.slices * (t.stacks - 1)} triangles a point" in note


def test_velocities_move_points_between_samples(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "v.usda"))
    stage.SetTimeCodesPerSecond(24)
    p = UsdGeom.Points.Define(stage, "/Dots")
    p.CreatePointsAttr().Set([(0, 0, 0)], 1.0)
    p.CreateVelocitiesAttr().Set([(24, 0, 0)], 1.0)  # 24 units per second: one per frame
    p.CreateWidthsAttr([0.5])
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "v.usda")
    assert scene.stats["dynamic_objects"] == 1
    assert np.allclose(scene.frame(4.0).bounds[0].mean(axis=0), [3, 0, 0])
    assert np.allclose(scene.frame(1.0).bounds[0].mean(axis=0), [0, 0, 0])


@pytest.mark.skipif(not has_embree, reason="embreex not installed")
def test_rendered_points_cover_their_discs(tmp_path):
    size, pixels = 10.0, 160
    centres = np.array([[2.0, 2.0, 0.0], [6.0, 7.0, 0.0], [8.0, 2.5, 0.0]])
    widths = np.array([1.0, 2.5, 0.4])
    stage = Usd.Stage.CreateNew(str(tmp_path / "dots.usda"))
    p = UsdGeom.Points.Define(stage, "/Dots")
    p.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(centres.astype(np.float32)))
    p.CreateWidthsAttr(widths.tolist())
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "dots.usda")
    ids = render_frame(scene.frame(0.0), _top_camera(size, pixels), RenderConfig(spp=1, aovs=frozenset({"object_id"})))
    q = _pixel_centres(size, pixels)
    rel = np.min(np.linalg.norm(q[:, None] - centres[None, :, :2], axis=2) / (widths / 2)[None], axis=1)
    ids = ids.object_id.reshape(-1)
    # 32 slices and 16 stacks: the silhouette within 2 % of the radius
    assert np.all(ids[rel < 0.98] == 0) and np.all(ids[rel > 1.0 + 1e-6] == -1)
