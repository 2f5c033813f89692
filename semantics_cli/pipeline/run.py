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
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import socket
import time as _time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from semantics_cli import __version__
from semantics_cli.errors import ScenesemError
from semantics_cli.io.atomic import TEMP_TAG, parse_temp_name, pid_alive, write_text
from semantics_cli.io.digest import file_sha256
from semantics_cli.io.imagefile import set_threads
from semantics_cli.model.frames import expand_pattern, outside_range_warning, parse_frames
from semantics_cli.model.progress import Progress
from semantics_cli.model.subdiv.levels import SubdivisionOptions, options_for_level
from semantics_cli.model.warning_lines import summarize
from semantics_cli.pipeline.cluster import ClusterConfig, RunCluster
from semantics_cli.pipeline.decode import DecodeConfig, decode_frame_files
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, RenderSession
from semantics_cli.render.memory import tune_allocator
from semantics_cli.usd.schema import encoding_meta

LOCK_NAME = ".scenesem.lock"
Announce = Callable[[str], None]  # shows a line at once: the dashboard's address, warnings


@dataclass(frozen=True)
class RunPaths:
    """Where a run writes inside OUT_DIR (see the module docstring)."""

    encoded: Path
    renders: str
    semantics: str
    index: Path
    sheet: Path
    manifest: Path

    @classmethod
    def of(cls, scene: Path, out_dir: Path) -> RunPaths:
        stem = Path(scene).name.split(".")[0]
        out = Path(out_dir)
        return cls(
            encoded=out / f"{stem}.encoded.usda",
            renders=str(out / "renders" / f"{stem}.####.exr"),
            semantics=str(out / "semantics" / f"{stem}.####.json"),
            index=out / "semantics" / "index.jsonl",
            sheet=out / f"{stem}.sheet.png",
            manifest=out / "run.json",
        )

    def all(self) -> list[Path | str]:
        return [getattr(self, f.name) for f in fields(self)]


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


@dataclass(frozen=True)
class FrameJob:
    """What a Dask task needs to render and decode frames of one run (absolute paths)."""

    render: RenderJobConfig
    semantics: str
    name: str
    cutoff: float
    strict: bool
    resume: bool


@dataclass
class RunFrameResult:
    """One frame of a run, as the manifest and the index record it."""

    frame: float
    status: str  # "done", "kept", "failed"
    exr: str | None = None
    json: str | None = None
    verified: bool | None = None
    render_seconds: float = 0.0
    decode_seconds: float = 0.0
    task_seconds: float = 0.0
    worker: str | None = None
    error: str | None = None
    attempts: int = 1  # tasks run for this frame (1 + retries used)
    subdivision_seconds: float = 0.0  # refining subdivision surfaces (part of render_seconds)
    #: warnings the worker's render session raised since its last frame (gathered into the run's, not per frame)
    warnings: list[str] = field(default_factory=list)
    skinning_seconds: float = 0.0  # of render_seconds: UsdSkel skinning while the frame was read


@dataclass
class RunReport:
    out_dir: Path
    frames: list[RunFrameResult] = field(default_factory=list)
    encode_seconds: float = 0.0
    cluster_seconds: float = 0.0  # starting (or connecting to) the cluster
    frames_seconds: float = 0.0  # first submit to last result
    wall_seconds: float = 0.0
    workers: int = 0
    scheduler: str | None = None  # the scheduler's address
    dashboard: str | None = None  # the local cluster's dashboard link, when asked for
    tls: bool = False
    notes: list[str] = field(default_factory=list)
    #: the warning lines shown on the console, in order (lines many prims share folded: ``model.warning_lines``)
    warnings: list[str] = field(default_factory=list)
    #: the memory estimates and limits: ``encode`` (this process) and ``task`` (per worker)
    memory: dict | None = None
    #: every distinct warning raised, unfolded (encode, the workers' renders, the cluster)
    warning_details: list[str] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        ok = all(f.status in ("done", "kept") and f.verified for f in self.frames)
        return 0 if ok and self.frames else 1


