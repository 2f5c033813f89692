"""``scenesem run``: encode once, then render + decode every frame as Dask tasks.

Frames are independent, so they scale out on Dask distributed: by default a
local cluster on loopback with one single-threaded worker process per core, or
an existing cluster given by ``scheduler`` (``tls://host:8786``); see
:mod:`semantics_cli.pipeline.cluster`. Workers need scenesem installed and the
same paths to the scene and OUT_DIR (a shared file system).

OUT_DIR layout::

    <stem>.encoded.usda          the encoding (sublayers the scene)
    renders/<stem>.####.exr      one multi-part EXR per frame
    semantics/<stem>.####.json   one semantics JSON per frame
    semantics/index.jsonl        the sequence index (one line per frame)
    <stem>.sheet.png             contact sheet of the first frame
    run.json                     manifest: inputs with hashes, options, versions, per-frame status, timings

Every file is written to a temporary name and renamed. A task that raises is
retried ``retries`` times, then reported by frame. ``resume`` keeps finished
frames whose files read back valid and redoes the rest; a lock file keeps two
runs out of one OUT_DIR.

Warnings (what the pipeline approximated) are said once per run: the encode's
(the stage's reading) as soon as it is done, the renders' when the frames are
done; each task sends back the new warnings of its worker's render session
(``RunFrameResult.warnings``). Each distinct line is shown once, lines many
prims share folded into one (:func:`semantics_cli.model.warning_lines.summarize`);
run.json keeps the lines shown (``warnings``) and every distinct line
(``warning_details``).

This module is the run itself (:class:`RunConfig`, :func:`run_pipeline`, the
encode it reuses or redoes, the memory check before anything starts); its parts
live beside it and are handed on from here: OUT_DIR's paths, lock and stale
temporaries in :mod:`~semantics_cli.pipeline.run_outdir`, the Dask tasks and
their retries in :mod:`~semantics_cli.pipeline.run_tasks`, the report, the index and
``run.json`` in :mod:`~semantics_cli.pipeline.run_manifest`.
"""

from __future__ import annotations

import contextlib
import os
import time as _time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from semantics_cli.errors import ScenesemError
from semantics_cli.io.digest import file_sha256
from semantics_cli.model.frames import outside_range_warning, parse_frames
from semantics_cli.model.progress import Progress
from semantics_cli.model.subdiv.levels import SubdivisionOptions, options_for_level
from semantics_cli.model.warning_lines import summarize
from semantics_cli.pipeline.cluster import ClusterConfig, RunCluster
from semantics_cli.pipeline.decode import DecodeConfig
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, beauty_path_note
from semantics_cli.pipeline.run_manifest import RunReport, write_index, write_manifest
from semantics_cli.pipeline.run_outdir import (
    LOCK_NAME,
    OutDirLock,
    RunPaths,
    check_inside,
    remove_stale_temps,
)
from semantics_cli.pipeline.run_tasks import (
    FrameJob,
    RunFrameResult,
    batch_size,
    frame_task,
    frames_task,
    run_frames,
    warm_up,
    warm_up_workers,
)
from semantics_cli.usd.schema import encoding_meta

__all__ = [
    "LOCK_NAME",
    "FrameJob",
    "OutDirLock",
    "RunConfig",
    "RunFrameResult",
    "RunPaths",
    "RunReport",
    "batch_size",
    "check_inside",
    "check_run_memory",
    "frame_task",
    "frames_task",
    "run_pipeline",
    "warm_up",
]

Announce = Callable[[str], None]  # shows a line at once: the dashboard's address, warnings


