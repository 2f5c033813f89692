"""Frames built in numpy (no USD): fixtures for tests and the render benchmark.

``table_frame`` approximates the paper's ~10k-triangle "table": a floor, a
table top on 12 legs, three rings, a glass half-dome (a closed shell) and a
glass centre sphere, lit by a distant light and a sphere light; objects
``ring_*`` spin with ``time`` (they are ``dynamic``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene, Light, Material


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: vertices (v, 3) float64, triangles (t, 3) int64, normals (v, 3) float64 or None."""

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray | None = None

    def transformed(self, matrix: np.ndarray) -> Mesh:
        """The mesh under a 4x4 column-vector transform (normals by the inverse transpose)."""
        v = self.vertices @ matrix[:3, :3].T + matrix[:3, 3]
        n = None
        if self.normals is not None:
            n = self.normals @ np.linalg.inv(matrix[:3, :3])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
        tris = self.triangles if np.linalg.det(matrix[:3, :3]) > 0 else self.triangles[:, ::-1]
        return Mesh(v, tris, n)


def _grid_triangles(rows: int, cols: int, wrap_cols: bool = False) -> np.ndarray:
    """Triangles of a (rows+1) x (cols+1) vertex grid (cols wrap when ``wrap_cols``)."""
    ncol = cols if wrap_cols else cols + 1
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    a = r * ncol + c
    b = (r + 1) * ncol + c
    cn = (c + 1) % ncol if wrap_cols else c + 1
    a2 = r * ncol + cn
    b2 = (r + 1) * ncol + cn
    t1 = np.stack([a, b, b2], axis=-1).reshape(-1, 3)
    t2 = np.stack([a, b2, a2], axis=-1).reshape(-1, 3)
    return np.concatenate([t1, t2]).astype(np.int64)


def uv_sphere(radius: float = 1.0, rings: int = 24, segments: int = 48, theta_max: float = np.pi) -> Mesh:
    """A UV sphere (or a cap up to polar angle ``theta_max``) about the origin, +Z pole, outward normals."""
    theta = np.linspace(0.0, theta_max, rings + 1)
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    n = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    tris = _grid_triangles(rings, segments, wrap_cols=True)
    # drop degenerate triangles at the poles
    v = n * radius
    area = np.linalg.norm(np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]]), axis=1)
    tris = tris[area > 1e-12 * radius * radius]
    return Mesh(v, tris, n.copy())


def torus(major: float = 1.0, minor: float = 0.1, rings: int = 48, segments: int = 16) -> Mesh:
    """A torus about the Z axis."""
    u = np.linspace(0.0, 2.0 * np.pi, rings, endpoint=False)
    w = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    uu, ww = np.meshgrid(u, w, indexing="ij")
    centre = np.stack([np.cos(uu), np.sin(uu), np.zeros_like(uu)], axis=-1) * major
    normal = np.stack([np.cos(ww) * np.cos(uu), np.cos(ww) * np.sin(uu), np.sin(ww)], axis=-1)
    v = (centre + minor * normal).reshape(-1, 3)
    # wrap both directions
    r, c = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = r * segments + c
    b = ((r + 1) % rings) * segments + c
    a2 = r * segments + (c + 1) % segments
    b2 = ((r + 1) % rings) * segments + (c + 1) % segments
    tris = np.concatenate([np.stack([a, b, b2], -1).reshape(-1, 3), np.stack([a, b2, a2], -1).reshape(-1, 3)])
    return Mesh(v, tris.astype(np.int64), normal.reshape(-1, 3).copy())


def quad(size_x: float = 1.0, size_y: float = 1.0, divisions: int = 1) -> Mesh:
    """A rectangle in the XY plane centred at the origin, normal +Z."""
    x = np.linspace(-0.5 * size_x, 0.5 * size_x, divisions + 1)
    y = np.linspace(-0.5 * size_y, 0.5 * size_y, divisions + 1)
    yy, xx = np.meshgrid(y, x, indexing="ij")
    v = np.stack([xx, yy, np.zeros_like(xx)], axis=-1).reshape(-1, 3)
    tris = _grid_triangles(divisions, divisions)[:, ::-1]  # counter-clockwise seen from +Z
    return Mesh(v, np.ascontiguousarray(tris), np.tile([0.0, 0.0, 1.0], (v.shape[0], 1)))


