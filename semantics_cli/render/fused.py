"""The fused bounce: which frames trace their camera paths whole in compiled code, and the tables it reads.

``path.trace_pass`` asks :func:`frame_tables` once per frame (the answer is
kept on the frame's context): a :class:`FusedFrame` when the frame can run
:func:`fused_kernels.trace_paths` (every bounce of every path of a pass in one
compiled call, Embree called per ray), else None and the wavefront stages run
(``path.py``, the tested reference, compiled per stage). :func:`fallback_reason`
says why a frame falls back; the fused bounce handles the diffuse, glossy and
glass kinds, every light kind (sphere/rect/disk crossings, constant and
textured domes), emissive surfaces, the caustic light paths' MIS ratios, the
albedo guides and Cryptomatte's first hits, from the camera rays
``path.generate_camera_paths`` made (any camera, any pixel filter); instanced
copies (PointInstancers, native instances: the binding's instance arrays, a
hit's copy decoded from ``instID`` / ``instPrimID`` and its interaction placed
by the copy's transform, ``fused_hits``) and native curves (the ray's point,
Embree's normal) included, in the camera paths and the caustic light paths
alike (a curve hit's row the triangle of the curve's tessellation under it
where the frame asks for it, ``Accelerator.curve_triangles``); and
**connected material inputs** (``render/shading.py``: textures with their UV
transforms, wrap modes and ray-cone mip levels, primvar readers, normal maps,
every BSDF input but clearcoat's, both workflows): each hit of a connected
material evaluates them in compiled code (``fused_shading_kernels.shade_hit``,
the same lookups and derivation as the wavefront's ``texturing`` stage, whose
clock then reads nothing: it is part of ``fused_paths``) into a scratch column
of the material tables (``render/fused_shading.py``), and each path carries its
ray cone. Falling back (never different results, only slower):

* the numpy kernels (``SCENESEM_KERNELS=numpy``) or ``SCENESEM_FUSED=off``;
* an accelerator other than the own Embree binding's (embreex, numpy);
* cut-out and coverage surfaces (``render/cutout.py``) with native curves,
  UDIM opacity textures, cut-out objects with instances
  (``fused_presence.unsupported``); the others run fused (their caustic light
  paths too, ``light_path_kernels``), the opacity
  looked up at each closest hit and the rays continued past absent surfaces
  ray by ray in compiled code (``fused_cutouts``; the first hits and the
  opaque objects' shadow tests in packets where the frame traces them);
* instanced copies of one prototype bound to different materials (the readers
  make none: the prototype's rows hold its copies' one material);
* clearcoat lobes (constant or connected), UDIM texture sets, a frame's
  textures over ``fused_shading.COMBINED_BYTES`` (the fused bounce reads its own
  copy of their texels);
* a render without the beauty AOV.

``SCENESEM_FUSED`` (``on``, the default, or ``off``) is read once per process
(worker processes inherit it); tests switch :data:`ENABLED`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.render import kernels
from semantics_cli.render.film import GAUSSIAN_RADIUS
from semantics_cli.render.sampling import (
    PAIR_BSDF,
    PAIR_LIGHT,
    PAIR_SELECT,
    PAIRS_PER_BOUNCE,
    SOBOL_PAIRS,
    pair_index,
)

#: Environment variable: ``on`` (default) or ``off`` (the compiled wavefront stages).
ENV = "SCENESEM_FUSED"


def _enabled() -> bool:
    value = os.environ.get(ENV, "on").strip().lower() or "on"
    if value not in ("on", "off"):
        raise RenderError(f"{ENV}={value!r}: expected on or off")
    return value == "on"


#: True when frames that can run the fused bounce do (tests may switch it).
ENABLED = _enabled()


def compile_pending() -> bool:
    """True when the first beauty render in this process will compile the fused bounce (numba, minutes, once per
    machine: ``README`` "What the kernels cost to compile") rather than load it from the kernel cache; False
    with the numpy reference or when it cannot be told."""
    from semantics_cli.render import kernels

    if not kernels.ACTIVE:
        return False
    from semantics_cli.render import fused_kernels, jit

    return jit.cached_here(fused_kernels.trace_paths) is False


def fallback_reason(ctx) -> str | None:
    """Why ``ctx``'s frame runs the wavefront stages rather than the fused bounce (None: it can run fused)."""
    if not kernels.ACTIVE:
        return "the numpy kernels are selected"
    if not ENABLED:
        return f"{ENV}=off"
    cfg = ctx.config
    if "beauty" not in cfg.aovs:
        return "no beauty AOV"
    if ctx.manifold is not None:
        return "manifold NEE (RenderConfig.manifold_nee)"
    from semantics_cli.render.embree.accelerator import Accelerator

    accel = _inner(ctx.accel)
    if type(accel) is not Accelerator:
        return "not the own Embree binding's accelerator"
    if not any(p is not None for p in accel._query_parts()):
        return "no geometry"
    if not _copies_share_materials(ctx):
        return "instanced copies of one prototype with different materials"
    if ctx.shading is not None:
        from semantics_cli.render.fused_shading import unsupported

        why = unsupported(ctx.shading)
        if why is not None:
            return why
    from semantics_cli.render.fused_presence import unsupported as cutouts_unsupported

    why = cutouts_unsupported(ctx)
    if why is not None:
        return why
    used = np.flatnonzero(np.bincount(ctx.tri_material))  # the material rows the frame uses
    if ctx.materials.any_coat and bool(np.any(np.take(ctx.materials.coat, used) > 0)):
        return "clearcoat lobes"
    if ctx.light_kernel_tables is None or ctx.surface_rows is None:
        return "no kernel tables"
    return None


