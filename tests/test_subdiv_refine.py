"""Subdivision to the limit (model.subdiv), checked against closed forms derived here, not by the code.

* A regular quad region's Catmull–Clark limit is the uniform bicubic B-spline surface of its control points
  (positions and normals, evaluated here from the B-spline basis).
* Limit positions of cage vertices from the valence formulas: Catmull–Clark (n² v + 4 Σ eᵢ + Σ dᵢ) / (n (n + 5))
  (realism-facts.md), Loop (1 - n χ) v + χ Σ eᵢ with χ = 1 / (n + 3 / (8 β)), β = (5/8 - (3/8 + cos(2π/n)/4)²)/n.
* An infinitely sharp crease follows the uniform cubic B-spline of its crease vertices; semi-sharp creases
  lie between the smooth and the sharp surface.
"""

import numpy as np
import pytest

from semantics_cli.model.subdiv import SubdivisionSurface, SubdivTags
from semantics_cli.model.subdiv.refine import refine
from semantics_cli.model.subdiv.sparse import Stencils, unique_rows
from semantics_cli.model.subdiv.topology import Level


# ------------------------------------------------------------------ helpers
def grid(n: int, heights: np.ndarray):
    """An n x n quad grid over [0, n]², heights z, faces counter-clockwise seen from +z."""
    xs, ys = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0), indexing="ij")
    points = np.stack([xs.ravel(), ys.ravel(), np.asarray(heights, float).ravel()], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = (i * (n + 1) + j).ravel()
    quads = np.stack([v, v + n + 1, v + n + 2, v + 1], axis=1)
    return points, np.full(n * n, 4), quads.ravel()


def bspline(t):
    """Uniform cubic B-spline basis on [0, 1] (4 weights per t)."""
    return np.stack([(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3], -1) / 6


def bspline_d(t):
    return np.stack([-3 * (1 - t) ** 2, 9 * t**2 - 12 * t, -9 * t**2 + 6 * t + 3, 3 * t**2], -1) / 6


def bicubic(h, x, y):
    """Height and partial derivatives of the bicubic B-spline of control heights h[i, j] at (x, y)."""
    a = np.clip(np.floor(x).astype(int), 1, h.shape[0] - 3)
    b = np.clip(np.floor(y).astype(int), 1, h.shape[1] - 3)
    u, v = x - a, y - b
    bu, bv, du, dv = bspline(u), bspline(v), bspline_d(u), bspline_d(v)
    z = zx = zy = 0.0
    for i in range(4):
        for j in range(4):
            c = h[a - 1 + i, b - 1 + j]
            z = z + bu[:, i] * bv[:, j] * c
            zx = zx + du[:, i] * bv[:, j] * c
            zy = zy + bu[:, i] * dv[:, j] * c
    return z, zx, zy


CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
CUBE_FACES = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
TET = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
TET_FACES = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])


def nearest(points, target):
    return points[np.argmin(np.linalg.norm(points - target, axis=1))]


# ------------------------------------------------------------ closed forms
@pytest.mark.parametrize("level", [1, 2, 4])
def test_regular_quad_region_limit_is_the_bicubic_bspline_surface(level):
    n = 8
    h = np.random.default_rng(1).normal(size=(n + 1, n + 1))
    points, counts, quads = grid(n, h)
    pos, normals = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags()).refined(level).evaluate(points)
    # the planar parameters are reproduced exactly (B-splines have linear precision): x, y on the 2^-level grid
    np.testing.assert_allclose(pos[:, :2] * 2**level, np.round(pos[:, :2] * 2**level), atol=1e-9)
    inside = (pos[:, 0] >= 2) & (pos[:, 0] <= n - 2) & (pos[:, 1] >= 2) & (pos[:, 1] <= n - 2)
    assert inside.sum() > 16
    z, zx, zy = bicubic(h, pos[inside, 0], pos[inside, 1])
    np.testing.assert_allclose(pos[inside, 2], z, atol=1e-12)
    want = np.stack([-zx, -zy, np.ones_like(zx)], axis=1)
    want /= np.linalg.norm(want, axis=1, keepdims=True)
    np.testing.assert_allclose(normals[inside], want, atol=1e-12)