def box(size: Sequence[float] = (1.0, 1.0, 1.0)) -> Mesh:
    """An axis-aligned box centred at the origin, outward faces (no shared normals)."""
    sx, sy, sz = (0.5 * float(s) for s in size)
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            m = np.eye(4)
            # rotate +Z onto sign * axis
            target = np.zeros(3)
            target[axis] = sign
            z = np.array([0.0, 0.0, 1.0])
            if np.allclose(target, z):
                r = np.eye(3)
            elif np.allclose(target, -z):
                r = np.diag([1.0, -1.0, -1.0])
            else:
                k = np.cross(z, target)
                kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
                r = np.eye(3) + kx + kx @ kx  # rotation by 90 degrees about k
            m[:3, :3] = r
            m[:3, 3] = target * 0.5
            faces.append(quad(1.0, 1.0).transformed(m))
    v = np.concatenate([f.vertices for f in faces]) * np.array([2 * sx, 2 * sy, 2 * sz])
    offs = np.cumsum([0] + [f.vertices.shape[0] for f in faces[:-1]])
    t = np.concatenate([f.triangles + o for f, o in zip(faces, offs, strict=True)])
    return Mesh(v, t, None)


def translate(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def scale(s: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] *= s
    return m


def rotate_z(angle: float) -> np.ndarray:
    m = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    m[:2, :2] = [[c, -s], [s, c]]
    return m


def rotate_x(angle: float) -> np.ndarray:
    m = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    m[1:3, 1:3] = [[c, -s], [s, c]]
    return m


def frame_from_meshes(
    meshes: Sequence[Mesh],
    paths: Sequence[str] | None = None,
    materials: Sequence[Material] = (),
    material_index: Sequence[int] | None = None,
    lights: Sequence[Light] = (),
    dynamic: Sequence[bool] | None = None,
    time: float = 0.0,
) -> FrameScene:
    """One object per mesh, concatenated into a FrameScene."""
    k = len(meshes)
    paths = tuple(paths) if paths is not None else tuple(f"/obj{i}" for i in range(k))
    vs, ts, ns, obj = [], [], [], []
    offset = 0
    bounds = np.full((k, 2, 3), np.nan)
    with_normals = all(m.normals is not None for m in meshes)
    for i, m in enumerate(meshes):  # loop over objects
        vs.append(m.vertices)
        ts.append(m.triangles + offset)
        if with_normals:
            ns.append(m.normals)
        obj.append(np.full(m.triangles.shape[0], i, dtype=np.int32))
        offset += m.vertices.shape[0]
        if m.triangles.shape[0]:
            pts = m.vertices[m.triangles.ravel()]
            bounds[i] = pts.min(axis=0), pts.max(axis=0)
    return FrameScene(
        time=time,
        paths=paths,
        anchors=paths,
        vertices=np.concatenate(vs) if vs else np.zeros((0, 3)),
        triangles=np.concatenate(ts) if ts else np.zeros((0, 3), dtype=np.int64),
        tri_object=np.concatenate(obj) if obj else np.zeros(0, dtype=np.int32),
        world_from_object=np.tile(np.eye(4), (k, 1, 1)),
        bounds=bounds,
        present=np.array([m.triangles.shape[0] > 0 for m in meshes], dtype=bool),
        material_index=np.asarray(material_index if material_index is not None else [-1] * k, dtype=np.int32),
        normals=np.concatenate(ns) if with_normals and ns else None,
        materials=tuple(materials),
        labels=tuple(() for _ in range(k)),
        lights=tuple(lights),
        dynamic=np.asarray(dynamic, dtype=bool) if dynamic is not None else np.zeros(k, dtype=bool),
    )


def look_at_camera(
    eye: Sequence[float],
    target: Sequence[float],
    up: Sequence[float] = (0.0, 0.0, 1.0),
    width: int = 64,
    height: int = 48,
    vertical_fov_deg: float = 40.0,
    near: float = 0.01,
    far: float = 1000.0,
    orthographic_height: float | None = None,
) -> Camera:
    """A camera at ``eye`` looking at ``target`` (perspective, or orthographic of window height given)."""
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, -forward, eye
    aspect = width / height
    if orthographic_height is not None:
        va = orthographic_height / 0.1
        return Camera("", m, "orthographic", 50.0, va * aspect, va, 0.0, 0.0, near, far, width, height)
    focal = 50.0
    va = 2.0 * focal * np.tan(np.radians(vertical_fov_deg) / 2.0)
    return Camera("", m, "perspective", focal, va * aspect, va, 0.0, 0.0, near, far, width, height)


GLASS_CLEAR = Material(path="/mtl/glass_clear", opacity=0.0, ior=1.5)
GLASS_DOME = Material(path="/mtl/glass_dome", opacity=0.1, ior=1.5, roughness=0.0)


def table_frame(time: float = 0.0, detail: int = 1) -> FrameScene:
    """The benchmark "table" (about 10k triangles at ``detail=1``), see the module docstring."""
    materials = (
        Material(path="/mtl/floor", diffuse_color=(0.5, 0.5, 0.5), roughness=0.8),
        Material(path="/mtl/wood", diffuse_color=(0.55, 0.35, 0.2), roughness=0.4),
        Material(path="/mtl/metal", diffuse_color=(0.9, 0.8, 0.6), metallic=1.0, roughness=0.3),
        GLASS_CLEAR,
        GLASS_DOME,
    )
    meshes, paths, mats, dyn = [], [], [], []
    meshes.append(quad(20.0, 20.0, 4).transformed(np.eye(4)))
    paths.append("/World/floor")
    mats.append(0)
    dyn.append(False)
    meshes.append(box((3.0, 3.0, 0.1)).transformed(translate(0, 0, 1.0)))
    paths.append("/World/table/top")
    mats.append(1)
    dyn.append(False)
    for i in range(12):  # loop over legs (objects)
        a = 2 * np.pi * i / 12
        leg = box((0.08, 0.08, 0.95)).transformed(translate(1.3 * np.cos(a), 1.3 * np.sin(a), 0.475))
        meshes.append(leg)
        paths.append(f"/World/table/leg_{i:02d}")
        mats.append(1)
        dyn.append(False)
    for i, (r, h) in enumerate(((1.0, 1.1), (0.8, 1.15), (0.6, 1.2))):
        ring = torus(r, 0.03, 48 * detail, 12).transformed(translate(0, 0, h) @ rotate_z(time * 0.05 * (i + 1)))
        meshes.append(ring)
        paths.append(f"/World/ring_{i}")
        mats.append(2)
        dyn.append(True)
    outer = uv_sphere(0.9, 18 * detail, 56 * detail, theta_max=np.pi / 2)
    inner = uv_sphere(0.85, 18 * detail, 56 * detail, theta_max=np.pi / 2)
    inner = Mesh(inner.vertices, inner.triangles[:, ::-1].copy(), -inner.normals)
    rim = torus(0.875, 0.025, 56 * detail, 8)
    dome_parts = [outer, inner, rim]
    offs = np.cumsum([0] + [p.vertices.shape[0] for p in dome_parts[:-1]])
    dome = Mesh(
        np.concatenate([p.vertices for p in dome_parts]),
        np.concatenate([p.triangles + o for p, o in zip(dome_parts, offs, strict=True)]),
        np.concatenate([p.normals for p in dome_parts]),
    ).transformed(translate(0, 0, 1.05))
    meshes.append(dome)
    paths.append("/World/glass_dome")
    mats.append(4)
    dyn.append(False)
    meshes.append(uv_sphere(0.3, 20 * detail, 40 * detail).transformed(translate(0, 0, 1.35)))
    paths.append("/World/centre_sphere")
    mats.append(3)
    dyn.append(False)
    sun = np.eye(4)
    sun[:3, :3] = (rotate_z(0.6) @ rotate_x(0.7))[:3, :3]
    lights = (
        Light(path="/World/sun", kind="distant", world_from_light=sun, radiance=(3.0, 2.9, 2.7), angle=0.53, normalize=True),
        Light(
            path="/World/bulb", kind="sphere", world_from_light=translate(-2.0, 1.5, 3.0),
            radiance=(40.0, 38.0, 35.0), radius=0.25,
        ),
    )
    # normals for boxes: face normals splatted are not needed (flat faces): give per-vertex face normals
    fixed = []
    for m in meshes:
        if m.normals is None:
            fixed.append(_flat(m))
        else:
            fixed.append(m)
    return frame_from_meshes(fixed, paths, materials, mats, lights, dyn, time)


def _flat(m: Mesh) -> Mesh:
    """Unshared vertices with face normals (flat shading)."""
    pts = m.vertices[m.triangles].reshape(-1, 3)
    n = np.cross(pts[1::3] - pts[0::3], pts[2::3] - pts[0::3])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return Mesh(pts, np.arange(pts.shape[0]).reshape(-1, 3), np.repeat(n, 3, axis=0))


def table_camera(width: int = 640, height: int = 360) -> Camera:
    """The benchmark camera looking at the table."""
    return look_at_camera((4.2, -3.4, 2.8), (0.0, 0.0, 1.1), width=width, height=height, vertical_fov_deg=35.0)
