"""The worker pool: tracing a frame's tiles on several cores, in worker processes or threads.

Tiles (``tiles.plan_tiles``) depend only on the image size and the config,
every sample is a pure function of (seed, frame, pixel, sample, dimension),
and each pixel's samples are accumulated inside one tile in a fixed order; so
the image is bit-identical for any worker count and any scheduling order.

``RenderPool(workers, "process")`` (default) starts ``workers`` spawned
processes on first use; each keeps its own accelerator across frames, so its
static Embree scene is built once per worker and only dynamic objects are
rebuilt per frame. A frame is pickled once and sent to every worker as a
delta against the previous frame (only the chunks of its large arrays that
changed travel: :mod:`semantics_cli.render.transfer`); tiles are then
handed out dynamically (two in flight per worker) and come back as small
per-tile arrays (``tiles.TileOutput``). A dome's environment image travels
to a worker once: later frames carry a stub naming it by its key, and the
worker keeps the images (and the sampling tables cached on them) that the
latest frame uses. ``RenderPool(workers, "thread")``
shares one accelerator between threads (embreex and large numpy operations
release the GIL, the rest of the Python-level shading does not), which is why
processes are the default (``tools/bench/throughput.py`` measures both).

The pool belongs to whoever made it: pass it to every ``render_frame`` of a
sequence so the workers start once, and close it (or use it as a context
manager) when done; an unclosed pool stops its workers when it is garbage
collected or at interpreter exit. Spawned workers re-import the caller's main
module: scripts that render with ``workers > 1`` need the usual
``if __name__ == "__main__":`` guard (the ``scenesem`` CLI has it).
"""

from __future__ import annotations

import dataclasses
import functools
import multiprocessing as mp
import os
import queue
import weakref
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

from semantics_cli.errors import RenderError
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene
from semantics_cli.render.accel import AcceleratorLike, make_accelerator
from semantics_cli.render.config import PARALLEL_KINDS, RenderConfig
from semantics_cli.render.memory import tune_allocator
from semantics_cli.render.path import trace_tile
from semantics_cli.render.tiles import Tile, TileOutput
from semantics_cli.render.transfer import FrameReceiver, FrameSender
from semantics_cli.render.wavefront import FrameContext

#: Seconds to wait for a worker message before checking the workers are alive.
_POLL_SECONDS = 5.0
_IN_FLIGHT = 2
#: Environment given to worker processes: one BLAS/OpenMP thread each (the pool is the parallelism).
_WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _worker_main(worker_id: int, inbox, outbox, backend: str) -> None:
    """Worker process loop: ('job', ...) sets the frame, ('task', ...) traces a tile, ('stop',) ends."""
    tune_allocator()
    accel = None
    ctx = None
    job = -1
    images: dict = {}  # environment images by key, as the latest frame uses them
    receiver = FrameReceiver()
    while True:
        msg = inbox.get()
        if msg[0] == "stop":
            return
        try:
            if msg[0] == "job":
                _, job, generation, base, blob, new_images = msg
                frame, camera, config = receiver.loads(generation, base, blob)
                used = {li.texture.key for li in frame.lights if li.texture is not None}  # loop over lights (few)
                images = {**{k: v for k, v in images.items() if k in used}, **new_images}
                frame = _with_images(frame, images)
                if accel is None:
                    accel = make_accelerator(None, backend)
                accel.update(frame)
                ctx = FrameContext(frame, camera, config, accel)
                outbox.put(("ready", worker_id, job, ctx.warnings, accel.static_builds))
            elif msg[0] == "task":
                _, job, number, tile = msg
                outbox.put(("ok", worker_id, job, number, trace_tile(ctx, tile)))
        except Exception as exc:  # reported to the parent, which raises RenderError
            outbox.put(("error", worker_id, job, f"{type(exc).__name__}: {exc}"))


def _frame_images(frame: FrameScene) -> dict:
    """The frame's environment images with pixels, by key."""
    return {li.texture.key: li.texture for li in frame.lights  # loop over lights (few)
            if li.texture is not None and li.texture.pixels is not None}


def _without_images(frame: FrameScene) -> FrameScene:
    """``frame`` with each environment image replaced by its stub (what is pickled to a worker per frame)."""
    if not _frame_images(frame):
        return frame
    lights = tuple(dataclasses.replace(li, texture=li.texture.stub()) if li.texture is not None else li
                   for li in frame.lights)  # loop over lights (few)
    return dataclasses.replace(frame, lights=lights)


def _with_images(frame: FrameScene, images: dict) -> FrameScene:
    """``frame`` with the stubs of its environment images replaced by the worker's copies (``images`` by key)."""
    if not any(li.texture is not None and li.texture.pixels is None for li in frame.lights):
        return frame
    lights = tuple(dataclasses.replace(li, texture=images.get(li.texture.key, li.texture))
                   if li.texture is not None else li for li in frame.lights)  # loop over lights (few)
    return dataclasses.replace(frame, lights=lights)