def test_cube_cage_limit_positions_from_the_valence_formula():
    # corner v = (1, 1, 1), valence 3: edge neighbours sum to (1, 1, 1), diagonal corners to (-1, -1, -1):
    # (9 v + 4 Σe + Σd) / 24 = (9 + 4 - 1) / 24 v = v / 2, whatever the level it is reached at
    surface = SubdivisionSurface(np.full(6, 4), CUBE_FACES.ravel(), 8, SubdivTags())
    for level in (1, 2, 5):
        pos, normals = surface.refined(level).evaluate(CUBE)
        for corner in CUBE:
            np.testing.assert_allclose(nearest(pos, corner), corner / 2, atol=1e-14)
        # by symmetry the normal at the corner's limit point is the diagonal
        at = np.argmin(np.linalg.norm(pos - 0.5, axis=1))
        np.testing.assert_allclose(normals[at], np.ones(3) / np.sqrt(3), atol=1e-12)
        assert (np.einsum("ij,ij->i", normals, pos) > 0).all()  # every normal faces out


def test_tetrahedron_cage_limit_positions():
    # Loop, valence 3: β = (5/8 - (3/8 - 1/8)²) / 3 = 3/16, χ = 1 / (3 + 3 / (8 · 3/16)) = 1/5,
    # v∞ = (1 - 3/5) v + (1/5) Σe = v / 5 (the other three vertices sum to -v)
    loop = SubdivisionSurface(np.full(4, 3), TET_FACES.ravel(), 4, SubdivTags(scheme="loop"))
    # Catmull–Clark: one step by hand — face points (v + a + b) / 3 sum to v / 3, edge points (v + a) / 3 sum
    # to 2v / 3, the vertex point is v/3 - v/9 + v/27 = 7v/27; then the valence-3 quad formula:
    # (9 · 7/27 + 4 · 2/3 + 1/3) / 24 v = 2v / 9
    catmark = SubdivisionSurface(np.full(4, 3), TET_FACES.ravel(), 4, SubdivTags())
    for level in (1, 3):
        for surface, factor in ((loop, 1 / 5), (catmark, 2 / 9)):
            pos, normals = surface.refined(level).evaluate(TET)
            for v in TET:
                np.testing.assert_allclose(nearest(pos, factor * v), factor * v, atol=1e-14)
            assert (np.einsum("ij,ij->i", normals, pos) > 0).all()


def test_loop_limit_rule_on_a_regular_triangle_mesh():
    # valence 6: β = 1/16, χ = 1 / (6 + 3 / (8/16)) = 1/12: v∞ = v/2 + Σe / 12, from the cage directly
    n = 6
    h = np.random.default_rng(5).normal(size=(n + 1, n + 1))
    points, _, quads = grid(n, h)
    q = quads.reshape(-1, 4)
    tris = q[:, [0, 1, 2, 0, 2, 3]].reshape(-1, 3)
    surface = SubdivisionSurface(np.full(tris.shape[0], 3), tris.ravel(), points.shape[0], SubdivTags(scheme="loop"))
    pos, _ = surface.refined(3).evaluate(points)
    edges = np.unique(np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1), axis=0)
    checked = 0
    for v in range(points.shape[0]):
        ring = np.concatenate([edges[edges[:, 0] == v, 1], edges[edges[:, 1] == v, 0]])
        i, j = divmod(v, n + 1)
        if ring.size != 6 or not (0 < i < n and 0 < j < n):
            continue
        want = points[v] / 2 + points[ring].sum(axis=0) / 12
        got = pos[np.argmin(np.linalg.norm(pos[:, :2] - points[v, :2], axis=1))]  # x, y of a vertex are kept
        np.testing.assert_allclose(got, want, atol=1e-12)
        checked += 1
    assert checked >= 16


