"""What textured shading skips without changing a value: channels a lookup reads the same without, hits whose
material values the caller does not read.

Expected lookups come from the UsdPreviewSurface specification (``tests/texture_helpers.expected_lookup``) of the
8-bit texels the test writes; the skipped work is compared with the full evaluation of the same hits.
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, UsdShade

from semantics_cli.render import RenderConfig
from semantics_cli.render.surface import interact
from semantics_cli.usd.stage import StageScene
from tests.texture_helpers import (
    add_quad,
    bind,
    expected_lookup,
    ortho_stage,
    textured_material,
    write_texture,
)

F32 = np.float32
UNIT_ST = [(0, 0), (1, 0), (1, 1), (0, 1)]


def _write(path, texels):
    """An 8-bit image of (h, w, c) texels (2 channels through OpenImageIO: the project's PNG writer takes 1, 3, 4)."""
    if texels.shape[2] == 2:
        import OpenImageIO as oiio

        out = oiio.ImageOutput.create(str(path))
        out.open(str(path), oiio.ImageSpec(texels.shape[1], texels.shape[0], 2, "uint8"))
        out.write_image(np.ascontiguousarray(texels))
        out.close()
    else:
        write_texture(path, texels)


def test_grey_and_opaque_images_are_held_with_fewer_channels_and_read_the_same(tmp_path):
    """A grey image saved as RGB(A) is held as grey, an alpha of 255 everywhere is dropped; the bytes shrink by the
    channels dropped, and every lookup (numpy and compiled, at every level) is the specification's value of the
    file as written."""
    from semantics_cli.io.source_images import read_info
    from semantics_cli.io.textures import pyramid_bytes, read_pyramid
    from semantics_cli.render import kernels
    from semantics_cli.render import texture_kernels as tk
    from semantics_cli.render.textures import sample_numpy

    rng = np.random.default_rng(3)
    h, w = 24, 40
    grey = rng.integers(0, 256, size=(h, w, 1), dtype=np.uint8)
    colour = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    alpha = rng.integers(0, 256, size=(h, w, 1), dtype=np.uint8)
    opaque = np.full((h, w, 1), 255, dtype=np.uint8)
    cases = {  # name: (texels as written, channels held)
        "grey as RGB": (np.repeat(grey, 3, axis=2), 1),
        "grey as RGBA, opaque": (np.concatenate([np.repeat(grey, 3, axis=2), opaque], axis=2), 1),
        "grey as RGBA, with alpha": (np.concatenate([np.repeat(grey, 3, axis=2), alpha], axis=2), 2),
        "colour RGBA, opaque": (np.concatenate([colour, opaque], axis=2), 3),
        "grey + opaque alpha": (np.concatenate([grey, opaque], axis=2), 1),
        "colour RGB": (colour, 3),
        "one equal pair only": (np.concatenate([grey, grey, alpha], axis=2), 3),
    }
    n = 4000
    s = rng.uniform(-1.5, 2.5, n)
    t = rng.uniform(-1.5, 2.5, n)
    for name, (texels, held) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_').replace(',', '')}.png"
        _write(path, texels)
        for space in ("raw", "sRGB"):
            pyr = read_pyramid(str(path), space)
            assert pyr.channels == held, (name, space)
            info = read_info(str(path))
            assert pyr.nbytes * texels.shape[2] == pyramid_bytes(info) * held, name  # the header's bound, cut
            want = expected_lookup(texels, s, t, ("repeat", "mirror"), decode=space == "sRGB").T
            got = sample_numpy(pyr, s.astype(F32), t.astype(F32), None, "repeat", "mirror", (1, 1, 1, 1),
                               (0, 0, 0, 0))
            np.testing.assert_allclose(got, want, atol=2e-5, err_msg=f"{name} {space}")
            if not kernels.ACTIVE:
                continue
            fp = (10.0 ** rng.uniform(-3, 0.5, n)).astype(F32)  # every level of the pyramid
            for footprint in (None, fp):
                ref = sample_numpy(pyr, s.astype(F32), t.astype(F32), footprint, "repeat", "mirror",
                                   (1, 1, 1, 1), (0, 0, 0, 0))
                has = footprint is not None
                comp = tk.lookup(pyr.texels, F32(pyr.unit), pyr.widths, pyr.heights, pyr.offsets, pyr.first_level,
                                 F32(max(pyr.full_size)), s.astype(F32), t.astype(F32),
                                 footprint if has else np.zeros(0, F32), has, tk.WRAP_CODES["repeat"],
                                 tk.WRAP_CODES["mirror"], np.ones(4, F32), np.zeros(4, F32))
                close = np.all(np.abs(comp - ref) < 1e-6, axis=0)
                # a footprint on a level boundary may take the other level (log2's last bit): rare
                assert close.mean() >= (0.999 if has else 1.0), (name, space, close.mean())


def _shading_stage(tmp_path):
    """Three quads: roughness + normal map (M0), a colour map (M1), a constant material (M2)."""
    rng = np.random.default_rng(9)
    write_texture(tmp_path / "rough.png", np.repeat(rng.integers(0, 256, (8, 8, 1), dtype=np.uint8), 3, axis=2))
    normal = np.stack([rng.uniform(-0.4, 0.4, (8, 8)), rng.uniform(-0.4, 0.4, (8, 8))], axis=-1)
    normal = np.concatenate([normal, np.sqrt(1 - (normal ** 2).sum(-1, keepdims=True))], axis=-1)
    write_texture(tmp_path / "normal.png", np.round((normal * 0.5 + 0.5) * 255).astype(np.uint8))
    write_texture(tmp_path / "colour.png", rng.integers(0, 256, (8, 8, 3), dtype=np.uint8))
    stage, path = ortho_stage(tmp_path)
    q0 = add_quad(stage, "/Q0", 0, 0, 1, 0.33, UNIT_ST)
    m0 = textured_material(stage, "/M0", "rough.png", space="raw", output="r", target="roughness", ior=1.5)
    surf = UsdShade.Shader(stage.GetPrimAtPath("/M0/Surface"))
    tex = UsdShade.Shader.Define(stage, "/M0/Normal")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("normal.png")
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set((2, 2, 2, 1))
    tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set((-1, -1, -1, 0))
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
        UsdShade.Shader(stage.GetPrimAtPath("/M0/Tex")).GetInput("st").GetConnectedSources()[0][0].source,
        "result")
    surf.CreateInput("normal", Sdf.ValueTypeNames.Normal3f).ConnectToSource(
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3))
    bind(q0, m0)
    bind(add_quad(stage, "/Q1", 0, 0.33, 1, 0.66, UNIT_ST), textured_material(stage, "/M1", "colour.png"))
    bind(add_quad(stage, "/Q2", 0, 0.66, 1, 1, UNIT_ST), textured_material(stage, "/M2", "missing.png"))
    stage.Save()
    return path


