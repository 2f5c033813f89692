"""``scenesem render``: path-trace frames of a (usually encoded) stage into EXRs.

Per frame: read the FrameScene and camera, update the accelerator (static
geometry is built once for the whole sequence), render beauty and the
primary-hit AOVs, then write one multi-part EXR (its parts and headers:
:mod:`semantics_cli.pipeline.render_parts`) to a temporary name and rename it
into place. ``resume`` skips frames whose file exists and reads back valid for
the same encoding and settings.
"""

from __future__ import annotations

import dataclasses
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semantics_cli.errors import ImageError, RenderError, SceneError
from semantics_cli.frameblock.autocam import (
    AUTO_CAMERA_PATH,
    AutoCamera,
    as_camera,
    frame_bounds,
    union_bounds,
)
from semantics_cli.io.atomic import remove_stale_temps
from semantics_cli.io.digest import file_sha256
from semantics_cli.model import aovs
from semantics_cli.model.camera import Camera, same_camera
from semantics_cli.model.frames import (
    expand_pattern,
    has_frame_placeholder,
    outside_range_warning,
    parse_frames,
)
from semantics_cli.model.info import choose_camera, pick_resolution
from semantics_cli.model.progress import Progress
from semantics_cli.model.scene import FrameScene
from semantics_cli.model.subdiv.levels import SubdivisionOptions, options_for_level
from semantics_cli.pipeline.render_parts import (  # re-exported: what callers of pipeline.render use
    build_parts,
    collision_warning,
    crypto_collisions,
    provenance,  # noqa: F401
    stale_reason,
)
from semantics_cli.render.recentre import recentre, trace_origin

#: EXR codec per part (lossless): zip everywhere, written by scenesem's own chunk writer
#: (:mod:`semantics_cli.io.exr_chunks`: libdeflate, a session's unchanged chunks reused from its previous frame).
#: On a 1080p mask part PIZ reads back in half zip's time but writes slower (520 vs 188 KiB), and ``run`` decodes
#: the parts it has just written without reading them back, so zip is the faster choice for the job;
#: ``scenesem bench --section decode`` measures every lossless codec and every writer on a real mask part.
EXR_COMPRESSION = {"*": "zip"}  # the default codec of every part


@dataclass(frozen=True)
class RenderJobConfig:
    """Options of one ``scenesem render`` run."""

    scene: Path
    output: str
    name: str | None = None
    frames: str | None = None
    spp: int = 64
    max_depth: int = 8
    resolution: tuple[int, int] | None = None
    camera: str | None = None
    aovs: tuple[str, ...] = aovs.DEFAULT_AOV_KINDS
    workers: int = 1
    seed: int = 0
    resume: bool = False
    beauty_float: bool = False
    filter: str = "gaussian"
    clamp: float = 0.0
    #: caustic light paths per camera sample (``RenderConfig.light_paths``, ``--light-paths``)
    light_paths: float = 0.1
    #: manifold NEE through glass (``RenderConfig.manifold_nee``, ``--manifold-nee``)
    manifold_nee: bool = False
    denoise: bool = False
    traversal: str = "robust"
    #: how the beauty's rays are traced (``RenderConfig.packets``: auto, on, off)
    packets: str = "auto"
    #: EXR codec of every part (lossless; see :data:`semantics_cli.model.aovs.COMPRESSIONS`)
    compression: str = "zip"
    #: time codes between a frame and the neighbours its motion AOV goes to (``--motion-step``)
    motion_step: float = 1.0
    #: bytes; None: the default limit (see :mod:`semantics_cli.pipeline.limits`)
    max_memory: int | None = None
    #: estimate the peak and refuse over the limit before the first frame (``run`` checks its tasks itself)
    memory_check: bool = True
    #: subdivision level (None: the encoding's choice, else automatic; -1: automatic; 0: the control cage; N)
    subdivision_level: int | None = None


@dataclass
class RenderFrameResult:
    """What rendering one frame did: its file, whether an existing one was kept, its speed."""

    time: float
    path: Path
    skipped: bool
    seconds: float
    samples_per_second: float = 0.0
    #: the EXR parts written (``render(t, keep_parts=True)``; None for a kept frame)
    parts: list | None = None
    #: the scene the frame was rendered from (``keep_parts=True``; None for a kept frame)
    scene: RenderedScene | None = None
    #: refining subdivision surfaces (part of ``seconds``)
    subdivision_seconds: float = 0.0
    #: of ``seconds``: UsdSkel skinning while the frame was read (0 without skinned prims)
    skinning_seconds: float = 0.0
    #: how the beauty's paths were traced (``RenderStats.beauty_path``): "fused", "wavefront: <why>", "" (none)
    beauty_path: str = ""


