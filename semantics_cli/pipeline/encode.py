"""``scenesem encode``: frameblock masks per time sample, written to a new layer.

The pipeline: open the stage, pick camera, resolution and frames, then per frame
read the world-space triangles, compute each object's covered blocks with the
chosen coverage method, OR their bits into (r, g, b) and record the exact block
lists. Static objects seen by an unchanged camera keep last frame's coverage
(geometric methods only; ``visible`` depends on every occluder, so it re-casts).
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semantics_cli.errors import SceneError
from semantics_cli.frameblock import coverage
from semantics_cli.frameblock.autocam import AUTO_CAMERA_PATH, as_camera, frame_bounds, union_bounds
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.io.digest import file_sha256
from semantics_cli.model.camera import Camera
from semantics_cli.model.encoding import BlockLists, EncodingMeta
from semantics_cli.model.frames import outside_range_warning, parse_frames
from semantics_cli.model.info import choose_camera, pick_resolution
from semantics_cli.model.memory import estimate_encode
from semantics_cli.model.progress import Progress
from semantics_cli.model.scene import FrameScene, restrict_frame
from semantics_cli.model.subdiv.levels import SubdivisionOptions, options_for_level
from semantics_cli.pipeline.limits import check_memory


@dataclass(frozen=True)
class EncodeConfig:
    """Options of one encode run (see ``scenesem encode --help``)."""

    scene: Path
    output: Path
    camera: str | None = None
    name: str | None = None
    bits: int = 8
    layout: str = "seed"
    method: str = "exact"
    frames: str | None = None
    resolution: tuple[int, int] | None = None
    samples: int = 1
    conform: str | None = None
    #: bytes; None: the default limit (see :mod:`semantics_cli.pipeline.limits`)
    max_memory: int | None = None
    #: subdivision level of every subdivision mesh (None or -1: chosen per prim and frame; 0: the control cage; N)
    subdivision_level: int | None = None


@dataclass
class EncodeFrameResult:
    """What encoding one frame did (for the summary and benchmarks)."""

    time: float
    objects_covering: int
    blocks_set: int
    ghosts: int
    seconds: float
    subdivision_seconds: float = 0.0  # refining subdivision surfaces (part of ``seconds``)
    skinning_seconds: float = 0.0  # of ``seconds``: UsdSkel skinning while the frame was read


@dataclass
class EncodeReport:
    """What an encode run did, for the CLI summary and benchmarks."""

    output: Path
    name: str
    camera: str
    grid: dict
    method: str
    objects: int
    frames: list[EncodeFrameResult] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    open_seconds: float = 0.0
    write_seconds: float = 0.0
    total_seconds: float = 0.0
    reused_static: int = 0
    #: the memory estimate and its limit (:func:`semantics_cli.pipeline.limits.check_memory`)
    memory: dict | None = None
    subdivision: str = ""  # SubdivisionOptions.describe()

    @property
    def mean_frame_ms(self) -> float:
        return 1e3 * float(np.mean([f.seconds for f in self.frames])) if self.frames else 0.0

    @property
    def skinning_ms_per_frame(self) -> float:
        """Mean UsdSkel skinning time per frame (0 for a stage without skinned prims)."""
        return 1e3 * float(np.mean([f.skinning_seconds for f in self.frames])) if self.frames else 0.0


def camera_key(cam: Camera) -> tuple:
    """Hashable identity of a camera's projection, to detect unchanged cameras."""
    return (
        cam.world_from_cam.tobytes(), cam.projection, cam.focal_length, cam.horizontal_aperture,
        cam.vertical_aperture, cam.horizontal_offset, cam.vertical_offset, cam.near, cam.far,
        cam.width, cam.height,
    )  # fmt: skip


class CoverageEngine:
    """Coverage per frame, reusing static objects' rows while the camera holds still."""

    def __init__(self, grid: BlockGrid, method: str, samples: int = 1, accel_factory=None):
        self.grid = grid
        self.method = method
        self.samples = samples
        self._accel_factory = accel_factory
        self._accel = None
        self._cache_key: tuple | None = None
        self._static_rows: np.ndarray | None = None
        self.reused = 0

    def __call__(self, frame: FrameScene, camera: Camera) -> np.ndarray:
        if self.method == "visible":
            from semantics_cli.frameblock.visible import cover_visible

            if self._accel is None:
                self._accel = self._accel_factory()
            return cover_visible(frame, camera, self.grid, self._accel, self.samples)
        dynamic = frame.dynamic if frame.dynamic is not None else np.ones(frame.num_objects, dtype=bool)
        key = camera_key(camera)
        if self._cache_key == key and self._static_rows is not None and self._static_rows.shape[0] == frame.num_objects:
            rows = coverage.cover(restrict_frame(frame, dynamic), camera, self.grid, self.method)
            static = ~dynamic
            rows[static] = self._static_rows[static]
            self.reused += int(static.sum())
            return rows
        rows = coverage.cover(frame, camera, self.grid, self.method)
        self._cache_key = key
        self._static_rows = rows.copy()
        return rows


