"""``scenesem render``: path-trace frames of a (usually encoded) stage into EXRs.

Per frame: read the FrameScene and camera, update the accelerator (static
geometry is built once for the whole sequence), render beauty and the
primary-hit AOVs, then write one multi-part EXR (see :mod:`semantics_cli.model.aovs`)
to a temporary name and rename it into place. ``resume`` skips frames whose file
exists and reads back valid for the same encoding and settings.
"""

from __future__ import annotations

import dataclasses
import json
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semantics_cli.errors import ImageError, RenderError, SceneError
from semantics_cli.io.atomic import remove_stale_temps
from semantics_cli.io.digest import file_sha256
from semantics_cli.model import aovs
from semantics_cli.model.frames import (
    expand_pattern,
    has_frame_placeholder,
    outside_range_warning,
    parse_frames,
)
from semantics_cli.model.info import choose_camera, pick_resolution
from semantics_cli.model.progress import Progress
from semantics_cli.model.scene import Camera, FrameScene, same_camera
from semantics_cli.render.recentre import recentre, trace_origin

#: EXR codec per part (lossless): zip everywhere. On a 1080p mask part PIZ reads back in half zip's time but
#: writes slower (0.28 vs 0.21 s at one thread, 520 vs 188 KiB), and ``run`` decodes the parts it has just
#: written without reading them back, so zip is the faster choice for the job; ``scenesem bench --section
#: decode`` measures every lossless codec on a real mask part.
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
    denoise: bool = False
    traversal: str = "robust"
    #: EXR codec of every part (lossless; see :data:`semantics_cli.model.aovs.COMPRESSIONS`)
    compression: str = "zip"
    #: time codes between a frame and the neighbours its motion AOV goes to (``--motion-step``)
    motion_step: float = 1.0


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
    #: of ``seconds``: UsdSkel skinning while the frame was read (0 without skinned prims)
    skinning_seconds: float = 0.0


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
    camera = cfg.camera or (meta.camera if meta else None) or choose_camera(stage.cameras(), None, settings)
    if camera not in stage.cameras():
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
    code_rows = None
    if enc is not None:
        if meta.resolution != (width, height) or meta.camera != camera:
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
    return RenderPlan(camera, int(width), int(height), conform, times, enc, code_rows, digest, warnings), notes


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


def provenance(plan: RenderPlan, cfg: RenderJobConfig) -> dict:
    """The header attributes that say what made a render (all but the frame and its codes).

    A kept frame (``--resume``) must carry every one of them unchanged.
    """
    from semantics_cli import __version__

    return {
        aovs.H_VERSION: aovs.FORMAT_VERSION,
        aovs.H_CAMERA: plan.camera,
        aovs.H_SPP: int(cfg.spp),
        aovs.H_SEED: str(int(cfg.seed)),
        aovs.H_LAYER: Path(cfg.scene).name,
        aovs.H_LAYER_DIGEST: plan.layer_digest,
        aovs.H_RESOLUTION: f"{plan.width}x{plan.height}",
        aovs.H_CONFORM: plan.conform,
        aovs.H_MAX_DEPTH: int(cfg.max_depth),
        aovs.H_CLAMP: repr(float(cfg.clamp)),
        aovs.H_FILTER: str(cfg.filter),
        aovs.H_TRAVERSAL: str(cfg.traversal),
        aovs.H_AOVS: ",".join(cfg.aovs),
        aovs.H_SCENESEM_VERSION: __version__,
        **({aovs.H_MOTION_STEP: repr(float(cfg.motion_step))} if "motion" in cfg.aovs else {}),
    }


def _headers(plan: RenderPlan, cfg: RenderJobConfig, t: float, objects, codes) -> dict:
    h: dict = {
        **provenance(plan, cfg),
        aovs.H_FRAME: repr(float(t)),  # a string: EXR attributes from Python are float32 at best
    }
    if plan.encoding is not None:
        m = plan.encoding.meta
        h.update({
            aovs.H_ENCODING: plan.encoding.name,
            aovs.H_SOURCE_DIGEST: str(m.source_sha256 or ""),
            aovs.H_BITS: m.bits,
            aovs.H_LAYOUT: m.layout,
            aovs.H_COLS: m.cols,
            aovs.H_ROWS: m.rows,
        })  # fmt: skip
    if codes is not None:
        h[aovs.H_CODES_DIGEST] = aovs.codes_digest(codes)
    return h


