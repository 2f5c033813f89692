"""BasisCurves traced as Embree's native curves by the renderer, encode's coverage and decode's re-cast.

References: the true curve's distance to each pixel centre (a dense polyline of the curve evaluated with the
curve's own basis by ``model.curves``: within 1e-4 of it) against the radius, under an orthographic camera
looking straight down on planar curves, so a round tube's silhouette is exactly the band of half-width ``r``
(a linear tube's, Embree's cones joined by spheres: the capsules around its segments, round ends included);
a straight tube's closed-form normal; the encoded masks against the render's mask AOV (decode).
"""

from dataclasses import replace

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt
from test_curves_stage import _curves, _distance_to_polyline, _pixel_centres, _top_camera

from semantics_cli.model import curves as cv
from semantics_cli.render import RenderConfig, has_embree, make_accelerator, render_frame
from semantics_cli.render.embree import binding_problem
from semantics_cli.usd.stage import StageScene

pytestmark = pytest.mark.skipif(not has_embree or binding_problem() is not None,
                                reason="needs the own Embree binding (numba)")

SIZE, PIXELS = 10.0, 96
#: the silhouette band left out of the id checks (a fraction of the width: Embree's float32 curve intersection)
BAND = 0.01


def _stage(tmp_path, name, build):
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    build(stage)
    stage.GetRootLayer().Save()
    return StageScene.open(tmp_path / name)


def _ids(frame, aovs=("object_id",), backend="embree", **kw):
    accel = make_accelerator(None, backend)
    result = render_frame(frame, _top_camera(SIZE, PIXELS), RenderConfig(spp=kw.pop("spp", 1), aovs=frozenset(aovs),
                                                                        **kw), accel=accel)
    return result, accel


def _true_distance(topo, control, q):
    nseg = topo.segment_points.shape[0]
    steps = 300
    seg = np.repeat(np.arange(nseg), steps)
    line = cv.evaluate(topo, control, seg, np.tile(np.linspace(0, 1, steps), nseg))[:, :2]
    return _distance_to_polyline(q, line), line


CASES = [  # type, basis, wrap, control points (x, y) in [0, 10]^2, ribbon
    ("cubic", "bezier", "nonperiodic", [(1, 1), (3, 9), (6, -2), (9, 8)], False),
    ("cubic", "bspline", "pinned", [(1, 2), (2, 8), (5, 1), (8, 8), (9, 3)], False),
    ("cubic", "catmullRom", "pinned", [(1, 2), (3, 7), (6, 3), (9, 7)], False),
    ("cubic", "bspline", "periodic", [(2, 2), (5, 1), (8, 2), (8.5, 5), (8, 8), (5, 9), (2, 8), (1.5, 5)], False),
    ("linear", "", "nonperiodic", [(1, 1), (4, 8), (7, 2), (9, 7)], False),
    ("cubic", "bezier", "nonperiodic", [(1, 5), (4, 6), (6, 6), (9, 5)], True),
]


@pytest.mark.parametrize("kind,basis,wrap,ctrl,ribbon", CASES,
                         ids=["bezier", "bspline-pinned", "catmullRom-pinned", "bspline-periodic", "linear",
                              "ribbon"])
def test_id_aov_is_the_native_curve(tmp_path, kind, basis, wrap, ctrl, ribbon):
    """Every pixel centre nearer than r (1 % of the width) to the true curve shows its id, none farther;
    linear tubes have round ends (capsules), cubic ones open ends (left out), ribbons face +z."""
    width = 0.6
    ctrl = np.array([(x, y, 0.0) for x, y in ctrl])

    def build(stage):
        c = _curves(stage, "/Curve", ctrl, [len(ctrl)], kind, basis or "bezier", wrap, [width], "constant")
        if ribbon:
            c.CreateNormalsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 1)] * len(ctrl)))
        if kind == "linear":
            c.GetBasisAttr().Clear()

    frame = _stage(tmp_path, "c.usda", build).frame(0.0)
    assert frame.curve_tris is not None
    result, accel = _ids(frame)
    assert any("native curves" in n for n in accel.notes)
    ids = result.object_id.reshape(-1)
    q = _pixel_centres(SIZE, PIXELS)
    topo = cv.CurveTopology.build([len(ctrl)], kind, basis, wrap)
    d, line = _true_distance(topo, topo.expand(ctrl), q)
    r = width / 2
    keep = np.ones(q.shape[0], dtype=bool)
    if kind == "cubic" and wrap != "periodic":  # open tube ends: leave the pixels around them out
        keep = np.linalg.norm(q[:, None] - line[[0, -1]][None], axis=2).min(axis=1) > 1.5 * r
    # Embree's normal-oriented ribbons only "approximately follow" the radius where they bend: 3 % on this arc
    band = (0.03 if ribbon else BAND) * width
    inside = keep & (d < r - band)
    outside = keep & (d > r + band)
    assert inside.sum() > 300
    assert np.all(ids[inside] == 0) and np.all(ids[outside] == -1)
    if kind == "linear":  # the round ends are Embree's, not the tessellation's flat caps
        ends = (np.linalg.norm(q - ctrl[[0, -1], None, :2], axis=2).min(axis=0) < r - BAND * width)
        beyond = ends & (np.einsum("ij,j->i", q - ctrl[0, :2], ctrl[1, :2] - ctrl[0, :2]) < 0)
        assert beyond.sum() >= 3 and np.all(ids[beyond] == 0)
        tess, _ = _ids(frame, backend="embreex")
        assert np.all(tess.object_id.reshape(-1)[beyond] == -1)


