"""Limit positions and limit normals of the last refined level.

Pushing a refined level's points to the limit surface is a linear map
(:class:`Limit`, stencils built once per topology). Per vertex, by its rule at
that level (:func:`~semantics_cli.model.subdiv.refine.vertex_rule`; a
semi-sharp crease not yet decayed counts as sharp, as in OpenSubdiv's
``PrimvarRefiner::Limit``):

* Catmull–Clark smooth vertex of valence n (all faces quads):
  (n² v + 4 Σ eᵢ + Σ dᵢ) / (n (n + 5)), dᵢ the corners diagonal to v
  (n = 4: the bicubic B-spline's 16/36, 4/36, 1/36);
* Loop smooth vertex: (1 - n χ) v + χ Σ eᵢ, χ = 1 / (n + 3 / (8 β(n)));
* crease: (eₐ + 4 v + e_b) / 6 (the cubic B-spline of the crease); corner: v.

Normals are ``t1 × t2`` of the limit tangents, one per *fan* of faces around a
vertex bounded by sharp edges (:func:`~semantics_cli.model.subdiv.topology.fans`),
so a vertex on an infinitely sharp crease has one normal per side:

* smooth: Catmull–Clark t1 = Σ 4 cos(iθ) eᵢ + (cos iθ + cos (i+1)θ) dᵢ / (4λ - 1),
  λ = 5/16 + (cos θ + cos(θ/2) √(2 (9 + cos θ))) / 16, t2 the same rotated by
  one (Halstead et al.); Loop t1 = Σ cos(iθ) eᵢ, t2 = Σ sin(iθ) eᵢ;
* crease, per side: t1 = along the crease (lead - trail), t2 across the side
  (the regular B-spline cross tangent, Biermann et al.'s formula for other
  valences);
* corner: (e₀ - v) × (e₁ - v) for a one-face fan, else the sum of the fan's
  corner cross products.

These are the masks OpenSubdiv's ``Sdc`` schemes publish (their magnitudes do
not matter: normals are normalised). A normal that comes out zero (a
degenerate cage) falls back to the sum of the fan's corner cross products.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model.subdiv.refine import CATMARK, CREASE, SMOOTH, loop_beta, vertex_rule
from semantics_cli.model.subdiv.sparse import Stencils
from semantics_cli.model.subdiv.topology import Fans, Level, fans

__all__ = ["Limit"]


class Limit:
    """Limit stencils of one level (built once; :meth:`positions` and :meth:`normals` per frame).

    Every stencil has one row per *fan* (:attr:`fans`), its entries laid out in
    ring order (the vertex, ring edges e_0..e_k, diagonal corners d_0..d_k-1),
    so they are built without sorting.

    Attributes
    ----------
    position : Stencils
        (fans, level vertices): the limit position of each fan's vertex.
    fans : Fans
        The level's corners grouped into normal fans (cut at sharp edges).
    vertex_fan : (v,) int64
        A fan of every vertex (-1: a vertex no face uses).
    """

    def __init__(self, level: Level, scheme: str, tangents: bool = True):
        self.scheme = scheme
        self.rule = vertex_rule(level.vert_sharpness, level.sharp_edge_count(level.edge_sharpness))
        self.fans = fans(level, level.edge_sharpness > 0)
        fan = self.fans
        self.vertex_fan = np.full(level.num_verts, -1, dtype=np.int64)
        self.vertex_fan[fan.vertex[::-1]] = np.arange(fan.count - 1, -1, -1)
        self._ring = _Ring(level, fan)
        ring = self._ring
        rule = self.rule[fan.vertex]
        n_faces = level.vert_faces[fan.vertex]
        whole = (fan.size == n_faces) & (n_faces == level.vert_edges[fan.vertex])
        self.smooth = (rule == SMOOTH) & whole & (fan.size >= 3)
        self.crease = (rule == CREASE) & ~fan.closed
        self.position = self._positions(ring, scheme)
        if tangents:  # (face-varying channels need positions only)
            self._tangents(ring, scheme, rule, whole)

    def vertex_positions(self) -> Stencils:
        """(level vertices, level vertices): the limit position of every vertex (0 for unused ones)."""
        rows = np.where(self.vertex_fan >= 0, self.vertex_fan, 0)
        picked = self.position.take_rows(rows)
        if (self.vertex_fan >= 0).all():
            return picked
        keep = np.repeat(self.vertex_fan >= 0, np.diff(picked.indptr))
        counts = np.diff(picked.indptr) * (self.vertex_fan >= 0)
        indptr = np.zeros(rows.size + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        return Stencils(indptr, picked.cols[keep], picked.weights[keep], picked.num_cols)

    # ------------------------------------------------------------ positions
    def _positions(self, ring: _Ring, scheme: str) -> Stencils:
        fan = self.fans
        n = fan.size.astype(np.float64)
        smooth, crease = self.smooth, self.crease
        if scheme == CATMARK:
            face_w = 1.0 / (n * (n + 5.0))
            edge_w = 4.0 * face_w
            self_w = 1.0 - n * (edge_w + face_w)
        else:
            edge_w = 1.0 / (n + 3.0 / (8.0 * loop_beta(n)))
            face_w = np.zeros(fan.count)
            self_w = 1.0 - n * edge_w
        w = ring.weights()
        w.v[:] = np.where(smooth, self_w, np.where(crease, 2.0 / 3.0, 1.0))
        w.e[:] = np.where(smooth[ring.rep], edge_w[ring.rep], 0.0)
        w.e[ring.first] += np.where(crease, 1.0 / 6.0, 0.0)
        w.trail[:] = np.where(crease, 1.0 / 6.0, 0.0)
        w.d[:] = np.where(smooth[ring.rep], face_w[ring.rep], 0.0)
        return ring.stencils(w)

    # ------------------------------------------------------------- tangents
    def _tangents(self, ring: _Ring, scheme: str, rule: np.ndarray, whole: np.ndarray) -> None:
        fan = self.fans
        k = fan.size
        smooth, crease = self.smooth, self.crease
        corner1 = ~smooth & ~crease & (k == 1)
        two = (rule == SMOOTH) & whole & (k == 2)  # a valence-2 smooth vertex: OpenSubdiv's corner tangents
        t1, t2 = ring.weights(), ring.weights()
        if scheme == CATMARK:
            _catmark_smooth(t1, t2, ring, smooth)
            _catmark_crease(t1, t2, ring, crease)
        else:
            _loop_smooth(t1, t2, ring, smooth)
            _loop_crease(t1, t2, ring, crease)
        # one-face corner fans (and valence-2 smooth vertices): t1 = e0 - v, t2 = e1 - v (e1: the ring's next edge)
        pair = corner1 | two
        t1.v[pair] = -1.0
        t1.e[ring.first[pair]] = 1.0
        t2.v[pair] = -1.0
        second = np.where(k >= 2, ring.first + 1, -1)
        t2.e[second[pair & (k >= 2)]] = 1.0
        t2.trail[pair & (k == 1)] = 1.0
        self.tan1 = ring.stencils(t1)
        self.tan2 = ring.stencils(t2)
        self.uses_tangents = smooth | crease | pair

    # ------------------------------------------------------------ per frame
    def positions(self, points: np.ndarray) -> np.ndarray:
        """(fans, 3) limit positions of every fan's vertex from the level's points (v, 3)."""
        return self.position.apply(points)

    def normals(self, points: np.ndarray) -> np.ndarray:
        """(fans, 3) unit limit normals from the level's points (v, 3) (see the module docstring)."""
        n = np.cross(self.tan1.apply(points), self.tan2.apply(points))
        length = np.linalg.norm(n, axis=1)
        extent = np.linalg.norm(points.max(axis=0) - points.min(axis=0)) if points.size else 1.0
        # tangents of a degenerate (flat, collapsed) ring are ~0: the fan's corner cross products instead
        need = ~self.uses_tangents | (length <= 1e-12 * max(extent, 1e-300) ** 2)
        if need.any():
            n[need] = self._ring.cross_sums(points, np.flatnonzero(need))
        length = np.linalg.norm(n, axis=1)
        ok = length > 0
        out = np.zeros_like(n)
        out[ok] = n[ok] / length[ok, None]
        out[~ok] = (0.0, 0.0, 1.0)
        return out


