"""model.curves: basis evaluation against independent constructions, wraps, widths, and the tessellation's bounds.

Bezier against de Casteljau, B-spline against the Cox-de Boor recursion on integer knots,
Catmull-Rom against its Hermite form (tangents (P[i+1] - P[i-1]) / 2); periodic curves join
with matching value and derivative; pinned curves start at P[0] and end at P[n-1]; the tube's
silhouette width and chord error stay within the tolerance; tessellations are watertight.
"""

import math

import numpy as np
import pytest

from semantics_cli.model import curves as cv


def _de_casteljau(p, t):
    pts = [np.asarray(x, dtype=np.float64) for x in p]
    while len(pts) > 1:
        pts = [(1 - t) * a + t * b for a, b in zip(pts[:-1], pts[1:], strict=True)]
    return pts[0]


def _de_boor_basis(i, k, u):
    """Uniform B-spline basis N_{i,k}(u) on the integer knots (Cox-de Boor), degree k."""
    if k == 0:
        return 1.0 if i <= u < i + 1 else 0.0
    return ((u - i) / k) * _de_boor_basis(i, k - 1, u) + ((i + k + 1 - u) / k) * _de_boor_basis(i + 1, k - 1, u)


def _bspline(p, seg, t):
    """Segment ``seg`` of a uniform cubic B-spline: u = seg + 3 + t on knots 0, 1, 2, ..."""
    u = seg + 3 + t
    return sum(_de_boor_basis(i, 3, u) * np.asarray(p[i]) for i in range(len(p)))


def _catmull_rom(p, seg, t):
    p0, p1, p2, p3 = (np.asarray(p[seg + j], dtype=np.float64) for j in range(4))
    m1, m2 = (p2 - p0) / 2.0, (p3 - p1) / 2.0
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    return h00 * p1 + h10 * m1 + h01 * p2 + h11 * m2


RNG = np.random.default_rng(7)
TS = np.array([0.0, 0.13, 0.5, 0.77, 1.0])


def _eval_all(topo, points, seg):
    return cv.evaluate(topo, topo.expand(points), np.full(TS.size, seg), TS)


def test_bezier_matches_de_casteljau():
    p = RNG.normal(size=(7, 3))  # two segments, vstep 3
    topo = cv.CurveTopology.build([7], "cubic", "bezier", "nonperiodic")
    assert topo.segment_points.tolist() == [[0, 1, 2, 3], [3, 4, 5, 6]]
    for seg in range(2):
        ref = np.array([_de_casteljau(p[3 * seg : 3 * seg + 4], t) for t in TS])
        assert np.allclose(_eval_all(topo, p, seg), ref)


def test_bspline_matches_cox_de_boor():
    p = RNG.normal(size=(6, 3))  # three segments
    topo = cv.CurveTopology.build([6], "cubic", "bspline", "nonperiodic")
    for seg in range(3):
        ref = np.array([_bspline(p, seg, t) if t < 1 else _bspline(p, seg, 1 - 1e-12) for t in TS])
        assert np.allclose(_eval_all(topo, p, seg), ref, atol=1e-9)


def test_catmull_rom_matches_hermite_form():
    p = RNG.normal(size=(6, 3))
    topo = cv.CurveTopology.build([6], "cubic", "catmullRom", "nonperiodic")
    for seg in range(3):
        ref = np.array([_catmull_rom(p, seg, t) for t in TS])
        assert np.allclose(_eval_all(topo, p, seg), ref)
        # it interpolates its middle control points
        assert np.allclose(_eval_all(topo, p, seg)[[0, -1]], p[[seg + 1, seg + 2]])


def test_derivatives_match_finite_differences():
    p = RNG.normal(size=(7, 3))
    for basis in ("bezier", "bspline", "catmullRom"):
        topo = cv.CurveTopology.build([7 if basis == "bezier" else 5], "cubic", basis, "nonperiodic")
        control = topo.expand(p[: topo.counts[0]])
        seg, t, h = np.zeros(1, np.int64), np.array([0.4]), 1e-6
        d1 = cv.evaluate(topo, control, seg, t, 1)
        fd = (cv.evaluate(topo, control, seg, t + h) - cv.evaluate(topo, control, seg, t - h)) / (2 * h)
        assert np.allclose(d1, fd, atol=1e-6)
        d2 = cv.evaluate(topo, control, seg, t, 2)
        fd2 = (cv.evaluate(topo, control, seg, t + h, 1) - cv.evaluate(topo, control, seg, t - h, 1)) / (2 * h)
        assert np.allclose(d2, fd2, atol=1e-5)


