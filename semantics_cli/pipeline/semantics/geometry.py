"""World-space geometry of a frame's semantics: transform decomposition, block rays, neighbours.

Owns the decomposition of ``world_from_object`` into translate / rotation / scale
(polar decomposition, USD ``rotateXYZ`` angles, quaternions), the primary rays
through block centres with point-to-ray distances (the pair table's ``d`` and
``ray_distance``), and the neighbour search within a cutoff. The conventions are
those of :mod:`semantics_cli.pipeline.semantics.model`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model.camera import Camera


@dataclass(frozen=True)
class Transforms:
    """Decomposed world transforms of k objects.

    Attributes
    ----------
    translate : (k, 3) float64
        World position (scene units).
    rotate_xyz : (k, 3) float64
        Euler angles in degrees, ``R = Rz @ Ry @ Rx``.
    orientation : (k, 4) float64
        Unit quaternion ``[w, x, y, z]``, ``w >= 0``.
    scale : (k, 3) float64
        Per-axis scale (one may be negative for a mirror; 0 for a flat axis).
    rotation : (k, 3, 3) float64
        The rotation matrices (det +1).
    """

    translate: np.ndarray
    rotate_xyz: np.ndarray
    orientation: np.ndarray
    scale: np.ndarray
    rotation: np.ndarray


def decompose_transforms(world_from_object: np.ndarray) -> Transforms:
    """Split 4x4 column-vector transforms into translate, rotation and scale.

    Parameters
    ----------
    world_from_object : (k, 4, 4) float64
        Affine object-to-world matrices (column vectors).

    Returns
    -------
    Transforms
        ``world_from_object[:, :3, :3] ~= rotation @ diag(scale)`` exactly when the
        matrix has no shear; with shear, the nearest rotation (polar
        decomposition) and the scale along its axes.
    """
    m = np.asarray(world_from_object, dtype=np.float64).reshape(-1, 4, 4)
    k = m.shape[0]
    translate = m[:, :3, 3].copy()
    a = m[:, :3, :3]
    norms = np.linalg.norm(a, axis=1)  # (k, 3) column norms
    zero = norms <= 1e-12 * norms.max(axis=1, keepdims=True)
    cols = np.where(zero[:, None, :], 0.0, a / np.where(zero, 1.0, norms)[:, None, :])
    live = (~zero).sum(axis=1)
    identity = np.broadcast_to(np.eye(3), (k, 3, 3))

    # one flat axis: complete the basis with the cross product of the other two
    flat = np.flatnonzero(live == 2)
    if flat.size:
        axis = np.argmax(zero[flat], axis=1)
        c1 = cols[flat, :, (axis + 1) % 3]
        c2 = cols[flat, :, (axis + 2) % 3]
        cross = np.cross(c1, c2)
        length = np.linalg.norm(cross, axis=1)
        ok = length > 1e-12
        cols[flat[ok], :, axis[ok]] = cross[ok] / length[ok, None]
        live[flat[~ok]] = 1  # the two axes are parallel: rank 1
    degenerate = live < 2
    cols = np.where(degenerate[:, None, None], identity, cols)

    # nearest orthogonal matrix (polar decomposition through the SVD)
    u, _, vt = np.linalg.svd(cols)
    rot = u @ vt
    mirrored = np.linalg.det(rot) < 0
    if mirrored.any():
        rows = np.flatnonzero(mirrored)
        axis = np.argmin(np.diagonal(rot[rows], axis1=1, axis2=2), axis=1)
        rot[rows, :, axis] *= -1.0
    scale = np.einsum("kij,kij->kj", rot, a)  # diag(R^T A): signed scale along R's axes
    scale = np.where(zero, 0.0, np.where(degenerate[:, None], norms, scale)) + 0.0
    return Transforms(translate, euler_xyz_degrees(rot), quaternion_wxyz(rot), scale, rot)


def euler_xyz_degrees(rotation: np.ndarray) -> np.ndarray:
    """USD ``rotateXYZ`` angles of rotation matrices.

    Parameters
    ----------
    rotation : (k, 3, 3) float64
        Rotations acting on column vectors, ``R = Rz(z) @ Ry(y) @ Rx(x)``.

    Returns
    -------
    angles : (k, 3) float64
        ``x, y, z`` in degrees; ``y`` in [-90, 90]. At gimbal lock (``|y| = 90``)
        ``z`` is 0 and ``x`` carries the whole remaining rotation.
    """
    r = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
    sy = np.clip(-r[:, 2, 0], -1.0, 1.0)
    y = np.arcsin(sy)
    locked = np.abs(sy) > 1.0 - 1e-12
    x = np.where(locked, np.arctan2(-r[:, 1, 2], r[:, 1, 1]), np.arctan2(r[:, 2, 1], r[:, 2, 2]))
    z = np.where(locked, 0.0, np.arctan2(r[:, 1, 0], r[:, 0, 0]))
    return np.degrees(np.stack([x, y, z], axis=1)) + 0.0  # + 0.0: no -0.0 in the JSON


def quaternion_wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions of rotation matrices (Shepperd's method).

    Parameters
    ----------
    rotation : (k, 3, 3) float64

    Returns
    -------
    q : (k, 4) float64
        ``[w, x, y, z]`` with ``w >= 0``.
    """
    r = np.asarray(rotation, dtype=np.float64).reshape(-1, 3, 3)
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    trace = m00 + m11 + m22
    cands = np.stack([trace, m00, m11, m22], axis=1)
    pick = np.argmax(cands, axis=1)
    # each candidate's 4*component^2 = 1 + 2*cand - trace (for w: 1 + trace)
    s = 2.0 * np.sqrt(np.maximum(1.0 + 2.0 * cands[np.arange(r.shape[0]), pick] - trace, 1e-300))
    q = np.zeros((r.shape[0], 4))
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s21, s02, s10 = r[:, 2, 1] + r[:, 1, 2], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 0] + r[:, 0, 1]
    options = [
        np.stack([0.25 * s, d21 / s, d02 / s, d10 / s], axis=1),
        np.stack([d21 / s, 0.25 * s, s10 / s, s02 / s], axis=1),
        np.stack([d02 / s, s10 / s, 0.25 * s, s21 / s], axis=1),
        np.stack([d10 / s, s02 / s, s21 / s, 0.25 * s], axis=1),
    ]
    for case, value in enumerate(options):  # four formulas, not a loop over data
        q = np.where((pick == case)[:, None], value, q)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q + 0.0


