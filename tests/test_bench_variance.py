"""The variance section's tally: every sample's radiance split by the event that added it, the render unchanged."""

import numpy as np
import pytest

from semantics_cli.model.scene import Light, Material
from semantics_cli.render import RenderConfig, accel, make_accelerator, render_frame, testscenes
from semantics_cli.tools.bench.variance import CATEGORIES, tally_render

pytestmark = pytest.mark.skipif(not accel.has_embree, reason="needs Embree")


def _caustic_scene():
    """A floor under a glass ball, a small bright sphere light above it: the ball focuses a caustic on the floor."""
    floor = testscenes.quad(6.0, 6.0)
    ball = testscenes.uv_sphere(0.6, 24, 48).transformed(testscenes.translate(0.0, 0.0, 0.8))
    mats = (Material(path="/floor", diffuse_color=(0.6, 0.6, 0.6), roughness=1.0), testscenes.GLASS_CLEAR)
    lights = (Light(path="/bulb", kind="sphere", world_from_light=testscenes.translate(0.3, 0.0, 3.0),
                    radiance=(300.0, 300.0, 300.0), radius=0.2),)
    frame = testscenes.frame_from_meshes([floor, ball], ["/floor", "/ball"], mats, [0, 1], lights)
    camera = testscenes.look_at_camera((3.0, -3.0, 2.5), (0.0, 0.0, 0.3), width=40, height=30)
    return frame, camera


def test_the_categories_add_up_to_the_image_and_find_the_caustic():
    frame, camera = _caustic_scene()
    rc = RenderConfig(spp=16, max_depth=6, aovs=frozenset({"beauty"}), filter="gaussian", light_paths=0.0)
    summary, result = tally_render(frame, camera, rc, make_accelerator(frame))
    image = result.beauty[..., :3].astype(np.float64).mean(axis=-1)
    assert np.allclose(summary["image"], image, rtol=1e-5, atol=1e-6)
    share = dict(zip(CATEGORIES, summary["mean_share"], strict=True))
    assert share["caustic (light after glass, D before)"] > 0 and share["NEE local light"] > 0
    assert sum(share.values()) == pytest.approx(1.0)
    # the tally left the renderer as it was: the same render without it is the same image
    plain = render_frame(frame, camera, rc, accel=make_accelerator(frame))
    assert np.array_equal(plain.beauty, result.beauty)
