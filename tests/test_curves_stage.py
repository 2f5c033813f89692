"""BasisCurves and Points through StageScene.frame and the renderer: objects like any gprim.

The render checks use an orthographic camera looking straight down on planar curves: a tube's
silhouette is then exactly the band of half-width ``r = width / 2`` around the curve (cut flat at its
ends), so every pixel centre nearer than ``r - tol * width`` to the true curve must show the curve's
id, and none farther than ``r + tol * width`` (model.curves' bound); the same for the discs of
Points' spheres.
"""

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, Vt

from semantics_cli.model import curves as cv
from semantics_cli.model.mesh import Tessellation
from semantics_cli.render import RenderConfig, has_embree, render_frame
from semantics_cli.render.testscenes import look_at_camera
from semantics_cli.usd.stage import StageScene

TOL = Tessellation().curve_tolerance


def _curves(stage, path, points, counts, curve_type="cubic", basis="bezier", wrap="nonperiodic", widths=None,
            interp="vertex"):
    c = UsdGeom.BasisCurves.Define(stage, path)
    c.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, np.float32)))
    c.CreateCurveVertexCountsAttr(list(counts))
    c.CreateTypeAttr(curve_type)
    c.CreateBasisAttr(basis)
    c.CreateWrapAttr(wrap)
    if widths is not None:
        c.CreateWidthsAttr(list(widths))
        c.SetWidthsInterpolation(interp)
    return c


def test_curves_are_objects_with_world_curve_sets(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "c.usda"))
    xf = UsdGeom.Xform.Define(stage, "/World")
    xf.AddTranslateOp().Set(Gf.Vec3d(0, 0, 5))
    xf.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    _curves(stage, "/World/Hair", [(0, 0, 0), (1, 1, 0), (2, -1, 0), (3, 0, 0), (0, 2, 0), (1, 3, 0), (2, 1, 0),
                                   (3, 2, 0)], [4, 4], widths=[0.1, 0.2], interp="uniform")
    _curves(stage, "/World/Loop", [(0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)], [4], "linear", wrap="periodic",
            widths=[0.05], interp="constant")
    UsdGeom.Cube.Define(stage, "/World/Box")
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "c.usda")
    assert scene.objects == ("/World/Hair", "/World/Loop", "/World/Box")
    # the tessellation is said once, as an approximation
    assert len(scene.warnings) == 1 and "/World/Hair and /World/Loop: BasisCurves are tessellated into tubes" in \
        scene.warnings[0] and "within 5 %" in scene.warnings[0]
    f = scene.frame(0.0)
    assert f.curve_tris is not None and f.curve_tris.shape == f.tri_object.shape
    assert np.array_equal(f.curve_tris, f.tri_object < 2)
    kinds = {(c.type, c.basis, c.wrap): c for c in f.curves}
    hair, loop = kinds[("cubic", "bezier", "nonperiodic")], kinds[("linear", "", "periodic")]
    assert hair.vertex_counts.tolist() == [4, 4] and hair.curve_object.tolist() == [0, 0]
    assert np.allclose(hair.points[0], [0, 0, 5]) and np.allclose(hair.points[3], [6, 0, 5])
    assert np.allclose(hair.widths, [0.2] * 4 + [0.4] * 4)  # uniform widths expanded, scaled by 2
    assert np.allclose(loop.widths, 0.1) and loop.curve_object.tolist() == [1]
    # bounds: the curve's extent padded by its radius, at most
    lo, hi = f.bounds[1]
    assert np.allclose(lo, [0 - 0.05, 0 - 0.05, 7 - 0.05], atol=0.01) and np.allclose(hi, [2.05, 2.05, 7.05], atol=0.01)


