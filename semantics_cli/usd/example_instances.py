"""The instancing example: a PointInstancer of N copies of a 1,560-triangle ball (``scenesem example instances``).

What the production-scale measurements run on (``scenesem bench --section
scale``, the instancing tests): ``/World/Balls`` instances
``/World/Balls/Protos/Ball`` (a UV sphere mesh of 30 slices and 27 stacks:
1,560 triangles once triangulated) at N random places, orientations and sizes
inside the camera's view, a grey floor under them, a sun, a dome and a
640x360 camera. The balls fill about 3 % of the box they are scattered in
whatever N (their radius shrinks as N^(-1/3)), so at a million copies most are
a pixel or less across and many block each other.

``nested=True`` builds the same copies as instances of instances: an outer
PointInstancer ``/World/Clusters`` of ``clusters`` copies of a prototype
holding an inner PointInstancer of ``N / clusters`` balls (object paths
``/World/Clusters/instance_i/Cluster/Balls/instance_j/Ball``), which readers
compose into one level.

Everything is deterministic for a seed (the same bytes for the same arguments)
and written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade, Vt

from semantics_cli.errors import SceneError
from semantics_cli.usd.example_writer import check_destination, write_example

#: Slices and stacks of the ball: 2 * 30 * 26 = 1,560 triangles.
BALL_SLICES, BALL_STACKS = 30, 27
#: Triangles of one ball.
BALL_TRIANGLES = 2 * BALL_SLICES * (BALL_STACKS - 1)
#: Half size of the box the balls are scattered in (scene units), its centre, and the filled volume fraction.
_HALF = np.array([16.0, 9.0, 10.0])
_CENTRE = np.array([0.0, 9.0, -30.0])
_FILL = 0.03


def ball_mesh(radius: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A UV sphere of :data:`BALL_SLICES` x :data:`BALL_STACKS` as USD mesh arrays: points, counts, indices
    (quads, and triangles at the poles; counter-clockwise from outside)."""
    theta = np.linspace(0.0, np.pi, BALL_STACKS + 1)[1:-1]  # the rings between the poles
    phi = np.linspace(0.0, 2.0 * np.pi, BALL_SLICES, endpoint=False)
    ring = np.stack([np.sin(theta)[:, None] * np.cos(phi)[None], np.cos(theta)[:, None] * np.ones_like(phi)[None],
                     -np.sin(theta)[:, None] * np.sin(phi)[None]], axis=-1).reshape(-1, 3)
    points = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]]) * radius
    rings = BALL_STACKS - 1
    j = np.arange(BALL_SLICES)
    jn = (j + 1) % BALL_SLICES
    top = np.stack([np.zeros(BALL_SLICES, np.int64), 1 + j, 1 + jn], axis=1)
    r = np.arange(rings - 1)[:, None]
    a, b = 1 + r * BALL_SLICES + j, 1 + r * BALL_SLICES + jn
    quads = np.stack([a, a + BALL_SLICES, b + BALL_SLICES, b], axis=-1).reshape(-1, 4)
    last = points.shape[0] - 1
    bottom = np.stack([np.full(BALL_SLICES, last), 1 + (rings - 1) * BALL_SLICES + jn,
                       1 + (rings - 1) * BALL_SLICES + j], axis=1)
    counts = np.concatenate([np.full(BALL_SLICES, 3), np.full(quads.shape[0], 4), np.full(BALL_SLICES, 3)])
    indices = np.concatenate([top.reshape(-1), quads.reshape(-1), bottom.reshape(-1)])
    return points, counts, indices


