"""The wavefront stages of the per-tile path-tracing kernel (``path.trace_pass`` calls them in order).

Each stage is a function of the frame's tables (:class:`~semantics_cli.render.wavefront.FrameContext`) and
of the pass's arrays (``PathState``, ``Wavefront``, ``PassSamples``, ``Scattered``): camera paths, closest
hits, emission found by rays, compaction to the hits grouped by material kind, surface interactions,
guides, the scattering per kind (``scatter.py`` holds light sampling and the BSDF sampling), ray cones, the
caustic light paths' MIS ratios, Russian roulette, the next rays and the film. The loop, the tiles and the
estimator's description are in :mod:`semantics_cli.render.path`.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from semantics_cli.render import fused as fused_bounce
from semantics_cli.render import kernels, manifold, manifold_nee, vec
from semantics_cli.render.bsdf import KIND_GLASS, KIND_GLOSSY, KIND_LAMBERT
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.render.curve_hits import curves_to_world
from semantics_cli.render.film import TileFilm
from semantics_cli.render.rays import HitBatch, RayBatch
from semantics_cli.render.sampling import PAIR_FILTER, PAIR_ROULETTE, pair_index, power_heuristic
from semantics_cli.render.scatter import (
    prepare_opaque,
    sample_light,
    scatter_dielectric,
    scatter_diffuse,
    scatter_glossy,
    trace_shadow_rays,
)
from semantics_cli.render.surface import Interaction, interact, to_world
from semantics_cli.render.tiles import SamplePass, StageClock, Tile, TileStats
from semantics_cli.render.wavefront import (
    FrameContext,
    PassSamples,
    PathState,
    Scattered,
    Wavefront,
    add_columns,
    end_paths,
)

_F32 = np.float32
#: The scattering stage of each material kind.
_SCATTER_STAGE = {KIND_LAMBERT: "scatter_diffuse", KIND_GLOSSY: "scatter_glossy", KIND_GLASS: "scatter_dielectric"}


#: The per-path state of a pass traced by the fused bounce (:func:`generate_camera_paths` with ``state=False``).
_NO_STATE3 = np.zeros((3, 0), dtype=np.float32)
_NO_STATE = np.zeros(0, dtype=np.float32)

def generate_camera_paths(ctx: FrameContext, tile: Tile, sample_pass: SamplePass,
                          state: bool = True) -> tuple[PassSamples, Wavefront]:
    """Camera rays and fresh paths for every (pixel, sample) of the pass, pixel-major.

    Returns the pass's per-sample arrays (slot ``i`` is pixel ``i // samples``)
    and the wavefront: beta 1, nothing gathered, ``prev_pdf`` 0 (camera rays).
    ``state=False``: the paths' slots and keys only, their other state arrays empty (the fused bounce,
    ``fused_kernels.trace_paths``, keeps its own: some 60 bytes a path not filled per pass).
    """
    samples_per_pixel = sample_pass.samples
    n_total = tile.count * samples_per_pixel
    slot = np.arange(n_total, dtype=np.int64)
    camera = ctx.camera
    if kernels.ACTIVE and not camera.is_orthographic and not ctx.filter.splats:  # splatting keeps its offsets
        local_pixel, keys, origins, directions, tmax = kernels.camera_paths(
            tile.start, tile.count, samples_per_pixel, sample_pass.first_sample, *ctx.sampler.sobol_key(PAIR_FILTER),
            *ctx.filter.kernel_table(), camera.width, camera.height, *_lens(camera),
        )
        rays = RayBatch(origins, directions, tmax, local_pixel + tile.start)
        weights = np.ones(n_total, dtype=np.float32)
    else:
        local_pixel, sample = np.divmod(slot, samples_per_pixel)
        sample += sample_pass.first_sample
        keys = ctx.sampler.path_keys(local_pixel + tile.start, sample)
        fu0, fu1 = ctx.sampler.get2d(PAIR_FILTER, keys)
        offsets, weights = ctx.filter.sample(fu0, fu1)
        rays = generate_camera_rays(camera, local_pixel + tile.start, offsets)
    samples = PassSamples(local_pixel, weights, np.zeros((3, n_total), dtype=np.float32))
    if ctx.filter.splats:
        samples.offset = offsets
    if ctx.guides:
        samples.albedo = np.zeros((3, n_total), dtype=np.float32)
        samples.normal = np.zeros((3, n_total), dtype=np.float32)
    if not state:
        paths = PathState(slot=slot, keys=keys, beta=_NO_STATE3, radiance=_NO_STATE3, prev_pdf=_NO_STATE,
                          prev_ns=None, eta_scale=None)
        return samples, Wavefront(paths, rays.origins, rays.directions, rays.tmax, None)
    paths = PathState(
        slot=slot,
        keys=keys,
        beta=np.ones((3, n_total), dtype=np.float32),
        radiance=np.zeros((3, n_total), dtype=np.float32),
        prev_pdf=np.zeros(n_total, dtype=np.float32),
        prev_ns=np.zeros((3, n_total), dtype=np.float32) if ctx.dome is not None and ctx.dome.env is None else None,
        eta_scale=np.ones(n_total, dtype=np.float32) if ctx.any_glass else None,
        lt_ratio=np.zeros(n_total) if ctx.caustics is not None else None,
    )
    if ctx.manifold is not None:
        paths.mn_origin, paths.mn_lift, paths.mn_first = (np.zeros((3, n_total)) for _ in range(3))
        paths.mn_pdf = np.zeros(n_total)
        paths.mn_count = np.full(n_total, -1, dtype=np.int32)
    if ctx.cones:
        paths.cone_width = np.full(n_total, ctx.cone_start[0], dtype=np.float32)
        paths.cone_spread = np.full(n_total, ctx.cone_start[1], dtype=np.float32)
    return samples, Wavefront(paths, rays.origins, rays.directions, rays.tmax, None)


def _lens(camera) -> tuple[np.ndarray, np.ndarray]:
    """A perspective camera for ``kernels.camera_paths``: its lens numbers (float64) and world frame (float32)."""
    lens = np.array([camera.horizontal_aperture, camera.vertical_aperture, camera.horizontal_offset,
                     camera.vertical_offset, camera.focal_length, camera.near, camera.far, 0.0], dtype=np.float64)
    m = np.asarray(camera.world_from_cam, dtype=np.float64)
    return lens, np.ascontiguousarray(m[:3, :4].T, dtype=np.float32)


def intersect(ctx: FrameContext, wave: Wavefront, robust: bool = True, depth: int = 0) -> HitBatch:
    """Closest hits of the wavefront's rays (``robust``: Embree's robust traversal, see ``RenderConfig.traversal``).

    With coverage materials (alpha-blended opacity) each ray's chance of passing them is the spare number of
    its ``PAIR_ROULETTE`` pair at ``depth`` (``render/cutout.py``).
    """
    if ctx.coverage:
        keys = wave.paths.keys if wave.live is None else np.take(wave.paths.keys, wave.live)
        chance = ctx.sampler.get2d(pair_index(depth, PAIR_ROULETTE), keys)[1]
        return ctx.accel.intersect(wave.origins, wave.directions, wave.tmax, robust, chance)
    return ctx.accel.intersect(wave.origins, wave.directions, wave.tmax, robust)


def record_primary(ctx: FrameContext, film: TileFilm, samples: PassSamples, hits: HitBatch) -> None:
    """Keep which camera rays hit (alpha) and, for Cryptomatte, record their objects' coverage."""
    samples.primary_hit = hits.hit
    if "crypto" in ctx.config.aovs:
        film.add_coverage(samples.pixel, hits.object, samples.weight)