# ----------------------------------------------------------------------- paths
def check_inside(out_dir: Path, paths) -> None:
    """Refuse output paths that would resolve outside OUT_DIR."""
    root = Path(out_dir).resolve()
    for p in paths:
        q = Path(expand_pattern(str(p), 0.0)).resolve()
        if root != q and root not in q.parents:
            raise ScenesemError(f"output {p} would be written outside {out_dir}")


# ------------------------------------------------------------------------ lock
class OutDirLock:
    """An exclusive lock file in OUT_DIR; a stale lock (dead process on this host) is taken over."""

    def __init__(self, out_dir: Path):
        self.path = Path(out_dir) / LOCK_NAME
        self.held = False

    def __enter__(self):
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": _time.time()}
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                if self._stale():
                    self.path.unlink(missing_ok=True)
                    continue
                owner = self._owner()
                raise ScenesemError(
                    f"another scenesem run (pid {owner.get('pid')} on {owner.get('host')}) is writing into "
                    f"{self.path.parent}; wait for it, or delete {self.path} if it is dead"
                ) from None
            except PermissionError:
                raise ScenesemError(f"cannot write into {self.path.parent}: permission denied") from None
            except OSError as exc:
                raise ScenesemError(f"cannot write into {self.path.parent}: {exc.strerror}") from None
            with os.fdopen(fd, "w") as fh:
                json.dump(me, fh)
            self.held = True
            return self
        raise ScenesemError(f"could not take the lock {self.path}")

    def _owner(self) -> dict:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}

    def _stale(self) -> bool:
        owner = self._owner()
        if owner.get("host") != socket.gethostname() or not isinstance(owner.get("pid"), int):
            return False
        return not pid_alive(owner["pid"])

    def __exit__(self, *exc):
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False


# ------------------------------------------------------------------ the tasks
_SESSIONS: dict = {}  # per worker process: (job's render config, encoded layer's mtime) -> RenderSession


def _session(job: FrameJob):
    """The worker's RenderSession for this job (the stage is opened once per process)."""
    key = (job.render, Path(job.render.scene).stat().st_mtime_ns)
    if key not in _SESSIONS:
        _SESSIONS.clear()
        _SESSIONS[key] = RenderSession(job.render)
    return _SESSIONS[key]


def frame_task(job: FrameJob, t: float) -> RunFrameResult:
    """Render and decode one frame; raises on failure (run_pipeline retries it)."""
    tune_allocator()  # once per process; undoes Dask's MALLOC_TRIM_THRESHOLD_ (tasks ran 2-3x slower)
    set_threads(1)  # one single-threaded worker per core: EXR codecs must not take the other's core
    t0 = _time.perf_counter()
    session = _session(job)
    res = session.render(t, keep_parts=True)
    t1 = _time.perf_counter()
    # a frame just rendered is decoded from the parts written and the scene rendered (the same JSON as reading
    # the file and the stage back)
    verified, json_path = decode_frame_files(
        encoded=Path(job.render.scene), exr=res.path, output=job.semantics, time=t, name=job.name,
        cutoff=job.cutoff, strict=job.strict, resume=job.resume, parts=res.parts, scene=res.scene,
    )  # fmt: skip
    t2 = _time.perf_counter()
    return RunFrameResult(
        frame=t, status="kept" if res.skipped else "done", exr=str(res.path), json=str(json_path),
        verified=bool(verified), render_seconds=t1 - t0, decode_seconds=t2 - t1, task_seconds=t2 - t0,
        worker=f"{socket.gethostname()}:{os.getpid()}", warnings=session.new_warnings(),
        subdivision_seconds=res.subdivision_seconds,
        skinning_seconds=res.skinning_seconds,
    )  # fmt: skip


def frames_task(job: FrameJob, times: list[float]) -> list[RunFrameResult | str]:
    """Render and decode several frames in one task: a result per frame, or its error as one line.

    Frames of a second or less cost about as much in Dask's task overhead as in
    work, so :func:`run_pipeline` hands each task a batch. A frame that raises
    does not stop the batch: its one-line error comes back in its place and the
    client retries that frame alone (:func:`frame_task`).
    """
    out: list[RunFrameResult | str] = []
    for t in times:  # loop over the batch's frames
        try:
            out.append(frame_task(job, t))
        except Exception as exc:  # noqa: BLE001 - reported per frame, retried alone by the client
            out.append(_one_line(exc))
    return out


