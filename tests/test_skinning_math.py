"""model.skinning against usd-core's own UsdSkel functions (the maths BakeSkinning uses).

Random joints with rotation, non-uniform scale and shear, random influences (several per
point, some zero, unnormalised), both skinning methods: positions, normals and rigid
transforms agree with ``UsdSkel.SkinPoints`` / ``SkinNormals`` / ``SkinTransform`` to
float32 precision (usd-core computes in float32); blend shapes with in-betweens (one below
zero, one above one) agree with ``UsdSkel.BlendShapeQuery`` on a stage built here.
"""

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

from semantics_cli.model import skinning as sk

METHODS = (sk.CLASSIC_LINEAR, sk.DUAL_QUATERNION)


def _rigid(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    m = np.eye(4)
    m[:3, :3] = np.array(Gf.Matrix3d(Gf.Rotation(Gf.Quatd(*q)))).T
    m[:3, 3] = rng.normal(size=3)
    return m


def _joint(rng, scaled):
    """A rigid transform, or one with scale and shear (linear part = random rotation @ random SPD @ rotation)."""
    m = _rigid(rng)
    if scaled:
        shear = np.eye(3) + 0.3 * rng.normal(size=(3, 3))
        m[:3, :3] = m[:3, :3] @ (shear @ shear.T) @ _rigid(rng)[:3, :3]
    return m


def _gf4(m):
    return Gf.Matrix4d(np.asarray(m).T.tolist())


def _vt4(ms):
    return Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(np.asarray(ms).transpose(0, 2, 1)))


def _inv_t(m):
    return np.linalg.inv(m[:3, :3]).T


def _case(seed, scaled, n=400, joints=7, k=4):
    rng = np.random.default_rng(seed)
    xforms = np.stack([_joint(rng, scaled) for _ in range(joints)])
    geom_bind = _joint(rng, True)
    points = rng.normal(size=(n, 3))
    indices = rng.integers(0, joints, size=(n, k))
    weights = rng.uniform(0.0, 1.0, size=(n, k))
    weights[rng.uniform(size=(n, k)) < 0.2] = 0.0
    return rng, xforms, geom_bind, points, indices, weights


def _usd_influences(indices, weights):
    return (Vt.IntArray.FromNumpy(indices.reshape(-1).astype(np.int32)),
            Vt.FloatArray.FromNumpy(weights.reshape(-1).astype(np.float32)))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("scaled", [False, True])