@dataclass(frozen=True)
class RenderedScene:
    """The scene of a frame just rendered, as a decode of that frame in the same process can reuse it.

    ``frame`` is the stage's FrameScene at the frame's time (world space);
    ``traced`` and ``traced_camera`` are what was ray traced (recentred, see
    :func:`semantics_cli.render.recentre.recentre`) and ``accel`` the accelerator,
    still updated to ``traced`` until the session renders its next frame.
    """

    stage_path: Path
    frame: FrameScene
    camera: Camera
    traced: FrameScene
    traced_camera: Camera
    accel: object  # the render's Embree accelerator


@dataclass
class RenderReport:
    frames: list[RenderFrameResult] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    encoding: str | None = None
    #: the memory estimate and its limit (:func:`semantics_cli.pipeline.limits.check_memory`)
    memory: dict | None = None


@dataclass(frozen=True)
class RenderPlan:
    """Everything resolved before the first frame: camera, resolution, frames, codes."""

    camera: str
    width: int
    height: int
    conform: str
    times: list[float]
    encoding: object | None  # usd.schema.Encoding
    code_rows: np.ndarray | None  # (f, k_stage, 3) uint64 in stage object order
    layer_digest: str = ""  # SHA-256 of the rendered layer's bytes
    warnings: tuple[str, ...] = ()  # e.g. --frames outside the stage's time range
    subdivision: SubdivisionOptions = SubdivisionOptions()  # how subdivision surfaces are refined
    #: ``--camera auto`` on a stage that holds no auto camera: the framing (``frameblock.autocam``), else None
    auto: AutoCamera | None = None


def plan_render(stage, cfg: RenderJobConfig) -> tuple[RenderPlan, list[str]]:
    """Resolve camera, resolution and frames from options, encoding and stage."""
    from semantics_cli.usd import schema as usd_schema

    notes: list[str] = []
    enc = None
    meta = None
    if usd_schema.list_encodings(stage.stage):
        enc = usd_schema.read_encoding(stage.stage, cfg.name, with_blocks=False)
        meta = enc.meta
    elif cfg.name:
        raise SceneError(f"the stage holds no encoding named {cfg.name!r}")
    else:
        notes.append("the stage was never encoded: the mask AOV is left out (run `scenesem encode` first)")
    settings = stage.render_settings()
    # --camera auto: the encoding's auto camera when the layer holds one, else the stage framed as encode does
    framed = cfg.camera == "auto" and AUTO_CAMERA_PATH not in stage.cameras()
    requested = AUTO_CAMERA_PATH if cfg.camera == "auto" else cfg.camera
    camera = requested or (meta.camera if meta else None) or choose_camera(stage.cameras(), None, settings)
    if camera not in stage.cameras() and not framed:
        choose_camera(stage.cameras(), camera, settings)  # raises with the listing
    width, height = pick_resolution(cfg.resolution, meta.resolution if meta else None,
                                    settings.resolution if settings else None)
    conform = (meta.conform if meta else None) or (settings.conform if settings else None) or "expand"
    if enc is not None and cfg.frames is None:
        times = list(enc.frames)
    else:
        try:
            times = parse_frames(cfg.frames, stage.start_time, stage.end_time)
        except ValueError as exc:
            raise SceneError(str(exc)) from exc
    range_warning = outside_range_warning(cfg.frames, times, stage.authored_range)
    auto = frame_bounds(union_bounds(stage, times), stage.up_axis, width, height) if framed else None
    try:
        asked = options_for_level(cfg.subdivision_level)
    except ValueError as exc:
        raise SceneError(str(exc)) from None
    encoded_subdiv = SubdivisionOptions.of_record(meta.subdivision) if meta is not None else None
    subdivision = asked or encoded_subdiv or SubdivisionOptions()
    code_rows = None
    if enc is not None:
        if asked is not None and asked != encoded_subdiv and stage.subdivision_prims:
            notes.append(
                f"rendering subdivision surfaces as {asked.describe()}, but encoding {enc.name!r} refined them as "
                f"{encoded_subdiv.describe()}: the mask AOV is left out (drop --subdivision-level to render the "
                "encoded surface)"
            )
        elif meta.resolution != (width, height) or meta.camera != camera:
            notes.append(
                f"rendering {camera} at {width}x{height}, but encoding {enc.name!r} is for "
                f"{meta.camera} at {meta.width}x{meta.height}: the mask AOV is left out"
            )
        else:
            objects = stage.objects
            if tuple(enc.objects) == objects:  # the encoding's object table is the stage's (one C comparison)
                order = np.arange(len(objects), dtype=np.int64)
            else:
                index = {p: i for i, p in enumerate(enc.objects)}
                order = np.array([index.get(p, -1) for p in objects], dtype=np.int64)
            code_rows = np.zeros((len(enc.frames), len(stage.objects), 3), dtype=np.uint64)
            known = order >= 0
            code_rows[:, known] = enc.codes[:, order[known]]
            missing = [t for t in times if not any(abs(t - e) < 1e-9 for e in enc.frames)]
            if missing:
                notes.append(f"{len(missing)} frame(s) were not encoded; their mask AOV is left out")
    from semantics_cli.usd.camera import lens_warnings

    warnings = ((range_warning,) if range_warning else ()) + tuple(lens_warnings(stage.stage, camera, times))
    digest = file_sha256(Path(cfg.scene))
    return RenderPlan(camera, int(width), int(height), conform, times, enc, code_rows, digest, warnings,
                      subdivision, auto), notes