class _Weights:
    """Per-entry weights of a ring-layout stencil: the vertex, ring edges e_0..e_k-1, e_k, diagonals d_0..d_k-1."""

    def __init__(self, fans: int, entries: int):
        self.v = np.zeros(fans)
        self.e = np.zeros(entries)
        self.trail = np.zeros(fans)
        self.d = np.zeros(entries)


class _Ring:
    """The ring of every fan, flattened: corner i's outgoing edge is ring edge i, its incoming edge ring edge i+1.

    Attributes
    ----------
    rep : (n,) int64
        The fan of every ring entry (entries of a fan are contiguous, in ring order).
    pos : (n,) int64
        Position i of the entry in its fan.
    first : (fans,) int64
        The entry of each fan's position 0.
    """

    def __init__(self, level: Level, fan: Fans):
        cv = level.verts
        k = fan.size
        self.k = k
        self.rep = np.repeat(np.arange(fan.count, dtype=np.int64), k)
        self.first = fan.offsets[:-1]
        self.pos = np.arange(self.rep.size, dtype=np.int64) - self.first[self.rep]
        corner = fan.corners
        self.vertex = fan.vertex
        self.edge = cv[level.corner_next[corner]]  # e_i
        self.diag = cv[level.corner_next[level.corner_next[corner]]]  # d_i (quads)
        self.next_edge = cv[level.corner_prev[corner]]  # e_i+1
        self.trail = self.next_edge[fan.offsets[1:] - 1]  # e_k (== e_0 for a closed fan)
        self.num_cols = level.num_verts
        # the stencil layout: per fan [v, e_0..e_k-1, e_k, d_0..d_k-1]
        size = 2 * k + 2
        self.offsets = np.zeros(fan.count + 1, dtype=np.int64)
        np.cumsum(size, out=self.offsets[1:])
        base = self.offsets[:-1]
        self.at_v = base
        self.at_e = base[self.rep] + 1 + self.pos
        self.at_trail = base + 1 + k
        self.at_d = base[self.rep] + 2 + k[self.rep] + self.pos
        cols = np.zeros(int(self.offsets[-1]), dtype=np.int64)
        cols[self.at_v] = self.vertex
        cols[self.at_e] = self.edge
        cols[self.at_trail] = self.trail
        cols[self.at_d] = self.diag
        self.cols = cols
        self.row_of = np.repeat(np.arange(fan.count, dtype=np.int64), size)

    def weights(self) -> _Weights:
        return _Weights(self.k.size, self.rep.size)

    def stencils(self, w: _Weights) -> Stencils:
        weights = np.zeros(self.cols.size)
        weights[self.at_v] = w.v
        weights[self.at_e] = w.e
        weights[self.at_trail] = w.trail
        weights[self.at_d] = w.d
        keep = weights != 0.0
        indptr = np.zeros(self.k.size + 1, dtype=np.int64)
        np.cumsum(np.bincount(self.row_of[keep], minlength=self.k.size), out=indptr[1:])
        return Stencils(indptr, self.cols[keep].astype(np.int32), weights[keep], self.num_cols)

    def cross_sums(self, points: np.ndarray, fan_ids: np.ndarray) -> np.ndarray:
        """(len(fan_ids), 3): the sum of each fan's corner cross products (e_i - v) x (e_i+1 - v)."""
        sel = np.zeros(self.k.size, dtype=bool)
        sel[fan_ids] = True
        entries = np.flatnonzero(sel[self.rep])
        v = points[self.vertex[self.rep[entries]]]
        cross = np.cross(points[self.edge[entries]] - v, points[self.next_edge[entries]] - v)
        where = np.searchsorted(fan_ids, self.rep[entries])
        return np.stack([np.bincount(where, weights=cross[:, i], minlength=fan_ids.size) for i in range(3)], axis=1)


