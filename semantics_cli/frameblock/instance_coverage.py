"""Coverage of instanced copies without their triangle soup (``coverage.cover_exact`` / ``cover_edges`` call it).

Instanced copies (``FrameScene.instances``) are covered without their
triangle soup (:func:`instance_coverage`): a copy's exact world bounds (the
box of its placed vertices) inside the near/far range whose projected
corners lie inside one block, 10^-6 px clear of its edges, covers exactly
that block with every method, as its triangles and edges would; a box wholly
off screen or outside the depth range covers nothing. Only the copies left
over (straddling a block edge, the image border or a clipping plane) are
placed, by the arithmetic a flattening reader uses, and go through the
triangle (``exact``) or edge (``edges``) test like the soup. So the coverage
equals the flattened frame's, block for block (tested), and its cost scales
with the straddling copies, not with the triangles.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.frameblock.coverage import cover_segments, cover_triangles
from semantics_cli.model import instances as placement
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene, InstancedMesh

#: Straddling copies placed at once (bounds the placed soup's memory: copies x prototype triangles).
REFINE_TRIANGLES = 1 << 21
#: Pixels a copy's projected bounds must stay clear of a block's edges to be taken as inside it (the box and
#: the triangles are projected with rounding some 10^-12 px apart).
INSIDE_MARGIN = 1e-6
#: Rows per ``Camera.to_camera`` product of placed vertices: below OpenBLAS's threading threshold (its threads
#: spin on a loaded machine), and each row's product is the same in any batch.
_CAMERA_ROWS = 1 << 13


def _to_camera(camera: Camera, points: np.ndarray) -> np.ndarray:
    """``camera.to_camera(points)`` (the soup's arithmetic, row for row) in single-threaded batches."""
    if points.shape[0] <= _CAMERA_ROWS:
        return camera.to_camera(points)
    return np.concatenate([camera.to_camera(points[i:i + _CAMERA_ROWS])
                           for i in range(0, points.shape[0], _CAMERA_ROWS)])  # batches of rows


def _corner_min(a: np.ndarray) -> np.ndarray:
    """(n, 8, ...) -> (n, ...) minimum over the 8 corners, element-wise (a reduction over so short an axis costs
    several times more)."""
    out = a[:, 0].copy()
    for j in range(1, a.shape[1]):  # the other corners
        np.minimum(out, a[:, j], out=out)
    return out


def _corner_max(a: np.ndarray) -> np.ndarray:
    """(n, 8, ...) -> (n, ...) maximum over the 8 corners."""
    out = a[:, 0].copy()
    for j in range(1, a.shape[1]):  # the other corners
        np.maximum(out, a[:, j], out=out)
    return out


def _camera_corners(bounds: np.ndarray, camera: Camera) -> np.ndarray:
    """(c, 8, 3) camera-space corners of world boxes (c, 2, 3) (non-finite ones as zeros)."""
    view = camera.cam_from_world
    return _affine(view[:3, :3], view[:3, 3], np.nan_to_num(_box_corners(bounds)))


def _box_corners(bounds: np.ndarray) -> np.ndarray:
    """(c, 2, 3) boxes -> (c, 8, 3) corners (bit j of the corner index picks hi on axis j)."""
    bits = np.arange(8)
    pick = ((bits[:, None] >> np.arange(3)[None, :]) & 1).astype(bool)[None]
    return np.where(pick, bounds[:, None, 1], bounds[:, None, 0])


def classify_copies(bounds: np.ndarray, camera: Camera, grid: BlockGrid) -> tuple[np.ndarray, np.ndarray]:
    """Which copies cover one block whatever their geometry, and which must be refined.

    Parameters
    ----------
    bounds : (c, 2, 3) float64
        The copies' exact world bounds (their placed vertices').

    Returns
    -------
    block : (c,) int64
        The one block a copy covers (-1: none, or to be refined).
    refine : (c,) bool
        Copies whose box crosses a block edge, the image border, or the near or far plane.
    """
    finite = np.isfinite(bounds).all(axis=(1, 2))
    block, nothing, _ = _boxes_in_one_block(_camera_corners(bounds, camera), camera, grid)
    block = np.where(finite, block, -1)
    return block, finite & (block < 0) & ~nothing


#: Triangles in a leaf of a prototype's split tree (see :func:`instance_coverage`).
CLUSTER_TRIANGLES = 16
_TREES: dict[int, tuple] = {}  # id(prototype triangles) -> (weakref to them, SplitTree)


@dataclass(frozen=True)
class SplitTree:
    """A prototype's triangles under a binary tree of median splits (a bounding volume hierarchy).

    ``order`` (t,) sorts the triangles so that every node holds a contiguous run
    ``order[first[n]:last[n]]``; ``boxes`` (nodes, 2, 3) are the nodes' local vertex bounds, ``children``
    (nodes, 2) their two children (-1: a leaf of at most :data:`CLUSTER_TRIANGLES`). Node 0 is the root.
    """

    order: np.ndarray
    first: np.ndarray
    last: np.ndarray
    boxes: np.ndarray
    children: np.ndarray

    @classmethod
    def of(cls, mesh: InstancedMesh) -> SplitTree:
        key = id(mesh.triangles)
        hit = _TREES.get(key)
        if hit is not None and hit[0]() is mesh.triangles:
            return hit[1]
        tris = np.asarray(mesh.triangles, dtype=np.int64)
        pts = np.asarray(mesh.vertices, dtype=np.float64)[tris]  # (t, 3, 3)
        centre = pts.mean(axis=1)
        order = np.arange(tris.shape[0])
        first, last, children = [0], [tris.shape[0]], [[-1, -1]]
        todo = [0]
        while todo:  # loop over the tree's nodes (about 2 t / CLUSTER_TRIANGLES)
            node = todo.pop()
            a, b = first[node], last[node]
            if b - a <= CLUSTER_TRIANGLES:
                continue
            run = order[a:b]
            c = centre[run]
            axis = int(np.argmax(np.ptp(c, axis=0)))
            order[a:b] = run[np.argsort(c[:, axis], kind="stable")]
            mid = (a + b) // 2
            children[node] = [len(first), len(first) + 1]
            for lo, hi in ((a, mid), (mid, b)):  # the two halves
                first.append(lo)
                last.append(hi)
                children.append([-1, -1])
                todo.append(len(first) - 1)
        first, last = np.asarray(first, dtype=np.int64), np.asarray(last, dtype=np.int64)
        sorted_pts = pts[order].reshape(-1, 9)
        # every node's bounds: the leaves' from their triangles, then each parent the union of its children
        boxes = np.zeros((first.size, 2, 3))
        children = np.asarray(children, dtype=np.int64)
        leaf = children[:, 0] < 0
        leaves = np.flatnonzero(leaf)
        leaves = leaves[np.argsort(first[leaves])]  # the leaves partition the order: reduceat runs between them
        lo9 = np.minimum.reduceat(sorted_pts, first[leaves])
        hi9 = np.maximum.reduceat(sorted_pts, first[leaves])
        boxes[leaves, 0] = lo9.reshape(-1, 3, 3).min(axis=1)
        boxes[leaves, 1] = hi9.reshape(-1, 3, 3).max(axis=1)
        for node in np.flatnonzero(~leaf)[::-1].tolist():  # parents after their children (children come later)
            boxes[node, 0] = np.minimum(boxes[children[node, 0], 0], boxes[children[node, 1], 0])
            boxes[node, 1] = np.maximum(boxes[children[node, 0], 1], boxes[children[node, 1], 1])
        out = cls(order, first, last, boxes, children)
        if len(_TREES) > 64:
            _TREES.clear()
        _TREES[key] = (weakref.ref(mesh.triangles), out)
        return out


def _affine(m: np.ndarray, t: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``m @ p + t`` of points ``p`` (n, v, 3) by (n, 3, 3) or (3, 3) matrices, element-wise (no BLAS: its threads
    cost more than these small products; the boxes tested with it carry a margin for rounding)."""
    m = m if m.ndim == 3 else m[None]
    t = t if t.ndim == 2 else t[None]
    return np.stack([m[:, r, 0, None] * p[..., 0] + m[:, r, 1, None] * p[..., 1] + m[:, r, 2, None] * p[..., 2]
                     + t[:, r, None] for r in range(3)], axis=-1)


def _boxes_in_one_block(corners: np.ndarray, camera: Camera, grid: BlockGrid):
    """For boxes given by camera-space corners (n, 8, 3): the one block each lies in (-1: none); which lie
    wholly outside the depth range or, inside it, wholly off screen (they cover nothing); the block range each
    can reach (n, 4) ``j0, i0, j1, i1`` (every block for a box crossing a clipping plane)."""
    n = corners.shape[0]
    depth = -corners[..., 2]
    near, far = _corner_min(depth), _corner_max(depth)
    all_in = (near >= camera.near) & (far <= camera.far)
    beyond = (far < camera.near) | (near > camera.far)
    ndc, _ = camera.ndc_from_cam_points(corners.reshape(-1, 3))
    pix = camera.pixels_from_ndc(ndc).reshape(n, 8, 2)
    lo, hi = _corner_min(pix) - INSIDE_MARGIN, _corner_max(pix) + INSIDE_MARGIN
    off = (hi[:, 0] < 0) | (hi[:, 1] < 0) | (lo[:, 0] >= camera.width) | (lo[:, 1] >= camera.height)
    within = (lo[:, 0] >= 0) & (lo[:, 1] >= 0) & (hi[:, 0] < camera.width) & (hi[:, 1] < camera.height)
    j0, j1 = grid.col_of(lo[:, 0]), grid.col_of(hi[:, 0])
    i0, i1 = grid.row_of(lo[:, 1]), grid.row_of(hi[:, 1])
    one = all_in & within & (j0 == j1) & (i0 == i1)
    block = np.where(one, i0 * grid.cols + j0, -1)
    ranges = np.stack([j0, i0, j1, i1], axis=1)
    ranges[~all_in] = (0, 0, grid.cols - 1, grid.rows - 1)  # crossing a clipping plane: anywhere
    return block, beyond | (all_in & off), ranges


def instance_coverage(frame: FrameScene, mesh: InstancedMesh, camera: Camera, grid: BlockGrid, covered: np.ndarray,
                      method: str, candidates: np.ndarray | None = None) -> None:
    """Mark into ``covered`` the blocks of ``mesh``'s copies (``exact`` or ``edges``): what the copies' triangles
    (or edges) would mark, computed coarse to fine.

    1. A copy whose exact world bounds lie in one block covers it; one wholly outside the depth range or off
       screen covers nothing.
    2. The other copies descend the prototype's :class:`SplitTree` together: a node's local box placed by the
       copy's transform (a parallelepiped holding the node's placed vertices) in one block covers it; a node
       wholly outside the depth range or off screen, or whose box touches only blocks already marked for the
       copy, adds nothing and is dropped; the others go down to their children.
    3. The leaves reached are placed exactly (the arithmetic of a flattening reader) and their triangles (or
       edges) tested like the soup's.
    """
    objects = mesh.copy_object.astype(np.int64)
    bounds = np.asarray(frame.bounds, dtype=np.float64)[objects]
    finite = np.isfinite(bounds).all(axis=(1, 2))
    block, nothing, _ = _boxes_in_one_block(_camera_corners(bounds, camera), camera, grid)
    one = finite & (block >= 0)
    covered[objects[one], block[one]] = True
    straddling = objects[finite & ~one & ~nothing]
    if straddling.size == 0:
        return
    tree = SplitTree.of(mesh)
    mats = np.asarray(frame.world_from_object, dtype=np.float64)
    for start in range(0, straddling.size, DESCENT_COPIES):  # chunks of copies: the (copy, node) pairs stay small
        _descend(frame, mesh, tree, straddling[start:start + DESCENT_COPIES], mats, camera, grid, covered, method,
                 candidates)


#: Straddling copies descending a prototype's tree together.
DESCENT_COPIES = 4096


def _descend(frame, mesh, tree, todo, mats, camera, grid, covered, method, candidates) -> None:
    """Steps 2 and 3 of :func:`instance_coverage` for the copies (objects) ``todo``."""
    corners = _box_corners(tree.boxes)  # (nodes, 8, 3)
    view = camera.cam_from_world
    lin = np.einsum("ij,pjk->pik", view[:3, :3], mats[todo, :3, :3])  # camera from the copy's local space
    trans = mats[todo, :3, 3] @ view[:3, :3].T + view[:3, 3]
    cands = candidates if method == "edges" else None
    leaf_pairs = []
    copy = np.arange(todo.size, dtype=np.int64)
    node = np.zeros(todo.size, dtype=np.int64)  # the root (its box is the copy's bounds up to rounding)
    while copy.size:  # loop over the tree's levels
        inner = tree.children[node, 0] >= 0
        # nodes with children are replaced by them; the leaves are tested as they are
        copy = np.concatenate([copy[~inner], np.repeat(copy[inner], 2)])
        node = np.concatenate([node[~inner], tree.children[node[inner]].reshape(-1)])
        nblock, nnothing, nranges = _boxes_in_one_block(_affine(lin[copy], trans[copy], corners[node]), camera, grid)
        got = nblock >= 0
        covered[todo[copy[got]], nblock[got]] = True
        keep = np.flatnonzero(~got & ~nnothing)
        keep = keep[_unmarked(covered, cands, todo[copy[keep]], nranges[keep], grid)]
        copy, node = copy[keep], node[keep]
        leaf = tree.children[node, 0] < 0
        leaf_pairs.append((copy[leaf], node[leaf]))
        copy, node = copy[~leaf], node[~leaf]
    pair_copy = np.concatenate([c for c, _ in leaf_pairs])
    pair_node = np.concatenate([n for _, n in leaf_pairs])
    _refine_leaves(mesh, tree, todo[pair_copy], pair_node, mats, camera, grid, covered, method, frame, candidates)


def _unmarked(covered: np.ndarray, candidates: np.ndarray | None, owner: np.ndarray, ranges: np.ndarray,
              grid: BlockGrid) -> np.ndarray:
    """(n,) bool: some block of ``ranges`` (n, 4) is not yet marked for ``owner`` (and is a candidate)."""
    wj, wi = ranges[:, 2] - ranges[:, 0] + 1, ranges[:, 3] - ranges[:, 1] + 1
    n_blocks = wj * wi
    pair = np.repeat(np.arange(owner.size), n_blocks)
    local = np.arange(pair.size) - np.repeat(np.cumsum(n_blocks) - n_blocks, n_blocks)
    block = (ranges[pair, 1] + local // wj[pair]) * grid.cols + ranges[pair, 0] + local % wj[pair]
    marked = covered[owner[pair], block]
    if candidates is not None:
        marked |= ~candidates[owner[pair], block]  # blocks the edges could not claim anyway
    return np.bincount(pair, weights=marked, minlength=owner.size) < n_blocks


def _refine_leaves(mesh, tree: SplitTree, objects, nodes, mats, camera, grid, covered, method, frame, candidates):
    """Place the triangles of the (object, leaf) pairs exactly and test them like the soup's."""
    if objects.size == 0:
        return
    order = np.argsort(nodes, kind="stable")
    objects, nodes = objects[order], nodes[order]
    cuts = np.flatnonzero(np.diff(nodes)) + 1
    for lo, hi in zip(np.concatenate([[0], cuts]).tolist(), np.concatenate([cuts, [nodes.size]]).tolist(),
                      strict=True):  # loop over the leaves reached (a few dozen)
        leaf, copies = int(nodes[lo]), objects[lo:hi]
        tri = tree.order[tree.first[leaf]:tree.last[leaf]]
        tris = np.asarray(mesh.triangles, dtype=np.int64)[tri]
        verts, local_tris = np.unique(tris, return_inverse=True)
        local_tris = local_tris.reshape(-1, 3)
        _, lin, det = placement.linear_parts(mats[copies])
        edge_mask = None if mesh.edge_mask is None else mesh.edge_mask[tri]
        placed = placement.place(mesh.vertices[verts], mesh.normals[verts], local_tris, edge_mask, lin,
                                 mats[copies, :3, 3], det)
        pts = _to_camera(camera, placed.vertices)
        # a copy's leaf whose vertices (projected as the soup's triangles project them) lie in one block, in the
        # depth range, marks that block alone, as every one of its triangles and edges would
        block = _vertices_in_one_block(pts, verts.size, camera, grid)
        one = block >= 0
        if method == "edges":
            one &= candidates[copies, np.maximum(block, 0)]
        covered[copies[one], block[one]] = True
        rest = np.flatnonzero(~one & (block != -2))
        if rest.size == 0:
            continue
        keep = np.zeros(copies.size, dtype=bool)
        keep[rest] = True
        tri_keep = np.repeat(keep, tri.size)
        tri_obj = np.repeat(copies, tri.size)[tri_keep]
        triangles = placed.triangles[tri_keep]
        if method == "exact":
            cover_triangles(pts[triangles], tri_obj, camera, grid, covered)
            continue
        tri_idx, edge_idx = np.nonzero(placed.edge_mask[tri_keep])
        ends = np.stack([triangles[tri_idx, edge_idx], triangles[tri_idx, (edge_idx + 1) % 3]], axis=1)
        covered |= cover_segments(frame, camera, grid, candidates, (pts[ends], tri_obj[tri_idx]))


def _vertices_in_one_block(pts: np.ndarray, per: int, camera: Camera, grid: BlockGrid) -> np.ndarray:
    """For consecutive groups of ``per`` camera-space vertices (one copy's leaf each): the block all of them
    project into, inside the depth range and the image (-1: not so; -2: all wholly beyond one clipping plane,
    which covers nothing). The projection is the soup's (``_project_soup``), so the answer is its, bit for bit."""
    n = pts.shape[0] // per
    depth = -pts[:, 2].reshape(n, per)
    ndc, _ = camera.ndc_from_cam_points(pts)
    pix = camera.pixels_from_ndc(ndc).reshape(n, per, 2)
    lo, hi = pix.min(axis=1), pix.max(axis=1)
    all_in = ((depth >= camera.near) & (depth <= camera.far)).all(axis=1)
    beyond = (depth < camera.near).all(axis=1) | (depth > camera.far).all(axis=1)
    within = (lo[:, 0] >= 0) & (lo[:, 1] >= 0) & (hi[:, 0] < camera.width) & (hi[:, 1] < camera.height)
    within &= np.isfinite(lo).all(axis=1) & np.isfinite(hi).all(axis=1)
    j0, j1 = grid.col_of(lo[:, 0]), grid.col_of(hi[:, 0])
    i0, i1 = grid.row_of(lo[:, 1]), grid.row_of(hi[:, 1])
    one = all_in & within & (j0 == j1) & (i0 == i1)
    return np.where(one, i0 * grid.cols + j0, np.where(beyond, -2, -1))