def _lit_tube(stage):
    """A straight tube of radius 1 along x at y = 5, a matte white material (no specular lobe), a sun above."""
    tube = _curves(stage, "/Tube", [(0, 5, 0), (10, 5, 0)], [2], "linear", widths=[2.0], interp="constant")
    mat = UsdShade.Material.Define(stage, "/Matte")
    surf = UsdShade.Shader.Define(stage, "/Matte/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.8, 0.8, 0.8))
    surf.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surf.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(tube.GetPrim()).Bind(mat)
    light = UsdLux.DistantLight.Define(stage, "/Sun")  # straight down (lights shine along their -Z)
    light.CreateIntensityAttr(3.0)
    light.CreateAngleAttr(0.0)


@pytest.mark.parametrize("compiled", [True, False], ids=["kernels", "numpy"])
def test_a_straight_tube_shades_with_its_closed_form_normal(tmp_path, monkeypatch, compiled):
    """Normal and depth AOVs of a straight round tube seen from above are the cylinder's; the lit beauty is
    finite and lit where the tube is (the compiled stages and the numpy ones)."""
    from semantics_cli.render import kernels
    from semantics_cli.usd.shading import read_lights

    monkeypatch.setattr(kernels, "ACTIVE", compiled)
    scene = _stage(tmp_path, "tube.usda", _lit_tube)
    frame = scene.frame(0.0)
    frame.lights = read_lights(scene.stage, 0.0)[0]
    result, _ = _ids(frame, ("object_id", "normal", "depth", "beauty"), spp=4, max_depth=1, workers=1,
                     filter="box")
    q = _pixel_centres(SIZE, PIXELS)
    y = q[:, 1] - 5.0
    on = np.abs(y) < 0.9  # r = 1
    ids = result.object_id.reshape(-1)
    assert np.all(ids[on] == 0) and np.all(ids[np.abs(y) > 1.01] == -1)
    normal = result.normal.reshape(-1, 3)[on]
    want = np.stack([np.zeros(on.sum()), y[on], np.sqrt(1 - y[on] ** 2)], axis=1)
    np.testing.assert_allclose(normal, want, atol=2e-3)
    depth = result.depth.reshape(-1)[on]  # the camera is at z = 10
    np.testing.assert_allclose(depth, 10.0 - np.sqrt(1 - y[on] ** 2), atol=1e-3)
    beauty = np.asarray(result.beauty).reshape(PIXELS * PIXELS, -1)
    assert np.isfinite(beauty).all()
    # direct light of the sun straight above a diffuse tube: radiance follows n . l = sqrt(1 - y^2) (the
    # tessellation's smoothed 8-sided tube is off by up to 0.016 inside |y| < 0.8)
    lit = beauty[:, 0]
    top = np.abs(y) < 0.06
    ratio = lit[on] / lit[top].mean()
    core = np.abs(y[on]) < 0.8
    np.testing.assert_allclose(ratio[core], np.sqrt(1 - y[on][core] ** 2), atol=0.01)


def _wire_stage(stage):
    """A linear tube whose round end reaches 0.25 past x = 4.9 (into the block column from x = 5: pixel 48 of
    96, 6-pixel columns at 8 bits), a bezier tube and a ribbon over a ground
    plane, seen from above by an orthographic camera framing [0, 10]^2."""
    _curves(stage, "/Wire", [(1, 3.1, 0), (4.9, 3.1, 0)], [2], "linear", widths=[0.5], interp="constant")
    _curves(stage, "/Hair", [(1, 6, 0.5), (3, 9, 0.5), (6, 4, 0.5), (9, 8, 0.5)], [4], widths=[0.3],
            interp="constant")
    c = _curves(stage, "/Strap", [(1, 8, 0.2), (4, 9, 0.2), (6, 7, 0.2), (9, 9, 0.2)], [4], widths=[0.4],
                interp="constant")
    c.CreateNormalsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 1)] * 4))
    ground = UsdGeom.Mesh.Define(stage, "/Ground")
    ground.CreatePointsAttr([(-1, -1, -1), (11, -1, -1), (11, 11, -1), (-1, 11, -1)])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(5, 5, 10))
    cam.CreateProjectionAttr("orthographic")
    cam.CreateHorizontalApertureAttr(100.0)  # 10 units (APERTURE_UNIT 0.1)
    cam.CreateVerticalApertureAttr(100.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100))


