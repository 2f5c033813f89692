"""semantics/geometry: transform decomposition, block-centre rays and distances, neighbour search."""

from __future__ import annotations

import numpy as np
from conftest import look_camera

import semantics_cli.usd
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.pipeline.semantics import geometry as sem

# pxr must load after semantics_cli.usd (it registers the schema plugin); this
# statement keeps the import sorter from moving pxr above it
PLUGIN_DIR = semantics_cli.usd.SCHEMA_DIR

from pxr import Gf, Usd, UsdGeom  # noqa: E402


def rot_xyz(deg) -> np.ndarray:
    """R = Rz @ Ry @ Rx for (k, 3) angles in degrees."""
    a = np.radians(np.asarray(deg, dtype=np.float64)).reshape(-1, 3)
    cx, cy, cz = np.cos(a).T
    sx, sy, sz = np.sin(a).T
    one, zero = np.ones_like(cx), np.zeros_like(cx)
    rx = np.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], 1).reshape(-1, 3, 3)
    ry = np.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], 1).reshape(-1, 3, 3)
    rz = np.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], 1).reshape(-1, 3, 3)
    return rz @ ry @ rx


def trs(t, r_deg, s) -> np.ndarray:
    t, s = np.asarray(t, float).reshape(-1, 3), np.asarray(s, float).reshape(-1, 3)
    m = np.tile(np.eye(4), (t.shape[0], 1, 1))
    m[:, :3, :3] = rot_xyz(r_deg) @ (s[:, :, None] * np.eye(3))
    m[:, :3, 3] = t
    return m


def quat_to_matrix(q) -> np.ndarray:
    w, x, y, z = np.asarray(q).T
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=1).reshape(-1, 3, 3)  # fmt: skip


# ----------------------------------------------------------------- transforms
def test_decompose_recovers_random_trs():
    rng = np.random.default_rng(1)
    n = 500
    t = rng.normal(size=(n, 3)) * 10
    r = np.stack([rng.uniform(-180, 180, n), rng.uniform(-89, 89, n), rng.uniform(-180, 180, n)], axis=1)
    s = rng.uniform(0.1, 5, size=(n, 3))
    out = sem.decompose_transforms(trs(t, r, s))
    assert np.allclose(out.translate, t) and np.allclose(out.scale, s)
    assert np.allclose(out.rotate_xyz, r, atol=1e-7)
    assert np.allclose(out.rotation, rot_xyz(r), atol=1e-9)
    assert np.allclose(quat_to_matrix(out.orientation), out.rotation, atol=1e-9)
    assert (out.orientation[:, 0] >= 0).all() and np.allclose(np.linalg.norm(out.orientation, axis=1), 1)


def test_decompose_matches_usd_xform_ops():
    stage = Usd.Stage.CreateInMemory()
    cases = [((1, 2, 3), (10, 20, 30), (1, 2, 3)), ((-4, 0, 0.5), (-120, 45, 170), (0.5, 0.5, 2)),
             ((0, 0, 0), (0, 90, 0), (1, 1, 1))]
    mats = []
    for i, (t, r, s) in enumerate(cases):
        x = UsdGeom.Xform.Define(stage, f"/x{i}")
        x.AddTranslateOp().Set(Gf.Vec3d(*t))
        x.AddRotateXYZOp().Set(Gf.Vec3f(*r))
        x.AddScaleOp().Set(Gf.Vec3f(*s))
        m = x.ComputeLocalToWorldTransform(Usd.TimeCode.Default())
        mats.append(np.array(m, dtype=np.float64).T)  # USD rows -> column vectors
    out = sem.decompose_transforms(np.stack(mats))
    assert np.allclose(out.translate, [c[0] for c in cases], atol=1e-6)
    assert np.allclose(out.scale, [c[2] for c in cases], atol=1e-6)
    # gimbal lock (y = 90): other angles are folded into x, the rotation is the same
    assert np.allclose(out.rotate_xyz[:2], [c[1] for c in cases[:2]], atol=1e-4)
    assert np.allclose(out.rotate_xyz[2], [0, 90, 0], atol=1e-4)
    assert np.allclose(rot_xyz(out.rotate_xyz), rot_xyz([c[1] for c in cases]), atol=1e-6)


