"""The bundled example scene: a USD remake of the paper's animated glass "Table".

The paper (section III) modelled three concentric table rings (flattened
cylinders with an extruded rim and a raised inside), a glass half-dome on the
outer table, a centre sphere resting inside, 12 cylinder legs and cylinder
hinges joining the tables, animated over 120 looping frames by 5 controls.
:func:`build_table` writes an equivalent stage; ``scenesem example table``
calls it through :data:`EXAMPLES`, and ``scenesem example table-orbit`` writes
the same table seen by a camera that circles it once per loop.

Units are centimetres (``metersPerUnit = 0.01``), Y is up, the floor is the
plane y = 0 and the table is 164 cm wide. Every part is a triangle ``Mesh``
with vertex normals, an extent, ``subdivisionScheme = "none"``, a bound
``UsdPreviewSurface`` material and a ``SemanticsLabelsAPI:class`` label.

Hierarchy (``*`` = animated control Xform; everything else has constant
transforms)::

    /Table                         defaultPrim
        Looks/                     materials (glass except floor and centre sphere)
        Floor                      static
        OuterTable/
            OuterRing              static
            Legs/Leg_00 .. Leg_11  static
            HingeOM_PosX, _NegX    static: pins joining the outer and middle tables
            DomeOrbitControl*      rotateY: carries the dome round the outer table
                DomeHinge          pin the dome's lid turns on
                DomeLidControl*    rotateZ about the pin: the dome tips open
                    Dome
            MiddleControl*         rotateX about the HingeOM axis
                MiddleRing
                HingeMI_PosZ, _NegZ  pins joining the middle and inner tables
                InnerControl*      rotateZ about the HingeMI axis
                    InnerRing
                    SphereControl* translate + rotateY: the sphere hops in its cradle
                        CentreSphere
    /Camera, /Lights/Sun, /Lights/Fill, /Render/Settings

The controls are sampled once per frame over frames 0..121 with periodic
functions of period 120 frames, so frame 121 repeats frame 1 and frame 0
repeats frame 120: the 1..120 range loops and motion blur at either end has
samples to interpolate. Geometry is generated with numpy (no Python loops over
vertices or faces) and rounded before it is authored, so a rebuild reproduces
the same bytes; :func:`build_table` writes it through the one atomic writer.

This module is about 600 lines because it is the whole description of one
scene: the shape generators, the layout constants, the materials and the
animation refer to each other's dimensions, and split they would scatter one
table's measurements over several files. How an example reaches disk (the
destination's checks, the atomic export) is :mod:`semantics_cli.usd.example_writer`,
shared with :mod:`semantics_cli.usd.example_dome`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdSemantics, UsdShade, Vt

from semantics_cli.usd.example_subdiv import build_subdiv
from semantics_cli.usd.example_writer import write_example

#: Semantic taxonomy used for the part labels (``semantics:labels:class``).
LABEL_TAXONOMY = "class"

#: First and last rendered frame; the animation loops with this period.
START_FRAME, END_FRAME = 1, 120
LOOP_FRAMES = END_FRAME - START_FRAME + 1
FPS = 24.0

#: Height of the outer table's mid-plane (the hinge axes) above the floor.
TABLE_HEIGHT = 72.0

_POINT_DECIMALS = 4  # 1 micrometre: far below visible, kills last-ulp libm noise
_NORMAL_DECIMALS = 6
_ANIM_DECIMALS = 5


# ----------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class _Mesh:
    """A triangle mesh in numpy form.

    Attributes
    ----------
    points : (n, 3) float64
    normals : (n, 3) float64
        Unit outward vertex normals.
    faces : (m, 3) int32
        Counter-clockwise (right-handed) seen from outside.
    """

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class _Profile:
    """Half cross-section of a solid of revolution about the Y axis.

    Attributes
    ----------
    vertices : (k, 4) float64
        Rows ``(r, y, n_r, n_y)``: radius, height and the unit outward normal
        in the (r, y) half-plane.
    bands : (b, 2) int64
        Pairs of vertex rows joined by a band of quads; each pair runs
        counter-clockwise round the cross-section (interior on the left).
    """

    vertices: np.ndarray
    bands: np.ndarray


def _creased(polyline: np.ndarray, closed: bool) -> _Profile:
    """Profile of straight edges, each with its own flat normal (hard creases).

    Parameters
    ----------
    polyline : (k, 2) float64
        ``(r, y)`` corners, counter-clockwise round the cross-section.
    closed : bool
        Whether the last corner joins the first.
    """
    a = polyline if closed else polyline[:-1]
    b = np.roll(polyline, -1, axis=0) if closed else polyline[1:]
    d = b - a
    n = np.stack([d[:, 1], -d[:, 0]], axis=1) / np.linalg.norm(d, axis=1)[:, None]
    ends = np.stack([a, b], axis=1)  # (e, 2, 2)
    vertices = np.concatenate([ends, np.repeat(n[:, None, :], 2, axis=1)], axis=2).reshape(-1, 4)
    bands = np.arange(2 * len(a)).reshape(-1, 2)
    return _Profile(vertices, bands)


def _arc(radius: float, theta0: float, theta1: float, segments: int) -> _Profile:
    """Smooth circular arc ``(r, y) = radius (cos t, sin t)`` for t from theta0 to theta1 (radians)."""
    t = np.linspace(theta0, theta1, segments + 1)
    c, s = np.cos(t), np.sin(t)
    c = np.where(np.abs(c) < 1e-12, 0.0, c)  # exact poles: cos(pi / 2) is 6e-17, not 0
    vertices = np.stack([radius * c, radius * s, c, s], axis=1)
    bands = np.stack([np.arange(segments), np.arange(1, segments + 1)], axis=1)
    return _Profile(vertices, bands)


def _join(*profiles: _Profile) -> _Profile:
    """Concatenate profiles into one (the bands keep pointing at their own vertices)."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in profiles[:-1]])
    return _Profile(
        np.concatenate([p.vertices for p in profiles]),
        np.concatenate([p.bands + o for p, o in zip(profiles, offsets, strict=True)]),
    )