def crypto_collisions(objects) -> list[tuple[str, str]]:
    """Pairs of object paths whose Cryptomatte IDs are equal (MurmurHash3 collisions).

    Parameters
    ----------
    objects : sequence of str
        The render's object paths.

    Returns
    -------
    list of (str, str)
        Every colliding pair once; usually empty (about 1.2 % of 10,000-name tables hold one).
    """
    from semantics_cli.io import cryptomatte

    return cryptomatte.collisions(list(objects))


def collision_warning(a: str, b: str) -> str:
    """The one-line warning naming two colliding objects."""
    from semantics_cli.io import cryptomatte

    hex_id = cryptomatte.float_to_hex(cryptomatte.id_float([a]))[0]
    return (f"Cryptomatte IDs collide: {a} and {b} both hash to {hex_id}, so the {aovs.CRYPTO_LAYER} layer "
            f"cannot tell them apart (the mask and id.object AOVs can)")


def build_parts(result, plan: RenderPlan, cfg: RenderJobConfig, t: float, objects, codes, collisions=None,
                denoised=None, motion=None):
    """Turn a RenderResult into the EXR parts of :mod:`semantics_cli.model.aovs`.

    ``denoised`` (h, w, 3) float32, when given, becomes the ``beauty_denoised`` part (alpha: the beauty's).
    ``motion`` (a :class:`semantics_cli.pipeline.motion.MotionArrays`), when given, adds the flow channels
    to the ``aux`` part, and its neighbour times and convention to the headers.

    ``collisions`` are the Cryptomatte ID collisions among ``objects``
    (:func:`crypto_collisions`, computed when None); they are named in the
    Cryptomatte part's ``scenesem/cryptomatteCollisions`` header (JSON list of pairs).
    """
    from semantics_cli.io import cryptomatte
    from semantics_cli.io.cryptomatte_layers import cryptomatte_attributes, cryptomatte_part_channels
    from semantics_cli.io.exr import ExrPart

    want = set(cfg.aovs)
    head = _headers(plan, cfg, t, objects, codes)
    if motion is not None:
        head[aovs.H_FLOW_FWD_TIME] = aovs.FLOW_HELD if motion.fwd_time is None else repr(float(motion.fwd_time))
        head[aovs.H_FLOW_BWD_TIME] = aovs.FLOW_HELD if motion.bwd_time is None else repr(float(motion.bwd_time))
    parts = []
    if "beauty" in want:
        beauty = np.ascontiguousarray(result.beauty, dtype=np.float32)
        parts.append(ExrPart(aovs.PART_BEAUTY, aovs.BEAUTY_CHANNELS, beauty if cfg.beauty_float else beauty.astype(np.float16),
                             "float" if cfg.beauty_float else "half", dict(head)))
    if denoised is not None:
        rgba = np.concatenate([denoised, result.beauty[..., 3:]], axis=-1).astype(np.float32)
        parts.append(ExrPart(aovs.PART_BEAUTY_DENOISED, aovs.BEAUTY_CHANNELS,
                             rgba if cfg.beauty_float else rgba.astype(np.float16),
                             "float" if cfg.beauty_float else "half", dict(head)))
    aux_channels: list[str] = []
    aux_planes: list[np.ndarray] = []
    if "depth" in want:
        aux_channels.append(aovs.DEPTH_CHANNEL)
        aux_planes.append(result.depth[..., None])
    if "normal" in want:
        aux_channels.extend(aovs.NORMAL_CHANNELS)
        aux_planes.append(result.normal)
    if ("albedo" in want or cfg.denoise) and result.albedo is not None:  # with --denoise: the guide it used
        aux_channels.extend(aovs.ALBEDO_CHANNELS)
        aux_planes.append(result.albedo)
    bits = plan.encoding.bits if plan.encoding is not None else 0
    with_mask = "mask" in want and codes is not None
    # Every mask/id pixel is a function of its centre object alone, so each part's per-object row is
    # computed once ((k + 1) rows, the last for the background) and the image is one gather of them.
    oid = np.asarray(result.object_id)
    rows = np.where(oid < 0, len(objects), oid).astype(np.intp) if oid.size else oid.astype(np.intp)
    if with_mask:
        table = np.zeros((len(objects) + 1, 3), dtype=np.uint64)
        table[:-1] = np.asarray(codes, dtype=np.uint64)
        if "preview" in want:
            aux_channels.extend(aovs.PREVIEW_CHANNELS)
            preview = (table.astype(np.float64) / float(2**bits - 1)).astype(np.float32)
            aux_planes.append(np.take(preview, rows, axis=0))
    aux_head = dict(head)
    if motion is not None:
        aux_channels.extend(aovs.MOTION_CHANNELS)
        aux_planes.append(motion.planes())
        aux_head[aovs.H_FLOW_CONVENTION] = aovs.FLOW_CONVENTION
        aux_head[aovs.H_BOUNDS_MOTION] = motion.bounds_json()
    if aux_channels:
        aux = aux_planes[0] if len(aux_planes) == 1 else np.concatenate(aux_planes, axis=-1)
        aux = np.ascontiguousarray(aux, dtype=np.float32)
        parts.append(ExrPart(aovs.PART_AUX, tuple(aux_channels), aux, "float", aux_head))
    uint_channels: list[str] = []
    uint_columns: list[np.ndarray] = []
    if with_mask:
        uint_channels.extend(aovs.mask_channels(bits))
        uint_columns.append(aovs.split_words(table, bits))
    if "id" in want or with_mask:
        uint_channels.append(aovs.ID_CHANNEL)
        ids = np.arange(1, len(objects) + 2, dtype=np.int64)
        ids[-1] = 0  # background
        uint_columns.append(ids.astype(np.uint32)[:, None])
    if uint_channels:
        mh = dict(head)
        mh[aovs.H_ID_MANIFEST] = aovs.id_manifest_json(objects)
        per_object = np.ascontiguousarray(np.concatenate(uint_columns, axis=-1), dtype=np.uint32)
        data = np.take(per_object, rows, axis=0)
        parts.append(ExrPart(aovs.PART_MASK, tuple(uint_channels), data, "uint", mh))
    if "crypto" in want and result.crypto_ids is not None:
        names = list(objects)
        id_floats = cryptomatte.id_float(names) if names else np.zeros(0, np.float32)
        obj = result.crypto_ids
        ids = np.where(obj >= 0, id_floats[np.clip(obj, 0, max(len(names) - 1, 0))] if names else 0.0, 0.0)
        ranks = obj.shape[-1]
        planes = np.zeros(obj.shape[:2] + (2 * ranks,), dtype=np.float32)
        planes[..., 0::2] = ids
        planes[..., 1::2] = result.crypto_coverage
        ch = cryptomatte_part_channels(aovs.CRYPTO_LAYER, ranks)
        # pad to whole RGBA layers
        if len(ch) > planes.shape[-1]:
            planes = np.concatenate([planes, np.zeros(planes.shape[:2] + (len(ch) - planes.shape[-1],), np.float32)], -1)
        attrs = dict(head)
        attrs.update(cryptomatte_attributes(aovs.CRYPTO_LAYER, names))
        pairs = crypto_collisions(names) if collisions is None else collisions
        if pairs:
            attrs[aovs.H_CRYPTO_COLLISIONS] = json.dumps([list(p) for p in pairs], separators=(",", ":"))
        parts.append(ExrPart(aovs.PART_CRYPTO, tuple(ch), np.ascontiguousarray(planes), "float", attrs))
    return parts