def _crease_grid(sharpness, level=4, seed=2):
    n, row = 8, 4
    h = np.random.default_rng(seed).normal(size=(n + 1, n + 1))
    points, counts, quads = grid(n, h)
    crease = row * (n + 1) + np.arange(n + 1)
    tags = SubdivTags(crease_indices=crease, crease_lengths=[n + 1], crease_sharpnesses=[sharpness])
    pos, normals = SubdivisionSurface(counts, quads, points.shape[0], tags).refined(level).evaluate(points)
    on = np.abs(pos[:, 0] - row) < 1e-9
    return h[row], pos, normals, on


def test_infinitely_sharp_crease_follows_the_cubic_bspline_of_its_vertices():
    heights, pos, normals, on = _crease_grid(10.0)
    y = pos[on, 1]
    mid = (y >= 2) & (y <= 6)
    b = np.clip(np.floor(y[mid]).astype(int), 1, 5)
    want = (bspline(y[mid] - b) * np.stack([heights[b - 1 + k] for k in range(4)], 1)).sum(axis=1)
    np.testing.assert_allclose(pos[on][mid, 2], want, atol=1e-12)
    # a vertex on the crease has one normal per side: the sides' normals differ
    keyed = {}
    for p, nrm in zip(np.round(pos[on], 12), normals[on], strict=True):
        keyed.setdefault(tuple(p), []).append(nrm)
    assert all(len(v) == 2 for v in keyed.values())
    assert np.median([np.degrees(np.arccos(np.clip(a @ b, -1, 1))) for a, b in keyed.values()]) > 1.0


def test_semi_sharp_creases_lie_between_the_smooth_and_the_sharp_surface():
    def crease_heights(s):
        _, pos, _, on = _crease_grid(s)
        return np.unique(np.round(pos[on], 12), axis=0)[:, 2]

    smooth, sharp = crease_heights(0.0), crease_heights(10.0)
    previous = smooth
    for s in (0.5, 1.0, 2.0, 3.0):
        z = crease_heights(s)
        assert ((z - smooth) * (sharp - z) >= -1e-12).all()  # between, point by point
        # sharper creases move further toward the sharp surface
        assert np.abs(z - smooth).sum() > np.abs(previous - smooth).sum()
        previous = z
    assert np.abs(crease_heights(1.5) - smooth).sum() < np.abs(crease_heights(2.0) - smooth).sum()


def test_a_cube_with_every_edge_infinitely_sharp_stays_a_cube_with_flat_normals():
    runs = CUBE_FACES[:, [0, 1, 2, 3, 0]].ravel()
    tags = SubdivTags(crease_indices=runs, crease_lengths=np.full(6, 5), crease_sharpnesses=np.full(6, 10.0))
    pos, normals = SubdivisionSurface(np.full(6, 4), CUBE_FACES.ravel(), 8, tags).refined(3).evaluate(CUBE)
    np.testing.assert_allclose(np.abs(pos).max(axis=1), 1.0, atol=1e-12)  # on the cube's faces
    np.testing.assert_allclose(np.abs(normals).max(axis=1), 1.0, atol=1e-12)  # axis-aligned face normals
    assert (np.einsum("ij,ij->i", normals, pos) > 0).all()


def test_cage_corners_with_infinite_corner_sharpness_are_interpolated():
    tags = SubdivTags(corner_indices=[7], corner_sharpnesses=[10.0])
    pos, _ = SubdivisionSurface(np.full(6, 4), CUBE_FACES.ravel(), 8, tags).refined(3).evaluate(CUBE)
    assert np.linalg.norm(pos - CUBE[7], axis=1).min() < 1e-14
    assert np.linalg.norm(pos - CUBE[0], axis=1).min() > 0.5  # the other corners are smooth


