"""Textured DomeLights: USD's latitude-longitude orientation, the multipliers, luminance sampling, MIS, warnings.

Expected values come from the UsdLux / OpenEXR text (a direction of latitude
``lat`` and longitude ``lon`` is the pixel ``x = (pi - lon) / 2 pi * w`` from the
left edge, ``y = (pi/2 - lat) / pi * h`` from the top; latitude 0, longitude 0 is
+Z, longitude pi/2 is +X, latitude pi/2 is +Y), from sums over the texels
(irradiance = sum of radiance * cos * texel solid angle) and from brute-force
integration of the sampler's own pdf; never from the renderer's output.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)

# isort: split
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, UsdUtils

from semantics_cli.io.environment import read_environment, write_environment
from semantics_cli.model.environment import EnvironmentImage
from semantics_cli.model.scene import Light, Material
from semantics_cli.pipeline.render import shaded_frame
from semantics_cli.render import RenderConfig, RenderPool, render_frame
from semantics_cli.render import testscenes as ts
from semantics_cli.render.environment import EnvironmentMap, direction_to_uv
from semantics_cli.usd.example_dome import direction, sun_sky
from semantics_cli.usd.shading import read_lights
from semantics_cli.usd.stage import StageScene

W, H = 64, 32


def spec_pixel(lat_deg: float, lon_deg: float, w: int = W, h: int = H) -> tuple[float, float]:
    """Continuous pixel position (x from the left edge, y from the top) of a direction, from the spec's words."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    return (np.pi - lon) / (2 * np.pi) * w, (np.pi / 2 - lat) / np.pi * h