def test_curves_get_blocks_like_any_gprim(tmp_path):
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.usd import schema

    stage = Usd.Stage.CreateNew(str(tmp_path / "e.usda"))
    _curves(stage, "/Wire", [(0, 0, 0), (1, 1, 0), (2, -1, 0), (3, 0, 0)], [4], widths=[0.2], interp="constant")
    UsdGeom.Sphere.Define(stage, "/Ball").AddTranslateOp().Set(Gf.Vec3d(1.5, 0, -3))
    stage.GetRootLayer().Save()
    out = tmp_path / "e.encoded.usda"
    rep = encode_scene(EncodeConfig(scene=tmp_path / "e.usda", output=out, camera="auto", bits=8,
                                    resolution=(64, 48), frames="0"))
    assert rep.objects == 2 and rep.frames[0].objects_covering == 2
    enc = schema.read_encoding(Usd.Stage.Open(str(out)))
    assert enc.objects[0] == "/Wire" and enc.codes[0, 0].any()


def test_widths_interpolations_and_invalid_curves(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "w.usda"))
    pts = [(i, 0, 0) for i in range(7)]
    # 7 bspline points: 4 segments, 5 varying widths
    _curves(stage, "/Varying", pts, [7], basis="bspline", widths=[1, 2, 3, 4, 5], interp="varying")
    _curves(stage, "/Vertex", pts, [7], basis="catmullRom", widths=[1, 1, 1, 1, 1, 1, 1])
    _curves(stage, "/Bad", pts + [(0, 1, 0)], [5, 3], basis="bezier", widths=[0.1], interp="constant")
    _curves(stage, "/NoWidths", pts, [7], "linear")
    _curves(stage, "/Misfit", pts, [7], "linear", widths=[1, 2], interp="vertex")
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "w.usda")
    f = scene.frame(0.0)
    warnings = " | ".join(scene.warnings)
    assert "/Bad: 2 of 2 curves" in warnings
    assert "/NoWidths: no widths: width 1 used" in warnings and "/Misfit: 2 vertex widths do not fit" in warnings
    assert not f.present[scene.objects.index("/Bad")]
    # the varying curve's tube: width 1 at its start growing linearly to 5 at its end
    k = scene.objects.index("/Varying")
    v = f.vertices[np.unique(f.triangles[f.tri_object == k])]
    near_start = v[np.abs(v[:, 0] - v[:, 0].min()) < 1e-9]
    near_end = v[np.abs(v[:, 0] - v[:, 0].max()) < 1e-9]
    assert np.ptp(near_start[:, 1]) == pytest.approx(1.0, rel=2 * TOL)
    assert np.ptp(near_end[:, 1]) == pytest.approx(5.0, rel=2 * TOL)


def test_velocities_move_curves_between_samples(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "v.usda"))
    stage.SetTimeCodesPerSecond(24)
    c = _curves(stage, "/Wire", [(0, 0, 0), (0, 1, 0)], [2], "linear", widths=[0.1], interp="constant")
    c.GetPointsAttr().Set([(0, 0, 0), (0, 1, 0)], 1.0)
    c.CreateVelocitiesAttr().Set([(0, 0, 48), (0, 0, 48)], 1.0)  # 48 units per second: two per frame
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "v.usda")
    assert scene.stats["dynamic_objects"] == 1
    f = scene.frame(4.0)
    assert np.allclose(f.bounds[0].mean(axis=0), [0, 0.5, 6])
    assert np.allclose(f.curves[0].points[:, 2], 6.0)


def _top_camera(size, pixels):
    """Orthographic, looking down -z at the square [0, size]^2 of the z = 0 plane, ``pixels`` wide."""
    return look_at_camera((size / 2, size / 2, 10.0), (size / 2, size / 2, 0.0), up=(0, 1, 0), width=pixels,
                          height=pixels, near=0.1, far=100.0, orthographic_height=size)


def _pixel_centres(size, pixels):
    ys, xs = np.divmod(np.arange(pixels * pixels), pixels)
    step = size / pixels
    return np.stack([(xs + 0.5) * step, size - (ys + 0.5) * step], axis=1)  # y down in the image


