"""The per-tile path-tracing kernel: the loop over the wavefront stages (``path_stages.py``), and the tiles.

A beauty tile's paths advance together, one bounce at a time (pbrt's
``WavefrontPathIntegrator::Render``); :func:`trace_pass` is the list of stages::

    generate_camera_paths                # filter-importance-sampled offsets, one path per sample
    for depth in 0 .. max_depth:
        intersect                        # closest hits
        record_primary                   # depth 0: alpha and Cryptomatte coverage
        add_light_emission               # area lights are transparent emitters (MIS)
        handle_escaped                   # dome radiance (MIS); escaped paths end
        compact_to_hits                  # one gather of the path state per bounce, grouped by kind
        surface_interactions             # hit points, normals, materials
        texturing                        # connected inputs per hit (render/shading.py), footprint = ray cone
        record_guides                    # depth 0, albedo AOV: first-hit albedo and normal
        add_surface_emission             # emissiveColor (weight 1)
        stop at max_depth
        scatter_by_kind, per kind present:   # diffuse / glossy / dielectric: nothing else runs
            sample_light + trace_shadow_rays     (NEE + MIS, not at glass)
            scatter_diffuse | scatter_glossy | scatter_dielectric
        widen_cones                      # textured frames: the next rays' cones
        russian_roulette                 # from depth >= rr_depth
        spawn_next_bounce                # offset rays for the survivors (compacted after the next intersect)
    splat_to_film                        # clamp, accumulate the tile's film (gaussian-splat: into neighbours too)

Frames that ``fused.frame_tables`` accepts run the loop over bounces as one compiled call instead
(``fused_kernels.trace_paths``: the same stages per path, Embree called per ray; stage ``fused_paths``).

Every stage is a function of the frame's tables (:class:`FrameContext`) and of
the pass's arrays, so each can be called alone on a small batch
(``tests/test_render_stages.py``); :func:`trace_pass` times each call
(``tiles.StageClock``, names in :data:`STAGE_NAMES`).

Variables: ``wo`` points back along the incoming ray, ``wi`` away from the
surface; ``ns``/``ng`` are the shading/geometric normals; ``beta`` is the path
throughput; ``prev_pdf`` is the solid-angle pdf of the BSDF sample that
produced the current ray (0 = camera ray or a delta bounce: emission found by
it gets MIS weight 1); ``PathState.radiance`` is what a path gathered so far,
written once, when the path ends, into its column ``slot`` (unique per path)
of the per-sample ``PassSamples.radiance``. All 3-vectors are ``(3, n)``
structure-of-arrays (``vec.py``).

The estimator: next-event estimation at every non-delta vertex with one light
chosen by ``LightTable.choose``; area and dome lights combine light and BSDF
sampling by the power heuristic; delta and distant lights are NEE only.
Russian roulette survives with probability ``min(1, max(beta * eta_scale))``.
``max_depth`` is the number of scattering events (pbrt's convention):
``max_depth = 1`` is direct lighting only.

Centre tiles (:func:`trace_centre_tile`) trace one ray per pixel centre for
the ``object_id``, ``depth``, ``normal`` and ``hits`` AOVs: never filtered or averaged.
``hits`` is the hit triangle (``prim``, an index into ``FrameScene.triangles``)
and Embree's barycentrics ``bary`` = (u, v) of it, the point being
``(1 - u - v) a + u b + v c`` of its corners: what the motion AOV carries.
``depth`` is the camera-space Z distance (along the view axis, -z_cam) of the
hit, ``inf`` on background; ``normal`` is the world shading normal flipped
towards the camera, zeros on background. The per-material scattering and light
sampling stages are in ``scatter.py``, the wavefront stages themselves in ``path_stages.py``.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from semantics_cli.render import fused as fused_bounce
from semantics_cli.render import kernels, vec
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.render.curve_hits import curves_to_world
from semantics_cli.render.film import TileFilm
from semantics_cli.render.path_stages import (  # the stages trace_pass calls (tests reach them here too)
    DIFFUSE_CONE_SPREAD,  # noqa: F401 - read by fused_shading through this module
    add_light_emission,
    add_surface_emission,
    caustic_ratios,
    compact_and_interact,
    compact_to_hits,
    cone_footprint,
    generate_camera_paths,
    handle_escaped,
    intersect,
    record_guides,
    record_primary,
    russian_roulette,
    scatter_by_kind,
    spawn_next_bounce,
    splat_to_film,
    surface_interactions,
    trace_light_paths,
    widen_cones,
)
from semantics_cli.render.surface import interact, to_world
from semantics_cli.render.tiles import SamplePass, StageClock, Tile, TileOutput, TileStats, plan_passes
from semantics_cli.render.wavefront import (
    FrameContext,
    end_paths,
)

_F32 = np.float32
#: Stage names of ``TileStats.stage_seconds``, in loop order (``centre_*``: centre tiles).
STAGE_NAMES = (
    "camera_rays",
    "intersect",
    "primary_coverage",
    "light_emission",
    "escaped",
    "compact",
    "interaction",
    "texturing",
    "surface_emission",
    "light_sampling",
    "shadow_rays",
    "scatter_diffuse",
    "scatter_glossy",
    "scatter_dielectric",
    "roulette",
    "spawn",
    "film",
    "centre_intersect",
    "centre_aovs",
    "light_paths",
    "fused_paths",
)


# ====================================================================== tiles
def trace_tile(ctx: FrameContext, tile: Tile) -> TileOutput:
    """Trace one tile (what a worker does with each task)."""
    stats = TileStats()
    clock = StageClock(stats.stage_seconds)
    counters = getattr(ctx.accel, "counters", None)  # this thread's cut-out continuations (render/cutout.py)
    before = (counters.rays, counters.exhausted) if counters is not None else None
    if tile.kind == "centre":
        arrays = trace_centre_tile(ctx, tile, clock)
        stats.closest_rays += tile.count
    else:
        arrays = trace_beauty_tile(ctx, tile, stats, clock)
    if before is not None:
        stats.cutout_rays += counters.rays - before[0]
        stats.cutout_exhausted += counters.exhausted - before[1]
    return TileOutput(tile, arrays, stats)


def trace_centre_tile(ctx: FrameContext, tile: Tile, clock: StageClock) -> dict:
    """``object_id`` (and ``depth``/``normal``/``hits`` when asked) of one ray per pixel centre."""
    aovs = ctx.config.aovs
    lean = not aovs & {"depth", "normal", "hits"}
    if lean and hasattr(ctx.accel, "closest_objects_prepared"):
        # the mask/id pass: the hit objects alone (same hits as intersect, nothing else gathered), through
        # the same pixel-centre rays as every other frame of a still camera (prepared once per process)
        o, d, tfar = _centre_rays(ctx, tile)
        clock.lap("centre_aovs")
        arrays = {"object_id": ctx.accel.closest_objects_prepared(o, d, tfar.copy())}
        clock.lap("centre_intersect")
        return arrays
    pixel = np.arange(tile.start, tile.start + tile.count, dtype=np.int64)
    rays = generate_camera_rays(ctx.camera, pixel, np.array([0.5, 0.5]))
    clock.lap("centre_aovs")
    hits = ctx.accel.intersect(rays.origins, rays.directions, rays.tmax)
    clock.lap("centre_intersect")
    arrays = {"object_id": hits.object.astype(np.int32)}
    if "hits" in aovs:  # the hit triangle (index into the frame's triangles, -1: none) and Embree's barycentrics
        arrays["prim"] = hits.prim.astype(np.int64)
        arrays["bary"] = np.stack([hits.u, hits.v], axis=1).astype(np.float32)
    if "depth" in aovs or "normal" in aovs:
        hit = np.flatnonzero(hits.hit)
        h = hits.take(hit)
        dirs = vec.take(rays.directions, hit)
        si = to_world(ctx.table, interact(ctx.table, h.prim, h.u, h.v, h.ng, h.object, dirs), h.inst, h.prim, h.u, h.v,
                      dirs)
        curves_to_world(si, h, None, dirs)
        if ctx.shading is not None and "normal" in aovs:  # normal maps bend the shading normal (nothing else read)
            si = ctx.shading.bent_normals(np.take(ctx.tri_material, h.prim), h.prim, h.u, h.v, si)
        if "depth" in aovs:
            depth = np.full(tile.count, np.inf, dtype=np.float32)
            m = ctx.cam_from_world
            depth[hit] = -(vec.dot(si.p, m[2, :3]) + m[2, 3])
            arrays["depth"] = depth
        if "normal" in aovs:
            normal = np.zeros((tile.count, 3), dtype=np.float32)
            normal[hit] = si.ns.T
            arrays["normal"] = normal
    clock.lap("centre_aovs")
    return arrays


#: Per process: (camera key, tile start, tile count) -> prepared pixel-centre rays of the last camera seen.
_CENTRE_RAYS: dict = {}


def clear_centre_rays() -> None:
    """Forget the prepared pixel-centre rays (benchmarks of a moving camera; memory)."""
    _CENTRE_RAYS.clear()


def _camera_key(camera) -> tuple:
    return tuple(v.tobytes() if isinstance(v, np.ndarray) else v
                 for v in (getattr(camera, f.name) for f in fields(camera)))


def _centre_rays(ctx: FrameContext, tile: Tile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tile's pixel-centre rays as Embree reads them, generated once per camera (and tile)."""
    key = (_camera_key(ctx.camera), tile.start, tile.count)
    got = _CENTRE_RAYS.get(key)
    if got is None:
        if any(k[0] != key[0] for k in _CENTRE_RAYS):  # another camera: keep one camera's rays only
            _CENTRE_RAYS.clear()
        pixel = np.arange(tile.start, tile.start + tile.count, dtype=np.int64)
        rays = generate_camera_rays(ctx.camera, pixel, np.array([0.5, 0.5]))
        got = _CENTRE_RAYS[key] = ctx.accel.prepare_rays(rays.origins, rays.directions, rays.tmax)
    return got