def _catmark_smooth(t1: _Weights, t2: _Weights, ring: _Ring, on: np.ndarray) -> None:
    kk = np.maximum(ring.k.astype(np.float64), 3.0)  # (only fans of >= 3 faces are smooth)
    theta = 2.0 * np.pi / kk
    lam = 5.0 / 16.0 + (np.cos(theta) + np.cos(theta / 2.0) * np.sqrt(2.0 * (9.0 + np.cos(theta)))) / 16.0
    face_scale = (1.0 / (4.0 * lam - 1.0))[ring.rep]
    th = theta[ring.rep]
    i = ring.pos.astype(np.float64)
    sel = on[ring.rep]
    c0, c1, cm = np.cos(i * th), np.cos((i + 1) * th), np.cos((i - 1) * th)
    t1.e[:] = np.where(sel, 4.0 * c0, 0.0)
    t1.d[:] = np.where(sel, face_scale * (c0 + c1), 0.0)
    t2.e[:] = np.where(sel, 4.0 * cm, 0.0)
    t2.d[:] = np.where(sel, face_scale * (cm + c0), 0.0)


def _loop_smooth(t1: _Weights, t2: _Weights, ring: _Ring, on: np.ndarray) -> None:
    a = 2.0 * np.pi / np.maximum(ring.k, 1)[ring.rep] * ring.pos
    sel = on[ring.rep]
    t1.e[:] = np.where(sel, np.cos(a), 0.0)
    t2.e[:] = np.where(sel, np.sin(a), 0.0)


