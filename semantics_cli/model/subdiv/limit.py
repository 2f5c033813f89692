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

    Attributes
    ----------
    position : Stencils
        (level vertices, level vertices): limit positions.
    fans : Fans
        The level's corners grouped into normal fans (cut at sharp edges).
    """

    def __init__(self, level: Level, scheme: str, tangents: bool = True):
        self.scheme = scheme
        self.level = level
        self.rule = vertex_rule(level.vert_sharpness, level.sharp_edge_count(level.edge_sharpness))
        self.position = self._positions(level, scheme)
        if tangents:  # (face-varying channels need positions only)
            self.fans = fans(level, level.edge_sharpness > 0)
            self._tangents(level, scheme)

    # ------------------------------------------------------------ positions
    def _positions(self, level: Level, scheme: str) -> Stencils:
        nv = level.num_verts
        rule = self.rule
        n = level.vert_faces.astype(np.float64)
        smooth = (rule == SMOOTH) & (level.vert_faces == level.vert_edges) & (level.vert_faces >= 3)
        corner = ~smooth & (rule != CREASE)
        crease = rule == CREASE
        nn = np.maximum(n, 1.0)
        if scheme == CATMARK:
            face_w = 1.0 / (nn * (nn + 5.0))
            edge_w = 4.0 * face_w
            self_w = 1.0 - nn * (edge_w + face_w)
        else:
            edge_w = 1.0 / (nn + 3.0 / (8.0 * loop_beta(nn)))
            face_w = np.zeros(nv)
            self_w = 1.0 - nn * edge_w
        verts = np.arange(nv, dtype=np.int64)
        rows = [verts]
        cols = [verts]
        weights = [np.where(smooth, self_w, 0.0) + corner + crease * (2.0 / 3.0)]
        v, other, e = level.incident()
        rows.append(v)
        cols.append(other)
        weights.append(np.where(smooth[v], edge_w[v], 0.0) + crease[v] * (level.edge_sharpness[e] > 0) / 6.0)
        if scheme == CATMARK:
            cv = level.verts
            diagonal = level.verts[level.corner_next[level.corner_next]]
            rows.append(cv)
            cols.append(diagonal)
            weights.append(np.where(smooth[cv], face_w[cv], 0.0))
        cat = np.concatenate
        return Stencils.from_triplets(cat(rows), cat(cols), cat(weights), nv, nv)

    # ------------------------------------------------------------- tangents
    def _tangents(self, level: Level, scheme: str) -> None:
        fan: Fans = self.fans
        cv = level.verts
        k = fan.size
        s = fan.count
        # ring of every fan: corner i's outgoing edge is ring edge i, its incoming edge ring edge i + 1
        rep = np.repeat(np.arange(s, dtype=np.int64), k)
        pos = np.arange(rep.size, dtype=np.int64) - np.repeat(fan.offsets[:-1], k)
        corner = fan.corners
        edge_i = cv[level.corner_next[corner]]  # e_i, i < k
        last = fan.offsets[1:] - 1
        trail = cv[level.corner_prev[fan.corners[last]]]  # e_k (== e_0 for a closed fan)
        diag = cv[level.corner_next[level.corner_next[corner]]]  # d_i (quads)
        vert = fan.vertex
        rule = self.rule[vert]
        whole = fan.size == level.vert_faces[vert]
        smooth = (rule == SMOOTH) & whole & (k >= 3) & (level.vert_faces[vert] == level.vert_edges[vert])
        crease = (rule == CREASE) & ~fan.closed
        corner1 = ~smooth & ~crease & (k == 1)
        two = (rule == SMOOTH) & whole & (k == 2)  # a valence-2 smooth vertex: OpenSubdiv's corner tangents
        t1 = _Rows(s)
        t2 = _Rows(s)
        kk = k[rep].astype(np.float64)
        if scheme == CATMARK:
            _catmark_smooth(t1, t2, rep, pos, kk, edge_i, diag, smooth[rep])
            _catmark_crease(t1, t2, rep, pos, kk, edge_i, diag, vert, trail, crease)
        else:
            _loop_smooth(t1, t2, rep, pos, kk, edge_i, smooth[rep])
            _loop_crease(t1, t2, rep, pos, kk, edge_i, vert, trail, crease)
        # one-face corner fans (and valence-2 smooth vertices): t1 = e0 - v, t2 = e1 - v
        pair = np.flatnonzero(corner1 | two)
        first = fan.corners[fan.offsets[pair]]
        t1.add(pair, cv[level.corner_next[first]], 1.0)
        t1.add(pair, vert[pair], -1.0)
        t2.add(pair, cv[level.corner_prev[first]], 1.0)
        t2.add(pair, vert[pair], -1.0)
        nl = level.num_verts
        self.tan1 = t1.stencils(nl)
        self.tan2 = t2.stencils(nl)
        self.uses_tangents = smooth | crease | corner1 | two
        # every fan's corner cross products (the fallback, and the normal of the other corner fans)
        self._cross_fan = rep
        self._cross_v = vert[rep]
        self._cross_a = edge_i
        self._cross_b = cv[level.corner_prev[corner]]
        del trail

    # ------------------------------------------------------------ per frame
    def positions(self, points: np.ndarray) -> np.ndarray:
        """(v, 3) limit positions of the level's points (v, 3)."""
        return self.position.apply(points)

    def normals(self, points: np.ndarray) -> np.ndarray:
        """(fans, 3) unit limit normals from the level's points (v, 3) (see the module docstring)."""
        n = np.cross(self.tan1.apply(points), self.tan2.apply(points))
        length = np.linalg.norm(n, axis=1)
        extent = np.linalg.norm(points.max(axis=0) - points.min(axis=0)) if points.size else 1.0
        # tangents of a degenerate (flat, collapsed) ring are ~0: the fan's corner cross products instead
        need = ~self.uses_tangents | (length <= 1e-12 * max(extent, 1e-300) ** 2)
        if need.any():
            n[need] = self._cross_sums(points, np.flatnonzero(need))
        length = np.linalg.norm(n, axis=1)
        ok = length > 0
        out = np.zeros_like(n)
        out[ok] = n[ok] / length[ok, None]
        out[~ok] = (0.0, 0.0, 1.0)
        return out

    def _cross_sums(self, points: np.ndarray, fan_ids: np.ndarray) -> np.ndarray:
        """(len(fan_ids), 3): the sum of each fan's corner cross products (e_i - v) x (e_i+1 - v)."""
        sel = np.zeros(self.fans.count, dtype=bool)
        sel[fan_ids] = True
        entries = np.flatnonzero(sel[self._cross_fan])
        v = points[self._cross_v[entries]]
        cross = np.cross(points[self._cross_a[entries]] - v, points[self._cross_b[entries]] - v)
        where = np.searchsorted(fan_ids, self._cross_fan[entries])
        return np.stack([np.bincount(where, weights=cross[:, i], minlength=fan_ids.size) for i in range(3)], axis=1)


