"""The fused bounce on textured frames (``render/fused_shading*.py``) against the wavefront, pixel for pixel.

The scenes of ``tests/test_render_fused.py`` with their materials' inputs connected: an sRGB colour map
(repeat wrap, a rotated and scaled UV transform), a raw roughness map (mirror), a raw tangent-space normal map
(scale 2, bias -1; clamp), a metallic map (black wrap) on the metallic-workflow sphere, a specular colour map
and a roughness map read together (same coordinates and wrap: one lookup's texel rows) on a specular-workflow
sphere, a primvar reader (a per-vertex colour authored on some objects only: the others
read its fallback), an emissive map, an ior map on glass. The images are real 8-bit PNG files written through
``semantics_cli.io.images`` and read back by the texture cache. Each frame is rendered by the numpy reference,
the compiled wavefront stages (whose ``texturing`` stage is ``SurfaceShading.evaluate``) and the fused bounce.

Measured: the fused bounce agrees with the compiled wavefront bit for bit on every frame below (beauty,
albedo, ray counts: not one pixel differs), except where the frame traces caustic light paths: their compiled
loop (``light_path_kernels``, the connected inputs read at glass and after it) agrees with the wavefront's
numpy one to float32 rounding (measured on the glass frame under area lights: the same ray counts, 2 % of
the pixels at most 1.2e-7 apart; allowed as in ``tests/test_render_fused.py``); against numpy as the
untextured frames do (``_agree_with_reference``: at most 1 % of the pixels beyond 1e-4 of the peak; measured
0-0.25 %, the means within 1.6e-5, the mip level's log2 and the sin/cos warps differing by an ulp).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from semantics_cli.io.images import write_png
from semantics_cli.io.textures import ProcessTextures
from semantics_cli.model.textures import Connection, ImageRef, Primvar, PrimvarNode, TextureNode, transform2d
from semantics_cli.render import RenderConfig, fused, kernels, make_accelerator
from semantics_cli.render.wavefront import FrameContext
from tests.test_render_fused import _agree_with_wavefront, _camera, _frame, _three

pytestmark = pytest.mark.skipif(not kernels.COMPILED, reason="numba is not installed (pip install 'scenesem[jit]')")

ST = "uv"
TINT = "tint"


def _textures(folder) -> dict[str, str]:
    """Five 8-bit PNGs (32x32, so the footprints reach the coarser mip levels too)."""
    size = 32
    y, x = np.mgrid[0:size, 0:size] / size
    images = {
        "colour": np.stack([0.5 + 0.5 * np.sin(2 * np.pi * 3 * x), 0.5 + 0.5 * np.cos(2 * np.pi * 2 * y),
                            0.5 + 0.5 * np.sin(2 * np.pi * (x + y))], axis=-1),
        "rough": np.repeat((0.15 + 0.7 * x * y)[..., None], 3, axis=2),
        "metal": np.repeat((x > 0.5).astype(float)[..., None], 3, axis=2),
        "spec": np.stack([0.1 + 0.8 * x, 0.3 + 0.0 * x, 0.9 - 0.8 * y], axis=-1),
    }
    h = np.sin(2 * np.pi * 2 * x) * np.sin(2 * np.pi * 2 * y)
    gy, gx = np.gradient(h * 3.0)
    n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    images["normal"] = n / np.linalg.norm(n, axis=-1, keepdims=True) * 0.5 + 0.5
    files = {}
    for name, rgb in images.items():
        path = folder / f"{name}.png"
        write_png(path, np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8))
        files[name] = str(path)
    return files


def _tex(files, name, wrap="repeat", space="raw", **kw):
    return TextureNode(ImageRef(files[name], f"{name}.png"), PrimvarNode(ST, (0.25, 0.75, 0.0, 0.0)), wrap_s=wrap,
                       wrap_t=wrap, color_space=space, **kw)


def _textured(frame, files, glass_ior=False):
    """``frame`` (``test_render_fused._frame``'s five objects) with connected inputs (module docstring)."""
    verts = np.asarray(frame.vertices, dtype=np.float32)
    tris = np.asarray(frame.triangles, dtype=np.int64)
    obj = np.asarray(frame.tri_object, dtype=np.int64)
    corners = tris.astype(np.int32)
    st = Primvar(np.ascontiguousarray(verts[:, :2] * np.float32(0.8) + verts[:, 2:] * np.float32(0.3)), corners)
    tint_rows = np.where((obj == 0)[:, None], corners, -1).astype(np.int32)  # authored on the ground only
    tint = Primvar(np.ascontiguousarray(0.3 + 0.6 * np.abs(np.sin(verts * 2.0)), dtype=np.float32), tint_rows)
    normal = Connection("normal", _tex(files, "normal", "clamp", scale=(2.0, 2.0, 2.0, 1.0),
                                       bias=(-1.0, -1.0, -1.0, 0.0)))
    colour = Connection("diffuse_color", _tex(files, "colour", "repeat", "sRGB",
                                              transform=transform2d((1.5, 0.7), 30.0, (0.2, -0.1))))
    rough = Connection("roughness", _tex(files, "rough", "mirror"), (1,))
    metal = Connection("metallic", _tex(files, "metal", "black"), (0,))
    spec = Connection("specular_color", _tex(files, "spec", "repeat"))
    glossier = Connection("roughness", _tex(files, "rough", "repeat"), (2,))  # read with ``spec`` (one lookup)
    reader = Connection("diffuse_color", PrimvarNode(TINT, (0.9, 0.2, 0.1, 1.0)), factor=(1.0, 0.8, 0.6))
    glow = Connection("emissive_color", _tex(files, "colour", "repeat", "sRGB"), factor=(3.0, 2.0, 1.0))
    ior = Connection("ior", _tex(files, "rough", "repeat", scale=(1.0, 1.0, 1.0, 1.0), bias=(1.2, 1.2, 1.2, 0.0)))
    materials = list(frame.materials)
    by_index = {0: (reader, rough), 2: (colour, spec, glossier, normal), 4: (glow,)}
    for row, m in enumerate(materials):  # five materials
        if m.is_dielectric:
            materials[row] = dataclasses.replace(m, connections=(ior,) if glass_ior else ())
        elif row == 2:  # the specular workflow
            materials[row] = dataclasses.replace(m, use_specular_workflow=True, connections=by_index[2])
        elif row in by_index:
            materials[row] = dataclasses.replace(m, connections=by_index[row])
        else:  # the main material (metallic workflow): colour, roughness, metallic and normal maps
            materials[row] = dataclasses.replace(m, connections=(colour, rough, metal, normal))
    return dataclasses.replace(frame, materials=tuple(materials), primvars={**frame.primvars, ST: st, TINT: tint},
                               images=ProcessTextures())


@pytest.mark.parametrize("kind,lights", [("glossy", "area"), ("diffuse", "distant"), ("glass", "dome"),
                                         ("glass", "area")])
def test_fused_bounce_matches_the_wavefront_on_textured_frames(monkeypatch, tmp_path, kind, lights):
    files = _textures(tmp_path)
    frame = _textured(_frame(kind, lights), files, glass_ior=kind == "glass")
    cfg = RenderConfig(spp=8, max_depth=6, rr_depth=2, filter="gaussian", aovs=frozenset({"beauty", "albedo"}))
    ctx = FrameContext(frame, _camera(), cfg, make_accelerator(frame))
    assert ctx.shading is not None and ctx.cones and fused.fallback_reason(ctx) is None
    ref, wave, got = _three(monkeypatch, frame, _camera(), cfg)
    assert wave.stats.stage_seconds.get("texturing", 0.0) > 0  # the wavefront evaluated the inputs
    np.testing.assert_array_equal(got.albedo, wave.albedo)
    _agree_with_wavefront(ref, wave, got, ctx.caustics is not None)
    # the textures are seen: the same frame with its constant inputs renders otherwise
    plain = _frame(kind, lights)
    monkeypatch.setattr(fused, "ENABLED", True)
    from semantics_cli.render import render_frame

    untextured = render_frame(plain, _camera(), cfg)
    assert np.abs(untextured.albedo - got.albedo).max() > 0.05


def test_clearcoat_and_udim_inputs_fall_back(tmp_path):
    files = _textures(tmp_path)
    frame = _frame("glossy", "area")
    cfg = RenderConfig(spp=1, max_depth=2)
    coated = dataclasses.replace(frame.materials[1], connections=(
        Connection("clearcoat", _tex(files, "rough"), (0,)),))
    udim = TextureNode(ImageRef("", "tile.<UDIM>.png", ((1001, files["colour"]),)), PrimvarNode(ST))
    tiled = dataclasses.replace(frame.materials[1], connections=(Connection("diffuse_color", udim),))
    for material, why in ((coated, "clearcoat lobes"), (tiled, "UDIM texture sets")):
        f = dataclasses.replace(frame, materials=(frame.materials[0], material, *frame.materials[2:]),
                                images=ProcessTextures())
        ctx = FrameContext(f, _camera(), cfg, make_accelerator(f))
        assert fused.fallback_reason(ctx) == why
        assert fused.frame_tables(ctx) is None


@pytest.mark.parametrize("kind", ["glossy", "glass"])
def test_lanes_evaluate_every_hit_as_shade_hit_does(tmp_path, kind):
    """``fused_shading_lanes.shade_lanes`` (a group's hits on connected materials together, the fused bounce's
    path) against ``fused_shading_kernels.shade_hit`` hit by hit, bit for bit: every camera hit of the textured
    frame on a connected material (five materials: textures in several groups and wrap modes, a primvar reader
    and its fallback, a normal map, an emissive map, an ior map on glass), in a shuffled order so each group
    mixes materials, with random ray cones and sides, the last group short."""
    from semantics_cli.render import fused_shading_kernels as sk
    from semantics_cli.render import fused_shading_lanes as sl
    from semantics_cli.render.camera import generate_camera_rays
    from semantics_cli.render.fused_shading import scratch_materials

    files = _textures(tmp_path)
    frame = _textured(_frame(kind, "area"), files, glass_ior=kind == "glass")
    cam = _camera(80, 60)
    ctx = FrameContext(frame, cam, RenderConfig(spp=1), make_accelerator(frame))
    ff = fused.frame_tables(ctx)
    ints, flts, tri, texels = ff.shading
    n = cam.width * cam.height
    rays = generate_camera_rays(cam, np.arange(n), np.array([0.5, 0.5]))
    hits = ctx.accel.intersect(rays.origins, rays.directions, rays.tmax)
    tri_material = np.asarray(ff.surfaces[3], dtype=np.int64)
    starts = ints[sk.H_STARTS]
    hit = np.flatnonzero(hits.prim >= 0)
    mats = tri_material[hits.prim[hit]]
    hit = hit[ints[starts + mats] != ints[starts + mats + 1]]
    rng = np.random.default_rng(7)
    hit = rng.permutation(hit)
    if hit.size % sl.LANES == 0:
        hit = hit[:-1]
    prim = hits.prim[hit].astype(np.int64)
    m = tri_material[prim]
    a, b, t = (np.asarray(x[hit], dtype=np.float32) for x in (hits.u, hits.v, hits.t))
    d = np.ascontiguousarray(rays.directions[:, hit], dtype=np.float32)
    g = np.ascontiguousarray(hits.ng[:, hit], dtype=np.float32)
    ns = g + rng.normal(0.0, 0.1, g.shape).astype(np.float32)
    ns = (ns / np.linalg.norm(ns, axis=0)).astype(np.float32)
    front = rng.random(hit.size) < 0.8
    cw = (rng.random(hit.size) * 0.01).astype(np.float32)
    cs = (rng.random(hit.size) * 0.02).astype(np.float32)
    kinds1, *_, block1 = scratch_materials(ff.materials)
    kinds, *_, block = scratch_materials(ff.materials, lanes=sl.LANES)
    col1 = kinds1.shape[0] - 1
    col0 = kinds.shape[0] - sl.LANES
    lf = np.zeros(sl.W_ROWS * sl.LANES, dtype=np.float32)
    li = np.zeros(sl.WI_ROWS * sl.LANES, dtype=np.int64)
    wf = np.zeros(sl.W_ROWS * sl.LANES, dtype=np.float32)
    wi = np.zeros(sl.WI_ROWS * sl.LANES, dtype=np.int64)
    f32 = np.float32
    want = np.zeros((18, hit.size), dtype=np.float32)
    got = np.zeros_like(want)
    mixed = 0
    for g0 in range(0, hit.size, sl.LANES):
        lanes = range(g0, min(g0 + sl.LANES, hit.size))
        mixed += len(set(m[list(lanes)])) > 1
        for c, i in enumerate(lanes):
            args = (d[0, i], d[1, i], d[2, i], g[0, i], g[1, i], g[2, i], ns[0, i], ns[1, i], ns[2, i])
            col, nx, ny, nz = sk.shade_hit_apart(m[i], col1, prim[i], a[i], b[i], t[i], *args, front[i], cw[i], cs[i],
                                                 kinds1, block1, ints, flts, tri, texels)
            assert col == col1
            want[:14, i] = block1[:, col1]
            want[14:, i] = nx, ny, nz, f32(kinds1[col1])
            sl.queue(lf, li, c, a[i], b[i], t[i], *args, cw[i], cs[i], m[i], prim[i], front[i], col0 + (c * 5) % 64)
        sl.shade_lanes(len(lanes), lf, li, wf, wi, kinds, block, ints, flts, tri, texels)
        for c, i in enumerate(lanes):
            col = col0 + (c * 5) % 64  # (a column per lane, not in the lanes' order)
            got[:14, i] = block[:, col]
            got[14:17, i] = sl.bent_normal(lf, c)
            got[17, i] = kinds[col]
    assert mixed > 0 and len(set(m)) >= 3
    assert np.abs(want[14:17] - ns).max() > 0.05  # some normal map bends
    np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))


