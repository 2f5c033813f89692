"""BasisCurves as native Embree curves (render/embree/curves.py) against closed forms and the tessellation.

The references: a straight tube's closed-form distance and normal, and the
project's own tessellation of the same curves (model.curves, tolerance 0.5 % of
the width) traced by Embree as triangles.
"""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.model import curves as curvelib
from semantics_cli.model.scene import CurveSet
from semantics_cli.render.embree import binding_problem

pytestmark = pytest.mark.skipif(binding_problem() is not None, reason=f"no Embree binding: {binding_problem()}")


def _set(kind, basis, wrap, points, widths, counts, objects, normals=None):
    return CurveSet(kind, basis, wrap, np.asarray(points, float), np.asarray(widths, float),
                    np.asarray(counts, np.int64), np.asarray(objects, np.int32),
                    None if normals is None else np.asarray(normals, float))


def _down_rays(xs, ys, z=5.0):
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    o = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
    d = np.tile(np.array([[0.0], [0.0], [-1.0]], np.float32), (1, gx.size))
    return o, d


@pytest.mark.parametrize("basis", ["linear", "bezier", "bspline", "catmullRom"])
def test_a_straight_tube_is_a_cylinder(basis):
    from semantics_cli.render.embree.curves import CurveScene

    if basis == "linear":
        cs = _set("linear", "", "nonperiodic", [(-2, 0, 0), (2, 0, 0)], [0.5, 0.5], [2], [7])
    elif basis == "bezier":
        cs = _set("cubic", "bezier", "nonperiodic", [(-2, 0, 0), (-0.5, 0, 0), (0.5, 0, 0), (2, 0, 0)], [0.5] * 4,
                  [4], [7])
    else:  # pinned: the curve starts and ends at its end points
        cs = _set("cubic", basis, "pinned", [(-2, 0, 0), (-1, 0, 0), (0, 0, 0), (1, 0, 0), (2, 0, 0)], [0.5] * 5,
                  [5], [7])
    o, d = _down_rays(np.linspace(-1.5, 1.5, 7), np.linspace(-0.3, 0.3, 25))
    obj, t, ng = CurveScene([cs]).closest(o, d, np.inf)
    y = o[1]
    inside = np.abs(y) < 0.25 - 1e-3
    outside = np.abs(y) > 0.25 + 1e-3
    assert (obj[inside] == 7).all() and (obj[outside] == -1).all() and np.isinf(t[outside]).all()
    np.testing.assert_allclose(t[inside], 5.0 - np.sqrt(0.25**2 - y[inside] ** 2), atol=2e-4)
    want = np.stack([np.zeros(inside.sum()), y[inside], np.sqrt(0.25**2 - y[inside] ** 2)]) / 0.25
    np.testing.assert_allclose(np.abs(ng[:, inside]), np.abs(want), atol=2e-3)


def _tessellation_hits(cs, o, d, tolerance=0.005):
    """Objects of the closest hits on the tessellation of ``cs`` (the project's curves model)."""
    from semantics_cli.render.embree import kernels as ek
    from semantics_cli.render.embree import library

    topology = curvelib.CurveTopology.build(cs.vertex_counts, cs.type, cs.basis, cs.wrap)
    normals = None if cs.normals is None else ("vertex", cs.normals)
    tess = curvelib.tessellate(topology, cs.points, ("vertex", cs.widths), tolerance, normals)
    scene = library.Scene(True)
    scene.add_triangles(tess.vertices.astype(np.float32), tess.triangles)
    scene.commit()
    orows = np.ascontiguousarray(o.T, np.float32)
    drows = np.ascontiguousarray(d.T, np.float32)
    tfar = np.full(o.shape[1], 1e37, np.float32)
    prim = ek.closest_prims(library.library().addresses["rtcIntersect1"], scene.handle, orows, drows, tfar)
    return prim >= 0, np.where(prim >= 0, tfar, np.inf)


CURVED = [
    ("cubic", "bezier", "nonperiodic", 7),
    ("cubic", "bspline", "nonperiodic", 6),
    ("cubic", "bspline", "pinned", 6),
    ("cubic", "bspline", "periodic", 6),
    ("cubic", "catmullRom", "pinned", 6),
    ("cubic", "catmullRom", "periodic", 6),
    ("linear", "", "periodic", 40),  # small turns at the joints: see the test
]


