"""Skeletal deformation as numpy: blend shapes, linear blend and dual-quaternion skinning.

Pure numpy; :mod:`semantics_cli.usd.skinning` reads the skeleton, its
animation and every binding through usd-core's UsdSkel and hands the arrays
here. The maths is UsdSkel's (``UsdSkelSkinPoints``, ``UsdSkelSkinNormals``,
``UsdSkelSkinTransform``, ``UsdSkelBlendShapeQuery``: what
``UsdSkel.BakeSkinning`` writes), written for whole arrays of points at once;
the tests compare every function with those of usd-core.

Conventions
-----------
* Matrices are column-vector float64 (``p' = M @ p``), as everywhere in
  :mod:`semantics_cli.model`; UsdSkel's row-vector matrices are transposed by
  the reader. ``joint_xforms`` are the skeleton's *skinning* transforms
  (``inverse(bind) * skel-space joint``, USD's ``ComputeSkinningTransforms``)
  already in the bound prim's joint order (``skel:joints``); a joint of that
  order the skeleton lacks is the identity.
* Influences are ``(n, k)`` joint indices and weights: ``k`` influences per
  point (``elementSize``), ``n`` points (``vertex`` interpolation) or one row for
  a rigid (``constant``) binding. Weights are used as authored, not
  renormalised (neither does UsdSkel): a point whose weights are all zero
  collapses onto the skeleton's origin under linear blend skinning, as in USD.
* Linear blend: ``p' = sum_i w_i J_i G p`` with ``G`` the geomBindTransform.
* Dual quaternion: each joint transform is split into a symmetric scale/shear
  part ``P`` and a rigid part (rotation ``U`` from the polar decomposition
  ``A = U P`` of its linear part, and its translation); the rigid parts are
  blended as dual quaternions, each flipped onto the hemisphere of the point's
  most weighted joint (the pivot), normalised, and applied to
  ``sum_i w_i P_i G p`` (or to ``G p`` when no joint scales: the scale part is
  then skipped, as in USD).
* A rigid binding moves the whole prim by one transform: the skinned images of
  the geomBindTransform's frame (its origin and origin + each basis vector),
  ``UsdSkelSkinTransform``'s construction.
* Blend shapes precede skinning. Each shape has sub-shapes sorted by weight:
  the null shape (weight 0, no offsets), its in-betweens and the primary shape
  (weight 1); a weight ``w`` blends the two sub-shapes around it linearly (and
  extrapolates from the first or last pair outside their range), so a shape
  with no in-betweens adds ``w`` times its offsets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "CLASSIC_LINEAR",
    "DUAL_QUATERNION",
    "BlendShapes",
    "apply_blend_shapes",
    "skin_normals",
    "skin_points",
    "skin_transform",
    "sub_shape_weights",
]

CLASSIC_LINEAR = "classicLinear"
DUAL_QUATERNION = "dualQuaternion"

_EPS = 1e-6  # UsdSkel's tolerance for weights (blend shapes, rigid single influence, joint scales)
_FACTOR_EPS = 1e-10  # GfMatrix4d::Factor's: a joint transform this close to singular cannot be factored


def _inverse_transposes(linear: np.ndarray) -> np.ndarray:
    """(j, 3, 3) inverse transposes; a singular matrix (a joint scaled to zero) gives the identity."""
    ok = np.isfinite(linear).all(axis=(1, 2)) & (np.abs(np.linalg.det(np.nan_to_num(linear))) >= _FACTOR_EPS)
    safe = np.where(ok[:, None, None], linear, np.eye(3))
    return np.linalg.inv(safe).transpose(0, 2, 1)


# ------------------------------------------------------------------ joints
def _polar(linear: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A = U P`` for (j, 3, 3) matrices: U a rotation, P symmetric (negated with U when det A < 0)."""
    w, s, vt = np.linalg.svd(linear)
    rot = w @ vt
    flip = np.linalg.det(rot) < 0.0
    rot[flip] *= -1.0
    sym = vt.transpose(0, 2, 1) @ (s[..., None] * vt)
    sym[flip] *= -1.0
    return rot, sym