def mis_weight_bsdf(prev_pdf: np.ndarray, light_pdf: np.ndarray) -> np.ndarray:
    """Weight (n,) float32 of emission found by BSDF sampling: 1 after camera/delta bounces."""
    return np.where(prev_pdf > 0, power_heuristic(prev_pdf, light_pdf), _F32(1.0)).astype(np.float32, copy=False)


def add_light_emission(ctx: FrameContext, wave: Wavefront, hits: HitBatch, depth: int = 0) -> None:
    """Add the radiance of every area light a ray crossed before its hit, MIS-weighted against light sampling
    (and against manifold NEE after glass: ``depth`` is the loop's, that of the rays' hits)."""
    paths, live = wave.paths, wave.live
    for light in ctx.hittable:  # loop over lights
        crossed, pdf_l = light.intersect(wave.origins, wave.directions, hits.t)
        sel = np.flatnonzero(crossed)
        if sel.size:
            rows = sel if live is None else live[sel]
            light_pdf = (light.select_prob * np.take(pdf_l, sel)).astype(np.float32)
            prev_pdf = np.take(paths.prev_pdf, rows)
            w = mis_weight_bsdf(prev_pdf, light_pdf)
            if paths.lt_ratio is not None:  # after glass: MIS against the caustic light paths
                ratio = np.take(paths.lt_ratio, rows)
                lt = np.flatnonzero((prev_pdf == 0) & (ratio > 0))
                if lt.size:
                    w[lt] = ctx.caustics.light_weight(light, vec.take(wave.origins, sel[lt]),
                                                      vec.take(wave.directions, sel[lt]), ratio[lt])
            if paths.mn_count is not None and manifold.supports(light):  # after glass: against MNEE
                mn = np.flatnonzero((prev_pdf == 0) & (np.take(paths.mn_count, rows) >= 1))
                if mn.size:
                    w[mn] = manifold_nee.bsdf_weights(ctx, depth, light, paths, rows[mn],
                                                      vec.take(wave.origins, sel[mn]), vec.take(wave.directions, sel[mn]))
            add_columns(paths.radiance, rows, vec.take(paths.beta, rows) * (light.radiance32 * w))