@pytest.mark.parametrize("basis", ["bspline", "catmullRom", "bezier"])
def test_periodic_curves_close_smoothly(basis):
    n = 6
    p = RNG.normal(size=(n, 3))
    topo = cv.CurveTopology.build([n], "cubic", basis, "periodic")
    nseg = n // cv.BASIS[basis][1]
    assert topo.segment_points.shape[0] == nseg
    control = topo.expand(p)
    last, first = np.array([nseg - 1]), np.array([0])
    assert np.allclose(cv.evaluate(topo, control, last, np.ones(1)), cv.evaluate(topo, control, first, np.zeros(1)))
    if basis != "bezier":  # bezier joins are only C0 unless the points are placed for it
        d_end = cv.evaluate(topo, control, last, np.ones(1), 1)
        d_start = cv.evaluate(topo, control, first, np.zeros(1), 1)
        assert np.allclose(d_end, d_start)


@pytest.mark.parametrize("basis", ["bspline", "catmullRom"])
def test_pinned_curves_start_and_end_on_their_points(basis):
    p = RNG.normal(size=(5, 3))
    topo = cv.CurveTopology.build([5], "cubic", basis, "pinned")
    assert topo.segment_points.shape[0] == 4  # (n - 2) + 1
    control = topo.expand(p)
    assert np.allclose(control[0], 2 * p[0] - p[1]) and np.allclose(control[-1], 2 * p[-1] - p[-2])
    start = cv.evaluate(topo, control, np.array([0]), np.zeros(1))
    end = cv.evaluate(topo, control, np.array([3]), np.ones(1))
    assert np.allclose(start, p[0]) and np.allclose(end, p[-1])
    tangent = cv.evaluate(topo, control, np.array([0]), np.zeros(1), 1)[0]
    assert np.allclose(np.cross(tangent, p[1] - p[0]), 0.0)


def test_segment_counts_follow_the_specification_table():
    # UsdGeomBasisCurves' own example table
    assert cv.segment_counts([2, 3, 2, 5], "linear", "", "nonperiodic").tolist() == [1, 2, 1, 4]
    assert cv.segment_counts([4, 7, 10, 4, 7], "cubic", "bezier", "nonperiodic").tolist() == [1, 2, 3, 1, 2]
    assert cv.segment_counts([5, 4, 6, 7], "cubic", "bspline", "nonperiodic").tolist() == [2, 1, 3, 4]
    assert cv.segment_counts([6, 9, 6], "cubic", "bezier", "periodic").tolist() == [2, 3, 2]
    assert cv.segment_counts([3, 7], "linear", "", "periodic").tolist() == [3, 7]
    topo = cv.CurveTopology.build([4, 7, 10, 4, 7], "cubic", "bezier", "nonperiodic")
    assert topo.num_varying == 2 + 3 + 4 + 2 + 3
    assert cv.valid_curves([4, 5, 7], "cubic", "bezier", "nonperiodic").tolist() == [True, False, True]
    assert cv.valid_curves([1, 2], "linear", "", "nonperiodic").tolist() == [False, True]


def test_tube_sides_meet_their_width_bound():
    for tol in (0.2, 0.05, 0.01, 0.001):
        s = cv.tube_sides(tol)
        assert math.tan(math.pi / (2 * s)) ** 2 <= tol
        assert s == 3 or math.tan(math.pi / (2 * (s - 1))) ** 2 > tol


def _edges_used_twice(tris):
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return np.all(counts == 2)


def _welded(tess):
    """Triangles over positions (caps duplicate ring positions for their own normals)."""
    _, pos = np.unique(np.round(tess.vertices, 9), axis=0, return_inverse=True)
    return pos.reshape(-1)[tess.triangles]


@pytest.mark.parametrize("wrap", ["nonperiodic", "periodic"])
def test_tubes_are_watertight_and_outward(wrap):
    angle = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    p = np.stack([np.cos(angle), np.sin(angle), 0.2 * angle], axis=1)
    topo = cv.CurveTopology.build([8], "cubic", "bspline", wrap)
    tess = cv.tessellate(topo, p, ("constant", [0.1]), 0.05)
    assert _edges_used_twice(_welded(tess))
    # outward: the face normal agrees with the shading (radial) normals of its corners
    v = tess.vertices[tess.triangles]
    face = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    shade = tess.normals[tess.triangles].sum(axis=1)
    assert np.all(np.sum(face * shade, axis=1) > 0)