def _distance_to_polyline(q, poly, chunk=2048):
    """Distance of each point ``q`` to a finely sampled polyline ``poly``.

    Per point its nearest polyline vertex (pixels in chunks: bounded memory), then the exact distance
    to the two polyline segments at that vertex.
    """
    keep = np.r_[True, np.any(np.diff(poly, axis=0) != 0, axis=1)]
    poly = poly[keep]
    nearest = np.zeros(q.shape[0], dtype=np.int64)
    for s in range(0, q.shape[0], chunk):  # chunks of pixels
        d2 = np.sum((q[s : s + chunk, None] - poly[None]) ** 2, axis=2)
        nearest[s : s + chunk] = np.argmin(d2, axis=1)
    best = np.full(q.shape[0], np.inf)
    for side in (-1, 0):  # the segment before and the one after the nearest vertex
        i = np.clip(nearest + side, 0, poly.shape[0] - 2)
        a, ab = poly[i], poly[i + 1] - poly[i]
        u = np.clip(np.sum((q - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0, 1)
        best = np.minimum(best, np.linalg.norm(q - (a + u[:, None] * ab), axis=1))
    return best


@pytest.mark.skipif(not has_embree, reason="embreex not installed")
@pytest.mark.parametrize("basis", ["bezier", "bspline", "catmullRom"])
def test_rendered_curve_covers_its_band(tmp_path, basis):
    size, pixels, width = 10.0, 128, 0.6
    ctrl = np.array([[1, 1, 0], [3, 9, 0], [6, -2, 0], [9, 8, 0]], float)
    if basis != "bezier":
        ctrl = np.vstack([[0, 0, 0], ctrl, [10, 10, 0]])
    stage = Usd.Stage.CreateNew(str(tmp_path / "band.usda"))
    _curves(stage, "/Curve", ctrl, [len(ctrl)], basis=basis, widths=[width], interp="constant")
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "band.usda")
    frame = scene.frame(0.0)
    ids = render_frame(frame, _top_camera(size, pixels), RenderConfig(spp=1, aovs=frozenset({"object_id"})))
    ids = ids.object_id.reshape(-1)
    topo = cv.CurveTopology.build([len(ctrl)], "cubic", basis, "nonperiodic")
    nseg = topo.segment_points.shape[0]
    control = topo.expand(ctrl)

    def polyline(steps):
        seg = np.repeat(np.arange(nseg), steps)
        return cv.evaluate(topo, control, seg, np.tile(np.linspace(0, 1, steps), nseg))[:, :2]

    q = _pixel_centres(size, pixels)
    # exact distances (a 400-step polyline, within 1e-4 of the curve) near the curve only
    d = _distance_to_polyline(q, polyline(16))
    near = d < width + 0.5  # the 16-step polyline is within 0.5 of the curve
    dense = polyline(400)
    d[near] = _distance_to_polyline(q[near], dense)
    r = width / 2
    # the round ends of the distance band are not the tube's flat caps: leave the pixels around them out
    ends = np.linalg.norm(q[:, None] - dense[[0, -1]][None], axis=2).min(axis=1) > r * 1.5
    inside, outside = ends & (d < r - TOL * width - 1e-6), d > r + TOL * width + 1e-6
    assert inside.sum() > 1000
    assert np.all(ids[inside] == 0) and np.all(ids[outside] == -1)


@pytest.mark.skipif(not has_embree, reason="embreex not installed")
def test_rendered_straight_curve_has_its_width_in_pixels(tmp_path):
    size, pixels, width = 10.0, 200, 0.5  # 10 pixels wide
    stage = Usd.Stage.CreateNew(str(tmp_path / "line.usda"))
    _curves(stage, "/Line", [(0, 5, 0), (10, 5.0, 0)], [2], "linear", widths=[width], interp="constant")
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "line.usda")
    ids = render_frame(scene.frame(0.0), _top_camera(size, pixels), RenderConfig(spp=1, aovs=frozenset({"object_id"})))
    column_cover = (ids.object_id.reshape(pixels, pixels) == 0).sum(axis=0)
    assert np.all(column_cover == 10)