@dataclass(frozen=True)
class RunConfig:
    """Options of ``scenesem run``: the encode, render and decode configs it runs, and the cluster it runs on.

    The stage configs' own paths are the run's (:class:`RunPaths`); build one with
    :meth:`of`, which fills them in from SCENE and OUT_DIR.
    """

    scene: Path
    out_dir: Path
    encode: EncodeConfig
    render: RenderJobConfig
    decode: DecodeConfig
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    retries: int = 2
    resume: bool = False
    batch: int = 0  # frames per Dask task; 0 = about four tasks per worker (see batch_size)
    #: per worker (and for the encode in this process), bytes; None: the default (see pipeline.limits)
    max_memory: int | None = None

    @property
    def paths(self) -> RunPaths:
        return RunPaths.of(self.scene, self.out_dir)

    @classmethod
    def of(
        cls,
        scene: Path,
        out_dir: Path,
        *,
        frames: str | None = None,
        name: str | None = None,
        resume: bool = False,
        retries: int = 2,
        batch: int = 0,
        encode: dict | None = None,
        render: dict | None = None,
        decode: dict | None = None,
        max_memory: int | None = None,
        **cluster,
    ) -> RunConfig:
        """A run of ``scene`` into ``out_dir``; ``encode``/``render``/``decode`` hold each stage's own options.

        ``frames``, ``name`` and ``resume`` are the run's and go to every stage;
        ``cluster`` holds :class:`~semantics_cli.pipeline.cluster.ClusterConfig`'s fields
        (``scheduler``, ``workers``, ``dashboard``, ``tls``, ``timeout``); ``batch`` is frames per task
        (0: :func:`batch_size` chooses).
        """
        scene, out_dir = Path(scene), Path(out_dir)
        paths = RunPaths.of(scene, out_dir)
        return cls(
            scene=scene,
            out_dir=out_dir,
            encode=EncodeConfig(scene=scene, output=paths.encoded, frames=frames, name=name, max_memory=max_memory,
                                **(encode or {})),
            # the tasks' memory is checked once, here, per worker (render + decode in one process)
            render=RenderJobConfig(scene=paths.encoded, output=paths.renders, frames=frames, name=name,
                                   workers=1, resume=resume, max_memory=max_memory, memory_check=False,
                                   **(render or {})),
            decode=DecodeConfig(encoded=paths.encoded, renders=paths.renders, output=paths.semantics,
                                frames=frames, name=name, index=paths.index, **(decode or {})),
            cluster=ClusterConfig(**cluster),
            retries=retries,
            resume=resume,
            batch=batch,
            max_memory=max_memory,
        )


def _encode_if_needed(cfg: RunConfig, notes: list[str], warnings: list[str]) -> float:
    """Encode unless ``resume`` finds a matching encoding that holds every requested frame; the encode's
    warnings (the stage's: what its reading approximated) go to ``warnings``.

    When a matching encoding lacks some requested frames (the next chunk of a
    batch), the stage is re-encoded over the union of both frame sets: codes are
    a function of the frame alone, so frames rendered earlier stay valid.
    """
    enc_cfg = cfg.encode
    enc_path = Path(enc_cfg.output)
    frames = enc_cfg.frames
    if cfg.resume and enc_path.exists() and _encoding_matches(enc_cfg):
        have = list(encoding_meta(enc_path, enc_cfg.name).frames)
        if enc_cfg.frames is None:
            notes.append(f"kept the existing encoding {enc_path}")
            return 0.0
        want = parse_frames(enc_cfg.frames, 0.0, 0.0)
        if set(want) <= set(have):
            notes.append(f"kept the existing encoding {enc_path}")
            return 0.0
        frames = ",".join(repr(t) for t in sorted(set(have) | set(want)))
        notes.append(f"re-encoded {enc_path} over {len(set(have) | set(want))} frames to add the requested ones")
    t0 = _time.perf_counter()
    warnings.extend(encode_scene(replace(enc_cfg, frames=frames)).warnings)
    return _time.perf_counter() - t0


def _encoding_matches(cfg: EncodeConfig) -> bool:
    """True when the layer at ``cfg.output`` was encoded with ``cfg``'s options from today's scene."""
    try:
        meta = encoding_meta(cfg.output, cfg.name)
    except ScenesemError:
        return False
    if (meta.bits, meta.layout, meta.method) != (cfg.bits, cfg.layout, cfg.method):
        return False
    if cfg.resolution and meta.resolution != tuple(cfg.resolution):
        return False
    if cfg.camera and meta.camera != cfg.camera:
        return False
    if SubdivisionOptions.of_record(meta.subdivision) != (options_for_level(cfg.subdivision_level)
                                                          or SubdivisionOptions()):
        return False
    return meta.source_sha256 in (None, file_sha256(Path(cfg.scene)))


def _encoded_frames(enc_path: Path, name: str | None, spec: str | None) -> tuple[list[float], str]:
    """The frames to process (the requested ones, else all encoded) and the encoding name."""
    meta = encoding_meta(enc_path, name)
    return (parse_frames(spec, 0.0, 0.0) if spec else list(meta.frames)), meta.name