# ------------------------------------------------------------- boundaries
def test_interpolate_boundary_rules():
    n = 4
    h = np.random.default_rng(3).normal(size=(n + 1, n + 1))
    points, counts, quads = grid(n, h)
    levels = {}
    for rule in ("edgeAndCorner", "edgeOnly", "none"):
        surface = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags(interpolate_boundary=rule))
        levels[rule] = surface.refined(3)
    corner = points[0]
    pos, _ = levels["edgeAndCorner"].evaluate(points)
    assert np.linalg.norm(pos - corner, axis=1).min() < 1e-14  # the corner is kept
    # edgeOnly: the boundary is the B-spline of its vertices; at the corner (eₐ + 4 v + e_b) / 6
    pos, _ = levels["edgeOnly"].evaluate(points)
    want = (points[1] + 4 * points[0] + points[n + 1]) / 6
    assert np.linalg.norm(pos - want, axis=1).min() < 1e-14
    # none: every face touching the boundary is left out: the drawn surface covers the inner 2 x 2 faces
    r = levels["none"]
    pos, _ = r.evaluate(points)
    assert r.triangles.shape[0] == 4 * 4**3 * 2  # 4 faces left of 16, 4^3 quads each, 2 triangles per quad
    used = pos[np.unique(r.triangles)]
    assert used[:, 0].min() >= 1 - 1e-12 and used[:, 0].max() <= n - 1 + 1e-12


def test_hole_faces_draw_nothing_and_leave_the_surface_around_them_unchanged():
    n = 6
    h = np.random.default_rng(4).normal(size=(n + 1, n + 1))
    points, counts, quads = grid(n, h)
    full = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags()).refined(2)
    holed = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags(holes=[14, 15])).refined(2)
    assert holed.triangles.shape[0] == full.triangles.shape[0] - 2 * 2 * 16
    assert not np.isin(holed.tri_face, [14, 15]).any()
    p_full, _ = full.evaluate(points)
    p_holed, _ = holed.evaluate(points)
    a = np.unique(np.round(p_full[full.triangles[~np.isin(full.tri_face, [14, 15])]].reshape(-1, 3), 12), axis=0)
    b = np.unique(np.round(p_holed[holed.triangles].reshape(-1, 3), 12), axis=0)
    np.testing.assert_array_equal(a, b)


def test_non_manifold_edges_isolated_points_and_degenerate_faces_warn_without_failing():
    # three quads on one edge (a fin), a point no face uses, and a face that repeats a vertex
    pts = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 1], [-1, 0, 0], [-1, 0, 1], [0, 1, 0], [0, 1, 1],
                    [9, 9, 9]], float)
    faces = np.array([0, 2, 3, 1, 1, 5, 4, 0, 0, 1, 7, 6, 2, 2, 3, 3])
    surface = SubdivisionSurface(np.full(4, 4), faces, pts.shape[0], SubdivTags())
    text = " ".join(surface.warnings)
    assert "non-manifold" in text and "isolated" in text and "degenerate" in text
    pos, normals = surface.refined(3).evaluate(pts)
    assert np.isfinite(pos).all() and np.isfinite(normals).all()
    # the non-manifold edge is made infinitely sharp: its limit is the straight edge itself
    on_edge = (np.abs(pos[:, 0]) < 1e-12) & (np.abs(pos[:, 1]) < 1e-12)
    assert on_edge.sum() >= 9


def test_left_handed_faces_are_reversed_so_normals_face_out():
    flipped = CUBE_FACES[:, ::-1].ravel()
    pos, normals = SubdivisionSurface(np.full(6, 4), flipped, 8, SubdivTags(), left_handed=True).refined(2).evaluate(CUBE)
    assert (np.einsum("ij,ij->i", normals, pos) > 0).all()


def test_smooth_triangle_rule_weights_edges_next_to_triangles():
    # OpenSubdiv's triangleSubdivisionRule = smooth: an edge between two triangles weights each face point
    # 0.47 and each end (1 - 0.94) / 2 = 0.03, instead of 1/4 and 1/4
    base = Level(np.full(4, 3), TET_FACES.ravel(), 4)
    for smooth, (w_face, w_end) in ((False, (0.25, 0.25)), (True, (0.47, 0.03))):
        _, stencils, _ = refine(base, "catmullClark", smooth)
        m = stencils.dense()
        e = 0  # the first edge point: edge (edge_verts[0]) at row num_faces
        a, b = base.edge_verts[e]
        faces = np.flatnonzero([set((a, b)) <= set(f) for f in TET_FACES])
        want = np.zeros(4)
        want[[a, b]] += w_end
        for f in faces:
            want[TET_FACES[f]] += w_face / 3
        np.testing.assert_allclose(m[base.num_faces + e], want, atol=1e-12)