def _lathe(profile: _Profile, around: int) -> _Mesh:
    """Revolve a profile about +Y into a closed triangle mesh.

    Vertex ``k * around + i`` is profile vertex ``k`` at angle ``2 pi i / around``
    (x = r cos, z = r sin). Each band gives two triangles per angular step; the
    degenerate one beside a vertex on the axis (r = 0) is dropped, so poles and
    cap centres become fans.

    Parameters
    ----------
    profile : _Profile
        Cross-section; see :class:`_Profile`.
    around : int
        Angular segments.

    Returns
    -------
    _Mesh
        ``len(profile.vertices) * around`` vertices, at most ``2 * around`` triangles per band.
    """
    phi = 2.0 * np.pi * np.arange(around) / around
    cos, sin = np.cos(phi)[None, :], np.sin(phi)[None, :]
    r, y, nr, ny = (profile.vertices[:, j, None] for j in range(4))
    points = np.stack([r * cos, np.broadcast_to(y, (len(r), around)), r * sin], axis=-1)
    normals = np.stack([nr * cos, np.broadcast_to(ny, (len(r), around)), nr * sin], axis=-1)
    i = np.arange(around)[None, :]
    j = (i + 1) % around
    a = profile.bands[:, 0, None] * around
    b = profile.bands[:, 1, None] * around
    quads = np.stack(
        [np.stack([a + i, b + i, b + j], axis=-1), np.stack([a + i, b + j, a + j], axis=-1)], axis=2
    )  # (bands, around, 2, 3)
    on_axis = profile.vertices[:, 0] <= 0.0
    keep = np.stack([~on_axis[profile.bands[:, 1]], ~on_axis[profile.bands[:, 0]]], axis=1)  # (bands, 2)
    keep = np.broadcast_to(keep[:, None, :], quads.shape[:3])
    faces = quads[keep]
    # one vertex per pole / cap centre instead of `around` coincident copies
    row = faces // around
    faces = np.where(on_axis[row], row * around, faces)
    used = np.zeros(len(r) * around, dtype=bool)
    used[faces] = True
    new_index = np.cumsum(used) - 1
    return _Mesh(points.reshape(-1, 3)[used], normals.reshape(-1, 3)[used], new_index[faces].astype(np.int32))