def trace_beauty_tile(ctx: FrameContext, tile: Tile, stats: TileStats, clock: StageClock) -> dict:
    """Beauty sums (``weight``, ``rgb``, ``alpha``) and/or coverage ranks of one tile, pass by pass."""
    cfg = ctx.config
    splat_size = (ctx.camera.width, ctx.camera.height) if ctx.filter.splats else None
    film = TileFilm(tile.start, tile.count, ctx.frame.num_objects, guides=ctx.guides, splat_size=splat_size)
    for sample_pass in plan_passes(tile.count, cfg):  # loop over sample passes
        trace_pass(ctx, tile, sample_pass, film, stats, clock)
    arrays = {}
    if "beauty" in cfg.aovs:
        arrays["weight"] = film.weight
        arrays["rgb"] = film.rgb
        arrays["alpha"] = film.alpha
    if ctx.caustics is not None:  # the tile's share of the caustic light paths (anywhere in the frame)
        arrays["light_pixel"], arrays["light_rgb"] = trace_light_paths(ctx, tile, stats)
        clock.lap("light_paths")
    if "albedo" in cfg.aovs:
        arrays["albedo"] = film.albedo
        arrays["guide_normal"] = film.normal
    if "crypto" in cfg.aovs:
        ids, cov = film.coverage_ranks(cfg.crypto_ranks)
        arrays["crypto_ids"] = ids
        arrays["crypto_coverage"] = cov
    clock.lap("film")
    return arrays