def handle_escaped(ctx: FrameContext, wave: Wavefront, hits: HitBatch, sample_radiance: np.ndarray) -> None:
    """Add the dome's radiance to rays that hit nothing (MIS-weighted) and end those paths."""
    hit = hits.hit
    if hit.all():
        return
    paths, live = wave.paths, wave.live
    esc = np.flatnonzero(~hit)
    rows = esc if live is None else live[esc]
    if ctx.dome is not None:
        dome = ctx.dome
        directions = vec.take(wave.directions, esc)
        if dome.env is None:
            le = dome.radiance32
            pdf = dome.pdf(vec.take(paths.prev_ns, rows), directions)
        elif kernels.ACTIVE:  # a textured dome: the texture seen along each ray (environment.py)
            le, pdf = kernels.env_escaped(directions, dome.env.q.ravel(), dome.env.uniform, ctx.env_kernel_tables)
        else:
            le, pdf = dome.emitted(directions), dome.pdf(None, directions)
        w = mis_weight_bsdf(np.take(paths.prev_pdf, rows), (dome.select_prob * pdf).astype(np.float32))
        add_columns(paths.radiance, rows, vec.take(paths.beta, rows) * (le * w))
    end_paths(sample_radiance, paths, rows)


def compact_to_hits(
    ctx: FrameContext, wave: Wavefront, hits: HitBatch
) -> tuple[PathState, HitBatch, np.ndarray, np.ndarray | None] | None:
    """Gather the paths whose rays hit, grouped by material kind when several are present.

    Returns
    -------
    (paths, hits, directions, kind_bounds) or None
        Aligned columns; ``kind_bounds`` (3,) int64 are the cumulative counts of
        kinds 0, 1, 2 (None: one kind). None when no ray hit.
    """
    hit = hits.hit
    all_hit = bool(hit.all())
    if kernels.ACTIVE and (ctx.multi_kind or not all_hit):
        return _compact_compiled(ctx, wave, hits)
    if ctx.multi_kind:
        # a stable counting sort by kind (3 kinds; misses carry the sentinel kind and are dropped)
        kind = np.take(ctx.tri_kind, hits.prim)
        groups = [np.flatnonzero((kind == k) & hit) for k in range(3)]
        order = np.concatenate(groups)
        kind_bounds = np.cumsum([g.shape[0] for g in groups])
    else:
        order = None if all_hit else np.flatnonzero(hit)
        kind_bounds = None
    if order is not None and order.size == 0:
        return None
    live, directions = wave.live, wave.directions
    if order is not None:
        hits = hits.take(order)
        directions = vec.take(directions, order)
        live = order if live is None else live[order]
    paths = wave.paths if live is None else wave.paths.take(live)
    return paths, hits, directions, kind_bounds