def plan_camera(stage, plan: RenderPlan, t: float) -> Camera:
    """The plan's camera at time code ``t`` (the framing camera of ``--camera auto`` on a stage without one)."""
    if plan.auto is not None:
        return as_camera(plan.auto, plan.width, plan.height)
    return stage.camera(plan.camera, t, plan.width, plan.height, plan.conform)


def sample_frame_index(t: float) -> int:
    """The renderer's ``frame_index`` (sample decorrelation) of time code ``t``: ``round(1000 t)``.

    Wrapped into [0, 2**64) so negative time codes render too (-1 -> 2**64 - 1000);
    distinct for time codes 0.001 apart up to |t| ~ 9e15, beyond which the bits of ``t`` are used.
    """
    scaled = float(t) * 1000.0
    if not abs(scaled) < 2.0**63:  # |t| > 9.2e15 (rounding would alias): the bits of t itself
        return int(np.float64(t).view(np.uint64))
    return int(round(scaled)) % (1 << 64)


def _frame_codes(plan: RenderPlan, t: float) -> np.ndarray | None:
    if plan.code_rows is None:
        return None
    try:
        return plan.code_rows[plan.encoding.frame_index(t)]
    except KeyError:
        return None


def _valid_existing(path: Path, plan: RenderPlan, cfg: RenderJobConfig, t: float) -> bool:
    """True when ``path`` reads back whole and was made for this frame by these settings from this layer."""
    from semantics_cli.io.exr import read_exr

    try:
        parts = read_exr(path)
    except ImageError:
        return False
    if not parts:
        return False
    head = next(iter(parts.values())).attributes
    if stale_reason(head, plan, cfg, t, _frame_codes(plan, t)) is not None:
        return False
    part = next(iter(parts.values()))
    return part.pixels.shape[:2] == (plan.height, plan.width)


