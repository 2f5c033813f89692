"""Instanced frames traced as Embree instances by the own binding, against the flattened soup.

Real USD stages (``scenesem example instances``' PointInstancer of balls, built
here); hits are compared with embreex on the flattened triangles (the
reference), interactions with the flattened soup's.
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, UsdGeom, Vt

from semantics_cli.model.scene import Light, flatten_instances
from semantics_cli.render import RenderConfig, kernels, make_accelerator, render_frame
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.render.embree import binding_problem
from semantics_cli.render.surface import interact, to_world
from semantics_cli.usd.example_instances import BALL_TRIANGLES, build_instances
from semantics_cli.usd.stage import StageScene
from tests import usd_helpers as H

pytestmark = pytest.mark.skipif(binding_problem() is not None, reason=f"no Embree binding: {binding_problem()}")


def _balls(tmp_path, copies=400, nested=False):
    path = tmp_path / f"balls{'_nested' if nested else ''}.usda"
    build_instances(path, copies, nested=nested)
    stage = StageScene.open(path, instancing="always")
    return stage, stage.frame(1)


@pytest.mark.parametrize("nested", [False, True], ids=["instancer", "nested-instancers"])
def test_instances_hit_like_the_flattened_soup(tmp_path, nested):
    """Embree instances against embreex on the flattened copies: the same objects at every pixel centre away from
    silhouettes, the copy and its world-space interaction at each hit."""
    stage, frame = _balls(tmp_path, 200, nested)
    assert len(frame.instances) == 1 and frame.instances[0].num_copies == 200  # composed into one level
    assert frame.instances[0].triangles.shape[0] == BALL_TRIANGLES and frame.triangles.shape[0] == 2  # the floor
    cam = stage.camera("/Camera", 1, 64, 36)
    rays = generate_camera_rays(cam, np.arange(64 * 36), np.array([0.5, 0.5]))
    acc = make_accelerator(frame, "embree")
    ref = make_accelerator(flatten_instances(frame), "embreex")
    got = acc.intersect(rays.origins, rays.directions, rays.tmax)
    want = ref.intersect(rays.origins, rays.directions, rays.tmax)
    assert acc.binding == "embree4" and got.inst is not None and (got.inst >= 0).mean() > 0.03
    # only rays grazing a silhouette may differ (float32 instance transforms vs pre-transformed triangles)
    assert (got.object == want.object).mean() > 0.995
    both = np.flatnonzero((got.object == want.object) & got.hit)
    copies = got.inst[both]
    inst_hit = copies >= 0
    table = acc.surfaces.instances
    np.testing.assert_array_equal(table.object[copies[inst_hit]], got.object[both][inst_hit])
    np.testing.assert_allclose(got.t[both], want.t[both], rtol=1e-4)
    np.testing.assert_allclose(got.ng[:, both], want.ng[:, both], atol=2e-5)
    # world-space interactions against the flattened soup's
    dirs = rays.directions[:, both]
    h = got.take(both)
    si = to_world(acc.surfaces, interact(acc.surfaces, h.prim, h.u, h.v, h.ng, h.object, dirs), h.inst, h.prim, h.u,
                  h.v, dirs)
    w = want.take(both)
    si_ref = interact(ref.surfaces, w.prim, w.u, w.v, w.ng, w.object, dirs)
    scale = float(np.abs(si_ref.p).max())
    np.testing.assert_allclose(si.p, si_ref.p, atol=1e-4 * scale)
    np.testing.assert_allclose(si.ng, si_ref.ng, atol=2e-5)
    assert np.array_equal(si.front, si_ref.front) and np.array_equal(si.object, si_ref.object)
    assert (np.einsum("ij,ij->j", si.ns, si_ref.ns) > 0.99).all()  # interpolated before vs after the transform
    assert np.array_equal(acc.closest_objects(rays.origins, rays.directions, rays.tmax), got.object)
    assert np.array_equal(acc.occluded(rays.origins, rays.directions, rays.tmax), got.hit)


def test_compiled_instance_interactions_match_numpy(tmp_path, monkeypatch):
    from semantics_cli.render.path import surface_interactions
    from semantics_cli.render.wavefront import FrameContext

    if not kernels.COMPILED:
        pytest.skip("numba kernels not available")
    stage, frame = _balls(tmp_path, 300)
    cam = stage.camera("/Camera", 1, 48, 27)
    acc = make_accelerator(frame, "embree")
    rays = generate_camera_rays(cam, np.arange(48 * 27), np.array([0.5, 0.5]))
    hits = acc.intersect(rays.origins, rays.directions, rays.tmax)
    sel = np.flatnonzero(hits.hit)
    h, dirs = hits.take(sel), rays.directions[:, sel]
    out = {}
    for active in (False, True):
        monkeypatch.setattr(kernels, "ACTIVE", active)
        ctx = FrameContext(frame, cam, RenderConfig(), acc)
        out[active] = surface_interactions(ctx, h, dirs)
    (a, ma), (b, mb) = out[False], out[True]
    assert np.array_equal(ma, mb) and np.array_equal(a.object, b.object) and np.array_equal(a.front, b.front)
    for name in ("p", "ng", "ns", "offset"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-5, atol=1e-6, err_msg=name)


def test_instanced_render_matches_the_flattened_one(tmp_path):
    stage, frame = _balls(tmp_path, 300)
    frame.lights = (Light("/Sun", "distant", np.eye(4), (2.0, 2.0, 2.0)), Light("/Sky", "dome", np.eye(4), (0.4,) * 3))
    cam = stage.camera("/Camera", 1, 64, 36)
    cfg = RenderConfig(aovs=frozenset({"beauty", "object_id", "depth"}), spp=16, max_depth=3, seed=3)
    got = render_frame(frame, cam, cfg, accel=make_accelerator(frame, "embree"))
    flat = flatten_instances(frame)
    want = render_frame(flat, cam, cfg, accel=make_accelerator(flat, "embree"))
    assert (got.object_id == want.object_id).mean() > 0.995
    both = np.isfinite(want.depth) & (got.object_id == want.object_id)
    np.testing.assert_allclose(got.depth[both], want.depth[both], rtol=1e-4)
    # the same samples through the same materials: images agree to float32 shading differences
    assert abs(got.beauty[..., :3].mean() / want.beauty[..., :3].mean() - 1.0) < 2e-3
    assert np.abs(got.beauty - want.beauty).mean() < 0.01 * want.beauty[..., :3].mean()


def test_prototype_scenes_are_kept_across_frames(tmp_path):
    """An animated instancer: the copies' top level is rebuilt per frame, the prototype's own scene once, and the
    static floor's part is reused."""
    stage, path = H.new_stage(tmp_path)
    H.add_cube_mesh(stage, "/Floor", points=[(x * 20, y - 3, z * 20) for x, y, z in H.CUBE_POINTS])
    pi = UsdGeom.PointInstancer.Define(stage, "/PI")
    UsdGeom.Sphere.Define(stage, "/PI/Protos/S")
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/PI/Protos/S")])
    pi.CreateProtoIndicesAttr([0] * 8)
    attr = pi.CreatePositionsAttr()
    for t in range(3):
        attr.Set(Vt.Vec3fArray.FromNumpy(np.stack([np.arange(8) * 3.0 - 12, np.full(8, float(t)),
                                                   np.zeros(8)], 1).astype(np.float32)), t)
    stage.Save()
    s = StageScene.open(path, instancing="always")
    acc = make_accelerator(None, "embree")
    o = np.stack([np.arange(8) * 3.0 - 12, np.zeros(8), np.full(8, 10.0)])
    d = np.tile(np.array([[0.0], [0.0], [-1.0]], np.float32), (1, 8))
    for t in range(3):
        frame = s.frame(t)
        acc.update(frame)
        hits = acc.intersect(o + np.array([[0.0], [t], [0.0]]), d, np.inf)
        assert (hits.inst >= 0).all()
        np.testing.assert_allclose(hits.t, 9.0, rtol=1e-5)  # a unit sphere's front, 10 in front of its centre
    assert acc.prototype_builds == 1 and acc.static_builds == 1 and acc.dynamic_builds == 3