def _copies_share_materials(ctx) -> bool:
    """Whether every instanced copy's material (its object's, ``kernels.instance_interact``) is its prototype
    rows' (``tri_material``), which the fused bounce reads for it."""
    it = ctx.table.instances
    if it is None or it.object.shape[0] <= 1:
        return True
    protos = it.prototypes
    proto = np.repeat(np.arange(len(protos.meshes)), np.diff(protos.copy_base))
    copy_mat = np.take(ctx.object_material, it.object[:-1])
    return bool(np.array_equal(copy_mat, np.take(ctx.tri_material, np.take(it.proto_row, proto))))


def _inner(accel):
    """The accelerator that traces: the cut-out wrapper's inner one (the fused bounce applies the frame's cut-outs
    itself, ``fused_cutouts``)."""
    d = getattr(accel, "__dict__", {})
    if "inner" in d and "presence" in d:
        return d["inner"]
    return accel


@dataclass
class FusedFrame:
    """What :func:`fused_kernels.trace_paths` reads of one frame, built once per frame context."""

    embree: tuple
    packets: tuple  # the 16-wide query functions' addresses and the lanes traced together (1 or 16)
    pairs: tuple
    surfaces: tuple
    materials: tuple
    lights: tuple
    hittable: tuple
    dome: tuple
    caustics: tuple
    flags: int
    shading: tuple = ()  # the connected inputs' tables (``fused_shading.shading_tables``)
    cone_start: tuple = (np.float32(0.0),) * 3  # a camera ray's cone (width, spread), the diffuse spread
    parts: tuple = ()  # the Embree parts whose scene handles ``embree`` holds (kept alive with it)
    light_paths: tuple | None = None  # the caustic light paths' tables (``light_path_tables``), None: no caustics
    placed: tuple = ()  # the instanced copies' and native curves' tables (``placed_tables``)
    keep: tuple = ()  # the accelerator's parts whose curve tessellation scenes ``placed`` holds (kept alive)
    cutouts: tuple = ()  # the frame's cut-outs (``fused_presence.cutout_tables``; off without any)
    cut_keep: tuple = ()  # the cut-out wrapper's occlusion accelerators whose scenes ``cutouts`` holds (kept alive)


def frame_tables(ctx) -> FusedFrame | None:
    """The frame's :class:`FusedFrame` (kept on ``ctx``), or None when it falls back (:func:`fallback_reason`)."""
    got = getattr(ctx, "_fused_frame", False)
    if got is False:
        ctx._fused_reason = fallback_reason(ctx)
        got = None if ctx._fused_reason is not None else _build(ctx)
        ctx._fused_frame = got
    return got


