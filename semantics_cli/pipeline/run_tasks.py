"""The Dask side of ``scenesem run``: the frame job, the tasks workers run, and their scheduling with retries.

A :class:`FrameJob` is what a task needs (absolute paths, the render config);
:func:`frame_task` renders and decodes one frame in the worker's
:class:`~semantics_cli.pipeline.render.RenderSession` (one per process and
job), :func:`frames_task` a batch of them (:func:`batch_size` frames per task),
and :func:`run_frames` submits the batches and retries each failed frame alone
while retries are left, so every frame's attempts are counted here, not by
Dask. :func:`warm_up` imports the task code on the local cluster's workers while
the stage is encoded. Each task sends back its :class:`RunFrameResult`, with the
new warnings of its worker's render session.
"""

from __future__ import annotations

import os
import socket
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

from semantics_cli.io.imagefile import set_threads
from semantics_cli.model.progress import Progress
from semantics_cli.pipeline.cluster import RunCluster
from semantics_cli.pipeline.decode import decode_frame_files
from semantics_cli.pipeline.render import RenderJobConfig, RenderSession
from semantics_cli.render.memory import tune_allocator

__all__ = [
    "FrameJob",
    "RunFrameResult",
    "batch_size",
    "frame_task",
    "frames_task",
    "one_line",
    "run_frames",
    "warm_up",
    "warm_up_workers",
]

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
    #: how the beauty's paths were traced: "fused", "wavefront: <why>" (the same image, slower), "" (no beauty)
    beauty_path: str = ""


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
        skinning_seconds=res.skinning_seconds, beauty_path=res.beauty_path,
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
            out.append(one_line(exc))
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


def warm_up_workers(cluster: RunCluster) -> list:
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


def one_line(exc: BaseException) -> str:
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


def run_frames(client, job: FrameJob, times: list[float], workers: int, progress: Progress | None,
               retries: int = 2, batch: int = 0) -> dict[float, RunFrameResult]:
    """Every frame's result: batches of frames as tasks, then each failed frame alone while retries are left.

    A frame gets ``1 + retries`` attempts in all, as when every frame was its own
    task: the first inside its batch, the rest as single-frame tasks. Retries are
    made here, not by Dask, so ``run.json`` records each frame's attempts (a batch
    lost with its worker is rerun by Dask and does not count).
    """
    from dask.distributed import as_completed

    size = batch_size(len(times), workers, batch)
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
            outcome = [one_line(exc)] * len(batch)
        if isinstance(outcome, RunFrameResult):  # a single-frame retry
            outcome = [outcome]
        for t, res in zip(batch, outcome, strict=True):
            if isinstance(res, RunFrameResult):
                res.attempts = attempts[t]
                results[t] = res
            elif attempts[t] <= retries:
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