def block_texture(lat_deg: float, lon_deg: float, value: float = 1000.0, size: int = 4, w: int = W,
                  h: int = H) -> np.ndarray:
    """A black (h, w, 3) image with a ``size`` x ``size`` block of ``value`` centred on the direction (at the
    +Y pole: the whole second row, a ring around the pole; the first row's texels, clamped at the pole, would
    spread their light unevenly)."""
    x, y = spec_pixel(lat_deg, lon_deg, w, h)
    img = np.zeros((h, w, 3), dtype=np.float32)
    if lat_deg == 90.0:
        img[1] = value
        return img
    cols = (int(round(x)) - size // 2 + np.arange(size)) % w
    rows = np.clip(int(round(y)) - size // 2 + np.arange(size), 0, h - 1)
    img[np.ix_(rows, cols)] = value
    return img


def texel_directions(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (3, h, w) of texel centres by the spec's words, and each texel's solid angle (h, w)."""
    lon = np.pi - 2 * np.pi * (np.arange(w) + 0.5) / w
    lat = np.pi / 2 - np.pi * (np.arange(h) + 0.5) / h
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    d = np.stack([np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)])
    return d, (2 * np.pi / w) * (np.pi / h) * np.cos(la)


def irradiance(img: np.ndarray, normal, world_from_dome=np.eye(3)) -> np.ndarray:
    """(3,) irradiance on a surface of ``normal`` from the image (a sum over texels), turned by ``world_from_dome``."""
    d, solid = texel_directions(*img.shape[:2])
    cos = np.maximum(np.tensordot(np.asarray(normal, float) @ world_from_dome, d, axes=1), 0.0)
    return np.einsum("hwc,hw->c", img.astype(np.float64), cos * solid)


# ----------------------------------------------------------------------- the USD side
def _lambert(stage, path: str) -> UsdShade.Material:
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, f"{path}/S")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.5, 0.5, 0.5))
    sh.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.0)  # F0 = 0: plain Lambert, albedo 0.5
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def faces_stage(tmp: Path, texture: np.ndarray, dome_type: str = "DomeLight", up: str = "Y", pole: str | None = None,
                rotate_y: float = 0.0, multipliers: dict | None = None) -> Path:
    """Three unit quads facing +X, +Y and +Z (objects /PX, /PY, /PZ), seen from the (1, 1, 1) side, lit by a dome."""
    write_environment(tmp / "env.exr", texture, half=False)
    path = tmp / "faces.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up)
    mat = _lambert(stage, "/Looks/L")
    for name, axis in (("PX", 0), ("PY", 1), ("PZ", 2)):
        n = np.eye(3)[axis]
        t, b = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
        corners = [0.5 * n + 0.5 * (sa * t + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        m = UsdGeom.Mesh.Define(stage, f"/{name}")
        m.CreatePointsAttr([Gf.Vec3f(*c) for c in corners])
        m.CreateFaceVertexCountsAttr([4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        m.CreateSubdivisionSchemeAttr("none")
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    view = Gf.Matrix4d().SetLookAt(Gf.Vec3d(4, 4, 4), Gf.Vec3d(0, 0, 0), Gf.Vec3d(0, 1, 0) if up == "Y" else Gf.Vec3d(0, 0, 1))
    cam.AddTransformOp().Set(view.GetInverse())
    cam.CreateFocalLengthAttr(60.0)
    dome = (UsdLux.DomeLight_1 if dome_type == "DomeLight_1" else UsdLux.DomeLight).Define(stage, "/Dome")
    dome.CreateTextureFileAttr("env.exr")
    if pole is not None:
        dome.CreatePoleAxisAttr(pole)
    if rotate_y:
        dome.AddRotateYOp().Set(rotate_y)
    api = UsdLux.LightAPI(dome)
    for name, value in (multipliers or {}).items():
        api.GetInput(name).Set(value) if api.GetInput(name) else api.CreateInput(name, Sdf.ValueTypeNames.Float).Set(value)
    stage.GetRootLayer().Save()
    return path


def face_means(path: Path, spp: int = 32) -> dict[str, np.ndarray]:
    st = StageScene.open(path)
    frame, warnings = shaded_frame(st, 0.0)
    assert warnings == [], warnings
    cam = st.camera("/Cam", 0.0, 64, 64, "expand")
    r = render_frame(frame, cam, RenderConfig(spp=spp, max_depth=1, aovs=frozenset({"beauty", "object_id"})))
    return {p.lstrip("/"): r.beauty[..., :3][inside(r.object_id == k)].mean(axis=0) for k, p in enumerate(st.objects)}


def inside(mask: np.ndarray, margin: int = 2) -> np.ndarray:
    """The pixels of ``mask`` at least ``margin`` pixels from its edge (the pixel filter mixes edges with what
    lies beside them)."""
    m = mask.copy()
    for _ in range(margin):  # a few erosion steps
        m[1:] &= m[:-1].copy()
        m[:-1] &= m[1:].copy()
        m[:, 1:] &= m[:, :-1].copy()
        m[:, :-1] &= m[:, 1:].copy()
    assert m.sum() > 50
    return m


ROT_Y90 = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # +Z -> +X (rotateY 90)
ROT_X90 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # +Y -> +Z (the Z-pole offset)
CASES = {
    # name: (texel latitude, longitude in the dome's frame, stage keywords, world_from_dome, the face it lights)
    "plus_x": (0.0, 90.0, {}, np.eye(3), "PX"),
    "plus_z": (0.0, 0.0, {}, np.eye(3), "PZ"),
    "pole_is_plus_y": (90.0, 0.0, {}, np.eye(3), "PY"),
    "rotated_dome": (0.0, 0.0, {"rotate_y": 90.0}, ROT_Y90, "PX"),
    "domelight_1_pole_z": (90.0, 0.0, {"dome_type": "DomeLight_1", "pole": "Z"}, ROT_X90, "PZ"),
    "domelight_1_scene_z_up": (90.0, 0.0, {"dome_type": "DomeLight_1", "up": "Z"}, ROT_X90, "PZ"),
    "domelight_1_pole_y_on_z_up": (90.0, 0.0, {"dome_type": "DomeLight_1", "pole": "Y", "up": "Z"}, np.eye(3), "PY"),
    "domelight_on_z_up_keeps_y": (90.0, 0.0, {"up": "Z"}, np.eye(3), "PY"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bright_texel_lights_the_face_the_usdlux_convention_points_it_at(tmp_path, case):
    lat, lon, kw, world_from_dome, lit = CASES[case]
    tex = block_texture(lat, lon)
    means = face_means(faces_stage(tmp_path, tex, **kw))
    others = [f for f in means if f != lit]
    assert all(means[lit][1] > 10 * means[f][1] for f in others), means  # the others see it at grazing angles
    normal = {"PX": (1, 0, 0), "PY": (0, 1, 0), "PZ": (0, 0, 1)}[lit]
    expected = 0.5 / np.pi * irradiance(tex, normal, world_from_dome)  # Lambert albedo 0.5
    np.testing.assert_allclose(means[lit], expected, rtol=0.04)


def test_the_z_pole_offset_turns_the_dome_before_its_transform(tmp_path):
    faces_stage(tmp_path, block_texture(0, 0), dome_type="DomeLight_1", pole="Z", rotate_y=90.0)
    stage = Usd.Stage.Open(str(tmp_path / "faces.usda"))
    (dome,) = [li for li in read_lights(stage, 0.0)[0] if li.kind == "dome"]
    m = dome.world_from_light[:3, :3]
    # the image's middle (+Z of the dome) goes to -Y by the pole offset, and rotateY leaves -Y where it is;
    # its top (+Y) goes to +Z, then rotateY 90 takes +Z to +X
    np.testing.assert_allclose(m @ [0, 0, 1], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(m @ [0, 1, 0], [1, 0, 0], atol=1e-12)


def test_camera_rays_that_miss_see_the_texture_times_color_intensity_and_exposure(tmp_path):
    # a 10 x 10 texel patch of (1, 2, 3) where the camera looks (-Z: the image's left and right edges) and a
    # patch of (4, 4, 4) at +X; the camera sits inside the three quads' corner looking away from them
    tex = np.zeros((H, W, 3), dtype=np.float32)
    tex[np.ix_(np.arange(11, 21), np.r_[0:5, W - 5:W])] = (1.0, 2.0, 3.0)
    tex[np.ix_(np.arange(11, 21), np.arange(11, 21))] = 4.0  # longitude about +90 degrees: +X
    path = faces_stage(tmp_path, tex, multipliers={"intensity": 3.0, "exposure": 1.0})
    stage = Usd.Stage.Open(str(path))
    UsdLux.LightAPI(stage.GetPrimAtPath("/Dome")).CreateColorAttr(Gf.Vec3f(0.5, 1.0, 2.0))
    stage.GetRootLayer().Save()
    st = StageScene.open(path)
    frame, _ = shaded_frame(st, 0.0)
    factor = 3.0 * 2.0**1.0 * np.array([0.5, 1.0, 2.0])
    for eye, target, value in (((0, 0, -2), (0, 0, -10), (1.0, 2.0, 3.0)), ((2, 0, 0), (10, 0, 0), (4.0, 4.0, 4.0))):
        cam = ts.look_at_camera(eye, target, up=(0, 1, 0), width=9, height=9, vertical_fov_deg=10.0)
        r = render_frame(frame, cam, RenderConfig(spp=4, max_depth=1, aovs=frozenset({"beauty", "object_id"})))
        assert (r.object_id == -1).all()
        np.testing.assert_allclose(r.beauty[4, 4, :3], np.array(value) * factor, rtol=1e-5)
        assert r.beauty[4, 4, 3] == 0.0  # the dome is background: alpha stays coverage of geometry


# ----------------------------------------------------------------------- the sampler
def _sun_image(sun: float = 3000.0, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = (0.2 * rng.random((H, W, 3)) ** 3).astype(np.float32)
    img[9, 40] = (sun, 0.93 * sun, 0.83 * sun)  # a one-texel sun
    img[0, :] = 0.0  # a black row at the pole (never sampled)
    return img


def _map(sampling: str = "luminance", img: np.ndarray | None = None) -> EnvironmentMap:
    m = np.eye(4)
    m[:3, :3] = (ts.rotate_z(0.4) @ ts.rotate_x(-0.3))[:3, :3]
    return EnvironmentMap(EnvironmentImage("k", "sun", _sun_image() if img is None else img), (1.0, 1.0, 1.0), m,
                          sampling)


def _sphere_grid(n_theta: int = 600, n_phi: int = 1200):
    """World directions (3, n) on a (theta, phi) grid and their solid angles."""
    th = (np.arange(n_theta) + 0.5) / n_theta * np.pi
    ph = (np.arange(n_phi) + 0.5) / n_phi * 2 * np.pi
    t, p = np.meshgrid(th, ph, indexing="ij")
    d = np.stack([np.sin(t) * np.cos(p), np.cos(t), np.sin(t) * np.sin(p)]).reshape(3, -1)
    return d, ((np.pi / n_theta) * (2 * np.pi / n_phi) * np.sin(t)).ravel()


@pytest.mark.parametrize("sampling", ["luminance", "uniform"])
def test_pdf_integrates_to_one_and_the_samples_follow_it(sampling):
    env = _map(sampling, _sun_image(sun=30.0))  # a mild sun: every region of the histogram gets samples
    d, solid = _sphere_grid()
    assert float(np.sum(env.pdf(d) * solid)) == pytest.approx(1.0, abs=2e-3)
    rng = np.random.default_rng(7)
    n = 400_000
    wi, le_over_pdf, pdf = env.sample(rng.random(n).astype(np.float32), rng.random(n).astype(np.float32))
    np.testing.assert_allclose(np.linalg.norm(wi, axis=0), 1.0, atol=1e-6)
    # the density and radiance it reports are those of the direction it returns (which is rounded to float32:
    # near the poles and at the sun's edge that moves a few samples measurably)
    pdf_back = env.pdf(wi)
    le_back = env.emitted(wi)[1]
    assert np.mean(np.abs(pdf_back / pdf - 1) < 1e-4) > 0.995 and np.max(np.abs(pdf_back / pdf - 1)) < 0.1
    close = np.abs(le_over_pdf[1] * pdf - le_back) <= 1e-4 * le_back + 1e-6
    assert close.mean() > 0.995
    # histogram over 8 x 16 regions of the image against the pdf integrated over each region (brute force)
    def region(dirs):
        u, v, _ = direction_to_uv(env.q, dirs)
        return np.minimum((v * 8).astype(int), 7) * 16 + np.minimum((u * 16).astype(int), 15)

    expected = np.bincount(region(d), weights=env.pdf(d) * solid, minlength=128) * n
    seen = np.bincount(region(wi), minlength=128)
    big = expected > 500
    assert big.sum() > 20
    chi2 = float(np.sum((seen[big] - expected[big]) ** 2 / expected[big]))
    assert chi2 < 2.0 * big.sum(), (chi2, big.sum())  # about big.sum() when the histogram follows the pdf


def test_luminance_sampling_goes_where_the_light_is_and_estimates_its_integral():
    img = _sun_image()
    env = _map(img=img)
    _, solid = texel_directions(H, W)
    sun_power = float(img[9, 40, 1] * solid[9, 40])
    total = np.einsum("hwc,hw->c", img.astype(np.float64), solid)  # the integral of the radiance over the sphere
    rng = np.random.default_rng(11)
    n = 200_000
    wi, le_over_pdf, _ = env.sample(rng.random(n).astype(np.float32), rng.random(n).astype(np.float32))
    u, v, _ = direction_to_uv(env.q, wi.astype(np.float64))
    near_sun = (np.abs(v * H - 9.5) < 1.6) & (np.abs(((u * W - 40.5 + W / 2) % W) - W / 2) < 1.6)
    assert near_sun.mean() > 0.8 * sun_power / total[1]  # the sun's 3 x 3 texels get (nearly) its share
    assert np.quantile(le_over_pdf[1], 0.9999) < 10 * total[1]  # Le / pdf bounded: no firefly samples
    np.testing.assert_allclose(le_over_pdf.mean(axis=1), total, rtol=0.02)
    uni = _map("uniform", img)
    wi2, lop2, _ = uni.sample(rng.random(n).astype(np.float32), rng.random(n).astype(np.float32))
    assert lop2[1].var() > 50 * le_over_pdf[1].var()


def _floor_frame(texture: np.ndarray, material: Material, rotate: np.ndarray = np.eye(4)):
    """A 40 x 40 floor (the plane y = 0) under a textured dome, seen from above at an angle (no sky in view)."""
    floor = ts.quad(40.0, 40.0).transformed(ts.rotate_x(-np.pi / 2))
    dome = Light("/Dome", "dome", rotate, (1.0, 1.0, 1.0), texture=EnvironmentImage("sky", "sky", texture))
    frame = ts.frame_from_meshes([floor], ["/Floor"], materials=[material], material_index=[0], lights=[dome])
    cam = ts.look_at_camera((0.0, 3.0, 3.0), (0.0, 0.0, 0.0), up=(0, 1, 0), width=40, height=24, vertical_fov_deg=30)
    return frame, cam


def test_a_sun_in_an_hdri_converges_without_fireflies_where_uniform_sampling_does_not():
    sky = sun_skyish()
    frame, cam = _floor_frame(sky, Material("/L", diffuse_color=(0.5, 0.5, 0.5), ior=1.0))
    expected = 0.5 / np.pi * irradiance(sky, (0, 1, 0))  # every pixel: Lambert floor under the whole sky
    out = {}
    for sampling in ("luminance", "uniform"):
        renders = np.stack([render_frame(frame, cam, RenderConfig(spp=8, max_depth=1, seed=s, aovs=frozenset({"beauty"}),
                                                                  dome_sampling=sampling)).beauty[..., 1]
                            for s in range(4)])
        out[sampling] = renders
    lum, uni = out["luminance"], out["uniform"]
    np.testing.assert_allclose(lum.mean(), expected[1], rtol=0.01)
    assert abs(uni.mean() - expected[1]) < 0.25 * expected[1]  # unbiased too, but noisy
    # measured at 8 spp: luminance sampling's brightest pixel 1.7x the expected value, uniform sampling's 300x
    # (the sun, 0.01 % of the sphere, found by one sample in thousands); per-pixel variance 0.05 against 180
    assert lum.max() < 2.5 * expected[1]
    assert uni.max() > 20 * expected[1]
    assert uni.var(axis=0).mean() > 500 * lum.var(axis=0).mean()


def sun_skyish() -> np.ndarray:
    """The bundled example's sky (a sun of 1 degree radius), at 256 x 128."""
    return sun_sky(256, 128)


def test_mis_with_a_glossy_lobe_agrees_between_sampling_strategies():
    # a rough metal floor reflecting the sun: light samples and BSDF samples both find it, weighted by MIS; with
    # the light sampled by luminance or uniformly the weights differ, the image must not
    sky = sun_skyish()
    metal = Material("/M", diffuse_color=(0.9, 0.8, 0.6), metallic=1.0, roughness=0.35)
    turn = np.eye(4)
    turn[:3, :3] = np.array([[np.cos(2.6), 0, np.sin(2.6)], [0, 1, 0], [-np.sin(2.6), 0, np.cos(2.6)]])  # sun in view
    frame, cam = _floor_frame(sky, metal, turn)
    imgs = {s: render_frame(frame, cam, RenderConfig(spp=64, max_depth=1, aovs=frozenset({"beauty"}), dome_sampling=s)
                            ).beauty[..., :3].astype(np.float64) for s in ("luminance", "uniform")}
    lum, uni = imgs["luminance"], imgs["uniform"]
    assert lum.max() > 5 * np.median(lum)  # the sun's highlight is in the picture
    np.testing.assert_allclose(uni.mean(axis=(0, 1)), lum.mean(axis=(0, 1)), rtol=0.03)
    for rows in np.array_split(np.arange(lum.shape[0]), 4):  # four bands of the image: the same light either way
        diff = (uni[rows] - lum[rows]).reshape(-1, 3)  # every pixel's expectation is 0: its spread is the noise
        se = np.sqrt(np.mean(diff * diff, axis=0) / diff.shape[0])
        assert (np.abs(diff.mean(axis=0)) < 4 * se).all(), (diff.mean(axis=0), se)


def test_worker_processes_get_the_image_once_and_render_the_same_pixels():
    frame, cam = _floor_frame(sun_skyish(), Material("/L", diffuse_color=(0.5, 0.5, 0.5)))
    cfg = dict(spp=2, max_depth=2, aovs=frozenset({"beauty"}))
    with RenderPool(2) as pool:
        for t in (0.0, 1.0):  # the second frame reaches the workers as a stub naming the image they keep
            f = dataclasses.replace(frame, time=t)
            a = render_frame(f, cam, RenderConfig(workers=2, frame_index=int(t), **cfg), pool=pool).beauty
            b = render_frame(f, cam, RenderConfig(workers=1, frame_index=int(t), **cfg)).beauty
            np.testing.assert_array_equal(a, b)


# ----------------------------------------------------------------------- reading
def _dome_stage(tmp: Path, fmt: str | None = None, file: str = "env.exr", dome_type=UsdLux.DomeLight) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(tmp / "dome.usda"))
    dome = dome_type.Define(stage, "/World/Sky")
    dome.CreateTextureFileAttr(file)
    if fmt is not None:
        dome.CreateTextureFormatAttr(fmt)
    stage.GetRootLayer().Save()
    return stage


@pytest.mark.parametrize("fmt", ["angular", "mirroredBall", "cubeMapVerticalCross"])
def test_other_formats_are_refused_with_a_warning_naming_the_light(tmp_path, fmt):
    write_environment(tmp_path / "env.exr", np.ones((8, 16, 3), np.float32))
    lights, warnings = read_lights(_dome_stage(tmp_path, fmt), 0.0)
    assert lights[0].texture is None  # the dome keeps its constant colour
    (line,) = warnings
    assert line.startswith("/World/Sky: ") and repr(fmt) in line and "'env.exr'" in line


def test_missing_unreadable_and_repaired_textures_are_warned(tmp_path):
    lights, warnings = read_lights(_dome_stage(tmp_path, file="nowhere.exr"), 0.0)
    assert lights[0].texture is None and warnings[0].startswith("/World/Sky: ") and "'nowhere.exr'" in warnings[0]
    (tmp_path / "env.exr").write_bytes(b"not an image")
    lights, warnings = read_lights(_dome_stage(tmp_path), 0.0)
    assert lights[0].texture is None and "cannot be read" in warnings[0] and "\n" not in warnings[0]
    bad = np.ones((8, 16, 3), np.float32)
    bad[2, 3] = np.nan
    bad[4, 5, 1] = -1.0
    write_environment(tmp_path / "env.exr", bad, half=False)
    lights, warnings = read_lights(_dome_stage(tmp_path, "latlong"), 0.0)
    assert lights[0].texture is not None and lights[0].texture.pixels[2, 3].tolist() == [0.0, 0.0, 0.0]
    assert len(warnings) == 1 and "2 negative or non-finite texel(s)" in warnings[0]


def test_eight_bit_textures_are_decoded_from_srgb_and_read_once_per_process(tmp_path):
    from semantics_cli.io.images import write_png

    values = np.arange(16 * 8 * 3, dtype=np.uint8).reshape(8, 16, 3) * 2
    write_png(tmp_path / "env.png", values)
    lights, _ = read_lights(_dome_stage(tmp_path, file="env.png"), 0.0)
    c = values / 255.0
    srgb = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)  # IEC 61966-2-1
    np.testing.assert_allclose(lights[0].texture.pixels, srgb, rtol=1e-5, atol=1e-7)
    again, _ = read_lights(Usd.Stage.Open(str(tmp_path / "dome.usda")), 0.0)
    assert again[0].texture is lights[0].texture  # one copy per process
    write_png(tmp_path / "env.png", values[::-1].copy())  # the file changes: read again
    changed = read_environment(tmp_path / "env.png")
    assert changed is not lights[0].texture and np.allclose(changed.pixels, srgb[::-1])


def test_a_texture_inside_a_usdz_package_is_read(tmp_path):
    img = block_texture(0, 90)
    write_environment(tmp_path / "env.exr", img, half=False)
    _dome_stage(tmp_path)
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(tmp_path / "dome.usda")), str(tmp_path / "dome.usdz"))
    (tmp_path / "env.exr").unlink()  # only the package has it now
    lights, warnings = read_lights(Usd.Stage.Open(str(tmp_path / "dome.usdz")), 0.0)
    assert warnings == [] and lights[0].texture is not None
    np.testing.assert_array_equal(lights[0].texture.pixels, img)


