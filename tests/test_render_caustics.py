"""Caustic light paths (render/caustics.py): light traced through glass to the camera, MIS with the camera paths."""

from dataclasses import replace

import numpy as np
import pytest

from semantics_cli.model.scene import Light, Material
from semantics_cli.render import RenderConfig, accel, kernels, make_accelerator, render_frame, testscenes
from semantics_cli.render.testscenes import Mesh
from semantics_cli.render.wavefront import FrameContext

pytestmark = pytest.mark.skipif(not accel.has_embree, reason="needs Embree")

LAMBERT = Material(path="/floor", diffuse_color=(0.5, 0.5, 0.5), use_specular_workflow=True,
                   specular_color=(0.0, 0.0, 0.0))


def _plate_scene(with_plate: bool, radius: float):
    """A Lambert floor, a sphere light 3 above it, and (``with_plate``) a thin glass plate between them at height 1.

    Seen from the side and below the plate, so the camera sees the floor under the plate directly (L S S D E:
    the caustic) and never through the glass.
    """
    floor = testscenes.quad(12.0, 12.0)
    box = testscenes.box((3.0, 3.0, 0.02))
    pts = box.vertices[box.triangles].reshape(-1, 3)  # flat faces: unshared vertices with face normals
    nrm = np.cross(pts[1::3] - pts[0::3], pts[2::3] - pts[0::3])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    plate = Mesh(pts, np.arange(pts.shape[0]).reshape(-1, 3), np.repeat(nrm, 3, axis=0))
    plate = plate.transformed(testscenes.translate(0.0, 0.0, 1.0))
    meshes, mats, index = [floor], [LAMBERT], [0]
    if with_plate:
        meshes.append(plate)
        mats.append(testscenes.GLASS_CLEAR)
        index.append(1)
    lights = (Light(path="/bulb", kind="sphere", world_from_light=testscenes.translate(0.0, 0.0, 4.0),
                    radiance=(20.0, 20.0, 20.0), radius=radius),)
    frame = testscenes.frame_from_meshes(meshes, [f"/o{i}" for i in range(len(meshes))], mats, index, lights)
    camera = testscenes.look_at_camera((4.0, 0.0, 0.6), (0.0, 0.0, 0.0), width=32, height=24, vertical_fov_deg=30.0)
    return frame, camera


@pytest.mark.parametrize("pixel_filter", ["box", "gaussian", "gaussian-splat"])
@pytest.mark.parametrize("radius", [0.05, 0.6])
def test_caustic_under_a_glass_plate_is_the_direct_light_times_the_two_fresnel_transmissions(pixel_filter, radius):
    """Closed form: through a thin plate (n = 1.5, near-normal incidence) the floor receives (1 - F)^2 of the
    direct light, F = ((n - 1) / (n + 1))^2 = 0.04, up to the plate's focusing (< 0.5 % here). Depth 3 keeps
    just the two refractions (L S S D). A small light is found by the light paths alone, a large one by both
    strategies: weights that did not add up to one would show as a wrong ratio."""
    rc = RenderConfig(spp=32, max_depth=3, aovs=frozenset({"beauty"}), filter=pixel_filter, light_paths=8.0)
    plate, camera = _plate_scene(True, radius)
    open_, _ = _plate_scene(False, radius)
    lit = render_frame(plate, camera, rc, accel=make_accelerator(plate)).beauty[..., :3].astype(np.float64)
    direct = render_frame(open_, camera, replace(rc, max_depth=1), accel=make_accelerator(open_)).beauty[..., :3]
    # the floor under the plate's centre: the image's middle rows and columns
    region = (slice(10, 17), slice(2, 30))
    ratio = float(lit[region].mean() / np.asarray(direct, dtype=np.float64)[region].mean())
    f = ((1.5 - 1.0) / (1.5 + 1.0)) ** 2
    assert ratio == pytest.approx((1.0 - f) ** 2, rel=0.03)


def test_light_paths_off_misses_the_small_lights_caustic_and_the_option_is_checked():
    plate, camera = _plate_scene(True, 0.05)
    rc = RenderConfig(spp=8, max_depth=3, aovs=frozenset({"beauty"}), filter="box", light_paths=0.0)
    img = render_frame(plate, camera, rc, accel=make_accelerator(plate)).beauty[..., :3]
    on = render_frame(plate, camera, replace(rc, light_paths=0.5), accel=make_accelerator(plate)).beauty[..., :3]
    region = (slice(10, 17), slice(2, 30))
    assert float(np.mean(img[region])) < 0.5 * float(np.mean(on[region]))
    with pytest.raises(Exception, match="light_paths"):
        RenderConfig(light_paths=-1.0)