def test_points_match_usdskel(method, scaled):
    _, xforms, geom_bind, points, indices, weights = _case(1, scaled)
    mine = sk.skin_points(points, geom_bind, xforms, indices, weights, method)
    ref = Vt.Vec3fArray.FromNumpy(points.astype(np.float32))
    assert UsdSkel.SkinPoints(method, _gf4(geom_bind), _vt4(xforms), *_usd_influences(indices, weights),
                              indices.shape[1], ref)
    ref = np.asarray(ref, dtype=np.float64)
    scale = np.abs(ref).max()
    assert np.abs(mine - ref).max() < 2e-6 * scale


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("scaled", [False, True])
def test_normals_match_usdskel(method, scaled):
    rng, xforms, geom_bind, _, indices, weights = _case(2, scaled)
    normals = rng.normal(size=(indices.shape[0], 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    mine = sk.skin_normals(normals, geom_bind, xforms, indices, weights, method)
    ref = Vt.Vec3fArray.FromNumpy(normals.astype(np.float32))
    assert UsdSkel.SkinNormals(
        method, Gf.Matrix3d(_inv_t(geom_bind).T.tolist()),
        Vt.Matrix3dArray.FromNumpy(np.ascontiguousarray(np.stack([_inv_t(x).T for x in xforms]))),
        *_usd_influences(indices, weights), indices.shape[1], ref)
    assert np.abs(mine - np.asarray(ref)).max() < 2e-5
    assert np.allclose(np.linalg.norm(mine, axis=1), 1.0)


@pytest.mark.parametrize("method", METHODS)
def test_face_varying_normals_use_their_points_influences(method):
    rng, xforms, geom_bind, _, indices, weights = _case(3, True, n=30)
    corner_points = rng.integers(0, 30, size=90)
    normals = rng.normal(size=(90, 3))
    fv = sk.skin_normals(normals, geom_bind, xforms, indices, weights, method, point_of_normal=corner_points)
    per_corner = sk.skin_normals(normals, geom_bind, xforms, indices[corner_points], weights[corner_points], method)
    assert np.allclose(fv, per_corner)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("k", [1, 3])
def test_rigid_transform_matches_usdskel(method, k):
    rng, xforms, geom_bind, _, _, _ = _case(4, True)
    indices = rng.integers(0, xforms.shape[0], size=k)
    weights = np.ones(1) if k == 1 else rng.uniform(0.1, 1.0, size=k)
    mine = sk.skin_transform(geom_bind, xforms, indices, weights, method)
    ref = UsdSkel.SkinTransform(method, _gf4(geom_bind), _vt4(xforms), Vt.IntArray(indices.tolist()),
                                Vt.FloatArray(weights.tolist()))
    ref = np.asarray(ref).T
    assert np.abs(mine - ref).max() < 2e-6 * np.abs(ref).max()
    # a rigid binding is the same as skinning every point with the one influence row
    p = rng.normal(size=(5, 3))
    pts = sk.skin_points(p, geom_bind, xforms, indices[None], weights[None], method)
    if method == sk.CLASSIC_LINEAR:
        assert np.allclose(pts, p @ mine[:3, :3].T + mine[:3, 3])


def test_dual_quaternion_keeps_volume_where_linear_blend_collapses():
    """Two joints twisted 180 degrees apart: halfway, linear blend collapses a ring onto its axis, DQS does not."""
    twist = np.eye(4)
    twist[:3, :3] = np.diag([1.0, -1.0, -1.0])  # 180 degrees about x
    xforms = np.stack([np.eye(4), twist])
    angle = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
    ring = np.stack([np.zeros(16), np.cos(angle), np.sin(angle)], axis=1)
    idx = np.tile([0, 1], (16, 1))
    w = np.full((16, 2), 0.5)
    lbs = sk.skin_points(ring, np.eye(4), xforms, idx, w, sk.CLASSIC_LINEAR)
    dqs = sk.skin_points(ring, np.eye(4), xforms, idx, w, sk.DUAL_QUATERNION)
    assert np.allclose(np.linalg.norm(lbs[:, 1:], axis=1), 0.0)
    assert np.allclose(np.linalg.norm(dqs[:, 1:], axis=1), 1.0)


def test_out_of_range_joint_is_refused():
    with pytest.raises(ValueError, match="out of range"):
        sk.skin_points(np.zeros((2, 3)), np.eye(4), np.tile(np.eye(4), (2, 1, 1)), [[0], [2]], [[1.0], [1.0]])


# ------------------------------------------------------------------ blend shapes
def _blend_stage(tmp_path, rng, n):
    stage = Usd.Stage.CreateNew(str(tmp_path / "shapes.usda"))
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Mesh")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(rng.normal(size=(n, 3)).astype(np.float32)))
    names = ["plain", "sparse", "inbetweens"]
    specs = {}
    for name in names:
        shape = UsdSkel.BlendShape.Define(stage, f"/Root/Mesh/{name}")
        idx = np.sort(rng.choice(n, size=n // 3, replace=False)) if name != "plain" else None
        size = n if idx is None else idx.size
        offsets = rng.normal(size=(size, 3)).astype(np.float32)
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(offsets))
        subs = [(1.0, offsets.astype(np.float64), None)]
        if idx is not None:
            shape.CreatePointIndicesAttr(Vt.IntArray(idx.tolist()))
        if name == "inbetweens":
            for label, weight in (("low", -0.4), ("mid", 0.3), ("high", 1.7)):
                ib = shape.CreateInbetween(label)
                ib.SetWeight(weight)
                ib_offsets = rng.normal(size=(size, 3)).astype(np.float32)
                ib.SetOffsets(Vt.Vec3fArray.FromNumpy(ib_offsets))
                subs.append((weight, ib_offsets.astype(np.float64), None))
        specs[name] = (subs, idx)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateBlendShapesAttr(names)
    binding.CreateBlendShapeTargetsRel().SetTargets([f"/Root/Mesh/{name}" for name in names])
    table = sk.BlendShapes.build([specs[m][0] for m in names], [specs[m][1] for m in names], n)
    return stage, UsdSkel.BlendShapeQuery(binding), table, np.asarray(mesh.GetPointsAttr().Get(), np.float64)


@pytest.mark.parametrize("weights", [
    [0.5, 0.0, 0.7],
    [1.0, 1.0, 1.0],
    [0.2, -0.3, -0.8],  # below the lowest in-between: extrapolated from (-0.4, 0)
    [1.3, 0.8, 0.15],  # between the null shape and an in-between
    [0.0, 2.0, 1.2],  # between the primary and the in-between above it
    [0.0, 0.0, 2.5],  # above every sub-shape: extrapolated from (1, 1.7)
    [0.0, 0.0, 0.3],  # exactly on an in-between
])
def test_blend_shapes_match_usdskel(tmp_path, weights):
    rng = np.random.default_rng(5)
    stage, query, table, rest = _blend_stage(tmp_path, rng, 60)  # the stage outlives the query
    mine = sk.sub_shape_weights(np.asarray(weights), table)
    ref_weights, ref_shapes, ref_subs = query.ComputeSubShapeWeights(Vt.FloatArray(weights))
    # same weight per (blend shape, sub-shape weight): USD numbers its sub-shapes in another order
    ref = {}
    for w, b, s in zip(ref_weights, ref_shapes, ref_subs, strict=True):
        if w != 0.0:  # USD lists a shape without in-betweens even at weight 0
            ref[(int(b), round(float(_sub_weight(query, int(s))), 6))] = float(w)
    got = {}
    for b in range(table.num_shapes):
        first, count = table.shape_sub_first[b], table.shape_sub_count[b]
        for r in range(count):
            if mine[first + r] != 0.0:
                got[(b, round(float(table.shape_sub_weights[b, r]), 6))] = float(mine[first + r])
    assert got.keys() == ref.keys()
    assert all(abs(got[key] - ref[key]) < 1e-6 for key in ref)
    points, _ = sk.apply_blend_shapes(rest, mine, table)
    ref_points = Vt.Vec3fArray.FromNumpy(rest.astype(np.float32))
    assert query.ComputeDeformedPoints(ref_weights, ref_shapes, ref_subs, query.ComputeBlendShapePointIndices(),
                                       query.ComputeSubShapePointOffsets(), ref_points)
    assert np.abs(points - np.asarray(ref_points)).max() < 1e-5


def _sub_weight(query, sub_index):
    """The weight of USD's sub-shape ``sub_index``: 1 for a primary, an in-between's own weight otherwise."""
    inbetween = query.GetInbetween(sub_index)
    return inbetween.GetWeight() if inbetween else 1.0


def test_inactive_blend_shape_moves_nothing():
    """An inactive target has no sub-shapes (UsdSkel's own query indexes the next shape's then)."""
    table = sk.BlendShapes.build([[], [(1.0, np.ones((2, 3)), None)]], [None, None], 2)
    sub = sk.sub_shape_weights(np.array([0.9, 0.5]), table)
    points, _ = sk.apply_blend_shapes(np.zeros((2, 3)), sub, table)
    assert np.allclose(points, 0.5)


def test_blend_shape_offsets_that_do_not_fit_are_refused():
    with pytest.raises(ValueError, match="offsets"):
        sk.BlendShapes.build([[(1.0, np.zeros((3, 3)), None)]], [np.array([0, 1])], 10)
    with pytest.raises(ValueError, match="out of range"):
        sk.BlendShapes.build([[(1.0, np.zeros((2, 3)), None)]], [np.array([0, 10])], 10)


def test_normal_offsets_renormalise():
    table = sk.BlendShapes.build([[(1.0, np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]))]], [np.array([1])], 2)
    normals = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    _, moved = sk.apply_blend_shapes(np.zeros((2, 3)), np.array([0.0, 1.0]), table, normals)
    assert np.allclose(moved, [[1.0, 0.0, 0.0], [np.sqrt(0.5), np.sqrt(0.5), 0.0]])