def test_encoded_masks_agree_with_the_native_mask_aov_and_decode_verifies(tmp_path):
    """Exact coverage holds every block the native curves show in (the linear wire's round end reaches into a
    block its tessellation's flat cap does not), so decode verifies the render's mask AOV."""
    from semantics_cli.frameblock import coverage
    from semantics_cli.frameblock.codec import BlockGrid
    from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
    from semantics_cli.usd import schema

    src = tmp_path / "wires.usda"
    stage = Usd.Stage.CreateNew(str(src))
    _wire_stage(stage)
    stage.GetRootLayer().Save()
    out = tmp_path / "wires.encoded.usda"
    encode_scene(EncodeConfig(scene=src, output=out, camera="/Cam", bits=8, resolution=(PIXELS, PIXELS),
                              frames="0"))
    enc = schema.read_encoding(Usd.Stage.Open(str(out)))
    rep = render_sequence(RenderJobConfig(scene=out, output=str(tmp_path / "r.####.exr"), frames="0", spp=1,
                                          max_depth=1, aovs=("mask", "id")))
    assert sum("BasisCurves traced as Embree's native curves" in w for w in rep.warnings) == 1  # said once
    dec = decode_sequence(DecodeConfig(encoded=out, renders=str(tmp_path / "r.####.exr"),
                                       output=str(tmp_path / "s.####.json")))
    assert dec.exit_code == 0, dec.summary_lines()
    assert enc.objects[:3] == ("/Wire", "/Hair", "/Strap") or set(enc.objects) >= {"/Wire", "/Hair", "/Strap"}
    # the blocks the mask AOV shows each curve in are encoded for it; the tessellation alone misses one
    scene = StageScene.open(src)
    frame = scene.frame(0.0)
    camera = scene.camera("/Cam", 0.0, PIXELS, PIXELS)
    grid = BlockGrid(8, "seed", PIXELS, PIXELS)
    result = render_frame(frame, camera, RenderConfig(spp=1, aovs=frozenset({"object_id"})),
                          accel=make_accelerator(None, "embree"))
    ids = result.object_id.reshape(-1)
    blocks = grid.pixel_block_image.reshape(-1)
    exact = coverage.cover_exact(frame, camera, grid)
    tess_only = coverage.cover_exact(replace(frame, curves=()), camera, grid)
    curves = [scene.objects.index(p) for p in ("/Wire", "/Hair", "/Strap")]
    for obj in curves:
        shown = np.unique(blocks[ids == obj])
        assert shown.size and exact[obj, shown].all()
    assert not all(tess_only[o, np.unique(blocks[ids == o])].all() for o in curves)


def test_motion_aov_carries_curve_hits_on_their_tessellation(tmp_path):
    """A curve turning 10 degrees about z between frames 1 and 2, seen from above: the forward flow of each of
    its pixels is the rotation of the hit point (the tessellation's point under the native hit stands in for
    it: within a small fraction of a pixel here)."""
    from semantics_cli.io import exr
    from semantics_cli.model import aovs
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    src = tmp_path / "turn.usda"
    stage = Usd.Stage.CreateNew(str(src))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    xf = UsdGeom.Xform.Define(stage, "/Turn")
    op = xf.AddRotateZOp()
    op.Set(0.0, Usd.TimeCode(1))
    op.Set(10.0, Usd.TimeCode(2))
    _curves(stage, "/Turn/Curve", [(-3, -1, 0), (-1, 3, 0), (1, -3, 0), (3, 1, 0)], [4], widths=[0.6],
            interp="constant")
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    cam.CreateProjectionAttr("orthographic")
    cam.CreateHorizontalApertureAttr(100.0)
    cam.CreateVerticalApertureAttr(100.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100))
    stage.GetRootLayer().Save()
    renders = str(tmp_path / "m.####.exr")
    render_sequence(RenderJobConfig(scene=src, output=renders, frames="1", camera="/Cam", resolution=(PIXELS, PIXELS),
                                    spp=1, max_depth=1, aovs=("id", "motion")))
    parts = exr.read_exr(renders.replace("####", "0001"))
    aux = parts[aovs.PART_AUX]
    flow = np.stack([aux.channel("flow_fwd.X"), aux.channel("flow_fwd.Y")], axis=-1).reshape(-1, 2)
    occluded = aux.channel("flow_fwd.occluded").reshape(-1) == 1.0
    scale = PIXELS / 10.0
    ys, xs = np.divmod(np.arange(PIXELS * PIXELS), PIXELS)
    q = np.stack([(xs + 0.5) / scale - 5.0, 5.0 - (ys + 0.5) / scale], axis=1)
    topo = cv.CurveTopology.build([4], "cubic", "bezier", "nonperiodic")
    ctrl = np.array([(-3, -1, 0), (-1, 3, 0), (1, -3, 0), (3, 1, 0)], float)
    d, line = _true_distance(topo, ctrl, q)
    inner = (d < 0.2) & (np.linalg.norm(q[:, None] - line[[0, -1]][None], axis=2).min(axis=1) > 0.5)
    assert inner.sum() > 100 and not occluded[inner].any()
    a = np.radians(10.0)
    moved = q @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
    want = np.stack([(moved[:, 0] - q[:, 0]) * scale, -(moved[:, 1] - q[:, 1]) * scale], axis=1)
    np.testing.assert_allclose(flow[inner], want[inner], atol=0.05)