@pytest.mark.parametrize("cones", [False, True])
def test_bent_normals_are_the_normals_evaluate_returns(tmp_path, cones):
    """``SurfaceShading.bent_normals`` (the normal AOV's path: the normal maps alone, each read by itself) against
    ``evaluate`` (every input, the normal map read in its group with the colour and roughness maps): the same
    shading normals bit for bit at every pixel-centre hit, with and without ray-cone footprints, and bent ones."""
    from semantics_cli.render import vec
    from semantics_cli.render.camera import generate_camera_rays
    from semantics_cli.render.surface import interact, to_world

    files = _textures(tmp_path)
    frame = _textured(_frame("glossy", "area"), files)
    cam = _camera(80, 60)
    ctx = FrameContext(frame, cam, RenderConfig(spp=1), make_accelerator(frame))
    shading = ctx.shading
    assert shading.lookup_groups  # the normal map is read in a group by evaluate
    rays = generate_camera_rays(cam, np.arange(cam.width * cam.height), np.array([0.5, 0.5]))
    hits = ctx.accel.intersect(rays.origins, rays.directions, rays.tmax)
    h = hits.take(np.flatnonzero(hits.hit))
    dirs = vec.take(rays.directions, np.flatnonzero(hits.hit))
    si = to_world(ctx.table, interact(ctx.table, h.prim, h.u, h.v, h.ng, h.object, dirs), h.inst, h.prim, h.u, h.v,
                  dirs)
    mat = np.take(ctx.tri_material, h.prim)
    width = (np.random.default_rng(3).random(h.prim.shape[0]) * 0.05).astype(np.float32) if cones else None
    _, _, want = shading.evaluate(mat, h.prim, h.u, h.v, si, width)
    got = shading.bent_normals(mat, h.prim, h.u, h.v, si, width)
    assert 0 < np.count_nonzero(shading.normal_rows[mat]) < mat.shape[0]  # normal-mapped hits and others
    assert np.abs(got.ns - si.ns).max() > 0.05  # some normals bent
    np.testing.assert_array_equal(np.asarray(got.ns).view(np.uint32), np.asarray(want.ns).view(np.uint32))
