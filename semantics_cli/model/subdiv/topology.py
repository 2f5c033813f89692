"""The topology of one subdivision level: faces, corners, edges, fans, and their sharpness.

A :class:`Level` is a polygon mesh given as face sizes and corner vertices,
with what subdivision needs derived once, vectorised over all corners:

* corners: face, position, next and previous corner of the same face;
* edges: the unique undirected vertex pairs (``edge_verts``), the outgoing edge
  of every corner (``corner_edge``: vertex -> next vertex), faces per edge;
  an edge with more than two faces, or two faces that run along it in the same
  direction (inconsistent winding), is **non-manifold**;
* ``rot``: the corner of the same vertex in the face across the corner's
  incoming edge (-1 across a boundary or non-manifold edge). Walking ``rot``
  turns counter-clockwise around a vertex (seen from the front of faces wound
  counter-clockwise): corner ``c_i``'s outgoing edge is ring edge ``i``, its
  incoming edge ring edge ``i + 1`` and its face ring face ``i``;
* sharpness per edge and per vertex (``inf`` = infinitely sharp), and holes.

:func:`fans` splits each vertex's corners into maximal fans that do not cross
a "cut" edge (boundary, non-manifold or sharp): the spans over which limit
tangents and normals are taken.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model.subdiv.sparse import sort_keys, unique_inverse

__all__ = ["Level", "Fans", "fans", "decrement"]


def decrement(sharpness: np.ndarray) -> np.ndarray:
    """Uniform creasing: the sharpness of a child edge or vertex, one level down (``inf`` stays ``inf``)."""
    s = np.asarray(sharpness, dtype=np.float64)
    return np.where(s > 1.0, s - 1.0, 0.0)


class Level:
    """One level of a subdivision mesh (see the module docstring).

    Parameters
    ----------
    counts : (f,) int
        Vertices per face (every face >= 3, no vertex twice in a face).
    verts : (c,) int
        Vertex of every face corner, ``c == counts.sum()``.
    num_verts : int
    edge_sharpness : callable or None
        Called with this level (its edges known) to give ``(e,)`` float64
        sharpness; None: every edge smooth (0).
    vert_sharpness : (v,) float or None
        Per vertex; None: 0.
    holes : (f,) bool or None
        Faces that are holes (refined, never drawn).
    """

    def __init__(self, counts, verts, num_verts: int, edge_sharpness=None, vert_sharpness=None, holes=None):
        self._faces(counts, verts, num_verts)
        self._edges()
        self._rotation()
        self.edge_sharpness = (
            np.zeros(self.num_edges) if edge_sharpness is None else np.asarray(edge_sharpness(self), dtype=np.float64)
        )
        self.vert_sharpness = (
            np.zeros(self.num_verts) if vert_sharpness is None else np.asarray(vert_sharpness, dtype=np.float64)
        )
        self.holes = np.zeros(self.num_faces, dtype=bool) if holes is None else np.asarray(holes, dtype=bool)

    @classmethod
    def derived(cls, counts, verts, num_verts: int, corner_edge, edge_verts, edge_faces, edge_nonmanifold, rot,
                edge_sharpness, vert_sharpness, holes) -> Level:
        """A level whose edges and rotation are already known (a child level built by refinement).

        ``edge_keys`` is None for such a level (edges are numbered by how they
        were made, not by key): :meth:`edge_key` lookups are for level 0.
        """
        lv = cls.__new__(cls)
        lv._faces(counts, verts, num_verts)
        lv.edge_keys = None
        lv.corner_edge = np.asarray(corner_edge, dtype=np.int64)
        lv.edge_verts = np.asarray(edge_verts, dtype=np.int64)
        lv.edge_faces = np.asarray(edge_faces, dtype=np.int64)
        lv.edge_nonmanifold = np.asarray(edge_nonmanifold, dtype=bool)
        lv.edge_boundary = lv.edge_faces == 1
        lv.vert_edges = np.bincount(lv.edge_verts.reshape(-1), minlength=lv.num_verts)
        lv.vert_faces = np.bincount(lv.verts, minlength=lv.num_verts)
        lv.rot = np.asarray(rot, dtype=np.int64)
        lv.edge_sharpness = np.asarray(edge_sharpness, dtype=np.float64)
        lv.vert_sharpness = np.asarray(vert_sharpness, dtype=np.float64)
        lv.holes = np.asarray(holes, dtype=bool)
        return lv

    def _faces(self, counts, verts, num_verts: int) -> None:
        self.counts = np.asarray(counts, dtype=np.int64).reshape(-1)
        self.verts = np.asarray(verts, dtype=np.int64).reshape(-1)
        self.num_verts = int(num_verts)
        f = self.counts.size
        self.offsets = np.zeros(f + 1, dtype=np.int64)
        np.cumsum(self.counts, out=self.offsets[1:])
        c = self.verts.size
        self.corner_face = np.repeat(np.arange(f, dtype=np.int64), self.counts)
        pos = np.arange(c, dtype=np.int64) - self.offsets[self.corner_face]
        last = pos == self.counts[self.corner_face] - 1
        self.corner_next = np.where(last, self.offsets[self.corner_face], np.arange(c) + 1)
        self.corner_prev = np.where(pos == 0, self.offsets[self.corner_face + 1] - 1, np.arange(c) - 1)

    @property
    def pred(self) -> np.ndarray:
        """(c,) int64: the corner whose ``rot`` is each corner (-1: none), i.e. across its outgoing edge."""
        out = np.full(self.num_corners, -1, dtype=np.int64)
        ok = self.rot >= 0
        out[self.rot[ok]] = np.flatnonzero(ok)
        return out

    # ---------------------------------------------------------------- sizes
    @property
    def num_faces(self) -> int:
        return int(self.counts.size)

    @property
    def num_corners(self) -> int:
        return int(self.verts.size)

    @property
    def num_edges(self) -> int:
        return int(self.edge_verts.shape[0])

    # ------------------------------------------------------------- topology
    def edge_key(self, a, b) -> np.ndarray:
        """Undirected key of vertex pairs (a, b) (the order of ``edge_keys``)."""
        a = np.asarray(a, dtype=np.int64)
        b = np.asarray(b, dtype=np.int64)
        return np.minimum(a, b) * np.int64(self.num_verts) + np.maximum(a, b)

    def _edges(self) -> None:
        a = self.verts
        b = self.verts[self.corner_next]
        key = self.edge_key(a, b)
        self.edge_keys, self.corner_edge, self.edge_faces = unique_inverse(key)
        n = np.int64(self.num_verts)
        self.edge_verts = np.stack([self.edge_keys // n, self.edge_keys % n], axis=1)
        # winding: a manifold edge is run once in each direction by its two faces
        forward = (a < b).astype(np.int64)
        runs_forward = np.bincount(self.corner_edge, weights=forward, minlength=self.num_edges)
        inconsistent = (self.edge_faces == 2) & (runs_forward != 1)
        self.edge_nonmanifold = (self.edge_faces > 2) | inconsistent
        self.edge_boundary = self.edge_faces == 1
        ends = self.edge_verts.reshape(-1)
        self.vert_edges = np.bincount(ends, minlength=self.num_verts)
        self.vert_faces = np.bincount(self.verts, minlength=self.num_verts)

    def _rotation(self) -> None:
        """``rot``: the corner across each corner's incoming edge, at the same vertex (-1: none)."""
        n = np.int64(self.num_verts)
        directed = self.verts * n + self.verts[self.corner_next]  # outgoing edge of every corner
        sorted_keys, order = sort_keys(directed)
        want = self.verts * n + self.verts[self.corner_prev]  # the incoming edge, run the other way
        at = np.searchsorted(sorted_keys, want)
        at_c = np.minimum(at, max(sorted_keys.size - 1, 0))
        found = (at < sorted_keys.size) & (sorted_keys[at_c] == want) if sorted_keys.size else np.zeros(0, bool)
        rot = np.where(found, order[at_c], -1)
        incoming = self.corner_edge[self.corner_prev]
        rot[self.edge_nonmanifold[incoming] | self.edge_boundary[incoming]] = -1
        self.rot = rot

    # ------------------------------------------------------------- per vertex
    def incident(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every (vertex, other end, edge) of the edges, both directions: three (2e,) int64 arrays."""
        ev = self.edge_verts
        e = np.arange(self.num_edges, dtype=np.int64)
        return (np.concatenate([ev[:, 0], ev[:, 1]]), np.concatenate([ev[:, 1], ev[:, 0]]), np.concatenate([e, e]))

    def sharp_edge_count(self, edge_sharpness: np.ndarray) -> np.ndarray:
        """(v,) int64: incident edges with sharpness > 0."""
        ev = self.edge_verts
        sharp = (edge_sharpness > 0).astype(np.int64)
        return np.bincount(ev.reshape(-1), weights=np.repeat(sharp, 2), minlength=self.num_verts).astype(np.int64)

    def face_corners(self, faces) -> tuple[np.ndarray, np.ndarray]:
        """For faces ``faces`` (n,): (repeat index into ``faces``, corner) over all their corners."""
        faces = np.asarray(faces, dtype=np.int64)
        n = self.counts[faces]
        rep = np.repeat(np.arange(faces.size, dtype=np.int64), n)
        first = np.repeat(self.offsets[faces], n)
        within = np.arange(rep.size, dtype=np.int64) - np.repeat(np.cumsum(n) - n, n)
        return rep, first + within

    def topological_fans(self) -> np.ndarray:
        """(v,) int64: fans (or closed cycles) of faces around each vertex, cutting only at boundary and
        non-manifold edges; a manifold vertex has exactly one, an unused vertex none."""
        fan = fans(self, np.zeros(self.num_edges, dtype=bool))
        return np.bincount(fan.vertex, minlength=self.num_verts)


class Fans:
    """Maximal fans of corners around vertices (see :func:`fans`).

    Attributes
    ----------
    vertex : (s,) int64
        The vertex of each fan.
    size : (s,) int64
        Corners (faces) in the fan.
    closed : (s,) bool
        The fan goes all the way round (no cut edge bounds it).
    offsets : (s + 1,) int64
        Fan ``i``'s corners are ``corners[offsets[i]:offsets[i + 1]]``, counter-clockwise.
    corners : (c,) int64
    corner_fan : (c,) int64
        The fan of every corner of the level.
    """

    def __init__(self, vertex, size, closed, offsets, corners, corner_fan):
        self.vertex, self.size, self.closed = vertex, size, closed
        self.offsets, self.corners, self.corner_fan = offsets, corners, corner_fan

    @property
    def count(self) -> int:
        return int(self.vertex.size)


def fans(level: Level, cut: np.ndarray) -> Fans:
    """Split every vertex's corners into fans that do not cross a cut edge.

    A fan starts at a corner whose outgoing edge is a cut (or a boundary or
    non-manifold edge) and turns with ``rot`` until its incoming edge is one;
    corners around a vertex without any cut form one closed fan, started at its
    lowest corner. The walk is vectorised over fans, one step per ring position.

    Parameters
    ----------
    level : Level
    cut : (e,) bool
        Edges fans may not cross (besides boundary and non-manifold edges).
    """
    c = level.num_corners
    rot = level.rot.copy()
    rot[cut[level.corner_edge[level.corner_prev]]] = -1
    has_pred = np.zeros(c, dtype=bool)
    has_pred[rot[rot >= 0]] = True
    corner_fan = np.full(c, -1, dtype=np.int64)
    corner_pos = np.zeros(c, dtype=np.int64)
    starts_open = np.flatnonzero(~has_pred)
    pieces_start = [starts_open]
    pieces_closed = [np.zeros(starts_open.size, dtype=bool)]
    sizes = [_walk(rot, starts_open, corner_fan, corner_pos, 0, closed=False)]
    left = np.flatnonzero(corner_fan < 0)
    base = starts_open.size
    while left.size:  # closed cycles (one pass per cycle of a vertex: usually one)
        low = left.copy()
        x = rot[left]
        for _ in range(int(level.vert_faces.max(initial=0)) + 1):  # ring positions
            ok = x >= 0
            low = np.where(ok, np.minimum(low, np.where(ok, x, low)), low)
            x = np.where(ok, rot[np.maximum(x, 0)], -1)
        starts = left[(low == left) & (corner_fan[left] < 0)]  # the lowest corner of every cycle
        pieces_start.append(starts)
        pieces_closed.append(np.ones(starts.size, dtype=bool))
        sizes.append(_walk(rot, starts, corner_fan, corner_pos, base, closed=True))
        base += starts.size
        left = np.flatnonzero(corner_fan < 0)
    start = np.concatenate(pieces_start)
    size = np.concatenate(sizes)
    closed = np.concatenate(pieces_closed)
    offsets = np.zeros(start.size + 1, dtype=np.int64)
    np.cumsum(size, out=offsets[1:])
    corners = np.zeros(c, dtype=np.int64)
    corners[offsets[corner_fan] + corner_pos] = np.arange(c, dtype=np.int64)
    return Fans(level.verts[start], size, closed, offsets, corners, corner_fan)


def _walk(rot, starts, corner_fan, corner_pos, base: int, closed: bool) -> np.ndarray:
    """Label the corners reached from each start (fan ``base + i``); returns each fan's size."""
    size = np.zeros(starts.size, dtype=np.int64)
    fan = np.arange(starts.size, dtype=np.int64)
    cur = starts.copy()
    k = 0
    while cur.size:  # ring positions (at most the largest valence)
        corner_fan[cur] = base + fan
        corner_pos[cur] = k
        size[fan] += 1
        nxt = rot[cur]
        ok = nxt >= 0
        if closed:
            ok &= nxt != starts[fan]
        ok &= np.where(ok, corner_fan[np.maximum(nxt, 0)] < 0, False)  # never revisit (malformed input)
        cur, fan = nxt[ok], fan[ok]
        k += 1
    return size