def light_path_frame(ctx) -> FusedFrame | None:
    """The tables the caustic light paths trace with (``light_path_kernels``): :func:`frame_tables`, or, when the
    frame's camera paths fall back only because they run manifold NEE (which the light paths do not depend on:
    their MIS is with the first hits' BSDF samples), tables built for them alone (kept on ``ctx``)."""
    got = frame_tables(ctx)
    if got is not None or getattr(ctx, "manifold", None) is None:
        return got
    kept = getattr(ctx, "_light_path_frame", False)
    if kept is False:
        solver, ctx.manifold = ctx.manifold, None
        try:
            reason = fallback_reason(ctx)
        finally:
            ctx.manifold = solver
        kept = _build(ctx) if reason is None else None
        ctx._light_path_frame = kept
    return kept


def beauty_path(ctx) -> str:
    """How the frame's beauty paths are traced (``RenderStats.beauty_path``): ``fused`` or ``wavefront: <why>``."""
    frame_tables(ctx)
    return "fused" if ctx._fused_frame is not None else f"wavefront: {ctx._fused_reason}"


def packet_width(cfg, accel) -> int:
    """How many rays the fused bounce traces per Embree call (``RenderConfig.packets``): 16 (``rtcIntersect16`` /
    ``rtcOccluded16``) with ``on``, or with ``auto`` where Embree runs 16-wide packets natively (AVX-512); else 1."""
    if cfg.packets == "on" or (cfg.packets == "auto" and 16 in accel.native_packets):
        return 16
    return 1


def _c(a, dtype=None):
    return np.ascontiguousarray(a, dtype=dtype)


