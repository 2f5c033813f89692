"""Frame orchestration: ``render_frame`` (tiles -> tracer or worker pool -> film) and ``primary_hits``.

``render_frame`` checks its inputs, plans the frame's tiles (``tiles.py``),
traces them here (``config.workers == 1``) or in a worker pool
(``parallel.py``), copies each finished tile into the frame's film
(``film.FrameFilm``) and returns a :class:`RenderResult` with the images and
:class:`RenderStats`: where the time went, per stage of the path tracer
(``path.py``) included. ``primary_hits`` traces the same primary rays as
the render's centre pass at any pixel coordinates (``encode --method visible``).

Imports flow one way: ``integrator`` -> ``parallel`` (worker pool) -> ``path``
(the per-tile kernel) -> ``scatter`` -> ``wavefront``; ``config`` and
``tiles`` are below them all.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene
from semantics_cli.render.accel import AcceleratorLike, make_accelerator
from semantics_cli.render.camera import rays_through
from semantics_cli.render.config import RenderConfig
from semantics_cli.render.cutout import MAX_LAYERS
from semantics_cli.render.film import SPLAT_FILTERS, FrameFilm
from semantics_cli.render.memory import tune_allocator
from semantics_cli.render.parallel import RenderPool
from semantics_cli.render.path import STAGE_NAMES, trace_tile
from semantics_cli.render.tiles import BEAUTY_AOVS, TileOutput, TileStats, plan_tiles
from semantics_cli.render.wavefront import FrameContext

#: Stages inside accelerator queries (``RenderStats.intersect_seconds``); the fused bounce (``fused_paths``) calls
#: Embree inside its compiled loop, so its whole time, like the light paths', counts as shading.
INTERSECT_STAGES = ("intersect", "shadow_rays", "centre_intersect")
#: Stages outside the bounce loop's shading (``RenderStats.overhead_seconds``).
OVERHEAD_STAGES = ("camera_rays", "film", "centre_aovs")


@dataclass(frozen=True)
class RenderStats:
    """Where the time went (seconds are summed over workers except ``seconds``).

    Attributes
    ----------
    seconds : float
        Wall-clock time of ``render_frame``.
    samples : int
        Camera samples traced (pixels x spp, beauty and coverage passes).
    samples_per_second : float
        ``samples / seconds``.
    intersect_seconds : float
        Time inside accelerator queries (closest hit + occlusion): the stages in ``INTERSECT_STAGES``.
    shading_seconds : float
        Time in the wavefront loop outside queries (sampling, BSDFs, lights, compaction): the other stages.
    overhead_seconds : float
        Camera ray generation, film accumulation, coverage ranks, the centre pass set-up: ``OVERHEAD_STAGES``.
    closest_rays, shadow_rays : int
        Rays traced.
    workers : int
    stage_seconds : dict of str to float
        Wall seconds per stage, every name of ``path.STAGE_NAMES`` in loop order (0.0 when
        it did not run), summed over tiles and workers; they add up to the three sums above.
    cutout_rays, cutout_exhausted : int
        Rays continued past absent cut-out / coverage surfaces (per layer), and rays that crossed the most
        layers allowed and kept their last hit (``render/cutout.py``).
    beauty_path : str
        ``fused`` (the fused bounce, ``render/fused.py``) or ``wavefront: <why not>`` (the compiled wavefront
        stages: the same image, slower); "" when no beauty was traced.
    """

    seconds: float
    samples: int
    samples_per_second: float
    intersect_seconds: float
    shading_seconds: float
    overhead_seconds: float
    closest_rays: int
    shadow_rays: int
    workers: int
    stage_seconds: dict[str, float] = field(default_factory=dict)
    cutout_rays: int = 0
    cutout_exhausted: int = 0
    beauty_path: str = ""

    @property
    def rays_per_second(self) -> float:
        return (self.closest_rays + self.shadow_rays) / self.seconds if self.seconds > 0 else 0.0


@dataclass(frozen=True)
class RenderResult:
    """Arrays of one rendered frame (None where the AOV was not requested).

    Attributes
    ----------
    beauty : (h, w, 4) float32
        Linear RGB radiance and alpha (weighted fraction of samples whose primary ray hit an object).
    object_id : (h, w) int32
        Object index hit by the pixel-centre ray, -1 for background.
    mask : (h, w, m) uint64
        ``object_masks[object_id]``, 0 on background (needs ``object_masks``).
    depth : (h, w) float32
        Camera-space Z distance of the pixel-centre hit, ``inf`` on background.
    normal : (h, w, 3) float32
        World shading normal at the pixel-centre hit, facing the camera; zeros on background.
    crypto_ids : (h, w, ranks) int32
        Object indices by descending coverage, -1 where empty.
    crypto_coverage : (h, w, ranks) float32
        Their weighted coverage (same samples and weights as ``beauty``).
    stats : RenderStats
    warnings : tuple of str
    albedo : (h, w, 3) float32
        First-hit albedo averaged over the beauty's samples (zeros where they all missed).
    guide_normal : (h, w, 3) float32
        Unit average of the beauty samples' first-hit shading normals (zeros on background).
    prim : (h, w) int64
        AOV ``hits``: the triangle (index into ``frame.triangles``) hit by the pixel-centre ray, -1 for background.
    bary : (h, w, 2) float32
        AOV ``hits``: Embree's barycentrics (u, v) of that hit: the point is ``(1 - u - v) a + u b + v c``.
    """

    beauty: np.ndarray | None
    object_id: np.ndarray | None
    mask: np.ndarray | None
    depth: np.ndarray | None
    normal: np.ndarray | None
    crypto_ids: np.ndarray | None
    crypto_coverage: np.ndarray | None
    stats: RenderStats
    warnings: tuple[str, ...] = ()
    albedo: np.ndarray | None = None
    guide_normal: np.ndarray | None = None
    prim: np.ndarray | None = None
    bary: np.ndarray | None = None


def render_frame(
    frame: FrameScene,
    camera: Camera,
    config: RenderConfig,
    accel: AcceleratorLike | None = None,
    object_masks: np.ndarray | None = None,
    pool: RenderPool | None = None,
) -> RenderResult:
    """Render one frame: beauty by path tracing plus the id, mask, depth, normal and coverage AOVs.

    Parameters
    ----------
    frame : FrameScene
    camera : Camera
        Resolution is ``camera.width x camera.height``.
    config : RenderConfig
    accel : accelerator, optional
        Reused across frames (its static Embree scene survives); built from
        ``config.backend`` when None. Updated to ``frame`` if needed.
    object_masks : (k, m) uint64, optional
        Per-object bitmask words; ``mask = object_masks[object_id]``.
    pool : RenderPool, optional
        Worker pool for ``config.workers > 1``, owned by the caller: pass the
        same pool to every frame of a sequence so its workers start once (and
        keep their static scenes). When None, a temporary pool of
        ``config.workers`` serves this call only. Worker processes keep their
        own accelerators (static scene built once per worker); thread workers
        share ``accel``.

    Returns
    -------
    RenderResult
    """
    t_start = time.perf_counter()
    if camera.width < 1 or camera.height < 1:
        raise RenderError(f"camera resolution must be positive, got {camera.width}x{camera.height}")
    # the pass buffers reused by the allocator, not faulted in anew each pass (once per process; the CLI and the
    # pool's workers have done it already; ``render/memory.py``)
    tune_allocator()
    if object_masks is not None:
        om = np.asarray(object_masks)
        if om.ndim != 2 or om.dtype != np.uint64 or om.shape[0] != frame.num_objects:
            raise RenderError(
                f"object_masks must be ({frame.num_objects}, m) uint64, got {om.shape} {om.dtype}"
            )
    tiles = plan_tiles(camera.width, camera.height, config)
    film = FrameFilm(camera.width, camera.height, config.aovs, config.crypto_ranks, splat=config.filter in SPLAT_FILTERS)
    totals = TileStats()

    def sink(output: TileOutput) -> None:  # any arrival order gives the same image (film.FrameFilm.add)
        film.add(output.tile.kind, output.tile.start, output.tile.count, output.arrays)
        totals.merge(output.stats)

    workers = config.workers
    if workers > 1:
        own_pool = pool is None
        if own_pool:
            pool = RenderPool(workers, config.parallel, config.backend)
        try:
            warnings = pool.run(frame, camera, config, tiles, sink, accel)
        finally:
            if own_pool:
                pool.close()
    else:
        if accel is None:
            accel = make_accelerator(frame, config.backend)
        ctx = FrameContext(frame, camera, config, accel)
        for tile in tiles:  # loop over tiles
            sink(trace_tile(ctx, tile))
        warnings = ctx.warnings
    arrays = film.result(object_masks)
    seconds = time.perf_counter() - t_start
    samples = camera.width * camera.height * config.spp if config.aovs & BEAUTY_AOVS else 0
    stage_seconds = {name: totals.stage_seconds.get(name, 0.0) for name in STAGE_NAMES}
    intersect = sum(stage_seconds[name] for name in INTERSECT_STAGES)
    overhead = sum(stage_seconds[name] for name in OVERHEAD_STAGES)
    stats = RenderStats(
        seconds=seconds,
        samples=samples,
        samples_per_second=samples / seconds if seconds > 0 else 0.0,
        intersect_seconds=intersect,
        shading_seconds=sum(stage_seconds.values()) - intersect - overhead,
        overhead_seconds=overhead,
        closest_rays=totals.closest_rays,
        shadow_rays=totals.shadow_rays,
        workers=workers,
        stage_seconds=stage_seconds,
        cutout_rays=totals.cutout_rays,
        cutout_exhausted=totals.cutout_exhausted,
        beauty_path=totals.beauty_path,
    )
    if totals.cutout_exhausted:
        warnings = tuple(warnings) + (
            f"some rays crossed more than {MAX_LAYERS} cut-out or coverage layers: each kept its hit on the last "
            "of them (layers past it are not seen)",)
    return RenderResult(
        beauty=arrays.get("beauty"),
        object_id=arrays.get("object_id"),
        mask=arrays.get("mask"),
        depth=arrays.get("depth"),
        normal=arrays.get("normal"),
        crypto_ids=arrays.get("crypto_ids"),
        crypto_coverage=arrays.get("crypto_coverage"),
        stats=stats,
        warnings=tuple(frame.warnings) + tuple(warnings),
        albedo=arrays.get("albedo"),
        guide_normal=arrays.get("guide_normal"),
        prim=arrays.get("prim"),
        bary=arrays.get("bary"),
    )


def primary_hits(
    frame: FrameScene,
    camera: Camera,
    accel: AcceleratorLike | None,
    px: np.ndarray,
    py: np.ndarray,
    batch_size: int = 1 << 18,
) -> np.ndarray:
    """Object index hit by the primary ray through each continuous pixel coordinate.

    Same camera model and intersection as ``render_frame``'s rays: at pixel
    centres (``px = x + 0.5``, ``py = y + 0.5``) it equals the ``object_id`` AOV.

    Parameters
    ----------
    frame : FrameScene
    camera : Camera
    accel : accelerator or None
        Built (Embree) when None; updated to ``frame`` if needed.
    px, py : (n,) float64
        Continuous pixel coordinates (x right, y down).
    batch_size : int
        Rays traced per call.

    Returns
    -------
    (n,) int32
        Object index, -1 where the ray hits nothing.
    """
    px = np.asarray(px, dtype=np.float64).ravel()
    py = np.asarray(py, dtype=np.float64).ravel()
    if px.shape != py.shape:
        raise RenderError(f"px and py differ in length: {px.shape[0]} vs {py.shape[0]}")
    if accel is None:
        accel = make_accelerator(frame)
    elif accel.frame is not frame:
        accel.update(frame)
    out = np.full(px.shape[0], -1, dtype=np.int32)
    for s in range(0, px.shape[0], batch_size):  # loop over ray batches
        sl = slice(s, s + batch_size)
        rays = rays_through(camera, px[sl], py[sl], np.zeros(px[sl].shape[0], dtype=np.int64))
        out[sl] = accel.intersect(rays.origins, rays.directions, rays.tmax).object
    return out