class RenderSession:
    """An opened stage, its render plan and accelerator, rendering one frame at a time.

    Static geometry stays in the accelerator between frames, so rendering a
    sequence through one session builds it once.
    """

    def __init__(self, cfg: RenderJobConfig, announce=None):
        from semantics_cli.render import RenderPool, make_accelerator
        from semantics_cli.usd.stage import StageScene

        bad = set(cfg.aovs) - set(aovs.AOV_KINDS)
        if bad:
            raise RenderError(f"unknown AOV(s) {', '.join(sorted(bad))}; choose from {', '.join(aovs.AOV_KINDS)}")
        if cfg.compression not in aovs.COMPRESSIONS:
            raise RenderError(f"unknown EXR compression {cfg.compression!r}; choose from {', '.join(aovs.COMPRESSIONS)}")
        from semantics_cli.io.exr import check_codec_available

        check_codec_available(cfg.compression)  # before any frame is traced
        if not has_frame_placeholder(cfg.output):
            raise RenderError(f"output pattern {cfg.output!r} needs #### (or %04d) for the frame number")
        if cfg.denoise:
            from semantics_cli.render.denoise import require_denoiser

            require_denoiser()
            if "beauty" not in cfg.aovs:
                raise RenderError("--denoise needs the beauty AOV")
        if "albedo" in cfg.aovs and "beauty" not in cfg.aovs:  # it would be left out of every frame, unsaid
            raise RenderError("the albedo AOV is averaged over the beauty's samples: add beauty to the AOVs")
        if not (np.isfinite(cfg.motion_step) and cfg.motion_step > 0):
            raise RenderError(f"the motion step must be a positive number of time codes, got {cfg.motion_step}")
        self.cfg = cfg
        # the motion AOV carries each hit on its triangle of the frame's soup: its frames are read flattened
        self.stage = StageScene.open(cfg.scene, instancing="never" if "motion" in cfg.aovs else None)
        self.plan, self.notes = plan_render(self.stage, cfg)
        self.stage.set_subdivision(self.plan.subdivision)
        self._subdivision_seconds = 0.0  # refinement time of the frames read for the frame being rendered
        self.memory = None
        if cfg.memory_check:  # before any frame is read into triangles
            from semantics_cli.model.memory import estimate_render
            from semantics_cli.pipeline.limits import check_memory

            counts = self.stage.geometry_counts(self.plan.times[0] if self.plan.times else None)
            self.memory = check_memory("rendering", estimate_render(counts, self.plan.width, self.plan.height,
                                                                    cfg.aovs, cfg.workers), cfg.max_memory,
                                       announce=announce)
        self.accel = make_accelerator()
        # a camera that does not move keeps its pixel-centre rays' static hits from the first frame on
        self.accel.expect_still_rays = still_camera(self.stage, self.plan)
        self.pool = RenderPool(cfg.workers, pool_kind(cfg, self.accel)) if cfg.workers > 1 else None  # started lazily
        from semantics_cli.io.exr import ChunkReuse

        # the last frame's compressed EXR chunks: a chunk whose pixels did not change is not compressed again
        self.exr_chunks = ChunkReuse()
        self.warnings: list[str] = list(self.plan.warnings)
        self._delivered = 0  # warnings already handed out by new_warnings
        self.motion = None
        if "motion" in cfg.aovs:
            from semantics_cli.pipeline.motion import MotionTracker, rules_note

            self.motion = MotionTracker(cfg.motion_step, self.stage.authored_range)
            self.notes.append(rules_note(cfg.motion_step, self.stage.authored_range))
        self.crypto_collisions: list[tuple[str, str]] = []
        if "crypto" in cfg.aovs:
            self.crypto_collisions = crypto_collisions(self.stage.objects)
            self.warnings.extend(collision_warning(a, b) for a, b in self.crypto_collisions)

    def add_warnings(self, lines) -> None:
        """Keep each distinct warning once, in the order first raised."""
        seen = set(self.warnings)
        for line in lines:  # loop over a frame's warnings (a handful)
            if line not in seen:
                seen.add(line)
                self.warnings.append(line)

    def new_warnings(self) -> list[str]:
        """The warnings raised since the last call (what a ``run`` task sends back with its frame)."""
        lines = self.warnings[self._delivered:]
        self._delivered = len(self.warnings)
        return lines

    def remove_stale_temps(self) -> int:
        """Delete temp files of renders killed mid-write (see :func:`semantics_cli.io.atomic.remove_stale_temps`)."""
        return sum(remove_stale_temps(folder) for folder in {self.output_path(t).parent for t in self.plan.times})

    def output_path(self, t: float) -> Path:
        return Path(expand_pattern(self.cfg.output, t))

    def render(self, t: float, keep_parts: bool = False) -> RenderFrameResult:
        """Render frame ``t`` to its file (or keep a valid one under ``resume``).

        ``keep_parts``: also return the parts written (``run`` decodes them without reading the file back).
        """
        from semantics_cli.io.exr import write_exr
        from semantics_cli.render import RenderConfig, render_frame

        cfg, plan, stage = self.cfg, self.plan, self.stage
        path = self.output_path(t)
        if cfg.resume and path.exists() and _valid_existing(path, plan, cfg, t):
            return RenderFrameResult(t, path, True, 0.0)
        t0 = _time.perf_counter()
        skinned0 = stage.skinning_seconds  # the frames read while rendering this one (its motion neighbours too)
        want = set(cfg.aovs)
        # only the passes asked for run; mask and id both come from the primary-hit object pass
        passes = {"object_id"} | ({"beauty"} & want) | ({"depth", "normal", "crypto"} & want)
        if "beauty" in want and ("albedo" in want or cfg.denoise):
            passes.add("albedo")  # the albedo AOV and the denoiser's guides come from the beauty's samples
        if self.motion is not None:
            passes.add("hits")  # the pixel-centre hits' triangles and barycentrics, what the flow carries
        prep = self._prepare(t)
        neighbours = []
        if self.motion is not None:  # the neighbours' pixel-centre passes first: the accelerator ends on this frame
            for n in self.motion.neighbours(t):  # forward, backward
                # a neighbour is read with this frame's subdivision levels: the same refined topology
                other = None if n is None else self._prepare(n, prep.frame.subdivision_levels)
                if other is not None and other.centre is None:
                    other.centre = self._trace_centre(other, passes & CENTRE_PASSES_OF_RENDER, n)
                    self.motion.extra_centre_traces += 1
                neighbours.append(other)
        kept = prep.centre  # this frame's centre pass, traced as an earlier frame's neighbour
        traced_passes = frozenset(passes - CENTRE_PASSES_OF_RENDER if kept is not None else passes)
        rcfg = RenderConfig(
            aovs=traced_passes, spp=cfg.spp, max_depth=cfg.max_depth, seed=cfg.seed,
            frame_index=sample_frame_index(t), workers=cfg.workers if traced_passes else 1, filter=cfg.filter,
            clamp=cfg.clamp, light_paths=cfg.light_paths, manifold_nee=cfg.manifold_nee, traversal=cfg.traversal, packets=cfg.packets,
        )  # fmt: skip
        # traced relative to the static geometry when it lies far from the origin (float32 Embree)
        frame, camera = prep.traced, prep.traced_camera
        self.accel.update(frame)
        self.add_warnings(self.accel.notes)  # how it traces, when it must say (the embreex fallback without numba)
        try:
            # the mask words are gathered per object by build_parts, not by the film
            result = render_frame(frame, camera, rcfg, accel=self.accel, pool=self.pool if rcfg.aovs else None)
        except MemoryError as exc:
            raise RenderError(f"out of memory rendering frame {t:g}: lower --spp or the resolution") from exc
        self.add_warnings(result.warnings)  # the renderer's own (lights it ignored, the fallback dome)
        motion_arrays = None
        if self.motion is not None:
            if kept is not None:
                self.motion.extra_centre_traces -= 1  # traced for a neighbour, used for itself
                result = dataclasses.replace(result, **{k: v for k, v in kept.items() if k in _RESULT_CENTRE})
            else:
                prep.centre = {k: getattr(result, k) for k in _RESULT_CENTRE if getattr(result, k) is not None}
                self.motion.centre_passes += 1
            motion_arrays = self.motion.compute(stage, prep, *neighbours)
            self._motion_warnings()
            self.motion.forget_before(t)
            self.motion.put(prep)
        denoised = None
        if cfg.denoise:
            from semantics_cli.render.denoise import denoise_beauty

            denoised = denoise_beauty(result.beauty[..., :3], result.albedo, result.guide_normal)
        codes = _frame_codes(plan, t)
        parts = build_parts(result, plan, cfg, t, stage.objects, codes, self.crypto_collisions, denoised,
                            motion_arrays, prep.frame.subdivision_levels)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_exr(path, parts, compression={"*": cfg.compression}, reuse=self.exr_chunks)
        dt = _time.perf_counter() - t0
        sps = plan.width * plan.height * cfg.spp / dt if dt > 0 else 0.0
        skinning = stage.skinning_seconds - skinned0
        how = result.stats.beauty_path
        if not keep_parts:
            return RenderFrameResult(t, path, False, dt, sps, subdivision_seconds=self._take_subdivision_seconds(),
                                     skinning_seconds=skinning, beauty_path=how)
        scene = RenderedScene(Path(cfg.scene), prep.frame, prep.camera, frame, camera, self.accel)
        return RenderFrameResult(t, path, False, dt, sps, parts, scene, self._take_subdivision_seconds(), skinning,
                                 beauty_path=how)

    def _prepare(self, t: float, levels: dict[str, int] | None = None):
        """Frame ``t``'s shaded world frame, camera and what is traced (kept from a neighbour's use when it was).

        ``levels``: the subdivision levels to read it with (default: the encoding's for ``t``, else chosen for
        the camera); a kept frame read with other levels is read again.
        """
        from semantics_cli.pipeline.motion import FramePrep

        plan = self.plan
        camera = plan_camera(self.stage, plan, t)
        if self.motion is not None:
            kept = self.motion.get(t)
            if kept is not None and (levels is None or kept.frame.subdivision_levels == levels):
                if levels is not None or encoded_levels(plan, t) in (None, kept.frame.subdivision_levels):
                    return kept
        frame, light_warn = shaded_frame(self.stage, t, camera, levels if levels is not None else
                                         encoded_levels(plan, t))
        self._subdivision_seconds += self.stage.subdivision_seconds
        self.add_warnings(list(light_warn) + list(self.stage.warnings))
        traced, traced_camera = recentre(frame, camera, trace_origin(frame))
        prep = FramePrep(t, frame, camera, traced, traced_camera, list(light_warn))
        if self.motion is not None:
            self.motion.put(prep)
        return prep

    def _take_subdivision_seconds(self) -> float:
        """Refinement time of the frames read since the last call (this frame and its motion neighbours)."""
        s, self._subdivision_seconds = self._subdivision_seconds, 0.0
        return s

    def _trace_centre(self, prep, passes, t: float) -> dict:
        """The pixel-centre pass alone of a neighbour frame (kept for its own render later)."""
        from semantics_cli.render import RenderConfig, render_frame

        rcfg = RenderConfig(aovs=frozenset(passes), spp=1, seed=self.cfg.seed, frame_index=sample_frame_index(t),
                            workers=self.cfg.workers)
        self.accel.update(prep.traced)
        result = render_frame(prep.traced, prep.traced_camera, rcfg, accel=self.accel, pool=self.pool)
        self.motion.centre_passes += 1
        return {k: getattr(result, k) for k in _RESULT_CENTRE if getattr(result, k) is not None}

    def _motion_warnings(self) -> None:
        for path, when in self.motion.varying_topology.items():  # objects that cannot be carried (few)
            line = (f"motion: {path} changes its triangle count or disappears between frames (first at time "
                    f"{when:g}): the flow of its pixels towards such a frame is 0 and marked occluded")
            if line not in self.warnings:
                self.warnings.append(line)