def test_light_paths_are_the_same_for_any_worker_count():
    plate, camera = _plate_scene(True, 0.3)
    rc = RenderConfig(spp=4, max_depth=3, aovs=frozenset({"beauty"}), filter="gaussian", light_paths=0.5)
    one = render_frame(plate, camera, rc).beauty
    two = render_frame(plate, camera, replace(rc, workers=2, parallel="thread")).beauty
    assert np.array_equal(one, two)


@pytest.mark.skipif(not kernels.COMPILED, reason="needs numba")
@pytest.mark.parametrize("pixel_filter", ["box", "gaussian"])
def test_compiled_start_ratios_match_the_numpy_reference(pixel_filter, monkeypatch):
    frame, camera = _plate_scene(True, 0.3)
    ctx = FrameContext(frame, camera, RenderConfig(spp=4, filter=pixel_filter, aovs=frozenset({"beauty"})),
                       make_accelerator(frame))
    cp = ctx.caustics
    rng = np.random.default_rng(1)
    n = 500
    p = rng.uniform(-1.5, 1.5, (3, n)).astype(np.float32)
    p[2] = 0.0
    ng = np.tile(np.float32([[0.0], [0.0], [1.0]]), (1, n))
    wi = rng.normal(size=(3, n)).astype(np.float32)
    wi /= np.linalg.norm(wi, axis=0)
    pdf = rng.uniform(0.1, 1.0, n).astype(np.float32)
    px, py, *_ = cp.film(p)
    pixel = (np.clip(np.floor(py), 0, camera.height - 1) * camera.width
             + np.clip(np.floor(px), 0, camera.width - 1)).astype(np.int64)
    monkeypatch.setattr(kernels, "ACTIVE", False)
    reference = cp.start_ratio(p, ng, wi, pdf.astype(np.float64), pixel)
    monkeypatch.setattr(kernels, "ACTIVE", True)
    compiled = cp.start_ratio(p, ng, wi, pdf, pixel)
    assert (reference > 0).sum() > n // 2
    assert np.allclose(compiled, reference, rtol=1e-12, atol=0.0)


def test_the_pdf_table_holds_the_grid():
    """``caustics.pdf_table`` (what the kernels read) gives every cell's pdf of ``pdf_grid``, the narrowest knot
    spanning a block or not."""
    from semantics_cli.render.caustics import pdf_table

    rng = np.random.default_rng(3)
    for cells, knots in ((65536, 1024), (4096, 1024), (7, 3)):
        k = np.sort(rng.integers(0, knots, cells))
        values = rng.uniform(0.1, 2.0, knots)
        block, start, vals, shift = pdf_table(k, values)
        c = np.arange(cells)
        b = block[c >> shift].astype(np.int64)
        assert start[-1] == cells
        assert np.array_equal(vals[b + (c >= start[b + 1])], values[k])


@pytest.mark.skipif(not kernels.COMPILED, reason="needs numba")
def test_the_compiled_cell_pdf_is_the_numpy_grid():
    """``caustic_kernels._cell_pdf`` reads ``pdf_table`` as ``CausticPaths._gauss_pdf`` reads ``pdf_grid`` (-1
    outside the grid where that gives 0), offsets at and around every cell edge included."""
    import numba

    from semantics_cli.render.caustic_kernels import _cell_pdf
    from semantics_cli.render.film import GAUSSIAN_RADIUS

    frame, camera = _plate_scene(True, 0.3)
    ctx = FrameContext(frame, camera, RenderConfig(spp=4, filter="gaussian", aovs=frozenset({"beauty"})),
                       make_accelerator(frame))
    cp = ctx.caustics

    @numba.njit
    def pdfs(table, o, radius):
        out = np.zeros(o.shape[0])
        for i in range(o.shape[0]):
            out[i] = _cell_pdf(table, o[i], radius)
        return out

    edges = np.arange(-1, cp.pdf_grid.shape[0] + 2) / cp.pdf_grid.shape[0] * (2.0 * GAUSSIAN_RADIUS) - GAUSSIAN_RADIUS
    o = np.concatenate([edges, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf),
                        np.random.default_rng(4).uniform(-2.0, 2.0, 10000)])
    got = pdfs(cp.pdf_table, o, GAUSSIAN_RADIUS)
    want = cp._gauss_pdf(o)
    assert np.array_equal(np.where(got < 0.0, 0.0, got), want)
    assert (got > 0).sum() > o.shape[0] // 2