class _Rows:
    """Triplets of a fan-row stencil."""

    def __init__(self, rows: int):
        self.n = rows
        self.r: list[np.ndarray] = []
        self.c: list[np.ndarray] = []
        self.w: list[np.ndarray] = []

    def add(self, rows, cols, weights) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        self.r.append(rows)
        self.c.append(np.asarray(cols, dtype=np.int64))
        self.w.append(np.broadcast_to(np.asarray(weights, dtype=np.float64), rows.shape))

    def stencils(self, num_cols: int) -> Stencils:
        cat = np.concatenate
        if not self.r:
            return Stencils.from_triplets([], [], [], self.n, num_cols)
        return Stencils.from_triplets(cat(self.r), cat(self.c), cat(self.w), self.n, num_cols)


def _catmark_smooth(t1, t2, rep, pos, kk, edge_i, diag, on) -> None:
    theta = 2.0 * np.pi / np.maximum(kk, 3.0)  # (only fans of >= 3 faces are smooth)
    lam = 5.0 / 16.0 + (np.cos(theta) + np.cos(theta / 2.0) * np.sqrt(2.0 * (9.0 + np.cos(theta)))) / 16.0
    face_scale = 1.0 / (4.0 * lam - 1.0)
    i = pos.astype(np.float64)
    r, e, d = rep[on], edge_i[on], diag[on]
    c0, c1, cm = np.cos(i * theta)[on], np.cos((i + 1) * theta)[on], np.cos((i - 1) * theta)[on]
    fs = face_scale[on]
    t1.add(r, e, 4.0 * c0)
    t1.add(r, d, fs * (c0 + c1))
    t2.add(r, e, 4.0 * cm)
    t2.add(r, d, fs * (cm + c0))


def _loop_smooth(t1, t2, rep, pos, kk, edge_i, on) -> None:
    a = (2.0 * np.pi / kk * pos)[on]
    t1.add(rep[on], edge_i[on], np.cos(a))
    t2.add(rep[on], edge_i[on], np.sin(a))


