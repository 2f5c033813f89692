"""Textured materials end to end: UsdUVTexture networks built with UsdShade, textures the tests write, the albedo AOV.

Expected texel colours come from the specification (``tests/texture_helpers.expected_lookup``), averaged over
each pixel like the box-filtered albedo AOV averages its samples.
"""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdShade

from tests.texture_helpers import (
    HEIGHT,
    WIDTH,
    add_quad,
    bind,
    expected_lookup,
    ortho_stage,
    pixel_average,
    render_albedo,
    srgb_decode,
    textured_material,
    transform_st,
    write_texture,
)

UNIT_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]
TEXELS = np.random.default_rng(7).integers(0, 256, size=(4, 5, 3), dtype=np.uint8)


CASES = {
    "plain sRGB, st named uvset": dict(varname="uvset", transform=None, wrap=("repeat", "repeat"), space="sRGB"),
    "transform2d, repeat x mirror, raw, scale and bias": dict(
        varname="uvset", transform=((2.0, 1.5), 30.0, (0.1, -0.2)), wrap=("repeat", "mirror"), space="raw",
        scale=(0.5, 0.8, 1.2, 1.0), bias=(0.1, 0.0, -0.05, 0.0)),
    "clamp x black, auto (8-bit RGB decodes as sRGB)": dict(
        varname="map1", transform=((2.0, 2.0), 0.0, (-0.5, -0.5)), wrap=("clamp", "black"), space="auto"),
    "mirror x clamp, rotation only, indexed faceVarying st": dict(
        varname="st", transform=((1.0, 1.0), -75.0, (0.5, 0.5)), wrap=("mirror", "clamp"), space="sRGB",
        interpolation="faceVarying", indexed=True),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_albedo_is_the_texels_in_closed_form(tmp_path, case):
    o = dict(CASES[case])
    write_texture(tmp_path / "tex.png", TEXELS)
    stage, path = ortho_stage(tmp_path)
    quad = add_quad(stage, "/Quad", 0, 0, 1, 1, UNIT_ST, name=o["varname"],
                    interpolation=o.get("interpolation", "vertex"), indexed=o.get("indexed", False))
    mat = textured_material(stage, "/M", "tex.png", varname=o["varname"], transform=o["transform"], wrap=o["wrap"],
                            space=o["space"], scale=o.get("scale"), bias=o.get("bias"), roughness=1.0)
    bind(quad, mat)
    stage.Save()
    albedo, result, _ = render_albedo(path, spp=64)

    def lookup(x, y):
        s, t = (x, y) if o["transform"] is None else transform_st(x, y, *o["transform"])
        rgba = expected_lookup(TEXELS, s, t, o["wrap"], decode=o["space"] != "raw",
                               scale=o.get("scale", (1, 1, 1, 1)), bias=o.get("bias", (0, 0, 0, 0)))
        return np.clip(rgba[..., :3], 0.0, 1.0)  # the renderer clips the base colour to [0, 1]

    expected = pixel_average(lookup)
    err = np.abs(albedo - expected)
    assert err.max() < 5e-3, (case, err.max())
    assert np.median(err) < 3e-4, (case, float(np.median(err)))
    # and it is not a coincidence: the texture varies across the view
    assert expected.std() > 0.05


def test_missing_texture_is_its_fallback_and_named_once(tmp_path):
    stage, path = ortho_stage(tmp_path)
    quad = add_quad(stage, "/Quad", 0, 0, 1, 1, UNIT_ST)
    bind(quad, textured_material(stage, "/M", "nowhere/gone.png", fallback=(0.25, 0.5, 0.75, 1.0), roughness=1.0))
    stage.Save()
    albedo, result, st = render_albedo(path, spp=4)
    np.testing.assert_allclose(albedo.reshape(-1, 3), np.tile([0.25, 0.5, 0.75], (WIDTH * HEIGHT, 1)), atol=1e-6)
    named = [w for w in st.warnings if "gone.png" in w]
    assert len(named) == 1 and "not found" in named[0] and "/M/Tex" in named[0]


def test_textures_inside_a_usdz_package_and_udim_tiles(tmp_path):
    # a USDZ package holding its layer and its texture: USD resolves package[member], io reads the member
    red = np.zeros((2, 2, 3), np.uint8)
    red[..., 0] = 200
    write_texture(tmp_path / "red.png", red)
    inner, layer = ortho_stage(tmp_path, "inner.usda")
    quad = add_quad(inner, "/Quad", 0, 0, 1, 1, UNIT_ST)
    bind(quad, textured_material(inner, "/M", "textures/red.png", space="raw", roughness=1.0))
    inner.GetRootLayer().defaultPrim = "Quad"
    inner.Save()
    package = tmp_path / "scene.usdz"
    with zipfile.ZipFile(package, "w", zipfile.ZIP_STORED) as zf:
        zf.write(layer, "inner.usda")
        zf.write(tmp_path / "red.png", "textures/red.png")
    albedo, _, st = render_albedo(package, spp=4)
    np.testing.assert_allclose(albedo[..., 0], 200 / 255, atol=2e-3)
    np.testing.assert_allclose(albedo[..., 1:], 0.0, atol=1e-6)
    assert not [w for w in st.warnings if "red.png" in w]

    # <UDIM>: tile 1001 covers st [0, 1)^2, 1002 [1, 2) x [0, 1); st spans [0, 2) x [0, 1) across the view
    for tile, colour in ((1001, (40, 80, 120)), (1002, (220, 30, 10))):
        write_texture(tmp_path / f"udim.{tile}.png", np.full((2, 2, 3), colour, np.uint8))
    stage, path = ortho_stage(tmp_path, "udim.usda")
    quad = add_quad(stage, "/Quad", 0, 0, 1, 1, [(0, 0), (2, 0), (2, 1), (0, 1)])
    bind(quad, textured_material(stage, "/M", "udim.<UDIM>.png", space="raw", roughness=1.0))
    stage.Save()
    albedo, _, _ = render_albedo(path, spp=4)
    left, right = albedo[:, : WIDTH // 2 - 1], albedo[:, WIDTH // 2 + 1:]
    np.testing.assert_allclose(left, np.broadcast_to(np.array([40, 80, 120]) / 255, left.shape), atol=2e-3)
    np.testing.assert_allclose(right, np.broadcast_to(np.array([220, 30, 10]) / 255, right.shape), atol=2e-3)


def test_primvar_readers_display_color_and_interpolations(tmp_path):
    stage, path = ortho_stage(tmp_path)
    # left: a UsdPrimvarReader_float3 of a uniform primvar feeds diffuseColor directly
    left = add_quad(stage, "/Left", 0, 0, 0.5, 1)
    UsdGeom.PrimvarsAPI(left).CreatePrimvar("tint", Sdf.ValueTypeNames.Color3fArray, "uniform").Set([(0.9, 0.2, 0.1)])
    mat = UsdShade.Material.Define(stage, "/M")
    surf = UsdShade.Shader.Define(stage, "/M/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
    reader = UsdShade.Shader.Define(stage, "/M/Tint")
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("tint")
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(reader.ConnectableAPI(), "result")
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    bind(left, mat)
    # right: no material, a vertex displayColor (interpolated across the quad)
    right = add_quad(stage, "/Right", 0.5, 0, 1, 1)
    corners = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)]
    right.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set([Gf.Vec3f(*c) for c in corners])
    stage.Save()
    albedo, _, _ = render_albedo(path, spp=16)
    np.testing.assert_allclose(albedo[:, : WIDTH // 2 - 1], np.tile([0.9, 0.2, 0.1], (HEIGHT, WIDTH // 2 - 1, 1)),
                               atol=1e-5)
    # the default material's F0 (0.04 at ior 1.5) adds to the displayColor's diffuse (clipped at 1)
    ys, xs = np.mgrid[0:HEIGHT, WIDTH // 2 + 1: WIDTH]
    u = ((xs + 0.5) / WIDTH - 0.5) / 0.5
    v = 1.0 - (ys + 0.5) / HEIGHT
    # the quad's two triangles (0, 1, 2) and (0, 2, 3) interpolate linearly inside each
    c = np.array(corners, dtype=np.float64)
    lower = v <= u
    w = np.where(lower[..., None], np.stack([1 - u, u - v, v], -1), np.stack([1 - v, u, v - u], -1))
    pick = np.where(lower[..., None, None], c[[0, 1, 2]], c[[0, 2, 3]])
    expected = np.minimum(np.einsum("...k,...kc->...c", w, pick) + 0.04, 1.0)
    far = np.abs(u - v) > 2.5 / (WIDTH / 2)  # away from the diagonal, where a pixel averages both triangles
    err = np.abs(albedo[:, WIDTH // 2 + 1:] - expected)[far]
    assert err.max() < 0.02 and np.median(err) < 3e-3


def test_geomsubsets_bind_their_own_materials(tmp_path):
    stage, path = ortho_stage(tmp_path)
    mesh = UsdGeom.Mesh.Define(stage, "/Two")
    mesh.CreatePointsAttr([(0, 0, 0), (0.5, 0, 0), (1, 0, 0), (0, 1, 0), (0.5, 1, 0), (1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 4, 3, 1, 2, 5, 4])
    mesh.CreateSubdivisionSchemeAttr("none")
    colours = {"Blue": (0.1, 0.2, 0.9), "Green": (0.1, 0.8, 0.2)}
    mats = {}
    for name, colour in colours.items():
        m = UsdShade.Material.Define(stage, f"/Looks/{name}")
        s = UsdShade.Shader.Define(stage, f"/Looks/{name}/Surface")
        s.CreateIdAttr("UsdPreviewSurface")
        s.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*colour))
        s.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
        m.CreateSurfaceOutput().ConnectToSource(s.ConnectableAPI(), "surface")
        mats[name] = m
    bind(mesh, mats["Blue"])
    api = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    subset = api.CreateMaterialBindSubset("right", [1])
    UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(mats["Green"])
    stage.Save()
    albedo, _, st = render_albedo(path, spp=4)
    np.testing.assert_allclose(albedo[:, : WIDTH // 2 - 1], np.tile(colours["Blue"], (HEIGHT, WIDTH // 2 - 1, 1)),
                               atol=1e-5)
    np.testing.assert_allclose(albedo[:, WIDTH // 2 + 1:], np.tile(colours["Green"], (HEIGHT, WIDTH // 2 - 1, 1)),
                               atol=1e-5)
    frame = st.frame(st.start_time)
    assert frame.tri_material is not None and len(set(frame.tri_material.tolist())) == 2


def test_srgb_decoding_is_the_standard_curve():
    from semantics_cli.io.source_images import srgb_to_linear

    v = np.linspace(0, 1, 256)
    np.testing.assert_allclose(srgb_to_linear(v), srgb_decode(v), rtol=2e-6, atol=1e-7)


def test_textures_and_domes_read_one_image_alike_also_inside_nested_packages(tmp_path):
    """One reader: an 8-bit sRGB PNG read as a texture (sRGB) and as a dome, from disk and from a .usdz member of
    a .usdz member, gives the IEC 61966-2-1 decode of its bytes."""
    from semantics_cli.io.environment import read_environment
    from semantics_cli.io.source_images import probe
    from semantics_cli.io.textures import read_pyramid

    texels = np.random.default_rng(11).integers(0, 256, size=(6, 10, 3), dtype=np.uint8)
    write_texture(tmp_path / "t.png", texels)
    with zipfile.ZipFile(tmp_path / "inner.usdz", "w", zipfile.ZIP_STORED) as zf:
        zf.write(tmp_path / "t.png", "maps/t.png")
    with zipfile.ZipFile(tmp_path / "outer.usdz", "w", zipfile.ZIP_STORED) as zf:
        zf.write(tmp_path / "inner.usdz", "inner.usdz")
    want = srgb_decode(texels / 255.0)
    for key in (str(tmp_path / "t.png"), f"{tmp_path / 'outer.usdz'}[inner.usdz[maps/t.png]]"):
        pyr = read_pyramid(key, "sRGB")
        level0 = pyr.texels[: 6 * 10].reshape(6, 10, 3) * pyr.unit
        np.testing.assert_allclose(level0, want, atol=1 / 65535)
        np.testing.assert_allclose(read_environment(key).pixels, want, rtol=1e-5, atol=1e-7)
    assert probe(f"{tmp_path / 'outer.usdz'}[inner.usdz[maps/none.png]]") is not None


def test_mip_levels_follow_the_pixel_footprint(tmp_path):
    """A 1-texel checker seen at 256 texels across 48 px averages to its mean (no aliasing); magnified, it resolves."""
    checker = ((np.add.outer(np.arange(256), np.arange(256)) % 2) * 255).astype(np.uint8)
    write_texture(tmp_path / "fine.png", np.repeat(checker[..., None], 3, axis=2))
    stage, path = ortho_stage(tmp_path)
    quad = add_quad(stage, "/Far", 0, 0, 1, 1, UNIT_ST)
    bind(quad, textured_material(stage, "/M", "fine.png", space="raw", roughness=1.0))
    stage.Save()
    albedo, _, _ = render_albedo(path, spp=4, filter="gaussian")
    inner = albedo[2:-2, 2:-2]  # (the gaussian filter of border pixels reaches past the quad)
    np.testing.assert_allclose(inner, 0.5, atol=0.02)  # level 0 point samples would read 0 or 1
    # the same texture magnified (st covers 1/64 of it: 4 x 4 texels over the view) shows its texels
    stage, path = ortho_stage(tmp_path, "near.usda")
    quad = add_quad(stage, "/Near", 0, 0, 1, 1, [(0, 0), (4 / 256, 0), (4 / 256, 4 / 256), (0, 4 / 256)])
    bind(quad, textured_material(stage, "/M", "fine.png", space="raw", roughness=1.0))
    stage.Save()
    albedo, _, _ = render_albedo(path, spp=4, filter="box")
    cell = WIDTH // 4
    centres = albedo[cell // 2::cell, cell // 2::cell, 0]
    # st t in [0, 4/256]: the bottom rows of the image (row 252 at the top of the view, an even row: texel 0)
    np.testing.assert_allclose(centres, np.array([[0, 1, 0, 1], [1, 0, 1, 0]] * 2), atol=0.12)


def test_the_texture_cache_stays_inside_its_bound(tmp_path):
    from semantics_cli.io.textures import TextureCache, pyramid_bytes, read_info
    from semantics_cli.model.textures import ImageRequest

    rng = np.random.default_rng(1)
    paths = []
    for i, size in enumerate((256, 128, 128)):
        p = tmp_path / f"t{i}.png"
        write_texture(p, rng.integers(0, 256, size=(size, size, 4), dtype=np.uint8))
        paths.append(str(p))
    full = [pyramid_bytes(read_info(p)) for p in paths]
    assert full[0] == pytest.approx(256 * 256 * 4 * 2 * 4 / 3, rel=0.01)  # float16 RGBA and its mip levels
    budget = full[0] + full[1] // 2  # the three together do not fit
    cache = TextureCache(budget)
    requests = tuple(ImageRequest(p, "raw") for p in paths)
    pyramids, warnings = cache.acquire(requests)
    assert all(p is not None for p in pyramids)
    assert cache.nbytes <= budget
    assert pyramids[0].first_level >= 1 and pyramids[0].full_size == (256, 256)  # the largest lost its finest level
    assert any("do not fit the texture cache" in w and "t0.png" in w for w in warnings)
    # one at a time each fits whole: read once, kept, the least recently used one evicted when needed
    cache = TextureCache(budget)
    (a,), _ = cache.acquire(requests[:1])
    assert a.first_level == 0 and cache.reads == 1
    cache.acquire(requests[:1])
    assert cache.reads == 1  # held: not read again
    cache.acquire(requests[1:2])
    cache.acquire(requests[2:3])
    assert cache.nbytes <= budget and cache.reads == 3
    assert len(cache) == 2  # t0 (least recently used) went to make room
    cache.acquire(requests[2:3])
    assert cache.reads == 3


@pytest.mark.skipif(not __import__("semantics_cli.render.kernels", fromlist=["COMPILED"]).COMPILED,
                    reason="numba is not installed")
def test_compiled_lookups_match_the_numpy_reference(tmp_path):
    from semantics_cli.io.textures import read_pyramid
    from semantics_cli.render import texture_kernels as tk
    from semantics_cli.render.textures import sample_numpy

    rng = np.random.default_rng(11)
    n = 20_000
    s = rng.uniform(-2.5, 3.5, n).astype(np.float32)
    t = rng.uniform(-2.5, 3.5, n).astype(np.float32)
    footprint = (10.0 ** rng.uniform(-4, 0.5, n)).astype(np.float32)
    scale = np.array([0.5, 1.5, 2.0, 1.0], np.float32)
    bias = np.array([0.1, -0.2, 0.0, 0.05], np.float32)
    for channels in (1, 2, 3, 4):
        path = tmp_path / f"c{channels}.png"
        texels = rng.integers(0, 256, size=(37, 53, channels), dtype=np.uint8)
        if channels == 2:  # grey + alpha: written with OpenImageIO itself (the project's PNG writer takes 1, 3, 4)
            import OpenImageIO as oiio

            out = oiio.ImageOutput.create(str(path))
            out.open(str(path), oiio.ImageSpec(53, 37, 2, "uint8"))
            out.write_image(texels)
            out.close()
        else:
            write_texture(path, texels)
        pyr = read_pyramid(str(path), "sRGB")
        for wrap_s, wrap_t in (("repeat", "mirror"), ("clamp", "black"), ("mirror", "repeat")):
            for fp in (None, footprint):
                want = sample_numpy(pyr, s, t, fp, wrap_s, wrap_t, scale, bias)
                got = tk.lookup(pyr.texels, np.float32(pyr.unit), pyr.widths, pyr.heights, pyr.offsets,
                                pyr.first_level, np.float32(max(pyr.full_size)), s, t,
                                fp if fp is not None else np.zeros(0, np.float32), fp is not None,
                                tk.WRAP_CODES[wrap_s], tk.WRAP_CODES[wrap_t], scale, bias)
                close = np.all(np.abs(got - want) < 1e-5, axis=0)
                # a footprint on a level boundary may take the other level (log2's last bit): rare
                assert close.mean() >= (0.999 if fp is not None else 1.0), (channels, wrap_s, wrap_t, close.mean())


def test_scenesem_render_writes_the_textured_subset_albedo(tmp_path):
    """The ``render`` job (pipeline.render) renders what StageScene.frame reads: GeomSubset and texture materials."""
    from semantics_cli.io.exr import read_exr_channels
    from semantics_cli.model.aovs import ALBEDO_CHANNELS
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    write_texture(tmp_path / "tex.png", TEXELS)
    stage, path = ortho_stage(tmp_path)
    mesh = UsdGeom.Mesh.Define(stage, "/Two")
    mesh.CreatePointsAttr([(0, 0, 0), (0.5, 0, 0), (1, 0, 0), (0, 1, 0), (0.5, 1, 0), (1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 4, 3, 1, 2, 5, 4])
    mesh.CreateSubdivisionSchemeAttr("none")
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, "vertex").Set(
        [(0, 0), (0.5, 0), (1, 0), (0, 1), (0.5, 1), (1, 1)])
    plain = UsdShade.Material.Define(stage, "/Plain")
    s = UsdShade.Shader.Define(stage, "/Plain/Surface")
    s.CreateIdAttr("UsdPreviewSurface")
    s.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.1, 0.2, 0.9))
    s.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
    plain.CreateSurfaceOutput().ConnectToSource(s.ConnectableAPI(), "surface")
    bind(mesh, plain)
    subset = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).CreateMaterialBindSubset("right", [1])
    bind(subset, textured_material(stage, "/Tex", "tex.png", space="raw", roughness=1.0))
    stage.Save()
    render_sequence(RenderJobConfig(scene=path, output=str(tmp_path / "r.####.exr"), aovs=("beauty", "albedo"),
                                    spp=16, resolution=(WIDTH, HEIGHT), camera="/Cam", filter="box"))
    (exr,) = tmp_path.glob("r.*.exr")
    albedo = read_exr_channels(exr, ALBEDO_CHANNELS).astype(np.float64)
    left = albedo[:, : WIDTH // 2 - 1]
    np.testing.assert_allclose(left, np.broadcast_to([0.1, 0.2, 0.9], left.shape), atol=1e-3)
    want = pixel_average(lambda x, y: expected_lookup(TEXELS, x, y, decode=False)[..., :3])
    right = albedo[:, WIDTH // 2 + 2:]
    assert np.abs(right - want[:, WIDTH // 2 + 2:]).max() < 0.02


def _grid(stage, path, n, name="st", interpolation="vertex"):
    """An n x n quad grid over [0, 1]^2 on z = 0, USD's default (catmullClark) scheme, st = (x, y)."""
    xs = np.linspace(0.0, 1.0, n + 1)
    pts = [(float(x), float(y), 0.0) for y in xs for x in xs]
    quads = [(j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i)
             for j in range(n) for i in range(n)]
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(pts)
    mesh.CreateFaceVertexCountsAttr([4] * len(quads))
    mesh.CreateFaceVertexIndicesAttr([v for q in quads for v in q])
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(name, Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
    if interpolation == "vertex":
        pv.Set([(p[0], p[1]) for p in pts])
    else:  # indexed faceVarying: one value per point, every corner indexing its point's
        pv.Set([(p[0], p[1]) for p in pts])
        pv.SetIndices([v for q in quads for v in q])
    return mesh


@pytest.mark.parametrize("interpolation", ["vertex", "faceVarying"])
def test_a_subdivision_surface_keeps_its_texture_coordinates(tmp_path, interpolation):
    # a planar grid's limit surface is the plane it spans, and Catmull-Clark reproduces linear functions: the
    # refined st at every limit point is its (x, y), so the albedo is the closed-form lookup of a flat quad
    write_texture(tmp_path / "tex.png", TEXELS)
    stage, path = ortho_stage(tmp_path)
    grid = _grid(stage, "/Grid", 3, "uvset", interpolation)
    bind(grid, textured_material(stage, "/M", "tex.png", varname="uvset", roughness=1.0))
    stage.Save()
    albedo, _, st = render_albedo(path, spp=64)
    frame = st.frame(st.start_time)
    assert frame.subdivision_levels.get("/Grid", 0) >= 1 and frame.triangles.shape[0] > 18  # refined, not the cage

    def lookup(x, y):
        return np.clip(expected_lookup(TEXELS, x, y, ("repeat", "repeat"))[..., :3], 0.0, 1.0)

    expected = pixel_average(lookup)
    err = np.abs(albedo - expected)
    assert err.max() < 5e-3, err.max()
    assert np.median(err) < 3e-4, float(np.median(err))
    assert expected.std() > 0.05


def test_geomsubsets_of_a_subdivision_surface_bind_their_own_materials(tmp_path):
    stage, path = ortho_stage(tmp_path)
    mesh = UsdGeom.Mesh.Define(stage, "/Two")  # two quads, USD's default scheme: refined to the limit
    mesh.CreatePointsAttr([(0, 0, 0), (0.5, 0, 0), (1, 0, 0), (0, 1, 0), (0.5, 1, 0), (1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4, 4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 4, 3, 1, 2, 5, 4])
    colours = {"Blue": (0.1, 0.2, 0.9), "Green": (0.1, 0.8, 0.2)}
    mats = {}
    for name, colour in colours.items():
        m = UsdShade.Material.Define(stage, f"/Looks/{name}")
        s = UsdShade.Shader.Define(stage, f"/Looks/{name}/Surface")
        s.CreateIdAttr("UsdPreviewSurface")
        s.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*colour))
        s.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)
        m.CreateSurfaceOutput().ConnectToSource(s.ConnectableAPI(), "surface")
        mats[name] = m
    bind(mesh, mats["Blue"])
    subset = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).CreateMaterialBindSubset("right", [1])
    UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(mats["Green"])
    stage.Save()
    albedo, _, st = render_albedo(path, spp=4)
    assert st.frame(st.start_time).subdivision_levels.get("/Two", 0) >= 1
    np.testing.assert_allclose(albedo[:, : WIDTH // 2 - 1], np.tile(colours["Blue"], (HEIGHT, WIDTH // 2 - 1, 1)),
                               atol=1e-5)
    np.testing.assert_allclose(albedo[:, WIDTH // 2 + 1:], np.tile(colours["Green"], (HEIGHT, WIDTH // 2 - 1, 1)),
                               atol=1e-5)