def test_a_textured_floor_under_glass_renders_its_caustic_as_the_constant_colour_does(tmp_path):
    """Light paths land on textured surfaces too (their BSDF table is per hit): a floor whose diffuse colour is
    read from a white texture scaled by 0.5 renders what the constant 0.5 does, caustic included."""
    from semantics_cli.io.textures import ProcessTextures
    from semantics_cli.model.textures import Connection, ImageRef, PrimvarNode, TextureNode
    from semantics_cli.tools.bench.textures import projected_st
    from tests.texture_helpers import write_texture

    path = tmp_path / "white.png"
    write_texture(path, np.full((16, 16, 3), 255, dtype=np.uint8))
    node = TextureNode(ImageRef(str(path), path.name), PrimvarNode("st"), wrap_s="repeat", wrap_t="repeat",
                       color_space="raw", scale=(0.5, 0.5, 0.5, 1.0))
    plate, camera = _plate_scene(True, 0.3)
    floor = replace(plate.materials[0], connections=(Connection("diffuse_color", node),))
    textured = replace(plate, materials=(floor, *plate.materials[1:]), primvars={"st": projected_st(plate)},
                       images=ProcessTextures())
    rc = RenderConfig(spp=8, max_depth=3, aovs=frozenset({"beauty"}), filter="gaussian", light_paths=2.0)
    assert FrameContext(textured, camera, rc, make_accelerator(textured)).caustics is not None
    want = render_frame(plate, camera, rc, accel=make_accelerator(plate)).beauty[..., :3].astype(np.float64)
    got = render_frame(textured, camera, rc, accel=make_accelerator(textured)).beauty[..., :3].astype(np.float64)
    assert np.abs(got - want).max() <= 1e-3 * max(1.0, float(want.max()))


@pytest.mark.parametrize("light", ["sphere", "rect"])
def test_the_light_paths_cone_holds_every_line_from_the_light_to_the_glass_and_is_tighter_than_a_ball(light):
    """The cone the light paths start in (``caustics.glass_cone``) must hold the direction from every point of the
    light to every point of the glass (else the caustics it misses would be the camera paths' alone, with the
    MIS weights of both: still unbiased, but noisier), checked by brute force on the glass table's half-dome and
    sphere: 2,000 light points x 30,000 glass surface points (random barycentrics), every direction inside.
    And it is tighter than the ball around the glass bounds it replaced (the half-dome's box is far from
    round): a smaller solid angle, so more of the light paths reach the glass."""
    from semantics_cli.render.caustics import glass_cone

    frame = testscenes.table_frame(0.0)
    glass_mat = np.array([m.is_dielectric for m in frame.materials])
    tri = np.asarray(frame.triangles)[glass_mat[np.asarray(frame.material_index)[np.asarray(frame.tri_object)]]]
    verts = np.asarray(frame.vertices, dtype=np.float64)
    pts = verts[np.unique(tri)].T
    lo, hi = pts.min(axis=1), pts.max(axis=1)
    centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    rng = np.random.default_rng(7)
    origin = np.array([-2.0, 1.5, 3.0])
    if light == "sphere":
        size = 0.25
        d = rng.normal(size=(3, 2000))
        lp = origin[:, None] + size * d / np.linalg.norm(d, axis=0)
    else:  # a 0.6 x 0.4 rect: its corners are within the half diagonal
        ex, ey = np.array([0.3, 0.0, 0.0]), np.array([0.0, 0.2, 0.0])
        size = float(np.hypot(0.3, 0.2))
        a, b = rng.uniform(-1, 1, (2, 2000))
        lp = origin[:, None] + ex[:, None] * a + ey[:, None] * b
    axis, omc = glass_cone(pts, centre, radius, origin, size)
    u, v = rng.random((2, 30000))
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    pick = rng.integers(0, tri.shape[0], 30000)
    gp = (verts[tri[pick, 0]].T * (1 - u - v) + verts[tri[pick, 1]].T * u + verts[tri[pick, 2]].T * v)
    worst = np.inf
    for k in range(0, lp.shape[1], 250):  # batches of light points
        w = gp[:, None, :] - lp[:, k:k + 250, None]
        cos = np.tensordot(axis, w, axes=1) / np.linalg.norm(w, axis=0)
        worst = min(worst, float(cos.min()))
    assert worst >= 1.0 - omc  # every line inside
    sin2 = ((radius + size) / np.linalg.norm(centre - origin)) ** 2
    ball = sin2 / (1.0 + np.sqrt(1.0 - sin2))
    assert omc < 0.75 * ball  # measured: 0.0965 against 0.164 for the sphere light
    assert worst - (1.0 - omc) < (0.005 if light == "sphere" else 0.02)  # not much wider than it must be