def stale_reason(head: dict, plan: RenderPlan, cfg: RenderJobConfig, t: float, codes) -> str | None:
    """Why an existing render's header does not match what this render would write (None: it matches).

    Compares the frame, every provenance attribute (:func:`provenance`: layer digest,
    encoding, camera, resolution, spp, max depth, seed, clamp, filter, traversal, AOVs, version)
    and the frame's codes digest.
    """
    try:
        frame = float(head.get(aovs.H_FRAME, "nan"))
    except (TypeError, ValueError):
        frame = float("nan")
    if not abs(frame - t) <= 1e-9:
        return "another frame"
    want = dict(provenance(plan, cfg))
    if plan.encoding is not None:
        want[aovs.H_ENCODING] = plan.encoding.name
        want[aovs.H_SOURCE_DIGEST] = str(plan.encoding.meta.source_sha256 or "")
    if codes is not None:
        want[aovs.H_CODES_DIGEST] = aovs.codes_digest(codes)
    for key, value in want.items():  # a dozen keys
        if str(head.get(key)) != str(value):
            return f"{key.split('/', 1)[-1]} {head.get(key)!r} != {value!r}"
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

    def __init__(self, cfg: RenderJobConfig):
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
        if not (np.isfinite(cfg.motion_step) and cfg.motion_step > 0):
            raise RenderError(f"the motion step must be a positive number of time codes, got {cfg.motion_step}")
        self.cfg = cfg
        # the motion AOV carries each hit on its triangle of the frame's soup: its frames are read flattened
        self.stage = StageScene.open(cfg.scene, instancing="never" if "motion" in cfg.aovs else None)
        self.plan, self.notes = plan_render(self.stage, cfg)
        self.accel = make_accelerator()
        # a camera that does not move keeps its pixel-centre rays' static hits from the first frame on
        self.accel.expect_still_rays = still_camera(self.stage, self.plan)
        self.pool = RenderPool(cfg.workers, pool_kind(cfg, self.accel)) if cfg.workers > 1 else None  # started lazily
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
                other = None if n is None else self._prepare(n)
                if other is not None and other.centre is None:
                    other.centre = self._trace_centre(other, passes & CENTRE_PASSES_OF_RENDER, n)
                    self.motion.extra_centre_traces += 1
                neighbours.append(other)
        kept = prep.centre  # this frame's centre pass, traced as an earlier frame's neighbour
        traced_passes = frozenset(passes - CENTRE_PASSES_OF_RENDER if kept is not None else passes)
        rcfg = RenderConfig(
            aovs=traced_passes, spp=cfg.spp, max_depth=cfg.max_depth, seed=cfg.seed,
            frame_index=sample_frame_index(t), workers=cfg.workers if traced_passes else 1, filter=cfg.filter,
            clamp=cfg.clamp, traversal=cfg.traversal,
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
                            motion_arrays)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_exr(path, parts, compression={"*": cfg.compression})
        dt = _time.perf_counter() - t0
        sps = plan.width * plan.height * cfg.spp / dt if dt > 0 else 0.0
        skinning = stage.skinning_seconds - skinned0
        if not keep_parts:
            return RenderFrameResult(t, path, False, dt, sps, skinning_seconds=skinning)
        scene = RenderedScene(Path(cfg.scene), prep.frame, prep.camera, frame, camera, self.accel)
        return RenderFrameResult(t, path, False, dt, sps, parts, scene, skinning)

    def _prepare(self, t: float):
        """Frame ``t``'s shaded world frame, camera and what is traced (kept from a neighbour's use when it was)."""
        from semantics_cli.pipeline.motion import FramePrep

        if self.motion is not None:
            kept = self.motion.get(t)
            if kept is not None:
                return kept
        frame, light_warn = shaded_frame(self.stage, t)
        self.add_warnings(list(light_warn) + list(self.stage.warnings))
        plan = self.plan
        camera = self.stage.camera(plan.camera, t, plan.width, plan.height, plan.conform)
        traced, traced_camera = recentre(frame, camera, trace_origin(frame))
        prep = FramePrep(t, frame, camera, traced, traced_camera, list(light_warn))
        if self.motion is not None:
            self.motion.put(prep)
        return prep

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
    cams = [stage.camera(plan.camera, t, plan.width, plan.height, plan.conform) for t in picks]  # loop: 3 frames
    return all(same_camera(cams[0], c) for c in cams[1:])