def _placed(mesh: _Mesh, rotation: np.ndarray, translation: tuple[float, float, float]) -> _Mesh:
    """Rigidly move a mesh: ``p' = rotation @ p + translation`` (rotation (3, 3) float64, det +1)."""
    return _Mesh(mesh.points @ rotation.T + np.asarray(translation), mesh.normals @ rotation.T, mesh.faces)


_IDENTITY = np.eye(3)
_Y_TO_X = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
_Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class _RingSpec:
    """A table ring: flattened cylinder with a hole, an extruded outer rim and a raised inside.

    All lengths in cm; the ring's mid-plane is its local y = 0.
    """

    r_in: float
    r_out: float
    half_thickness: float
    rim_height: float
    rim_width: float
    raise_height: float
    raise_width: float
    around: int

    @property
    def plateau_y(self) -> float:
        """Height of the flat top between the raised inside and the rim."""
        return self.half_thickness

    @property
    def inside_y(self) -> float:
        """Height of the raised inside (top of the hole's edge)."""
        return self.half_thickness + self.raise_height


_OUTER = _RingSpec(55.0, 82.0, 1.75, 2.5, 4.0, 1.0, 3.0, around=160)
_MIDDLE = _RingSpec(33.0, 53.0, 1.5, 2.0, 3.0, 1.0, 3.0, around=112)
_INNER = _RingSpec(12.0, 31.0, 1.25, 1.5, 2.5, 0.75, 2.5, around=80)


def _ring(spec: _RingSpec) -> _Mesh:
    """Lathe one table ring (8 creased bands, ``16 * around`` triangles)."""
    h, top = spec.half_thickness, spec.plateau_y
    rim_in = spec.r_out - spec.rim_width
    bevel = spec.r_in + spec.raise_width
    corners = np.array(
        [
            [spec.r_in, -h],  # bottom
            [spec.r_out, -h],  # outer wall
            [spec.r_out, top + spec.rim_height],  # rim top
            [rim_in, top + spec.rim_height],  # rim's inner wall
            [rim_in, top],  # plateau
            [bevel + 0.5 * spec.raise_width, top],  # bevel up to the raised inside
            [bevel, spec.inside_y],  # raised inside
            [spec.r_in, spec.inside_y],  # inner wall, back down to the bottom
        ]
    )
    return _lathe(_creased(corners, closed=True), spec.around)


def _cylinder(radius: float, length: float, around: int = 16) -> _Mesh:
    """Closed cylinder along +Y centred on the origin (``4 * around`` triangles)."""
    half = 0.5 * length
    corners = np.array([[0.0, -half], [radius, -half], [radius, half], [0.0, half]])
    return _lathe(_creased(corners, closed=False), around)


def _sphere(radius: float, rings: int = 24, around: int = 48) -> _Mesh:
    """UV sphere about the origin (``2 * around * (rings - 1)`` triangles)."""
    return _lathe(_arc(radius, -0.5 * np.pi, 0.5 * np.pi, rings), around)


def _half_dome(radius: float, rings: int = 12, around: int = 48) -> _Mesh:
    """Solid hemisphere standing on its flat base at y = 0 (``2 * around * rings`` triangles)."""
    base = _creased(np.array([[0.0, 0.0], [radius, 0.0]]), closed=False)
    return _lathe(_join(base, _arc(radius, 0.0, 0.5 * np.pi, rings)), around)


def _floor(half_size: float) -> _Mesh:
    """Square in the plane y = 0 facing +Y (2 triangles)."""
    s = half_size
    points = np.array([[-s, 0.0, -s], [-s, 0.0, s], [s, 0.0, s], [s, 0.0, -s]])
    normals = np.tile([0.0, 1.0, 0.0], (4, 1))
    return _Mesh(points, normals, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32))


# --------------------------------------------------------------------------- scene layout
_LEG_COUNT = 12
_LEG_RADIUS = 2.0
_LEG_RING_RADIUS = 0.5 * (_OUTER.r_in + _OUTER.raise_width + _OUTER.r_out - _OUTER.rim_width)
_LEG_EMBED = 0.5  # legs reach this far into the ring and into the floor

_HINGE_OM = (_MIDDLE.r_out - 1.0, _OUTER.r_in + 1.0, 1.0)  # (from r, to r, radius)
_HINGE_MI = (_INNER.r_out - 1.0, _MIDDLE.r_in + 1.0, 0.9)

