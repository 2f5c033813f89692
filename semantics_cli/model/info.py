"""What ``scenesem info`` reports about a stage, as typed records (plain data, no USD).

:mod:`semantics_cli.usd.stage` fills them in; the CLI prints them as text or, with
``--json``, as :meth:`StageInfo.to_json` (field names are the JSON keys).
:class:`RenderSettings` is also what ``encode`` and ``render`` take their camera,
resolution and conform policy from when no option names them (:func:`choose_camera`,
:func:`pick_resolution`). Imports nothing of the project but its errors.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from semantics_cli.errors import SceneError


@dataclass(frozen=True)
class RenderSettings:
    """A stage's UsdRender.Settings prim (the nominated one, else the first found)."""

    path: str
    resolution: tuple[int, int]
    camera: str  # "" when the settings name no camera
    conform: str  # a semantics_cli.model.camera.CONFORM_POLICIES name
    pixel_aspect_ratio: float


@dataclass(frozen=True)
class CameraInfo:
    """One camera at the stage's start time (USD aperture units, tenths of a scene unit)."""

    path: str
    projection: str  # "perspective" or "orthographic"
    focal_length: float
    horizontal_aperture: float
    vertical_aperture: float
    horizontal_offset: float
    vertical_offset: float
    clipping_range: tuple[float, float]


@dataclass(frozen=True)
class ObjectInfo:
    """One renderable object at the stage's start time."""

    path: str
    anchor: str  # the editable prim it is authored on (itself, or an instance's / PointInstancer's prim)
    type: str  # the source kind: Mesh, Sphere, ..., or an instancer
    triangles: int
    present: bool  # visible and not masked at the start time
    dynamic: bool  # its geometry or transform is time-varying


@dataclass(frozen=True)
class LightInfo:
    path: str
    type: str  # the prim type name, e.g. DistantLight


@dataclass(frozen=True)
class StageInfo:
    """Everything ``scenesem info`` prints."""

    path: str
    start_time: float
    end_time: float
    has_authored_range: bool
    time_codes_per_second: float
    frames_per_second: float
    up_axis: str
    meters_per_unit: float
    cameras: list[CameraInfo]
    render_settings: RenderSettings | None
    objects: list[ObjectInfo]
    materials: list[str]
    lights: list[LightInfo]
    bounds: list[list[float]] | None  # [[min x, y, z], [max x, y, z]] world box at the start time; None if empty
    stats: dict[str, int] = field(default_factory=dict)  # scene-model read counters
    warnings: list[str] = field(default_factory=list)

    @property
    def triangles(self) -> int:
        return sum(o.triangles for o in self.objects)

    def to_json(self) -> dict:
        """Plain JSON values, tuples as lists."""
        return asdict(self)


#: The image size when neither an option, an encoding nor the render settings give one.
DEFAULT_RESOLUTION = (1920, 1080)


def pick_resolution(*candidates: tuple[int, int] | None) -> tuple[int, int]:
    """The first given of ``candidates`` (option, encoding, render settings, ...), else the default."""
    for size in candidates:
        if size:
            return (int(size[0]), int(size[1]))
    return DEFAULT_RESOLUTION


def choose_camera(cameras: list[str], requested: str | None, settings: RenderSettings | None) -> str:
    """The camera to use: the requested one, the render settings' one, or the only one.

    Raises
    ------
    SceneError
        The requested camera does not exist, or there is no camera or several and
        nothing chooses (the message lists them).
    """
    if requested:
        if requested not in cameras:
            listing = ", ".join(cameras) if cameras else "none"
            raise SceneError(f"no camera at {requested}; cameras on the stage: {listing}")
        return requested
    if settings is not None and settings.camera in cameras:
        return settings.camera
    if len(cameras) == 1:
        return cameras[0]
    if not cameras:
        raise SceneError("the stage has no camera: add one or pass --camera auto to frame the stage's bounds")
    raise SceneError(f"the stage has {len(cameras)} cameras, choose one with --camera: {', '.join(cameras)}")
