"""Instanced frames (FrameScene.instances) read from real PointInstancers and native instances.

The reference is the same stage read without instancing (``instancing="never"``,
the soup of every copy, as scenesem read it before instancing existed): the
instanced frame's :func:`flatten_instances` must be that soup, array for array,
and its copies' bounds the soup's bounds, bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pxr import Gf, Sdf, UsdGeom, Vt

from semantics_cli.model import instances
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import flatten_instances, restrict_frame
from semantics_cli.render.recentre import recentre
from semantics_cli.usd.stage import StageScene
from tests import usd_helpers as H


def _mixed_stage(tmp_path):
    """Plain meshes around two instancers (one mirrored and rotated, one animated) and native instances."""
    stage, path = H.new_stage(tmp_path, "mixed.usda")
    H.add_cube_mesh(stage, "/A/Before", translate=(0, 5, 0))
    H.build_point_instancer(stage)
    rng = np.random.default_rng(0)
    pi = UsdGeom.PointInstancer.Define(stage, "/World/Scatter")
    UsdGeom.Sphere.Define(stage, "/World/Scatter/Protos/S").CreateRadiusAttr(0.3)
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/World/Scatter/Protos/S")])
    n = 40
    pi.CreateProtoIndicesAttr([0] * n)
    pi.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(rng.normal(0, 3, (n, 3)).astype(np.float32)))
    scales = rng.uniform(0.5, 2, (n, 3))
    scales[::3, 0] *= -1  # mirrored copies: the soup flips their winding
    pi.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(scales.astype(np.float32)))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pi.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(q.astype(np.float16)))
    moving = UsdGeom.PointInstancer.Define(stage, "/World/Moving")
    H.add_cube_mesh(stage, "/World/Moving/Protos/C")
    moving.CreatePrototypesRel().SetTargets([Sdf.Path("/World/Moving/Protos/C")])
    moving.CreateProtoIndicesAttr([0] * 4)
    attr = moving.CreatePositionsAttr()
    for t in range(2):
        attr.Set(Vt.Vec3fArray.FromNumpy(rng.normal(0, 3, (4, 3)).astype(np.float32)), t)
    H.add_cube_mesh(stage, "/Proto/Geo/Cube")
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    for i in range(3):
        inst = UsdGeom.Xform.Define(stage, f"/Natives/N{i}")
        inst.AddTranslateOp().Set(Gf.Vec3d(-6.0 + 2 * i, -4, 0))
        inst.GetPrim().GetReferences().AddInternalReference("/Proto")
        inst.GetPrim().SetInstanceable(True)
    H.add_cube_mesh(stage, "/Z/After", translate=(0, -5, 0))
    stage.Save()
    return path


def _assert_frames_equal(a, b):
    for f in dataclasses.fields(b):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name in ("instances", "warnings"):
            continue
        if isinstance(y, np.ndarray):
            assert x.shape == y.shape and x.dtype == y.dtype, f.name
            assert np.array_equal(x, y, equal_nan=y.dtype.kind == "f"), f.name
        else:
            assert x == y, f.name


def test_flattened_instances_are_the_uninstanced_soup(tmp_path):
    path = _mixed_stage(tmp_path)
    inst, soup = StageScene.open(path, instancing="always"), StageScene.open(path, instancing="never")
    for t in (0, 1):  # the moving instancer's second frame too
        a, b = inst.frame(t), soup.frame(t)
        assert len(a.instances) >= 4 and not b.instances
        assert a.triangles.shape[0] + a.num_instanced_triangles == b.triangles.shape[0]
        np.testing.assert_array_equal(a.present, b.present)
        np.testing.assert_array_equal(a.bounds, b.bounds)  # the copies' exact bounds without their soup
        _assert_frames_equal(flatten_instances(a), b)
    assert inst.stats["instanced_objects"] > 40 and soup.stats["instanced_objects"] == 0
    # auto: these small prototypes stay flattened, exactly as never
    _assert_frames_equal(StageScene.open(path).frame(0), soup.frame(0))


def test_copy_bounds_are_the_placed_vertices_bounds():
    rng = np.random.default_rng(5)
    points = rng.normal(size=(777, 3))
    mats = np.tile(np.eye(4), (100, 1, 1))
    mats[:, :3, :3] = rng.normal(size=(100, 3, 3)) * rng.uniform(1e-3, 1e3, (100, 1, 1))
    mats[:, :3, 3] = rng.normal(size=(100, 3)) * 1e4
    _, lin, det = instances.linear_parts(mats)
    placed = instances.place(points, points, np.zeros((0, 3), np.int64), None, lin, mats[:, :3, 3], det)
    np.testing.assert_array_equal(instances.copy_bounds(points, lin, mats[:, :3, 3]), placed.bounds)


def test_restricted_and_recentred_instanced_frames_flatten_like_the_soup(tmp_path):
    path = _mixed_stage(tmp_path)
    a, b = StageScene.open(path, instancing="always").frame(0), StageScene.open(path, instancing="never").frame(0)
    keep = np.arange(a.num_objects) % 3 != 1
    ra, rb = flatten_instances(restrict_frame(a, keep)), restrict_frame(b, keep)
    # the soup keeps every vertex, the restricted instances place only the kept copies: compare world triangles
    np.testing.assert_array_equal(ra.vertices[ra.triangles], rb.vertices[rb.triangles])
    np.testing.assert_array_equal(ra.normals[ra.triangles], rb.normals[rb.triangles])
    np.testing.assert_array_equal(ra.vertices[ra.edges], rb.vertices[rb.edges])
    for name in ("tri_object", "edge_object", "present"):
        np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name))
    cam = Camera("", np.eye(4), "perspective", 35.0, 36.0, 27.0, 0.0, 0.0, 0.1, 100.0, 8, 8)
    origin = np.array([1024.0, 0.0, -2048.0])
    ca, cb = flatten_instances(recentre(a, cam, origin)[0]), recentre(b, cam, origin)[0]
    # the copies move with their transforms: (M p + t) - o against M p + (t - o), equal to rounding
    np.testing.assert_allclose(ca.vertices, cb.vertices, rtol=0, atol=1e-12 * 2048)
    np.testing.assert_array_equal(ca.triangles, cb.triangles)


def test_subdivided_prototypes_are_instanced_as_their_limit_mesh(tmp_path):
    stage, path = H.new_stage(tmp_path, "subdiv_pi.usda")
    H.add_cube_mesh(stage, "/World/PI/Protos/C")
    UsdGeom.Mesh(stage.GetPrimAtPath("/World/PI/Protos/C")).CreateSubdivisionSchemeAttr("catmullClark")
    pi = UsdGeom.PointInstancer.Define(stage, "/World/PI")
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/World/PI/Protos/C")])
    pi.CreateProtoIndicesAttr([0] * 6)
    pi.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(np.c_[np.arange(6) * 3.0, np.zeros((6, 2))].astype(np.float32)))
    stage.Save()
    inst, soup = StageScene.open(path, instancing="always"), StageScene.open(path, instancing="never")
    a, b = inst.frame(0, levels={"/World/PI/Protos/C": 2}), soup.frame(0, levels={"/World/PI/Protos/C": 2})
    (mesh,) = a.instances
    assert mesh.num_copies == 6 and mesh.triangles.shape[0] == 6 * 16 * 2  # level 2: 16 quads per face
    assert a.subdivision_levels == b.subdivision_levels
    _assert_frames_equal(flatten_instances(a), b)
