"""One level of uniform refinement: Catmull–Clark or Loop, with semi-sharp creases and corners.

:func:`refine` turns a :class:`~semantics_cli.model.subdiv.topology.Level` into
its child level and the :class:`~semantics_cli.model.subdiv.sparse.Stencils`
that compute the child points from the parent points. The rules are the
published ones that OpenSubdiv (and so Hydra, RenderMan, Blender) implements:

Catmull–Clark (any polygons; every child face is a quad)
    face point = the face's centroid; smooth edge point = (a + b + F0 + F1) / 4
    (with ``triangleSubdivisionRule = smooth``, edges next to triangles weight
    their face points 0.47 instead of 0.25, as OpenSubdiv does); smooth vertex of
    valence n: ((n - 2) v + Σ eᵢ / n + Σ Fᵢ / n) / n.
Loop (triangles; each splits into four)
    smooth edge point = 3/8 (a + b) + 1/8 (o0 + o1) (the opposite vertices);
    smooth vertex: (1 - n β) v + β Σ eᵢ with β = (5/8 - (3/8 + cos(2π/n)/4)²) / n.
Both
    a crease (sharp) edge's point is its midpoint; a vertex with two sharp edges
    follows the crease rule (eₐ + 6 v + e_b) / 8; a sharp vertex, or one with more
    than two sharp edges, is a corner (it stays). Sharpness decreases by 1 per
    level (uniform creasing; ``inf`` stays): an edge of sharpness s in (0, 1)
    blends its smooth and crease points by s, and a vertex whose rule changes
    between this level and the next (a sharpness decaying through zero) blends
    the two rules' points by the mean of the decaying sharpnesses (clamped to 1),
    OpenSubdiv's fractional weight.

Child points are numbered faces, edges, vertices (Catmull–Clark) or edges,
vertices (Loop); child faces are contiguous per parent face, in corner order.
Holes are refined like any face (their neighbours' limit is unchanged); their
children are holes.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model.subdiv.sparse import Stencils
from semantics_cli.model.subdiv.topology import Level, decrement

__all__ = ["CATMARK", "LOOP", "SCHEMES", "SMOOTH", "CREASE", "CORNER", "refine", "vertex_rule"]

CATMARK = "catmullClark"
LOOP = "loop"
SCHEMES = (CATMARK, LOOP)

#: vertex rules
SMOOTH, CREASE, CORNER = 0, 1, 2

#: OpenSubdiv's face-point weight of an edge next to a triangle under triangleSubdivisionRule = smooth
_SMOOTH_TRI_EDGE_WEIGHT = 0.470


def vertex_rule(vert_sharpness: np.ndarray, sharp_edges: np.ndarray) -> np.ndarray:
    """(v,) int: SMOOTH (0 or 1 sharp edge: a dart is smooth), CREASE (2), CORNER (a sharp vertex, or > 2)."""
    return np.where(
        (vert_sharpness > 0) | (sharp_edges > 2), CORNER, np.where(sharp_edges == 2, CREASE, SMOOTH)
    ).astype(np.int64)


def loop_beta(n: np.ndarray) -> np.ndarray:
    """Loop's smooth-vertex edge weight β(n)."""
    n = np.maximum(np.asarray(n, dtype=np.float64), 1.0)
    return (0.625 - (0.375 + 0.25 * np.cos(2.0 * np.pi / n)) ** 2) / n


class _Triplets:
    """(row, col, weight) lists, concatenated once."""

    def __init__(self):
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.weights: list[np.ndarray] = []

    def add(self, rows, cols, weights) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        cols = np.asarray(cols, dtype=np.int64)
        weights = np.broadcast_to(np.asarray(weights, dtype=np.float64), rows.shape)
        keep = weights != 0.0
        self.rows.append(rows[keep])
        self.cols.append(cols[keep])
        self.weights.append(weights[keep])

    def add_face_points(self, level: Level, rows, faces, weights) -> None:
        """Rows get ``weight`` times the centroid of ``faces`` (expanded to the faces' vertices)."""
        rows = np.asarray(rows, dtype=np.int64)
        weights = np.asarray(weights, dtype=np.float64)
        keep = weights != 0.0
        rows, faces, weights = rows[keep], np.asarray(faces, dtype=np.int64)[keep], weights[keep]
        rep, corner = level.face_corners(faces)
        self.add(rows[rep], level.verts[corner], weights[rep] / level.counts[faces][rep])

    def stencils(self, num_rows: int, num_cols: int) -> Stencils:
        cat = np.concatenate
        return Stencils.from_triplets(cat(self.rows), cat(self.cols), cat(self.weights), num_rows, num_cols)