def test_the_bundled_dome_example_has_its_sun_where_it_says(tmp_path):
    from semantics_cli.usd.example import EXAMPLES

    EXAMPLES["dome"](tmp_path / "dome.usda")
    img = read_environment(tmp_path / "dome_sky.exr").pixels
    r, c = np.unravel_index(np.argmax(img[..., 1]), img.shape[:2])
    d, _ = texel_directions(*img.shape[:2])
    sun = direction(35.0, 40.0)
    assert np.degrees(np.arccos(np.clip(d[:, r, c] @ sun, -1, 1))) < 1.0
    _, solid = texel_directions(*img.shape[:2])
    sun_part = img[..., 1] > 100
    e_sun = float((img[..., 1] * solid)[sun_part].sum())
    e_sky = float((img[..., 1] * solid * np.maximum(d[1], 0))[~sun_part].sum())
    assert 4 < e_sun / e_sky < 12  # a sun several times the sky's light
    st = StageScene.open(tmp_path / "dome.usda")
    frame, warnings = shaded_frame(st, 1.0)
    assert warnings == [] and frame.lights[0].texture is not None


def test_the_committed_dome_example_is_what_the_builder_writes(tmp_path):
    from semantics_cli.usd.example_dome import build_dome

    data = Path(__file__).resolve().parents[1] / "data"
    build_dome(tmp_path / "dome.usda")
    assert (tmp_path / "dome.usda").read_bytes() == (data / "dome.usda").read_bytes()
    np.testing.assert_array_equal(read_environment(tmp_path / "dome_sky.exr").pixels,
                                  read_environment(data / "dome_sky.exr").pixels)
