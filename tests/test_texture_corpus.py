"""Textured assets of the shared corpus (usd-wg's texture suites, the car kit, the USDZ roughness test): what each
asset itself says should hold. Skipped without ../shared (``needs_corpus``)."""

from __future__ import annotations

import numpy as np

from semantics_cli.render import RenderConfig, make_accelerator, render_frame
from semantics_cli.render.surface import interact
from semantics_cli.render.testscenes import look_at_camera
from semantics_cli.render.wavefront import FrameContext
from semantics_cli.usd.stage import StageScene
from tests.conftest import needs_corpus
from tests.usd_helpers import CORPUS

F32 = np.float32


def _context(st):
    frame = st.frame(st.start_time)
    cam = look_at_camera((0, 0, 10), (0, 0, 0), (0, 1, 0), width=8, height=8)
    return frame, FrameContext(frame, cam, RenderConfig(spp=1, workers=1), make_accelerator(frame))


def _evaluate(frame, ctx, objects, per_triangle=16, seed=0):
    """The per-hit BSDF table at random points of every front-facing triangle of ``objects``."""
    rng = np.random.default_rng(seed)
    prim = np.repeat(np.flatnonzero(np.isin(frame.tri_object, objects)), per_triangle)
    a, b = rng.random(prim.shape[0]), rng.random(prim.shape[0])
    flip = a + b > 1
    u = np.where(flip, 1 - a, a).astype(F32)
    v = np.where(flip, 1 - b, b).astype(F32)
    ng = np.take(ctx.table.ng, prim, axis=1)
    si = interact(ctx.table, prim, u, v, ng, np.take(ctx.table.tri_object, prim), -ng)
    table, cols, _ = ctx.shading.evaluate(np.take(ctx.tri_material, prim), prim, u, v, si)
    return table, cols, prim


@needs_corpus
def test_roughness_test_textured_halves_match_their_constant_halves():
    """RoughnessTest: roughness 0, 0.33, 0.66 from a texture channel on the left, as constants on the right.

    The texture holds sRGB-encoded roughness (0, 0.6, 0.83 in r, g, b); rows 0 and 0.66 read it with
    sourceColorSpace sRGB and match their constants; row 0.33 authors ``raw``, which keeps 0.6 as it is.
    """
    st = StageScene.open(CORPUS / "usdwg_usdz" / "RoughnessTest" / "RoughnessTest.usdz")
    frame, ctx = _context(st)
    paths = [m.path for m in frame.materials]
    for level, raw in (("000", None), ("033", 0.6), ("066", None)):  # the three rows
        tex = paths.index(f"/Roughness/Materials/Tex{level}")
        const = frame.materials[paths.index(f"/Roughness/Materials/Const{level}")]
        objects = np.flatnonzero(frame.material_index == tex)
        assert objects.size
        table, cols, _ = _evaluate(frame, ctx, objects)
        want = max((raw if raw is not None else const.roughness) ** 2, 2e-3)
        np.testing.assert_allclose(np.median(table.alpha[cols]), want, rtol=0.05, atol=2e-3)
    assert not [w for w in st.warnings if "texture" in w]


@needs_corpus
def test_car_kit_subset_materials_show_their_colour_textures():
    """MiniCarKit: every GeomSubset binds a material whose diffuseColor is a 32x32 single-colour JPEG."""
    import OpenImageIO as oiio

    from semantics_cli.io.source_images import srgb_to_linear

    st = StageScene.open(CORPUS / "usdwg_MiniCarKit" / "USD_Mini_Car_Kit" / "assets" / "vehicles"
                         / "vehicleVariants.usda")
    frame, ctx = _context(st)
    assert frame.tri_material is not None
    rows = np.unique(frame.tri_material)
    assert rows.size >= 5
    for row in rows.tolist():  # the materials the subsets bind
        material = frame.materials[row]
        (conn,) = [c for c in material.connections if c.input == "diffuse_color"]
        texel = np.asarray(oiio.ImageBuf(conn.node.image.key).get_pixels(oiio.FLOAT))[..., :3].reshape(-1, 3)
        want = srgb_to_linear(texel.mean(axis=0))  # 8-bit RGB, sourceColorSpace auto: sRGB
        tris = np.flatnonzero(frame.tri_material == row)
        table, cols, prim = _evaluate(frame, ctx, np.unique(frame.tri_object[tris]), per_triangle=2)
        sel = np.take(ctx.tri_material, prim) == row
        got = np.median(table.diffuse[:, cols[sel]], axis=1)
        np.testing.assert_allclose(got, want, atol=3e-3)
    assert not [w for w in st.warnings if "texture" in w or "missing" in w]


@needs_corpus
def test_texture_coordinate_test_quadrants_show_their_scaled_template():
    """TextureCoordinateTest: four quads, one white template texture each scaled to a colour (+ F0 0.04)."""
    st = StageScene.open(CORPUS / "usdwg_texture_tests" / "TextureCoordinateTest" / "TextureCoordinateTest.usda")
    frame = st.frame(st.start_time)
    cam = look_at_camera((0, 0, 4.5), (0, 0, 0), (0, 1, 0), width=96, height=96)
    result = render_frame(frame, cam, RenderConfig(aovs=frozenset({"beauty", "albedo", "object_id"}), spp=4,
                                                   max_depth=1, workers=1))
    for name in ("TopLeft", "TopRight", "BottomLeft", "BottomRight"):  # the four quads
        k = next(i for i, p in enumerate(st.objects) if f"/{name}Obj/" in p)
        pixels = result.albedo[result.object_id == k]
        assert pixels.shape[0] > 100
        mat = frame.materials[frame.material_index[k]]
        (conn,) = mat.connections
        # the template is mostly white: the median pixel is the scale (the albedo adds F0 = 0.04 at ior 1.5)
        np.testing.assert_allclose(np.median(pixels, axis=0), np.minimum(np.asarray(conn.node.scale[:3]) + 0.04, 1),
                                   atol=0.02)


@needs_corpus
def test_texture_file_formats_read_and_cut_their_letters():
    """TextureFileFormatTests: every format reads (no fallback) and the opacity planes show the background
    through their transparent letters."""
    st = StageScene.open(CORPUS / "usdwg_texture_tests" / "TextureFileFormatTests" / "all_files.usda")
    frame = st.frame(st.start_time)
    assert not [w for w in st.warnings if "texture" in w]
    blends = [i for i, m in enumerate(frame.materials) if m.presence == "blend"]
    assert len(blends) == 8
    accel = make_accelerator(frame)
    assert accel.presence is not None
    # opacity at every point of the opacity planes: mostly 1, the letters' pixels below 0.5
    objects = np.flatnonzero(np.isin(frame.material_index, blends))
    prim = np.repeat(np.flatnonzero(np.isin(frame.tri_object, objects)), 4000)
    rng = np.random.default_rng(2)
    a, b = rng.random(prim.shape[0]), rng.random(prim.shape[0])
    flip = a + b > 1
    opacity = accel.presence.opacity(prim, np.where(flip, 1 - a, a).astype(F32), np.where(flip, 1 - b, b).astype(F32))
    assert 0.9 < float(np.mean(opacity > 0.5)) < 0.999