# ====================================================================== the wavefront loop
def trace_pass(
    ctx: FrameContext, tile: Tile, sample_pass: SamplePass, film: TileFilm, stats: TileStats, clock: StageClock
) -> None:
    """Trace one sample pass of a beauty tile into ``film``; wall time per stage goes to ``clock``."""
    cfg = ctx.config
    max_depth = cfg.max_depth if "beauty" in cfg.aovs else 0
    # Camera rays through filter-importance-sampled sub-pixel offsets: one path per sample
    whole = fused_bounce.frame_tables(ctx)  # (built once per frame: its time is the fused paths')
    if whole is not None:
        clock.lap("fused_paths")
    # the fused bounce keeps its paths' state itself: the wavefront's per-path arrays are not made for it
    samples, wave = generate_camera_paths(ctx, tile, sample_pass, state=whole is None)
    clock.lap("camera_rays")
    if max_depth > 0:
        stats.beauty_path = fused_bounce.beauty_path(ctx)
    if whole is not None:  # every bounce of every path in one compiled call (render/fused.py)
        obj, closest, shadow = fused_bounce.trace_pass(ctx, whole, samples, wave, tile.start)
        stats.closest_rays += closest
        stats.shadow_rays += shadow
        clock.lap("fused_paths")
        if "crypto" in cfg.aovs:
            film.add_coverage(samples.pixel, obj, samples.weight)
        splat_to_film(ctx, film, samples)
        clock.lap("film")
        return
    for depth in range(max_depth + 1):  # loop over bounces
        # Closest hits of the wavefront's rays
        hits = intersect(ctx, wave, ctx.robust_primary if depth == 0 else ctx.robust, depth)
        stats.closest_rays += len(hits)
        clock.lap("intersect")
        if depth == 0:
            # Primary hits: alpha and Cryptomatte coverage
            record_primary(ctx, film, samples, hits)
            clock.lap("primary_coverage")
            if "beauty" not in cfg.aovs:
                break
        # Emission of the area lights the rays crossed (transparent emitters, MIS with light sampling)
        add_light_emission(ctx, wave, hits, depth)
        clock.lap("light_emission")
        # Dome radiance of escaped rays (MIS); escaped paths end
        handle_escaped(ctx, wave, hits, samples.radiance)
        clock.lap("escaped")
        # Compaction to the hits, grouped by material kind (one gather of the path state)
        fused = kernels.ACTIVE and ctx.surface_rows is not None
        if fused:  # with the surface interactions in the same pass (the "interaction" clock reads ~0)
            compacted = compact_and_interact(ctx, wave, hits)
        else:
            compacted = compact_to_hits(ctx, wave, hits)
        clock.lap("compact")
        if compacted is None:  # every path escaped
            wave = None
            break
        if fused:
            paths, si, mat, directions, kind_bounds, hit_uv = compacted
        else:
            paths, hits, directions, kind_bounds = compacted
            # Surface interactions: points, normals, materials
            si, mat = surface_interactions(ctx, hits, directions)
            hit_uv = (hits.prim, hits.u, hits.v, hits.t)
        clock.lap("interaction")
        # Connected material inputs at the hits: textures, primvars, normal maps (a per-hit BSDF table)
        table = ctx.materials
        if ctx.shading is not None:
            prim, u, v, t = hit_uv
            width = cone_footprint(paths, si, directions, t) if ctx.cones else None
            table, mat, si = ctx.shading.evaluate(mat, prim, u, v, si, width)
            clock.lap("texturing")
        if depth == 0 and ctx.guides:
            record_guides(ctx, samples, paths, si, mat, table)
            clock.lap("interaction")
        # Emission of emissive surfaces (not light-sampled: weight 1)
        add_surface_emission(ctx, paths, mat, table)
        clock.lap("surface_emission")
        if depth == max_depth:
            end_paths(samples.radiance, paths, None)
            wave = None
            break
        # Scattering per material kind present: NEE + BSDF sampling, or the dielectric's Fresnel choice
        scattered = scatter_by_kind(ctx, depth, paths, si, directions, mat, kind_bounds, stats, clock, table)
        if ctx.cones:  # the next rays' cones start at this hit, wider after a rough bounce
            widen_cones(paths, directions, si, hit_uv[3], table, mat)
        if ctx.caustics is not None:  # the caustic light paths' MIS ratio (caustics.py)
            caustic_ratios(ctx, depth, tile, samples, si, directions, mat, scattered, table)
        # Russian roulette: survivors' throughput divided by their survival probability
        if depth >= cfg.rr_depth:
            russian_roulette(ctx, depth, scattered)
            clock.lap("roulette")
        # Next bounce: offset rays for the survivors; the others end
        wave = spawn_next_bounce(scattered, si, samples.radiance)
        clock.lap("spawn")
        if wave is None:
            break
    if wave is not None:
        end_paths(samples.radiance, wave.paths, wave.live)
    # Per-sample clamp, then the tile's film
    splat_to_film(ctx, film, samples)
    clock.lap("film")