_SPHERE_RADIUS = 14.0
_GAP = 0.05  # clearance between parts resting on each other
_SPHERE_REST_Y = _INNER.inside_y + float(np.sqrt(_SPHERE_RADIUS**2 - _INNER.r_in**2)) + _GAP
_SPHERE_HOP = 5.0  # cm

_DOME_RADIUS = 7.5
_DOME_CENTRE_R = 67.5
_DOME_PIN_RADIUS = 0.8
_DOME_PIN_LENGTH = 12.0
_DOME_BASE_Y = _OUTER.plateau_y + _GAP  # in the outer table's mid-plane frame
_DOME_PIVOT = (_DOME_CENTRE_R + _DOME_RADIUS + _DOME_PIN_RADIUS, _DOME_BASE_Y + _DOME_PIN_RADIUS, 0.0)
_DOME_OPEN_DEG = 30.0

_FLOOR_HALF_SIZE = 2500.0

_CAMERA_TARGET = (0.0, 34.0, 0.0)
_CAMERA_PITCH_DEG = 26.0  # looking down
_CAMERA_YAW_DEG = 35.0
_CAMERA_DISTANCE = 310.0
_CAMERA_CLIPPING = (1.0, 5000.0)


@dataclass(frozen=True)
class _Look:
    """Constant UsdPreviewSurface inputs of one material."""

    name: str
    diffuse: tuple[float, float, float]
    opacity: float
    ior: float
    roughness: float
    metallic: float = 0.0


_LOOKS = (
    _Look("FloorMat", (0.55, 0.53, 0.5), 1.0, 1.5, 0.8),
    _Look("CentreSphereMat", (0.8, 0.18, 0.1), 1.0, 1.5, 0.35),
    _Look("OuterRingGlass", (0.75, 0.9, 1.0), 0.08, 1.45, 0.0),
    _Look("MiddleRingGlass", (0.8, 1.0, 0.85), 0.06, 1.52, 0.0),
    _Look("InnerRingGlass", (1.0, 0.9, 0.7), 0.05, 1.6, 0.0),
    _Look("DomeGlass", (0.95, 0.95, 1.0), 0.0, 1.8, 0.0),
    _Look("LegGlass", (0.85, 0.95, 0.95), 0.1, 1.33, 0.0),
    _Look("HingeGlass", (0.9, 0.85, 1.0), 0.1, 1.7, 0.0),
)


def _loop_phase() -> tuple[np.ndarray, np.ndarray]:
    """Frames 0..121 (float64) and their loop phase ``u = (frame - 1) / 120``."""
    frames = np.arange(START_FRAME - 1, END_FRAME + 2, dtype=np.float64)
    return frames, (frames - START_FRAME) / LOOP_FRAMES


def _rounded(values: np.ndarray, decimals: int) -> np.ndarray:
    """Round, then clear negative zeros (so the text never says -0)."""
    return np.round(values, decimals) + 0.0


# ---------------------------------------------------------------------------- authoring
def _author_mesh(
    stage: Usd.Stage, path: str, mesh: _Mesh, material: UsdShade.Material, label: str
) -> UsdGeom.Mesh:
    """Define a triangle Mesh prim with normals, extent, material binding and a class label."""
    points = _rounded(mesh.points, _POINT_DECIMALS).astype(np.float32)
    normals = _rounded(mesh.normals, _NORMAL_DECIMALS).astype(np.float32)
    prim = UsdGeom.Mesh.Define(stage, path)
    prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    prim.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh.faces), 3, dtype=np.int32)))
    prim.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.faces.reshape(-1).astype(np.int32)))
    prim.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
    prim.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(normals))
    prim.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    prim.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)])))
    UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(material)
    UsdSemantics.LabelsAPI.Apply(prim.GetPrim(), LABEL_TAXONOMY).CreateLabelsAttr(Vt.TokenArray([label]))
    return prim