def refine(level: Level, scheme: str, smooth_triangles: bool = False) -> tuple[Level, Stencils, np.ndarray]:
    """One level of refinement (see the module docstring).

    Parameters
    ----------
    level : Level
        The parent (Loop: triangles only).
    scheme : str
        :data:`CATMARK` or :data:`LOOP`.
    smooth_triangles : bool
        Catmull–Clark's ``triangleSubdivisionRule = smooth``.

    Returns
    -------
    child : Level
    stencils : Stencils
        (child points, parent points).
    child_face_parent : (child faces,) int64
        The parent face of every child face.
    """
    nv, ne, nf = level.num_verts, level.num_edges, level.num_faces
    if scheme == CATMARK:
        face_base, edge_base, vert_base = 0, nf, nf + ne
    elif scheme == LOOP:
        if level.counts.size and (level.counts != 3).any():
            raise ValueError("Loop subdivision needs triangles")
        face_base, edge_base, vert_base = -1, 0, ne
    else:
        raise ValueError(f"unknown subdivision scheme {scheme!r}")
    num_child = vert_base + nv
    es, vs = level.edge_sharpness, level.vert_sharpness
    es_child, vs_child = decrement(es), decrement(vs)
    t = _Triplets()
    if scheme == CATMARK:
        faces = np.arange(nf, dtype=np.int64)
        t.add_face_points(level, face_base + faces, faces, np.ones(nf))
    _edge_points(t, level, scheme, edge_base, smooth_triangles)
    _vertex_points(t, level, scheme, vert_base, es_child, vs_child)
    stencils = t.stencils(num_child, nv)
    child = _child_level(level, scheme, face_base, edge_base, vert_base, num_child, es_child, vs_child)
    parent = level.corner_face.copy() if scheme == CATMARK else np.repeat(np.arange(nf, dtype=np.int64), 4)
    return child, stencils, parent


