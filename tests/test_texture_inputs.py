"""Every connectable UsdPreviewSurface input driven by a texture: what the BSDF, the albedo, the emission and the
shading normal become, against closed forms; the clearcoat lobe; occlusion / displacement named once."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdLux, UsdShade

from semantics_cli.render import RenderConfig, render_frame
from semantics_cli.render.bsdf import ALPHA_MIN, GlossyLobes
from semantics_cli.usd.shading import read_materials
from semantics_cli.usd.stage import StageScene
from tests.conftest import needs_corpus
from tests.texture_helpers import (
    HEIGHT,
    WIDTH,
    add_quad,
    bind,
    expected_lookup,
    ortho_stage,
    pixel_average,
    render_albedo,
    textured_material,
    write_texture,
)
from tests.usd_helpers import CORPUS

UNIT_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]
F32 = np.float32


def _columns(tmp_path, values):
    """An 8-bit raw texture of vertical stripes (one column per value, every row alike); its texels (h, w, 3)."""
    tex = np.repeat(np.asarray(values, dtype=np.uint8)[None, :, None], 2, axis=0).repeat(3, axis=2)
    write_texture(tmp_path / "stripes.png", tex)
    return tex


def _red(tex):
    """The raw stripe texture's red channel as the box-filtered AOV sees it at each pixel: (h, w) in [0, 1]."""
    return pixel_average(lambda x, y: expected_lookup(tex, x, np.zeros_like(x) + 0.5, decode=False)[..., 0])