def _author_look(stage: Usd.Stage, root: str, look: _Look) -> UsdShade.Material:
    """Define a Material with one UsdPreviewSurface shader of constant inputs."""
    material = UsdShade.Material.Define(stage, f"{root}/{look.name}")
    shader = UsdShade.Shader.Define(stage, f"{root}/{look.name}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    inputs = (
        ("diffuseColor", Sdf.ValueTypeNames.Color3f, Gf.Vec3f(*look.diffuse)),
        ("opacity", Sdf.ValueTypeNames.Float, look.opacity),
        ("ior", Sdf.ValueTypeNames.Float, look.ior),
        ("roughness", Sdf.ValueTypeNames.Float, look.roughness),
        ("metallic", Sdf.ValueTypeNames.Float, look.metallic),
    )
    for name, type_name, value in inputs:
        shader.CreateInput(name, type_name).Set(value)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def _set_samples(
    op: UsdGeom.XformOp, frames: np.ndarray, values: np.ndarray, make: Callable[[object], object]
) -> None:
    """Author one time sample per frame.

    Parameters
    ----------
    op : UsdGeom.XformOp
    frames : (f,) float64
        Time codes.
    values : (f,) or (f, 3) float64
        Op values, rounded before authoring so rebuilds are byte-identical.
    make : callable
        Builds the op's value type from one row (``float``, ``Gf.Vec3d``...).
    """
    values = _rounded(values, _ANIM_DECIMALS)
    for frame, value in zip(frames.tolist(), values.tolist(), strict=True):
        op.Set(make(value), Usd.TimeCode(frame))


def _control(stage: Usd.Stage, path: str, pivot: tuple[float, float, float] | None) -> UsdGeom.Xform:
    """An Xform whose optional constant translate puts its origin at a joint's pivot."""
    xform = UsdGeom.Xform.Define(stage, path)
    if pivot is not None:
        xform.AddTranslateOp().Set(Gf.Vec3d(*_rounded(np.asarray(pivot), _POINT_DECIMALS).tolist()))
    return xform