def run_pipeline(cfg: RunConfig, progress: Progress | None = None, announce: Announce | None = None) -> RunReport:
    """Encode once, then render + decode all frames on Dask; write the manifest.

    ``announce`` shows a line as soon as it is known (the dashboard's address,
    ``warning: ...``); warnings are also in the report and the manifest. A run that
    stops before writing anything (a stage that does not open, a memory refusal)
    removes the OUT_DIR it created: no empty folder is left behind.
    """
    created = Path(cfg.out_dir).absolute()
    if created.exists():
        created = None
    else:  # the outermost folder this run creates (mkdir makes the missing parents too)
        while not created.parent.exists() and created.parent != created:
            created = created.parent
    try:
        return _run_pipeline(cfg, progress, announce)
    except BaseException:
        if created is not None:
            _remove_if_empty(created)
        raise


def _remove_if_empty(folder: Path) -> None:
    """Remove ``folder`` and the empty folders under it when no file was written there."""
    try:
        subdirs = sorted(folder.rglob("*"), key=lambda p: len(p.parts), reverse=True)
        if any(not p.is_dir() for p in subdirs):
            return
        for p in subdirs:  # the run's own few subfolders (renders/, semantics/), deepest first
            p.rmdir()
        folder.rmdir()
    except OSError:  # someone else wrote there meanwhile: leave it
        return


def _run_pipeline(cfg: RunConfig, progress: Progress | None, announce: Announce | None) -> RunReport:
    try:
        from dask.distributed import as_completed  # noqa: F401 - fail early with the install hint
    except ImportError as exc:  # pragma: no cover - dask is a declared dependency of `run`
        raise ScenesemError("scenesem run needs dask and distributed: pip install 'scenesem[dist]'") from exc

    out = Path(cfg.out_dir)
    if not Path(cfg.scene).is_file():
        raise ScenesemError(f"scene not found: {cfg.scene}")
    if "mask" not in cfg.render.aovs:
        raise ScenesemError(f"scenesem run decodes the mask AOV, but --aovs is {','.join(cfg.render.aovs)}: "
                            "add mask (e.g. --aovs mask,id for the semantics alone)")
    if cfg.render.compression != "zip":  # fail before encoding, not in every frame's task
        from semantics_cli.io.exr import check_codec_available

        check_codec_available(cfg.render.compression)
    if cfg.render.denoise:  # fail before encoding, not in every frame's task
        from semantics_cli.render.denoise import require_denoiser

        require_denoiser()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenesemError(f"cannot create {out}: {exc.strerror}") from None
    paths = cfg.paths
    check_inside(out, paths.all())
    report = RunReport(out_dir=out)

    def warn(message: str) -> None:
        report.warnings.append(message)
        report.warning_details.append(message)
        if announce:
            announce(f"warning: {message}")

    def warn_all(lines: list[str]) -> None:
        """Show the lines not shown yet, those many prims share folded into one (``summarize``)."""
        shown = set(report.warning_details)
        new = [w for w in dict.fromkeys(lines) if w not in shown]
        report.warning_details.extend(new)
        for line in summarize(new):  # loop over the folded lines (a handful)
            report.warnings.append(line)
            if announce:
                announce(f"warning: {line}")

    t_wall = _time.perf_counter()
    if "motion" in cfg.render.aovs:
        from semantics_cli.pipeline.motion import rules_note
        from semantics_cli.usd.stage import authored_time_range

        report.notes.append(rules_note(cfg.render.motion_step, authored_time_range(cfg.scene)))
    with OutDirLock(out):
        remove_stale_temps(out)  # left by a killed run or a lost worker; nobody else writes here now
        _check_frames(cfg, warn)
        report.memory = check_run_memory(cfg)  # before the cluster starts or anything is encoded
        t_cluster = _time.perf_counter()
        cluster = RunCluster(cfg.cluster, warn)
        warming: list = []

        def started(c: RunCluster) -> None:  # in the starting thread: the local workers import the task code
            report.cluster_seconds = _time.perf_counter() - t_cluster
            warming.extend(warm_up_workers(c))

        stage_warnings: list[str] = []
        with contextlib.closing(cluster):  # closed whatever happens below (entered by one of the two branches)
            if cfg.cluster.scheduler:  # an existing cluster first: a scheduler that refuses us fails the run early
                cluster.__enter__()
                started(cluster)
                report.encode_seconds = _encode_if_needed(cfg, report.notes, stage_warnings)
            else:  # the local cluster's workers start in processes of their own while the stage is encoded
                wait = cluster.start_in_background(started)
                try:
                    report.encode_seconds = _encode_if_needed(cfg, report.notes, stage_warnings)
                except BaseException:
                    wait(False)
                    raise
                wait()
            warn_all(stage_warnings)  # what reading the stage approximated, before any frame is rendered
            client = cluster.client
            report.scheduler, report.dashboard, report.tls = cluster.address, cluster.dashboard, cluster.tls
            if cluster.dashboard and announce:
                announce(f"dashboard: {cluster.dashboard}")
            times, enc_name = _encoded_frames(paths.encoded, cfg.encode.name, cfg.encode.frames)
            job = FrameJob(
                render=replace(cfg.render, scene=paths.encoded.resolve(), output=str(Path(paths.renders).resolve()),
                               name=enc_name, frames=None),
                semantics=str(Path(paths.semantics).resolve()),
                name=enc_name, cutoff=cfg.decode.cutoff, strict=cfg.decode.strict, resume=cfg.resume,
            )  # fmt: skip
            t_wait = _time.perf_counter()
            cluster.wait_for_workers()
            report.workers = cluster.workers
            report.cluster_seconds += _time.perf_counter() - t_wait
            if progress:
                progress(0, total=len(times))
            t_frames = _time.perf_counter()
            results = run_frames(client, job, times, report.workers, progress, cfg.retries, cfg.batch)
            report.frames_seconds = _time.perf_counter() - t_frames
            warming.clear()
            closing = cluster.close_in_background()  # while the index, sheet and manifest are written
        try:
            report.frames = [results[t] for t in times]
            # what the workers' renders approximated (materials, lights, ...), each distinct line once
            warn_all([w for f in report.frames for w in f.warnings])
            note = beauty_path_note([f.beauty_path for f in report.frames if f.status == "done"])
            if note:
                report.notes.append(note)
            remove_stale_temps(out)  # a worker killed mid-write leaves its temp file behind
            write_index(report, paths.index)
            done = [f for f in report.frames if f.exr and f.status != "failed"]
            if done:
                try:
                    from semantics_cli.pipeline.sheet import write_sheet

                    write_sheet(done[0].exr, paths.sheet)
                except ScenesemError as exc:
                    report.notes.append(f"no contact sheet: {exc}")
        finally:
            closing.join()
        report.wall_seconds = _time.perf_counter() - t_wall
        write_manifest(Path(cfg.scene), asdict(cfg), report, paths)
    return report


