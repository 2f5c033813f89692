"""The path tracer against closed forms (real Embree, small images)."""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.model.scene import Light, Material
from semantics_cli.render import RenderConfig, has_embree, render_frame
from semantics_cli.render import testscenes as ts

pytestmark = pytest.mark.skipif(not has_embree, reason="embreex not installed")


def lambert(rho: float) -> Material:
    """Pure Lambert in UsdPreviewSurface terms: specular workflow with black specular."""
    return Material(diffuse_color=(rho, rho, rho), use_specular_workflow=True, specular_color=(0.0, 0.0, 0.0))


def dome(radiance: float = 1.0) -> Light:
    return Light("/dome", "dome", np.eye(4), (radiance,) * 3)


#: Orthographic view of a 2 cm patch around the origin from 45 degrees: radiance of a Lambert plane is view-independent.
PATCH_CAMERA = ts.look_at_camera((3.0, 0.0, 3.0), (0.0, 0.0, 0.0), width=16, height=16, orthographic_height=0.02)


def plane_under(light: Light, rho: float = 0.5):
    return ts.frame_from_meshes([ts.quad(10.0, 10.0)], materials=(lambert(rho),), material_index=[0], lights=(light,))


@pytest.mark.parametrize("normalize", [True, False])
def test_diffuse_plane_under_distant_light(normalize):
    theta = np.radians(30.0)
    sun = Light("/sun", "distant", ts.rotate_x(theta), (2.0, 2.0, 2.0), angle=5.0, normalize=normalize)
    cam = ts.look_at_camera((0, 0, 5), (0, 0, 0), up=(0, 1, 0), width=16, height=16, orthographic_height=1.0)
    res = render_frame(plane_under(sun), cam, RenderConfig(spp=16, max_depth=1))
    # UsdLux: irradiance = L * pi sin^2(theta_max) * cos(theta) unnormalized, intensity * cos(theta) normalized
    irradiance = 2.0 * np.cos(theta) * (1.0 if normalize else np.pi * np.sin(np.radians(2.5)) ** 2)
    expected = 0.5 / np.pi * irradiance
    assert res.beauty[..., :3].mean() == pytest.approx(expected, rel=2e-3)
    np.testing.assert_allclose(res.beauty[..., 3], 1.0)  # alpha: every primary ray hit the plane
    assert res.warnings == ()


def test_white_furnace_conserves_energy():
    frame = ts.frame_from_meshes([ts.uv_sphere(1.0, 24, 48)], materials=(lambert(1.0),), material_index=[0], lights=(dome(),))
    cam = ts.look_at_camera((0, -4, 0), (0, 0, 0), width=32, height=32, vertical_fov_deg=40)
    res = render_frame(frame, cam, RenderConfig(spp=32))
    rgb = res.beauty[..., :3]
    assert rgb.mean() == pytest.approx(1.0, abs=2e-3)
    # background pixels see the dome itself; sphere pixels reflect exactly what they receive
    sphere = res.object_id == 0
    assert sphere.mean() > 0.3
    assert rgb[sphere].mean() == pytest.approx(1.0, abs=3e-3)
    assert np.percentile(rgb[sphere], 5) > 0.95


def test_glass_furnace_conserves_energy():
    frame = ts.frame_from_meshes([ts.uv_sphere(1.0, 24, 48)], materials=(ts.GLASS_CLEAR,), material_index=[0], lights=(dome(),))
    cam = ts.look_at_camera((0, -4, 0), (0, 0, 0), width=24, height=24, vertical_fov_deg=40)
    res = render_frame(frame, cam, RenderConfig(spp=32, max_depth=16))
    assert res.beauty[..., :3].mean() == pytest.approx(1.0, abs=3e-3)


def test_glass_slab_transmission_matches_fresnel_series():
    """Normal incidence through a slab: T = (1 - F)^2 * sum_{k<=K} F^(2k), K = (max_depth - 2) // 2.

    F = ((n - 1) / (n + 1))^2 = 0.04 for n = 1.5; the 1/eta^2 radiance factors of entering and
    leaving cancel. The camera sees a rect light of radiance 1 behind the slab, nothing else.
    """
    backlight = Light("/back", "rect", ts.translate(0, 0, -2) @ ts.rotate_x(np.pi), (1.0,) * 3, width=20.0, height=20.0)
    frame = ts.frame_from_meshes([ts.box((4.0, 4.0, 0.5))], materials=(ts.GLASS_CLEAR,), material_index=[0], lights=(backlight,))
    cam = ts.look_at_camera((0, 0, 5), (0, 0, 0), up=(0, 1, 0), width=32, height=32, orthographic_height=1.0)
    f = 0.04
    for max_depth in (2, 4):
        res = render_frame(frame, cam, RenderConfig(spp=64, max_depth=max_depth))
        k = (max_depth - 2) // 2
        expected = (1 - f) ** 2 * sum(f ** (2 * i) for i in range(k + 1))
        # binomial noise of the Fresnel choice over 65536 samples: sigma ~ 0.001
        assert res.beauty[..., 0].mean() == pytest.approx(expected, abs=3e-3)
    assert abs(expected - (1 - f) / (1 + f)) < 1e-5  # K=1 already holds the whole series