def _child_level(level: Level, scheme: str, face_base: int, edge_base: int, vert_base: int, num_child: int,
                 es_child: np.ndarray, vs_child: np.ndarray) -> Level:
    """The child level's faces, edges and rotation, derived from the parent's (no sorting).

    Child edges: the two halves of every parent edge e (``2e`` at its first
    vertex, ``2e + 1`` at its second), keeping its decremented sharpness; then one
    smooth edge inside a face per parent corner c (``2E + c``): face point to the
    corner's outgoing edge point (Catmull–Clark), or the corner's outgoing to
    incoming edge point (Loop).
    """
    cv, ce = level.verts, level.corner_edge
    ev = level.edge_verts
    ne, nc = level.num_edges, level.num_corners
    nxt, prv, rot, pred = level.corner_next, level.corner_prev, level.rot, level.pred
    eo, ei = ce, ce[prv]
    half_o = 2 * eo + (ev[eo, 0] != cv)  # the half of the outgoing edge at the corner's vertex
    half_i = 2 * ei + (ev[ei, 0] != cv)
    inner = 2 * ne + np.arange(nc, dtype=np.int64)
    e_idx = np.arange(ne, dtype=np.int64)
    halves = np.stack([np.stack([vert_base + ev[:, 0], edge_base + e_idx], 1),
                       np.stack([vert_base + ev[:, 1], edge_base + e_idx], 1)], axis=1).reshape(-1, 2)
    half_faces = np.repeat(level.edge_faces, 2)
    half_nm = np.repeat(level.edge_nonmanifold, 2)
    if scheme == CATMARK:
        verts = np.stack([vert_base + cv, edge_base + eo, face_base + level.corner_face, edge_base + ei], 1)
        corner_edge = np.stack([half_o, inner, inner[prv], half_i], 1)
        inside = np.stack([edge_base + eo, face_base + level.corner_face], 1)
        q = 4 * np.arange(nc, dtype=np.int64)
        child_rot = np.stack([np.where(rot >= 0, 4 * rot, -1), np.where(pred >= 0, 4 * pred + 3, -1),
                              4 * nxt + 2, 4 * prv + 1], 1)
        counts = np.full(nc, 4, dtype=np.int64)
        del q
    else:
        nf = level.num_faces
        pos = np.arange(nc, dtype=np.int64) - level.offsets[level.corner_face]
        corner_face = 4 * level.corner_face + pos  # child face of each corner (the centre is 4 f + 3)
        centre = 4 * level.corner_face + 3
        corner_tris = np.stack([vert_base + cv, edge_base + eo, edge_base + ei], 1)
        tri_edges = np.stack([half_o, inner, half_i], 1)
        # centre corner j sits at E(eo(c_j)); its outgoing edge is the inner edge of c_j+1
        centre_verts = (edge_base + eo).reshape(nf, 3)
        centre_edges = inner[nxt].reshape(nf, 3)
        verts = np.concatenate([corner_tris.reshape(nf, 3, 3), centre_verts[:, None]], axis=1).reshape(-1, 3)
        corner_edge = np.concatenate([tri_edges.reshape(nf, 3, 3), centre_edges[:, None]], axis=1).reshape(-1, 3)
        inside = np.stack([edge_base + eo, edge_base + ei], 1)
        # rotation: corner triangle positions (V, Eo, Ei), centre positions j
        rot_v = np.where(rot >= 0, 3 * (4 * level.corner_face[np.maximum(rot, 0)] + pos[np.maximum(rot, 0)]), -1)
        rot_eo = np.where(pred >= 0, 3 * (4 * level.corner_face[np.maximum(pred, 0)] + pos[np.maximum(pred, 0)]) + 2,
                          -1)
        rot_ei = 3 * centre + pos[prv]
        corner_rot = np.stack([rot_v, rot_eo, rot_ei], 1)
        centre_rot = (3 * corner_face + 1).reshape(nf, 3)
        child_rot = np.concatenate([corner_rot.reshape(nf, 3, 3), centre_rot[:, None]], axis=1).reshape(-1, 3)
        counts = np.full(4 * nf, 3, dtype=np.int64)
    edge_verts = np.concatenate([halves, inside])
    edge_faces = np.concatenate([half_faces, np.full(nc, 2, dtype=np.int64)])
    edge_nm = np.concatenate([half_nm, np.zeros(nc, dtype=bool)])
    edge_s = np.concatenate([np.repeat(es_child, 2), np.zeros(nc)])
    child_vs = np.zeros(num_child)
    child_vs[vert_base:] = vs_child
    parent = level.corner_face if scheme == CATMARK else np.repeat(np.arange(level.num_faces, dtype=np.int64), 4)
    return Level.derived(counts, verts.reshape(-1), num_child, corner_edge.reshape(-1), edge_verts, edge_faces,
                         edge_nm, child_rot.reshape(-1), edge_s, child_vs, level.holes[parent])