def _compiled_order(ctx: FrameContext, wave: Wavefront, hits: HitBatch):
    """The hit order and kind bounds (``kernels.hit_order``) and the gathered path state, or None (no hit)."""
    counts, order = kernels.hit_order(hits.prim, hits.prim, ctx.tri_kind, ctx.multi_kind)
    if order.shape[0] == 0:
        return None
    q = wave.paths
    has_live, has_ns, has_eta = wave.live is not None, q.prev_ns is not None, q.eta_scale is not None
    slot, keys, beta, radiance, prev_pdf, prev_ns, eta_scale = kernels.gather_paths(
        order, wave.live if has_live else _NO_INDEX, has_live, q.slot, q.keys, q.beta, q.radiance, q.prev_pdf,
        q.prev_ns if has_ns else _NO_VECTORS, has_ns, q.eta_scale if has_eta else _NO_VALUES, has_eta,
    )
    paths = PathState(slot, keys, beta, radiance, prev_pdf, prev_ns if has_ns else None, eta_scale if has_eta else None)
    rows = order if wave.live is None else wave.live[order]
    if q.cone_width is not None:
        paths.cone_width, paths.cone_spread = np.take(q.cone_width, rows), np.take(q.cone_spread, rows)
    if q.lt_ratio is not None:
        paths.lt_ratio = np.take(q.lt_ratio, rows)
    if q.mn_count is not None:
        paths.mn_origin, paths.mn_lift, paths.mn_first = (vec.take(a, rows) for a in (q.mn_origin, q.mn_lift,
                                                                                       q.mn_first))
        paths.mn_pdf, paths.mn_count = np.take(q.mn_pdf, rows), np.take(q.mn_count, rows)
    return order, paths, np.cumsum(counts) if ctx.multi_kind else None


def _compact_compiled(ctx: FrameContext, wave: Wavefront, hits: HitBatch):
    """``compact_to_hits`` through the kernels (same columns, same order)."""
    got = _compiled_order(ctx, wave, hits)
    if got is None:
        return None
    order, paths, kind_bounds = got
    directions, t, prim, obj, u, v, ng = kernels.gather_hits(order, wave.directions, hits.t, hits.prim, hits.object,
                                                             hits.u, hits.v, hits.ng)
    inst = None if hits.inst is None else np.take(hits.inst, order)
    p = None if hits.p is None else np.take(hits.p, order, axis=1)
    return paths, HitBatch(t, prim, obj, u, v, ng, inst, p), directions, kind_bounds


def compact_and_interact(ctx: FrameContext, wave: Wavefront, hits: HitBatch):
    """``compact_to_hits`` then ``surface_interactions`` in one compiled pass (kernels only): the interactions are
    computed at the hits straight from the uncompacted batch, which is never gathered.

    Returns (paths, si, mat, directions, kind_bounds, (prim, u, v)) or None when no ray hit; the hits'
    triangles and barycentrics are gathered only when the frame has connected material inputs (else None).
    """
    if not ctx.multi_kind and bool(hits.hit.all()):  # aligned already: nothing to reorder
        paths = wave.paths if wave.live is None else wave.paths.take(wave.live)
        si, mat = surface_interactions(ctx, hits, wave.directions)
        return paths, si, mat, wave.directions, None, (hits.prim, hits.u, hits.v, hits.t)
    got = _compiled_order(ctx, wave, hits)
    if got is None:
        return None
    order, paths, kind_bounds = got
    p, ng, ns, front, offset, obj, mat, directions = kernels.interact_at(
        order, True, ctx.surface_rows, ctx.table.n0 is not None, ctx.table.tri_object, ctx.tri_material,
        hits.prim, hits.u, hits.v, wave.directions,
    )
    si = Interaction(p, ng, ns, front, offset, obj)
    _instances_to_world(ctx, hits, order, wave.directions, si, mat)
    curves_to_world(si, hits, order, wave.directions)
    hit_uv = None
    if ctx.shading is not None:
        from semantics_cli.render import texture_kernels as tk

        hit_uv = tk.hits_at(order, hits.prim, hits.u, hits.v, hits.t)
    return paths, si, mat, directions, kind_bounds, hit_uv


def _instances_to_world(ctx: FrameContext, hits: HitBatch, order, directions: np.ndarray, si: Interaction,
                        mat: np.ndarray) -> None:
    """The compiled interactions at hits on instanced copies, made world-space in place (``surface.to_world``)."""
    it = ctx.table.instances
    if hits.inst is None or it is None:
        return
    kernels.instance_interact(order if order is not None else _NO_INDEX, order is not None, ctx.surface_rows,
                              ctx.table.n0 is not None, hits.inst, hits.prim, hits.u, hits.v, directions, it.xf,
                              it.nxf, it.offset, it.object, ctx.object_material, si.p, si.ng, si.ns, si.front,
                              si.offset, si.object, mat)


