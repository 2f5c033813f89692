"""Face-varying channels (texture coordinates and the like) refined with their surface.

A face-varying primvar gives every face corner a value index. Its *channel*
is the mesh whose vertices are the distinct (vertex, value) pairs: where the
values differ across an edge (a UV seam) the two sides are separate boundary
edges, so the same refinement rules (:func:`~semantics_cli.model.subdiv.refine.refine`)
refine the values, with the seams as boundaries. Creases and corners of the
surface apply to the channel too. ``faceVaryingLinearInterpolation`` then
sharpens channel vertices as OpenSubdiv's ``FVarLevel`` does:

``none``
    only the seams and boundaries are creases (smooth B-spline boundaries);
``cornersOnly``
    also every channel corner (a value with a single face) stays put;
``cornersPlus1`` (USD's default)
    also every vertex where more than two values meet, and a two-value vertex
    where an infinitely sharp edge runs inside a value's faces;
``cornersPlus2``
    also both values of a two-value vertex if either is a corner, and darts
    (a seam ending inside the surface);
``boundaries``
    every value on a seam or boundary stays put, and darts (linear boundaries);
``all``
    every edge and vertex is sharp: bilinear interpolation inside each face.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model.subdiv.limit import Limit
from semantics_cli.model.subdiv.refine import refine
from semantics_cli.model.subdiv.sparse import Stencils
from semantics_cli.model.subdiv.topology import Level

__all__ = ["Channel", "ChannelRefinement", "welded_indices"]


def welded_indices(values: np.ndarray, corner_points: np.ndarray) -> np.ndarray:
    """Value indices of an unindexed face-varying primvar: corners of one point with equal values share one.

    An unindexed primvar says nothing of its topology; OpenSubdiv would make
    every face its own island. Welding equal values around each point (as
    Blender does for UV maps) keeps the seams where the values differ.

    Parameters
    ----------
    values : (c, ...) array
        One value per face corner.
    corner_points : (c,) int
        The point of every corner.

    Returns
    -------
    (c,) int64
    """
    values = np.asarray(values)
    flat = np.ascontiguousarray(values.reshape(values.shape[0], -1), dtype=np.float64)
    flat = np.where(flat == 0.0, 0.0, flat)  # -0.0 welds with 0.0
    keys = np.concatenate([np.asarray(corner_points, dtype=np.float64).reshape(-1, 1), flat], axis=1)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    return inverse.reshape(-1).astype(np.int64)


class Channel:
    """The face-varying topology of one primvar on a surface's base level.

    Parameters
    ----------
    base : Level
        The surface's sharpened level 0.
    values : (c,) int
        The value index of every level-0 corner.
    tags : SubdivTags
    """

    def __init__(self, base: Level, values: np.ndarray, tags):
        values = np.asarray(values, dtype=np.int64).reshape(-1)
        if values.size != base.num_corners:
            raise ValueError(f"a face-varying channel needs {base.num_corners} corner values, got {values.size}")
        self.raw = values
        span = np.int64(int(values.max(initial=0)) + 1)
        pair = base.verts * span + np.maximum(values, 0)
        uniq, fv = np.unique(pair, return_inverse=True)
        self.value_of = uniq % span  # value index of every channel vertex
        mesh_vertex = uniq // span
        nfv = int(uniq.size)
        fv = fv.reshape(-1)
        mesh_es = base.edge_sharpness

        def edge_sharpness(level: Level) -> np.ndarray:
            es = np.zeros(level.num_edges)
            es[level.corner_edge] = mesh_es[base.corner_edge]
            return es

        lv = Level(base.counts, fv, nfv, edge_sharpness, base.vert_sharpness[mesh_vertex], base.holes)
        self.level = self._sharpen(lv, base, mesh_vertex, tags.fvar_linear)
        self._refined: dict[int, ChannelRefinement] = {}

    @staticmethod
    def _sharpen(lv: Level, base: Level, mesh_vertex: np.ndarray, rule: str) -> Level:
        es = lv.edge_sharpness.copy()
        vs = lv.vert_sharpness.copy()
        seam = lv.edge_boundary | lv.edge_nonmanifold
        es[seam] = np.inf
        if rule == "all":
            es[:] = np.inf
            vs[:] = np.inf
            return Level(lv.counts, lv.verts, lv.num_verts, lambda _: es, vs, lv.holes)
        on_seam = lv.vert_edges != lv.vert_faces
        corner = (lv.vert_faces == 1) & (lv.vert_edges == 2)
        n_values = np.bincount(mesh_vertex, minlength=base.num_verts)[mesh_vertex]
        mesh_interior = (base.vert_edges == base.vert_faces)[mesh_vertex]
        sharp = lv.topological_fans() != 1  # a value whose faces do not form one fan
        if rule != "none":
            sharp |= corner
        if rule in ("cornersPlus1", "cornersPlus2"):
            sharp |= n_values > 2
            inner_inf = np.isinf(es) & ~seam
            has_inner_inf = np.bincount(lv.edge_verts.reshape(-1), weights=np.repeat(inner_inf, 2).astype(float),
                                        minlength=lv.num_verts) > 0
            two = n_values == 2
            any_inner = np.bincount(mesh_vertex, weights=(has_inner_inf & two).astype(float),
                                    minlength=base.num_verts)[mesh_vertex] > 0
            sharp |= two & any_inner
            if rule == "cornersPlus2":
                any_corner = np.bincount(mesh_vertex, weights=(corner & two).astype(float),
                                         minlength=base.num_verts)[mesh_vertex] > 0
                sharp |= two & any_corner
        if rule in ("cornersPlus2", "boundaries"):
            sharp |= (n_values == 1) & mesh_interior & on_seam  # darts
        if rule == "boundaries":
            sharp |= on_seam
        vs[sharp] = np.inf
        return Level(lv.counts, lv.verts, lv.num_verts, lambda _: es, vs, lv.holes)

    def same_values(self, values: np.ndarray) -> bool:
        """Whether ``values`` (level-0 corners) are this channel's value indices."""
        return values.shape == self.raw.shape and np.array_equal(values, self.raw)

    def refined(self, level: int, scheme: str, smooth_triangles: bool) -> ChannelRefinement:
        key = int(level)
        if key not in self._refined:
            self._refined[key] = ChannelRefinement(self, key, scheme, smooth_triangles)
        return self._refined[key]


class ChannelRefinement:
    """A channel refined ``level`` times, with its limit stencils.

    Attributes
    ----------
    corner_values : (c_final,) int64
        The channel vertex of every corner of the last level (same corner order as the surface's).
    """

    def __init__(self, channel: Channel, level: int, scheme: str, smooth_triangles: bool):
        lv = channel.level
        chain: list[Stencils] = []
        for _ in range(level):  # levels
            lv, stencils, _ = refine(lv, scheme, smooth_triangles)
            chain.append(stencils)
        self.chain = chain
        self.limit = Limit(lv, scheme, tangents=False).vertex_positions()
        self.corner_values = lv.verts
        self._value_of = channel.value_of

    def values(self, values: np.ndarray) -> np.ndarray:
        """Limit values of every last-level channel vertex from the primvar's values (indexed by value index)."""
        x = np.asarray(values, dtype=np.float64)[self._value_of]
        for stencils in self.chain:  # levels
            x = stencils.apply(x)
        return self.limit.apply(x)
