"""Polygon meshes as numpy arrays: triangulation, implicit-gprim tessellation, normals.

Pure numpy; nothing here knows about USD objects (``usd/geometry.py`` reads the
attributes and calls these functions).

Conventions
-----------
* Triangles are counter-clockwise seen from the outside (right-handed), vertex
  indices ``int64``; points ``float64``.
* Fan triangulation matches Hydra's ``HdMeshUtil``: face ``(v0 .. vn-1)`` becomes
  ``(v0, v[j+1], v[j+2])`` for ``j = 0 .. n-3`` (``(v0, v[j+2], v[j+1])`` for
  ``leftHanded``). It is exact for convex faces only, like Hydra's.
* Implicit gprims use the schema's dimensions (``UsdGeom.*`` fallbacks: Sphere
  radius 1, Cube size 2, Cylinder/Cone radius 1 height 2, Capsule radius 0.5
  height 1, Plane width 2 length 2) centred at the origin. Round shapes are
  built around a local spine and turned onto ``axis`` with Hydra's basis
  (``X -> (Y, Z, X)``, ``Y -> (Z, X, Y)``, ``Z -> identity``: the generator's
  u, v and spine axes). The Plane follows ``UsdGeomPlane``'s own extent instead
  (width along x for axis Y/Z and along z for axis X; length along y for X/Z
  and along z for Y), which is where Hydra's generic basis disagrees with the schema.
* Every tessellation is watertight: vertices are shared, every edge belongs to
  exactly two triangles. The Plane is one double-sided quad (front and back
  faces, split along different diagonals) so it is closed as well.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "Tessellation",
    "corner_angles",
    "crease_normals",
    "tessellate_capsule",
    "tessellate_cone",
    "tessellate_cube",
    "tessellate_cylinder",
    "tessellate_plane",
    "tessellate_sphere",
    "triangle_normals",
    "triangulate",
    "validate_topology",
    "vertex_normals",
]

AXES = ("X", "Y", "Z")


@dataclass(frozen=True)
class Tessellation:
    """Resolution of implicit gprims and how shading normals are made.

    Attributes
    ----------
    slices : int
        Segments around the spine of spheres, cylinders, cones and capsules (>= 3).
    stacks : int
        Segments from pole to pole of a sphere (>= 2); each capsule cap gets
        ``max(stacks // 2, 2)``.
    crease_angle : float
        Degrees. Where no normals are authored, a vertex is split between faces
        whose normals differ by more than this (flat cube faces, cylinder caps),
        smooth elsewhere. Subdivision cages are always smooth (the limit surface
        is). 180 makes every mesh smooth; 0 makes every face flat.
    curve_tolerance : float
        BasisCurves tessellation: each side of a tube's silhouette within this fraction of the curve's
        local width of the true one (``semantics_cli.model.curves``; 0.05: 8-sided tubes, sub-pixel for
        curves narrower than 20 pixels).
    """

    slices: int = 32
    stacks: int = 16
    crease_angle: float = 30.0
    curve_tolerance: float = 0.05

    def __post_init__(self) -> None:
        if int(self.slices) != self.slices or self.slices < 3:
            raise ValueError(f"tessellation slices must be an integer >= 3, got {self.slices}")
        if int(self.stacks) != self.stacks or self.stacks < 2:
            raise ValueError(f"tessellation stacks must be an integer >= 2, got {self.stacks}")
        if not 0.0 <= self.crease_angle <= 180.0:
            raise ValueError(f"crease angle must be in [0, 180] degrees, got {self.crease_angle}")
        if not 0.0 < self.curve_tolerance <= 1.0:
            raise ValueError(f"curve tolerance must be in (0, 1], got {self.curve_tolerance}")


# ------------------------------------------------------------------ topology
def validate_topology(
    face_counts: np.ndarray,
    face_indices: np.ndarray,
    num_points: int,
    holes: np.ndarray | None = None,
) -> str | None:
    """Check mesh topology; return a one-line description of the first problem.

    Parameters
    ----------
    face_counts : (f,) int
        Vertices per face (``faceVertexCounts``).
    face_indices : (m,) int
        Point index of every face corner (``faceVertexIndices``).
    num_points : int
        Number of points the indices refer to.
    holes : (h,) int or None
        Hole face indices (``holeIndices``).

    Returns
    -------
    str or None
        None when the topology is usable.
    """
    counts = np.asarray(face_counts, dtype=np.int64).reshape(-1)
    indices = np.asarray(face_indices, dtype=np.int64).reshape(-1)
    if counts.size and counts.min() < 0:
        return f"faceVertexCounts has a negative count ({int(counts.min())})"
    total = int(counts.sum())
    if total != indices.size:
        return f"faceVertexCounts sum to {total} but there are {indices.size} faceVertexIndices"
    if indices.size:
        lo, hi = int(indices.min()), int(indices.max())
        if lo < 0 or hi >= num_points:
            bad = lo if lo < 0 else hi
            return f"faceVertexIndices has index {bad} outside [0, {num_points})"
    if holes is not None:
        h = np.asarray(holes, dtype=np.int64).reshape(-1)
        if h.size and (h.min() < 0 or h.max() >= counts.size):
            return f"holeIndices refer to faces outside [0, {counts.size})"
    return None


def triangulate(
    face_counts: np.ndarray,
    face_indices: np.ndarray,
    holes: np.ndarray | None = None,
    left_handed: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate polygons, vectorised over all faces.

    Faces listed in ``holes`` and faces with fewer than 3 vertices produce no
    triangles. Topology must be valid (see :func:`validate_topology`).

    Parameters
    ----------
    face_counts : (f,) int
        Vertices per face.
    face_indices : (m,) int
        Point index of every face corner, ``m == face_counts.sum()``.
    holes : (h,) int or None
        Indices of faces to drop.
    left_handed : bool
        The polygons wind clockwise (USD ``orientation = "leftHanded"``): the
        triangles are flipped so the output is always counter-clockwise.

    Returns
    -------
    triangles : (t, 3) int64
        Point indices per triangle.
    face_of_tri : (t,) int64
        Index of the face each triangle came from.
    """
    counts = np.asarray(face_counts, dtype=np.int64).reshape(-1)
    indices = np.asarray(face_indices, dtype=np.int64).reshape(-1)
    starts = np.cumsum(counts) - counts
    keep = counts >= 3
    if holes is not None:
        h = np.asarray(holes, dtype=np.int64).reshape(-1)
        h = h[(h >= 0) & (h < counts.size)]
        keep[h] = False
    faces = np.flatnonzero(keep)
    per_face = counts[faces] - 2
    face_of_tri = np.repeat(faces, per_face)
    # j = position of the triangle within its face's fan
    first_tri = np.cumsum(per_face) - per_face
    j = np.arange(face_of_tri.size, dtype=np.int64) - np.repeat(first_tri, per_face)
    base = starts[face_of_tri]
    a = indices[base]
    b = indices[base + j + 1]
    c = indices[base + j + 2]
    triangles = np.stack([a, c, b] if left_handed else [a, b, c], axis=1)
    return triangles.reshape(-1, 3), face_of_tri


# ------------------------------------------------------------------- normals
def triangle_normals(points: np.ndarray, triangles: np.ndarray, unit: bool = True) -> np.ndarray:
    """Geometric normal of each triangle.

    Parameters
    ----------
    points : (v, 3) float
    triangles : (t, 3) int
    unit : bool
        Normalise (degenerate triangles give zero vectors); False returns the
        cross product, whose length is twice the triangle's area.

    Returns
    -------
    (t, 3) float64
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    n = np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]])
    if unit:
        n = _normalize(n)
    return n


def _normalize(v: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Unit rows; zero-length rows become ``fallback`` (or stay zero)."""
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = length > 0.0
    out = np.divide(v, length, out=np.zeros_like(v, dtype=np.float64), where=ok)
    if fallback is not None:
        out = np.where(ok, out, fallback)
    return out


def _scatter_rows(index: np.ndarray, rows: np.ndarray, size: int) -> np.ndarray:
    """Sum ``rows (n, 3)`` into ``size`` bins by ``index (n,)`` (repeats add up)."""
    out = np.zeros((size, 3))
    for axis in range(3):
        out[:, axis] = np.bincount(index, weights=rows[:, axis], minlength=size)
    return out


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals.

    Parameters
    ----------
    points : (v, 3) float
    triangles : (t, 3) int

    Returns
    -------
    (v, 3) float64
        Unit normals; vertices no triangle uses (or only degenerate ones) get ``+Z``.
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    fn = triangle_normals(p, tri, unit=False)
    acc = _scatter_rows(tri.reshape(-1), np.repeat(fn, 3, axis=0), p.shape[0])
    return _normalize(acc, fallback=np.array([0.0, 0.0, 1.0]))


#: Corners meeting at one vertex beyond which crease detection is skipped there
#: (the pairwise test is quadratic in the valence); such vertices are smooth.
_MAX_CREASE_VALENCE = 512


def corner_angles(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Interior angle of every triangle corner.

    Parameters
    ----------
    points : (v, 3) float
    triangles : (t, 3) int

    Returns
    -------
    (t, 3) float64
        Radians; corner ``i`` of triangle ``k`` is at vertex ``triangles[k, i]``
        (0 for degenerate corners).
    """
    p = np.asarray(points, dtype=np.float64)[np.asarray(triangles, dtype=np.int64)]  # (t, 3, 3)
    e_next = _normalize(np.roll(p, -1, axis=1) - p)
    e_prev = _normalize(np.roll(p, 1, axis=1) - p)
    cos = np.clip(np.einsum("tij,tij->ti", e_next, e_prev), -1.0, 1.0)
    ok = (np.linalg.norm(e_next, axis=2) > 0) & (np.linalg.norm(e_prev, axis=2) > 0)
    return np.where(ok, np.arccos(cos), 0.0)


def crease_normals(
    points: np.ndarray, triangles: np.ndarray, crease_angle: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Shading normals that are smooth except across sharp edges.

    Each triangle corner averages the unit normals of the triangles around
    its vertex that are within ``crease_angle`` of its own triangle, weighted
    by their corner angles (angle weighting does not depend on how a polygon
    was split into triangles: a vertex of a quad strip gets the exact mid
    normal). Corners of one vertex that end up with different normals become
    separate vertices. Positions are unchanged, so the surface keeps its shape.

    Parameters
    ----------
    points : (v, 3) float
    triangles : (t, 3) int
    crease_angle : float
        Degrees; >= 180 keeps every vertex whole (smooth everywhere).

    Returns
    -------
    points : (v2, 3) float64
        Vertex positions after splitting (unused input vertices are kept when
        nothing is split, dropped otherwise).
    triangles : (t, 3) int64
        Triangles indexing the split vertices (same order as the input).
    normals : (v2, 3) float64
        Unit normal per split vertex (``+Z`` where only degenerate triangles meet).
    source : (v2,) int64
        Input vertex each output vertex copies.
    """
    p = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    up = np.array([0.0, 0.0, 1.0])
    fu = triangle_normals(p, tri)
    angles = corner_angles(p, tri).reshape(-1)
    corner_v = tri.reshape(-1)
    corner_f = np.repeat(np.arange(tri.shape[0], dtype=np.int64), 3)
    if crease_angle >= 180.0 or tri.shape[0] == 0:
        acc = _scatter_rows(corner_v, fu[corner_f] * angles[:, None], p.shape[0])
        return p, tri, _normalize(acc, fallback=up), np.arange(p.shape[0], dtype=np.int64)
    n_corner = tri.size

    order = np.argsort(corner_v, kind="stable")
    sv = corner_v[order]
    starts = np.flatnonzero(np.r_[True, sv[1:] != sv[:-1]])
    counts = np.diff(np.r_[starts, sv.size])
    group_of = np.repeat(np.arange(starts.size), counts)  # per sorted corner
    small = counts[group_of] <= _MAX_CREASE_VALENCE

    acc = np.zeros((n_corner, 3))
    # vertices of small valence: pairwise test between the corners sharing them
    pos = np.flatnonzero(small)
    reps = counts[group_of[pos]]
    i_sorted = np.repeat(pos, reps)
    offset = np.arange(i_sorted.size, dtype=np.int64) - np.repeat(np.cumsum(reps) - reps, reps)
    j_sorted = starts[group_of[i_sorted]] + offset
    ci, cj = order[i_sorted], order[j_sorted]
    fi, fj = corner_f[ci], corner_f[cj]
    cos_limit = np.cos(np.radians(crease_angle))
    near = (np.einsum("ij,ij->i", fu[fi], fu[fj]) >= cos_limit - 1e-12) | (fi == fj)
    acc += _scatter_rows(ci[near], fu[fj[near]] * angles[cj[near], None], n_corner)
    # high-valence vertices: plain smooth sum
    big = np.flatnonzero(~small)
    if big.size:
        cb = order[big]
        sums = _scatter_rows(group_of[big], fu[corner_f[cb]] * angles[cb, None], starts.size)
        acc[cb] = sums[group_of[big]]

    corner_n = _normalize(acc, fallback=up)
    key = np.concatenate([corner_v[:, None], np.round(corner_n * 1e5).astype(np.int64)], axis=1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    source = corner_v[first]
    return p[source], inverse.reshape(-1, 3).astype(np.int64), corner_n[first], source


# -------------------------------------------------------------- tessellation
def _axis_basis(axis: str) -> np.ndarray:
    """(3, 3) rows u, v, spine: ``p_local = p_generator @ basis`` (Hydra's basis)."""
    if axis == "X":
        return np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    if axis == "Y":
        return np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    if axis == "Z":
        return np.eye(3)
    raise ValueError(f"axis must be one of {AXES}, got {axis!r}")


def _revolve(radii: np.ndarray, heights: np.ndarray, slices: int, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """Watertight surface of revolution of a profile around the spine.

    ``radii[k], heights[k]`` run from the -spine end to the +spine end with the
    outside on the right; a zero radius is a pole (one vertex), any other a
    ring of ``slices`` vertices. Consecutive poles make no triangles.
    """
    radii = np.asarray(radii, dtype=np.float64)
    heights = np.asarray(heights, dtype=np.float64)
    is_pole = radii <= 0.0
    sizes = np.where(is_pole, 1, slices)
    first = np.cumsum(sizes) - sizes
    phi = np.arange(slices) * (2.0 * np.pi / slices)
    ring = np.stack([np.cos(phi), np.sin(phi)], axis=1)  # (slices, 2)
    points = np.zeros((int(sizes.sum()), 3))
    i = np.arange(slices)
    i1 = (i + 1) % slices
    tris = []
    for k in range(radii.size):  # profile entries, not faces: a handful per shape
        s = slice(first[k], first[k] + sizes[k])
        points[s, :2] = 0.0 if is_pole[k] else radii[k] * ring
        points[s, 2] = heights[k]
        if k == 0:
            continue
        lo, hi = first[k - 1], first[k]
        if is_pole[k - 1] and is_pole[k]:
            continue
        if is_pole[k - 1]:  # fan from a lower pole
            tris.append(np.stack([np.full(slices, lo), hi + i1, hi + i], axis=1))
        elif is_pole[k]:  # fan to an upper pole
            tris.append(np.stack([lo + i, lo + i1, np.full(slices, hi)], axis=1))
        else:  # quad strip
            tris.append(np.stack([lo + i, lo + i1, hi + i1], axis=1))
            tris.append(np.stack([lo + i, hi + i1, hi + i], axis=1))
    triangles = np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)
    return points @ _axis_basis(axis), triangles


def _check_dims(**dims: float) -> None:
    for name, value in dims.items():
        if not np.isfinite(value) or value < 0.0:
            raise ValueError(f"{name} must be finite and >= 0, got {value}")


def tessellate_sphere(
    radius: float = 1.0, slices: int = 32, stacks: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """UsdGeom.Sphere: latitude-longitude sphere with a vertex at each pole.

    Parameters
    ----------
    radius : float
    slices : int
        Longitude segments (>= 3).
    stacks : int
        Latitude segments from pole to pole (>= 2).

    Returns
    -------
    points : (2 + (stacks - 1) * slices, 3) float64
    triangles : (2 * slices * (stacks - 1), 3) int64
    """
    _check_dims(radius=radius)
    lat = np.linspace(-0.5 * np.pi, 0.5 * np.pi, stacks + 1)
    radii = radius * np.cos(lat)
    radii[[0, -1]] = 0.0
    return _revolve(radii, radius * np.sin(lat), slices, "Z")


def tessellate_cube(size: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """UsdGeom.Cube: an axis-aligned cube spanning ``±size / 2``.

    Returns
    -------
    points : (8, 3) float64
    triangles : (12, 3) int64
    """
    _check_dims(size=size)
    h = 0.5 * size
    corner = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], dtype=np.float64)
    quads = np.array(
        [
            [0, 2, 3, 1],  # -z
            [4, 5, 7, 6],  # +z
            [0, 1, 5, 4],  # -y
            [2, 6, 7, 3],  # +y
            [0, 4, 6, 2],  # -x
            [1, 3, 7, 5],  # +x
        ]
    )
    tris, _ = triangulate(np.full(6, 4), quads.reshape(-1))
    return corner * h, tris


def tessellate_cylinder(
    radius_bottom: float = 1.0,
    radius_top: float = 1.0,
    height: float = 2.0,
    axis: str = "Z",
    slices: int = 32,
) -> tuple[np.ndarray, np.ndarray]:
    """UsdGeom.Cylinder / Cylinder_1: capped (possibly tapered) cylinder.

    Spans ``±height / 2`` along ``axis``; the caps are fans from a centre vertex.

    Parameters
    ----------
    radius_bottom, radius_top : float
        Radii at ``-height / 2`` and ``+height / 2`` (equal for UsdGeom.Cylinder).
    height : float
    axis : {"X", "Y", "Z"}
    slices : int

    Returns
    -------
    points : (v, 3) float64
    triangles : (t, 3) int64
    """
    _check_dims(radius_bottom=radius_bottom, radius_top=radius_top, height=height)
    h = 0.5 * height
    return _revolve(np.array([0.0, radius_bottom, radius_top, 0.0]), np.array([-h, -h, h, h]), slices, axis)


def tessellate_cone(
    radius: float = 1.0, height: float = 2.0, axis: str = "Z", slices: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """UsdGeom.Cone: base of ``radius`` at ``-height / 2``, apex at ``+height / 2``.

    Returns
    -------
    points : (slices + 2, 3) float64
    triangles : (2 * slices, 3) int64
    """
    _check_dims(radius=radius, height=height)
    h = 0.5 * height
    return _revolve(np.array([0.0, radius, 0.0]), np.array([-h, -h, h]), slices, axis)


def tessellate_capsule(
    radius: float = 0.5,
    height: float = 1.0,
    axis: str = "Z",
    slices: int = 32,
    stacks: int = 16,
    radius_top: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """UsdGeom.Capsule / Capsule_1: a cylinder (or cone frustum) capped by spheres.

    The middle part spans ``±height / 2`` along ``axis`` with radius
    ``radius`` at the bottom and ``radius_top`` at the top. Each end is the
    part of a sphere tangent to that frustum at its rim, as UsdGeomCapsule_1's
    extent defines it: with ``slope = (radius - radius_top) / height`` the
    spheres have radius ``r * sqrt(1 + slope**2)`` and centres
    ``∓height / 2 - slope * r``. With equal radii (UsdGeom.Capsule) these are
    hemispheres of ``radius`` and the capsule is ``height + 2 * radius`` long.

    Parameters
    ----------
    radius : float
        Radius of both ends (Capsule) or of the bottom (Capsule_1 ``radiusBottom``).
    height : float
        Length of the middle part.
    axis : {"X", "Y", "Z"}
    slices : int
    stacks : int
        Each cap gets ``max(stacks // 2, 2)`` latitude segments.
    radius_top : float or None
        Capsule_1 ``radiusTop``; None means ``radius``.

    Returns
    -------
    points : (v, 3) float64
    triangles : (t, 3) int64
    """
    r_bot = float(radius)
    r_top = r_bot if radius_top is None else float(radius_top)
    _check_dims(radius=r_bot, radius_top=r_top, height=height)
    n_cap = max(stacks // 2, 2)
    h = 0.5 * height
    slope = (r_bot - r_top) / height if height > 0.0 else 0.0
    secant = float(np.sqrt(1.0 + slope * slope))
    lat = float(np.arctan(slope))  # latitude of the rims on both spheres
    low = np.linspace(-0.5 * np.pi, lat, n_cap + 1)  # bottom sphere: pole .. rim
    high = np.linspace(lat, 0.5 * np.pi, n_cap + 1)  # top sphere: rim .. pole
    big_bot, big_top = r_bot * secant, r_top * secant
    centre_bot, centre_top = -h - slope * r_bot, h - slope * r_top
    radii = np.concatenate([big_bot * np.cos(low), big_top * np.cos(high)])
    heights = np.concatenate([centre_bot + big_bot * np.sin(low), centre_top + big_top * np.sin(high)])
    radii[[0, -1]] = 0.0
    radii[[n_cap, n_cap + 1]] = r_bot, r_top  # exact rims
    heights[[n_cap, n_cap + 1]] = -h, h
    return _revolve(radii, heights, slices, axis)


def tessellate_plane(
    width: float = 2.0, length: float = 2.0, axis: str = "Z"
) -> tuple[np.ndarray, np.ndarray]:
    """UsdGeom.Plane: a double-sided rectangle through the origin, normal ``+axis``.

    Dimensions follow the schema's extent: ``width`` along x (axis Y or Z) or z
    (axis X); ``length`` along y (axis X or Z) or z (axis Y). The front quad
    winds counter-clockwise around ``+axis``; the back quad is the same four
    vertices reversed and split along the other diagonal, so the result is
    closed (every edge used twice).

    Returns
    -------
    points : (4, 3) float64
    triangles : (4, 3) int64
    """
    _check_dims(width=width, length=length)
    w, ln = 0.5 * width, 0.5 * length
    # (first in-plane axis, second in-plane axis, normal) with first x second == normal
    frames = {"Z": ((0, w), (1, ln), 2), "Y": ((2, ln), (0, w), 1), "X": ((1, ln), (2, w), 0)}
    if axis not in frames:
        raise ValueError(f"axis must be one of {AXES}, got {axis!r}")
    (a, ha), (b, hb), _ = frames[axis]
    points = np.zeros((4, 3))
    points[:, a] = np.array([-1.0, 1.0, 1.0, -1.0]) * ha
    points[:, b] = np.array([-1.0, -1.0, 1.0, 1.0]) * hb
    triangles = np.array([[0, 1, 2], [0, 2, 3], [3, 2, 1], [3, 1, 0]], dtype=np.int64)
    return points, triangles
