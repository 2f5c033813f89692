"""Coverage methods against brute-force references."""

import numpy as np
import pytest

from semantics_cli.frameblock import coverage
from semantics_cli.frameblock.codec import BlockGrid
from tests.conftest import look_camera, make_frame


def _poly_rect_area(poly, rect):
    """Area of a convex polygon clipped to a rectangle (reference, plain Python)."""
    x0, y0, x1, y1 = rect

    def clip(pts, inside, cut):
        out = []
        for a, b in zip(pts, pts[1:] + pts[:1], strict=True):
            ia, ib = inside(a), inside(b)
            if ia:
                out.append(a)
            if ia != ib:
                out.append(cut(a, b))
        return out

    def cx(v):
        return lambda a, b: (v, a[1] + (b[1] - a[1]) * (v - a[0]) / (b[0] - a[0]))

    def cy(v):
        return lambda a, b: (a[0] + (b[0] - a[0]) * (v - a[1]) / (b[1] - a[1]), v)

    pts = [tuple(p) for p in poly]
    for inside, cut in (
        (lambda p: p[0] >= x0, cx(x0)),
        (lambda p: p[0] <= x1, cx(x1)),
        (lambda p: p[1] >= y0, cy(y0)),
        (lambda p: p[1] <= y1, cy(y1)),
    ):
        pts = clip(pts, inside, cut)
        if not pts:
            return 0.0
    area = 0.0
    for a, b in zip(pts, pts[1:] + pts[:1], strict=True):
        area += a[0] * b[1] - b[0] * a[1]
    return abs(area) / 2


def test_exact_equals_area_reference():
    rng = np.random.default_rng(1)
    cam = look_camera(192, 108)
    grid = BlockGrid(8, "seed", 192, 108)
    tris = rng.uniform([-4, -2.2, -12], [4, 2.2, -8], (30, 3, 3))
    tris[:, :, 2] = -10.0  # flat, so projection is a similarity
    frame = make_frame([tris[i : i + 1] for i in range(30)])
    got = coverage.cover_exact(frame, cam, grid)
    bounds = grid.block_pixel_bounds(np.arange(grid.num_blocks))
    for k in range(30):
        pix, _, ok = cam.project(tris[k])
        assert ok.all()
        ref = np.array([_poly_rect_area(pix.tolist(), b) > 1e-9 for b in bounds.tolist()])
        assert np.array_equal(got[k], ref), k


def test_methods_nest_and_behind_camera_is_empty():
    rng = np.random.default_rng(2)
    cam = look_camera(192, 108)
    grid = BlockGrid(16, "seed", 192, 108)
    objs = [c + rng.normal(0, 0.6, (40, 3, 3)) for c in rng.uniform([-6, -3, -30], [6, 3, -4], (12, 3))]
    objs.append(np.array([[[0, 0, 5], [1, 0, 5], [0, 1, 5]]], float))  # wholly behind the camera
    frame = make_frame(objs)
    bbox = coverage.cover_bbox(frame, cam, grid)
    edges = coverage.cover_edges(frame, cam, grid)
    exact = coverage.cover_exact(frame, cam, grid)
    assert not (exact & ~bbox).any()
    assert not (edges & ~bbox).any()
    # with triangle edges the paper's test can only over-cover
    assert not (exact & ~edges).any()
    assert (edges & ~exact).any()
    assert not bbox[-1].any() and not edges[-1].any() and not exact[-1].any()


def test_triangle_straddling_near_plane():
    cam = look_camera(192, 108, near=1.0)
    grid = BlockGrid(8, "seed", 192, 108)
    tri = np.array([[[-1.0, -0.5, -5.0], [1.0, -0.5, -5.0], [0.0, 0.3, 4.0]]])  # apex behind the camera
    frame = make_frame([tri])
    exact = coverage.cover_exact(frame, cam, grid)[0]
    bbox = coverage.cover_bbox(frame, cam, grid)[0]
    # reference: dense barycentric samples of the part in front of the near plane
    rng = np.random.default_rng(3)
    u, v = rng.random((2, 200000))
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    pts = tri[0, 0] + u[:, None] * (tri[0, 1] - tri[0, 0]) + v[:, None] * (tri[0, 2] - tri[0, 0])
    pts = pts[-pts[:, 2] >= cam.near]
    pix, _, ok = cam.project(pts)
    inside = ok & (pix[:, 0] >= 0) & (pix[:, 0] < 192) & (pix[:, 1] >= 0) & (pix[:, 1] < 108)
    ref = np.unique(grid.pixel_block(pix[inside, 0].astype(int), pix[inside, 1].astype(int)))
    assert set(ref.tolist()) <= set(np.flatnonzero(exact).tolist())
    assert not (exact & ~bbox).any()
    # clipped at the near plane the part widens past both image sides just below the centre;
    # projecting the apex behind the camera instead would flip it onto the upper rows
    rows = exact.reshape(grid.rows, grid.cols)
    assert rows[5].all() and not rows[:4].any()


def test_edges_misses_interior_blocks_of_polygon_edges():
    # one screen-filling quad whose four authored edges all lie off screen
    cam = look_camera(192, 108)
    grid = BlockGrid(8, "seed", 192, 108)
    quad = np.array([[-50, -50, -10], [50, -50, -10], [50, 50, -10], [-50, 50, -10]], float)
    tris = quad[[[0, 1, 2], [0, 2, 3]]]
    frame = make_frame([tris])
    # authored polygon edges (the quad's boundary) instead of triangle edges
    vid = {tuple(p): i for i, p in enumerate(frame.vertices.tolist())}
    loop = [vid[tuple(p)] for p in quad.tolist()]
    e = np.array([[loop[i], loop[(i + 1) % 4]] for i in range(4)], np.int64)
    frame_poly = make_frame([tris], edges=(e, np.zeros(4, np.int32)))
    assert coverage.cover_exact(frame, cam, grid).all()
    assert not coverage.cover_edges(frame_poly, cam, grid).any()
    assert coverage.cover_edges(frame, cam, grid).all()


@pytest.mark.parametrize("ortho", [False, True])
def test_bbox_corners_behind_camera_do_not_fold(ortho):
    cam = look_camera(192, 108, ortho=ortho, near=0.5)
    grid = BlockGrid(8, "seed", 192, 108)
    # a long thin box from behind the camera to the right side of the view
    tri = np.array([[[2.0, -0.1, 10.0], [2.2, 0.1, -20.0], [2.0, 0.1, -20.0]]])
    exact = coverage.cover_exact(make_frame([tri]), cam, grid)[0]
    bbox = coverage.cover_bbox(make_frame([tri]), cam, grid)[0]
    assert not (exact & ~bbox).any()
    cols = np.flatnonzero(bbox.reshape(grid.rows, grid.cols).any(axis=0))
    if not ortho:
        assert cols.min() >= grid.cols // 2  # never folded onto the left half


def test_degenerate_and_empty():
    cam = look_camera(192, 108)
    grid = BlockGrid(8, "seed", 192, 108)
    zero = np.array([[[0, 0, -5], [0, 0, -5], [0, 0, -5]]], float)
    line = np.array([[[-1, 0, -5], [1, 0, -5], [0, 0, -5]]], float)
    frame = make_frame([zero, line, np.zeros((0, 3, 3))])
    for m in ("bbox", "edges", "exact"):
        c = coverage.cover(frame, cam, grid, m)
        assert c[0].sum() <= 4 and not c[2].any()
        assert c[1].sum() >= 1