def warm_up() -> None:
    """Import what a frame task runs (a worker's first task would otherwise import it: about a second)."""
    import semantics_cli.io.exr  # noqa: F401 - imported for the side effect of loading
    import semantics_cli.pipeline.semantics.geometry  # noqa: F401
    import semantics_cli.render  # noqa: F401
    import semantics_cli.render.accel_embree  # noqa: F401
    import semantics_cli.render.kernels  # noqa: F401
    import semantics_cli.usd.shading  # noqa: F401
    import semantics_cli.usd.stage  # noqa: F401


def _warm_up_workers(cluster: RunCluster) -> list:
    """One :func:`warm_up` per worker of the local cluster, not waited for (the frames queue behind them).

    Only the local cluster's workers, which run this installation: an existing
    cluster's workers may come and go, and import on their first frame.
    """
    if cluster.cluster is None:
        return []
    workers = list(cluster.client.scheduler_info().get("workers", {}))
    tag = f"{os.getpid()}-{_time.time_ns()}"
    return [cluster.client.submit(warm_up, pure=False, workers=[w], allow_other_workers=False,
                                  key=f"warm-up-{i}-{tag}") for i, w in enumerate(workers)]  # loop over workers


def _one_line(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return f"{type(exc).__name__}: {msg}"


def batch_size(frames: int, workers: int, requested: int = 0) -> int:
    """Frames per task: ``requested`` if positive, else about four tasks per worker, at most 32 frames.

    Four tasks per worker keep the load balanced when frames differ in cost (and
    the last tasks short); 32 bounds what a lost worker takes with it.
    """
    if requested > 0:
        return requested
    return max(1, min(32, -(-frames // (4 * max(workers, 1)))))


# --------------------------------------------------------------------- helpers
def _versions() -> dict:
    """Installed versions of scenesem's dependencies (package metadata, nothing imported)."""
    from importlib import metadata

    out = {"scenesem": __version__, "python": platform.python_version()}
    for dist in ("numpy", "usd-core", "OpenImageIO", "embreex", "click", "dask", "distributed"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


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


# ------------------------------------------------------------------------ run
def run_pipeline(cfg: RunConfig, progress: Progress | None = None, announce: Announce | None = None) -> RunReport:
    """Encode once, then render + decode all frames on Dask; write the manifest.

    ``announce`` shows a line as soon as it is known (the dashboard's address,
    ``warning: ...``); warnings are also in the report and the manifest.
    """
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
        _remove_stale_temps(out)  # left by a killed run or a lost worker; nobody else writes here now
        _check_frames(cfg, warn)
        report.memory = check_run_memory(cfg)  # before the cluster starts or anything is encoded
        t_cluster = _time.perf_counter()
        cluster = RunCluster(cfg.cluster, warn)
        warming: list = []

        def started(c: RunCluster) -> None:  # in the starting thread: the local workers import the task code
            report.cluster_seconds = _time.perf_counter() - t_cluster
            warming.extend(_warm_up_workers(c))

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
            results = _run_frames(client, job, times, cfg, report.workers, progress)
            report.frames_seconds = _time.perf_counter() - t_frames
            warming.clear()
            closing = cluster.close_in_background()  # while the index, sheet and manifest are written
        try:
            report.frames = [results[t] for t in times]
            # what the workers' renders approximated (materials, lights, ...), each distinct line once
            warn_all([w for f in report.frames for w in f.warnings])
            _remove_stale_temps(out)  # a worker killed mid-write leaves its temp file behind
            _write_index(report, paths.index)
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
        _write_manifest(cfg, report, paths)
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


def _run_frames(client, job: FrameJob, times: list[float], cfg: RunConfig, workers: int,
                progress: Progress | None) -> dict[float, RunFrameResult]:
    """Every frame's result: batches of frames as tasks, then each failed frame alone while retries are left.

    A frame gets ``1 + retries`` attempts in all, as when every frame was its own
    task: the first inside its batch, the rest as single-frame tasks. Retries are
    made here, not by Dask, so ``run.json`` records each frame's attempts (a batch
    lost with its worker is rerun by Dask and does not count).
    """
    from dask.distributed import as_completed

    size = batch_size(len(times), workers, cfg.batch)
    tag = f"{os.getpid()}-{_time.time_ns()}"
    attempts = dict.fromkeys(times, 1)
    futures = {client.submit(frames_task, job, times[i : i + size], pure=False, key=f"frames-{times[i]:g}-{tag}"):
               times[i : i + size] for i in range(0, len(times), size)}  # fmt: skip
    results: dict[float, RunFrameResult] = {}
    pending = as_completed(list(futures))
    for fut in pending:
        batch = futures.pop(fut)
        try:
            outcome = fut.result()
        except Exception as exc:  # noqa: BLE001 - the whole task failed: reported per frame
            outcome = [_one_line(exc)] * len(batch)
        if isinstance(outcome, RunFrameResult):  # a single-frame retry
            outcome = [outcome]
        for t, res in zip(batch, outcome, strict=True):
            if isinstance(res, RunFrameResult):
                res.attempts = attempts[t]
                results[t] = res
            elif attempts[t] <= cfg.retries:
                if progress:
                    progress(0, info=f"frame {t:g} failed on attempt {attempts[t]} ({res}): retrying")
                attempts[t] += 1
                again = client.submit(frame_task, job, t, pure=False, key=f"frame-{t:g}-{attempts[t]}-{tag}")
                futures[again] = [t]
                pending.add(again)
                continue
            else:
                results[t] = RunFrameResult(frame=t, status="failed", error=res, attempts=attempts[t])
            if progress:
                progress(1)
    return results


def _remove_stale_temps(out: Path) -> int:
    """Delete every temporary file of an interrupted atomic write under OUT_DIR.

    Called under the OUT_DIR lock, so no other run writes here: a temp of any
    pid (also of a worker on another host) belongs to a dead writer.
    """
    removed = 0
    for sub in (out, out / "renders", out / "semantics"):
        for p in sub.glob(f".*.{TEMP_TAG}*") if sub.is_dir() else ():
            if parse_temp_name(p.name) is not None:
                p.unlink(missing_ok=True)
                removed += 1
    return removed


def _write_index(report: RunReport, path: Path) -> None:
    lines = [json.dumps({"frame": f.frame, "status": f.status, "exr": f.exr, "json": f.json,
                         "verified": f.verified, "error": f.error}, sort_keys=True) for f in report.frames]
    write_text(path, "\n".join(lines) + "\n")


def _plain(value):
    """Dataclass fields -> JSON values (paths as strings, tuples as lists)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return str(value) if isinstance(value, Path) else value


def _mean_skinning(frames: list[RunFrameResult]) -> float:
    """Mean UsdSkel skinning seconds of the frames rendered in this run (0 without skinned prims)."""
    done = [f.skinning_seconds for f in frames if f.status == "done"]
    return float(sum(done) / len(done)) if done else 0.0


def _write_manifest(cfg: RunConfig, report: RunReport, paths: RunPaths) -> None:
    scene = Path(cfg.scene)
    options = _plain(asdict(cfg))
    manifest = {
        "schema": "scenesem.run/1",
        "inputs": {"scene": {"path": str(scene.resolve()), "sha256": file_sha256(scene)}},
        "encoded": {"path": str(paths.encoded), "sha256": file_sha256(paths.encoded)},
        "options": options,
        "versions": _versions(),
        "workers": report.workers,
        "cluster": {"scheduler": report.scheduler, "dashboard": report.dashboard, "tls": report.tls},
        "timings": {"encode_seconds": report.encode_seconds, "cluster_seconds": report.cluster_seconds,
                    "frames_seconds": report.frames_seconds, "wall_seconds": report.wall_seconds,
                    "subdivision_seconds": sum(f.subdivision_seconds for f in report.frames),
                    "skinning_seconds_per_frame": _mean_skinning(report.frames)},
        "frames": [{k: v for k, v in asdict(f).items() if k != "warnings"} for f in report.frames],
        "notes": report.notes,
        "warnings": report.warnings,
        "memory": report.memory,
        "warning_details": report.warning_details,
        "exit_code": report.exit_code,
    }
    write_text(paths.manifest, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