_NO_INDEX = np.zeros(0, dtype=np.int64)
_NO_VECTORS = np.zeros((3, 0), dtype=np.float32)
_NO_VALUES = np.zeros(0, dtype=np.float32)


def surface_interactions(ctx: FrameContext, hits: HitBatch, directions: np.ndarray) -> tuple[Interaction, np.ndarray]:
    """Surface data at the hits and each hit's material row (``MaterialTable`` column)."""
    if kernels.ACTIVE and ctx.surface_rows is not None:
        p, ng, ns, front, offset, obj, mat = kernels.interact(
            ctx.surface_rows, ctx.table.n0 is not None, ctx.table.tri_object, ctx.tri_material, hits.prim,
            hits.u, hits.v, directions,
        )
        si = Interaction(p, ng, ns, front, offset, obj)
        _instances_to_world(ctx, hits, None, directions, si, mat)
        curves_to_world(si, hits, None, directions)
        return si, mat
    si = interact(ctx.table, hits.prim, hits.u, hits.v, hits.ng, hits.object, directions)
    si = to_world(ctx.table, si, hits.inst, hits.prim, hits.u, hits.v, directions)
    curves_to_world(si, hits, None, directions)
    return si, np.take(ctx.tri_material, hits.prim)


def record_guides(ctx: FrameContext, samples: PassSamples, paths: PathState, si: Interaction, mat: np.ndarray,
                  table=None) -> None:
    """Keep the first-hit albedo (``MaterialTable.first_hit_albedo``) and shading normal of each camera sample.

    ``table``: the hits' per-hit BSDF table (textured frames; ``mat`` indexes it), else the frame's.
    """
    if table is None or table is ctx.materials:
        albedo = np.take(ctx.first_hit_albedo, mat, axis=1)
    else:
        albedo = np.take(table.first_hit_albedo(), mat, axis=1)
    for comp in range(3):  # three components
        samples.albedo[comp, paths.slot] = albedo[comp]
        samples.normal[comp, paths.slot] = si.ns[comp]


def add_surface_emission(ctx: FrameContext, paths: PathState, mat: np.ndarray, table=None) -> None:
    """Add ``beta * emissiveColor`` (emissive surfaces are not light-sampled, so their weight is 1)."""
    if ctx.any_emission:
        table = ctx.materials if table is None else table
        paths.radiance += paths.beta * np.take(table.emission, mat, axis=1)


#: Spread a ray cone gains at a diffuse bounce (radians); glossy bounces add twice the GGX alpha, glass none.
DIFFUSE_CONE_SPREAD = 1.0


def cone_footprint(paths: PathState, si: Interaction, directions: np.ndarray, t: np.ndarray) -> np.ndarray:
    """World-space texture footprint (n,) float32 of each hit: the ray cone's width there over sqrt(|cos|).

    The cone's width at the hit is ``width + spread * t``; dividing by the square root of the cosine between
    ray and normal keeps the footprint's area (an isotropic compromise between the ellipse's two axes).
    """
    if kernels.ACTIVE:
        from semantics_cli.render import texture_kernels as tk

        return tk.cone_footprint(paths.cone_width, paths.cone_spread, t, directions, si.ng)
    width = paths.cone_width + paths.cone_spread * t.astype(np.float32)
    cos = np.abs(vec.dot(directions, si.ng))
    return (width / np.sqrt(np.maximum(cos, _F32(1e-3)))).astype(np.float32)


def widen_cones(paths: PathState, directions: np.ndarray, si: Interaction, t: np.ndarray, table, mat) -> None:
    """The cone of each path's next ray: its width at this hit, its spread grown by the BSDF lobe (in place)."""
    if kernels.ACTIVE:
        from semantics_cli.render import texture_kernels as tk

        tk.widen_cones(paths.cone_width, paths.cone_spread, t, table.kind, table.alpha, mat, _F32(DIFFUSE_CONE_SPREAD))
        return
    paths.cone_width[...] = paths.cone_width + paths.cone_spread * t.astype(np.float32)
    kind = np.take(table.kind, mat)
    alpha = np.take(table.alpha, mat)
    grow = np.where(kind == KIND_LAMBERT, _F32(DIFFUSE_CONE_SPREAD),
                    np.where(kind == KIND_GLOSSY, _F32(2.0) * alpha, _F32(0.0)))
    paths.cone_spread += grow.astype(np.float32)


