"""Accelerators: Embree against the numpy reference, miss conventions, static/dynamic reuse."""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.errors import RenderError
from semantics_cli.render import has_embree, make_accelerator
from semantics_cli.render.testscenes import box, frame_from_meshes, translate, uv_sphere

pytestmark = pytest.mark.skipif(not has_embree, reason="embreex not installed")


def _small_frame(shift: float = 0.0):
    meshes = [
        uv_sphere(1.0, 10, 20).transformed(translate(0.0, 0.0, 0.0)),
        box((1.0, 2.0, 0.5)).transformed(translate(2.5 + shift, 0.0, 0.0)),
        uv_sphere(0.4, 6, 12).transformed(translate(-2.0, 1.0, 0.5)),
    ]
    return frame_from_meshes(meshes, dynamic=[False, True, False])


def _random_rays(rng: np.random.Generator, n: int):
    origins = rng.uniform(-5.0, 5.0, (3, n))
    origins[2] = rng.choice([-6.0, 6.0], n)
    target = rng.uniform(-2.5, 3.5, (3, n)) * np.array([[1.0], [0.8], [0.4]])
    d = target - origins
    d /= np.linalg.norm(d, axis=0)
    return origins, d.astype(np.float32)


def test_embree_agrees_with_numpy_reference_on_random_rays():
    frame = _small_frame()
    emb = make_accelerator(frame, "embree")
    ref = make_accelerator(frame, "numpy")
    rng = np.random.default_rng(1)
    o, d = _random_rays(rng, 3000)
    he = emb.intersect(o, d, np.inf)
    hr = ref.intersect(o, d, np.inf)
    assert 0.2 < hr.hit.mean() < 0.95  # the rays exercise both outcomes
    # away from triangle edges the closest triangle is unambiguous
    w = 1.0 - hr.u - hr.v
    interior = hr.hit & (np.minimum(np.minimum(hr.u, hr.v), w) > 1e-3)
    assert interior.sum() > 500
    np.testing.assert_array_equal(he.prim[interior], hr.prim[interior])
    np.testing.assert_array_equal(he.object[interior], hr.object[interior])
    np.testing.assert_allclose(he.t[interior], hr.t[interior], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(he.u[interior], hr.u[interior], atol=1e-4)
    # hit/miss agree everywhere except a handful of edge-grazing rays
    assert (he.hit != hr.hit).mean() < 0.002
    occ_e = emb.occluded(o, d, np.full(o.shape[1], 6.5))
    occ_r = ref.occluded(o, d, np.full(o.shape[1], 6.5))
    assert (occ_e != occ_r).mean() < 0.002
    assert occ_e.any() and not occ_e.all()


def test_miss_and_tmax_conventions():
    frame = frame_from_meshes([uv_sphere(1.0, 8, 16)])
    for backend in ("embree", "numpy"):
        acc = make_accelerator(frame, backend)
        o = np.array([[0.0, 0.0], [0.0, 5.0], [5.0, 5.0]])
        d = np.array([[0.0, 0.0], [0.0, 0.0], [-1.0, -1.0]], dtype=np.float32)
        hits = acc.intersect(o, d, np.array([np.inf, np.inf]))
        assert hits.prim[0] >= 0 and hits.object[0] == 0
        assert abs(hits.t[0] - 4.0) < 0.05
        assert hits.prim[1] == -1 and hits.object[1] == -1 and np.isinf(hits.t[1])
        np.testing.assert_array_equal(hits.ng[:, 1], 0.0)
        assert hits.ng[2, 0] > 0.9  # unit outward normal at the north pole
        # tmax short of the sphere: no hit, not occluded
        short = acc.intersect(o[:, :1], d[:, :1], np.array([3.5]))
        assert short.prim[0] == -1
        assert not acc.occluded(o[:, :1], d[:, :1], np.array([3.5]))[0]
        assert acc.occluded(o[:, :1], d[:, :1], np.array([4.5]))[0]


def test_static_scene_built_once_across_frames():
    acc = make_accelerator(None, "embree")
    for i in range(4):  # loop over frames: only the dynamic box moves
        frame = _small_frame(shift=0.5 * i)
        acc.update(frame)
        o = np.array([[2.5 + 0.5 * i], [0.0], [5.0]])
        d = np.array([[0.0], [0.0], [-1.0]], dtype=np.float32)
        hits = acc.intersect(o, d, np.inf)
        assert hits.object[0] == 1  # the moved box is where this frame says
        assert abs(hits.t[0] - 4.75) < 1e-4
    assert acc.static_builds == 1
    assert acc.dynamic_builds == 4


def test_static_scene_rebuilt_when_static_triangles_change():
    acc = make_accelerator(None, "embree")
    acc.update(_small_frame())
    moved = _small_frame()
    moved.vertices[: moved.vertices.shape[0] // 4] += 0.25  # object 0 is flagged static but moved
    acc.update(moved)
    assert acc.static_builds == 2
    ref = make_accelerator(moved, "numpy")
    o = np.array([[0.1], [0.1], [5.0]])
    d = np.array([[0.0], [0.0], [-1.0]], dtype=np.float32)
    np.testing.assert_allclose(acc.intersect(o, d, np.inf).t, ref.intersect(o, d, np.inf).t, rtol=1e-5)


def test_unknown_backend_is_a_render_error():
    with pytest.raises(RenderError, match="unknown accelerator backend"):
        make_accelerator(None, "optix")


def _rays_through_interior(rng: np.random.Generator, centre: np.ndarray, r_in: float, n: int, dist: float = 10.0):
    """Rays from a sphere of radius ``dist`` about ``centre`` through uniform points of the ball of radius ``r_in``."""
    o = rng.normal(size=(n, 3))
    o = centre + dist * o / np.linalg.norm(o, axis=1, keepdims=True)
    p = rng.normal(size=(n, 3))
    p = centre + r_in * p / np.linalg.norm(p, axis=1, keepdims=True) * rng.random((n, 1)) ** (1.0 / 3.0)
    d = p - o
    return o.T, (d / np.linalg.norm(d, axis=1, keepdims=True)).T.astype(np.float32)


def _edge_rays(rng: np.random.Generator, frame, n: int, dist: float = 10.0):
    """Rays aimed at points on the triangles' edges (a tenth at vertices), arriving within ~45 degrees of head-on."""
    tris = np.asarray(frame.triangles).reshape(-1, 3)
    verts = np.asarray(frame.vertices, dtype=np.float64)
    e, k, s = rng.integers(0, tris.shape[0], n), rng.integers(0, 3, n), rng.random(n)
    s[: n // 10] = 0.0
    a, b = verts[tris[e, k]], verts[tris[e, (k + 1) % 3]]
    target = a + (b - a) * s[:, None]
    outward = target - verts.mean(axis=0)
    outward /= np.linalg.norm(outward, axis=1, keepdims=True)
    w = rng.normal(size=(n, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w = np.where((w * outward).sum(axis=1, keepdims=True) < 0, -w, w)
    keep = (w * outward).sum(axis=1) > 0.7
    origin, target = target[keep] + dist * w[keep], target[keep]
    d = target - origin
    return origin.T, (d / np.linalg.norm(d, axis=1, keepdims=True)).T.astype(np.float32), np.linalg.norm(d, axis=1)


def test_fast_traversal_leaks_only_at_shared_edges():
    """A closed, convex, outward-facing sphere mesh: every ray through its interior enters through the near side,
    so its first hit faces the ray (``ng . d < 0``); a hit facing away means the ray slipped through the near side.

    Rays through random interior points: both traversals find the near side (the fast one may slip a rare ray,
    measured 2 in 2 M). Rays aimed exactly at the triangles' shared edges: the robust traversal stops at the
    aimed point for nearly all of them, the fast one lets many more through (measured ~0.1 % vs ~10 %): the
    trade ``RenderConfig.traversal`` names.
    """
    rng = np.random.default_rng(5)
    frame = frame_from_meshes([uv_sphere(1.0, 24, 48)])
    acc = make_accelerator(frame, "embree")
    o, d = _rays_through_interior(rng, np.zeros(3), 0.5, 200_000)
    slipped = {}
    for robust in (True, False):
        h = acc.intersect(o, d, np.inf, robust=robust)
        assert (h.prim >= 0).all()
        slipped[robust] = int(((h.ng * d).sum(axis=0) > 0).sum())
        assert acc.occluded(o, d, np.full(o.shape[1], 20.0), robust=robust).all()
    assert slipped[True] == 0
    assert slipped[False] <= 20  # <= 1e-4 of the rays
    o, d, dist = _edge_rays(rng, frame, 100_000)
    past = {robust: int((acc.intersect(o, d, np.inf, robust=robust).t > dist + 1e-3).sum()) for robust in (True, False)}
    n = o.shape[1]
    assert past[True] < 0.005 * n
    assert past[False] > 0.02 * n
    assert past[False] > 10 * past[True]


def test_surface_table_is_the_triangles_own_gather():
    """The triangle table (built per frame from coordinate rows, for speed) holds what a plain ``vertices[tris]``
    gather gives: corners, edges, unit normals, shading-normal differences, bounds, offsets, in contiguous rows."""
    from semantics_cli.render import vec
    from semantics_cli.render.surface import RAY_OFFSET_EXTENT, RAY_OFFSET_RELATIVE, SurfaceTable
    from semantics_cli.render.testscenes import table_frame

    frame = table_frame(0.0)
    tab = SurfaceTable.from_frame(frame)
    pts = np.asarray(frame.vertices, dtype=np.float64)[np.asarray(frame.triangles)]  # (t, 3, 3)
    nrm = np.asarray(frame.normals, dtype=np.float64)[np.asarray(frame.triangles)]
    e1, e2 = (pts[:, 1] - pts[:, 0]).T, (pts[:, 2] - pts[:, 0]).T
    lo, hi = pts.reshape(-1, 3).min(axis=0), pts.reshape(-1, 3).max(axis=0)
    radius = 0.5 * np.linalg.norm(hi - lo)
    np.testing.assert_array_equal(tab.p0, pts[:, 0].T.astype(np.float32))
    np.testing.assert_array_equal(tab.e1, e1.astype(np.float32))
    np.testing.assert_array_equal(tab.e2, e2.astype(np.float32))
    np.testing.assert_array_equal(tab.ng[:, :-1], vec.normalize(vec.cross(e1, e2)).astype(np.float32))
    np.testing.assert_array_equal(tab.n0, nrm[:, 0].T.astype(np.float32))
    np.testing.assert_array_equal(tab.dn1, (nrm[:, 1] - nrm[:, 0]).T.astype(np.float32))
    np.testing.assert_array_equal(tab.dn2, (nrm[:, 2] - nrm[:, 0]).T.astype(np.float32))
    np.testing.assert_array_equal(tab.centre, 0.5 * (lo + hi))
    assert tab.radius == radius
    floor = 2.0 * radius * RAY_OFFSET_EXTENT
    np.testing.assert_array_equal(tab.offset, np.maximum(np.abs(pts).max(axis=(1, 2)) * RAY_OFFSET_RELATIVE,
                                                         floor).astype(np.float32))
    assert all(a.flags.c_contiguous for a in (tab.p0, tab.e1, tab.e2, tab.ng, tab.n0, tab.dn1, tab.dn2))
