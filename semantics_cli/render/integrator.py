"""Wavefront unidirectional path tracer (NEE + MIS) and the AOV passes.

``render_frame`` splits the image into tiles of consecutive pixels (row-major)
of at most ``batch_size`` paths (``pixels_per_tile = batch_size // spp``; more
spp than that are traced in sample passes within the tile), so memory is
bounded whatever the resolution. A tile's paths advance together, one
bounce at a time (pbrt's ``WavefrontPathIntegrator::Render``)::

    generate_camera_rays                 # filter-importance-sampled offsets
    for depth in 0 .. max_depth:
        intersect                        # Embree closest hits
        record_primary                   # depth 0: alpha and Cryptomatte coverage
        add_emission_of_crossed_lights   # area lights are transparent emitters (MIS)
        handle_escaped                   # dome radiance (MIS); escaped paths end
        compact to hits, by kind         # one gather of the path state per bounce
        add_surface_emission             # emissiveColor (weight 1)
        stop at max_depth
        per material kind present:       # lambert / glossy / glass: nothing else runs
            sample_light + trace_shadow_rays     (not at glass)
            sample_bsdf
        russian_roulette                 # from depth >= rr_depth
        spawn offset rays for survivors  # (their state is compacted after the next intersect)

Variables: ``wo`` points back along the incoming ray, ``wi`` away from the
surface; ``beta`` is the path throughput; ``prev_pdf`` is the solid-angle
pdf of the BSDF sample that produced the current ray (0 = camera ray or a
delta bounce: emission found by it gets MIS weight 1); ``lp`` is the
radiance a path gathered so far, written into the per-sample ``radiance``
(slot ``idx``, unique per path) once when the path ends. All 3-vectors are
``(3, n)`` structure-of-arrays (``vec.py``).

The estimator: next-event estimation at every non-delta vertex with one
light chosen by ``LightTable.choose``; area and dome lights combine light and
BSDF sampling by the power heuristic; delta and distant lights are NEE only.
Russian roulette survives with probability ``min(1, max(beta * eta_scale))``.
``max_depth`` is the number of scattering events (pbrt's convention):
``max_depth = 1`` is direct lighting only.

Pixel-centre AOVs (``object_id``, ``mask``, ``depth``, ``normal``) come from a
separate pass of one ray per pixel centre through the same camera function
and accelerator as ``primary_hits``; they are never filtered or averaged.
``depth`` is the camera-space Z distance (along the view axis, -z_cam) of the
hit, ``inf`` on background; ``normal`` is the world shading normal flipped
towards the camera, zeros on background.
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field, fields

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model.aovs import CRYPTO_RANKS
from semantics_cli.model.scene import Camera, FrameScene
from semantics_cli.render import vec
from semantics_cli.render.accel import BACKENDS, AcceleratorLike, make_accelerator
from semantics_cli.render.bsdf import (
    KIND_GLASS,
    KIND_GLOSSY,
    GlossyLobes,
    MaterialTable,
    dielectric_sample,
    lambert_eval,
)
from semantics_cli.render.camera import generate_camera_rays, rays_through
from semantics_cli.render.film import FILTERS, FrameFilm, PixelFilter, TileFilm
from semantics_cli.render.lights import LightTable
from semantics_cli.render.parallel import RenderPool
from semantics_cli.render.sampling import (
    PAIR_BSDF,
    PAIR_FILTER,
    PAIR_LIGHT,
    PAIR_ROULETTE,
    PAIR_SELECT,
    PathSampler,
    cosine_hemisphere,
    orthonormal_basis,
    pair_index,
    power_heuristic,
    to_local,
    to_world,
)
from semantics_cli.render.surface import Interaction, SurfaceTable, interact

#: AOVs ``render_frame`` can produce (``mask`` comes with ``object_id``).
AOV_NAMES = ("beauty", "object_id", "depth", "normal", "crypto")
PARALLEL_KINDS = ("process", "thread")
_F32 = np.float32
#: Shadow rays stop this fraction short of the sampled light point.
_SHADOW_SHORTEN = 1.0 - 2.0**-12


@dataclass(frozen=True)
class RenderConfig:
    """How to render one frame.

    Attributes
    ----------
    spp : int
        Camera samples per pixel.
    max_depth : int
        Maximum number of scattering events per path (1 = direct lighting).
    seed : int
        Noise seed.
    frame_index : int
        Frame number mixed into every sample (decorrelates frames).
    filter : {"box", "gaussian"}
        Pixel filter (importance sampled; see ``film.py``).
    batch_size : int
        Maximum number of paths traced together (memory bound).
    workers : int
        Worker count (1 = in this process).
    parallel : {"process", "thread"}
        How ``workers > 1`` run: worker processes (default) or threads.
    aovs : frozenset of str
        Subset of ``AOV_NAMES``.
    rr_depth : int
        Russian roulette starts at this path vertex (0 = first hit).
    crypto_ranks : int
        Coverage ranks kept per pixel.
    backend : {"embree", "numpy"}
        Accelerator used when ``render_frame`` builds one.
    clamp : float
        0 (default): unbiased. Otherwise every camera sample's radiance is scaled
        down so its largest RGB component is at most ``clamp``: trades a bias
        (darker highlights and caustics) for far fewer fireflies.
    """

    spp: int = 64
    max_depth: int = 8
    seed: int = 0
    frame_index: int = 0
    filter: str = "box"
    batch_size: int = 1 << 18
    workers: int = 1
    parallel: str = "process"
    aovs: frozenset[str] = frozenset(AOV_NAMES)
    rr_depth: int = 3
    crypto_ranks: int = CRYPTO_RANKS
    backend: str = "embree"
    clamp: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "aovs", frozenset(self.aovs))
        for name in ("spp", "batch_size", "workers", "crypto_ranks"):
            if int(getattr(self, name)) < 1:
                raise RenderError(f"render option {name} must be >= 1, got {getattr(self, name)}")
        if self.max_depth < 0 or self.rr_depth < 0:
            raise RenderError(f"max_depth and rr_depth must be >= 0, got {self.max_depth}, {self.rr_depth}")
        if self.filter not in FILTERS:
            raise RenderError(f"unknown pixel filter {self.filter!r}; expected one of {', '.join(FILTERS)}")
        if self.parallel not in PARALLEL_KINDS:
            raise RenderError(f"unknown parallel mode {self.parallel!r}; expected one of {', '.join(PARALLEL_KINDS)}")
        if self.backend not in BACKENDS:
            raise RenderError(f"unknown backend {self.backend!r}; expected one of {', '.join(BACKENDS)}")
        unknown = self.aovs - set(AOV_NAMES)
        if unknown:
            raise RenderError(f"unknown AOV(s) {', '.join(sorted(unknown))}; expected some of {', '.join(AOV_NAMES)}")
        if not (self.clamp >= 0.0 and np.isfinite(self.clamp)):
            raise RenderError(f"clamp must be a finite number >= 0, got {self.clamp}")
        if not 0 <= self.seed < 2**64 or not 0 <= self.frame_index < 2**64:
            raise RenderError("seed and frame_index must be in [0, 2**64)")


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
        Time inside accelerator queries (closest hit + occlusion).
    shading_seconds : float
        Time in the wavefront loop outside queries (sampling, BSDFs, lights, compaction).
    overhead_seconds : float
        Camera ray generation, film accumulation, coverage ranks, the centre pass set-up.
    closest_rays, shadow_rays : int
        Rays traced.
    workers : int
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


# ====================================================================== frame context
@dataclass
class _Counters:
    intersect: float = 0.0
    shading: float = 0.0
    overhead: float = 0.0
    closest: int = 0
    shadow: int = 0

    def merge(self, other: _Counters) -> None:
        self.intersect += other.intersect
        self.shading += other.shading
        self.overhead += other.overhead
        self.closest += other.closest
        self.shadow += other.shadow


@dataclass(frozen=True)
class Tile:
    """A unit of work: pixels ``start .. start + count - 1``; ``kind`` is "beauty" or "centre"."""

    kind: str
    start: int
    count: int


@dataclass
class TileOutput:
    """What a worker returns for one tile."""

    tile: Tile
    arrays: dict
    counters: _Counters = field(default_factory=_Counters)


class FrameContext:
    """Everything needed to trace tiles of one frame (built once per frame and per worker).

    Parameters
    ----------
    frame : FrameScene
    camera : Camera
    config : RenderConfig
    accel : accelerator
        Already updated for ``frame``.
    """

    def __init__(self, frame: FrameScene, camera: Camera, config: RenderConfig, accel: AcceleratorLike) -> None:
        if accel.frame is not frame:
            accel.update(frame)
        self.frame = frame
        self.camera = camera
        self.config = config
        self.accel = accel
        self.table: SurfaceTable = accel.surfaces
        self.materials = MaterialTable.from_materials(frame.materials)
        k = frame.num_objects
        mi = np.asarray(frame.material_index, dtype=np.int64) if k else np.zeros(0, dtype=np.int64)
        self.object_material = self.materials.resolve(mi)
        self.lights = LightTable.build(frame.lights, self.table.centre, self.table.radius)
        self.hittable = self.lights.hittable
        self.dome = self.lights.dome
        self.filter = PixelFilter(config.filter)
        self.sampler = PathSampler(config.seed, config.frame_index)
        self.any_emission = bool(np.any(self.materials.emission > 0))
        present = np.unique(self.object_material) if k else np.zeros(0, dtype=np.int64)
        self.any_glass = bool(np.any(self.materials.kind[present] == KIND_GLASS))
        self.cam_from_world = camera.cam_from_world
        self._inv_select = (1.0 / self.lights.select_prob).astype(np.float32)
        # material kind per object (+1 sentinel for misses); several kinds -> group hits by kind
        self.object_kind = np.append(self.materials.kind[self.object_material], np.int8(0)).astype(np.int64)
        self.multi_kind = np.unique(self.object_kind[:-1]).shape[0] > 1

    # ------------------------------------------------------------------ tiles
    def run(self, tile: Tile) -> TileOutput:
        """Trace one tile."""
        if tile.kind == "centre":
            return self._centre_tile(tile)
        return self._beauty_tile(tile)

    def _centre_tile(self, tile: Tile) -> TileOutput:
        c = _Counters()
        t0 = time.perf_counter()
        pixel = np.arange(tile.start, tile.start + tile.count, dtype=np.int64)
        rays = generate_camera_rays(self.camera, pixel, np.array([0.5, 0.5]))
        t1 = time.perf_counter()
        hits = self.accel.intersect(rays.origins, rays.directions, rays.tmax)
        t2 = time.perf_counter()
        c.intersect += t2 - t1
        c.closest += len(rays)
        arrays = {"object_id": hits.object.astype(np.int32)}
        aovs = self.config.aovs
        if "depth" in aovs or "normal" in aovs:
            hit = np.flatnonzero(hits.hit)
            h = hits.take(hit)
            si = interact(self.table, h.prim, h.u, h.v, h.ng, h.object, vec.take(rays.directions, hit))
            if "depth" in aovs:
                depth = np.full(tile.count, np.inf, dtype=np.float32)
                m = self.cam_from_world
                depth[hit] = -(vec.dot(si.p, m[2, :3]) + m[2, 3])
                arrays["depth"] = depth
            if "normal" in aovs:
                normal = np.zeros((tile.count, 3), dtype=np.float32)
                normal[hit] = si.ns.T
                arrays["normal"] = normal
        c.overhead += time.perf_counter() - t2 + (t1 - t0)
        return TileOutput(tile, arrays, c)

    def _beauty_tile(self, tile: Tile) -> TileOutput:
        cfg = self.config
        c = _Counters()
        film = TileFilm(tile.start, tile.count, self.frame.num_objects)
        shade = "beauty" in cfg.aovs
        spp_pass = max(1, min(cfg.spp, cfg.batch_size // max(1, tile.count)))
        for s0 in range(0, cfg.spp, spp_pass):  # loop over sample passes
            ns = min(spp_pass, cfg.spp - s0)
            self._trace_pass(tile, s0, ns, film, shade, c)
        arrays = {}
        t0 = time.perf_counter()
        if shade:
            arrays["weight"] = film.weight
            arrays["rgb"] = film.rgb
            arrays["alpha"] = film.alpha
        if "crypto" in cfg.aovs:
            ids, cov = film.coverage_ranks(cfg.crypto_ranks)
            arrays["crypto_ids"] = ids
            arrays["crypto_coverage"] = cov
        c.overhead += time.perf_counter() - t0
        return TileOutput(tile, arrays, c)

    # ------------------------------------------------------------------ one pass
    def _trace_pass(self, tile: Tile, s0: int, ns: int, film: TileFilm, shade: bool, c: _Counters) -> None:
        cfg = self.config
        accel = self.accel
        t_start = time.perf_counter()
        intersect_before, overhead_before = c.intersect, c.overhead
        # ---- generate_camera_rays
        n_total = tile.count * ns
        slot = np.arange(n_total, dtype=np.int64)
        local_pixel, sample = np.divmod(slot, ns)
        sample += s0
        keys = self.sampler.path_keys(local_pixel + tile.start, sample)
        fu0, fu1 = self.sampler.get2d(PAIR_FILTER, keys)
        offsets, weights = self.filter.sample(fu0, fu1)
        rays = generate_camera_rays(self.camera, local_pixel + tile.start, offsets)
        del fu0, fu1, offsets, sample
        radiance = np.zeros((3, n_total), dtype=np.float32)  # per-sample estimate, written as paths end
        # ---- loop state: live paths and their rays
        paths = _Paths(
            idx=slot,
            keys=keys,
            beta=np.ones((3, n_total), dtype=np.float32),
            lp=np.zeros((3, n_total), dtype=np.float32),
            prev_pdf=np.zeros(n_total, dtype=np.float32),
            prev_ns=np.zeros((3, n_total), dtype=np.float32) if self.dome is not None else None,
            eta_scale=np.ones(n_total, dtype=np.float32) if self.any_glass else None,
        )
        origins, dirs, tmax = rays.origins, rays.directions, rays.tmax
        live = None  # rays traced are paths[live] (None: all): survivors are compacted lazily
        hit0 = None
        max_depth = cfg.max_depth if shade else 0
        c.overhead += time.perf_counter() - t_start
        for depth in range(max_depth + 1):  # loop over bounces
            # ---- intersect
            t0 = time.perf_counter()
            hits = accel.intersect(origins, dirs, tmax)
            c.intersect += time.perf_counter() - t0
            c.closest += len(hits)
            hit = hits.hit
            if depth == 0:
                hit0 = hit
                if "crypto" in cfg.aovs:
                    film.add_coverage(local_pixel, hits.object, weights)
                if not shade:
                    break
            # ---- add_emission_of_crossed_lights (transparent emitters, MIS with light sampling)
            for light in self.hittable:  # loop over lights
                crossed, pdf_l = light.intersect(origins, dirs, hits.t)
                sel = np.flatnonzero(crossed)
                if sel.size:
                    rows = sel if live is None else live[sel]
                    light_pdf = (light.select_prob * np.take(pdf_l, sel)).astype(np.float32)
                    w = _mis_weight(np.take(paths.prev_pdf, rows), light_pdf)
                    _add_columns(paths.lp, rows, vec.take(paths.beta, rows) * (light.radiance32 * w))
            # ---- handle_escaped
            all_hit = bool(hit.all())
            if not all_hit and self.dome is not None:
                esc = np.flatnonzero(~hit)
                rows = esc if live is None else live[esc]
                pdf_d = self.dome.select_prob * self.dome.pdf(vec.take(paths.prev_ns, rows), vec.take(dirs, esc))
                w = _mis_weight(np.take(paths.prev_pdf, rows), pdf_d.astype(np.float32))
                _add_columns(paths.lp, rows, vec.take(paths.beta, rows) * (self.dome.radiance32 * w))
            # ---- compact to hits, grouped by material kind (one gather of the path state)
            if self.multi_kind:
                kind = np.take(self.object_kind, hits.object)
                keep = np.flatnonzero(hit) if not all_hit else np.arange(hit.shape[0])
                order = keep[np.argsort(kind[keep], kind="stable")]
                bounds = np.cumsum(np.bincount(kind[order], minlength=3))
            else:
                order = None if all_hit else np.flatnonzero(hit)
                bounds = None
            if not all_hit:
                miss = np.flatnonzero(~hit)
                _finish(radiance, paths, miss if live is None else live[miss])
                if order.size == 0:
                    paths = None
                    break
            if order is not None:
                hits = hits.take(order)
                dirs = vec.take(dirs, order)
                live = order if live is None else live[order]
            if live is not None:
                paths = paths.take(live)
                live = None
            si = interact(self.table, hits.prim, hits.u, hits.v, hits.ng, hits.object, dirs)
            mat = np.take(self.object_material, si.object)
            # ---- add_surface_emission (no light sampling of emissive surfaces: weight 1)
            if self.any_emission:
                paths.lp += paths.beta * np.take(self.materials.emission, mat, axis=1)
            if depth == max_depth:
                break
            # ---- per material kind present: sample_light + trace_shadow_rays, sample_bsdf
            if bounds is None:
                groups = [(int(self.materials.kind[mat[0]]), slice(None))]
            else:
                starts = np.concatenate([[0], bounds[:-1]])
                groups = [(k, slice(int(a), int(b))) for k, (a, b) in enumerate(zip(starts, bounds, strict=True)) if b > a]
            parts = []
            for k, rows in groups:  # loop over material kinds present (at most 3)
                sub_paths, sub_si = paths.slice(rows), _slice_interaction(si, rows)
                if k == KIND_GLASS:
                    parts.append(self._glass(depth, sub_paths, sub_si, dirs[:, rows], mat[rows]))
                else:
                    parts.append(self._opaque(depth, k, sub_paths, sub_si, dirs[:, rows], mat[rows], c))
            if len(parts) == 1:
                paths, origins, dirs, alive = parts[0]
            else:
                paths = _Paths.concat([q[0] for q in parts])
                origins = np.concatenate([q[1] for q in parts], axis=1)
                dirs = np.concatenate([q[2] for q in parts], axis=1)
                alive = np.concatenate([q[3] for q in parts])
            # ---- russian_roulette
            if depth >= cfg.rr_depth:
                q = paths.beta if paths.eta_scale is None else paths.beta * paths.eta_scale
                survive = np.minimum(np.maximum(np.maximum(q[0], q[1]), q[2]), _F32(1.0))
                ru, _ = self.sampler.get2d(pair_index(depth, PAIR_ROULETTE), paths.keys)
                alive &= ru < survive
                paths.beta /= np.where(alive, survive, _F32(1.0))
            # ---- spawn rays for the survivors (the path state is compacted after the next intersect)
            if not alive.all():
                _finish(radiance, paths, np.flatnonzero(~alive))
                live = np.flatnonzero(alive)
                if live.size == 0:
                    paths = None
                    break
                origins = vec.take(origins, live)
                dirs = vec.take(dirs, live)
            tmax = np.inf
        if paths is not None:
            _finish(radiance, paths, live)
        # ---- film
        t0 = time.perf_counter()
        if shade and self.config.clamp > 0.0:
            peak = radiance.max(axis=0)
            radiance *= np.minimum(_F32(1.0), _F32(self.config.clamp) / np.maximum(peak, _F32(1e-30)))
        film.add(local_pixel, weights, radiance if shade else None, hit0)
        t1 = time.perf_counter()
        c.overhead += t1 - t0
        c.shading += (t1 - t_start) - (c.intersect - intersect_before) - (c.overhead - overhead_before)

    # ------------------------------------------------------------------ kernels
    def _opaque(self, depth: int, kind: int, paths: _Paths, si: Interaction, dirs: np.ndarray, mat: np.ndarray, c):
        """Lambert / glossy vertices: NEE (one light, MIS) then BSDF sampling."""
        sampler = self.sampler
        ns, ng, p = si.ns, si.ng, si.p
        n = p.shape[1]
        t, b = orthonormal_basis(ns)
        wo_l = to_local(-dirs, t, b, ns)
        facing = wo_l[2] > 0
        diffuse = np.take(self.materials.diffuse, mat, axis=1)
        glossy = kind == KIND_GLOSSY
        if glossy:
            lobes = GlossyLobes(
                wo_l, diffuse, np.take(self.materials.f0, mat, axis=1), np.take(self.materials.alpha, mat)
            )
        u_sel, u_lobe = sampler.get2d(pair_index(depth, PAIR_SELECT), paths.keys)
        # ---- sample_light
        lu0, lu1 = sampler.get2d(pair_index(depth, PAIR_LIGHT), paths.keys)
        lights = self.lights.lights
        if len(lights) == 1:
            wi, dist, le, pdf_l = lights[0].sample(p, ns, lu0, lu1)
            inv_sel = _F32(1.0 / lights[0].select_prob)
            pdf_l = pdf_l * _F32(lights[0].select_prob)
        else:
            choice = self.lights.choose(u_sel)
            wi = np.zeros((3, n), dtype=np.float32)
            le = np.zeros((3, n), dtype=np.float32)
            dist = np.zeros(n)
            pdf_l = np.zeros(n, dtype=np.float32)
            for j, light in enumerate(lights):  # loop over lights
                r = np.flatnonzero(choice == j)
                if r.size:
                    wi_j, dist[r], le_j, pdf_j = light.sample(vec.take(p, r), vec.take(ns, r), lu0[r], lu1[r])
                    pdf_l[r] = pdf_j * _F32(light.select_prob)
                    for comp in range(3):  # three components
                        wi[comp, r] = wi_j[comp]
                        le[comp, r] = le_j[comp]
            inv_sel = np.take(self._inv_select, choice)
        wi_l = to_local(wi, t, b, ns)
        if glossy:
            f_cos, pdf_b = lobes.eval(wi_l)
        else:
            f_cos, pdf_b = lambert_eval(wi_l, diffuse)
        w = _mis_weight_light(pdf_l, pdf_b) * inv_sel
        contrib = paths.beta * f_cos
        contrib *= le
        contrib *= w
        ok = (vec.dot(wi, ng) > 0) & facing & (np.maximum(np.maximum(contrib[0], contrib[1]), contrib[2]) > 0)
        send = np.flatnonzero(ok)
        # ---- trace_shadow_rays
        offset_ng = ng * si.offset
        if send.size:
            o = vec.take(p, send) + vec.take(offset_ng, send)
            d = np.take(dist, send)
            tm = np.where(np.isfinite(d), d * _SHADOW_SHORTEN, np.inf)
            t0 = time.perf_counter()
            blocked = self.accel.occluded(o, vec.take(wi, send), tm)
            c.intersect += time.perf_counter() - t0
            c.shadow += send.size
            vis = send[~blocked]
            _add_columns(paths.lp, vis, vec.take(contrib, vis))
        # ---- sample_bsdf
        bu0, bu1 = sampler.get2d(pair_index(depth, PAIR_BSDF), paths.keys)
        if glossy:
            wi_l, f_cos, pdf = lobes.sample(u_lobe, bu0, bu1)
            good = pdf > 0
            wgt = f_cos * (_F32(1.0) / np.where(good, pdf, _F32(1.0)))
        else:
            wi_l = cosine_hemisphere(bu0, bu1)
            pdf = wi_l[2] * _F32(1.0 / np.pi)
            good = pdf > 0
            wgt = diffuse
        wi = to_world(wi_l, t, b, ns)
        good &= (vec.dot(wi, ng) > 0) & facing
        paths.beta = paths.beta * wgt
        paths.beta *= good
        paths.prev_pdf = pdf
        if paths.prev_ns is not None:
            paths.prev_ns = ns
        return paths, p + offset_ng, wi, good

    def _glass(self, depth: int, paths: _Paths, si: Interaction, dirs: np.ndarray, mat: np.ndarray):
        """Smooth dielectric vertices: Fresnel-weighted choice of reflection or refraction."""
        ns, ng = si.ns, si.ng
        ior = np.take(self.materials.ior, mat)
        eta = np.where(si.front, ior, _F32(1.0) / ior)
        u, _ = self.sampler.get2d(pair_index(depth, PAIR_BSDF), paths.keys)
        wo = -dirs
        wi, scale, refracted = dielectric_sample(wo, ns, eta, u)
        side = vec.dot(wi, ng)
        bad = np.flatnonzero(np.where(refracted, side >= 0, side <= 0))
        if bad.size:
            # the shading normal sent the ray to the wrong side of the surface: use the geometric normal there
            wi_g, scale_g, refr_g = dielectric_sample(vec.take(wo, bad), vec.take(ng, bad), eta[bad], u[bad])
            for comp in range(3):  # three components
                wi[comp, bad] = wi_g[comp]
            scale[bad] = scale_g
            refracted[bad] = refr_g
            side[bad] = vec.dot(wi_g, vec.take(ng, bad))
        alive = np.where(refracted, side < 0, side > 0)
        paths.beta = paths.beta * scale
        paths.beta *= alive
        paths.prev_pdf = np.zeros(paths.prev_pdf.shape[0], dtype=np.float32)
        if paths.prev_ns is not None:
            paths.prev_ns = ns
        if paths.eta_scale is not None:
            paths.eta_scale = paths.eta_scale * np.where(refracted, eta * eta, _F32(1.0))
        offset = si.offset * np.where(side >= 0, _F32(1.0), _F32(-1.0))
        return paths, si.p + ng * offset, wi, alive


@dataclass
class _Paths:
    """Live path state; columns are paths.

    Attributes
    ----------
    idx : (n,) int64
        Slot of the path's sample in the pass (unique).
    keys : (n,) uint64
        Sample identity for ``PathSampler``.
    beta : (3, n) float32
        Path throughput.
    lp : (3, n) float32
        Radiance gathered so far (written to the slot when the path ends).
    prev_pdf : (n,) float32
        Solid-angle pdf of the BSDF sample that made the current ray; 0 = camera ray or delta bounce.
    prev_ns : (3, n) float32 or None
        Shading normal of the previous vertex (dome MIS), kept only with a dome light.
    eta_scale : (n,) float32 or None
        Product of eta^2 over refractions (Russian roulette), kept only with glass.
    """

    idx: np.ndarray
    keys: np.ndarray
    beta: np.ndarray
    lp: np.ndarray
    prev_pdf: np.ndarray
    prev_ns: np.ndarray | None
    eta_scale: np.ndarray | None

    def __len__(self) -> int:
        return int(self.idx.shape[0])

    def take(self, index: np.ndarray) -> _Paths:
        return _Paths(*(None if getattr(self, f.name) is None else vec.take(getattr(self, f.name), index)
                        for f in fields(self)))

    def slice(self, rows: slice) -> _Paths:
        return _Paths(*(None if getattr(self, f.name) is None else getattr(self, f.name)[..., rows] for f in fields(self)))

    @staticmethod
    def concat(parts: list[_Paths]) -> _Paths:
        out = []
        for f in fields(_Paths):
            values = [getattr(q, f.name) for q in parts]
            out.append(None if values[0] is None else np.concatenate(values, axis=-1))
        return _Paths(*out)


def _slice_interaction(si: Interaction, rows: slice) -> Interaction:
    return Interaction(*(getattr(si, f.name)[..., rows] for f in fields(si)))


def _add_columns(target: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
    """``target[:, cols] += values`` for unique ``cols`` (per row: 1-D fancy indexing is faster)."""
    for comp in range(target.shape[0]):  # three components
        target[comp, cols] += values[comp]


def _finish(radiance: np.ndarray, paths: _Paths, rows: np.ndarray | None) -> None:
    """Write the gathered radiance of ending paths (``rows`` of ``paths``, None = all) to their slots."""
    idx = paths.idx if rows is None else np.take(paths.idx, rows)
    lp = paths.lp if rows is None else vec.take(paths.lp, rows)
    for comp in range(3):  # three components
        radiance[comp, idx] = lp[comp]


def _mis_weight(prev_pdf: np.ndarray, light_pdf: np.ndarray) -> np.ndarray:
    """Weight (n,) float32 of emission found by BSDF sampling: 1 after camera/delta bounces."""
    return np.where(prev_pdf > 0, power_heuristic(prev_pdf, light_pdf), _F32(1.0)).astype(np.float32, copy=False)


def _mis_weight_light(light_pdf: np.ndarray, bsdf_pdf: np.ndarray) -> np.ndarray:
    """Weight (n,) float32 of a light sample: 1 for delta / NEE-only lights (pdf 0)."""
    return np.where(light_pdf > 0, power_heuristic(light_pdf, bsdf_pdf), _F32(1.0)).astype(np.float32, copy=False)


# ====================================================================== tiling and assembly
def plan_tiles(width: int, height: int, config: RenderConfig) -> list[Tile]:
    """The frame's work units; they depend only on size and config, never on the worker count."""
    num = width * height
    tiles: list[Tile] = []
    if config.aovs & {"object_id", "depth", "normal"}:
        step = min(config.batch_size, 1 << 16)
        tiles += [Tile("centre", s, min(step, num - s)) for s in range(0, num, step)]
    if config.aovs & {"beauty", "crypto"}:
        step = max(1, config.batch_size // config.spp)
        tiles += [Tile("beauty", s, min(step, num - s)) for s in range(0, num, step)]
    # beauty tiles first: they are the long ones (better load balance)
    tiles.sort(key=lambda t: t.kind != "beauty")
    return tiles


# ====================================================================== public API
def render_frame(
    frame: FrameScene,
    camera: Camera,
    config: RenderConfig,
    accel: AcceleratorLike | None = None,
    object_masks: np.ndarray | None = None,
    pool=None,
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
        Worker pool for ``config.workers > 1``. When None, a pool is kept on
        ``accel`` (made on first use, closed with it), so rendering a sequence
        through one accelerator starts the workers once; without ``accel`` a
        temporary pool serves this call only. Worker processes keep their own
        accelerators (static scene built once per worker); thread workers
        share ``accel``.

    Returns
    -------
    RenderResult
    """
    t_start = time.perf_counter()
    if camera.width < 1 or camera.height < 1:
        raise RenderError(f"camera resolution must be positive, got {camera.width}x{camera.height}")
    if object_masks is not None:
        om = np.asarray(object_masks)
        if om.ndim != 2 or om.dtype != np.uint64 or om.shape[0] != frame.num_objects:
            raise RenderError(
                f"object_masks must be ({frame.num_objects}, m) uint64, got {om.shape} {om.dtype}"
            )
    tiles = plan_tiles(camera.width, camera.height, config)
    film = FrameFilm(camera.width, camera.height, config.aovs, config.crypto_ranks)
    counters = _Counters()

    def sink(output: TileOutput) -> None:  # tiles write disjoint pixels: any arrival order gives the same image
        film.add(output.tile.kind, output.tile.start, output.tile.count, output.arrays)
        counters.merge(output.counters)

    workers = config.workers
    if workers > 1:
        own_pool = False
        if pool is None and accel is not None:
            pool = _pool_of(accel, config)
        elif pool is None:
            pool = RenderPool(workers, config.parallel, config.backend)
            own_pool = True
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
            sink(ctx.run(tile))
        warnings = ctx.lights.warnings
    arrays = film.result(object_masks)
    seconds = time.perf_counter() - t_start
    samples = camera.width * camera.height * config.spp if config.aovs & {"beauty", "crypto"} else 0
    stats = RenderStats(
        seconds=seconds,
        samples=samples,
        samples_per_second=samples / seconds if seconds > 0 else 0.0,
        intersect_seconds=counters.intersect,
        shading_seconds=counters.shading,
        overhead_seconds=counters.overhead,
        closest_rays=counters.closest,
        shadow_rays=counters.shadow,
        workers=workers,
    )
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
    )


def _pool_of(accel, config: RenderConfig):
    """The worker pool cached on ``accel`` for this config (replaced when the config differs)."""
    pool = getattr(accel, "_render_pool", None)
    if pool is not None and pool.matches(config.workers, config.parallel, config.backend):
        return pool
    if pool is not None:
        pool.close()
    pool = RenderPool(config.workers, config.parallel, config.backend)
    accel._render_pool = pool
    weakref.finalize(accel, pool.close)
    return pool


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