def _build(ctx) -> FusedFrame:
    from semantics_cli.render import fused_kernels as fk
    from semantics_cli.render.embree.engine import EMBREE_FAR

    cfg, accel, m = ctx.config, _inner(ctx.accel), ctx.materials
    parts = beauty_parts(accel, ctx.camera.width * ctx.camera.height * cfg.spp)
    scenes = np.zeros((3, 2), dtype=np.int64)
    for q, part in enumerate(parts):  # one or two parts
        scenes[:, q] = (part.scene_for(ctx.robust_primary).handle, part.scene_for(ctx.robust).handle,
                        part.scene_for(ctx.robust).handle)
    rows = [_c(p.soup_rows, np.int64) for p in parts] + [np.zeros(1, dtype=np.int64)]
    embree = (accel.fn_intersect, accel.fn_occluded, scenes, np.int64(len(parts)), rows[0], rows[1],
              np.float32(EMBREE_FAR))
    from semantics_cli.render.fused_presence import cutout_tables

    cutouts, cut_keep = cutout_tables(ctx)
    packets = (accel.fn_intersect16, accel.fn_occluded16, np.int64(packet_width(cfg, accel)))
    count = 1 + (cfg.max_depth + 1) * PAIRS_PER_BOUNCE
    pair_keys = np.array([ctx.sampler._pair_key(p) for p in range(count)], dtype=np.uint64)
    pair_sobol = np.array([p in SOBOL_PAIRS for p in range(count)], dtype=np.bool_)
    _, bits = ctx.sampler.sobol_key(0)
    surfaces = (ctx.surface_rows, ctx.table.n0 is not None, _c(ctx.table.tri_object, np.int32),
                _c(ctx.tri_material, np.int64))
    albedo = ctx.first_hit_albedo if ctx.guides else np.zeros((3, 1), dtype=np.float32)
    materials = (_c(m.kind, np.int8), _c(m.diffuse, np.float32), _c(m.f0, np.float32), _c(m.alpha, np.float32),
                 _c(m.ior, np.float32), _c(m.emission, np.float32), _c(albedo, np.float32))
    kinds, f64, f32, select32, inv_select = ctx.light_kernel_tables
    from semantics_cli.render.scatter import SHADOW_SHORTEN

    lights = (_c(kinds, np.int64), _c(f64), _c(f32, np.float32), _c(ctx.lights.cdf, np.float64),
              _c(select32, np.float32), _c(inv_select, np.float32), float(SHADOW_SHORTEN), ctx.env_kernel_tables)
    hittable = hittable_tables(ctx)
    dome = ctx.dome
    flags = 0
    if dome is not None:
        flags |= fk.FLAG_DOME
        q = np.zeros(9) if dome.env is None else _c(dome.env.q.ravel(), np.float64)
        uniform = bool(dome.env is not None and dome.env.uniform)
        if dome.env is not None:
            flags |= fk.FLAG_ENV_DOME
        dome_tables = (_c(dome.radiance32.ravel(), np.float32), np.float32(dome.select_prob), q, uniform)
    else:
        dome_tables = (np.zeros(3, dtype=np.float32), np.float32(0.0), np.zeros(9), False)
    cz = ctx.caustics
    if cz is not None:
        flags |= fk.FLAG_CAUSTICS
        if cz.filter.name == "gaussian":
            flags |= fk.FLAG_GAUSSIAN
        caustics = (_c(cz.camera_row, np.float64), np.array([cz.width, cz.height], dtype=np.int64),
                    _pdf_table(cz), float(GAUSSIAN_RADIUS))
    else:
        caustics = (np.zeros(20), np.array([1, 1], dtype=np.int64), _pdf_table(None), float(GAUSSIAN_RADIUS))
    if ctx.guides:
        flags |= fk.FLAG_GUIDES
    if ctx.any_glass:
        flags |= fk.FLAG_ETA
    if ctx.any_emission:
        flags |= fk.FLAG_EMISSION
    from semantics_cli.render.fused_shading import shading_tables

    if ctx.shading is not None:
        flags |= fk.FLAG_SHADING
    from semantics_cli.render.path_stages import DIFFUSE_CONE_SPREAD

    cone = (*ctx.cone_start, DIFFUSE_CONE_SPREAD) if ctx.cones else (0.0, 0.0, 0.0)
    return FusedFrame(embree, packets, (pair_sobol, pair_keys, _c(bits, np.uint64)), surfaces, materials, lights, hittable,
                      dome_tables, caustics, flags, shading=shading_tables(ctx),
                      cone_start=tuple(np.float32(c) for c in cone), parts=tuple(parts),
                      light_paths=light_path_tables(ctx) if cz is not None else None,
                      placed=placed_tables(ctx, parts), keep=tuple(p for p in accel._query_parts() if p is not None),
                      cutouts=cutouts, cut_keep=cut_keep)


def _pdf_table(cz) -> tuple:
    """``cz.pdf_table`` as the kernels read it (``caustics.pdf_table``; None: a one-cell table of zeros)."""
    from semantics_cli.render.caustics import pdf_table

    block, start, knots, shift = cz.pdf_table if cz is not None else pdf_table(np.zeros(1, dtype=np.int64),
                                                                                np.zeros(1))
    return _c(block, np.uint16), _c(start, np.int32), _c(knots, np.float64), np.int64(shift)