def test_metallic_and_ior_textures_change_f0_in_the_albedo(tmp_path):
    m = _red(_columns(tmp_path, [0, 128, 255]))[..., None]
    stage, path = ortho_stage(tmp_path)
    left = add_quad(stage, "/Metal", 0, 0, 1, 0.5, [(0, 0), (1, 0), (1, 1), (0, 1)])
    right = add_quad(stage, "/Ior", 0, 0.5, 1, 1, [(0, 0), (1, 0), (1, 1), (0, 1)])
    metal = textured_material(stage, "/MMetal", "stripes.png", space="raw", output="r", target="metallic", ior=1.5)
    metal.GetPrim().GetChild("Surface")
    UsdShade.Shader(stage.GetPrimAtPath("/MMetal/Surface")).CreateInput(
        "diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.5, 0.3, 0.1))
    ior = textured_material(stage, "/MIor", "stripes.png", space="raw", output="r", target="ior")
    UsdShade.Shader(stage.GetPrimAtPath("/MIor/Tex")).CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(
        Gf.Vec4f(2.0, 2.0, 2.0, 1.0))
    UsdShade.Shader(stage.GetPrimAtPath("/MIor/Tex")).CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(
        Gf.Vec4f(1.0, 1.0, 1.0, 0.0))
    bind(left, metal)
    bind(right, ior)
    stage.Save()
    albedo, _, _ = render_albedo(path, spp=64)
    base = np.array([0.5, 0.3, 0.1])
    bottom, top = slice(HEIGHT // 2 + 1, HEIGHT), slice(0, HEIGHT // 2 - 1)
    # metallic workflow: F0 = lerp(0.04, base, m), diffuse = (1 - m) base; albedo = diffuse + F0 (clipped)
    want = np.minimum((1 - m) * base + (1 - m) * 0.04 + m * base, 1.0)
    np.testing.assert_allclose(albedo[bottom], want[bottom], atol=3e-3)
    eta = 1.0 + 2.0 * m  # the texture's scale 2 and bias 1
    f0 = ((eta - 1) / (eta + 1)) ** 2
    np.testing.assert_allclose(albedo[top], np.broadcast_to(np.minimum(0.18 + f0, 1.0), want.shape)[top], atol=3e-3)


def test_emissive_texture_is_the_radiance_seen(tmp_path):
    e = _red(_columns(tmp_path, [10, 90, 250]))[..., None]
    stage, path = ortho_stage(tmp_path)
    quad = add_quad(stage, "/Glow", 0, 0, 1, 1, UNIT_ST)
    bind(quad, textured_material(stage, "/M", "stripes.png", space="raw", target="emissiveColor"))
    UsdShade.Shader(stage.GetPrimAtPath("/M/Surface")).CreateInput(
        "diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
    dome = UsdLux.DomeLight.Define(stage, "/Dark")
    dome.CreateIntensityAttr(0.0)
    stage.Save()
    st = StageScene.open(path)
    frame = st.frame(st.start_time)
    from semantics_cli.usd.shading import read_lights

    frame.lights = read_lights(st.stage, st.start_time)[0]
    cam = st.camera("/Cam", st.start_time, WIDTH, HEIGHT)
    beauty = render_frame(frame, cam, RenderConfig(aovs=frozenset({"beauty"}), spp=64, max_depth=2,
                                                   filter="box", workers=1)).beauty
    np.testing.assert_allclose(beauty[..., :3], np.broadcast_to(e, beauty[..., :3].shape), atol=3e-3)


def test_roughness_specular_and_clearcoat_textures_reach_the_per_hit_bsdf(tmp_path):
    from semantics_cli.render import make_accelerator
    from semantics_cli.render.wavefront import FrameContext

    values = _columns(tmp_path, [32, 128, 224])[0, :, 0] / 255.0
    stage, path = ortho_stage(tmp_path)
    quads = {}
    for i, target in enumerate(("roughness", "specularColor", "clearcoat", "clearcoatRoughness")):
        quads[target] = add_quad(stage, f"/Q{i}", 0, i * 0.25, 1, (i + 1) * 0.25, UNIT_ST)
        mat = textured_material(stage, f"/M{i}", "stripes.png", space="raw",
                                output="rgb" if target == "specularColor" else "r", target=target, ior=1.5)
        if target == "specularColor":
            UsdShade.Shader(stage.GetPrimAtPath(f"/M{i}/Surface")).CreateInput(
                "useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
        if target == "clearcoatRoughness":
            UsdShade.Shader(stage.GetPrimAtPath(f"/M{i}/Surface")).CreateInput(
                "clearcoat", Sdf.ValueTypeNames.Float).Set(1.0)
        bind(quads[target], mat)
    stage.Save()
    st = StageScene.open(path)
    frame = st.frame(st.start_time)
    cam = st.camera("/Cam", st.start_time, WIDTH, HEIGHT)
    ctx = FrameContext(frame, cam, RenderConfig(spp=1, workers=1), make_accelerator(frame))
    assert ctx.shading is not None
    rows = [int(r) for r in ctx.object_material]
    prim = np.concatenate([np.flatnonzero(frame.tri_object == k)[:1] for k in range(4)]).repeat(3)
    # barycentrics of the stripe centres on each quad's first triangle (0, 1, 2): s = u + v, t = v
    s = np.tile((np.arange(3) + 0.5) / 3, 4)
    v = np.full(12, 0.05)
    u = s - v
    mat = np.array([rows[k] for k in range(4)]).repeat(3)
    from semantics_cli.render.surface import interact

    si = interact(ctx.table, prim, u.astype(F32), v.astype(F32), np.take(ctx.table.ng, prim, axis=1),
                  np.take(ctx.table.tri_object, prim), np.tile([[0.0], [0.0], [-1.0]], 12).astype(F32))
    table, cols, _ = ctx.shading.evaluate(mat, prim, u.astype(F32), v.astype(F32), si)
    np.testing.assert_array_equal(cols, np.arange(12))
    r = np.tile(values, 4)
    np.testing.assert_allclose(table.alpha[:3], np.maximum(values ** 2, ALPHA_MIN), rtol=2e-3)
    np.testing.assert_allclose(table.f0[:, 3:6], np.tile(values, (3, 1)), atol=2e-3)  # specular workflow F0
    np.testing.assert_allclose(table.coat[6:9], values, atol=2e-3)
    np.testing.assert_allclose(table.coat[9:], 1.0)
    np.testing.assert_allclose(table.coat_alpha[9:], np.maximum(r[9:] ** 2, ALPHA_MIN), rtol=2e-3)


def _tilted_normal_map(tmp_path, x, y):
    """A raw 8-bit normal map of one tangent-space normal (x, y, sqrt(1 - x^2 - y^2)), stored as n * 0.5 + 0.5."""
    n = np.array([x, y, np.sqrt(1 - x * x - y * y)])
    texel = np.round((n * 0.5 + 0.5) * 255).astype(np.uint8)
    write_texture(tmp_path / "normal.png", np.tile(texel, (2, 2, 1)))
    return (texel / 255.0) * 2 - 1


@pytest.mark.parametrize("flip_s", [False, True])
def test_normal_map_bends_the_shading_normal_along_the_st_tangents(tmp_path, flip_s):
    n_ts = _tilted_normal_map(tmp_path, 0.5, -0.3)
    stage, path = ortho_stage(tmp_path)
    st = [(1 - a, b) if flip_s else (a, b) for a, b in UNIT_ST]
    quad = add_quad(stage, "/Bumpy", 0, 0, 1, 1, st)
    bind(quad, textured_material(stage, "/M", "normal.png", space="raw", target="normal",
                                 scale=(2, 2, 2, 1), bias=(-1, -1, -1, 0)))
    stage.Save()
    _, result, _ = render_albedo(path, spp=1, aovs=("normal",))
    # st aligned with world x (or -x when s is flipped) and y on the z = 0 plane facing the camera (+z)
    t_world = np.array([-1.0, 0, 0]) if flip_s else np.array([1.0, 0, 0])
    want = t_world * n_ts[0] + np.array([0, 1.0, 0]) * n_ts[1] + np.array([0, 0, 1.0]) * n_ts[2]
    want /= np.linalg.norm(want)
    got = result.normal.reshape(-1, 3)
    np.testing.assert_allclose(got, np.tile(want, (got.shape[0], 1)), atol=1e-3)  # texels stored as float16


def test_clearcoat_lobe_is_consistent_and_reflects_fresnel_at_normal_incidence():
    rng = np.random.default_rng(3)
    n = 200_000
    wo = np.tile(np.array([[0.3], [0.1], [0.0]], dtype=F32), (1, n))
    wo[2] = np.sqrt(1 - wo[0] ** 2 - wo[1] ** 2)
    diffuse = np.full((3, n), 0.4, F32)
    f0 = np.full((3, n), 0.04, F32)
    alpha = np.full(n, 0.3, F32)
    coat = np.full(n, 0.7, F32)
    lobes = GlossyLobes(wo, diffuse, f0, alpha, coat, np.full(n, 0.05, F32))
    u = rng.random((3, n)).astype(F32)
    wi, f_cos, pdf = lobes.sample(u[0], u[1], u[2])
    f_eval, pdf_eval = lobes.eval(wi)
    np.testing.assert_allclose(pdf, pdf_eval, rtol=1e-5)
    np.testing.assert_allclose(f_cos, f_eval, rtol=1e-5)
    # the importance-sampled reflectance equals the uniform-hemisphere estimate of the same integral
    good = pdf > 0
    importance = np.where(good, f_cos / np.where(good, pdf, 1), 0).mean(axis=1)
    z = rng.random(n).astype(F32)
    phi = rng.random(n).astype(F32) * F32(2 * np.pi)
    r = np.sqrt(1 - z * z)
    uniform_wi = np.stack([r * np.cos(phi), r * np.sin(phi), z]).astype(F32)
    uniform = (lobes.eval(uniform_wi)[0] * F32(2 * np.pi)).mean(axis=1)
    np.testing.assert_allclose(importance, uniform, rtol=0.02)
    # a smooth coat over a black base, seen head on, reflects Schlick's F0 = 0.04 times its weight
    head_on = np.tile(np.array([[0.0], [0.0], [1.0]], dtype=F32), (1, n))
    black = GlossyLobes(head_on, np.zeros((3, n), F32), np.zeros((3, n), F32), alpha, np.ones(n, F32),
                        np.full(n, ALPHA_MIN, F32))
    wi, f_cos, pdf = black.sample(u[0], u[1], u[2])
    good = pdf > 0
    reflectance = np.where(good, f_cos / np.where(good, pdf, 1), 0).mean(axis=1)
    np.testing.assert_allclose(reflectance, 0.04, rtol=0.02)


def test_occlusion_and_displacement_are_named_in_one_warning(tmp_path):
    stage, _ = ortho_stage(tmp_path)
    for name in ("A", "B"):
        mat = UsdShade.Material.Define(stage, f"/{name}")
        s = UsdShade.Shader.Define(stage, f"/{name}/Surface")
        s.CreateIdAttr("UsdPreviewSurface")
        s.CreateInput("occlusion", Sdf.ValueTypeNames.Float).Set(0.5)
        s.CreateInput("displacement", Sdf.ValueTypeNames.Float).Set(0.1)
        mat.CreateSurfaceOutput().ConnectToSource(s.ConnectableAPI(), "surface")
    warnings: list[str] = []
    read_materials(stage, ["/A", "/B"], 0.0, warnings)
    named = [w for w in warnings if "occlusion" in w]
    assert len(named) == 1 and "displacement" in named[0] and "/A and /B: " in named[0]


@needs_corpus
def test_the_three_normal_map_conventions_of_usd_wg_agree():
    """NormalsTextureBiasAndScale: three cubes, three normal-map encodings with matching scale and bias: the same
    shading normals at the same points of each cube (the asset's claim), and bent ones (the R's relief)."""
    from semantics_cli.render import make_accelerator
    from semantics_cli.render.surface import interact
    from semantics_cli.render.wavefront import FrameContext

    asset = CORPUS / "usdwg_texture_tests" / "NormalsTextureBiasAndScale" / "NormalsTextureBiasAndScale.usda"
    st = StageScene.open(asset)
    t = st.start_time
    frame = st.frame(t)
    cam = st.camera(st.cameras()[0], t, 64, 64)
    ctx = FrameContext(frame, cam, RenderConfig(spp=1, workers=1), make_accelerator(frame))
    rng = np.random.default_rng(5)
    normals = []
    count = int(np.count_nonzero(frame.tri_object == 0)) * 64
    a, b = rng.random(count), rng.random(count)
    flip = a + b > 1  # uniform points in each triangle, the same on every cube
    u = np.where(flip, 1 - a, a).astype(F32)
    v = np.where(flip, 1 - b, b).astype(F32)
    for k in range(3):  # the three cubes, same topology
        prim = np.repeat(np.flatnonzero(frame.tri_object == k), 64)
        ng = np.take(ctx.table.ng, prim, axis=1)
        si = interact(ctx.table, prim, u, v, ng, np.take(ctx.table.tri_object, prim), -ng)
        _, _, mapped = ctx.shading.evaluate(np.take(ctx.tri_material, prim), prim, u, v, si)
        normals.append(mapped.ns)
    for other in normals[1:]:
        diff = np.linalg.norm(normals[0] - other, axis=0)
        assert np.median(diff) < 0.01 and np.mean(diff < 0.05) > 0.97, (np.median(diff), np.mean(diff < 0.05))
    bent = np.linalg.norm(normals[0] - np.take(ctx.table.ng, np.repeat(np.flatnonzero(frame.tri_object == 0), 64),
                                               axis=1), axis=0)
    assert np.mean(bent > 0.1) > 0.05