def _edge_points(t: _Triplets, level: Level, scheme: str, edge_base: int, smooth_triangles: bool) -> None:
    es = level.edge_sharpness
    ne = level.num_edges
    smooth = np.where(es <= 0.0, 1.0, np.where(es >= 1.0, 0.0, 1.0 - es))
    smooth[level.edge_faces != 2] = 0.0  # a smooth edge has two faces (boundary and non-manifold edges are sharp)
    crease = 1.0 - smooth
    rows = edge_base + np.arange(ne, dtype=np.int64)
    a, b = level.edge_verts[:, 0], level.edge_verts[:, 1]
    ce, cf = level.corner_edge, level.corner_face
    if scheme == CATMARK:
        face_w = np.full(ne, 0.25)
        if smooth_triangles:
            tri = (level.counts[cf] == 3).astype(np.float64)
            tris = np.bincount(ce, weights=tri, minlength=ne)  # triangles among the edge's two faces
            any_tri = tris > 0
            # 0.5 * (w0 + w1) for both faces, w = 0.47 for a triangle and 0.25 otherwise
            face_w = np.where(any_tri, 0.5 * (tris * _SMOOTH_TRI_EDGE_WEIGHT + (2 - tris) * 0.25), 0.25)
        vert_w = 0.5 * (1.0 - 2.0 * face_w)
        w_end = crease * 0.5 + smooth * vert_w
        t.add(rows, a, w_end)
        t.add(rows, b, w_end)
        t.add_face_points(level, edge_base + ce, cf, (smooth * face_w)[ce])
    else:
        w_end = crease * 0.5 + smooth * 0.375
        t.add(rows, a, w_end)
        t.add(rows, b, w_end)
        opposite = level.verts[level.corner_prev]  # triangles: the vertex across the corner's outgoing edge
        t.add(edge_base + ce, opposite, smooth[ce] * 0.125)


def _vertex_points(t: _Triplets, level: Level, scheme: str, vert_base: int, es_child, vs_child) -> None:
    nv = level.num_verts
    es, vs = level.edge_sharpness, level.vert_sharpness
    parent_rule = vertex_rule(vs, level.sharp_edge_count(es))
    child_rule = vertex_rule(vs_child, level.sharp_edge_count(es_child))
    # fractional weight of the parent rule where the rule changes (sharpness decaying through zero)
    v_trans = (vs > 0) & (vs_child <= 0)
    e_trans = (es > 0) & (es_child <= 0)
    ends = level.edge_verts.reshape(-1)
    trans_sum = np.where(v_trans, vs, 0.0) + np.bincount(
        ends, weights=np.repeat(np.where(e_trans, es, 0.0), 2), minlength=nv
    )
    trans_count = v_trans.astype(np.float64) + np.bincount(
        ends, weights=np.repeat(e_trans.astype(np.float64), 2), minlength=nv
    )
    frac = np.minimum(np.where(trans_count > 0, trans_sum / np.maximum(trans_count, 1.0), 0.0), 1.0)
    same = (parent_rule == child_rule) | (parent_rule == SMOOTH)
    w_parent = np.where(same, 1.0, frac)
    w_child = 1.0 - w_parent
    a_smooth = w_parent * (parent_rule == SMOOTH) + w_child * (child_rule == SMOOTH)
    a_corner = w_parent * (parent_rule == CORNER) + w_child * (child_rule == CORNER)
    a_crease_parent = w_parent * (parent_rule == CREASE)
    a_crease_child = w_child * (child_rule == CREASE)
    n_edges = level.vert_edges.astype(np.float64)
    # the smooth rule needs an interior manifold vertex: elsewhere it is a corner (safety; sharpening ensures it)
    bad = (a_smooth > 0) & ((level.vert_edges != level.vert_faces) | (level.vert_edges < 2))
    a_corner = np.where(bad, a_corner + a_smooth, a_corner)
    a_smooth = np.where(bad, 0.0, a_smooth)
    n = np.maximum(n_edges, 1.0)
    if scheme == CATMARK:
        self_smooth = (n - 2.0) / n
        ring_w = 1.0 / (n * n)
    else:
        beta = loop_beta(n)
        self_smooth = 1.0 - n * beta
        ring_w = beta
    verts = np.arange(nv, dtype=np.int64)
    t.add(vert_base + verts, verts, a_corner + a_smooth * self_smooth + 0.75 * (a_crease_parent + a_crease_child))
    v, other, e = level.incident()
    w_ring = a_smooth[v] * ring_w[v] + 0.125 * (a_crease_parent[v] * (es[e] > 0) + a_crease_child[v] * (es_child[e] > 0))
    t.add(vert_base + v, other, w_ring)
    if scheme == CATMARK:
        cv = level.verts
        t.add_face_points(level, vert_base + cv, level.corner_face, (a_smooth * ring_w)[cv])
