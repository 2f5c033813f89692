"""UsdGeom.BasisCurves as Embree 4 curve geometries: round tubes and normal-oriented ribbons, traced natively.

A frame's :class:`~semantics_cli.model.scene.CurveSet` (world-space control
points, widths and, for ribbons, normals, as USD authors them) becomes one
Embree geometry:

============  =============================  ====================================
USD           tubes (no normals)             ribbons (normals: oriented curves)
============  =============================  ====================================
linear        ``ROUND_LINEAR_CURVE``         ``NORMAL_ORIENTED_BEZIER_CURVE`` of
                                             the segments degree-elevated (exact)
bezier        ``ROUND_BEZIER_CURVE``         ``NORMAL_ORIENTED_BEZIER_CURVE``
bspline       ``ROUND_BSPLINE_CURVE``        ``NORMAL_ORIENTED_BSPLINE_CURVE``
catmullRom    ``ROUND_CATMULL_ROM_CURVE``    ``NORMAL_ORIENTED_CATMULL_ROM_CURVE``
============  =============================  ====================================

Embree evaluates positions and radii with the curve's own basis from
consecutive control points of its vertex buffer (two for linear, four for
cubic segments; a segment's index is its first point), exactly as
:class:`model.curves.CurveTopology <semantics_cli.model.curves.CurveTopology>`
defines USD's segments: pinned curves get their phantom end points
(``topology.expand``), periodic curves have their first ``order - vstep``
points repeated after their last, so every segment's points are consecutive.
Radius = width / 2 at every control point (``vertex`` widths are interpolated
with the basis, as USD's; the reader has turned other interpolations into
per-point widths).

How the native shapes differ from the tessellation (:mod:`semantics_cli.model.curves`,
measured in ``tests/test_embree_curves.py``): linear tubes are cones joined by
spheres (Embree's round linear curves, neighbour flags set inside each curve
so each joint is hit once), so their ends are round (a half sphere of the end
radius beyond the end point) and a sharp kink covers more than the
tessellation's rings do (a hexagon's 60-degree turns: a third more pixels);
cubic tubes are Embree's sweeps of a circle, open at every segment end (a
kinked bezier joint shows a gap, curve ends are open), exact within 0.5 % of the
width elsewhere; ribbons are Embree's normal-oriented curves, whose half width
only "approximately follows" the radius (Embree's documentation: its guide
surface ignores second derivatives), up to a fifth narrower where they bend.

The binding's accelerator (:mod:`semantics_cli.render.embree.accelerator`)
puts these geometries into the frame's traced scenes instead of the
tessellation's triangles (``FrameScene.curve_tris``), so every pass traces
them; a curve hit is folded onto a row of the curve's tessellation and its
interaction made by :mod:`semantics_cli.render.curve_hits`.
:class:`CurveScene` traces a frame's curve sets alone (closest hits: object,
distance, Embree's geometric normal): what the tests compare with the
tessellation and with closed forms, and what encode's exact coverage casts
(:mod:`semantics_cli.frameblock.curve_coverage`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model import curves as curvelib
from semantics_cli.model.scene import CurveSet
from semantics_cli.render.embree import kernels as ek
from semantics_cli.render.embree import library as lib

_ROUND = {"linear": lib.GEOMETRY_ROUND_LINEAR_CURVE, "bezier": lib.GEOMETRY_ROUND_BEZIER_CURVE,
          "bspline": lib.GEOMETRY_ROUND_BSPLINE_CURVE, "catmullRom": lib.GEOMETRY_ROUND_CATMULL_ROM_CURVE}
_ORIENTED = {"bezier": lib.GEOMETRY_NORMAL_ORIENTED_BEZIER_CURVE, "bspline": lib.GEOMETRY_NORMAL_ORIENTED_BSPLINE_CURVE,
             "catmullRom": lib.GEOMETRY_NORMAL_ORIENTED_CATMULL_ROM_CURVE}
#: Embree's neighbour flags of linear curve segments
_LEFT, _RIGHT = 1, 2


@dataclass(frozen=True)
class CurveBuffers:
    """One CurveSet as an Embree curve geometry's buffers.

    Attributes
    ----------
    kind : int
        The Embree geometry type.
    points : (m, 4) float32
        Control points and radii, each segment's consecutive from its index.
    index : (s,) uint32
        First control point of each segment.
    normals : (m, 3) float32 or None
        Ribbon normals per control point (normal-oriented curves).
    flags : (s,) uint8 or None
        Neighbour flags of linear segments.
    segment_object : (s,) int32
        Object of each segment (a hit's ``primID`` indexes it).
    """

    kind: int
    points: np.ndarray
    index: np.ndarray
    normals: np.ndarray | None
    flags: np.ndarray | None
    segment_object: np.ndarray


def buffers(cs: CurveSet) -> CurveBuffers:
    """The Embree buffers of one CurveSet (see the module docstring)."""
    counts = np.asarray(cs.vertex_counts, dtype=np.int64)
    basis = cs.basis if cs.type == "cubic" else "linear"
    if basis not in _ROUND:
        raise RenderError(f"curves of type {cs.type!r} basis {cs.basis!r} have no Embree geometry")
    topology = curvelib.CurveTopology.build(counts, cs.type, cs.basis, cs.wrap)
    control = topology.expand(np.asarray(cs.points, dtype=np.float64))
    radius = 0.5 * topology.expand(np.asarray(cs.widths, dtype=np.float64).reshape(-1, 1))[:, 0]
    normals = None if cs.normals is None else topology.expand(np.asarray(cs.normals, dtype=np.float64))
    order, vstep = (2, 1) if basis == "linear" else (4, curvelib.BASIS[basis][1])
    # the evaluated control points per curve, a periodic curve's first (order - vstep) repeated after its last;
    # periodic linear tubes also get their last point before their first (Embree reads a joined neighbour's
    # far point, index - 1 and index + 2)
    per_curve = counts + 2 if topology.expand_a.size != counts.sum() else counts  # pinned: two phantoms each
    lead = 1 if topology.periodic and basis == "linear" and normals is None else 0
    extra = (order - vstep + lead) if topology.periodic else 0
    ext = per_curve + extra + lead
    src_first = np.concatenate([[0], np.cumsum(per_curve)[:-1]]).astype(np.int64)
    ext_first = np.concatenate([[0], np.cumsum(ext)[:-1]]).astype(np.int64)
    curve_of = np.repeat(np.arange(counts.size), ext)
    local = np.arange(int(ext.sum())) - ext_first[curve_of] - lead
    src = src_first[curve_of] + local % per_curve[curve_of]
    ext_first = ext_first + lead  # where each curve's first point is
    pts, rad = control[src], radius[src]
    nrm = None if normals is None else normals[src]
    seg_curve = topology.segment_curve
    seg_first = np.concatenate([[0], np.cumsum(np.bincount(seg_curve, minlength=counts.size))[:-1]]).astype(np.int64)
    k = np.arange(seg_curve.size) - seg_first[seg_curve]
    index = ext_first[seg_curve] + k * vstep
    segment_object = np.asarray(cs.curve_object, dtype=np.int32)[seg_curve]
    if nrm is not None and basis == "linear":  # ribbons of linear curves: their segments as exact cubic beziers
        a, b = index, index + 1
        t = np.array([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0])[None, :, None]
        pts = (pts[a][:, None] * (1 - t) + pts[b][:, None] * t).reshape(-1, 3)
        rad = (rad[a][:, None] * (1 - t[..., 0]) + rad[b][:, None] * t[..., 0]).reshape(-1)
        nrm = (nrm[a][:, None] * (1 - t) + nrm[b][:, None] * t).reshape(-1, 3)
        index = np.arange(a.size, dtype=np.int64) * 4
        basis = "bezier"
    flags = None
    if basis == "linear" and nrm is None:
        nseg = np.bincount(seg_curve, minlength=counts.size)
        left = (k > 0) | topology.periodic
        right = (k < nseg[seg_curve] - 1) | topology.periodic
        flags = (left * _LEFT + right * _RIGHT).astype(np.uint8)
    kind = _ORIENTED[basis] if nrm is not None else _ROUND[basis]
    points = np.concatenate([pts, np.maximum(rad, 0.0)[:, None]], axis=1).astype(np.float32)
    return CurveBuffers(kind, points, index.astype(np.uint32), None if nrm is None else nrm.astype(np.float32),
                        flags, segment_object)


class CurveScene:
    """A frame's curve sets as one Embree scene, traced alone (closest hits: object, distance, normal)."""

    def __init__(self, sets, robust: bool = True) -> None:
        self.scene = lib.Scene(robust)
        self.geometries: list[CurveBuffers] = []
        for cs in sets:  # one geometry per curve set (a few per frame)
            b = buffers(cs)
            self.scene.add_curves(b.kind, b.points, b.index, b.normals, b.flags)
            self.geometries.append(b)
        self.scene.commit()
        objects = [b.segment_object for b in self.geometries]
        self.segment_object = np.append(np.concatenate(objects) if objects else np.zeros(0, np.int32), -1)
        sizes = np.array([b.index.size for b in self.geometries], dtype=np.int64)
        self.base = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if sizes.size else np.zeros(0, np.int64)
        self.fn = lib.library().addresses["rtcIntersect1"]

    def closest(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float):
        """Closest curve hits of rays (3, n): object (n,) int32 (-1: miss), distance (n,) float32 (inf),
        unit geometric normal (3, n) float32 (Embree's, towards no particular side; zeros on a miss)."""
        n = origins.shape[1]
        o = np.ascontiguousarray(np.asarray(origins).T, dtype=np.float32)
        d = np.ascontiguousarray(np.asarray(directions).T, dtype=np.float32)
        tfar = np.minimum(np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,)), 1e37).astype(np.float32)
        prim = np.full(n, -1, dtype=np.int64)
        geom = np.full(n, -1, dtype=np.int64)
        t = np.full(n, np.inf, dtype=np.float32)
        ng = np.zeros((n, 3), dtype=np.float32)
        ek.intersect_normals(self.fn, self.scene.handle, o, d, tfar, prim, geom, t, ng)
        hit = prim >= 0
        rows = np.where(hit, self.base[np.maximum(geom, 0)] + prim, -1) if self.base.size else np.full(n, -1)
        obj = np.take(self.segment_object, rows)
        length = np.linalg.norm(ng, axis=1, keepdims=True)
        ng = np.where(length > 0, ng / np.where(length > 0, length, 1.0), 0.0)
        return obj.astype(np.int32), t, np.ascontiguousarray(ng.T, dtype=np.float32)
