"""The own Embree 4 binding (render/embree/) against embreex's TriangleMesh path, the tested reference.

Real Embree both ways (the same libembree4), real USD stages built here; the
expected values come from embreex (the same triangles must give the same hits,
bit for bit) or from the brute-force numpy accelerator.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import Light
from semantics_cli.render import RenderConfig, kernels, make_accelerator, render_frame
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.render.embree import binding_problem
from semantics_cli.render.testscenes import box, frame_from_meshes, translate, uv_sphere

pytestmark = pytest.mark.skipif(binding_problem() is not None, reason=f"no Embree binding: {binding_problem()}")


def _accelerators(frame):
    from semantics_cli.render.accel_embree import Accelerator as Reference
    from semantics_cli.render.embree.accelerator import Accelerator as Binding

    return Reference(frame), Binding(frame)


def _camera(w=96, h=72, z=15.0, y=0.0):
    m = np.eye(4)
    m[:3, 3] = [0.0, y, z]
    return Camera("", m, "perspective", 35.0, 36.0, 27.0, 0.0, 0.0, 0.1, 200.0, w, h)


def _frame():
    meshes = [
        uv_sphere(1.0, 10, 20).transformed(translate(0.0, 0.0, 0.0)),
        box((1.0, 2.0, 0.5)).transformed(translate(2.5, 0.0, 0.0)),
        uv_sphere(0.4, 6, 12).transformed(translate(-2.0, 1.0, 0.5)),
        box((8.0, 0.2, 8.0)).transformed(translate(0.0, -1.5, 0.0)),
    ]
    return frame_from_meshes(meshes, dynamic=[False, True, False, False])


def test_probe_reports_the_library():
    from semantics_cli.render.embree import library

    facts = library.device().facts
    assert facts.version.startswith("4.")
    # embreex's wheel: one instance level (an instance of an instance is dropped), 4- and 8-wide native packets
    assert facts.instance_levels in (1, 2)
    assert set(facts.native_packets) <= {4, 8, 16}


def test_same_hits_as_embreex_on_triangles():
    """intersect (every field), closest_objects and occluded, robust and fast, camera and random rays."""
    frame = _frame()
    ref, bind = _accelerators(frame)
    cam = _camera()
    rays = generate_camera_rays(cam, np.arange(cam.width * cam.height), np.array([0.5, 0.5]))
    rng = np.random.default_rng(3)
    o = rng.uniform(-4, 4, (3, 20000))
    d = rng.normal(size=(3, 20000)).astype(np.float32)
    d /= np.linalg.norm(d, axis=0)
    for origins, dirs, tmax in ((rays.origins, rays.directions, rays.tmax), (o, d, np.inf), (o, d, 1.5)):
        for robust in (True, False):
            a = ref.intersect(origins, dirs, tmax, robust)
            b = bind.intersect(origins, dirs, tmax, robust)
            assert 0.05 < a.hit.mean() < 0.99
            for name in ("t", "prim", "object", "ng"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
            assert np.array_equal(a.u[a.hit], b.u[b.hit]) and np.array_equal(a.v[a.hit], b.v[b.hit])
            assert np.array_equal(ref.occluded(origins, dirs, tmax, robust), bind.occluded(origins, dirs, tmax, robust))
        assert np.array_equal(ref.closest_objects(origins, dirs, tmax), bind.closest_objects(origins, dirs, tmax))
    # the moving part is a part of its own in both (static + dynamic, the same parts built)
    assert (ref.static_builds, ref.dynamic_builds) == (bind.static_builds, bind.dynamic_builds)


def test_packets_give_the_single_ray_hits():
    from semantics_cli.render.embree import kernels as ek
    from semantics_cli.render.embree import library

    frame = dataclasses.replace(_frame(), dynamic=None)  # one part of every triangle
    _, bind = _accelerators(frame)
    cam = _camera(61, 37)  # not a multiple of any packet width
    rays = generate_camera_rays(cam, np.arange(cam.width * cam.height), np.array([0.5, 0.5]))
    o, d, tfar = bind.prepare_rays(rays.origins, rays.directions, rays.tmax)
    scene = bind._whole_part().scene_for(True)
    addr = library.library().addresses
    one = ek.closest_prims(addr["rtcIntersect1"], scene.handle, o, d, tfar.copy())
    assert (one >= 0).mean() > 0.05
    for width in (4, 8, 16):
        got = ek.closest_prims_packets(addr[f"rtcIntersect{width}"], scene.handle, o, d, tfar.copy(), width)
        assert np.array_equal(got, one), width


@pytest.mark.parametrize("compiled", [True, False], ids=["kernels", "numpy"])
def test_renders_are_pixel_identical_to_embreex(compiled, monkeypatch):
    """ids, depth, normals and the beauty for a fixed seed: the same bytes through either accelerator."""
    if compiled and not kernels.COMPILED:
        pytest.skip("numba kernels not available")
    monkeypatch.setattr(kernels, "ACTIVE", compiled)
    frame = _frame()
    frame.lights = (Light("/Sun", "distant", np.eye(4), (2.0, 2.0, 2.0)), Light("/Sky", "dome", np.eye(4), (0.3,) * 3))
    cam = _camera(48, 36)
    cfg = RenderConfig(aovs=frozenset({"beauty", "object_id", "depth", "normal"}), spp=4, max_depth=4, seed=7)
    ref, bind = _accelerators(frame)
    a = render_frame(frame, cam, cfg, accel=ref)
    b = render_frame(frame, cam, cfg, accel=bind)
    for name in ("beauty", "object_id", "depth", "normal"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.beauty[..., :3].mean() > 0.01 and len(np.unique(a.object_id)) == 5


def test_backend_choice_and_the_fallback_note(monkeypatch):
    from semantics_cli.render import embree

    frame = _frame()
    assert make_accelerator(frame, "embree").binding == "embree4"
    assert make_accelerator(frame, "embreex").binding == "embreex"
    monkeypatch.setenv(embree.ENV, "embreex")
    assert make_accelerator(frame, "embree").binding == "embreex"
    monkeypatch.setenv(embree.ENV, "nonsense")
    with pytest.raises(Exception, match="SCENESEM_EMBREE"):
        make_accelerator(frame, "embree")