def _orthonormalize_rows(m: np.ndarray, eps: float = 1e-6, iterations: int = 20) -> np.ndarray:
    """(j, 3, 3) with orthonormal rows: ``GfMatrix3d::Orthonormalize``'s symmetric iteration.

    Rows are normalised, then each row repeatedly averaged with itself minus (one after the other) its
    projections on the other two, and renormalised, until it moves less than ``eps`` (at most ``iterations`` times); not quite the
    polar factor when the rows are sheared, which is why UsdSkel's dual-quaternion normals use it.
    """
    def unit(v):
        return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)

    def minus(b, a):  # b minus its projection on the unit vector a, rows of (j, 3)
        return b - np.sum(a * b, axis=-1, keepdims=True) * a

    x, y, z = (unit(m[:, i]) for i in range(3))
    active = np.ones(m.shape[0], bool)
    for _ in range(iterations):  # fixed-point iterations (a few), every joint at once
        cx = unit(0.5 * (x + minus(minus(x, y), z)))
        cy = unit(0.5 * (y + minus(minus(y, x), z)))
        cz = unit(0.5 * (z + minus(minus(z, x), y)))
        error = np.sum((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2, axis=-1)
        active &= error >= eps * eps
        if not active.any():
            break
        keep = active[:, None]
        x, y, z = np.where(keep, cx, x), np.where(keep, cy, y), np.where(keep, cz, z)
    return np.stack([x, y, z], axis=1)


def _quaternions(rot: np.ndarray) -> np.ndarray:
    """(j, 3, 3) rotation matrices (column vectors) -> (j, 4) unit quaternions (w, x, y, z)."""
    m = rot
    trace = np.trace(m, axis1=1, axis2=2)
    cands = np.stack(
        [
            np.stack([1.0 + trace, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], 1),
            np.stack([m[:, 2, 1] - m[:, 1, 2], 1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
                      m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0]], 1),
            np.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0],
                      1.0 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2], m[:, 1, 2] + m[:, 2, 1]], 1),
            np.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1],
                      1.0 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2]], 1),
        ],
        axis=1,
    )  # (j, 4 candidates, 4): each is 4 q_c q, best conditioned where |q_c| is largest
    diag = np.stack([trace, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    best = np.argmax(diag, axis=1)
    q = cands[np.arange(m.shape[0]), best]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products of (..., 4) quaternions (w, x, y, z)."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


def _rotate(q: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Rotate (n, 3) vectors by (n, 4) unit quaternions."""
    w, v = q[:, :1], q[:, 1:]
    t = 2.0 * np.cross(v, p)
    return p + w * t + np.cross(v, t)


@dataclass(frozen=True)
class _Joints:
    """Joint transforms split for dual-quaternion blending."""

    real: np.ndarray  # (j, 4) rotation quaternions
    dual: np.ndarray  # (j, 4) translation parts: 0.5 * (0, t) * real
    scale: np.ndarray  # (j, 3, 3) scale/shear P applied before the rotation (A = U P)
    has_scale: bool


def _split_joints(joint_xforms: np.ndarray) -> _Joints:
    m = np.asarray(joint_xforms, dtype=np.float64).reshape(-1, 4, 4)
    lin = m[:, :3, :3]
    ok = np.isfinite(lin).all(axis=(1, 2)) & (np.abs(np.linalg.det(np.nan_to_num(lin))) >= _FACTOR_EPS)
    safe = np.where(ok[:, None, None], lin, np.eye(3))
    rot, sym = _polar(safe)
    real = _quaternions(rot)
    t = np.zeros((m.shape[0], 4))
    t[:, 1:] = m[:, :3, 3]
    dual = 0.5 * _qmul(t, real)
    # a transform that cannot be factored contributes nothing (UsdSkel sets it to the zero dual quaternion)
    real[~ok] = 0.0
    dual[~ok] = 0.0
    sym[~ok] = np.eye(3)
    has_scale = bool(np.any(np.abs(sym - np.eye(3)) >= _EPS))
    return _Joints(real, dual, sym, has_scale)


def _check_influences(indices: np.ndarray, weights: np.ndarray, num_joints: int) -> tuple[np.ndarray, np.ndarray]:
    indices = np.asarray(indices, dtype=np.int64)
    weights = np.asarray(weights, dtype=np.float64)
    if indices.ndim != 2 or indices.shape != weights.shape:
        raise ValueError(f"joint indices {indices.shape} and weights {weights.shape} must be equal (n, k) arrays")
    bad = (indices < 0) | (indices >= num_joints)
    if bad.any():
        i = int(np.flatnonzero(bad.reshape(-1))[0])
        raise ValueError(f"joint index {int(indices.reshape(-1)[i])} out of range at influence {i} "
                         f"({num_joints} joints)")
    return indices, weights


def _pivot_signs(real: np.ndarray, indices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(n, k) +-1: each influence's quaternion flipped onto its point's pivot (most weighted) joint's hemisphere."""
    pivot = indices[np.arange(indices.shape[0]), np.argmax(weights, axis=1)]
    dots = np.einsum("nkc,nc->nk", real[indices], real[pivot])
    return np.where(dots < 0.0, -1.0, 1.0)


def _blend(matrices: np.ndarray, indices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per row, the weighted sum of its joints' (j, r, c) matrices: (n, r, c)."""
    j, r, c = matrices.shape
    flat = matrices.reshape(j, r * c)
    out = np.zeros((indices.shape[0], r * c))
    for slot in range(indices.shape[1]):  # influences per point (elementSize, a handful)
        out += weights[:, slot, None] * flat[indices[:, slot]]
    return out.reshape(-1, r, c)


def _apply(blended: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """(n, 3, 3 or 4) matrices times (n, 3) vectors (plus the fourth column when there is one)."""
    out = blended[:, :, 0] * vectors[:, 0, None] + blended[:, :, 1] * vectors[:, 1, None]
    out += blended[:, :, 2] * vectors[:, 2, None]
    if blended.shape[2] == 4:
        out += blended[:, :, 3]
    return out


def _dqs_apply(joints: _Joints, indices, weights, vectors, translate: bool) -> np.ndarray:
    """Blend the joints' dual quaternions per row and apply them to (n, 3) ``vectors`` (already geom-bound)."""
    signed = weights * _pivot_signs(joints.real, indices, weights)
    real = np.einsum("nk,nkc->nc", signed, joints.real[indices])
    if joints.has_scale:
        scaled = _apply(_blend(joints.scale, indices, weights), vectors)
    else:
        scaled = vectors
    length = np.linalg.norm(real, axis=1)
    degenerate = length < 1e-10
    real = np.where(degenerate[:, None], [1.0, 0.0, 0.0, 0.0], real / np.where(degenerate, 1.0, length)[:, None])
    out = _rotate(real, scaled)
    if translate:
        dual = np.einsum("nk,nkc->nc", signed, joints.dual[indices])
        dual = np.where(degenerate[:, None], 0.0, dual / np.where(degenerate, 1.0, length)[:, None])
        dual -= np.sum(real * dual, axis=1, keepdims=True) * real
        conj = real * np.array([1.0, -1.0, -1.0, -1.0])
        out = out + 2.0 * _qmul(dual, conj)[:, 1:]
    return out


# ------------------------------------------------------------------ points
def skin_points(
    points: np.ndarray,
    geom_bind: np.ndarray,
    joint_xforms: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    method: str = CLASSIC_LINEAR,
) -> np.ndarray:
    """Skinned positions in skeleton space.

    Parameters
    ----------
    points : (n, 3) float64
        Rest points in the bound prim's space (after blend shapes).
    geom_bind : (4, 4) float64
        The binding's geomBindTransform (column vectors).
    joint_xforms : (j, 4, 4) float64
        Skinning transforms in the prim's joint order.
    indices, weights : (n, k) int64 / float64
        Joint influences of every point (one row broadcast to all points for a constant binding).
    method : str
        ``"classicLinear"`` or ``"dualQuaternion"``.

    Returns
    -------
    (n, 3) float64

    Raises
    ------
    ValueError
        A joint index out of range or influences of the wrong shape (UsdSkel skins nothing then).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    joint_xforms = np.asarray(joint_xforms, dtype=np.float64).reshape(-1, 4, 4)
    indices, weights = _check_influences(indices, weights, joint_xforms.shape[0])
    if indices.shape[0] == 1 and points.shape[0] != 1:
        indices = np.broadcast_to(indices, (points.shape[0], indices.shape[1]))
        weights = np.broadcast_to(weights, indices.shape)
    elif indices.shape[0] != points.shape[0]:
        raise ValueError(f"{indices.shape[0]} rows of joint influences for {points.shape[0]} points")
    g = np.asarray(geom_bind, dtype=np.float64)
    bound = points @ g[:3, :3].T + g[:3, 3]
    if method == DUAL_QUATERNION:
        return _dqs_apply(_split_joints(joint_xforms), indices, weights, bound, translate=True)
    # the influences' transforms blended per point, then applied once
    return _apply(_blend(joint_xforms[:, :3, :], indices, weights), bound)


def skin_normals(
    normals: np.ndarray,
    geom_bind: np.ndarray,
    joint_xforms: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    method: str = CLASSIC_LINEAR,
    point_of_normal: np.ndarray | None = None,
) -> np.ndarray:
    """Skinned unit normals in skeleton space (UsdSkel's ``SkinNormals`` / ``SkinFaceVaryingNormals``).

    Parameters
    ----------
    normals : (m, 3) float64
        Rest normals (after blend-shape normal offsets).
    geom_bind, joint_xforms, indices, weights, method
        As :func:`skin_points`; the inverse transposes of the matrices' linear parts are taken here.
    point_of_normal : (m,) int64, optional
        The point whose influences each normal uses (faceVarying normals: the face-vertex's point); by
        default normal ``i`` uses point ``i``.

    Returns
    -------
    (m, 3) float64
    """
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    joint_xforms = np.asarray(joint_xforms, dtype=np.float64).reshape(-1, 4, 4)
    indices, weights = _check_influences(indices, weights, joint_xforms.shape[0])
    rows = np.arange(normals.shape[0]) if point_of_normal is None else np.asarray(point_of_normal, np.int64)
    if indices.shape[0] == 1:
        rows = np.zeros_like(rows)
    indices, weights = indices[rows], weights[rows]
    g = _inverse_transposes(np.asarray(geom_bind, dtype=np.float64)[None, :3, :3])[0]
    bound = normals @ g.T
    lin = _inverse_transposes(joint_xforms[:, :3, :3])
    if method == DUAL_QUATERNION:
        rot = _orthonormalize_rows(lin.transpose(0, 2, 1)).transpose(0, 2, 1)
        scale = np.linalg.solve(rot, lin)  # lin = rot @ scale
        has_scale = bool(np.any(np.abs(scale - np.eye(3)) >= _EPS))
        joints = _Joints(_quaternions(rot), np.zeros((lin.shape[0], 4)), scale, has_scale)
        out = _dqs_apply(joints, indices, weights, bound, translate=False)
    else:
        out = _apply(_blend(lin, indices, weights), bound)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return np.where(length > 0.0, out / np.where(length > 0.0, length, 1.0), out)


def skin_transform(
    geom_bind: np.ndarray,
    joint_xforms: np.ndarray,
    indices: np.ndarray,
    weights: np.ndarray,
    method: str = CLASSIC_LINEAR,
) -> np.ndarray:
    """The one skel-space transform of a rigidly bound prim (``UsdSkelSkinTransform``).

    Parameters
    ----------
    geom_bind : (4, 4) float64
    joint_xforms : (j, 4, 4) float64
    indices, weights : (k,) or (1, k)
        The binding's constant influences.
    method : str

    Returns
    -------
    (4, 4) float64
        Column-vector prim-to-skeleton transform: a skinned prim point is ``M @ p``.
    """
    joint_xforms = np.asarray(joint_xforms, dtype=np.float64).reshape(-1, 4, 4)
    indices = np.asarray(indices, dtype=np.int64).reshape(1, -1)
    weights = np.asarray(weights, dtype=np.float64).reshape(1, -1)
    indices, weights = _check_influences(indices, weights, joint_xforms.shape[0])
    g = np.asarray(geom_bind, dtype=np.float64)
    if indices.shape[1] == 1 and abs(weights[0, 0] - 1.0) < _EPS:
        return joint_xforms[indices[0, 0]] @ g
    # G's frame (its origin and origin + each basis vector) is G applied to the unit points and the origin
    frame = np.vstack([np.eye(3), np.zeros((1, 3))])
    skinned = skin_points(frame, g, joint_xforms, indices, weights, method)
    out = np.eye(4)
    out[:3, 3] = skinned[3]
    out[:3, :3] = (skinned[:3] - skinned[3]).T
    return out


# ------------------------------------------------------------ blend shapes
@dataclass(frozen=True)
class BlendShapes:
    """The blend shapes bound to one prim, flattened (a prim's ``skel:blendShapes`` order).

    Attributes
    ----------
    shape_sub_weights : (b, s_max) float64
        Per blend shape its sub-shape weights, sorted ascending (the null shape's 0, in-betweens', the
        primary's 1), padded with +inf.
    shape_sub_count : (b,) int64
        Sub-shapes per blend shape (2 without in-betweens; 0 for a shape whose target is inactive).
    shape_sub_first : (b,) int64
        Index of each blend shape's first sub-shape in the flat sub-shape numbering
        (sub-shape ``shape_sub_first[i] + r`` has weight ``shape_sub_weights[i, r]``).
    offset_sub : (e,) int64
        Flat sub-shape of each offset entry (null shapes own none).
    offset_point : (e,) int64
        The point each entry moves.
    offsets : (e, 3) float64
        Point offsets.
    normal_offsets : (e, 3) float64 or None
        Normal offsets of the same entries (None: no shape has any).
    """

    shape_sub_weights: np.ndarray
    shape_sub_count: np.ndarray
    shape_sub_first: np.ndarray
    offset_sub: np.ndarray
    offset_point: np.ndarray
    offsets: np.ndarray
    normal_offsets: np.ndarray | None = None

    @property
    def num_shapes(self) -> int:
        return int(self.shape_sub_count.size)

    @property
    def num_sub_shapes(self) -> int:
        return int(self.shape_sub_count.sum())

    @classmethod
    def build(cls, shapes: list[list[tuple[float, np.ndarray | None, np.ndarray | None]]],
              point_indices: list[np.ndarray | None], num_points: int) -> BlendShapes:
        """Flatten blend shapes given per shape as ``[(weight, offsets, normal_offsets), ...]``.

        Parameters
        ----------
        shapes : list (one per blend shape) of lists of (float, (m, 3) or None, (m, 3) or None)
            The primary shape (weight 1) and the in-betweens, in any order; the null shape is added here.
            An empty list is an inactive target (no sub-shapes). ``offsets`` None: that sub-shape has none.
        point_indices : list of (m,) int64 or None
            Per blend shape, the points its offsets apply to (None: every point, in order).
        num_points : int

        Raises
        ------
        ValueError
            Offsets whose size fits neither the point indices nor the points, or indices out of range.
        """
        counts, firsts, weights_rows = [], [], []
        subs, pts, offs, noffs = [], [], [], []
        any_normals = any(n is not None for shape in shapes for _, _, n in shape)
        first = 0
        for b, shape in enumerate(shapes):  # blend shapes (tens to hundreds), each handled whole
            idx = point_indices[b]
            if idx is not None:
                idx = np.asarray(idx, dtype=np.int64).reshape(-1)
                if idx.size and (idx.min() < 0 or idx.max() >= num_points):
                    raise ValueError(f"blend shape {b}: point index out of range ({num_points} points)")
            entries = sorted([(0.0, None, None), *shape], key=lambda e: e[0]) if shape else []
            counts.append(len(entries))
            firsts.append(first)
            weights_rows.append([float(e[0]) for e in entries])
            for r, (_, offsets, normal_offsets) in enumerate(entries):  # the shape's sub-shapes
                if offsets is None and normal_offsets is None:
                    continue
                size = (offsets if offsets is not None else normal_offsets).shape[0]
                where = idx if idx is not None else np.arange(num_points)
                if size != where.size:
                    raise ValueError(f"blend shape {b}: {size} offsets for {where.size} "
                                     f"{'point indices' if idx is not None else 'points'}")
                subs.append(np.full(size, first + r, dtype=np.int64))
                pts.append(where)
                offs.append(np.zeros((size, 3)) if offsets is None else np.asarray(offsets, np.float64))
                if any_normals:
                    noffs.append(np.zeros((size, 3)) if normal_offsets is None
                                 else np.asarray(normal_offsets, np.float64))
            first += len(entries)
        s_max = max(counts, default=0)
        table = np.full((len(shapes), max(s_max, 1)), np.inf)
        for b, row in enumerate(weights_rows):  # blend shapes
            table[b, : len(row)] = row

        def cat(parts, shape, dtype):
            return np.concatenate(parts) if parts else np.zeros(shape, dtype)

        return cls(
            table,
            np.asarray(counts, dtype=np.int64),
            np.asarray(firsts, dtype=np.int64),
            cat(subs, (0,), np.int64),
            cat(pts, (0,), np.int64),
            cat(offs, (0, 3), np.float64),
            cat(noffs, (0, 3), np.float64) if any_normals else None,
        )


def sub_shape_weights(weights: np.ndarray, shapes: BlendShapes) -> np.ndarray:
    """Per flat sub-shape, its weight for the blend-shape weights ``weights`` (in-betweens resolved).

    Parameters
    ----------
    weights : (b,) float64
        One weight per blend shape (the prim's order).
    shapes : BlendShapes

    Returns
    -------
    (shapes.num_sub_shapes,) float64
        Zero for the null shapes.
    """
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.size != shapes.num_shapes:
        raise ValueError(f"{w.size} blend shape weights for {shapes.num_shapes} blend shapes")
    out = np.zeros(shapes.num_sub_shapes)
    count = shapes.shape_sub_count
    live = count >= 2
    table = shapes.shape_sub_weights
    above = np.sum(table <= w[:, None], axis=1)  # upper_bound: first sub-shape heavier than w
    lower = np.where(above >= count, count - 2, np.maximum(above - 1, 0))
    rows = np.arange(w.size)
    lo_w = table[rows, np.clip(lower, 0, table.shape[1] - 1)]
    hi_w = table[rows, np.clip(lower + 1, 0, table.shape[1] - 1)]
    lo_w, hi_w = np.where(live, lo_w, 0.0), np.where(live, hi_w, 0.0)  # no +inf padding of inactive shapes
    delta = hi_w - lo_w
    ok = live & (delta > _EPS)
    alpha = np.where(ok, (w - lo_w) / np.where(ok, delta, 1.0), 0.0)
    lo_keep = ok & (lo_w != 0.0) & ~(np.abs(alpha - 1.0) < _EPS)
    hi_keep = ok & (hi_w != 0.0) & ~(np.abs(alpha) < _EPS)
    first = shapes.shape_sub_first
    out[(first + lower)[lo_keep]] = (1.0 - alpha)[lo_keep]
    out[(first + lower + 1)[hi_keep]] = alpha[hi_keep]
    # no in-betweens: the primary takes the weight as it is (UsdSkel's shortcut, the same line extended)
    plain = count == 2
    out[first[plain] + 1] = w[plain]
    return out


def apply_blend_shapes(
    points: np.ndarray, sub_weights: np.ndarray, shapes: BlendShapes, normals: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Rest points (and vertex normals) moved by the weighted sub-shape offsets.

    Parameters
    ----------
    points : (n, 3) float64
    sub_weights : (s,) float64
        From :func:`sub_shape_weights`.
    shapes : BlendShapes
    normals : (n, 3) float64, optional
        Per-point normals: normal offsets are added and the result renormalised.

    Returns
    -------
    points : (n, 3) float64
    normals : (n, 3) float64 or None
    """
    points = np.array(points, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(sub_weights, dtype=np.float64)[shapes.offset_sub]
    active = np.abs(w) >= _EPS
    idx, w = shapes.offset_point[active], w[active, None]
    np.add.at(points, idx, shapes.offsets[active] * w)
    if normals is not None and shapes.normal_offsets is not None:
        normals = np.array(normals, dtype=np.float64).reshape(-1, 3)
        np.add.at(normals, idx, shapes.normal_offsets[active] * w)
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.where(length > 0.0, normals / np.where(length > 0.0, length, 1.0), normals)
    return points, normals