def _shutdown(executor, procs: list, inboxes: list, outbox) -> None:
    """Stop a pool's threads or processes (its finalizer: holds no reference to the pool)."""
    if executor is not None:
        executor.shutdown(wait=True)
    for inbox, proc in zip(inboxes, procs, strict=False):
        if proc.is_alive():
            inbox.put(("stop",))
    for p in procs:
        p.join(timeout=10)
        if p.is_alive():
            p.terminate()
            p.join(timeout=5)
    # never block interpreter exit on messages nobody will read
    for q in [*inboxes, outbox]:
        if q is not None:
            q.cancel_join_thread()
            q.close()


class RenderPool:
    """A reusable pool of render workers; they start on the first :meth:`run`.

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
        if kind not in PARALLEL_KINDS:
            raise RenderError(f"unknown parallel mode {kind!r}; expected process or thread")
        self.workers = workers
        self.kind = kind
        self.backend = backend
        self.static_builds: list[int] = []
        self._job = 0
        self._accel: AcceleratorLike | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._procs: list = []
        self._inboxes: list = []
        self._outbox = None
        self._finalizer: weakref.finalize | None = None
        self._closed = False
        self._images_sent: list[set] = [set() for _ in range(workers)]  # environment image keys each worker has
        self._sender = FrameSender()  # frames go to the workers as deltas against the previous one

    @property
    def started(self) -> bool:
        """Whether the workers are running."""
        return self._finalizer is not None and self._finalizer.alive

    def _start(self) -> None:
        if self._closed:
            raise RenderError("the render pool is closed")
        if self.kind == "thread":
            self._executor = ThreadPoolExecutor(max_workers=self.workers)
        else:
            ctx = mp.get_context("spawn")
            self._outbox = ctx.Queue()
            self._inboxes = [ctx.Queue() for _ in range(self.workers)]
            saved = {k: os.environ.get(k) for k in _WORKER_ENV}
            os.environ.update(_WORKER_ENV)
            try:
                for i in range(self.workers):
                    p = ctx.Process(
                        target=_worker_main, args=(i, self._inboxes[i], self._outbox, self.backend), daemon=True
                    )
                    p.start()
                    self._procs.append(p)
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        self._finalizer = weakref.finalize(self, _shutdown, self._executor, self._procs, self._inboxes, self._outbox)

    # ------------------------------------------------------------------ running
    def run(
        self,
        frame: FrameScene,
        camera: Camera,
        config: RenderConfig,
        tiles: list[Tile],
        sink: Callable[[TileOutput], None],
        accel: AcceleratorLike | None = None,
    ) -> tuple[str, ...]:
        """Trace ``tiles`` of one frame, handing each ``TileOutput`` to ``sink`` as it completes.

        ``accel`` is shared by thread workers (the pool keeps its own when None);
        worker processes always use their own. Returns the frame's warnings (``FrameContext.warnings``).
        """
        if not self.started:
            self._start()
        if self.kind == "thread":
            return self._run_threads(frame, camera, config, tiles, sink, accel)
        return self._run_processes(frame, camera, config, tiles, sink)

    def _run_threads(self, frame, camera, config, tiles, sink, accel):
        if accel is None:
            if self._accel is None:
                self._accel = make_accelerator(None, self.backend)
            accel = self._accel
        accel.update(frame)
        ctx = FrameContext(frame, camera, config, accel)
        for output in self._executor.map(functools.partial(trace_tile, ctx), tiles):
            sink(output)
        return ctx.warnings

    def _get(self):
        while True:
            try:
                return self._outbox.get(timeout=_POLL_SECONDS)
            except queue.Empty:
                dead = [i for i, p in enumerate(self._procs) if not p.is_alive()]
                if dead:
                    raise RenderError(f"render worker(s) {dead} died unexpectedly") from None

    def _run_processes(self, frame, camera, config, tiles, sink):
        try:
            return self._trace_processes(frame, camera, config, tiles, sink)
        except BaseException:
            # a worker may have missed this frame (or an image): the next frame goes to all of them complete
            self._sender.reset()
            self._images_sent = [set() for _ in range(self.workers)]
            raise

    def _trace_processes(self, frame, camera, config, tiles, sink):
        self._job += 1
        job = self._job
        images = _frame_images(frame)
        generation, base, blob = self._sender.dumps((_without_images(frame), camera, config))
        for w, inbox in enumerate(self._inboxes):  # the images a worker has not got yet go with the frame
            inbox.put(("job", job, generation, base, blob,
                       {k: v for k, v in images.items() if k not in self._images_sent[w]}))
            self._images_sent[w] = set(images)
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
            # a second tile queued per worker hides the hand-over, except at the end of the frame, where a
            # tile queued behind a running one would keep another worker idle
            while pending and in_flight[w] < (_IN_FLIGHT if len(pending) > self.workers * _IN_FLIGHT else 1):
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

    def resend(self) -> None:
        """Send the next frame to the workers complete, not as a delta against the one before (what each frame
        cost before deltas: the bench's same-run baseline)."""
        self._sender.reset()

    @property
    def sent_bytes(self) -> int:
        """Array bytes the last frame sent to the workers (its changed chunks; every array's when complete)."""
        return self._sender.sent_bytes

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Stop the workers (idempotent); the pool cannot run again."""
        self._closed = True
        if self._finalizer is not None:
            self._finalizer()
        self._executor = None
        self._procs = []
        self._inboxes = []
        self._outbox = None

    def __enter__(self) -> RenderPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