# ------------------------------------------------------------ face-varying
def test_face_varying_primvars_follow_their_linear_interpolation_rule():
    n = 4
    points, counts, quads = grid(n, np.zeros((n + 1, n + 1)))
    c = quads.size
    values = np.random.default_rng(0).normal(size=(c, 1))
    # "all": bilinear inside every face (closed form)
    r = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags(fvar_linear="all"),
                           face_varying=[np.arange(c)]).refined(2)
    pos, _ = r.evaluate(points)
    got = r.primvar(values, "faceVarying", np.arange(c))
    f = np.repeat(r.tri_face, 3)
    corner = r.triangles.ravel()
    i, j = np.divmod(f, n)
    u, v = pos[corner, 0] - i, pos[corner, 1] - j
    q = values[:, 0].reshape(-1, 4)[f]  # corners (i, j), (i+1, j), (i+1, j+1), (i, j+1)
    want = q[:, 0] * (1 - u) * (1 - v) + q[:, 1] * u * (1 - v) + q[:, 2] * u * v + q[:, 3] * (1 - u) * v
    np.testing.assert_allclose(got[corner, 0], want, atol=1e-12)
    # a UV seam along x = 2 (other value indices on one side, the same values): linear data is reproduced
    seam = quads.copy()
    right = (np.repeat(np.arange(n * n), 4) // n >= 2) & (quads // (n + 1) == 2)
    seam[right] += 100
    table = np.zeros((seam.max() + 1, 2))
    table[seam] = points[quads, :2]
    for rule in ("cornersOnly", "cornersPlus1", "cornersPlus2", "boundaries", "all"):
        r = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags(fvar_linear=rule),
                               face_varying=[seam]).refined(3)
        pos, _ = r.evaluate(points)
        np.testing.assert_allclose(r.primvar(table, "faceVarying", seam), pos[:, :2], atol=1e-12)
    # rule none rounds the corners of a UV island: the data moves off the linear function there
    r = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags(fvar_linear="none"), face_varying=[seam]).refined(3)
    pos, _ = r.evaluate(points)
    assert np.abs(r.primvar(table, "faceVarying", seam) - pos[:, :2]).max() > 0.05


def test_unindexed_face_varying_values_are_welded_at_equal_values():
    n = 3
    points, counts, quads = grid(n, np.zeros((n + 1, n + 1)))
    st = points[quads, :2] / n  # per corner, equal around each point: one UV island
    from semantics_cli.model.subdiv.facevarying import welded_indices

    idx = welded_indices(st, quads)
    assert idx.max() + 1 == points.shape[0]
    r = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags(), face_varying=[idx]).refined(2)
    pos, _ = r.evaluate(points)
    np.testing.assert_allclose(r.primvar(st, "faceVarying"), pos[:, :2] / n, atol=1e-12)
    assert r.num_vertices == np.unique(np.round(pos, 12), axis=0).shape[0]  # no vertex split


def test_vertex_and_varying_primvars():
    n = 4
    h = np.random.default_rng(6).normal(size=(n + 1, n + 1))
    points, counts, quads = grid(n, h)
    r = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags()).refined(2)
    pos, _ = r.evaluate(points)
    np.testing.assert_allclose(r.primvar(points, "vertex"), pos, atol=1e-14)  # refined like the points
    np.testing.assert_allclose(r.primvar(points[:, :2], "varying"), pos[:, :2], atol=1e-12)  # bilinear: linear kept
    colors = np.arange(n * n, dtype=float)[:, None]
    np.testing.assert_array_equal(r.primvar(colors, "uniform")[:, 0], r.tri_face)


