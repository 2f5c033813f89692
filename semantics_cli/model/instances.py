"""Copies of one local-space mesh placed in world space: the arithmetic both the flattened and the instanced
representations of a frame share, so they agree bit for bit.

:func:`place` is what a reader does to flatten copies into a world-space
triangle soup (``usd/geometry.py`` ``place_copies``); :func:`copy_bounds` gives
every copy's world bounds without building that soup, and returns exactly the
values the soup's vertices would give (tested): each coordinate of a placed
vertex is one BLAS ``gemm`` product ``points @ M.T`` plus the translation, and
the bounds are one ``gemm`` per chunk of copies (the copies' matrix rows
stacked, times the points), whose elements are the same three products summed
in the same order. Rounding is monotonic, so the translation is added after the
minimum and maximum. Cost: 3.5-5.6 µs per copy of a 782-vertex ball (2-core
AMD EPYC, quiet to loaded), against 40-75 µs per copy for the soup.

Conventions: ``lin`` (c, 3, 3) float64 are the copies' linear parts (column
vectors: ``p_world = lin @ p + trans``), C-contiguous; ``trans`` (c, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Copies per gemm in :func:`copy_bounds`: 32 keeps the product of a 782-vertex prototype under OpenBLAS's
#: threshold for threading a gemm (m * n * k < 262,144), whose threads cost 10-20 times the work on a loaded
#: machine; measured 5.6 µs per copy then (load 14 on 2 cores), 9.7 with the points on the left.
BOUNDS_CHUNK = 32


@dataclass
class PlacedCopies:
    """World-space triangles of copies of one mesh (see :func:`place`).

    ``vertices`` (r * v, 3), ``normals`` (r * v, 3), ``triangles`` (r * t, 3) indexing into ``vertices``
    (winding flipped for mirroring copies), ``edge_mask`` (r * t, 3), ``bounds`` (r, 2, 3).
    """

    vertices: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    edge_mask: np.ndarray
    bounds: np.ndarray


def linear_parts(mats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(c, 4, 4) transforms -> (finite (c,) bool, lin (c, 3, 3) C-contiguous with non-finite ones zeroed, det (c,))."""
    mats = np.asarray(mats, dtype=np.float64)
    finite = np.isfinite(mats).all(axis=(1, 2))
    lin = np.where(finite[:, None, None], mats[:, :3, :3], 0.0)
    return finite, lin, np.linalg.det(lin)


def place(points: np.ndarray, normals: np.ndarray, triangles: np.ndarray, edge_mask: np.ndarray | None,
          lin: np.ndarray, trans: np.ndarray, det: np.ndarray) -> PlacedCopies:
    """The world-space soup of copies ``lin``, ``trans``, ``det`` (r,) of one local mesh.

    Parameters
    ----------
    points, normals : (v, 3) float64
        Local vertices and unit shading normals.
    triangles : (t, 3) int64
        Counter-clockwise in local space; flipped for copies with ``det < 0`` so the soup stays
        counter-clockwise from outside.
    edge_mask : (t, 3) bool or None
        Authored polygon edges (None: every triangle edge).
    lin : (r, 3, 3) float64, C-contiguous
    trans : (r, 3) float64
    det : (r,) float64
    """
    nv, nt = points.shape[0], triangles.shape[0]
    r = lin.shape[0]
    world = points @ lin.transpose(0, 2, 1) + trans[:, None, :]  # (r, v, 3)
    world_normals = normals @ np.linalg.inv(lin)  # rows times M^-1 = (M^-T n) per row
    world_normals /= np.maximum(np.linalg.norm(world_normals, axis=2, keepdims=True), 1e-300)
    tris = triangles[None] + (np.arange(r, dtype=np.int64) * nv)[:, None, None]
    flip = det < 0.0
    base_mask = edge_mask if edge_mask is not None else np.ones((nt, 3), dtype=bool)
    mask = np.broadcast_to(base_mask, (r, nt, 3)).copy()
    if flip.any():
        tris[flip] = tris[flip][:, :, [0, 2, 1]]
        # corners (0, 2, 1): new edge 0 is old edge 2, edge 1 stays, edge 2 is old edge 0
        mask[flip] = mask[flip][:, :, [2, 1, 0]]
    bounds = np.stack([world.min(axis=1), world.max(axis=1)], axis=1) if nv else np.full((r, 2, 3), np.nan)
    return PlacedCopies(world.reshape(-1, 3), world_normals.reshape(-1, 3), tris.reshape(-1, 3),
                        mask.reshape(-1, 3), bounds)


def copy_bounds(points: np.ndarray, lin: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(r, 2, 3) world bounds of copies ``lin``, ``trans`` of ``points`` (v, 3): :func:`place`'s, bit for bit."""
    r = lin.shape[0]
    out = np.zeros((r, 2, 3))
    if r == 0:
        return out
    if points.shape[0] == 0:
        return np.full((r, 2, 3), np.nan)
    points_t = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)  # (3, v)
    for start in range(0, r, BOUNDS_CHUNK):  # chunks of copies
        block = lin[start:start + BOUNDS_CHUNK]
        world = block.reshape(-1, 3) @ points_t  # row (copy, axis): that coordinate of every placed vertex
        out[start:start + block.shape[0], 0] = world.min(axis=1).reshape(-1, 3)
        out[start:start + block.shape[0], 1] = world.max(axis=1).reshape(-1, 3)
    out += trans[:, None, :]
    return out