@pytest.mark.parametrize("compiled", [True, False])
def test_evaluate_skips_the_hits_not_read_and_gives_the_others_their_full_values(tmp_path, monkeypatch, compiled):
    """``SurfaceShading.evaluate(read=...)`` (what the caustic light paths ask: glass and hits after glass): the
    hits read get the columns and normals of the full evaluation, bit for bit; the others index their material's
    row and keep their normal."""
    from semantics_cli.render import kernels, make_accelerator
    from semantics_cli.render.wavefront import FrameContext

    if compiled and not kernels.COMPILED:
        pytest.skip("numba is not installed")
    monkeypatch.setattr(kernels, "ACTIVE", compiled)
    st = StageScene.open(_shading_stage(tmp_path))
    frame = st.frame(st.start_time)
    cam = st.camera("/Cam", st.start_time, 16, 16)
    ctx = FrameContext(frame, cam, RenderConfig(spp=1, workers=1), make_accelerator(frame))
    assert ctx.shading is not None
    rng = np.random.default_rng(4)
    n = 600
    prim = rng.integers(0, frame.triangles.shape[0], n)
    u = rng.uniform(0, 0.5, n).astype(F32)
    v = rng.uniform(0, 0.5, n).astype(F32)
    mat = np.take(ctx.tri_material, prim)
    d = np.tile([[0.0], [0.0], [-1.0]], n).astype(F32)
    si = interact(ctx.table, prim, u, v, np.take(ctx.table.ng, prim, axis=1), np.take(ctx.table.tri_object, prim),
                  d)
    width = (10.0 ** rng.uniform(-4, -1, n)).astype(F32)
    for w in (None, width):
        full, cols, si_full = ctx.shading.evaluate(mat, prim, u, v, si, w)
        read = rng.random(n) < 0.4
        part, cols_part, si_part = ctx.shading.evaluate(mat, prim, u, v, si, w, read)
        r = np.flatnonzero(read)
        assert not np.array_equal(si_full.ns, si.ns)  # the normal map bends something
        for name in ("diffuse", "f0", "emission"):
            np.testing.assert_array_equal(np.take(getattr(part, name), cols_part[r], axis=1),
                                          np.take(getattr(full, name), cols[r], axis=1))
        for name in ("alpha", "ior", "coat", "coat_alpha", "kind"):
            np.testing.assert_array_equal(np.take(getattr(part, name), cols_part[r]),
                                          np.take(getattr(full, name), cols[r]))
        np.testing.assert_array_equal(si_part.ns[:, r], si_full.ns[:, r])
        rest = np.flatnonzero(~read)
        np.testing.assert_array_equal(cols_part[rest], mat[rest])  # their material rows
        np.testing.assert_array_equal(si_part.ns[:, rest], si.ns[:, rest])
        np.testing.assert_array_equal(np.take(part.kind, cols_part), np.take(full.kind, cols))