# -------------------------------------------------------- topology, stencils
def test_topology_is_refined_once_and_only_points_are_evaluated_per_frame():
    n = 4
    rng = np.random.default_rng(7)
    points, counts, quads = grid(n, rng.normal(size=(n + 1, n + 1)))
    surface = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags())
    r = surface.refined(3)
    assert surface.refined(3) is r  # built once per level
    moved = points + rng.normal(size=points.shape)
    a, _ = r.evaluate(points)
    b, _ = r.evaluate(moved)
    c, _ = r.evaluate(points + moved)
    np.testing.assert_allclose(c, a + b, atol=1e-12)  # a linear map of the points
    fresh = SubdivisionSurface(counts, quads, points.shape[0], SubdivTags()).refined(3)
    np.testing.assert_array_equal(fresh.triangles, r.triangles)  # same topology, same triangle order


def test_stencils_sum_duplicates_skip_empty_rows_and_compose():
    s = Stencils.from_triplets([0, 0, 2, 2], [1, 1, 0, 2], [0.25, 0.5, 1.0, -1.0], 3, 3)
    np.testing.assert_allclose(s.dense(), [[0, 0.75, 0], [0, 0, 0], [1, 0, -1]])
    x = np.arange(9.0).reshape(3, 3)
    np.testing.assert_allclose(s.apply(x), s.dense() @ x)
    t = Stencils.from_triplets([0, 1, 2, 2], [2, 0, 1, 0], [2.0, 3.0, 0.5, 0.5], 3, 3)
    np.testing.assert_allclose(s.compose(t).dense(), s.dense() @ t.dense())
    first, inverse = unique_rows([np.array([3, 1, 3, 1]), np.array([0, 5, 0, 2])])
    assert first.tolist() == [3, 1, 0] and inverse.tolist() == [2, 1, 2, 0]


@pytest.mark.parametrize("scheme", ["catmullClark", "loop"])
def test_child_topology_derived_from_the_parent_matches_the_topology_of_its_faces(scheme):
    # a grid with a boundary, a crease and a hole, refined twice; each child level's edges, winding neighbours
    # (rot) and edge sharpness are derived from its parent: compare with a Level built from the child's faces
    n = 4
    points, counts, quads = grid(n, np.zeros((n + 1, n + 1)))
    if scheme == "loop":
        quads = quads.reshape(-1, 4)[:, [0, 1, 2, 0, 2, 3]].ravel()
        counts = np.full(quads.size // 3, 3)
    tags = SubdivTags(scheme=scheme, crease_indices=[5, 6, 7], crease_lengths=[3], crease_sharpnesses=[2.5], holes=[3])
    lv = SubdivisionSurface(counts, quads, points.shape[0], tags).base
    for level in (1, 2):
        lv, _, _ = refine(lv, scheme)
        ref = Level(lv.counts, lv.verts, lv.num_verts)
        np.testing.assert_array_equal(lv.rot, ref.rot)
        pairs = np.sort(lv.edge_verts, axis=1)
        key = pairs[:, 0] * lv.num_verts + pairs[:, 1]
        order = np.argsort(key)
        np.testing.assert_array_equal(key[order], ref.edge_keys)  # the same edges
        np.testing.assert_array_equal(lv.edge_faces[order], ref.edge_faces)
        # every corner's outgoing edge joins the corner's vertex and the next one
        ends = np.sort(lv.edge_verts[lv.corner_edge], axis=1)
        np.testing.assert_array_equal(ends, np.sort(np.stack([lv.verts, lv.verts[lv.corner_next]], 1), axis=1))
        # sharpness 2.5 decays to 1.5, then 0.5: the crease's 2 edges become 2 * 2**level halves, still sharp
        semi = (lv.edge_sharpness > 0) & np.isfinite(lv.edge_sharpness)  # (boundary edges are infinitely sharp)
        assert semi.sum() == 2 * 2**level
        np.testing.assert_allclose(lv.edge_sharpness[semi], 2.5 - level)
