"""The fused bounce on frames with instanced copies and native curves, against the compiled wavefront.

Real stages built with the USD API and read by ``StageScene`` (instancing on):
a PointInstancer of two prototypes (a mesh and a sphere gprim; rotated,
scaled and mirrored copies), native instances of a class prim, and nested
instancing (an instancer whose prototype holds an instancer: the reader's
composed copies); and BasisCurves with widths (round bezier tubes, a linear
tube, a normal-oriented ribbon) over a ground. ``fused_hits`` does exactly the
wavefront's arithmetic for a copy's or a curve's interaction
(``kernels.instance_interact``, ``Accelerator.curve_hits`` and
``curve_hits.curves_to_world``), so the fused render equals the compiled
wavefront bit for bit and traces the same rays (measured: not one pixel
differs; the curves' frames ray by ray, ``packets="off"``: Embree's 16-wide
curve intersection rounds a hit's distance otherwise, ``tests/test_fused_lanes.py``); where the frame traces caustic light paths (a glass prototype, a
glass ball among curves) their compiled loop agrees with the numpy one to
float32 rounding and the agreement of ``tests/test_render_fused.py`` is asked.
Each frame is checked to have run fused (``fused_paths`` on the stage clock),
Cryptomatte's first hits (the copies' own objects) and the albedo guides
(the copies' and the curves' normals) to be the wavefront's.
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

from semantics_cli.model.scene import Light
from semantics_cli.render import RenderConfig, fused, kernels, make_accelerator, render_frame
from semantics_cli.render import testscenes as ts
from semantics_cli.render.embree import binding_problem
from semantics_cli.render.embree.accelerator import Accelerator
from semantics_cli.render.wavefront import FrameContext
from semantics_cli.usd.stage import StageScene
from tests import usd_helpers as H

pytestmark = pytest.mark.skipif(not kernels.COMPILED or binding_problem() is not None,
                                reason="needs numba and the own Embree binding")

AREA = (Light("/bulb", "sphere", ts.translate(-1.0, 0.8, 3.0), (30.0, 28.0, 25.0), radius=0.25),
        Light("/rect", "rect", ts.translate(0.5, -0.5, 3.5), (6.0, 6.0, 6.0), width=1.0, height=0.6))
DOME = (Light("/dome", "dome", np.eye(4), (0.4, 0.5, 0.6)),
        Light("/sun", "distant", ts.rotate_x(0.4), (2.0, 1.9, 1.8), angle=0.53))


def _material(stage, path, colour, metallic=0.0, roughness=0.5, opacity=1.0):
    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, path + "/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*colour))
    surf.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(metallic)
    surf.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    if opacity < 1.0:
        surf.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(opacity)
        surf.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.5)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    return mat


def _bind(stage, path, mat):
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath(path)).Bind(mat)


def _ground(stage, size=8.0):
    h = size / 2
    g = UsdGeom.Mesh.Define(stage, "/Ground")
    g.CreatePointsAttr([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)])
    g.CreateFaceVertexCountsAttr([4])
    g.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    g.CreateSubdivisionSchemeAttr("none")
    _bind(stage, "/Ground", _material(stage, "/M/Ground", (0.6, 0.55, 0.5)))


def _instanced_stage(tmp_path, glass: bool, moving: bool = False):
    """A ground, a 30-copy PointInstancer of a cube mesh and a sphere (some copies mirrored; ``moving``: its
    positions animated, so its copies are the accelerator's moving part), three native instances of a class
    prim and an instancer of clusters each holding an instancer (nested)."""
    stage, path = H.new_stage(tmp_path, "inst.usda")
    _ground(stage)
    rng = np.random.default_rng(3)
    pi = UsdGeom.PointInstancer.Define(stage, "/World/Scatter")
    H.add_cube_mesh(stage, "/World/Scatter/Protos/Box")
    UsdGeom.Sphere.Define(stage, "/World/Scatter/Protos/Ball").CreateRadiusAttr(1.0)
    _bind(stage, "/World/Scatter/Protos/Box", _material(stage, "/M/Gold", (0.8, 0.7, 0.3), 1.0, 0.3))
    _bind(stage, "/World/Scatter/Protos/Ball", _material(stage, "/M/Ball", (0.2, 0.4, 0.7), 0.0, 0.2,
                                                         0.0 if glass else 1.0))
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/World/Scatter/Protos/Box"), Sdf.Path("/World/Scatter/Protos/Ball")])
    n = 30
    pi.CreateProtoIndicesAttr([i % 2 for i in range(n)])
    xy = rng.uniform(-2.5, 2.5, (n, 2))
    positions = np.c_[xy, rng.uniform(0.3, 0.8, n)].astype(np.float32)
    attr = pi.CreatePositionsAttr()
    if moving:
        for t in range(2):
            attr.Set(Vt.Vec3fArray.FromNumpy(positions + np.float32(0.2 * t)), t)
    else:
        attr.Set(Vt.Vec3fArray.FromNumpy(positions))
    scales = rng.uniform(0.15, 0.35, (n, 3))
    scales[::4, 0] *= -1  # mirrored copies
    pi.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(scales.astype(np.float32)))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pi.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(q.astype(np.float16)))
    # native instances of a class prim
    H.add_cube_mesh(stage, "/Proto/Geo/Cube")
    _bind(stage, "/Proto/Geo/Cube", _material(stage, "/M/Plastic", (0.7, 0.2, 0.2), 0.0, 0.4))
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    for i in range(3):
        inst = UsdGeom.Xform.Define(stage, f"/Natives/N{i}")
        inst.AddTranslateOp().Set(Gf.Vec3d(-2.0 + 2 * i, 2.8, 0.3))
        inst.AddScaleOp().Set(Gf.Vec3f(0.3, 0.3, 0.3))
        inst.GetPrim().GetReferences().AddInternalReference("/Proto")
        inst.GetPrim().SetInstanceable(True)
    # nested: an instancer whose prototype is a cluster holding an instancer of small cubes
    outer = UsdGeom.PointInstancer.Define(stage, "/World/Outer")
    inner = UsdGeom.PointInstancer.Define(stage, "/World/Outer/Protos/Cluster/Inner")
    H.add_cube_mesh(stage, "/World/Outer/Protos/Cluster/Inner/Protos/Bit")
    _bind(stage, "/World/Outer/Protos/Cluster/Inner/Protos/Bit", _material(stage, "/M/Bit", (0.3, 0.8, 0.3)))
    inner.CreatePrototypesRel().SetTargets([Sdf.Path("/World/Outer/Protos/Cluster/Inner/Protos/Bit")])
    inner.CreateProtoIndicesAttr([0, 0, 0])
    inner.CreatePositionsAttr([(0, 0, 0), (0.5, 0, 0.2), (0, 0.5, 0.4)])
    inner.CreateScalesAttr([(0.15, 0.15, 0.15)] * 3)
    outer.CreatePrototypesRel().SetTargets([Sdf.Path("/World/Outer/Protos/Cluster")])
    outer.CreateProtoIndicesAttr([0, 0])
    outer.CreatePositionsAttr([(-2.8, -2.8, 0.2), (2.2, -2.6, 0.2)])
    stage.Save()
    return StageScene.open(path, instancing="always").frame(0.0)


def _curves_stage(tmp_path, glass: bool):
    """A ground, bezier hair with per-vertex widths, a linear tube, a normal-oriented ribbon and (``glass``) a
    glass ball among them."""
    from test_curves_stage import _curves

    stage, path = H.new_stage(tmp_path, "curves.usda")
    _ground(stage)
    _curves(stage, "/Hair", [(-2, -1, 0.3), (-1, 1, 1.2), (0, -1, 0.5), (1.5, 1, 0.9),
                              (-2, 1.5, 0.2), (-1, 0.5, 1.0), (0.5, 2, 0.4), (2, 1, 1.1)], [4, 4],
            widths=[0.15, 0.25, 0.2, 0.1, 0.2, 0.3, 0.2, 0.15], interp="vertex")
    _bind(stage, "/Hair", _material(stage, "/M/Hair", (0.8, 0.6, 0.3), 0.0, 0.3))
    _curves(stage, "/Tube", [(-2.5, -2, 0.4), (2.5, -1.5, 0.6)], [2], "linear", widths=[0.3], interp="constant")
    _bind(stage, "/Tube", _material(stage, "/M/Tube", (0.3, 0.3, 0.8), 1.0, 0.35))
    strap = _curves(stage, "/Strap", [(-2, 2.5, 0.3), (-0.5, 3, 0.5), (0.5, 2, 0.5), (2, 2.8, 0.3)], [4],
                    widths=[0.4], interp="constant")
    strap.CreateNormalsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 1)] * 4))
    if glass:
        UsdGeom.Sphere.Define(stage, "/Ball").CreateRadiusAttr(0.5)
        UsdGeom.Xformable(stage.GetPrimAtPath("/Ball")).AddTranslateOp().Set(Gf.Vec3d(0.8, -0.5, 0.5))
        _bind(stage, "/Ball", _material(stage, "/M/Glass", (1, 1, 1), 0.0, 0.0, 0.0))
    stage.Save()
    frame = StageScene.open(path).frame(0.0)
    assert frame.curves and frame.curve_tris is not None
    return frame


def _camera(width=48, height=36):
    return ts.look_at_camera((0.5, -5.0, 3.5), (0.0, 0.0, 0.4), width=width, height=height)


def _two(monkeypatch, frame, cfg, camera=None):
    """(compiled wavefront, fused) renders of one frame, each through its own accelerator of the own binding."""
    out = []
    for on in (False, True):
        monkeypatch.setattr(kernels, "ACTIVE", True)
        monkeypatch.setattr(fused, "ENABLED", on)
        out.append(render_frame(frame, camera or _camera(), cfg, accel=make_accelerator(None, "embree")))
    ran = [r.stats.stage_seconds.get("fused_paths", 0.0) > 0 for r in out]
    assert ran == [False, True]  # the fused bounce ran in the second render only
    return out


def _reason(frame, cfg, camera=None):
    accel = make_accelerator(None, "embree")
    accel.update(frame)
    return fused.fallback_reason(FrameContext(frame, camera or _camera(), cfg, accel)), accel


def _agree(ref, got):
    """``tests/test_render_fused.py``'s agreement where caustic light paths are traced."""
    a, b = ref.beauty[..., :3].astype(np.float64), got.beauty[..., :3].astype(np.float64)
    np.testing.assert_array_equal(got.beauty[..., 3], ref.beauty[..., 3])
    d = np.abs(a - b).max(axis=-1)
    assert (d > 1e-4 * max(a.max(), 1.0)).mean() <= 0.01
    assert abs(a.mean() - b.mean()) <= 1e-4 * a.mean()


def test_instanced_copies_run_fused_and_match_the_wavefront(tmp_path, monkeypatch):
    frame = _instanced_stage(tmp_path, glass=False)
    assert len(frame.instances) >= 3  # the scatter's two prototypes, the natives, the nested bits
    cfg = RenderConfig(spp=4, max_depth=5, rr_depth=2, aovs=frozenset({"beauty", "albedo", "crypto"}))
    reason, accel = _reason(frame, cfg)
    assert reason is None
    assert any(p is not None and p.source.instances for p in accel._query_parts())  # traced as instance arrays
    wave, got = _two(monkeypatch, frame, cfg)
    np.testing.assert_array_equal(got.beauty, wave.beauty)
    np.testing.assert_array_equal(got.albedo, wave.albedo)
    for name in ("crypto_ids", "crypto_coverage"):
        np.testing.assert_array_equal(getattr(got, name), getattr(wave, name))
    assert (got.stats.closest_rays, got.stats.shadow_rays) == (wave.stats.closest_rays, wave.stats.shadow_rays)
    # the copies are seen, each its own object: many distinct ids besides the ground's
    assert np.unique(got.crypto_ids[..., 0]).size > 10
    assert got.beauty[..., :3].mean() > 0.01


def test_instanced_glass_with_caustic_light_paths(tmp_path, monkeypatch):
    frame = _instanced_stage(tmp_path, glass=True)
    frame.lights = list(AREA)
    cfg = RenderConfig(spp=4, max_depth=6, rr_depth=2, aovs=frozenset({"beauty"}))
    accel = make_accelerator(None, "embree")
    assert FrameContext(frame, _camera(), cfg, accel).caustics is not None  # the glass copies make caustics
    wave, got = _two(monkeypatch, frame, cfg)
    _agree(wave, got)
    for name in ("closest_rays", "shadow_rays"):
        assert abs(getattr(got.stats, name) - getattr(wave.stats, name)) <= 1e-3 * getattr(wave.stats, name)


@pytest.mark.parametrize("scene", ["instanced", "curves"])
def test_compiled_light_paths_through_copies_and_curves_make_the_reference_deposits(tmp_path, scene):
    """``fused.trace_light_paths`` against ``CausticPaths.trace`` (numpy, ``surface.to_world`` and
    ``curves_to_world``) on glass copies and curves under area lights: the agreement of
    ``tests/test_render_fused.py``'s light-path test (0.1 % of the rays, 2 % of the pixels beyond 1e-3 of the
    peak, 1e-3 of the total)."""
    from semantics_cli.render.tiles import Tile

    frame = _instanced_stage(tmp_path, glass=True) if scene == "instanced" else _curves_stage(tmp_path, glass=True)
    frame.lights = list(AREA)
    accel = make_accelerator(None, "embree")
    accel.update(frame)
    w, h = 64, 48
    ctx = FrameContext(frame, _camera(w, h), RenderConfig(spp=8, max_depth=8, light_paths=0.25), accel)
    assert fused.fallback_reason(ctx) is None and ctx.caustics is not None
    tile = Tile("beauty", 0, w * h)
    ref_pix, ref_rgb, ref_closest, ref_shadow = ctx.caustics.trace(ctx, tile)
    pix, rgb, closest, shadow = fused.trace_light_paths(ctx, fused.frame_tables(ctx), tile)
    assert abs(closest - ref_closest) <= 1e-3 * ref_closest and abs(shadow - ref_shadow) <= 1e-3 * ref_shadow
    assert ref_pix.size > 20
    a = np.stack([np.bincount(ref_pix, ref_rgb[:, c], w * h) for c in range(3)])
    b = np.stack([np.bincount(pix, rgb[:, c], w * h) for c in range(3)])
    assert (np.abs(a - b).max(axis=0) > 1e-3 * a.max()).mean() <= 0.02
    assert abs(b.sum() - a.sum()) <= 1e-3 * a.sum()


@pytest.mark.parametrize("lights", ["dome", "area"])
def test_native_curves_run_fused_and_match_the_wavefront(tmp_path, monkeypatch, lights):
    frame = _curves_stage(tmp_path, glass=lights == "area")
    frame.lights = list(DOME if lights == "dome" else AREA)
    # ray by ray: Embree's 16-wide curve intersection rounds a hit's distance otherwise (tests/test_fused_lanes.py)
    cfg = RenderConfig(spp=4, max_depth=5, rr_depth=2, aovs=frozenset({"beauty", "albedo", "crypto"}), packets="off")
    reason, accel = _reason(frame, cfg)
    assert reason is None and accel.traces_curves()
    wave, got = _two(monkeypatch, frame, cfg)
    np.testing.assert_array_equal(got.albedo, wave.albedo)  # the curves' normals as guides
    for name in ("crypto_ids", "crypto_coverage"):
        np.testing.assert_array_equal(getattr(got, name), getattr(wave, name))
    if lights == "area":  # the glass ball's caustic light paths
        _agree(wave, got)
    else:
        np.testing.assert_array_equal(got.beauty, wave.beauty)
        assert (got.stats.closest_rays, got.stats.shadow_rays) == (wave.stats.closest_rays, wave.stats.shadow_rays)
    assert got.beauty[..., :3].mean() > 0.01


def test_curve_hits_on_their_tessellation_triangles_with_the_hits_aov(tmp_path, monkeypatch):
    """With the hits AOV a curve hit's row is the tessellation triangle under it (``curve_triangles``), whose
    offset the next rays leave with: the fused bounce finds the same triangle."""
    frame = _curves_stage(tmp_path, glass=False)
    frame.lights = list(DOME)
    cfg = RenderConfig(spp=4, max_depth=4, rr_depth=2, aovs=frozenset({"beauty", "hits"}), packets="off")  # (above)
    reason, accel = _reason(frame, cfg)
    assert reason is None and accel.curve_triangles
    tables = fused.placed_tables(FrameContext(frame, _camera(), cfg, accel),
                                 [p for p in accel._query_parts() if p is not None])
    assert tables[-4].size >= 1  # the tessellation scenes are traced
    wave, got = _two(monkeypatch, frame, cfg)
    np.testing.assert_array_equal(got.beauty, wave.beauty)
    assert (got.stats.closest_rays, got.stats.shadow_rays) == (wave.stats.closest_rays, wave.stats.shadow_rays)


@pytest.mark.parametrize("split", [False, True], ids=["whole-part", "static-then-moving"])
def test_a_moving_instancer_in_one_part_or_two(tmp_path, monkeypatch, split):
    """The moving instancer's copies are the accelerator's moving part: traced as one part of the whole frame
    (``beauty_parts``, the default here) or, forced, as the static part then the moving one by both renders
    (the second part's geometry and copy tables)."""
    frame = _instanced_stage(tmp_path, glass=False, moving=True)
    cfg = RenderConfig(spp=4, max_depth=4, rr_depth=2, aovs=frozenset({"beauty", "crypto"}))
    accel = make_accelerator(None, "embree")
    accel.update(frame)
    assert accel._dynamic_src is not None and accel._dynamic_src.instances
    if split:  # both renders trace the static part then the moving one
        monkeypatch.setattr(Accelerator, "whole_pays", lambda self: False)
        monkeypatch.setattr(fused, "beauty_parts", lambda a, samples: [p for p in a._query_parts() if p is not None])
    assert len(fused.frame_tables(FrameContext(frame, _camera(), cfg, accel)).parts) == (2 if split else 1)
    wave, got = _two(monkeypatch, frame, cfg)
    np.testing.assert_array_equal(got.beauty, wave.beauty)
    np.testing.assert_array_equal(got.crypto_ids, wave.crypto_ids)
    assert np.unique(got.crypto_ids[..., 0]).size > 10


def test_copies_of_one_prototype_with_different_materials_fall_back(tmp_path):
    frame = _instanced_stage(tmp_path, glass=False)
    cfg = RenderConfig(spp=1, aovs=frozenset({"beauty"}))
    accel = make_accelerator(None, "embree")
    accel.update(frame)
    ctx = FrameContext(frame, _camera(), cfg, accel)
    assert fused.fallback_reason(ctx) is None
    it = ctx.table.instances
    ctx.object_material = ctx.object_material.copy()
    ctx.object_material[it.object[1]] += 1  # one copy bound to a material of its own
    assert "different materials" in fused.fallback_reason(ctx)