@pytest.mark.parametrize("treat_as_point", [False, True])
@pytest.mark.parametrize("normalize", [False, True])
def test_sphere_light_irradiance(normalize, treat_as_point):
    r, d, radiance, rho = 0.5, 2.0, 3.0, 0.5
    light = Light("/bulb", "sphere", ts.translate(0, 0, d), (radiance,) * 3, radius=r, normalize=normalize,
                  treat_as_point=treat_as_point)
    res = render_frame(plane_under(light, rho), PATCH_CAMERA, RenderConfig(spp=32, max_depth=1))
    emitted = radiance / (4 * np.pi * r * r) if normalize else radiance
    # E = pi L (r/d)^2 straight below a sphere; outgoing radiance rho / pi * E
    assert res.beauty[..., 0].mean() == pytest.approx(rho * emitted * (r / d) ** 2, rel=2e-3)


@pytest.mark.parametrize("normalize", [False, True])
def test_rect_and_disk_light_irradiance(normalize):
    a, b, h, radiance, rho = 1.0, 2.0, 1.5, 3.0, 0.5

    def corner_form_factor(x, y):  # differential area below a corner of an x-by-y parallel rectangle at height 1
        return (x / np.sqrt(1 + x * x) * np.arctan(y / np.sqrt(1 + x * x))
                + y / np.sqrt(1 + y * y) * np.arctan(x / np.sqrt(1 + y * y))) / (2 * np.pi)

    rect = Light("/rect", "rect", ts.translate(0, 0, h), (radiance,) * 3, width=a, height=b, normalize=normalize)
    res = render_frame(plane_under(rect, rho), PATCH_CAMERA, RenderConfig(spp=128, max_depth=1))
    emitted = radiance / (a * b) if normalize else radiance
    irradiance = np.pi * emitted * 4 * corner_form_factor(a / 2 / h, b / 2 / h)
    assert res.beauty[..., 0].mean() == pytest.approx(rho / np.pi * irradiance, rel=3e-3)

    radius = 0.7
    disk = Light("/disk", "disk", ts.translate(0, 0, h), (radiance,) * 3, radius=radius, normalize=normalize)
    res = render_frame(plane_under(disk, rho), PATCH_CAMERA, RenderConfig(spp=128, max_depth=1))
    emitted = radiance / (np.pi * radius**2) if normalize else radiance
    # E = pi L R^2 / (h^2 + R^2) on the axis of a disk
    assert res.beauty[..., 0].mean() == pytest.approx(rho * emitted * radius**2 / (h * h + radius**2), rel=3e-3)


def test_one_sided_rect_light_is_dark_behind():
    up = Light("/rect", "rect", ts.translate(0, 0, 1.5) @ ts.rotate_x(np.pi), (3.0,) * 3)  # emits upwards, away from the plane
    res = render_frame(plane_under(up), PATCH_CAMERA, RenderConfig(spp=8, max_depth=1))
    assert res.beauty[..., :3].max() == 0.0


def test_no_light_uses_default_dome_and_warns():
    frame = ts.frame_from_meshes([ts.uv_sphere(1.0, 12, 24)], materials=(lambert(1.0),), material_index=[0])
    cam = ts.look_at_camera((0, -4, 0), (0, 0, 0), width=16, height=16)
    res = render_frame(frame, cam, RenderConfig(spp=8))
    assert any("no usable light" in w for w in res.warnings)
    assert res.beauty[..., :3].mean() == pytest.approx(1.0, abs=0.01)


def test_emissive_surface_and_glossy_metal_stay_bounded():
    emitter = Material(diffuse_color=(0, 0, 0), emissive_color=(2.0, 1.0, 0.5), use_specular_workflow=True)
    metal = Material(diffuse_color=(0.9, 0.9, 0.9), metallic=1.0, roughness=0.2)
    frame = ts.frame_from_meshes(
        [ts.uv_sphere(0.5, 12, 24).transformed(ts.translate(0, 0, 1.0)), ts.quad(6, 6)],
        materials=(emitter, metal), material_index=[0, 1],
    )
    cam = ts.look_at_camera((0, -4, 2), (0, 0, 0.5), width=24, height=24)
    res = render_frame(frame, cam, RenderConfig(spp=16))
    emit = (res.crypto_ids[..., 0] == 0) & (res.crypto_coverage[..., 0] == 1.0)  # fully covered pixels
    assert emit.sum() > 20
    np.testing.assert_allclose(res.beauty[..., :3][emit].mean(axis=0), [2.0, 1.0, 0.5], rtol=1e-5)
    floor = res.beauty[..., :3][res.object_id == 1]
    assert 0.0 < floor.mean() < 2.0  # the metal reflects the emitter and the default dome, no more
    assert np.isfinite(res.beauty).all()