def placed_tables(ctx, parts) -> tuple:
    """What ``fused_hits._decode`` and ``_instance_point`` read: the parts' top-level geometry tables
    (``BindingPart._layout``) concatenated - where each part's geometries start (parts + 1,) int64, their kinds,
    first rows and first copies (into the concatenated copy indices) - then per copy its transform (c, 12),
    normal matrix (c, 9), offset (c,) and object (c + 1,) (``surface.InstanceTable``; one zero row without
    copies); the curve tessellation scenes a curve hit's triangle is found in (``Accelerator.curve_hits``: the
    accelerator's query parts' when it asks for them, else none), where each one's primitive -> row table starts
    in the concatenated tables, and the curves' radii per object. The parts holding the tessellation scenes are
    the accelerator's (kept while the frame is)."""
    geo_off = np.zeros(len(parts) + 1, dtype=np.int64)
    kinds, bases, copy_bases, copies = [], [], [], []
    n_copies = 0
    for q, part in enumerate(parts):  # one or two parts
        geo_off[q + 1] = geo_off[q] + part.kind.shape[0]
        kinds.append(part.kind)
        bases.append(part.base)
        copy_bases.append(part.copy_base + n_copies)
        copies.append(part.copy_index)
        n_copies += part.copy_index.shape[0]
    geo = [_c(np.concatenate(x), np.int64) for x in (kinds, bases, copy_bases, copies + [np.zeros(1)])]
    it = ctx.table.instances
    if it is None or it.xf.shape[0] == 0:
        inst = (np.zeros((1, 12), dtype=np.float32), np.zeros((1, 9), dtype=np.float32),
                np.zeros(1, dtype=np.float32), np.full(1, -1, dtype=np.int32))
    else:
        inst = (_c(it.xf, np.float32), _c(it.nxf, np.float32), _c(it.offset, np.float32), _c(it.object, np.int32))
    accel = _inner(ctx.accel)
    tess = [p for p in accel._query_parts() if p is not None and p.tess_scene() is not None] if (
        accel.traces_curves() and accel.curve_triangles) else []
    tess_scenes = np.array([p.tess_scene().handle for p in tess], dtype=np.int64)
    tess_off = np.zeros(len(tess) + 1, dtype=np.int64)
    tess_off[1:] = np.cumsum([p.source.tess_rows.shape[0] for p in tess])
    tess_rows = _c(np.concatenate([p.source.tess_rows for p in tess] + [np.zeros(1)]), np.int64)
    radius = _c(accel._curve_radius, np.float32) if accel.traces_curves() else np.zeros(1, dtype=np.float32)
    return (geo_off, *geo, *inst, tess_scenes, tess_off, tess_rows, radius)


def beauty_parts(accel, samples: int) -> list:
    """The Embree parts the beauty's rays trace: one part of the whole frame when the frame has a moving part and
    building that part is cheap beside the rays (its primitives at most the frame's camera samples: Embree builds
    some ten million primitives a second and traces a few million rays, and a second traversal per ray costs about
    a third of one), else the engine's (``FrameAccelerator._query_parts``: static then moving, or the whole).

    The closest hits are the same either way (the engine's docstring); the part is the engine's whole-frame one,
    kept for the frame like the pixel-centre pass's.
    """
    from semantics_cli.render.embree.sources import PartSource

    parts = [p for p in accel._query_parts() if p is not None]
    if len(parts) == 2 and accel._static.source.size + accel._dynamic_src.size <= samples:
        with accel._build_lock:
            if accel._whole is None:
                accel._whole = accel._new_part(PartSource.concat(accel._static.source, accel._dynamic_src))
        parts = [accel._whole]
    return parts