@pytest.mark.parametrize("kind,basis,wrap,n", CURVED, ids=[f"{b or 'linear'}-{w}" for _, b, w, _ in CURVED])
@pytest.mark.parametrize("ribbon", [False, True], ids=["tube", "ribbon"])
def test_curved_curves_cover_what_their_tessellation_covers(kind, basis, wrap, n, ribbon):
    """A wavy curve of varying width in the z = 0 plane seen from above: the pixels the native curve covers are
    the tessellation's, up to a band of the tessellation's tolerance along the silhouette. (Linear tubes are
    cones joined by spheres in Embree: at a sharp kink that covers more than the tessellation's rings, so the
    polyline here turns by 9 degrees a joint.)"""
    from semantics_cli.render.embree.curves import CurveScene

    a = np.linspace(0.0, 2 * np.pi, n, endpoint=wrap != "periodic")
    points = np.stack([2.0 * np.cos(a), 1.2 * np.sin(a) + 0.3 * np.sin(3 * a), 0.1 * np.cos(2 * a)], axis=1)
    widths = 0.25 + 0.1 * np.sin(a)
    normals = np.tile([0.0, 0.0, 1.0], (n, 1)) if ribbon else None
    cs = _set(kind, basis, wrap, points, widths, [n], [3], normals)
    o, d = _down_rays(np.linspace(-2.6, 2.6, 131), np.linspace(-1.8, 1.8, 91))
    obj, t, _ = CurveScene([cs]).closest(o, d, np.inf)
    ref_hit, ref_t = _tessellation_hits(cs, o, d)
    got_hit = obj == 3
    assert (obj[~got_hit] == -1).all() and 0.05 < ref_hit.mean() < 0.6
    # only rays within the tolerance band of the silhouette differ; ribbons: Embree's normal-oriented curves
    # follow the radius "approximately" (its documentation: a guide-curve construction that ignores second
    # derivatives), narrower than the true ribbon where it bends (here up to ~20 % of the width)
    assert (got_hit == ref_hit).mean() > (0.975 if ribbon else 0.99)
    both = got_hit & ref_hit
    # the ends of segments differ: Embree's cubic tubes are open there (a kinked bezier joint shows a gap), its
    # linear ones end in half spheres, the tessellation's tubes run on or end in flat caps
    topology = curvelib.CurveTopology.build(cs.vertex_counts, kind, basis, wrap)
    segs = np.arange(topology.segment_curve.size)
    control = topology.expand(points)
    ends = np.concatenate([curvelib.evaluate(topology, control, segs, np.full(segs.size, x)) for x in (0.0, 1.0)])
    both &= np.min(np.linalg.norm(o[:2].T[:, None] - ends[None, :, :2], axis=2), axis=1) > 0.4
    # the distance to the surface, as far as a 0.5 % tessellation of the radius allows
    np.testing.assert_allclose(t[both], ref_t[both], atol=0.03 if not ribbon else 0.01)


def test_ribbons_face_their_normals():
    """A flat ribbon facing +z: hit from above within its width, never edge-on."""
    from semantics_cli.render.embree.curves import CurveScene

    cs = _set("cubic", "bezier", "nonperiodic", [(-2, 0, 0), (-0.7, 0, 0), (0.7, 0, 0), (2, 0, 0)], [0.6] * 4, [4],
              [5], normals=[(0, 0, 1)] * 4)
    scene = CurveScene([cs])
    o, d = _down_rays(np.linspace(-1.5, 1.5, 5), np.linspace(-0.5, 0.5, 41))
    obj, t, ng = scene.closest(o, d, np.inf)
    inside = np.abs(o[1]) < 0.3 - 1e-3
    assert (obj[inside] == 5).all() and (obj[np.abs(o[1]) > 0.3 + 1e-3] == -1).all()
    np.testing.assert_allclose(t[inside], 5.0, atol=1e-4)
    np.testing.assert_allclose(np.abs(ng[2, inside]), 1.0, atol=1e-4)
    side = np.stack([np.linspace(-1.5, 1.5, 50), np.full(50, 3.0), np.zeros(50)])  # rays along the ribbon's plane
    obj, _, _ = scene.closest(side, np.tile(np.array([[0.0], [-1.0], [0.0]], np.float32), (1, 50)), np.inf)
    assert (obj == -1).mean() > 0.9


def test_several_sets_map_segments_to_their_objects():
    from semantics_cli.render.embree.curves import CurveScene

    a = _set("linear", "", "nonperiodic", [(-2, 1, 0), (0, 1, 0), (2, 1, 0), (-2, -1, 0), (2, -1, 0)], [0.4] * 5,
             [3, 2], [1, 2])
    b = _set("cubic", "bezier", "nonperiodic", [(-2, 0, 0), (-1, 0, 0), (1, 0, 0), (2, 0, 0)], [0.4] * 4, [4], [9])
    o, d = _down_rays(np.array([-1.5, -0.5, 0.5, 1.5]), np.array([1.0, 0.0, -1.0, 0.5]))
    obj, _, _ = CurveScene([a, b]).closest(o, d, np.inf)
    np.testing.assert_array_equal(obj.reshape(4, 4), np.tile([1, 9, 2, -1], (4, 1)))