def _catmark_crease(t1, t2, rep, pos, kk, edge_i, diag, vert, trail, crease) -> None:
    """Crease tangents per fan: ring edges 0..k (0 the leading, k the trailing crease edge), faces 0..k-1."""
    fans_c = np.flatnonzero(crease)
    t1.add(fans_c, edge_i[_first_of(rep, fans_c)], 0.5)
    t1.add(fans_c, trail[fans_c], -0.5)
    on = crease[rep]
    r, i, k, e, d = rep[on], pos[on].astype(np.float64), kk[on], edge_i[on], diag[on]
    # k == 1: a single face; k == 2: the regular crease; k > 2: Biermann et al.
    k_f = np.zeros(crease.size)
    k_f[rep] = kk
    kf = k_f[fans_c]
    one, reg, irr = fans_c[kf == 1], fans_c[kf == 2], fans_c[kf > 2]
    t2.add(one, vert[one], -6.0)
    t2.add(one, trail[one], 3.0)
    t2.add(reg, vert[reg], -4.0 / 6.0)
    t2.add(reg, trail[reg], -1.0 / 6.0)
    is1, isr, isi = k == 1, k == 2, k > 2
    t2.add(r[is1], e[is1], 3.0)  # e_0 of a one-face fan
    # regular: e_0 -1/6, e_1 4/6, e_2 (trail) -1/6, d_0 and d_1 1/6
    t2.add(r[isr], e[isr], np.where(i[isr] == 0, -1.0 / 6.0, 4.0 / 6.0))
    t2.add(r[isr], d[isr], 1.0 / 6.0)
    kk_i = k_f[irr]
    theta_f = np.pi / np.maximum(kk_i, 1.0)
    denom_f = 1.0 / (kk_i * (3.0 + np.cos(theta_f)))
    big_r = (np.cos(theta_f) + 1.0) / np.sin(theta_f)
    t2.add(irr, vert[irr], 4.0 * big_r * (np.cos(theta_f) - 1.0) * denom_f)
    t2.add(irr, trail[irr], -big_r * (1.0 + 2.0 * np.cos(theta_f)) * denom_f)
    ki, ii, ri, ei, di = k[isi], i[isi], r[isi], e[isi], d[isi]
    theta = np.pi / ki
    denom = 1.0 / (ki * (3.0 + np.cos(theta)))
    rr = (np.cos(theta) + 1.0) / np.sin(theta)
    edge_w = np.where(ii == 0, -rr * (1.0 + 2.0 * np.cos(theta)), 4.0 * np.sin(ii * theta)) * denom
    face_w = (np.sin(ii * theta) + np.sin((ii + 1.0) * theta)) * denom
    t2.add(ri, ei, edge_w)
    t2.add(ri, di, face_w)


def _loop_crease(t1, t2, rep, pos, kk, edge_i, vert, trail, crease) -> None:
    """Loop's crease tangents (OpenSubdiv's scaling, which does not matter for normals)."""
    fans_c = np.flatnonzero(crease)
    t1.add(fans_c, edge_i[_first_of(rep, fans_c)], 1.5)
    t1.add(fans_c, trail[fans_c], -1.5)
    on = crease[rep]
    r, i, k, e = rep[on], pos[on].astype(np.float64), kk[on], edge_i[on]
    k_f = np.zeros(crease.size)
    k_f[rep] = kk
    kf = k_f[fans_c]
    # interior edges of a fan of k faces: k - 1
    one, two, three, more = fans_c[kf == 1], fans_c[kf == 2], fans_c[kf == 3], fans_c[kf > 3]
    root3 = np.sqrt(3.0)
    t2.add(one, vert[one], -6.0)
    t2.add(one, trail[one], 3.0)
    t2.add(r[k == 1], e[k == 1], 3.0)
    t2.add(two, vert[two], -3.0)
    t2.add(r[(k == 2) & (i == 1)], e[(k == 2) & (i == 1)], 3.0)
    t2.add(three, vert[three], -root3)
    t2.add(three, trail[three], -root3 / 2.0)
    m3 = k == 3
    t2.add(r[m3], e[m3], np.where(i[m3] == 0, -root3 / 2.0, root3))
    km = k_f[more]
    t2.add(more, trail[more], -3.0 * np.sin(np.pi / np.maximum(km, 1.0)))
    mm = k > 3
    theta = np.pi / k[mm]
    w = np.where(i[mm] == 0, -3.0 * np.sin(theta), -6.0 * (np.cos(theta) - 1.0) * np.sin(i[mm] * theta))
    t2.add(r[mm], e[mm], w)


def _first_of(rep: np.ndarray, fan_ids: np.ndarray) -> np.ndarray:
    """Index (into the flattened rings) of the first ring entry of each fan in ``fan_ids``."""
    starts = np.searchsorted(rep, fan_ids)
    return starts