def test_straight_tube_silhouette_width_within_tolerance():
    tol = 0.05
    p = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    topo = cv.CurveTopology.build([2], "linear", "", "nonperiodic")
    tess = cv.tessellate(topo, p, ("constant", [2.0]), tol)
    assert tess.triangles.shape[0] == 2 * cv.tube_sides(tol) + 2 * (cv.tube_sides(tol) - 2)
    for phi in np.linspace(0, np.pi, 37):  # views around the axis: the silhouette's width
        view_side = np.array([0.0, np.cos(phi), np.sin(phi)])
        width = np.ptp(tess.vertices @ view_side)
        # the polygon's extent along a direction is its width there (corners or edges outermost)
        assert abs(width - 2.0) <= 2.0 * tol + 1e-12


@pytest.mark.parametrize("basis", ["bezier", "bspline", "catmullRom"])
def test_chord_error_within_tolerance(basis):
    """The polyline through the tube's ring centres stays within tol * width / 2 of the curve."""
    tol, width = 0.05, 0.05
    p = np.array([[0, 0, 0], [1, 2, 0], [2, -2, 0.5], [3, 0, 0], [4, 1, 0], [5, -1, 1], [6, 0, 0]], float)
    n = 7 if basis == "bezier" else 7
    topo = cv.CurveTopology.build([n], "cubic", basis, "nonperiodic")
    control = topo.expand(p)
    seg_of, t, curve_of, starts, counts = cv._samples(topo, control, np.full(topo.segment_points.shape[0], width), tol)
    centres = cv.evaluate(topo, control, seg_of, t)
    # densely sampled true curve against the polyline through the samples
    for s in range(topo.segment_points.shape[0]):
        mine = np.flatnonzero(seg_of == s)
        ts = np.append(t[mine], 1.0) if t[mine][-1] < 1 else t[mine]
        poly = cv.evaluate(topo, control, np.full(ts.size, s), ts)
        dense_t = np.linspace(0, 1, 2001)
        dense = cv.evaluate(topo, control, np.full(dense_t.size, s), dense_t)
        piece = np.clip(np.searchsorted(ts, dense_t, side="right") - 1, 0, ts.size - 2)
        a, b = poly[piece], poly[piece + 1]
        ab = b - a
        u = np.clip(np.sum((dense - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0, 1)
        dist = np.linalg.norm(dense - (a + u[:, None] * ab), axis=1)
        assert dist.max() <= tol * width / 2 * 1.0001
    assert centres.shape[0] == seg_of.shape[0]


def test_widths_interpolations():
    topo = cv.CurveTopology.build([5], "linear", "", "nonperiodic")
    seg, t = np.array([0, 3]), np.array([0.5, 1.0])
    cur = np.zeros(2, np.int64)
    assert np.allclose(cv._interpolate(topo, ("vertex", [1, 2, 3, 4, 5]), seg, t, cur)[:, 0], [1.5, 5])
    assert np.allclose(cv._interpolate(topo, ("varying", [1, 2, 3, 4, 5]), seg, t, cur)[:, 0], [1.5, 5])
    assert np.allclose(cv._interpolate(topo, ("uniform", [7]), seg, t, cur)[:, 0], [7, 7])
    assert np.allclose(cv._interpolate(topo, ("constant", [3]), seg, t, cur)[:, 0], [3, 3])
    # cubic varying widths: linear along each segment, between the segment's two values
    topo = cv.CurveTopology.build([7], "cubic", "bspline", "nonperiodic")  # 4 segments, 5 varying values
    got = cv._interpolate(topo, ("varying", [1, 2, 3, 4, 5]), np.array([2]), np.array([0.25]), np.zeros(1, np.int64))
    assert np.allclose(got, 3.25)


def test_ribbons_face_their_normals_on_both_sides():
    p = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    topo = cv.CurveTopology.build([3], "linear", "", "nonperiodic")
    tess = cv.tessellate(topo, p, ("constant", [0.5]), 0.05, normals=("constant", [[0.0, 0.0, 1.0]]))
    v = tess.vertices[tess.triangles]
    face = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    face /= np.linalg.norm(face, axis=1, keepdims=True)
    assert np.allclose(np.abs(face[:, 2]), 1.0)
    assert np.allclose(face, tess.normals[tess.triangles[:, 0]])
    assert (face[:, 2] > 0).sum() == (face[:, 2] < 0).sum() == 4
    assert np.allclose(np.ptp(tess.vertices[:, 1]), 0.5) and np.allclose(tess.vertices[:, 2], 0.0)