def _author_geometry(stage: Usd.Stage, looks: dict[str, UsdShade.Material]) -> None:
    """Parts, controls and their animation under /Table."""
    frames, u = _loop_phase()
    two_pi = 2.0 * np.pi
    _author_mesh(stage, "/Table/Floor", _floor(_FLOOR_HALF_SIZE), looks["FloorMat"], "floor")
    table = "/Table/OuterTable"
    UsdGeom.Xform.Define(stage, table)
    mid_plane = (0.0, TABLE_HEIGHT, 0.0)
    _author_mesh(
        stage,
        f"{table}/OuterRing",
        _placed(_ring(_OUTER), _IDENTITY, mid_plane),
        looks["OuterRingGlass"],
        "ring",
    )

    # 12 legs from the floor into the outer ring's underside
    UsdGeom.Xform.Define(stage, f"{table}/Legs")
    leg_top = TABLE_HEIGHT - _OUTER.half_thickness + _LEG_EMBED
    leg = _cylinder(_LEG_RADIUS, leg_top + _LEG_EMBED)  # sunk into the floor: no coplanar faces
    angles = np.deg2rad(15.0 + 30.0 * np.arange(_LEG_COUNT))
    feet = _LEG_RING_RADIUS * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for k, (x, z) in enumerate(feet.tolist()):
        leg_k = _placed(leg, _IDENTITY, (x, 0.5 * (leg_top - _LEG_EMBED), z))
        _author_mesh(stage, f"{table}/Legs/Leg_{k:02d}", leg_k, looks["LegGlass"], "leg")

    # pins on the X axis joining the outer and middle tables (static)
    r0, r1, radius = _HINGE_OM
    pin = _cylinder(radius, r1 - r0)
    for side, sign in (("PosX", 1.0), ("NegX", -1.0)):
        centre = (sign * 0.5 * (r0 + r1), TABLE_HEIGHT, 0.0)
        _author_mesh(
            stage, f"{table}/HingeOM_{side}", _placed(pin, _Y_TO_X, centre), looks["HingeGlass"], "hinge"
        )

    # the half-dome travels round the outer table and tips open about its pin
    orbit = _control(stage, f"{table}/DomeOrbitControl", mid_plane)
    _set_samples(orbit.AddRotateYOp(), frames, -360.0 * u, float)
    dome_pin = _placed(_cylinder(_DOME_PIN_RADIUS, _DOME_PIN_LENGTH), _Y_TO_Z, _DOME_PIVOT)
    _author_mesh(stage, f"{table}/DomeOrbitControl/DomeHinge", dome_pin, looks["HingeGlass"], "hinge")
    lid = _control(stage, f"{table}/DomeOrbitControl/DomeLidControl", _DOME_PIVOT)
    opening = -_DOME_OPEN_DEG * 0.5 * (1.0 - np.cos(two_pi * 2.0 * u))  # negative: the inner side lifts
    _set_samples(lid.AddRotateZOp(), frames, opening, float)
    dome = _author_mesh(
        stage,
        f"{table}/DomeOrbitControl/DomeLidControl/Dome",
        _half_dome(_DOME_RADIUS),
        looks["DomeGlass"],
        "dome",
    )
    offset = np.array([_DOME_CENTRE_R - _DOME_PIVOT[0], _DOME_BASE_Y - _DOME_PIVOT[1], 0.0])
    dome.AddTranslateOp().Set(Gf.Vec3d(*_rounded(offset, _POINT_DECIMALS).tolist()))

    # gimbal: middle table pitches on the X pins, inner table rolls on the Z pins
    middle_path = f"{table}/MiddleControl"
    middle = _control(stage, middle_path, mid_plane)
    _set_samples(middle.AddRotateXOp(), frames, 18.0 * np.sin(two_pi * u), float)
    _author_mesh(stage, f"{middle_path}/MiddleRing", _ring(_MIDDLE), looks["MiddleRingGlass"], "ring")
    r0, r1, radius = _HINGE_MI
    pin = _cylinder(radius, r1 - r0)
    for side, sign in (("PosZ", 1.0), ("NegZ", -1.0)):
        centre = (0.0, 0.0, sign * 0.5 * (r0 + r1))
        _author_mesh(
            stage,
            f"{middle_path}/HingeMI_{side}",
            _placed(pin, _Y_TO_Z, centre),
            looks["HingeGlass"],
            "hinge",
        )

    inner_path = f"{middle_path}/InnerControl"
    inner = _control(stage, inner_path, None)
    _set_samples(inner.AddRotateZOp(), frames, 24.0 * np.sin(two_pi * 2.0 * u + np.pi / 3.0), float)
    _author_mesh(stage, f"{inner_path}/InnerRing", _ring(_INNER), looks["InnerRingGlass"], "ring")

    # the centre sphere rests on the inner ring's hole and hops three times a loop
    sphere = UsdGeom.Xform.Define(stage, f"{inner_path}/SphereControl")
    hop = _SPHERE_REST_Y + _SPHERE_HOP * 0.5 * (1.0 - np.cos(two_pi * 3.0 * u))
    translate = np.stack([np.zeros_like(hop), hop, np.zeros_like(hop)], axis=1)
    _set_samples(sphere.AddTranslateOp(), frames, translate, lambda v: Gf.Vec3d(*v))
    _set_samples(sphere.AddRotateYOp(), frames, 360.0 * u, float)
    _author_mesh(
        stage,
        f"{inner_path}/SphereControl/CentreSphere",
        _sphere(_SPHERE_RADIUS),
        looks["CentreSphereMat"],
        "sphere",
    )