def block_centre_rays(grid: BlockGrid, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Primary rays through every block's centre.

    Parameters
    ----------
    grid : BlockGrid
    camera : Camera

    Returns
    -------
    origins : (num_blocks, 3) float64
        World points of the block centres on the near plane.
    directions : (num_blocks, 3) float64
        Unit directions.
    """
    bounds = grid.block_pixel_bounds(np.arange(grid.num_blocks)).astype(np.float64)
    cx = 0.5 * (bounds[:, 0] + bounds[:, 2])
    cy = 0.5 * (bounds[:, 1] + bounds[:, 3])
    origins, directions, _ = camera.rays(cx, cy)
    return origins, directions


def point_ray_distances(
    points: np.ndarray, origins: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Distances of points to ray origins and to the rays (half lines).

    Parameters
    ----------
    points, origins, directions : (n, 3) float64
        Directions are unit length.

    Returns
    -------
    to_origin : (n,) float64
    to_ray : (n,) float64
        Distance to the closest point ``origin + t * direction`` with ``t >= 0``.
    """
    v = points - origins
    to_origin = np.linalg.norm(v, axis=1)
    t = np.maximum(np.einsum("ij,ij->i", v, directions), 0.0)
    to_ray = np.linalg.norm(v - t[:, None] * directions, axis=1)
    return to_origin, to_ray


#: Most neighbours one object lists: its nearest within the cutoff (``neighbours_cut`` says there were more). Bounds the JSON to about 32 x 90 bytes per object however dense the scene or large the cutoff
#: (the bundled table's 23 objects, all within the default cutoff of each other, are listed whole).
MAX_NEIGHBOURS = 32
#: (object, candidate) pairs whose distance is measured at once by :func:`neighbour_search`.
CANDIDATE_BUDGET = 1 << 22
#: Points per block of the grid lookups (27 neighbouring cells each).
_POINT_CHUNK = 1 << 16
_OFFSETS = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)], dtype=np.int64)


