"""usd/shading.py on small in-memory stages: UsdPreviewSurface materials and UsdLux lights."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.usd.shading import read_lights, read_materials


def _material(stage, path, **inputs):
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    types = {
        "diffuseColor": Sdf.ValueTypeNames.Color3f,
        "emissiveColor": Sdf.ValueTypeNames.Color3f,
        "specularColor": Sdf.ValueTypeNames.Color3f,
        "useSpecularWorkflow": Sdf.ValueTypeNames.Int,
    }
    for name, value in inputs.items():
        shader.CreateInput(name, types.get(name, Sdf.ValueTypeNames.Float)).Set(value)
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat, shader


def test_preview_surface_inputs_defaults_and_indices():
    stage = Usd.Stage.CreateInMemory()
    _material(stage, "/M/red", diffuseColor=Gf.Vec3f(0.8, 0.1, 0.1), roughness=0.2, metallic=1.0)
    _material(stage, "/M/glass", opacity=0.1, ior=1.33)
    _material(stage, "/M/plain")
    mats, index = read_materials(stage, ["/M/red", "", "/M/glass", "/M/red", "/M/plain", "/M/missing"], 0.0)
    assert len(mats) == 3
    np.testing.assert_array_equal(index, [0, -1, 1, 0, 2, -1])
    assert index.dtype == np.int32
    red, glass, plain = mats
    assert red.path == "/M/red"
    np.testing.assert_allclose(red.diffuse_color, (0.8, 0.1, 0.1), rtol=1e-6)
    assert red.roughness == pytest.approx(0.2) and red.metallic == 1.0 and red.opacity == 1.0
    assert glass.is_dielectric and glass.ior == pytest.approx(1.33)
    # unauthored inputs are UsdPreviewSurface's defaults
    np.testing.assert_allclose(plain.diffuse_color, (0.18, 0.18, 0.18), rtol=1e-6)
    assert (plain.roughness, plain.metallic, plain.opacity, plain.ior) == pytest.approx((0.5, 0.0, 1.0, 1.5))
    assert plain.emissive_color == (0.0, 0.0, 0.0) and not plain.use_specular_workflow


def test_connections_become_per_hit_nodes_and_the_rest_falls_back_with_warnings():
    stage = Usd.Stage.CreateInMemory()
    mat, shader = _material(stage, "/M/tex")
    # diffuseColor and opacity from a texture whose file does not resolve (its fallback stays the constant)
    tex = UsdShade.Shader.Define(stage, "/M/tex/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("wood.png")
    tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(0.3, 0.4, 0.5, 0.25))
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(tex.ConnectableAPI(), "a")
    # roughness from a texture without fallback: the surface's own constant stands for it
    tex2 = UsdShade.Shader.Define(stage, "/M/tex/Rough")
    tex2.CreateIdAttr("UsdUVTexture")
    rough = shader.CreateInput("roughness", Sdf.ValueTypeNames.Float)
    rough.Set(0.7)
    rough.ConnectToSource(tex2.ConnectableAPI(), "r")
    # metallic through a material interface input: a constant
    mat.CreateInput("metal", Sdf.ValueTypeNames.Float).Set(0.6)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).ConnectToSource(mat.GetInput("metal"))
    # specularColor from a node type nobody evaluates
    odd = UsdShade.Shader.Define(stage, "/M/tex/Noise")
    odd.CreateIdAttr("MyNoise")
    shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(odd.ConnectableAPI(), "out")
    warnings: list[str] = []
    (m,), index = read_materials(stage, ["/M/tex"], 0.0, warnings)
    np.testing.assert_allclose(m.diffuse_color, (0.3, 0.4, 0.5), rtol=1e-6)
    assert m.opacity == pytest.approx(0.25)
    assert m.roughness == pytest.approx(0.7)
    assert m.metallic == pytest.approx(0.6)
    by_input = {c.input: c for c in m.connections}
    assert set(by_input) == {"diffuse_color", "opacity", "roughness"}
    assert by_input["diffuse_color"].channels == (0, 1, 2) and by_input["opacity"].channels == (3,)
    assert by_input["roughness"].channels == (0,)
    node = by_input["diffuse_color"].node
    assert node.image.key == "" and node.image.authored == "wood.png"  # unresolved: the renderer uses the fallback
    assert node.fallback == pytest.approx((0.3, 0.4, 0.5, 0.25))
    assert m.presence == "blend" and not m.is_dielectric  # connected opacity without a threshold: coverage
    assert len(warnings) == 2, warnings
    assert any("'wood.png' not found" in w for w in warnings)  # once, though two inputs read it
    assert any("inputs:specularColor" in w and "does not evaluate" in w for w in warnings)


def test_material_without_surface_and_animated_input():
    stage = Usd.Stage.CreateInMemory()
    UsdShade.Material.Define(stage, "/M/empty")
    _, shader = _material(stage, "/M/anim")
    attr = shader.GetInput("roughness") or shader.CreateInput("roughness", Sdf.ValueTypeNames.Float)
    attr.GetAttr().Set(0.1, Usd.TimeCode(0))
    attr.GetAttr().Set(0.9, Usd.TimeCode(10))
    warnings: list[str] = []
    mats, index = read_materials(stage, ["/M/empty", "/M/anim"], 5.0, warnings)
    np.testing.assert_array_equal(index, [-1, 0])
    assert mats[0].roughness == pytest.approx(0.5)
    assert any("no surface shader" in w for w in warnings)


def test_lights_units_transforms_and_visibility():
    stage = Usd.Stage.CreateInMemory()
    xf = UsdGeom.Xform.Define(stage, "/L")
    xf.AddTranslateOp().Set(Gf.Vec3d(1.0, 2.0, 3.0))
    sun = UsdLux.DistantLight.Define(stage, "/L/sun")
    sun.CreateAngleAttr(1.0)
    UsdGeom.Xformable(sun).AddRotateXOp().Set(90.0)
    bulb = UsdLux.SphereLight.Define(stage, "/L/bulb")
    bulb.CreateRadiusAttr(0.25)
    bulb.CreateTreatAsPointAttr(True)
    api = UsdLux.LightAPI(bulb)
    api.CreateIntensityAttr(10.0)
    api.CreateExposureAttr(2.0)
    api.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    api.CreateNormalizeAttr(True)
    rect = UsdLux.RectLight.Define(stage, "/L/rect")
    rect.CreateWidthAttr(2.0)
    rect.CreateHeightAttr(3.0)
    warm = UsdLux.DiskLight.Define(stage, "/L/warm")
    UsdLux.LightAPI(warm).CreateEnableColorTemperatureAttr(True)
    UsdLux.LightAPI(warm).CreateColorTemperatureAttr(3000.0)
    UsdGeom.Xform.Define(stage, "/Hidden").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    UsdLux.DiskLight.Define(stage, "/Hidden/disk")
    dome = UsdLux.DomeLight.Define(stage, "/dome")
    dome.CreateTextureFileAttr("sky.exr")
    UsdLux.CylinderLight.Define(stage, "/tube")
    lights, warnings = read_lights(stage, 0.0)
    by_path = {light.path: light for light in lights}
    assert set(by_path) == {"/L/sun", "/L/bulb", "/L/rect", "/L/warm", "/dome"}  # the hidden disk is skipped
    s = by_path["/L/sun"]
    assert s.kind == "distant" and s.angle == pytest.approx(1.0)
    assert s.radiance == pytest.approx((50000.0,) * 3)  # DistantLight's own intensity fallback
    # lights emit along local -Z: rotated 90 degrees about X, -Z becomes +Y
    np.testing.assert_allclose(s.world_from_light[:3, :3] @ [0, 0, -1], [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(s.world_from_light[:3, 3], [1, 2, 3])
    b = by_path["/L/bulb"]
    assert b.kind == "sphere" and b.treat_as_point and b.normalize and b.radius == pytest.approx(0.25)
    np.testing.assert_allclose(b.radiance, np.array([1.0, 0.5, 0.25]) * 10.0 * 4.0, rtol=1e-6)
    r = by_path["/L/rect"]
    assert (r.width, r.height) == (2.0, 3.0) and r.radiance == pytest.approx((1.0, 1.0, 1.0))
    w = by_path["/L/warm"]
    assert w.radiance[0] > w.radiance[1] > w.radiance[2]  # 3000 K is warm
    lum = 0.2126 * w.radiance[0] + 0.7152 * w.radiance[1] + 0.0722 * w.radiance[2]
    assert lum == pytest.approx(1.0, rel=1e-3)  # luminance-normalised blackbody tint
    assert by_path["/dome"].kind == "dome"
    assert any(x.startswith("/dome: ") and "'sky.exr' cannot be found" in x for x in warnings)  # no such file
    assert any("/tube" in x and "not supported" in x for x in warnings)