def test_instanced_pipeline_verifies_and_matches_the_flattened_one(tmp_path, monkeypatch):
    """example instances -> encode -> render mask,id -> decode through the CLI, instanced and flattened: the same
    encoded layer bytes, the same mask part, the same semantics JSON bytes, verified."""
    import json

    from click.testing import CliRunner

    from semantics_cli.cli.app import cli
    from semantics_cli.io.exr import read_exr

    runner = CliRunner()
    scene = tmp_path / "balls.usdc"
    assert runner.invoke(cli, ["example", "instances", "--copies", "60", "-o", str(scene)]).exit_code == 0
    outs = {}
    for mode in ("always", "never"):
        monkeypatch.setenv("SCENESEM_INSTANCING", mode)
        folder = tmp_path / mode
        enc, exr = folder / "enc.usda", folder / "b.####.exr"
        for args in (["encode", str(scene), "-o", str(enc), "--method", "exact", "--resolution", "160x90"],
                     ["render", str(enc), "-o", str(exr), "--aovs", "mask,id", "--workers", "1"],
                     ["decode", str(enc), str(exr), "-o", str(folder / "b.####.json")]):
            res = runner.invoke(cli, args)
            assert res.exit_code == 0, res.output
        outs[mode] = (enc.read_bytes(), read_exr(folder / "b.0001.exr"), (folder / "b.0001.json").read_text())
    (enc_a, parts_a, doc_a), (enc_b, parts_b, doc_b) = outs["always"], outs["never"]
    assert enc_a == enc_b  # codes and block lists
    assert np.array_equal(parts_a["mask"].pixels, parts_b["mask"].pixels)  # every id and code pixel
    assert doc_a == doc_b  # the semantics, byte for byte
    doc = json.loads(doc_a)
    assert doc["verification"]["status"] == "verified" and len(doc["objects"]) == 61