def check_run_memory(cfg: RunConfig) -> dict:
    """Estimate the encode (this process) and a frame task (render + decode, per worker); refuse over the limit.

    The per-worker limit is ``--max-memory``, else the default share of this machine's
    memory divided among the local workers (an existing cluster's workers: the share of
    this machine's memory, theirs being unknown before connecting).
    """
    from semantics_cli.model.info import pick_resolution
    from semantics_cli.model.memory import estimate_encode, estimate_render
    from semantics_cli.pipeline.limits import check_memory
    from semantics_cli.usd.stage import StageScene

    stage = StageScene.open(cfg.scene)
    settings = stage.render_settings()
    width, height = pick_resolution(cfg.encode.resolution, settings.resolution if settings else None)
    try:
        times = parse_frames(cfg.encode.frames, stage.start_time, stage.end_time)
    except ValueError as exc:
        raise ScenesemError(str(exc)) from exc
    counts = stage.geometry_counts(times[0] if times else None)
    local = 0 if cfg.cluster.scheduler else (cfg.cluster.workers or (os.cpu_count() or 1))
    per = "per worker" if cfg.max_memory else ""
    task = check_memory("each frame task (render and decode in one worker)",
                        estimate_render(counts, width, height, cfg.render.aovs, 1, decode=True), cfg.max_memory,
                        share_of=max(1, local), per=per)
    encode = check_memory("encoding", estimate_encode(counts, width, height, cfg.encode.method, len(times),
                                                      cfg.encode.samples), cfg.max_memory)
    return {"encode": encode, "task": task}


def _check_frames(cfg: RunConfig, warn: Callable[[str], None]) -> None:
    """Warn once when ``--frames`` reaches outside the scene's authored time range (before any work)."""
    from semantics_cli.usd.stage import authored_time_range

    spec = cfg.encode.frames
    if spec is None:
        return
    warning = outside_range_warning(spec, parse_frames(spec, 0.0, 0.0), authored_time_range(cfg.scene))
    if warning:
        warn(warning)
