"""MaterialX as USD prims (ND_* shader ids), as usdMtlx and exporters author it: standard_surface and
UsdPreviewSurface surfaces fed by image / place2d / texcoord node graphs; the albedo against the texels in
closed form (the place2d transform written from the MaterialX definition); one warning naming what is not mapped."""

from __future__ import annotations

import math

import numpy as np
from pxr import Gf, Sdf, UsdShade

from semantics_cli.usd.shading import read_materials
from tests.texture_helpers import (
    add_quad,
    bind,
    expected_lookup,
    ortho_stage,
    pixel_average,
    render_albedo,
    write_texture,
)

UNIT_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]
TEXELS = np.random.default_rng(3).integers(0, 256, size=(3, 4, 3), dtype=np.uint8)


def _mtlx_material(stage, path, surface_id="ND_standard_surface_surfaceshader"):
    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surf.CreateIdAttr(surface_id)
    surf.CreateOutput("out", Sdf.ValueTypeNames.Token)
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(surf.ConnectableAPI(), "out")
    return mat, surf


def _image_graph(stage, path, file, place=None, varname=None):
    """A NodeGraph: ND_image_color3 (sRGB file) <- ND_place2d_vector2 <- ND_texcoord_vector2 / geompropvalue."""
    graph = UsdShade.NodeGraph.Define(stage, path)
    image = UsdShade.Shader.Define(stage, f"{path}/image")
    image.CreateIdAttr("ND_image_color3")
    file_in = image.CreateInput("file", Sdf.ValueTypeNames.Asset)
    file_in.Set(str(file))
    file_in.GetAttr().SetColorSpace("srgb_texture")
    image.CreateInput("uaddressmode", Sdf.ValueTypeNames.String).Set("periodic")
    image.CreateInput("vaddressmode", Sdf.ValueTypeNames.String).Set("mirror")
    image.CreateOutput("out", Sdf.ValueTypeNames.Color3f)
    if varname is None:
        coords = UsdShade.Shader.Define(stage, f"{path}/texcoord")
        coords.CreateIdAttr("ND_texcoord_vector2")
    else:
        coords = UsdShade.Shader.Define(stage, f"{path}/geomprop")
        coords.CreateIdAttr("ND_geompropvalue_vector2")
        coords.CreateInput("geomprop", Sdf.ValueTypeNames.String).Set(varname)
    coords.CreateOutput("out", Sdf.ValueTypeNames.Float2)
    source = coords
    if place is not None:
        p2d = UsdShade.Shader.Define(stage, f"{path}/place")
        p2d.CreateIdAttr("ND_place2d_vector2")
        p2d.CreateInput("texcoord", Sdf.ValueTypeNames.Float2).ConnectToSource(coords.ConnectableAPI(), "out")
        pivot, scale, rotate, offset = place
        p2d.CreateInput("pivot", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*pivot))
        p2d.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*scale))
        p2d.CreateInput("rotate", Sdf.ValueTypeNames.Float).Set(rotate)
        p2d.CreateInput("offset", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*offset))
        p2d.CreateOutput("out", Sdf.ValueTypeNames.Float2)
        source = p2d
    image.CreateInput("texcoord", Sdf.ValueTypeNames.Float2).ConnectToSource(source.ConnectableAPI(), "out")
    out = graph.CreateOutput("out", Sdf.ValueTypeNames.Color3f)
    out.ConnectToSource(image.ConnectableAPI(), "out")
    return graph


def _place2d(s, t, pivot, scale, rotate, offset):
    """MaterialX place2d (operation order SRT): -pivot, / scale, rotate counter-clockwise, -offset, +pivot."""
    x, y = (s - pivot[0]) / scale[0], (t - pivot[1]) / scale[1]
    c, n = math.cos(math.radians(rotate)), math.sin(math.radians(rotate))
    x, y = c * x - n * y, n * x + c * y
    return x - offset[0] + pivot[0], y - offset[1] + pivot[1]