def test_mirror_gets_one_negative_scale():
    m = trs([[1, 2, 3], [0, 0, 0]], [[30, -20, 10], [0, 0, 0]], [[2, 3, -4], [-1, 1, 1]])
    out = sem.decompose_transforms(m)
    assert np.allclose(np.linalg.det(out.rotation), 1)
    recon = out.rotation @ (out.scale[:, :, None] * np.eye(3))
    assert np.allclose(recon, m[:, :3, :3])
    assert (np.sign(out.scale) < 0).sum(axis=1).tolist() == [1, 1]
    assert np.allclose(out.rotate_xyz[1], 0) and np.allclose(out.scale[1], [-1, 1, 1])
    assert np.allclose(out.scale[0], [2, 3, -4]) and np.allclose(out.rotate_xyz[0], [30, -20, 10])


def test_zero_scale_is_never_nan():
    flat = trs([1, 2, 3], [0, 0, 45], [2, 0, 1])  # one flat axis: rotation from the other two
    line = trs([0, 0, 0], [0, 0, 45], [2, 0, 0])  # rank one: identity rotation
    zero = np.eye(4)[None].copy()
    zero[0, :3, :3] = 0.0
    out = sem.decompose_transforms(np.concatenate([flat, line, zero]))
    for arr in (out.translate, out.rotate_xyz, out.orientation, out.scale, out.rotation):
        assert np.isfinite(arr).all()
    assert np.allclose(out.rotate_xyz[0], [0, 0, 45]) and np.allclose(out.scale[0], [2, 0, 1])
    assert np.allclose(out.rotation[0] @ np.diag(out.scale[0]), flat[0, :3, :3])
    assert np.allclose(out.rotation[1], np.eye(3)) and np.allclose(out.scale[1], [2, 0, 0])
    assert np.allclose(out.rotation[2], np.eye(3)) and np.allclose(out.scale[2], 0)
    assert np.allclose(out.orientation[2], [1, 0, 0, 0])


def test_shear_is_discarded_for_the_polar_rotation():
    m = np.eye(4)[None].copy()
    m[0, 0, 1] = 0.3  # x-y shear
    out = sem.decompose_transforms(m)
    assert np.allclose(out.rotation[0] @ out.rotation[0].T, np.eye(3))
    assert np.isfinite(out.scale).all() and (out.scale > 0).all()


# -------------------------------------------------------------- world space
def test_point_ray_distances():
    o = np.zeros((3, 3))
    d = np.tile([0.0, 0.0, -1.0], (3, 1))
    p = np.array([[3.0, 4.0, -10.0], [0.0, 0.0, 5.0], [0.0, 2.0, 0.0]])
    to_o, to_ray = sem.point_ray_distances(p, o, d)
    assert np.allclose(to_o, [np.sqrt(125), 5, 2]) and np.allclose(to_ray, [5, 5, 2])  # behind: distance to origin


def test_block_centre_rays_start_on_the_near_plane():
    cam = look_camera(width=64, height=48, near=0.5)
    grid = BlockGrid(8, "seed", 64, 48)
    o, d = sem.block_centre_rays(grid, cam)
    assert o.shape == (grid.num_blocks, 3) and np.allclose(o[:, 2], -0.5)
    assert np.allclose(np.linalg.norm(d, axis=1), 1)
    pix, _, _ = cam.project(o + d)
    b = grid.block_pixel_bounds(np.arange(grid.num_blocks))
    assert np.allclose(pix, np.stack([(b[:, 0] + b[:, 2]) / 2, (b[:, 1] + b[:, 3]) / 2], axis=1))


def test_neighbour_lists_match_brute_force():
    rng = np.random.default_rng(2)
    pos = rng.uniform(-10, 10, size=(40, 3))
    present = rng.random(40) > 0.2
    pos[3] = np.nan  # a missing prim
    lists = sem.neighbour_lists(pos, present, 6.0)
    for i in range(40):  # test-side reference
        idx, dist = lists[i]
        if not present[i] or i == 3:
            assert idx.size == 0
            continue
        d = np.linalg.norm(pos - pos[i], axis=1)
        want = [j for j in np.argsort(d, kind="stable") if j != i and present[j] and j != 3 and d[j] <= 6.0]
        assert idx.tolist() == want and np.allclose(dist, d[want])