def shaded_frame(stage, t: float):
    """The stage's FrameScene at ``t`` with its materials and lights, and the warnings reading them gave.

    What every render of a frame starts from (``scenesem render``, ``run``'s tasks, the bench).
    """
    from semantics_cli.usd.shading import read_lights, read_materials

    frame = stage.frame(t)
    mat_warn: list[str] = []
    materials, mat_index = read_materials(stage.stage, stage.material_binding_paths(), t, mat_warn)
    lights, light_warn = read_lights(stage.stage, t)
    frame.materials = materials
    frame.material_index = mat_index
    frame.lights = lights
    return frame, list(mat_warn) + list(light_warn)


def render_sequence(cfg: RenderJobConfig, progress: Progress | None = None) -> RenderReport:
    """Render every planned frame; see :class:`RenderJobConfig`."""
    session = RenderSession(cfg)
    plan = session.plan
    report = RenderReport(notes=session.notes, encoding=plan.encoding.name if plan.encoding is not None else None)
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
    if session.motion is not None and session.motion.extra_centre_traces:
        report.notes.append(motion_note(session.motion.extra_centre_traces))
    return report


def motion_note(count: int) -> str:
    """The note saying how many neighbour frames were traced for the motion AOV alone."""
    return (f"motion: {count} neighbour frame(s) traced for their pixel-centre pass alone (not rendered: the "
            "first/last frame's outer neighbour, or frames further apart than --motion-step)")