def material_groups(ctx: FrameContext, mat: np.ndarray, kind_bounds: np.ndarray | None,
                    table=None) -> list[tuple[int, slice]]:
    """(kind, columns) of each material kind present, in kind order."""
    if kind_bounds is None:
        return [(int((ctx.materials if table is None else table).kind[mat[0]]), slice(None))]
    starts = np.concatenate([[0], kind_bounds[:-1]])
    return [(k, slice(int(a), int(b))) for k, (a, b) in enumerate(zip(starts, kind_bounds, strict=True)) if b > a]


def scatter_by_kind(
    ctx: FrameContext,
    depth: int,
    paths: PathState,
    si: Interaction,
    directions: np.ndarray,
    mat: np.ndarray,
    kind_bounds: np.ndarray | None,
    stats: TileStats,
    clock: StageClock,
    table=None,
) -> Scattered:
    """Run each material kind's stages on its columns, each stage timed; the results in column order.

    Diffuse and glossy: ``prepare_opaque``, ``sample_light``, ``trace_shadow_rays``,
    ``scatter_diffuse`` / ``scatter_glossy``; dielectric: ``scatter_dielectric``. ``table``: the BSDF
    table ``mat`` indexes (per hit in textured frames; default the frame's).
    """
    parts = []
    for kind, rows in material_groups(ctx, mat, kind_bounds, table):  # loop over material kinds present (at most 3)
        sub_paths, sub_si = paths.slice(rows), _slice_interaction(si, rows)
        sub_dirs, sub_mat = directions[:, rows], mat[rows]
        stage = _SCATTER_STAGE[kind]
        if kind == KIND_GLASS:
            parts.append(scatter_dielectric(ctx, depth, sub_paths, sub_si, sub_dirs, sub_mat, table))
            manifold_nee.cross_glass(ctx, sub_paths, sub_si, sub_dirs, sub_mat, parts[-1].side, table)
            clock.lap(stage)
            continue
        vertices = prepare_opaque(ctx, depth, kind, sub_paths, sub_si, sub_dirs, sub_mat, table)
        clock.lap(stage)
        shadow = sample_light(ctx, depth, sub_paths, vertices)
        clock.lap("light_sampling")
        stats.shadow_rays += trace_shadow_rays(ctx, sub_paths, shadow, depth)
        clock.lap("shadow_rays")
        if ctx.manifold is not None:  # light through glass along refraction chains (manifold_nee.py)
            manifold_nee.add_light(ctx, depth, sub_paths, vertices)
            clock.lap("manifold_nee")
        parts.append((scatter_glossy if kind == KIND_GLOSSY else scatter_diffuse)(ctx, depth, sub_paths, vertices))
        manifold_nee.leave_opaque(ctx, depth, sub_paths, sub_si)
        clock.lap(stage)
    if len(parts) == 1:
        return parts[0]
    # the kinds updated their columns of ``paths`` in place: only the next rays are joined
    return Scattered(
        paths,
        np.concatenate([q.directions for q in parts], axis=1),
        np.concatenate([q.alive for q in parts]),
        np.concatenate([q.side for q in parts]),
    )


def caustic_ratios(ctx: FrameContext, depth: int, tile: Tile, samples: PassSamples, si: Interaction,
                   directions: np.ndarray, mat: np.ndarray, scattered: Scattered, table=None) -> None:
    """Carry the caustic light paths' MIS ratio (``caustics.CausticPaths``): started at a first diffuse/glossy
    vertex, carried through glass, 0 once anything else comes.

    ``mat`` indexes ``table`` (the per-hit table of textured materials) when given, else ``ctx.materials``.
    """
    paths = scattered.paths
    glass = np.take((ctx.materials if table is None else table).kind, mat) == KIND_GLASS
    if depth == 0:
        opaque = np.flatnonzero(~glass & scattered.alive)
        ratio = np.zeros(len(paths))
        if opaque.size:
            pixel = np.take(samples.pixel, np.take(paths.slot, opaque)) + tile.start
            ratio[opaque] = ctx.caustics.start_ratio(vec.take(si.p, opaque), vec.take(si.ng, opaque),
                                                     vec.take(scattered.directions, opaque),
                                                     np.take(paths.prev_pdf, opaque).astype(np.float64), pixel)
        paths.lt_ratio[...] = ratio
        return
    paths.lt_ratio[...] = ctx.caustics.advance_ratio(paths.lt_ratio, glass, si.ng, -directions, scattered.directions)