def hittable_tables(ctx) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lights rays can cross (``LightTable.hittable``, in order) as ``hittable_kernels._crossing`` and
    ``_caustic_weight`` read them: kinds (H,) int64, float64 rows (H, HIT_F64), float32 rows (H, 8).

    float64: centre 0-2, r^2 3, nz 4-6, plane 7, ex and ey over their squared lengths 8-10 and 11-13, area 14,
    r 15, caustic light flag 16, its MIS constant (``count_ratio * select / area * cone_pdf``) 17, its cone's axis
    18-20 and 1 - cos 21, the selection probability 22; float32: centre 0-2, r^2 3, radiance 4-6.
    """
    from semantics_cli.render import hittable_kernels as hk
    from semantics_cli.render.lights import SphereLight

    lights = ctx.hittable
    kinds = np.zeros(len(lights), dtype=np.int64)
    r64 = np.zeros((len(lights), hk.HIT_F64))
    r32 = np.zeros((len(lights), 8), dtype=np.float32)
    for h, light in enumerate(lights):  # a handful of lights
        r64[h, 0:3] = light.centre
        r32[h, 0:3] = light.centre.astype(np.float32)
        if isinstance(light, SphereLight):
            kinds[h] = hk.HIT_SPHERE
            r64[h, 3] = light.r * light.r
            r32[h, 3] = np.float32(light.r * light.r)
            r64[h, 15] = light.r
        else:
            kinds[h] = hk.HIT_RECT if light.kind == "rect" else hk.HIT_DISK
            r64[h, 4:7] = light.nz
            r64[h, 7] = light.plane
            r64[h, 8:11] = light.ex_scaled.ravel()
            r64[h, 11:14] = light.ey_scaled.ravel()
            r64[h, 14] = light.area
        r64[h, 22] = light.select_prob
        r32[h, 4:7] = light.radiance32.ravel()
        cz = ctx.caustics
        c = None if cz is None else next((c for c in cz.lights if c.light is light), None)
        if c is not None:
            r64[h, 16] = 1.0
            r64[h, 17] = cz.count_ratio * c.select / c.area * c.cone_pdf
            r64[h, 18:21] = c.axis
            r64[h, 21] = c.one_minus_cos
    return kinds, r64, r32


def light_path_tables(ctx) -> tuple:
    """``ctx.caustics`` as ``light_path_kernels.trace_light_paths`` reads it (after the frame's tables)."""
    from semantics_cli.render import light_path_kernels as lk
    from semantics_cli.render.film import SPLAT_RADIUS, SPLAT_STDDEV
    from semantics_cli.render.lights import SphereLight

    cz = ctx.caustics
    lights = cz.lights
    kinds = np.zeros(len(lights), dtype=np.int64)
    r64 = np.zeros((len(lights), lk.LP_F64))
    r32 = np.zeros((len(lights), 4), dtype=np.float32)
    for j, c in enumerate(lights):  # a handful of lights
        light = c.light
        r64[j, 0:3] = light.centre
        if isinstance(light, SphereLight):
            kinds[j] = lk.LP_SPHERE
            r64[j, 3] = light.r
        else:
            kinds[j] = lk.LP_RECT if light.kind == "rect" else lk.LP_DISK
            r64[j, 4:7] = light.nz
            r64[j, 7:10] = light.ex.ravel()
            r64[j, 10:13] = light.ey.ravel()
        r64[j, 13:16] = light.radiance
        r64[j, 16:19] = c.axis
        r64[j, 19] = c.select / c.area * c.cone_pdf
        r32[j, 0:3] = c.axis.astype(np.float32)
        r32[j, 3] = np.float32(c.one_minus_cos)
    filt = {"gaussian": lk.FILTER_GAUSSIAN, "gaussian-splat": lk.FILTER_SPLAT}.get(cz.filter.name, lk.FILTER_BOX)
    alpha = -0.5 / SPLAT_STDDEV**2
    from semantics_cli.render.caustics import _SHORTEN

    return (kinds, r64, r32, _c(cz.cdf, np.float64), _c(cz.camera_row, np.float64),
            np.array([cz.width, cz.height], dtype=np.int64), np.int64(filt), _pdf_table(cz),
            float(GAUSSIAN_RADIUS), np.int64(cz.reach), float(alpha), float(np.exp(alpha * SPLAT_RADIUS**2)),
            float(cz.count_ratio), float(2.0 * ctx.table.radius), float(_SHORTEN))


def trace_light_paths(ctx, ff: FusedFrame, tile) -> tuple[np.ndarray, np.ndarray, int, int]:
    """``ctx.caustics.trace`` of ``tile``'s pixels through :func:`light_path_kernels.trace_light_paths`: deposits
    (pixel (m,) int64, rgb (m, 3) float64) and the closest and shadow rays traced."""
    from semantics_cli.render import fused_kernels as fk
    from semantics_cli.render import light_path_kernels as lk
    from semantics_cli.render.caustics import KEY_OFFSET
    from semantics_cli.render.fused_shading import scratch_materials

    cz = ctx.caustics
    pixel = tile.start + np.repeat(np.arange(tile.count, dtype=np.int64), cz.per_pixel)
    sample = np.tile(np.arange(cz.per_pixel, dtype=np.int64), tile.count)
    keys = ctx.sampler.path_keys(pixel + KEY_OFFSET, sample)
    get = ctx.sampler.get2d
    us, _ = get(pair_index(0, PAIR_SELECT), keys)
    start_u = np.stack([us, *get(pair_index(0, PAIR_LIGHT), keys), *get(pair_index(0, PAIR_BSDF), keys)])
    fn_c, fn_o, scenes, parts, rows0, rows1, far = ff.embree
    surf, smooth, _, tri_material = ff.surfaces
    shaded = bool(ff.flags & fk.FLAG_SHADING)
    # this call's own scratch columns (one per lane), and the block of float32 tables the lanes write them through
    materials = scratch_materials(ff.materials, lanes=lk.LANES) if shaded else (*ff.materials, _NO_BLOCK)
    kind, diffuse, f0, alpha, ior, emission, albedo, block = materials
    cut_counts = np.zeros(2, dtype=np.int64)
    pix, rgb, closest, shadow = lk.trace_light_paths(
        fn_c, fn_o, scenes, parts, rows0, rows1, far, keys, start_u, np.int64(cz.max_depth), *ff.pairs,
        surf, smooth, tri_material, kind, diffuse, f0, alpha, ior, *ff.light_paths, *ff.placed, ff.surfaces[2],
        block, shaded, *ff.shading, ff.cutouts, cut_counts,
    )
    if ff.cutouts[0]:  # the rays continued past absent surfaces, as the cut-out wrapper counts them (this thread's)
        counters = ctx.accel.counters
        counters.rays += int(cut_counts[0])
        counters.exhausted += int(cut_counts[1])
    return pix, rgb, int(closest), int(shadow)


#: The scratch block's stand-in in frames without connected inputs (never read).
_NO_BLOCK = np.zeros((14, 1), dtype=np.float32)


def trace_pass(ctx, ff: FusedFrame, samples, wave, tile_start: int) -> tuple[np.ndarray, int, int]:
    """Trace the camera paths ``wave`` of one pass whole into ``samples`` (``radiance``, ``primary_hit``, the
    guides): returns the primary hits' objects (n,) int32 and the closest and shadow rays traced."""
    from semantics_cli.render import fused_kernels as fk

    n = samples.pixel.shape[0]
    primary_hit = np.zeros(n, dtype=np.bool_)
    primary_obj = np.zeros(n, dtype=np.int32)
    guide_albedo = samples.albedo if samples.albedo is not None else np.zeros((3, 0), dtype=np.float32)
    guide_normal = samples.normal if samples.normal is not None else np.zeros((3, 0), dtype=np.float32)
    counter = np.zeros(1, dtype=np.int64)
    cut_counts = np.zeros(2, dtype=np.int64)
    cfg = ctx.config
    fn_c, fn_o, scenes, parts, rows0, rows1, far = ff.embree
    keys = wave.paths.keys
    first_u = np.stack([*ctx.sampler.get2d(pair_index(0, PAIR_LIGHT), keys),
                        *ctx.sampler.get2d(pair_index(0, PAIR_BSDF), keys)])
    materials = (*ff.materials, _NO_BLOCK)
    if ff.flags & fk.FLAG_SHADING:  # this call's own tables with a scratch column per lane (threads share ``ff``)
        from semantics_cli.render.fused_shading import scratch_materials

        materials = scratch_materials(ff.materials, lanes=fk.GROUP)
    closest, shadows = fk.trace_paths(
        fn_c, fn_o, scenes, parts, rows0, rows1,
        wave.origins, wave.directions, np.asarray(wave.tmax, dtype=np.float64), wave.paths.keys,
        samples.pixel + np.int64(tile_start), far, np.int64(cfg.max_depth), np.int64(cfg.rr_depth), np.int64(ff.flags),
        *ff.pairs, first_u, *ff.surfaces, *materials[:7], *ff.lights, *ff.hittable, *ff.dome, *ff.caustics,
        samples.radiance, primary_hit, primary_obj, guide_albedo, guide_normal, counter, *ff.placed, materials[7],
        *ff.shading, *ff.cone_start, *ff.packets, ff.cutouts, cut_counts,
    )
    if ff.cutouts[0]:  # the rays continued past absent surfaces, as the cut-out wrapper counts them (this thread's)
        counters = ctx.accel.counters
        counters.rays += int(cut_counts[0])
        counters.exhausted += int(cut_counts[1])
    samples.primary_hit = primary_hit
    return primary_obj, int(closest), int(shadows)