def _author_camera_lights_render(stage: Usd.Stage, orbit: bool = False) -> None:
    """Camera at an elevated 3/4 view (``orbit``: circling the table once per loop), a sun and a fill light, and
    the render settings."""
    pitch, yaw = np.deg2rad(_CAMERA_PITCH_DEG), np.deg2rad(_CAMERA_YAW_DEG)
    back = np.array([np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)])
    eye = _rounded(np.asarray(_CAMERA_TARGET) + _CAMERA_DISTANCE * back, 3)
    camera = UsdGeom.Camera.Define(stage, "/Camera")
    if orbit:  # yaw advances 360 / 120 = 3 degrees per frame; the same pitch and distance to the target
        frames, u = _loop_phase()
        yaws = _CAMERA_YAW_DEG + 360.0 * u
        y = np.deg2rad(yaws)
        backs = np.stack([np.sin(y) * np.cos(pitch), np.full(y.shape, np.sin(pitch)), np.cos(y) * np.cos(pitch)], 1)
        eyes = np.asarray(_CAMERA_TARGET) + _CAMERA_DISTANCE * backs
        _set_samples(camera.AddTranslateOp(), frames, eyes, lambda v: Gf.Vec3d(*v))
        rotations = np.stack([np.full(y.shape, -_CAMERA_PITCH_DEG), yaws, np.zeros(y.shape)], axis=1)
        _set_samples(camera.AddRotateXYZOp(), frames, rotations, lambda v: Gf.Vec3f(*v))
    else:
        camera.AddTranslateOp().Set(Gf.Vec3d(*eye.tolist()))
        camera.AddRotateXYZOp().Set(Gf.Vec3f(-_CAMERA_PITCH_DEG, _CAMERA_YAW_DEG, 0.0))
    camera.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    camera.CreateFocalLengthAttr(35.0)
    camera.CreateHorizontalApertureAttr(36.0)
    camera.CreateVerticalApertureAttr(20.25)
    camera.CreateClippingRangeAttr(Gf.Vec2f(*_CAMERA_CLIPPING))

    UsdGeom.Scope.Define(stage, "/Lights")
    # normalize: intensity is the irradiance whatever the sun's angular size
    sun = UsdLux.DistantLight.Define(stage, "/Lights/Sun")
    sun.AddRotateXYZOp().Set(Gf.Vec3f(-55.0, -40.0, 0.0))  # from the camera's left
    sun.CreateIntensityAttr(3.0)
    sun.CreateAngleAttr(1.0)
    sun.CreateNormalizeAttr(True)
    # a 1 cm bulb above the frame, back right: radiance 10000 gives pi * 1^2 * 10000 / 152^2,
    # about 1.35 units of irradiance at the table's centre
    fill = UsdLux.SphereLight.Define(stage, "/Lights/Fill")
    fill.AddTranslateOp().Set(Gf.Vec3d(100.0, 180.0, -40.0))
    fill.CreateRadiusAttr(1.0)
    fill.CreateIntensityAttr(10000.0)
    fill.CreateNormalizeAttr(False)
    fill.CreateColorAttr(Gf.Vec3f(1.0, 0.95, 0.88))

    UsdGeom.Scope.Define(stage, "/Render")
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(1920, 1080))
    settings.CreatePixelAspectRatioAttr(1.0)
    settings.CreateAspectRatioConformPolicyAttr(UsdRender.Tokens.expandAperture)
    settings.CreateCameraRel().SetTargets([camera.GetPath()])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")


def _compose(stage: Usd.Stage, orbit: bool = False) -> None:
    """Author the whole scene into an empty stage (``orbit``: the camera circles the table)."""
    stage.SetMetadata(
        "documentation",
        "Generated by `scenesem example table`: a USD remake of the "
        "animated glass Table scene (paper section III).",
    )
    UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.LinearUnits.centimeters)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(FPS)
    stage.SetFramesPerSecond(FPS)
    stage.SetStartTimeCode(START_FRAME)
    stage.SetEndTimeCode(END_FRAME)
    root = UsdGeom.Xform.Define(stage, "/Table")
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.Scope.Define(stage, "/Table/Looks")
    looks = {look.name: _author_look(stage, "/Table/Looks", look) for look in _LOOKS}
    _author_geometry(stage, looks)
    _author_camera_lights_render(stage, orbit)


def build_table(path: str | Path, orbit: bool = False) -> None:
    """Write the example "Table" stage to ``path``, atomically and reproducibly.

    The stage is composed in memory and exported atomically
    (:func:`semantics_cli.usd.example_writer.write_example`), so a reader never
    sees a half-written file. Rebuilding gives identical bytes (no timestamps, no
    absolute paths).

    Parameters
    ----------
    path : str or Path
        Destination; ``.usda`` writes text, ``.usdc`` and ``.usd`` write crate (binary).
    orbit : bool
        The ``table-orbit`` variant: the camera circles the table once per loop (3 degrees per frame,
        same pitch and distance), for the motion AOV's bench and for flow training.

    Raises
    ------
    SceneError
        If the suffix is not a writable USD format or the file cannot be written.
    """
    write_example(path, "table", lambda stage: _compose(stage, orbit))


def _build_dome(path: str | Path) -> None:
    from semantics_cli.usd.example_dome import build_dome

    build_dome(path)


#: Example scenes by name, for ``scenesem example NAME -o PATH`` (``dome``: :mod:`.example_dome`).
EXAMPLES: dict[str, Callable[[str | Path], None]] = {
    "table": build_table,
    "table-orbit": lambda path: build_table(path, orbit=True),
    "dome": _build_dome,
    "subdiv": build_subdiv,
}