def trace_light_paths(ctx: FrameContext, tile: Tile, stats: TileStats) -> tuple[np.ndarray, np.ndarray]:
    """The tile's caustic light paths (``caustics.CausticPaths.trace``), in batches of at most ``batch_size``."""
    per = max(1, ctx.config.batch_size // ctx.caustics.per_pixel)
    pixels, rgbs = [], []
    whole = fused_bounce.light_path_frame(ctx)  # in one compiled call per batch when the frame runs fused
    for start in range(tile.start, tile.start + tile.count, per):  # batches of pixels
        part = Tile(tile.kind, start, min(per, tile.start + tile.count - start))
        if whole is not None:
            pix, rgb, closest, shadow = fused_bounce.trace_light_paths(ctx, whole, part)
        else:
            pix, rgb, closest, shadow = ctx.caustics.trace(ctx, part)
        stats.closest_rays += closest
        stats.shadow_rays += shadow
        pixels.append(pix)
        rgbs.append(rgb)
    return np.concatenate(pixels), np.concatenate(rgbs)


def russian_roulette(ctx: FrameContext, depth: int, scattered: Scattered) -> None:
    """End paths with probability ``1 - min(1, max(beta * eta_scale))``; divide survivors' beta by it."""
    paths, alive = scattered.paths, scattered.alive
    q = paths.beta if paths.eta_scale is None else paths.beta * paths.eta_scale
    survive = np.minimum(np.maximum(np.maximum(q[0], q[1]), q[2]), _F32(1.0))
    ru, _ = ctx.sampler.get2d(pair_index(depth, PAIR_ROULETTE), paths.keys)
    alive &= ru < survive
    paths.beta /= np.where(alive, survive, _F32(1.0))


def spawn_next_bounce(scattered: Scattered, si: Interaction, sample_radiance: np.ndarray) -> Wavefront | None:
    """Rays of the surviving paths, from their hit points offset to the side they leave on; the others end.

    Origins are ``p + ng * (offset * side)`` (``side`` +1: along the face-forward
    geometric normal, -1: against it, refraction). None when no path survives.
    The path state itself is compacted after the next intersection.
    """
    paths, alive = scattered.paths, scattered.alive
    p, ng, offset, side, directions = si.p, si.ng, si.offset, scattered.side, scattered.directions
    live = None
    if kernels.ACTIVE and not alive.all():
        live, origins, directions = kernels.spawn_rays(alive, p, ng, offset, side, directions, paths.slot,
                                                       paths.radiance, sample_radiance)
        return Wavefront(paths, origins, directions, np.inf, live) if live.size else None
    if not alive.all():
        end_paths(sample_radiance, paths, np.flatnonzero(~alive))
        live = np.flatnonzero(alive)
        if live.size == 0:
            return None
        p, ng, directions = vec.take(p, live), vec.take(ng, live), vec.take(directions, live)
        offset, side = np.take(offset, live), np.take(side, live)
    return Wavefront(paths, p + ng * (offset * side), directions, np.inf, live)


def splat_to_film(ctx: FrameContext, film: TileFilm, samples: PassSamples) -> None:
    """Clamp each sample's radiance (``config.clamp``) and accumulate the pass into the tile's film."""
    shade = "beauty" in ctx.config.aovs
    radiance = samples.radiance
    if shade and ctx.config.clamp > 0.0:
        peak = radiance.max(axis=0)
        radiance *= np.minimum(_F32(1.0), _F32(ctx.config.clamp) / np.maximum(peak, _F32(1e-30)))
    if samples.offset is not None:  # a splatting filter: every sample into the pixels around it (beauty only)
        if shade:
            film.splat(samples.pixel, samples.offset, samples.weight, radiance, samples.primary_hit,
                       samples.albedo, samples.normal)
        return
    film.add(samples.pixel, samples.weight, radiance if shade else None, samples.primary_hit, samples.albedo,
             samples.normal)


def _slice_interaction(si: Interaction, rows: slice) -> Interaction:
    return Interaction(*(getattr(si, f.name)[..., rows] for f in fields(si)))