@pytest.mark.skipif(not __import__("semantics_cli.render.kernels", fromlist=["COMPILED"]).COMPILED,
                    reason="numba is not installed")
def test_compiled_evaluation_equals_the_numpy_reference(tmp_path, monkeypatch):
    """``SurfaceShading.evaluate`` with the compiled lookups, grouped reads, derivation and normal bending against
    the numpy path on the same hits (some of connected materials, some not; with and without ray-cone footprints):
    the same BSDF columns and shading normals to float rounding."""
    from semantics_cli.render import kernels, make_accelerator
    from semantics_cli.render.wavefront import FrameContext

    st = StageScene.open(_shading_stage(tmp_path))
    frame = st.frame(st.start_time)
    cam = st.camera("/Cam", st.start_time, 16, 16)
    rng = np.random.default_rng(8)
    n = 900
    prim = rng.integers(0, frame.triangles.shape[0], n)
    u = rng.uniform(0, 0.5, n).astype(F32)
    v = rng.uniform(0, 0.5, n).astype(F32)
    width = (10.0 ** rng.uniform(-4, -0.5, n)).astype(F32)
    got = {}
    for on in (False, True):
        monkeypatch.setattr(kernels, "ACTIVE", on)
        ctx = FrameContext(frame, cam, RenderConfig(spp=1, workers=1), make_accelerator(frame))
        mat = np.take(ctx.tri_material, prim)
        d = np.tile([[0.0], [0.0], [-1.0]], n).astype(F32)
        si = interact(ctx.table, prim, u, v, np.take(ctx.table.ng, prim, axis=1),
                      np.take(ctx.table.tri_object, prim), d)
        for w in (None, width):
            table, cols, si_out = ctx.shading.evaluate(mat, prim, u, v, si, w)
            got[on, w is None] = (table, cols, si_out.ns)
    for plain in (True, False):
        (t0, c0, ns0), (t1, c1, ns1) = got[False, plain], got[True, plain]
        np.testing.assert_array_equal(np.take(t0.kind, c0), np.take(t1.kind, c1))
        for name in ("diffuse", "f0", "emission"):
            np.testing.assert_allclose(np.take(getattr(t1, name), c1, axis=1), np.take(getattr(t0, name), c0, axis=1),
                                       atol=1e-6, err_msg=name)
        for name in ("alpha", "ior", "coat", "coat_alpha"):
            np.testing.assert_allclose(np.take(getattr(t1, name), c1), np.take(getattr(t0, name), c0), atol=1e-6,
                                       err_msg=name)
        # a footprint on a mip-level boundary may take the other level (log2's last bit): rare
        close = np.all(np.abs(ns1 - ns0) < 1e-5, axis=0)
        assert close.mean() >= (1.0 if plain else 0.99), close.mean()