def test_caustic_light_paths_through_instanced_glass_match_the_flattened_frame(tmp_path):
    """Glass balls as instanced copies over a diffuse floor, a small sphere light above: the light paths'
    hits on copies are world-space interactions (caustics._interactions), so the caustics they leave on the floor
    equal the flattened frame's."""
    from dataclasses import replace

    from semantics_cli.render import testscenes

    stage, frame = _balls(tmp_path, 60)
    ball = int(frame.material_index[frame.instances[0].copy_object[0]])
    materials = list(frame.materials)
    materials[ball] = replace(testscenes.GLASS_CLEAR, path=materials[ball].path)
    frame.materials = tuple(materials)
    frame.lights = (Light("/Bulb", "sphere", testscenes.translate(0.0, 12.0, -30.0), (400.0,) * 3, radius=0.3),)
    cam = stage.camera("/Camera", 1, 48, 27)
    cfg = RenderConfig(aovs=frozenset({"beauty"}), spp=16, max_depth=4, seed=5, light_paths=2.0)
    got = render_frame(frame, cam, cfg, accel=make_accelerator(frame, "embree")).beauty[..., :3].astype(np.float64)
    flat = flatten_instances(frame)
    want = render_frame(flat, cam, cfg, accel=make_accelerator(flat, "embree")).beauty[..., :3].astype(np.float64)
    dark = render_frame(frame, cam, replace(cfg, light_paths=0.0), accel=make_accelerator(frame, "embree")).beauty
    # the light paths add about 3 % here; instanced and flattened agree to float32 differences (2e-4)
    assert want.mean() > 1.015 * float(dark[..., :3].mean())
    assert abs(got.mean() / want.mean() - 1.0) < 0.003
