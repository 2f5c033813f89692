"""Running tiles on several cores: worker processes or threads.

Tiles (``integrator.plan_tiles``) depend only on the image size and the
config, every sample is a pure function of (seed, frame, pixel, sample,
dimension), and each pixel's samples are accumulated inside one tile in a
fixed order; so the image is bit-identical for any worker count and any
scheduling order.

``RenderPool(workers, "process")`` (default) starts ``workers`` spawned
processes once; each keeps its own accelerator across frames, so its static
Embree scene is built once per worker and only dynamic objects are rebuilt
per frame. A frame is sent to every worker once; tiles are then handed out
dynamically (two in flight per worker) and come back as small per-tile
arrays. ``RenderPool(workers, "thread")`` shares one accelerator between
threads (embreex and large numpy operations release the GIL, the rest of
the Python-level shading does not).

Measured on this 2-core machine (640x360, 16 spp, max depth 8, beauty only,
camera samples/s, best of two idle runs):

==============================  ========  =========  ===========
frame                           1 worker  2 threads  2 processes
==============================  ========  =========  ===========
data/table.usda (10,082 tris)   0.69 M    0.93 M     1.24 M
testscenes.table_frame (9,980)  0.98 M    1.34 M     1.69 M
==============================  ========  =========  ===========

so processes are the default. Spawned workers re-import the caller's main
module: scripts that render with ``workers > 1`` need the usual
``if __name__ == "__main__":`` guard (the ``scenesem`` CLI has it).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
from collections import deque
from concurrent.futures import ThreadPoolExecutor

from semantics_cli.errors import RenderError
from semantics_cli.model.scene import Camera, FrameScene
from semantics_cli.render.accel import make_accelerator

#: Seconds to wait for a worker message before checking the workers are alive.
_POLL_SECONDS = 5.0
_IN_FLIGHT = 2
#: Environment given to worker processes: one BLAS/OpenMP thread each (the pool is the parallelism).
_WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _worker_main(worker_id: int, inbox, outbox, backend: str) -> None:
    """Worker process loop: ('job', ...) sets the frame, ('task', ...) traces a tile, ('stop',) ends."""
    from semantics_cli.render.integrator import FrameContext

    accel = None
    ctx = None
    job = -1
    while True:
        msg = inbox.get()
        if msg[0] == "stop":
            return
        try:
            if msg[0] == "job":
                _, job, frame, camera, config = msg
                if accel is None:
                    accel = make_accelerator(None, backend)
                accel.update(frame)
                ctx = FrameContext(frame, camera, config, accel)
                outbox.put(("ready", worker_id, job, ctx.lights.warnings, accel.static_builds))
            elif msg[0] == "task":
                _, job, number, tile = msg
                outbox.put(("ok", worker_id, job, number, ctx.run(tile)))
        except Exception as exc:  # reported to the parent, which raises RenderError
            outbox.put(("error", worker_id, job, f"{type(exc).__name__}: {exc}"))


class RenderPool:
    """A reusable pool of render workers.

    Parameters
    ----------
    workers : int
        Number of workers (>= 1).
    kind : {"process", "thread"}
    backend : {"embree", "numpy"}
        Accelerator backend built by each worker (processes) or shared (threads).
    """

    def __init__(self, workers: int, kind: str = "process", backend: str = "embree") -> None:
        if workers < 1:
            raise RenderError(f"workers must be >= 1, got {workers}")
        if kind not in ("process", "thread"):
            raise RenderError(f"unknown parallel mode {kind!r}; expected process or thread")
        self.workers = workers
        self.kind = kind
        self.backend = backend
        self._job = 0
        self._accel = None
        self._executor = None
        self._procs: list = []
        self.static_builds: list[int] = []
        if kind == "thread":
            self._executor = ThreadPoolExecutor(max_workers=workers)
            return
        ctx = mp.get_context("spawn")
        self._outbox = ctx.Queue()
        self._inboxes = [ctx.Queue() for _ in range(workers)]
        saved = {k: os.environ.get(k) for k in _WORKER_ENV}
        os.environ.update(_WORKER_ENV)
        try:
            for i in range(workers):
                p = ctx.Process(target=_worker_main, args=(i, self._inboxes[i], self._outbox, backend), daemon=True)
                p.start()
                self._procs.append(p)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v

    def matches(self, workers: int, kind: str, backend: str) -> bool:
        """Whether this open pool has the given shape."""
        alive = self._executor is not None or bool(self._procs)
        return alive and (self.workers, self.kind, self.backend) == (workers, kind, backend)

    # ------------------------------------------------------------------ running
    def run(self, frame: FrameScene, camera: Camera, config, tiles: list, sink, accel=None) -> tuple:
        """Trace ``tiles`` of one frame, handing each ``TileOutput`` to ``sink`` as it completes.

        Returns the frame's light warnings.
        """
        if self.kind == "thread":
            return self._run_threads(frame, camera, config, tiles, sink, accel)
        return self._run_processes(frame, camera, config, tiles, sink)

    def _run_threads(self, frame, camera, config, tiles, sink, accel):
        from semantics_cli.render.integrator import FrameContext

        if accel is None:
            if self._accel is None:
                self._accel = make_accelerator(None, self.backend)
            accel = self._accel
        accel.update(frame)
        ctx = FrameContext(frame, camera, config, accel)
        for output in self._executor.map(ctx.run, tiles):
            sink(output)
        return ctx.lights.warnings

    def _get(self):
        while True:
            try:
                return self._outbox.get(timeout=_POLL_SECONDS)
            except queue.Empty:
                dead = [i for i, p in enumerate(self._procs) if not p.is_alive()]
                if dead:
                    raise RenderError(f"render worker(s) {dead} died unexpectedly") from None

    def _run_processes(self, frame, camera, config, tiles, sink):
        self._job += 1
        job = self._job
        for inbox in self._inboxes:
            inbox.put(("job", job, frame, camera, config))
        warnings: tuple = ()
        ready = 0
        self.static_builds = [0] * self.workers
        while ready < self.workers:
            msg = self._get()
            if msg[2] != job:
                continue
            if msg[0] == "error":
                raise RenderError(f"render worker {msg[1]} failed: {msg[3]}")
            if msg[0] == "ready":
                ready += 1
                warnings = msg[3]
                self.static_builds[msg[1]] = msg[4]
        pending = deque(enumerate(tiles))
        in_flight = [0] * self.workers

        def feed(w: int) -> None:
            while pending and in_flight[w] < _IN_FLIGHT:
                number, tile = pending.popleft()
                self._inboxes[w].put(("task", job, number, tile))
                in_flight[w] += 1

        for w in range(self.workers):
            feed(w)
        done = 0
        while done < len(tiles):
            msg = self._get()
            if msg[2] != job:
                continue
            if msg[0] == "error":
                raise RenderError(f"render worker {msg[1]} failed: {msg[3]}")
            _, w, _, _, output = msg
            sink(output)
            done += 1
            in_flight[w] -= 1
            feed(w)
        return warnings

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Stop the workers (idempotent)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        for inbox, proc in zip(getattr(self, "_inboxes", []), self._procs, strict=False):
            if proc.is_alive():
                inbox.put(("stop",))
        for p in self._procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
                p.join(timeout=5)
        # never block interpreter exit on messages nobody will read
        for q in [*getattr(self, "_inboxes", []), getattr(self, "_outbox", None)]:
            if q is not None:
                q.cancel_join_thread()
                q.close()
        self._procs = []
        self._inboxes = []
        self._outbox = None

    def __enter__(self) -> RenderPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
