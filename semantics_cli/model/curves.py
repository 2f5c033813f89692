"""BasisCurves as numpy: segments, basis evaluation, widths, and their tessellation into triangles.

Pure numpy; :mod:`semantics_cli.usd.curves` reads the attributes and calls these
functions. Everything follows the ``UsdGeomBasisCurves`` specification:

* Types ``linear`` and ``cubic``; cubic bases ``bezier`` (vstep 3),
  ``bspline`` and ``catmullRom`` (vstep 1), evaluated in matrix form
  ``p(t) = [t^3 t^2 t 1] M [P0 P1 P2 P3]`` (:data:`BASIS`), ``t`` in [0, 1]
  per segment. Segment ``k`` of a nonperiodic curve uses control points
  ``k*vstep .. k*vstep+3``; a periodic curve wraps its indices around (the
  last segments reuse the first ``4 - vstep`` points); ``pinned`` bspline and
  catmullRom curves get the phantom points ``P[-1] = 2 P[0] - P[1]`` and
  ``P[n] = 2 P[n-1] - P[n-2]`` (so they start at ``P[0]`` and end at
  ``P[n-1]``), pinned linear and bezier curves are nonperiodic ones.
* Widths are diameters: ``vertex`` widths are interpolated with the curve's
  basis (phantom widths as for points), ``varying`` ones linearly along each
  segment (one value per segment end), ``uniform`` per curve, ``constant``.
* Curves whose vertex count the specification does not allow are skipped
  (:func:`valid_curves`).

Tessellation (:func:`tessellate`)
---------------------------------
Each curve becomes a closed **round tube** (no camera needed) of
:func:`tube_sides` sides, or, when normals are authored (USD: an oriented
curve), a **ribbon** facing the interpolated normal, two-sided (front and back
triangles). Each side of the tessellation's silhouette stays within
``tolerance`` times the local width of the true one, half of it for each of the
two errors:

* the width error: the tube's ring has ``S`` sides and its corners on a circle
  of radius ``r / (0.5 (1 + cos(pi/S)))``, so its silhouette's half-width,
  whatever the view, lies within ``r (1 +- tan^2(pi/2S))`` and
  ``S = tube_sides(tolerance)`` is the least count keeping
  ``tan^2(pi/2S) <= tolerance`` (5 %: 8 sides);
* the chord error: a cubic segment is cut into ``m`` equal parameter steps with
  ``max|p''| / (8 m^2) <= tolerance * r`` (the interpolation-error bound of a
  chord; ``p''`` is linear in ``t`` so its maximum is at an end), ``r`` half the
  segment's mean width, at most :data:`MAX_STEPS` steps; linear segments are
  exact.

So in pixels the silhouette is off by less than ``tolerance`` times the curve's
width in pixels: sub-pixel for any curve narrower than ``1 / tolerance`` pixels.
Rings
follow a rotation-minimising (parallel-transport) frame, so tubes do not twist;
open tubes are closed by flat caps, so every tessellation is watertight.
Shading normals are the tube's radial directions (the ribbon's normal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "BASIS",
    "MAX_STEPS",
    "CurveTopology",
    "Tessellated",
    "evaluate",
    "segment_counts",
    "tessellate",
    "tube_sides",
    "valid_curves",
]

#: cubic basis matrices (rows: coefficients of t^3, t^2, t, 1) and vsteps
BASIS = {
    "bezier": (np.array([[-1.0, 3.0, -3.0, 1.0], [3.0, -6.0, 3.0, 0.0], [-3.0, 3.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]), 3),
    "bspline": (np.array([[-1.0, 3.0, -3.0, 1.0], [3.0, -6.0, 3.0, 0.0], [-3.0, 0.0, 3.0, 0.0], [1.0, 4.0, 1.0, 0.0]])
                / 6.0, 1),
    "catmullRom": (np.array([[-1.0, 3.0, -3.0, 1.0], [2.0, -5.0, 4.0, -1.0], [-1.0, 0.0, 1.0, 0.0], [0.0, 2.0, 0.0, 0.0]])
                   / 2.0, 1),
}

#: most parameter steps per cubic segment (a hair with a zero-width tip would otherwise ask for thousands)
MAX_STEPS = 64


def _pinned(curve_type: str, basis: str, wrap: str) -> bool:
    return wrap == "pinned" and curve_type == "cubic" and basis in ("bspline", "catmullRom")


def _periodic(wrap: str) -> bool:
    return wrap == "periodic"


def valid_curves(counts: np.ndarray, curve_type: str, basis: str, wrap: str) -> np.ndarray:
    """(c,) bool: curves whose vertex count the specification allows for this type, basis and wrap."""
    n = np.asarray(counts, dtype=np.int64)
    if curve_type == "linear":
        return n >= (3 if _periodic(wrap) else 2)
    vstep = BASIS[basis][1]
    if _periodic(wrap):
        return (n >= 3) & (n % vstep == 0)
    if _pinned(curve_type, basis, wrap):
        return n >= 2
    return (n >= 4) & ((n - 4) % vstep == 0)


def segment_counts(counts: np.ndarray, curve_type: str, basis: str, wrap: str) -> np.ndarray:
    """(c,) int64 segments per (valid) curve, the specification's table."""
    n = np.asarray(counts, dtype=np.int64)
    if curve_type == "linear":
        return n if _periodic(wrap) else n - 1
    vstep = BASIS[basis][1]
    if _periodic(wrap):
        return n // vstep
    if _pinned(curve_type, basis, wrap):
        return n - 1
    return (n - 4) // vstep + 1