def bounds_centres(bounds: np.ndarray) -> np.ndarray:
    """World centres of axis-aligned bounds boxes.

    Parameters
    ----------
    bounds : (k, 2, 3) float64
        Min and max corners (NaN: no geometry).

    Returns
    -------
    centres : (k, 3) float64
        ``(min + max) / 2``; NaN rows where the box is not finite.
    """
    b = np.asarray(bounds, dtype=np.float64).reshape(-1, 2, 3)
    ok = np.all(np.isfinite(b.reshape(-1, 6)), axis=1)
    return np.where(ok[:, None], 0.5 * (b[:, 0] + b[:, 1]), np.nan)


def box_gaps(bounds: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distances between pairs of axis-aligned boxes (0 when they touch or overlap).

    Parameters
    ----------
    bounds : (k, 2, 3) float64
    a, b : (m,) int
        Box indices of each pair.

    Returns
    -------
    gaps : (m,) float64
        ``|max(0, lo_a - hi_b, lo_b - hi_a)|`` per axis, then the norm.
    """
    lo, hi = bounds[:, 0], bounds[:, 1]
    sep = np.maximum(0.0, np.maximum(lo[a] - hi[b], lo[b] - hi[a]))
    return np.linalg.norm(sep, axis=1) + 0.0


def _cell_hash(ijk: np.ndarray) -> np.ndarray:
    """int64 key of integer cell coordinates (..., 3): a wrapping multiply-add hash (collisions only add
    candidates, which the distance test drops)."""
    with np.errstate(over="ignore"):
        return (ijk[..., 0] * np.int64(-7046029254386353131) + ijk[..., 1] * np.int64(0x9E3779B97F4A7C1)
                + ijk[..., 2] * np.int64(0x632BE59BD9B4E019))


def neighbour_lists(positions: np.ndarray, present: np.ndarray, cutoff: float,
                    limit: int | None = MAX_NEIGHBOURS) -> list[tuple[np.ndarray, np.ndarray]]:
    """The lists of :func:`neighbour_search` alone."""
    return neighbour_search(positions, present, cutoff, limit)[0]


@dataclass(frozen=True)
class NeighbourTable:
    """Every object's neighbours as one flat table (what :func:`neighbour_table` returns).

    Attributes
    ----------
    start : (k + 1,) int64
        Object ``i``'s entries are ``start[i]:start[i + 1]``.
    index, distance : (m,) int64, (m,) float64
        Per entry the neighbour and its centre-to-centre distance, sorted by distance then index per object.
    cut : (k,) bool
        More than ``limit`` objects lie within the cutoff (the entries are the nearest ``limit``).
    """

    start: np.ndarray
    index: np.ndarray
    distance: np.ndarray
    cut: np.ndarray

    def lists(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per object (indices, distances): the lists of :func:`neighbour_search`."""
        empty = (np.zeros(0, np.int64), np.zeros(0))
        bounds = self.start.tolist()
        return [(self.index[a:z], self.distance[a:z]) if z > a else empty  # loop over objects (the list API)
                for a, z in zip(bounds[:-1], bounds[1:], strict=True)]


def neighbour_search(positions: np.ndarray, present: np.ndarray, cutoff: float,
                     limit: int | None = MAX_NEIGHBOURS) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """Each object's nearest objects within ``cutoff`` (centre to centre), at most ``limit`` of them.

    The lists of :func:`neighbour_table` (see there), one pair of arrays per object.

    Returns
    -------
    lists : list of k (indices (m,) int64, distances (m,) float64)
        Sorted by distance then index; the object itself is excluded.
    cut : (k,) bool
        More than ``limit`` objects lie within the cutoff (the list holds the nearest ``limit``).
    """
    table = neighbour_table(positions, present, cutoff, limit)
    return table.lists(), table.cut


def neighbour_table(positions: np.ndarray, present: np.ndarray, cutoff: float,
                    limit: int | None = MAX_NEIGHBOURS) -> NeighbourTable:
    """Each object's nearest objects within ``cutoff`` (centre to centre), at most ``limit`` of them, as one table.

    Uniform grids hashed to int64 keys: a query's candidates are the objects of its cell and the 26 around it,
    whose distances are measured in batches of :data:`CANDIDATE_BUDGET` pairs. With a ``limit`` the first grid's
    cells are sized from the objects' density (about ``limit + 1`` objects within one cell width of each), and an
    object is answered as soon as ``limit + 1`` candidates lie within one cell width (nothing nearer can be
    outside its 27 cells), else asked again in a grid of cells twice as wide, up to ``cutoff`` wide, where all
    within the cutoff are candidates. So the time grows with the objects times ``limit``, not with the pairs
    within the cutoff (a million objects all within the default cutoff of each other are 10^12 pairs).
    Without a limit: one grid of cells ``cutoff`` wide, every pair within it listed. Candidates farther than
    the cell width (or the cutoff) are dropped before the pairs are sorted: they can neither answer a query nor
    be listed by it.

    Parameters
    ----------
    positions : (k, 3) float64
        World positions.
    present : (k,) bool
        Absent objects have no neighbours and are nobody's neighbour.
    cutoff : float
        Largest distance kept (inclusive), scene units.
    limit : int or None
        Most neighbours listed per object (its nearest); None: all.
    """
    k = positions.shape[0]
    cut = np.zeros(k, dtype=bool)
    idx = np.flatnonzero(present & np.all(np.isfinite(positions), axis=1))
    if idx.size < 2 or not cutoff >= 0:
        return NeighbourTable(np.zeros(k + 1, np.int64), np.zeros(0, np.int64), np.zeros(0), cut)
    pts = positions[idx]
    lo = pts.min(axis=0)
    ext = pts.max(axis=0) - lo
    span = float(ext.max())
    finest = max(span / float(1 << 40), np.finfo(np.float64).tiny)
    cell = max(float(cutoff), finest)
    if limit is not None and cell > finest:  # the density's cell: about 1.25 (limit + 1) objects within one width
        wide = ext > 1e-9 * span
        dims = int(np.count_nonzero(wide))
        volume = float(np.prod(ext[wide])) if dims else 0.0
        if dims and volume > 0:
            ball = (2.0, np.pi, 4.0 * np.pi / 3.0)[dims - 1]  # the unit ball's volume in the spread dimensions
            guess = (volume * 1.25 * (limit + 1) / (idx.size * ball)) ** (1.0 / dims)
            cell = min(cell, max(guess, finest))
    query = np.arange(idx.size)
    owners, cands, dists = [], [], []
    while query.size:  # grids of wider cells for the queries not yet answered
        last = limit is None or cell >= cutoff
        done, row, cand, d = _grid_query(pts, query, cell, float(cutoff), limit, last, finest)
        if limit is not None:  # the nearest limit of each answered query; cut: there were more
            n = np.bincount(row, minlength=query.size)
            rank = np.arange(row.size) - (np.cumsum(n) - n)[row]
            cut[idx[query[np.flatnonzero(n > limit)]]] = True
            sel = rank < limit
            row, cand, d = row[sel], cand[sel], d[sel]
        owners.append(idx[query[row]])
        cands.append(idx[cand])
        dists.append(d)
        query = query[~done]
        cell = min(2.0 * cell, max(float(cutoff), finest))
    # the answers of every grid in object order (each grid's entries are grouped by object already)
    owner = np.concatenate(owners)
    order = np.argsort(owner, kind="stable")
    start = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(np.bincount(owner, minlength=k), out=start[1:])
    return NeighbourTable(start, np.concatenate(cands)[order], np.concatenate(dists)[order], cut)


def _squared_distances(cols: list[np.ndarray], a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances between points ``a`` and ``b`` (indices) of the coordinate columns ``cols``, summed x, y,
    z in that order: ``np.linalg.norm(p[a] - p[b], axis=1) ** 2`` to the bit before its square root."""
    out = None
    for c in cols:  # the three axes
        diff = c[a] - c[b]
        diff *= diff
        out = diff if out is None else np.add(out, diff, out=out)
    return out


def _grid_query(pts: np.ndarray, query: np.ndarray, cell: float, cutoff: float, limit: int | None, last: bool,
                finest: float):
    """One grid of cells ``cell`` wide over ``pts``: which ``query`` points it answers, and their candidates
    within the cutoff (sorted by distance, then index; the first ``limit`` with a limit).

    Returns ``(done, row, cand, d)``: ``done`` (q,) bool per query, and per kept candidate of an answered query
    its query's position in ``query`` (ascending), the candidate (an index into ``pts``) and the distance."""
    lo = pts.min(axis=0)
    ijk = np.floor((pts - lo) / max(cell, finest)).astype(np.int64)
    key = _cell_hash(ijk)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    cells, cstart, ccount = np.unique(skey, return_index=True, return_counts=True)
    keep = None if limit is None else limit + 1
    reach = cutoff if last else min(cell, cutoff)  # farther candidates neither answer nor are listed
    reach2 = reach * reach * (1.0 + 1e-9) if np.isfinite(reach) else np.inf
    cols = [np.ascontiguousarray(pts[:, a]) for a in range(3)]
    done = np.zeros(query.size, dtype=bool)
    out_row, out_cand, out_d = [], [], []
    for c0 in range(0, query.size, _POINT_CHUNK):  # blocks of query points
        c1 = min(query.size, c0 + _POINT_CHUNK)
        qp = query[c0:c1]
        want = _cell_hash(ijk[qp, None, :] + _OFFSETS[None, :, :])  # (p, 27) neighbouring cells
        at = np.minimum(np.searchsorted(cells, want), cells.size - 1)
        found = cells[at] == want
        # two of the 27 cells hashed alike would list a bucket twice: once is enough (its points are filtered
        # by distance anyway, so a bucket shared by far cells costs time, never a wrong neighbour)
        srt = np.sort(np.where(found, at, -1), axis=1)
        dup = np.zeros_like(found)
        dup[:, 1:] = srt[:, 1:] == srt[:, :-1]
        found = (srt >= 0) & ~dup
        at = np.maximum(srt, 0)
        starts = np.where(found, cstart[at], 0)
        counts = np.where(found, ccount[at], 0)
        per_point = counts.sum(axis=1)
        cum = np.cumsum(per_point)
        s = 0
        while s < c1 - c0:  # batches of (point, candidate) pairs
            prev = int(cum[s - 1]) if s else 0
            e = max(int(np.searchsorted(cum, prev + CANDIDATE_BUDGET, side="right")), s + 1)
            cc, ss = counts[s:e].reshape(-1), starts[s:e].reshape(-1)
            row = np.repeat(np.arange(s, e), per_point[s:e])  # the query of each pair (within the block)
            cand = order[np.repeat(ss, cc) + (np.arange(int(cc.sum()), dtype=np.int64) - np.repeat(np.cumsum(cc) - cc, cc))]
            me = qp[row]
            sq = _squared_distances(cols, me, cand)
            near = np.flatnonzero((cand != me) & (sq <= reach2))  # a hair wide: the distance itself decides
            row, cand, me = row[near], cand[near], me[near]
            d = np.sqrt(sq[near])
            near = d <= reach
            row, cand, d = row[near], cand[near], d[near]
            sort = np.lexsort((cand, d, row))
            row, cand, d = row[sort], cand[sort], d[sort]
            first = np.searchsorted(row, np.arange(s, e))
            n_all = np.diff(np.append(first, row.size))
            if keep is not None:  # the nearest keep of each query
                rank = np.arange(row.size) - np.repeat(first, n_all)
                sel = rank < keep
                row, cand, d = row[sel], cand[sel], d[sel]
                first = np.searchsorted(row, np.arange(s, e))
            nearest = np.diff(np.append(first, row.size))
            # answered: keep candidates within one cell width (the rest are nearer than anything outside); all
            # that are left lie within it
            ok = np.ones(e - s, dtype=bool) if last else nearest >= keep
            done[c0 + s:c0 + e] = ok
            sel = ok[row - s] & (d <= cutoff)
            out_row.append(c0 + row[sel])
            out_cand.append(cand[sel])
            out_d.append(d[sel])
            s = e
    return done, np.concatenate(out_row), np.concatenate(out_cand), np.concatenate(out_d)