def placements(copies: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (n, 3), orientations (n, 4) as (i, j, k, real) and scales (n, 3) of the balls (float32)."""
    rng = np.random.default_rng(seed)
    positions = _CENTRE + rng.uniform(-1.0, 1.0, (copies, 3)) * _HALF
    q = rng.normal(size=(copies, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    radius = (_FILL * float(np.prod(2.0 * _HALF)) / max(copies, 1) / (4.0 / 3.0 * math.pi)) ** (1.0 / 3.0)
    scales = radius * rng.uniform(0.6, 1.4, (copies, 1)) * rng.uniform(0.8, 1.25, (copies, 3))
    return positions.astype(np.float32), q.astype(np.float32), scales.astype(np.float32)


def _instancer(stage: Usd.Stage, path: str, proto: str, positions, orientations, scales) -> UsdGeom.PointInstancer:
    pi = UsdGeom.PointInstancer.Define(stage, path)
    pi.CreatePrototypesRel().SetTargets([Sdf.Path(proto)])
    pi.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(positions.shape[0], dtype=np.int32)))
    pi.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(positions)))
    pi.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(np.ascontiguousarray(orientations, dtype=np.float16)))
    pi.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(scales)))
    return pi


def _ball(stage: Usd.Stage, path: str, material: UsdShade.Material) -> None:
    points, counts, indices = ball_mesh()
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)


def _material(stage: Usd.Stage, path: str, colour) -> UsdShade.Material:
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*colour))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.6)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def compose(stage: Usd.Stage, copies: int, nested: bool = False, clusters: int = 100, seed: int = 0) -> None:
    """Author the instancing example into an empty stage (see the module docstring)."""
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(1)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    UsdGeom.Scope.Define(stage, "/World/Looks")
    ball_look = _material(stage, "/World/Looks/Ball", (0.7, 0.35, 0.2))
    floor_look = _material(stage, "/World/Looks/Floor", (0.5, 0.5, 0.5))
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    s = 80.0
    floor.CreatePointsAttr([(-s, -0.5, -s - 30), (s, -0.5, -s - 30), (s, -0.5, s - 30), (-s, -0.5, s - 30)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    floor.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    UsdShade.MaterialBindingAPI.Apply(floor.GetPrim()).Bind(floor_look)
    positions, orientations, scales = placements(copies, seed)
    if not nested:
        _instancer(stage, "/World/Balls", "/World/Balls/Protos/Ball", positions, orientations, scales)
        _ball(stage, "/World/Balls/Protos/Ball", ball_look)
    else:
        clusters = max(1, min(clusters, copies))
        per = -(-copies // clusters)
        # the outer copies sit on a grid; each holds the same inner instancer of `per` balls around its origin
        g = math.ceil(math.sqrt(clusters))
        cells = np.stack(np.meshgrid(np.arange(g), np.arange(g), indexing="ij"), axis=-1).reshape(-1, 2)[:clusters]
        outer = np.zeros((clusters, 3), dtype=np.float32)
        outer[:, 0] = (cells[:, 0] + 0.5) / g * 2 * _HALF[0] - _HALF[0] + _CENTRE[0]
        outer[:, 1] = _CENTRE[1]
        outer[:, 2] = (cells[:, 1] + 0.5) / g * 2 * _HALF[2] - _HALF[2] + _CENTRE[2]
        inner = (positions[:per] - _CENTRE.astype(np.float32)) / np.array([g, 1.0, g], dtype=np.float32)
        identity = np.tile(np.array([[0, 0, 0, 1]], dtype=np.float32), (clusters, 1))
        _instancer(stage, "/World/Clusters", "/World/Clusters/Protos/Cluster", outer, identity,
                   np.ones((clusters, 3), dtype=np.float32))
        UsdGeom.Xform.Define(stage, "/World/Clusters/Protos/Cluster")
        _instancer(stage, "/World/Clusters/Protos/Cluster/Balls", "/World/Clusters/Protos/Cluster/Balls/Protos/Ball",
                   inner, orientations[:per], scales[:per])
        _ball(stage, "/World/Clusters/Protos/Cluster/Balls/Protos/Ball", ball_look)
    camera = UsdGeom.Camera.Define(stage, "/Camera")
    camera.AddTranslateOp().Set(Gf.Vec3d(0.0, 12.0, 12.0))
    camera.AddRotateXYZOp().Set(Gf.Vec3f(-8.0, 0.0, 0.0))
    camera.CreateFocalLengthAttr(24.0)
    camera.CreateHorizontalApertureAttr(36.0)
    camera.CreateVerticalApertureAttr(20.25)
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.1, 500.0))
    sun = UsdLux.DistantLight.Define(stage, "/Lights/Sun")
    sun.AddRotateXYZOp().Set(Gf.Vec3f(-50.0, 30.0, 0.0))
    sun.CreateIntensityAttr(2.5)
    dome = UsdLux.DomeLight.Define(stage, "/Lights/Sky")
    dome.CreateIntensityAttr(0.4)
    dome.CreateColorAttr(Gf.Vec3f(0.6, 0.7, 1.0))
    UsdGeom.Scope.Define(stage, "/Render")
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(640, 360))
    settings.CreateCameraRel().SetTargets([camera.GetPath()])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")


def build_instances(path: str | Path, copies: int = 10_000, nested: bool = False, seed: int = 0) -> None:
    """Write the instancing example with ``copies`` balls to ``path`` (``.usda``, ``.usdc`` or ``.usd``), atomically.

    Raises
    ------
    SceneError
        A bad suffix or copy count, or the file cannot be written.
    """
    check_destination(path)
    if copies < 1:
        raise SceneError(f"--copies must be at least 1, got {copies}")
    write_example(path, "instances", lambda stage: compose(stage, copies, nested, seed=seed))