@dataclass(frozen=True)
class CurveTopology:
    """Segments of a batch of valid curves.

    Attributes
    ----------
    expand_a, expand_b : (m,) int64
        Control point ``i`` of the evaluated (pinned: phantom-extended) curves is
        ``2 P[a] - P[b]`` for a phantom point, ``P[a]`` otherwise (``b == a``).
    expand_phantom : (m,) bool
    segment_points : (s, order) int64
        Evaluated control points of each segment (order 2 linear, 4 cubic).
    segment_curve : (s,) int64
    segment_varying : (s, 2) int64
        ``varying`` values at the segment's ends.
    periodic : bool
    """

    curve_type: str
    basis: str
    counts: np.ndarray
    expand_a: np.ndarray
    expand_b: np.ndarray
    expand_phantom: np.ndarray
    segment_points: np.ndarray
    segment_curve: np.ndarray
    segment_varying: np.ndarray
    periodic: bool

    @classmethod
    def build(cls, counts: np.ndarray, curve_type: str, basis: str, wrap: str) -> CurveTopology:
        """Segments of curves with vertex ``counts`` (all valid: see :func:`valid_curves`)."""
        counts = np.asarray(counts, dtype=np.int64).reshape(-1)
        c = counts.size
        first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        pinned = _pinned(curve_type, basis, wrap)
        # evaluated control points: pinned curves gain a phantom point at each end
        ext = counts + 2 if pinned else counts
        ext_first = np.concatenate([[0], np.cumsum(ext)[:-1]]).astype(np.int64)
        curve_of = np.repeat(np.arange(c), ext)
        local = np.arange(int(ext.sum())) - ext_first[curve_of]
        if pinned:
            src = np.clip(local - 1, 0, counts[curve_of] - 1)
            a = first[curve_of] + src
            head, tail = local == 0, local == ext[curve_of] - 1
            b = a.copy()
            b[head] = a[head] + 1
            b[tail] = a[tail] - 1
            phantom = head | tail
        else:
            a = first[curve_of] + local
            b = a.copy()
            phantom = np.zeros(a.size, bool)
        nseg = segment_counts(counts, curve_type, basis, wrap)
        seg_curve = np.repeat(np.arange(c), nseg)
        seg_first = np.concatenate([[0], np.cumsum(nseg)[:-1]]).astype(np.int64)
        k = np.arange(int(nseg.sum())) - seg_first[seg_curve]
        if curve_type == "linear":
            order, vstep = 2, 1
        else:
            order, vstep = 4, BASIS[basis][1]
        offs = k[:, None] * vstep + np.arange(order)[None]
        n_here = ext[seg_curve][:, None]
        offs = offs % n_here if _periodic(wrap) else offs
        seg_points = ext_first[seg_curve][:, None] + offs
        nvar = nseg if _periodic(wrap) else nseg + 1
        var_first = np.concatenate([[0], np.cumsum(nvar)[:-1]]).astype(np.int64)
        ends = np.stack([k, k + 1], axis=1)
        if _periodic(wrap):
            ends = ends % nvar[seg_curve][:, None]
        seg_varying = var_first[seg_curve][:, None] + ends
        return cls(curve_type, basis, counts, a, b, phantom, seg_points, seg_curve, seg_varying, _periodic(wrap))

    @property
    def num_varying(self) -> int:
        """Values a ``varying`` primvar holds."""
        return int(self.segment_varying.max(initial=-1)) + 1

    def expand(self, values: np.ndarray) -> np.ndarray:
        """Per-control-point values -> values at the evaluated control points (phantoms extrapolated)."""
        values = np.asarray(values, dtype=np.float64)
        out = values[self.expand_a]
        ph = self.expand_phantom
        out[ph] = 2.0 * values[self.expand_a[ph]] - values[self.expand_b[ph]]
        return out