def test_standard_surface_base_color_image_through_place2d(tmp_path):
    write_texture(tmp_path / "tex.png", TEXELS)
    stage, path = ortho_stage(tmp_path)
    quad = add_quad(stage, "/Quad", 0, 0, 1, 1, UNIT_ST, name="uvmap")
    mat, surf = _mtlx_material(stage, "/M")
    place = ((0.5, 0.5), (0.8, 1.25), 20.0, (0.1, -0.05))
    graph = _image_graph(stage, "/M/NG", "tex.png", place=place, varname="uvmap")
    surf.CreateInput("base", Sdf.ValueTypeNames.Float).Set(0.9)
    surf.CreateInput("base_color", Sdf.ValueTypeNames.Color3f).ConnectToSource(graph.ConnectableAPI(), "out")
    surf.CreateInput("specular_IOR", Sdf.ValueTypeNames.Float).Set(1.0)  # F0 = 0: the albedo is the diffuse colour
    surf.CreateInput("specular_roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    bind(quad, mat)
    stage.Save()
    albedo, _, st = render_albedo(path, spp=64)

    def lookup(x, y):
        s, t = _place2d(x, y, *place)
        return 0.9 * expected_lookup(TEXELS, s, t, ("repeat", "mirror"))[..., :3]

    expected = pixel_average(lookup)
    err = np.abs(albedo - expected)
    assert err.max() < 5e-3 and np.median(err) < 3e-4, (err.max(), np.median(err))
    (m,) = st.frame(st.start_time).materials
    assert m.roughness == np.float32(0.6) or abs(m.roughness - 0.6) < 1e-6
    assert not [w for w in st.warnings if "MaterialX" in w]


def test_unmapped_inputs_and_nodes_are_named_in_one_warning(tmp_path):
    stage, _ = ortho_stage(tmp_path)
    mat, surf = _mtlx_material(stage, "/M")
    surf.CreateInput("sheen", Sdf.ValueTypeNames.Float).Set(0.5)
    surf.CreateInput("subsurface", Sdf.ValueTypeNames.Float).Set(0.2)
    surf.CreateInput("coat", Sdf.ValueTypeNames.Float).Set(0.7)
    surf.CreateInput("emission", Sdf.ValueTypeNames.Float).Set(2.0)
    surf.CreateInput("emission_color", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(1.0, 0.5, 0.25))
    noise = UsdShade.Shader.Define(stage, "/M/Noise")
    noise.CreateIdAttr("ND_noise2d_float")
    noise.CreateOutput("out", Sdf.ValueTypeNames.Float)
    surf.CreateInput("metalness", Sdf.ValueTypeNames.Float).ConnectToSource(noise.ConnectableAPI(), "out")
    glass, gsurf = _mtlx_material(stage, "/Glass")
    gsurf.CreateInput("transmission", Sdf.ValueTypeNames.Float).Set(1.0)
    gsurf.CreateInput("specular_IOR", Sdf.ValueTypeNames.Float).Set(1.33)
    gsurf.CreateInput("specular_roughness", Sdf.ValueTypeNames.Float).Set(0.0)  # smooth: as rendered
    haze, hsurf = _mtlx_material(stage, "/Haze")  # half transmissive, MaterialX's default roughness 0.2
    hsurf.CreateInput("transmission", Sdf.ValueTypeNames.Float).Set(0.5)
    warnings: list[str] = []
    (m, g, h), _ = read_materials(stage, ["/M", "/Glass", "/Haze"], 0.0, warnings)
    named = [w for w in warnings if w.startswith("/M:")]
    assert len(named) == 1
    for word in ("sheen", "subsurface", "metalness", "ND_noise2d_float"):
        assert word in named[0], named[0]
    assert abs(m.clearcoat - 0.7) < 1e-6 and m.emissive_color == (2.0, 1.0, 0.5)
    np.testing.assert_allclose(m.diffuse_color, (0.8, 0.8, 0.8))  # the MaterialX defaults: base 0.8, colour 1
    assert g.is_dielectric and abs(g.ior - 1.33) < 1e-6
    assert not [w for w in warnings if w.startswith("/Glass")]
    # rendered as clear smooth glass all the same: said, with the values that were not rendered
    (hazy,) = [w for w in warnings if w.startswith("/Haze:")]
    assert h.is_dielectric and "transmission 0.5 (rendered as 1" in hazy and "specular_roughness 0.2" in hazy


def test_mtlx_usdpreviewsurface_and_usduvtexture_nodes(tmp_path):
    write_texture(tmp_path / "tex.png", TEXELS)
    stage, path = ortho_stage(tmp_path)
    quad = add_quad(stage, "/Quad", 0, 0, 1, 1, UNIT_ST)
    mat, surf = _mtlx_material(stage, "/M", "ND_UsdPreviewSurface_surfaceshader")
    surf.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
    tex = UsdShade.Shader.Define(stage, "/M/Tex")
    tex.CreateIdAttr("ND_UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("tex.png")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    reader = UsdShade.Shader.Define(stage, "/M/St")
    reader.CreateIdAttr("ND_UsdPrimvarReader_vector2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Color3f)
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    bind(quad, mat)
    stage.Save()
    albedo, _, _ = render_albedo(path, spp=64)
    expected = pixel_average(lambda x, y: expected_lookup(TEXELS, x, y, ("clamp", "clamp"), decode=False)[..., :3])
    err = np.abs(albedo - expected)
    assert err.max() < 5e-3 and np.median(err) < 3e-4, (err.max(), np.median(err))


def test_a_referenced_mtlx_document_is_named_once_per_prim_not_as_usd_noise(tmp_path, monkeypatch):
    """The usd-core wheel has no usdMtlx plugin: a reference to a ``.mtlx`` document does not compose (the USD-WG
    TextureCoordinateTestMaterialX stage). USD's error carried the address of each stage opened, so the corpus
    listed it six times; it is now one line naming the prim, the document and what is missing."""
    from pxr import Usd, UsdGeom

    from semantics_cli.usd.stage import StageScene

    (tmp_path / "looks.mtlx").write_text('<?xml version="1.0"?>\n<materialx version="1.38">\n</materialx>\n')
    path = tmp_path / "scene.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.DefinePrim("/Looks", "Scope").GetReferences().AddReference("./looks.mtlx", "/MaterialX/Materials")
    stage.DefinePrim("/Set").GetPayloads().AddPayload("./missing_set.usda")
    cube = UsdGeom.Cube.Define(stage, "/World/Box")
    UsdShade.MaterialBindingAPI.Apply(cube.GetPrim()).GetDirectBindingRel().SetTargets(["/Looks/Materials/M"])
    UsdGeom.Camera.Define(stage, "/World/Cam").AddTranslateOp().Set((0.0, 0.0, 6.0))
    stage.GetRootLayer().Save()
    monkeypatch.chdir(tmp_path)
    seen = []
    for opened in (path, "scene.usda"):  # USD's error names the layer as opened: absolute, then relative
        warnings = StageScene.open(opened).warnings
        mtlx = [w for w in warnings if "looks.mtlx" in w]
        assert len(mtlx) == 1 and mtlx[0].startswith(f"/Looks: its reference {tmp_path / 'looks.mtlx'} is a "
                                                    "MaterialX document, which usd-core cannot read")
        assert "displayColor" in mtlx[0] and "0x" not in mtlx[0]
        missing = [w for w in warnings if "missing_set.usda" in w]
        assert len(missing) == 1 and missing[0].startswith("/Set: its payload ") and "cannot be opened" in missing[0]
        seen.append(mtlx + missing)
    assert seen[0] == seen[1]  # the same words from every open of the stage