#: The render's pixel-centre passes (``render.config.AOV_NAMES``) and the RenderResult fields they fill.
CENTRE_PASSES_OF_RENDER = frozenset({"object_id", "depth", "normal", "hits"})
_RESULT_CENTRE = ("object_id", "depth", "normal", "prim", "bary")


def pool_kind(cfg: RenderJobConfig, accel) -> str:
    """How a render's workers run: threads sharing the session's accelerator when only pixel-centre passes are
    traced through the own Embree binding (its ray loops release the GIL: no process starts, no frame sent to
    each worker, no Embree scene built per worker), else processes (the beauty's numpy shading holds the GIL).

    Measured on the bundled scene at 1920x1080, ``--aovs mask,id``, 6 frames, 2 workers on a shared 2-core EPYC
    (load 5.7): processes 0.43-0.68 frames/s (their start included), threads 1.47-1.57, one worker 1.55.
    """
    centre_only = "beauty" not in cfg.aovs and not cfg.denoise
    return "thread" if centre_only and getattr(accel, "binding", "") == "embree4" else "process"


def still_camera(stage, plan: RenderPlan) -> bool:
    """Whether the plan's camera is the same at its first, middle and last frame (a hint: frames in between may
    differ, which costs time, never a wrong pixel)."""
    times = list(plan.times)
    if len(times) < 2:
        return False
    picks = sorted({times[0], times[len(times) // 2], times[-1]})
    cams = [plan_camera(stage, plan, t) for t in picks]  # loop: 3 frames
    return all(same_camera(cams[0], c) for c in cams[1:])


def encoded_levels(plan: RenderPlan, t: float) -> dict[str, int] | None:
    """The subdivision levels the plan's encoding recorded for frame ``t`` (None: not encoded, or another choice)."""
    enc = plan.encoding
    if enc is None or plan.subdivision != SubdivisionOptions.of_record(enc.meta.subdivision):
        return None
    try:
        return enc.meta.subdivision.levels_at(enc.frame_index(t)) or None
    except KeyError:
        return None


def shaded_frame(stage, t: float, camera: Camera | None = None, levels: dict[str, int] | None = None):
    """The stage's FrameScene at ``t`` with its materials and lights, and the warnings reading them gave.

    What every render of a frame starts from (``scenesem render``, ``run``'s tasks, the bench). ``camera``
    and ``levels`` go to :meth:`StageScene.frame <semantics_cli.usd.stage.StageScene.frame>` (the
    subdivision levels: chosen for ``camera``, or the encoding's).
    """
    from semantics_cli.usd.shading import read_lights

    # with its materials (GeomSubset and displayColor ones too): usd/materials.py
    frame = stage.frame(t, camera=camera, levels=levels)
    lights, light_warn = read_lights(stage.stage, t)
    frame.lights = lights
    return frame, list(light_warn)


def render_sequence(cfg: RenderJobConfig, progress: Progress | None = None, announce=None) -> RenderReport:
    """Render every planned frame; see :class:`RenderJobConfig`.

    ``announce`` (one line at a time, e.g. for ``--verbose``) is shown the memory estimate and its limit
    before the first frame is read.
    """
    session = RenderSession(cfg, announce)
    plan = session.plan
    report = RenderReport(notes=session.notes, encoding=plan.encoding.name if plan.encoding is not None else None,
                          memory=session.memory)
    if cfg.resume:
        stale = session.remove_stale_temps()
        if stale:
            report.notes.append(f"removed {stale} temporary file(s) left by an interrupted render")
    if progress:
        progress(0, total=len(plan.times))
    for t in plan.times:
        res = session.render(t)
        report.frames.append(res)
        if progress:
            progress(1, info=None if res.skipped else f"frame {t:g}: {res.samples_per_second / 1e6:.2f} M samples/s")
    report.warnings = session.warnings
    note = beauty_path_note([f.beauty_path for f in report.frames])
    if note:
        report.notes.append(note)
    if session.motion is not None and session.motion.extra_centre_traces:
        report.notes.append(motion_note(session.motion.extra_centre_traces))
    return report


def beauty_path_note(paths: list[str]) -> str | None:
    """The note saying which frames' beauty ran the compiled wavefront stages instead of the fused bounce, and why
    (the same image, traced slower: ``render/fused.py``); None when every beauty frame ran fused."""
    slow = [p.split(": ", 1)[1] for p in paths if p.startswith("wavefront: ")]
    if not slow:
        return None
    why = sorted(set(slow))
    head = f"beauty: {len(slow)} of {sum(1 for p in paths if p)} frame(s) traced by the compiled wavefront stages, "
    manifold = [w for w in why if w.startswith("manifold NEE")]
    if manifold and len(why) == 1:  # asked for: another estimator, not the same image
        return (head + "not the fused bounce (--manifold-nee: manifold NEE through glass runs there; less noise "
                "behind glass per sample, several times the time per sample)")
    return head + f"not the fused bounce ({'; '.join(why)}: the same image, traced 1.1-1.4x slower)"


def first_compile_note(aov_kinds) -> str | None:
    """The note said before a beauty render whose kernels this machine has not compiled yet (numba compiles them
    on their first call and caches them: minutes, once, with a still progress bar meanwhile); None otherwise."""
    from semantics_cli.render.fused import compile_pending

    if "beauty" not in aov_kinds or not compile_pending():
        return None
    return ("the first beauty render on this machine compiles the renderer's kernels (numba): a few minutes, once "
            "(they are cached; a progress bar standing still at the start is that)")


def motion_note(count: int) -> str:
    """The note saying how many neighbour frames were traced for the motion AOV alone."""
    return (f"motion: {count} neighbour frame(s) traced for their pixel-centre pass alone (not rendered: the "
            "first/last frame's outer neighbour, or frames further apart than --motion-step)")
