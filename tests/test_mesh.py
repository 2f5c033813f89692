"""Triangulation, tessellation and normals (pure numpy)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semantics_cli.model import mesh


def fan_reference(counts, indices, holes=(), left_handed=False):
    """Slow per-face reference: the Hydra fan, written as plainly as possible."""
    tris, faces = [], []
    start = 0
    for f, n in enumerate(counts):
        face = list(indices[start : start + n])
        start += n
        if n < 3 or f in set(holes):
            continue
        for j in range(n - 2):
            a, b, c = face[0], face[j + 1], face[j + 2]
            tris.append((a, c, b) if left_handed else (a, b, c))
            faces.append(f)
    return np.array(tris, dtype=np.int64).reshape(-1, 3), np.array(faces, dtype=np.int64)


def edge_use_counts(triangles):
    """Undirected edge -> number of triangles using it."""
    e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return counts


def directed_edges_unique(triangles):
    """Consistent orientation: each directed edge appears once (its twin reversed)."""
    d = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(d, axis=0).shape[0] == d.shape[0]


def signed_volume(points, triangles):
    p = points[triangles]
    return np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0


# ------------------------------------------------------------- triangulation
def test_quads_and_ngons_match_the_reference():
    counts = np.array([4, 3, 5, 249, 4])
    rng = np.random.default_rng(1)
    indices = rng.integers(0, 400, counts.sum())
    tris, faces = mesh.triangulate(counts, indices)
    ref_t, ref_f = fan_reference(counts, indices)
    assert tris.dtype == np.int64 and faces.dtype == np.int64
    np.testing.assert_array_equal(tris, ref_t)
    np.testing.assert_array_equal(faces, ref_f)
    assert tris.shape == (2 + 1 + 3 + 247 + 2, 3)


def test_holes_and_degenerate_faces_are_dropped():
    counts = np.array([4, 2, 3, 0, 4, 1])
    indices = np.arange(counts.sum())
    tris, faces = mesh.triangulate(counts, indices, holes=np.array([4]))
    ref_t, ref_f = fan_reference(counts, indices, holes=(4,))
    np.testing.assert_array_equal(tris, ref_t)
    np.testing.assert_array_equal(faces, [0, 0, 2])


def test_left_handed_flips_winding():
    counts = np.array([4, 5])
    indices = np.arange(9)
    rh, _ = mesh.triangulate(counts, indices)
    lh, _ = mesh.triangulate(counts, indices, left_handed=True)
    np.testing.assert_array_equal(lh, rh[:, [0, 2, 1]])
    np.testing.assert_array_equal(lh, fan_reference(counts, indices, left_handed=True)[0])


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.integers(0, 9), min_size=0, max_size=30),
    st.booleans(),
    st.data(),
)
def test_triangulation_matches_reference_for_random_topologies(counts, left_handed, data):
    counts = np.array(counts, dtype=np.int64)
    indices = np.arange(int(counts.sum()))[::-1].copy()
    holes = data.draw(st.lists(st.integers(0, max(len(counts) - 1, 0)), max_size=3)) if len(counts) else []
    tris, faces = mesh.triangulate(counts, indices, np.array(holes, dtype=np.int64), left_handed)
    ref_t, ref_f = fan_reference(counts, indices, holes, left_handed)
    np.testing.assert_array_equal(tris, ref_t)
    np.testing.assert_array_equal(faces, ref_f)


def test_validate_topology():
    assert mesh.validate_topology([3, 4], np.arange(7), 7) is None
    assert "sum to 7" in mesh.validate_topology([3, 4], np.arange(6), 7)
    assert "index 7" in mesh.validate_topology([3, 4], np.arange(1, 8), 7)
    assert "index -1" in mesh.validate_topology([3], [0, -1, 1], 7)
    assert "negative" in mesh.validate_topology([3, -1], [0, 1], 7)
    assert "holeIndices" in mesh.validate_topology([3], [0, 1, 2], 3, holes=np.array([1]))


# --------------------------------------------------------------- tessellation
SHAPES = {
    "sphere": lambda: mesh.tessellate_sphere(1.5, 24, 12),
    "cube": lambda: mesh.tessellate_cube(2.0),
    "cylinder": lambda: mesh.tessellate_cylinder(1.0, 1.0, 2.0, "Z", 20),
    "tapered": lambda: mesh.tessellate_cylinder(1.0, 0.4, 3.0, "Y", 20),
    "cone": lambda: mesh.tessellate_cone(1.0, 2.0, "X", 20),
    "capsule": lambda: mesh.tessellate_capsule(0.5, 1.0, "Z", 20, 10),
    "capsule_1": lambda: mesh.tessellate_capsule(0.8, 2.0, "X", 20, 10, radius_top=0.3),
    "plane": lambda: mesh.tessellate_plane(2.0, 3.0, "Y"),
}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_tessellations_are_watertight_and_outward(name):
    points, tris = SHAPES[name]()
    assert points.dtype == np.float64 and tris.dtype == np.int64
    assert (edge_use_counts(tris) == 2).all()
    assert directed_edges_unique(tris)
    assert np.unique(tris).size == points.shape[0]  # no unused vertex
    if name == "plane":
        # front faces +axis (Y), back faces -Y
        n = mesh.triangle_normals(points, tris)
        np.testing.assert_allclose(n[:2], [[0, 1, 0]] * 2, atol=1e-12)
        np.testing.assert_allclose(n[2:], [[0, -1, 0]] * 2, atol=1e-12)
    else:
        assert signed_volume(points, tris) > 0  # outward CCW winding


def test_dimensions_match_the_schemas():
    p, _ = mesh.tessellate_cube(2.0)
    np.testing.assert_allclose([p.min(0), p.max(0)], [[-1, -1, -1], [1, 1, 1]])
    p, _ = mesh.tessellate_sphere(2.0, 32, 16)
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), 2.0)
    np.testing.assert_allclose([p.min(0), p.max(0)], [[-2, -2, -2], [2, 2, 2]])
    p, _ = mesh.tessellate_cylinder(0.5, 0.5, 4.0, "X", 32)
    np.testing.assert_allclose([p[:, 0].min(), p[:, 0].max()], [-2, 2])
    np.testing.assert_allclose([p[:, 1:].min(), p[:, 1:].max()], [-0.5, 0.5])
    p, _ = mesh.tessellate_cone(1.0, 2.0, "Y", 32)
    assert np.isclose(p[:, 1].max(), 1.0) and np.sum(np.isclose(p[:, 1], 1.0)) == 1  # apex at +h/2
    p, _ = mesh.tessellate_capsule(0.5, 1.0, "Z", 32, 16)
    np.testing.assert_allclose([p[:, 2].min(), p[:, 2].max()], [-1.0, 1.0])
    np.testing.assert_allclose(np.abs(p[:, :2]).max(), 0.5)
    p, _ = mesh.tessellate_capsule(0.8, 2.0, "Z", 32, 16, radius_top=0.3)
    slope = 0.25  # (0.8 - 0.3) / 2; end spheres tangent to the frustum (UsdGeomCapsule_1 extent)
    sec = np.sqrt(1 + slope**2)
    np.testing.assert_allclose(
        [p[:, 2].min(), p[:, 2].max()], [-1 - slope * 0.8 - 0.8 * sec, 1 - slope * 0.3 + 0.3 * sec]
    )
    rim = np.isclose(np.abs(p[:, 2]), 1.0)
    np.testing.assert_allclose(
        np.sort(np.unique(np.round(np.linalg.norm(p[rim, :2], axis=1), 12))), [0.3, 0.8]
    )
    # Plane: schema extent (width x for Z/Y, z for X; length y for Z/X, z for Y)
    for axis, lo in {"Z": [-1, -3, 0], "Y": [-1, 0, -3], "X": [0, -3, -1]}.items():
        p, _ = mesh.tessellate_plane(2.0, 6.0, axis)
        np.testing.assert_allclose(p.min(0), lo)
        np.testing.assert_allclose(p.max(0), -np.array(lo, float))


def test_capsule_with_unequal_radii_is_tangent_continuous():
    points, tris = mesh.tessellate_capsule(1.0, 3.0, "Z", 64, 32, radius_top=0.25)
    _, _, normals, _ = mesh.crease_normals(points, tris, 30.0)
    # smooth everywhere: no vertex was split
    assert normals.shape[0] == points.shape[0]


def test_axis_basis_is_hydras():
    p, _ = mesh.tessellate_cylinder(1.0, 1.0, 2.0, "Z", 4)
    px, _ = mesh.tessellate_cylinder(1.0, 1.0, 2.0, "X", 4)
    py, _ = mesh.tessellate_cylinder(1.0, 1.0, 2.0, "Y", 4)
    np.testing.assert_allclose(px, p[:, [2, 0, 1]])  # X: (u, v, spine) -> (Y, Z, X)
    np.testing.assert_allclose(py, p[:, [1, 2, 0]])  # Y: (u, v, spine) -> (Z, X, Y)


def test_invalid_parameters_raise():
    with pytest.raises(ValueError):
        mesh.tessellate_sphere(-1.0)
    with pytest.raises(ValueError):
        mesh.tessellate_cone(1.0, 2.0, "W")
    with pytest.raises(ValueError):
        mesh.Tessellation(slices=2)
    with pytest.raises(ValueError):
        mesh.Tessellation(stacks=1)


def test_tessellation_resolution():
    t = mesh.Tessellation()
    assert (t.slices, t.stacks) == (32, 16)
    p, tri = mesh.tessellate_sphere(1.0, 8, 4)
    assert p.shape == (2 + 3 * 8, 3) and tri.shape == (2 * 8 * 3, 3)


# -------------------------------------------------------------------- normals
def test_vertex_normals_of_a_sphere_point_outward():
    p, tri = mesh.tessellate_sphere(3.0, 32, 16)
    n = mesh.vertex_normals(p, tri)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.min(np.einsum("ij,ij->i", n, p / 3.0)) > 0.99


def test_vertex_normals_are_area_weighted():
    # vertex 0 shared by a big triangle in the xy plane and a small one in the xz plane
    p = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, -1], [-1, 0, 0.0]])
    tri = np.array([[0, 1, 2], [0, 3, 4]])
    n = mesh.vertex_normals(p, tri)
    expected = np.array([0, 0, 100.0]) + np.array([0, 1.0, 0])
    np.testing.assert_allclose(n[0], expected / np.linalg.norm(expected))


def test_crease_normals_split_the_cube_but_not_the_sphere():
    p, tri = mesh.tessellate_cube(2.0)
    sp, stri, sn, src = mesh.crease_normals(p, tri, 30.0)
    assert sp.shape[0] == 24  # 8 corners x 3 faces
    np.testing.assert_allclose(sp, p[src])
    np.testing.assert_allclose(sp[stri], p[tri])  # same triangles in space
    fn = mesh.triangle_normals(sp, stri)
    np.testing.assert_allclose(sn[stri], np.repeat(fn[:, None], 3, axis=1), atol=1e-12)  # flat faces
    p, tri = mesh.tessellate_sphere(1.0, 32, 16)
    sp, _, sn, _ = mesh.crease_normals(p, tri, 30.0)
    assert sp.shape[0] == p.shape[0]
    assert np.einsum("ij,ij->i", sn, p).min() > 0.999  # unit sphere: nearly radial normals
    sp, stri, smooth, _ = mesh.crease_normals(p, tri, 180.0)
    np.testing.assert_array_equal(stri, tri)
    np.testing.assert_allclose(smooth, sn, atol=1e-12)


def test_corner_angles_sum_to_pi():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(30, 3))
    tri = rng.integers(0, 30, (40, 3))
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    np.testing.assert_allclose(mesh.corner_angles(p, tri).sum(axis=1), np.pi)


def test_crease_normals_on_a_cylinder_split_only_the_rims():
    p, tri = mesh.tessellate_cylinder(1.0, 1.0, 2.0, "Z", 32)
    sp, stri, sn, _ = mesh.crease_normals(p, tri, 30.0)
    assert sp.shape[0] == p.shape[0] + 2 * 32  # each rim vertex: one cap copy, one side copy
    caps = np.isclose(np.abs(sn[:, 2]), 1.0)
    assert caps.sum() == 2 * 33  # cap centre + 32 rim copies, per cap
    side = ~caps
    assert side.sum() == 2 * 32
    np.testing.assert_allclose(sn[side, 2], 0.0, atol=1e-12)  # side normals are radial
    radial = sp[side, :2] / np.linalg.norm(sp[side, :2], axis=1, keepdims=True)
    np.testing.assert_allclose(sn[side, :2], radial, atol=1e-12)