def _powers(t: np.ndarray, derivative: int) -> np.ndarray:
    """(m, 4) rows [t^3 t^2 t 1] or their first/second derivatives."""
    one, zero = np.ones_like(t), np.zeros_like(t)
    if derivative == 0:
        return np.stack([t**3, t**2, t, one], axis=1)
    if derivative == 1:
        return np.stack([3.0 * t**2, 2.0 * t, one, zero], axis=1)
    return np.stack([6.0 * t, 2.0 * one, zero, zero], axis=1)


def evaluate(topology: CurveTopology, control: np.ndarray, segment: np.ndarray, t: np.ndarray,
             derivative: int = 0) -> np.ndarray:
    """Values (or derivatives) of vertex-interpolated data at parameters ``t`` of segments ``segment``.

    Parameters
    ----------
    topology : CurveTopology
    control : (m, d) float64
        Data at the evaluated control points (:meth:`CurveTopology.expand` of per-point data).
    segment : (q,) int64
    t : (q,) float64
        In [0, 1].
    derivative : {0, 1, 2}

    Returns
    -------
    (q, d) float64
    """
    control = np.asarray(control, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    pts = control[topology.segment_points[segment]]  # (q, order, d)
    if topology.curve_type == "linear":
        w = [1.0 - t, t] if derivative == 0 else ([-np.ones_like(t), np.ones_like(t)] if derivative == 1
                                                   else [np.zeros_like(t)] * 2)
        weights = np.stack(w, axis=1)
    else:
        weights = _powers(t, derivative) @ BASIS[topology.basis][0]
    return np.einsum("qj,qjd->qd", weights, pts)


def tube_sides(tolerance: float) -> int:
    """Sides of a tube's ring keeping its silhouette width within ``tolerance`` of the true width."""
    # the silhouette's half-width lies within r (1 +- tan^2(pi / 2S)), so the width within that fraction
    return max(3, math.ceil(math.pi / (2.0 * math.atan(math.sqrt(tolerance))) - 1e-9))


@dataclass(frozen=True)
class Tessellated:
    """Triangles of a batch of curves (local space of the prim)."""

    vertices: np.ndarray  # (v, 3)
    triangles: np.ndarray  # (t, 3) int64, counter-clockwise from outside
    normals: np.ndarray  # (v, 3) unit
    edge_mask: np.ndarray  # (t, 3) bool: triangle edge e is a tube/ribbon edge, not a quad diagonal
    triangle_curve: np.ndarray  # (t,) int64


def _unit(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = length > 1e-300
    out = np.where(ok, v / np.where(ok, length, 1.0), 0.0)
    if fallback is not None:
        out = np.where(ok, out, fallback)
    return out


# reference directions for a curve's first frame, away from the axes (curves often run along one): the
# frame then depends smoothly on the tangent except near these directions, not at every axis-aligned curve
_REFERENCE = np.array([0.267261, 0.534522, 0.801784])  # (1, 2, 3) / sqrt(14)
_REFERENCE_ALT = np.array([0.801784, -0.267261, 0.534522])  # (3, -1, 2) / sqrt(14), perpendicular to it


def _perpendicular(t: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each unit row of ``t``, a smooth function of it almost everywhere."""
    a = np.cross(t, _REFERENCE)
    b = np.cross(t, _REFERENCE_ALT)
    use_a = np.linalg.norm(a, axis=1) >= 0.3
    return _unit(np.where(use_a[:, None], a, b))


def _samples(topology: CurveTopology, control: np.ndarray, widths_ref: np.ndarray, tolerance: float):
    """Parameter samples: (segment, t) per sample, in curve order; per curve its first sample and count."""
    nseg = topology.segment_points.shape[0]
    if topology.curve_type == "cubic":
        m = BASIS[topology.basis][0]
        pts = control[topology.segment_points]  # (s, 4, 3)
        q0 = np.einsum("j,sjd->sd", m[0], pts)
        q1 = np.einsum("j,sjd->sd", m[1], pts)
        curvature = np.maximum(np.linalg.norm(2.0 * q1, axis=1), np.linalg.norm(6.0 * q0 + 2.0 * q1, axis=1))
        allowed = tolerance * 0.5 * np.maximum(widths_ref, 1e-300)
        steps = np.ceil(np.sqrt(curvature / (8.0 * allowed)))
        steps = np.clip(np.nan_to_num(steps, nan=1.0, posinf=MAX_STEPS), 1, MAX_STEPS).astype(np.int64)
    else:
        steps = np.ones(nseg, dtype=np.int64)
    seg_of = np.repeat(np.arange(nseg), steps)
    first = np.concatenate([[0], np.cumsum(steps)[:-1]])
    t = (np.arange(int(steps.sum())) - first[seg_of]) / steps[seg_of]
    curve_of = topology.segment_curve[seg_of]
    if not topology.periodic:  # the last segment's end closes each open curve
        c = topology.counts.size
        last_seg = np.flatnonzero(np.r_[topology.segment_curve[1:] != topology.segment_curve[:-1], True])
        seg_of = np.concatenate([seg_of, last_seg])
        t = np.concatenate([t, np.ones(c)])
        curve_of = np.concatenate([curve_of, topology.segment_curve[last_seg]])
        order = np.argsort(curve_of, kind="stable")
        seg_of, t, curve_of = seg_of[order], t[order], curve_of[order]
    counts = np.bincount(curve_of, minlength=topology.counts.size)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return seg_of, t, curve_of, starts, counts


def _transport(tangents: np.ndarray, curve_of: np.ndarray, starts: np.ndarray, counts: np.ndarray,
               periodic: bool) -> np.ndarray:
    """Rotation-minimising unit normals along each curve's samples (parallel transport, vectorised).

    Each sample starts with any perpendicular; the twist between consecutive samples (after moving one
    frame onto the next tangent by the smallest rotation) is accumulated along the curve and undone.
    """
    u0 = _perpendicular(tangents)
    n = tangents.shape[0]
    nxt = np.arange(n) + 1
    same = np.zeros(n, bool)
    same[:-1] = curve_of[1:] == curve_of[:-1]
    if periodic:  # the last sample of a closed curve continues into its first
        last = starts + counts - 1
        nxt[last] = starts
        same[last] = True
    nxt = np.where(same, nxt, 0)
    a, b = tangents, tangents[nxt]
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=1, keepdims=True)
    cos = np.sum(a * b, axis=1, keepdims=True)
    k = _unit(axis)
    v = u0
    moved = v * cos + np.cross(k, v) * sin + k * np.sum(k * v, axis=1, keepdims=True) * (1.0 - cos)
    target = u0[nxt]
    delta = np.arctan2(np.sum(np.cross(target, moved) * b, axis=1), np.sum(target * moved, axis=1))
    delta = np.where(same, delta, 0.0)
    # phi[i] = sum of delta over the curve's earlier steps
    step_in = np.zeros(n)
    step_in[1:] = np.where(curve_of[1:] == curve_of[:-1], delta[:-1], 0.0)
    phi = np.cumsum(step_in)
    phi -= phi[starts[curve_of]]
    if periodic:  # spread the loop's leftover twist evenly so the last ring meets the first
        last = starts + counts - 1
        total = phi[last] + delta[last]
        total = (total + np.pi) % (2.0 * np.pi) - np.pi
        frac = (np.arange(n) - starts[curve_of]) / counts[curve_of]
        phi -= total[curve_of] * frac
    c, s = np.cos(phi)[:, None], np.sin(phi)[:, None]
    w = np.cross(tangents, u0)
    return u0 * c + w * s


def tessellate(
    topology: CurveTopology,
    points: np.ndarray,
    widths: np.ndarray,
    tolerance: float,
    normals: np.ndarray | None = None,
) -> Tessellated:
    """Round tubes (or ribbons where ``normals`` are given) for a batch of curves.

    Parameters
    ----------
    topology : CurveTopology
    points : (n, 3) float64
        Authored control points.
    widths : tuple (str, array)
        ``("vertex", (n,))``, ``("varying", (topology.num_varying,))``, ``("uniform", (c,))`` or
        ``("constant", (1,))`` width values (diameters).
    tolerance : float
        Width and chord errors as a fraction of the width (see the module docstring).
    normals : tuple or None
        ``(interpolation, values)`` like ``widths``, 3-vectors: the curves are ribbons facing them.

    Returns
    -------
    Tessellated
    """
    control = topology.expand(np.asarray(points, dtype=np.float64))
    seg_of, t, curve_of, starts, counts = _samples(topology, control, _segment_widths(topology, widths), tolerance)
    centres = evaluate(topology, control, seg_of, t)
    d1 = evaluate(topology, control, seg_of, t, 1)
    # a zero derivative (coincident control points): the direction towards the neighbouring samples
    chord = np.zeros_like(centres)
    chord[1:-1] = centres[2:] - centres[:-2]
    chord[0], chord[-1] = centres[min(1, len(centres) - 1)] - centres[0], centres[-1] - centres[max(len(centres) - 2, 0)]
    tangents = _unit(d1, _unit(chord, np.array([0.0, 0.0, 1.0])))
    radius = 0.5 * np.maximum(_interpolate(topology, widths, seg_of, t, curve_of)[:, 0], 0.0)
    if normals is not None:
        facing = _interpolate(topology, normals, seg_of, t, curve_of)
        facing = facing - np.sum(facing * tangents, axis=1, keepdims=True) * tangents
        ok = np.linalg.norm(facing, axis=1) > 1e-12
        fallback = _transport(tangents, curve_of, starts, counts, topology.periodic)
        facing = np.where(ok[:, None], _unit(facing), fallback)
        return _ribbons(centres, tangents, facing, radius, curve_of, starts, counts, topology.periodic)
    u = _transport(tangents, curve_of, starts, counts, topology.periodic)
    return _tubes(centres, tangents, u, radius, curve_of, starts, counts, topology.periodic,
                  tube_sides(tolerance))


def _segment_widths(topology: CurveTopology, widths) -> np.ndarray:
    """(s,) a reference width per segment: the mean of the values it interpolates."""
    interp, values = widths
    values = np.abs(np.asarray(values, dtype=np.float64).reshape(-1))
    if interp == "vertex":
        return topology.expand(values)[topology.segment_points].mean(axis=1)
    if interp == "varying":
        return values[topology.segment_varying].mean(axis=1)
    if interp == "uniform":
        return values[topology.segment_curve]
    return np.full(topology.segment_curve.size, values[0])


def _interpolate(topology: CurveTopology, data, seg_of, t, curve_of) -> np.ndarray:
    """Primvar values at the samples: (q, d)."""
    interp, values = data
    values = np.asarray(values, dtype=np.float64)
    values = values.reshape(values.shape[0], -1)
    if interp == "vertex":
        return evaluate(topology, topology.expand(values), seg_of, t)
    if interp == "varying":
        ends = values[topology.segment_varying[seg_of]]
        return ends[:, 0] * (1.0 - t)[:, None] + ends[:, 1] * t[:, None]
    if interp == "uniform":
        return values[curve_of]
    return np.broadcast_to(values[:1], (t.size, values.shape[1])).copy()


def _links(curve_of, starts, counts, periodic) -> tuple[np.ndarray, np.ndarray]:
    """The samples joined to a next one, and every sample's next: consecutive samples of one curve (and, closed,
    the last back to the first). Returns ``(i, nxt)``: (m,) the joined samples, (q,) the next sample of each."""
    q = curve_of.shape[0]
    nxt = np.arange(q) + 1
    link = np.zeros(q, bool)
    link[:-1] = curve_of[1:] == curve_of[:-1]
    if periodic:
        last = starts + counts - 1
        nxt[last] = starts
        link[last] = counts > 1
    return np.flatnonzero(link), nxt


def _tubes(centres, tangents, u, radius, curve_of, starts, counts, periodic, sides) -> Tessellated:
    v = np.cross(tangents, u)
    theta = 2.0 * np.pi * np.arange(sides) / sides
    ring = np.cos(theta)[None, :, None] * u[:, None] + np.sin(theta)[None, :, None] * v[:, None]  # (q, S, 3)
    scale = 2.0 / (1.0 + math.cos(math.pi / sides))  # the ring's corners outside, its edges inside the circle
    verts = (centres[:, None] + (radius * scale)[:, None, None] * ring).reshape(-1, 3)
    norms = ring.reshape(-1, 3)
    q = centres.shape[0]
    i, nxt = _links(curve_of, starts, counts, periodic)
    j = np.arange(sides)
    a = i[:, None] * sides + j[None]
    b = i[:, None] * sides + (j[None] + 1) % sides
    c = nxt[i][:, None] * sides + (j[None] + 1) % sides
    d = nxt[i][:, None] * sides + j[None]
    quads = np.stack([np.stack([a, b, c], -1), np.stack([a, c, d], -1)], axis=2).reshape(-1, 3)
    quad_edges = np.tile(np.array([[True, True, False], [False, True, True]]), (a.size, 1))
    quad_curve = np.repeat(curve_of[i], 2 * sides)
    parts_t, parts_e, parts_c = [quads], [quad_edges], [quad_curve]
    if not periodic and sides >= 3:
        # flat caps: a fan over each end ring, on its own vertices (normal along the tangent)
        ends = np.concatenate([starts, starts + counts - 1])
        sign = np.concatenate([-np.ones(starts.size), np.ones(starts.size)])
        base = verts.shape[0]
        cap_verts = verts.reshape(q, sides, 3)[ends].reshape(-1, 3)
        cap_norms = np.repeat(tangents[ends] * sign[:, None], sides, axis=0)
        verts = np.concatenate([verts, cap_verts])
        norms = np.concatenate([norms, cap_norms])
        k = np.arange(1, sides - 1)
        first = base + np.arange(ends.size)[:, None] * sides
        fan_fwd = np.stack([first + 0 * k, first + k, first + k + 1], axis=-1)
        fan_back = np.stack([first + 0 * k, first + k + 1, first + k], axis=-1)
        fans = np.where((sign > 0)[:, None, None], fan_fwd, fan_back).reshape(-1, 3)
        fan_edges = np.zeros((ends.size, k.size, 3), bool)
        fan_edges[:, :, 1] = True  # the ring edge
        fan_edges[:, 0, 0] = True  # the first fan triangle's edge on the ring
        fan_edges[:, -1, 2] = True  # and the last one's
        back = sign < 0
        fan_edges[back] = fan_edges[back][:, :, [2, 1, 0]]  # reversed winding: edges 0 and 2 swap
        parts_t.append(fans)
        parts_e.append(fan_edges.reshape(-1, 3))
        parts_c.append(np.repeat(curve_of[ends], k.size))
    return Tessellated(verts, np.concatenate(parts_t).astype(np.int64), norms, np.concatenate(parts_e),
                       np.concatenate(parts_c).astype(np.int64))


def _ribbons(centres, tangents, facing, radius, curve_of, starts, counts, periodic) -> Tessellated:
    side = _unit(np.cross(tangents, facing))
    left = centres - radius[:, None] * side
    right = centres + radius[:, None] * side
    q = centres.shape[0]
    # front vertices 0 .. 2q-1 (facing), back vertices 2q .. 4q-1 (facing away)
    front = np.stack([left, right], axis=1).reshape(-1, 3)
    verts = np.concatenate([front, front])
    norms = np.concatenate([np.repeat(facing, 2, axis=0), -np.repeat(facing, 2, axis=0)])
    i, nxt = _links(curve_of, starts, counts, periodic)
    la, ra, lb, rb = 2 * i, 2 * i + 1, 2 * nxt[i], 2 * nxt[i] + 1
    # front: (left_i, right_i, right_next), (left_i, right_next, left_next): normal side x tangent = facing
    fr = np.stack([np.stack([la, ra, rb], -1), np.stack([la, rb, lb], -1)], axis=1).reshape(-1, 3)
    bk = fr[:, [0, 2, 1]] + 2 * q
    tris = np.concatenate([fr, bk])
    edges_one = np.tile(np.array([[True, True, False], [False, True, True]]), (i.size, 1))
    edges = np.concatenate([edges_one, edges_one[:, [2, 1, 0]]])
    tri_curve = np.tile(np.repeat(curve_of[i], 2), 2)
    return Tessellated(verts, tris.astype(np.int64), norms, edges, tri_curve.astype(np.int64))