def encode_scene(cfg: EncodeConfig, progress: Progress | None = None, announce=None) -> EncodeReport:
    """Run an encode and write its layer; see :class:`EncodeConfig`.

    ``announce`` (a callable taking one line, e.g. for ``--verbose``) is shown the memory estimate and its
    limit as soon as they are known, before anything is encoded.

    Raises
    ------
    ScenesemError
        With a one-line message for every bad input; nothing is written then.
    """
    from semantics_cli.usd import schema as usd_schema
    from semantics_cli.usd.stage import StageScene

    t_start = _time.perf_counter()
    if cfg.method not in coverage.METHODS:
        raise SceneError(f"unknown coverage method {cfg.method!r}; choose from {', '.join(coverage.METHODS)}")
    if cfg.samples < 1:
        raise SceneError("--samples must be at least 1")
    src = Path(cfg.scene)
    out = Path(cfg.output)
    if out.resolve() == src.resolve():
        raise SceneError("the output would overwrite the source scene: choose another -o path")
    try:
        subdivision = options_for_level(cfg.subdivision_level) or SubdivisionOptions()
    except ValueError as exc:
        raise SceneError(str(exc)) from None
    stage = StageScene.open(src, subdivision=subdivision)
    settings = stage.render_settings()
    auto = cfg.camera == "auto"
    camera_path = AUTO_CAMERA_PATH if auto else choose_camera(stage.cameras(), cfg.camera, settings)
    width, height = pick_resolution(cfg.resolution, settings.resolution if settings else None)
    conform = cfg.conform or (settings.conform if settings else None) or "expand"
    name = cfg.name or camera_path.rsplit("/", 1)[-1]
    if not usd_schema.valid_encoding_name(name):
        raise SceneError(f"encoding name {name!r} is not a valid identifier: pass --name")
    try:
        times = parse_frames(cfg.frames, stage.start_time, stage.end_time)
    except ValueError as exc:
        raise SceneError(str(exc)) from exc
    grid = BlockGrid(cfg.bits, cfg.layout, width, height)
    memory = check_memory(
        "encoding", estimate_encode(stage.geometry_counts(times[0] if times else None), width, height, cfg.method,
                                    len(times), cfg.samples), cfg.max_memory, announce=announce)
    auto_cam = None
    if auto:
        auto_cam = frame_bounds(union_bounds(stage, times), stage.up_axis, width, height)
    open_seconds = _time.perf_counter() - t_start

    accel_factory = None
    if cfg.method == "visible":
        from semantics_cli.render import make_accelerator

        accel_factory = make_accelerator
    engine = CoverageEngine(grid, cfg.method, cfg.samples, accel_factory)

    objects = stage.objects
    anchors = stage.anchors
    k = len(objects)
    codes = np.zeros((len(times), k, 3), dtype=np.uint64)
    blocks: list[BlockLists] = []
    subdiv_prims = stage.subdivision_prims
    subdiv_levels: list[list[int]] = []
    report = EncodeReport(out, name, camera_path, grid.describe(), cfg.method, k, open_seconds=open_seconds,
                          memory=memory, subdivision=subdivision.describe())
    if progress:
        progress(0, total=len(times))
    for f, t in enumerate(times):
        t0 = _time.perf_counter()
        skinned0 = stage.skinning_seconds
        cam = as_camera(auto_cam, width, height) if auto else stage.camera(camera_path, t, width, height, conform)
        frame = stage.frame(t, camera=cam)  # subdivision levels chosen for this camera (recorded below)
        skinning = stage.skinning_seconds - skinned0
        subdiv_levels.append([frame.subdivision_levels.get(p, 0) for p in subdiv_prims])
        covered = engine(frame, cam)
        codes[f] = grid.encode(covered)
        obj_idx, blk_idx = np.nonzero(covered)
        blocks.append(BlockLists.from_pairs(obj_idx, blk_idx, k))
        ghosts = int(grid.ghosts(covered).sum())
        report.frames.append(
            EncodeFrameResult(t, int(covered.any(axis=1).sum()), int(covered.sum()), ghosts, _time.perf_counter() - t0,
                              stage.subdivision_seconds, skinning)
        )
        if progress:
            progress(1)
    range_warning = outside_range_warning(cfg.frames, times, stage.authored_range)
    report.warnings = list(dict.fromkeys(([range_warning] if range_warning else []) + stage.warnings))
    report.reused_static = engine.reused

    meta = EncodingMeta(
        name=name,
        camera=camera_path,
        resolution=(int(width), int(height)),
        conform=conform,
        bits=int(cfg.bits),
        layout=cfg.layout,
        cols=int(grid.cols),
        rows=int(grid.rows),
        section_rows=int(grid.section_shape[0]),
        section_cols=int(grid.section_shape[1]),
        method=cfg.method,
        samples=int(cfg.samples),
        source=src.name,
        source_sha256=file_sha256(src),
        frames=tuple(times),
        subdivision=subdivision.record(subdiv_prims, subdiv_levels),
    )
    enc = usd_schema.Encoding(name, meta, times, tuple(objects), tuple(anchors), codes, blocks)
    t_write = _time.perf_counter()
    usd_schema.write_encoding(src, out, enc, (AUTO_CAMERA_PATH, auto_cam) if auto else None)
    report.write_seconds = _time.perf_counter() - t_write
    report.total_seconds = _time.perf_counter() - t_start
    return report