def _catmark_crease(t1: _Weights, t2: _Weights, ring: _Ring, crease: np.ndarray) -> None:
    """Crease tangents per fan: ring edges 0..k (0 the leading, k the trailing crease edge), faces 0..k-1."""
    k = ring.k
    t1.e[ring.first[crease]] += 0.5
    t1.trail[crease] = -0.5
    kf = k.astype(np.float64)
    # k == 1: a single face; k == 2: the regular crease; k > 2: Biermann et al.
    one, reg, irr = crease & (k == 1), crease & (k == 2), crease & (k > 2)
    t2.v[one] = -6.0
    t2.trail[one] = 3.0
    t2.e[ring.first[one]] = 3.0
    t2.v[reg] = -4.0 / 6.0
    t2.trail[reg] = -1.0 / 6.0
    sel = reg[ring.rep]
    t2.e[sel] = np.where(ring.pos[sel] == 0, -1.0 / 6.0, 4.0 / 6.0)
    t2.d[sel] = 1.0 / 6.0
    theta = np.pi / np.maximum(kf, 1.0)
    denom = 1.0 / (np.maximum(kf, 1.0) * (3.0 + np.cos(theta)))
    big_r = (np.cos(theta) + 1.0) / np.sin(theta)
    t2.v[irr] = (4.0 * big_r * (np.cos(theta) - 1.0) * denom)[irr]
    t2.trail[irr] = (-big_r * (1.0 + 2.0 * np.cos(theta)) * denom)[irr]
    sel = irr[ring.rep]
    r = ring.rep[sel]
    ii = ring.pos[sel].astype(np.float64)
    th, dn, rr = theta[r], denom[r], big_r[r]
    t2.e[sel] = np.where(ii == 0, -rr * (1.0 + 2.0 * np.cos(th)), 4.0 * np.sin(ii * th)) * dn
    t2.d[sel] = (np.sin(ii * th) + np.sin((ii + 1.0) * th)) * dn


def _loop_crease(t1: _Weights, t2: _Weights, ring: _Ring, crease: np.ndarray) -> None:
    """Loop's crease tangents (OpenSubdiv's scaling, which does not matter for normals)."""
    k = ring.k
    t1.e[ring.first[crease]] += 1.5
    t1.trail[crease] = -1.5
    root3 = np.sqrt(3.0)
    # a fan of k faces has k - 1 interior edges
    one, two, three, more = (crease & (k == 1), crease & (k == 2), crease & (k == 3), crease & (k > 3))
    t2.v[one] = -6.0
    t2.trail[one] = 3.0
    t2.e[ring.first[one]] = 3.0
    t2.v[two] = -3.0
    t2.e[ring.first[two] + 1] = 3.0
    t2.v[three] = -root3
    t2.trail[three] = -root3 / 2.0
    sel = three[ring.rep]
    t2.e[sel] = np.where(ring.pos[sel] == 0, -root3 / 2.0, root3)
    theta = np.pi / np.maximum(k.astype(np.float64), 1.0)
    t2.trail[more] = (-3.0 * np.sin(theta))[more]
    sel = more[ring.rep]
    th = theta[ring.rep[sel]]
    ii = ring.pos[sel].astype(np.float64)
    t2.e[sel] = np.where(ii == 0, -3.0 * np.sin(th), -6.0 * (np.cos(th) - 1.0) * np.sin(ii * th))
