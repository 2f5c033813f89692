"""The fused bounce (numba, through ``kernels._jit``): every bounce of a sample pass in one compiled call.

:func:`trace_paths` is the wavefront of ``path.trace_pass`` without the round
trips: one call per pass loops over the bounces and, in each, over the paths
still alive (depth-major, so the rays of one bounce are traced one after the
other, as coherently as the wavefront's; each path's state waits in a few
arrays between bounces), in groups of lanes (``fused_lanes``: a group's rays
traced by ``rtcIntersect1`` / ``rtcOccluded1`` per ray or by the 16-wide
packet functions, through the binding's function addresses,
``embree.kernels._call3`` / ``_call4``: an LLVM call through a pointer, no
Python, no GIL), and at every vertex does what the stages do, in their order
and with their scalar helpers:

* closest hit, decoded like ``embree.kernels._row`` (soup, instanced copy,
  native curve: ``fused_hits._decode``), continued past absent cut-out and
  coverage surfaces (``fused_cutouts``, the continuations ray by ray); at depth 0 the primary
  hit and its object, a copy's own (alpha, Cryptomatte);
* the area lights the ray crossed before its hit (``lights.*.intersect``), MIS
  against light sampling, or against the caustic light paths after glass
  (``caustics.CausticPaths.light_weight``);
* an escaped ray: the dome (constant or textured) with MIS; the path ends;
* the surface interaction (``kernels.interact_at``; a copy's placed by its
  transform as ``kernels.instance_interact`` does, a curve's the ray's point
  and Embree's normal as ``curve_hits`` does: ``fused_hits``); the group's hits on
  connected materials (textures, primvars) then evaluated together
  (``fused_shading_lanes.shade_lanes``: ``fused_shading_kernels.shade_hit``'s
  numbers, each lane's BSDF in a material column of its own); the first-hit
  guides, surface emission;
* diffuse / glossy vertices: the light's choice and sample (``light_kernels._light_sample``) lane by lane; then
  the group's opaque vertices together, vectorised (``vertex_lanes.opaque_lanes``: the shading frame, NEE's
  contribution, the BSDF sample, its weight and pdf), and their shadow rays queued; glass: the Fresnel choice
  (``_dielectric``);
* the tail, lane by lane: the caustic MIS ratio (``caustic_kernels._start_ratio``), Russian roulette, the next
  ray.

Every random number is the one the wavefront draws for that path, pair and
bounce (``sampling.PathSampler.get2d``: the pair keys and kinds are a table
built once per frame), so a fused render matches the wavefront path for path;
float32 arithmetic is in the stages' order, so it matches the compiled
wavefront to float rounding and the numpy reference to a few ulps (the sines
and cosines), a path that lands on the other side of some test (an edge, a
roulette threshold) diverging from there (``tests/test_render_fused.py``
states the measured agreement). ``render/fused.py`` says which frames run it.
Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import (
    _F0,
    _F1,
    _INV_PI,
    _dielectric,
    _max,
    _min,
    _power_heuristic,
)
from semantics_cli.render.caustic_kernels import _start_ratio
from semantics_cli.render.embree.kernels import _record
from semantics_cli.render.embree.library import RAYHIT_FLOATS
from semantics_cli.render.fused_cutouts import closest_lanes, occluded_lanes
from semantics_cli.render.fused_hits import _placed_point, _store3
from semantics_cli.render.fused_lanes import (
    GROUP,
    HF_A,
    HF_B,
    HF_CX,
    HF_ROWS,
    HF_T,
    HF_TOUCH,
    HI_COPY,
    HI_CURVE,
    HI_HIT,
    HI_PRIM,
    packet_record,
)
from semantics_cli.render.fused_shading_kernels import connected, widen
from semantics_cli.render.fused_shading_lanes import (
    W_ROWS,
    WI_ROWS,
    bent_normal,
    queue,
    shade_lanes,
)
from semantics_cli.render.hittable_kernels import (
    _caustic_weight,
    _crossing,
)
from semantics_cli.render.jit import _jit
from semantics_cli.render.kernels import _uniforms
from semantics_cli.render.light_kernels import _env_lookup, _env_pdf, _env_uv, _light_sample
from semantics_cli.render.vertex_lanes import (
    LANES,
    O_ALIVE,
    O_C,
    O_OK,
    O_PDF,
    O_ROWS,
    O_W,
    O_WT,
    V_ALPHA,
    V_B,
    V_D,
    V_DIF,
    V_F0,
    V_G,
    V_GLOSSY,
    V_INV_SEL,
    V_L,
    V_LE,
    V_LOBE,
    V_N,
    V_PL,
    V_ROWS,
    V_U,
    disk_angles,
    opaque_lanes,
    put3,
)

_INV_4PI32 = np.float32(1.0 / (4.0 * np.pi))

#: Flags of :func:`trace_paths`' ``flags`` (int64) argument.
FLAG_GUIDES, FLAG_ETA, FLAG_CAUSTICS, FLAG_EMISSION, FLAG_DOME, FLAG_ENV_DOME, FLAG_GAUSSIAN, FLAG_SHADING = (
    1, 2, 4, 8, 16, 32, 64, 128)

#: Rows of a group's vertex buffers, what the tail of the bounce (:func:`_bounces`) reads of each lane the
#: shading loop left scattering: float32 ``tv`` (T_ROWS, GROUP) (throughput, radiance, an opaque lane's BSDF
#: weight, the next direction, the point, geometric and shading normals, the incoming direction, the BSDF pdf,
#: the eta scale, the ray cone, the ray offset and the side it leaves on) and int64 ``ti`` (TI_ROWS, GROUP)
#: (the path, its state ``S_*``, an opaque lane's column of ``vertex_lanes``' inputs, alive so far).
T_B, T_R, T_W, T_WI, T_P, T_G, T_N, T_D, T_PDF, T_ETA, T_CW, T_CS, T_OFF, T_SIDE, T_THIT, T_ROWS = (
    0, 3, 6, 9, 12, 15, 18, 21, 24, 25, 26, 27, 28, 29, 30, 31)
TI_LANE, TI_STATE, TI_Q, TI_ALIVE, TI_M, TI_C, TI_FRONT, TI_ROWS = 0, 1, 2, 3, 4, 5, 6, 7
#: A lane's state: done, glass or opaque vertex (for the tail), or hit (its vertex after the group's shading).
S_DONE, S_GLASS, S_OPAQUE, S_HIT = 0, 1, 2, 3


@_jit(inline=True)
def _rows3(a, r, j, x, y, z):
    """Rows ``r``..``r + 2`` of column ``j`` of a table set to (``x``, ``y``, ``z``)."""
    a[r, j] = x
    a[r + 1, j] = y
    a[r + 2, j] = z


@_jit(inline=True)
def _park(tv, j, b0, b1, b2, r0, r1, r2, nx, ny, nz, eta_scale, cw, cs):
    """Lane ``j``'s throughput, radiance, shading normal, eta scale and ray cone into the tail's rows."""
    _rows3(tv, T_B, j, b0, b1, b2)
    _rows3(tv, T_R, j, r0, r1, r2)
    _rows3(tv, T_N, j, nx, ny, nz)
    tv[T_ETA, j] = eta_scale
    tv[T_CW, j] = cw
    tv[T_CS, j] = cs


@_jit
def trace_paths(fn_closest, fn_occluded, scenes, parts, rows0, rows1,
                origins, directions, tmax, keys, pixel, far, max_depth, rr_depth, flags,
                pair_sobol, pair_keys, bits, first_u,
                surf, smooth, tri_object, tri_material,
                mat_kind, diffuse_tab, f0_tab, alpha_tab, ior_tab, emission_tab, albedo_tab,
                kinds, f64, f32, cdf, select32, inv_select, shorten, env,
                hit_kind, hit64, hit32,
                dome_le, dome_sel32, dome_q, dome_uniform,
                cam, image, pdf_grid, radius,
                radiance, primary_hit, primary_obj, guide_albedo, guide_normal, lt_on_glass,
                geo_off, geo_kind, geo_base, copy_base, copy_index, xf, nxf, inst_offset, inst_object,
                tess_scenes, tess_off, tess_rows, curve_radius,
                sh_block, sh_int, sh_flt, sh_tri, sh_tex, cone_w0, cone_s0, cone_grow,
                fn_closest16, fn_occluded16, width, cut, cut_counts):
    """Trace the camera paths of one sample pass whole (module docstring): returns (closest rays, shadow rays).

    Rays: ``origins``, ``directions`` (3, n) float32, ``tmax`` (n,) float64 (``kernels.camera_paths``); ``keys``
    (n,) uint64 the path keys, ``pixel`` (n,) int64 their frame pixels; ``far`` float32 Embree's largest extent.
    Embree: the function addresses, ``scenes`` (3, 2) int64 the handles of the camera rays', the later rays' and
    the shadow rays' scenes of each of ``parts`` (1 or 2) parts traced in turn, and the parts' soup primitive ->
    surface row tables. Random numbers: per pair its kind (Sobol or hashed) and key, the Sobol
    direction bits. The frame: :func:`kernels.pack_surfaces`' rows, triangle objects and material rows; the
    material table's columns; the lights as ``kernels.nee_lights`` reads them, the hittable lights' rows
    (``fused.hittable_tables``); the dome's radiance, selection probability (float32), frame and sampling
    flag (a textured one: ``env``); the caustic paths' camera row, image size, filter pdf table and radius.
    ``flags``: ``FLAG_*``. Writes ``radiance`` (3, n) float32 per path, ``primary_hit`` (n,) bool,
    ``primary_obj`` (n,) int32 and, with ``FLAG_GUIDES``, ``guide_albedo`` and ``guide_normal`` (3, n).
    ``lt_on_glass`` (1,) int64 counts caustic MIS weights taken (for the tests). Instanced copies and native
    curves (``fused.placed_tables``): where each part's top-level geometries start (``geo_off``), their kinds,
    first rows and first copies, the copies' global indices (``fused_hits._decode``); per copy its transform,
    normal matrix, offset and object (``surface.InstanceTable``; ``inst_object`` with its sentinel); the curve
    tessellation scenes a curve hit's triangle is found in (none: the curve's row) with their primitive -> row
    tables and the curves' radii per object (``fused_hits._curve_row``). With ``FLAG_SHADING`` the hits of
    connected materials read their inputs through ``fused_shading_lanes.shade_lanes`` (``sh_*``:
    ``fused_shading.shading_tables``; the material tables' last ``GROUP`` columns are the lanes' scratch columns,
    the float32 ones rows of ``sh_block``: ``fused_shading.scratch_materials(lanes=GROUP)``) and each path carries its ray cone from
    (``cone_w0``, ``cone_s0``) float32, its spread grown by ``cone_grow`` at diffuse bounces. ``width``: 1 traces
    ray by ray, 16 in packets (``fn_closest16`` / ``fn_occluded16``: ``fused_lanes``). ``cut``: the frame's
    cut-outs (``fused_presence.cutout_tables``; traced by ``fused_cutouts``), ``cut_counts`` (2,) int64 the rays
    continued past absent surfaces and exhausted.
    """
    n = origins.shape[1]
    raw, off = _record(16)
    # the paths' state between bounces: depth-major, so the rays of one bounce are traced one after the
    # other (as coherent as the wavefront's: the camera rays of a pixel, the shadow rays towards one light)
    state_o = origins.copy()
    state_d = directions.copy()
    stf = np.zeros(n, dtype=np.float32)
    sb = np.ones((3, n), dtype=np.float32)
    spdf = np.zeros(n, dtype=np.float32)
    spn = np.zeros((3, n), dtype=np.float32)
    ses = np.ones(n, dtype=np.float32)
    slt = np.zeros(n)
    scw = np.full(n, cone_w0, dtype=np.float32)  # the ray cones (width, spread) of textured frames
    scs = np.full(n, cone_s0, dtype=np.float32)
    live = np.arange(n)
    # a group's buffers (``fused_lanes``): its hits, its queued shadow rays and their contributions
    pk, pk_off = packet_record()
    hi = np.zeros((4, GROUP), dtype=np.int64)
    hf = np.zeros((HF_ROWS, GROUP), dtype=np.float32)
    so = np.zeros((6, GROUP), dtype=np.float32)
    st = np.zeros(GROUP, dtype=np.float32)
    sc = np.zeros((3, GROUP), dtype=np.float32)
    sidx = np.zeros(GROUP, dtype=np.int64)
    blocked = np.zeros(GROUP, dtype=np.bool_)
    order = np.zeros(2 * GROUP + 8, dtype=np.int64)  # the packets' lane order (``fused_lanes.octant_order``)
    sx = np.zeros(GROUP)  # the queued shadow rays' extents in float64 (``fused_cutouts.occluded_lanes``)
    tv = np.zeros((T_ROWS, GROUP), dtype=np.float32)  # what the bounce's tail reads of each lane
    ti = np.zeros((TI_ROWS, GROUP), dtype=np.int64)
    tl = np.zeros(GROUP)
    vq = np.zeros(V_ROWS * LANES, dtype=np.float32)  # the group's opaque vertices (``vertex_lanes``, flat)
    vo = np.zeros(O_ROWS * LANES, dtype=np.float32)
    vd = np.zeros(GROUP)  # their light samples' distances
    # the group's hits on connected materials (``fused_shading_lanes``, flat): inputs and work rows
    lf = np.zeros(W_ROWS * LANES, dtype=np.float32)  # (a group of one material is evaluated in place)
    li = np.zeros(WI_ROWS * LANES, dtype=np.int64)
    wf = np.zeros(W_ROWS * LANES, dtype=np.float32)
    wi = np.zeros(WI_ROWS * LANES, dtype=np.int64)
    return _bounces(fn_closest, fn_occluded, scenes, parts, rows0, rows1,
                    origins, directions, tmax, keys, pixel, far, max_depth, rr_depth, flags,
                    pair_sobol, pair_keys, bits, first_u,
                    surf, smooth, tri_object, tri_material,
                    mat_kind, diffuse_tab, f0_tab, alpha_tab, ior_tab, emission_tab, albedo_tab,
                    kinds, f64, f32, cdf, select32, inv_select, shorten, env,
                    hit_kind, hit64, hit32,
                    dome_le, dome_sel32, dome_q, dome_uniform,
                    cam, image, pdf_grid, radius,
                    radiance, primary_hit, primary_obj, guide_albedo, guide_normal, lt_on_glass,
                    raw, off, state_o, state_d, stf, sb, spdf, spn, ses, slt, live,
                    geo_off, geo_kind, geo_base, copy_base, copy_index, xf, nxf, inst_offset, inst_object,
                    tess_scenes, tess_off, tess_rows, curve_radius,
                    sh_block, sh_int, sh_flt, sh_tri, sh_tex, cone_grow, scw, scs,
                    fn_closest16, fn_occluded16, width, pk, pk_off, hi, hf, so, st, sc, sidx, blocked, order,
                    cut, cut_counts, sx, tv, ti, tl, vq, vo, vd, lf, li, wf, wi)


@_jit(nrt=False)
def _bounces(fn_closest, fn_occluded, scenes, parts, rows0, rows1,
             origins, directions, tmax, keys, pixel, far, max_depth, rr_depth, flags,
             pair_sobol, pair_keys, bits, first_u,
             surf, smooth, tri_object, tri_material,
             mat_kind, diffuse_tab, f0_tab, alpha_tab, ior_tab, emission_tab, albedo_tab,
             kinds, f64, f32, cdf, select32, inv_select, shorten, env,
             hit_kind, hit64, hit32,
             dome_le, dome_sel32, dome_q, dome_uniform,
             cam, image, pdf_grid, radius,
             radiance, primary_hit, primary_obj, guide_albedo, guide_normal, lt_on_glass,
             raw, off, state_o, state_d, stf, sb, spdf, spn, ses, slt, live,
             geo_off, geo_kind, geo_base, copy_base, copy_index, xf, nxf, inst_offset, inst_object,
             tess_scenes, tess_off, tess_rows, curve_radius,
             sh_block, sh_int, sh_flt, sh_tri, sh_tex, cone_grow, scw, scs,
             fn_closest16, fn_occluded16, width, pk, pk_off, hi, hf, so, st, sc, sidx, blocked, order,
             cut, cut_counts, sx, tv, ti, tl, vq, vo, vd, lf, li, wf, wi):
    """:func:`trace_paths`' loop over the bounces, compiled without numba's runtime (``render/jit._jit``): the
    arrays it reads and writes are all the caller's, the records, the paths' state and the group's buffers
    included. Each bounce goes through its live paths in groups (``fused_lanes``): the group's closest hits; every
    lane's hit, interaction and material, a glass lane's scattering, an opaque lane's light sample (what the tail
    needs in ``tv`` / ``ti``, an opaque vertex in the lanes' ``vq``); the opaque lanes together
    (``vertex_lanes``, vectorised, the same floats) and their shadow rays queued; the tail of every lane that
    scattered; then the queue's shadow rays, a lane's contribution added after its other terms of the bounce, as
    the per-ray loop did."""
    n = origins.shape[1]
    guides = (flags & FLAG_GUIDES) != 0
    has_eta = (flags & FLAG_ETA) != 0
    caustics = (flags & FLAG_CAUSTICS) != 0
    emission = (flags & FLAG_EMISSION) != 0
    has_dome = (flags & FLAG_DOME) != 0
    env_dome = (flags & FLAG_ENV_DOME) != 0
    gaussian = (flags & FLAG_GAUSSIAN) != 0
    shaded = (flags & FLAG_SHADING) != 0
    scratch = mat_kind.shape[0] - GROUP  # a group lane's material column: scratch + lane
    sh_kind = mat_kind
    count = kinds.shape[0]
    hittable = hit_kind.shape[0]
    last = tri_object.shape[0] - 1
    f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
    w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
    ptr = raw.ctypes.data + off
    closest = 0
    shadows = 0
    for i in range(n):
        x = tmax[i]
        stf[i] = np.float32(x if x <= far or x != x else far)
    m_live = n
    for depth in range(max_depth + 1):
        kept = 0
        for g0 in range(0, m_live, GROUP):
            gn = min(GROUP, m_live - g0)
            # ---- closest hits: each part in turn, the later ones clipped to the hits so far (``engine``), past
            # absent cut-outs (``fused_cutouts``)
            closest_lanes(width, fn_closest, fn_closest16, depth, scenes, parts, f, w, ptr, pk, pk_off, live, g0, gn,
                          state_o, state_d, stf, rows0, rows1, geo_off, geo_kind, geo_base, copy_base, copy_index,
                          last, hi, hf, (keys, tmax, far, surf, pair_sobol, pair_keys, bits, cut_counts, order), cut)
            closest += gn
            ns = 0
            # the group's hit rows read together first: their cache misses overlap (measured +1.5-2 %)
            acc = _F0
            for j in range(gn):
                p_ = hi[HI_PRIM, j]
                acc += surf[p_, 0] + surf[p_, 21] + np.float32(tri_material[p_])
            hf[HF_TOUCH, 0] = acc  # (kept, so the reads are)
            nq = 0
            nc = 0
            for j in range(gn):
                i = live[g0 + j]
                ti[TI_LANE, j] = i
                ti[TI_STATE, j] = S_DONE
                k = keys[i]
                ox, oy, oz = state_o[0, i], state_o[1, i], state_o[2, i]
                dx, dy, dz = state_d[0, i], state_d[1, i], state_d[2, i]
                b0, b1, b2 = sb[0, i], sb[1, i], sb[2, i]
                r0, r1, r2 = radiance[0, i], radiance[1, i], radiance[2, i]
                prev_pdf = spdf[i]
                pnx, pny, pnz = spn[0, i], spn[1, i], spn[2, i]
                eta_scale = ses[i]
                lt = slt[i]
                cw, cs = scw[i], scs[i]
                # ---- the closest hit (``fused_lanes.closest_group``)
                hit = hi[HI_HIT, j] != 0
                prim, copy, curve = hi[HI_PRIM, j], hi[HI_COPY, j], hi[HI_CURVE, j] != 0
                t_hit, a, bb = hf[HF_T, j], hf[HF_A, j], hf[HF_B, j]
                cx, cy, cz = hf[HF_CX, j], hf[HF_CX + 1, j], hf[HF_CX + 2, j]
                if depth == 0:
                    primary_hit[i] = hit
                    primary_obj[i] = inst_object[copy] if copy >= 0 else tri_object[prim]
                # ---- the area lights crossed before the hit (transparent emitters)
                for h in range(hittable):
                    crossed, pdf_l = _crossing(hit_kind[h], hit64, hit32, h, ox, oy, oz, dx, dy, dz, t_hit)
                    if crossed:
                        light_pdf = np.float32(hit64[h, 22] * pdf_l)
                        wt = _power_heuristic(prev_pdf, light_pdf) if prev_pdf > _F0 else _F1
                        if caustics and prev_pdf == _F0 and lt > 0.0:
                            wt = _caustic_weight(hit_kind[h], hit64, h, ox, oy, oz, dx, dy, dz, lt)
                            lt_on_glass[0] += 1
                        r0 += b0 * (hit32[h, 4] * wt)
                        r1 += b1 * (hit32[h, 5] * wt)
                        r2 += b2 * (hit32[h, 6] * wt)
                if not hit:
                    # ---- escaped: the dome's radiance (MIS), the path ends
                    if has_dome:
                        if env_dome:
                            u, v, sin_t = _env_uv(dome_q, np.float64(dx), np.float64(dy), np.float64(dz))
                            le0, le1, le2 = _env_lookup(env, u, v)
                            pdf = _INV_4PI32 if dome_uniform else _env_pdf(env, u, v, sin_t)
                        else:
                            le0, le1, le2 = dome_le[0], dome_le[1], dome_le[2]
                            pdf = _max(pnx * dx + pny * dy + pnz * dz, _F0) * _INV_PI
                        lp = dome_sel32 * pdf
                        wt = _power_heuristic(prev_pdf, lp) if prev_pdf > _F0 else _F1
                        r0 += b0 * (le0 * wt)
                        r1 += b1 * (le1 * wt)
                        r2 += b2 * (le2 * wt)
                    _store3(radiance, i, r0, r1, r2)
                    continue
                # ---- surface interaction
                # (a copy's prototype rows hold its copies' one material: ``fused.fallback_reason``)
                px, py, pz, gx, gy, gz, nx, ny, nz, front, offset, prim, a, bb = _placed_point(
                    copy, curve, surf, prim, a, bb, ox, oy, oz, dx, dy, dz, t_hit, cx, cy, cz, smooth, xf, nxf,
                    inst_offset, fn_closest, f, w, ptr, tess_scenes, tess_off, tess_rows, curve_radius, tri_object)
                m = tri_material[prim]
                # ---- the vertex waits for the group's shading: what the rest needs in the tail's rows
                ti[TI_STATE, j] = S_HIT
                ti[TI_M, j] = m
                ti[TI_C, j] = -1
                if shaded and connected(m, sh_int):  # queued: its BSDF into its lane's column, its normal map's normal
                    queue(lf, li, nc, a, bb, t_hit, dx, dy, dz, gx, gy, gz, nx, ny, nz, cw, cs, m, prim, front,
                          scratch + j)
                    ti[TI_C, j] = nc
                    nc += 1
                ti[TI_FRONT, j] = 1 if front else 0
                _park(tv, j, b0, b1, b2, r0, r1, r2, nx, ny, nz, eta_scale, cw, cs)
                _rows3(tv, T_P, j, px, py, pz)
                _rows3(tv, T_G, j, gx, gy, gz)
                _rows3(tv, T_D, j, dx, dy, dz)
                tv[T_OFF, j] = offset
                tv[T_THIT, j] = t_hit
                tl[j] = lt
            if nc > 0:  # the group's hits on connected materials together (``fused_shading_lanes``)
                shade_lanes(nc, lf, li, wf, wi, sh_kind, sh_block, sh_int, sh_flt, sh_tri, sh_tex)
            for j in range(gn):
                if ti[TI_STATE, j] != S_HIT:
                    continue
                ti[TI_STATE, j] = S_DONE
                i = ti[TI_LANE, j]
                k = keys[i]
                b0, b1, b2 = tv[T_B, j], tv[T_B + 1, j], tv[T_B + 2, j]
                r0, r1, r2 = tv[T_R, j], tv[T_R + 1, j], tv[T_R + 2, j]
                px, py, pz = tv[T_P, j], tv[T_P + 1, j], tv[T_P + 2, j]
                gx, gy, gz = tv[T_G, j], tv[T_G + 1, j], tv[T_G + 2, j]
                dx, dy, dz = tv[T_D, j], tv[T_D + 1, j], tv[T_D + 2, j]
                eta_scale = tv[T_ETA, j]
                cw, cs = tv[T_CW, j], tv[T_CS, j]
                offset = tv[T_OFF, j]
                t_hit = tv[T_THIT, j]
                front = ti[TI_FRONT, j] != 0
                lt = tl[j]
                m = ti[TI_M, j]
                c_ = ti[TI_C, j]
                if c_ >= 0:
                    m = scratch + j
                    nx, ny, nz = bent_normal(lf, c_)
                else:
                    nx, ny, nz = tv[T_N, j], tv[T_N + 1, j], tv[T_N + 2, j]
                if guides and depth == 0:
                    for c in range(3):
                        guide_albedo[c, i] = albedo_tab[c, m]
                    guide_normal[0, i] = nx
                    guide_normal[1, i] = ny
                    guide_normal[2, i] = nz
                if emission:
                    r0 += b0 * emission_tab[0, m]
                    r1 += b1 * emission_tab[1, m]
                    r2 += b2 * emission_tab[2, m]
                if depth == max_depth:
                    _store3(radiance, i, r0, r1, r2)
                    continue
                glass = mat_kind[m] == 2
                side = _F1
                if glass:
                    # ---- smooth dielectric: the Fresnel choice (``bsdf_kernels.scatter_dielectric``)
                    if depth == 0:
                        u_b = first_u[2, i]
                    else:
                        u_b, _ = _uniforms(k, 1 + depth * 4 + 1, pair_sobol, pair_keys, bits)
                    ior = ior_tab[m]
                    eta = ior if front else _F1 / ior
                    wox, woy, woz = -dx, -dy, -dz
                    wx, wy, wz, scale, refracted = _dielectric(wox, woy, woz, nx, ny, nz, eta, u_b)
                    sd = wx * gx + wy * gy + wz * gz
                    if (sd >= _F0) if refracted else (sd <= _F0):
                        wx, wy, wz, scale, refracted = _dielectric(wox, woy, woz, gx, gy, gz, eta, u_b)
                        sd = wx * gx + wy * gy + wz * gz
                    alive = (sd < _F0) if refracted else (sd > _F0)
                    mask = _F1 if alive else _F0
                    b0 = b0 * scale * mask
                    b1 = b1 * scale * mask
                    b2 = b2 * scale * mask
                    if has_eta and refracted:
                        eta_scale = eta_scale * (eta * eta)
                    side = _F1 if sd >= _F0 else -_F1
                    ti[TI_STATE, j] = S_GLASS
                    ti[TI_ALIVE, j] = 1 if alive else 0
                    _rows3(tv, T_WI, j, wx, wy, wz)
                    tv[T_PDF, j] = _F0
                else:  # (its direction, weight, pdf and alive come from the lanes)
                    # ---- an opaque vertex: the light's choice and sample here, the rest in the group's lanes
                    # (``vertex_lanes.opaque_lanes``) below
                    u_sel, u_lobe = _uniforms(k, 1 + depth * 4 + 2, pair_sobol, pair_keys, bits)
                    if depth == 0:
                        lu0, lu1 = first_u[0, i], first_u[1, i]
                        bu0, bu1 = first_u[2, i], first_u[3, i]
                    else:
                        lu0, lu1 = _uniforms(k, 1 + depth * 4 + 0, pair_sobol, pair_keys, bits)
                        bu0, bu1 = _uniforms(k, 1 + depth * 4 + 1, pair_sobol, pair_keys, bits)
                    j_ = 0
                    if count > 1:
                        us = np.float64(u_sel)
                        while j_ < count and cdf[j_] <= us:
                            j_ += 1
                        if j_ > count - 1:
                            j_ = count - 1
                    lx, ly, lz, dist, le0, le1, le2, pdf = _light_sample(kinds[j_], f64, f32, j_, px, py, pz, nx, ny,
                                                                         nz, lu0, lu1, env)
                    glossy = mat_kind[m] == 1
                    put3(vq, V_N, nq, nx, ny, nz)
                    put3(vq, V_D, nq, dx, dy, dz)
                    put3(vq, V_G, nq, gx, gy, gz)
                    put3(vq, V_DIF, nq, diffuse_tab[0, m], diffuse_tab[1, m], diffuse_tab[2, m])
                    if glossy:
                        put3(vq, V_F0, nq, f0_tab[0, m], f0_tab[1, m], f0_tab[2, m])
                        vq[V_ALPHA * LANES + nq] = alpha_tab[m]
                    else:
                        put3(vq, V_F0, nq, _F0, _F0, _F0)
                        vq[V_ALPHA * LANES + nq] = _F0
                    vq[V_GLOSSY * LANES + nq] = _F1 if glossy else _F0
                    put3(vq, V_L, nq, lx, ly, lz)
                    put3(vq, V_LE, nq, le0, le1, le2)
                    vq[V_PL * LANES + nq] = pdf * select32[j_]
                    vq[V_INV_SEL * LANES + nq] = inv_select[j_]
                    put3(vq, V_B, nq, b0, b1, b2)
                    vq[V_U * LANES + nq] = bu0
                    vq[(V_U + 1) * LANES + nq] = bu1
                    vq[V_LOBE * LANES + nq] = u_lobe
                    vd[nq] = dist
                    ti[TI_Q, j] = nq
                    nq += 1
                    ti[TI_STATE, j] = S_OPAQUE
                if shaded:  # (the cone grows by the lobe of the lane's own material column)
                    cw, cs = widen(cw, cs, t_hit, mat_kind[m], alpha_tab[m], cone_grow)
                # ---- what the tail needs (the point, normals, direction, offset and ``tl`` are as parked)
                _park(tv, j, b0, b1, b2, r0, r1, r2, nx, ny, nz, eta_scale, cw, cs)
                tv[T_SIDE, j] = side
            if nq > 0:  # the opaque vertices in lanes, then their shadow rays queued, their samples for the tail
                disk_angles(vq, nq)
                opaque_lanes(vq, vo, nq)
                for j in range(gn):
                    if ti[TI_STATE, j] != S_OPAQUE:
                        continue
                    c_ = ti[TI_Q, j]
                    ti[TI_ALIVE, j] = 1 if vo[O_ALIVE * LANES + c_] > _F0 else 0
                    tv[T_PDF, j] = vo[O_PDF * LANES + c_]
                    _rows3(tv, T_W, j, vo[O_WT * LANES + c_], vo[(O_WT + 1) * LANES + c_], vo[(O_WT + 2) * LANES + c_])
                    _rows3(tv, T_WI, j, vo[O_W * LANES + c_], vo[(O_W + 1) * LANES + c_], vo[(O_W + 2) * LANES + c_])
                    if vo[O_OK * LANES + c_] > _F0:  # (``fused_lanes.occluded_group``: added if unblocked)
                        offset = tv[T_OFF, j]
                        ext = vd[c_] * shorten if np.isfinite(vd[c_]) else np.inf
                        st[ns] = np.float32(ext if ext <= far or ext != ext else far)
                        sx[ns] = ext
                        so[0, ns] = tv[T_P, j] + tv[T_G, j] * offset
                        so[1, ns] = tv[T_P + 1, j] + tv[T_G + 1, j] * offset
                        so[2, ns] = tv[T_P + 2, j] + tv[T_G + 2, j] * offset
                        so[3, ns] = vq[V_L * LANES + c_]
                        so[4, ns] = vq[(V_L + 1) * LANES + c_]
                        so[5, ns] = vq[(V_L + 2) * LANES + c_]
                        sc[0, ns] = vo[O_C * LANES + c_]
                        sc[1, ns] = vo[(O_C + 1) * LANES + c_]
                        sc[2, ns] = vo[(O_C + 2) * LANES + c_]
                        sidx[ns] = ti[TI_LANE, j]
                        ns += 1
                        shadows += 1
            # ---- the tail of every lane that scattered: its BSDF weight, the caustic ratio, Russian roulette, the
            # next ray and its state for the next bounce
            for j in range(gn):
                state = ti[TI_STATE, j]
                if state == S_DONE:
                    continue
                i = ti[TI_LANE, j]
                b0, b1, b2 = tv[T_B, j], tv[T_B + 1, j], tv[T_B + 2, j]
                prev_pdf = tv[T_PDF, j]
                alive = ti[TI_ALIVE, j] != 0
                glass = state == S_GLASS
                if not glass:  # (the lanes' weight and pdf, ``opaque_lanes``)
                    mask = _F1 if alive else _F0
                    b0 = b0 * tv[T_W, j] * mask
                    b1 = b1 * tv[T_W + 1, j] * mask
                    b2 = b2 * tv[T_W + 2, j] * mask
                px, py, pz = tv[T_P, j], tv[T_P + 1, j], tv[T_P + 2, j]
                gx, gy, gz = tv[T_G, j], tv[T_G + 1, j], tv[T_G + 2, j]
                wx, wy, wz = tv[T_WI, j], tv[T_WI + 1, j], tv[T_WI + 2, j]
                eta_scale = tv[T_ETA, j]
                lt = tl[j]
                # ---- the caustic light paths' MIS ratio (``path.caustic_ratios``)
                if caustics:
                    if depth == 0:
                        lt = 0.0
                        if not glass and alive:
                            lt = _start_ratio(px, py, pz, gx, gy, gz, wx, wy, wz, prev_pdf, pixel[i], cam, image[0],
                                              image[1], gaussian, pdf_grid, radius)
                    elif lt > 0.0 and glass:
                        dx, dy, dz = tv[T_D, j], tv[T_D + 1, j], tv[T_D + 2, j]
                        cos_o = np.float64(abs(gx * -dx + gy * -dy + gz * -dz))
                        cos_i = np.float64(abs(gx * wx + gy * wy + gz * wz))
                        lt = lt * cos_i / cos_o if cos_o > 0 else 0.0
                    else:
                        lt = 0.0
                # ---- Russian roulette
                if depth >= rr_depth:
                    q0, q1, q2 = (b0 * eta_scale, b1 * eta_scale, b2 * eta_scale) if has_eta else (b0, b1, b2)
                    survive = _min(_max(_max(q0, q1), q2), _F1)
                    ru, _ = _uniforms(keys[i], 1 + depth * 4 + 3, pair_sobol, pair_keys, bits)
                    alive = alive and ru < survive
                    div = survive if alive else _F1
                    b0 = b0 / div
                    b1 = b1 / div
                    b2 = b2 / div
                radiance[0, i] = tv[T_R, j]
                radiance[1, i] = tv[T_R + 1, j]
                radiance[2, i] = tv[T_R + 2, j]
                if not alive:
                    continue
                # ---- the next ray, offset to the side it leaves on; the survivor's state for the next bounce
                kk = tv[T_OFF, j] * tv[T_SIDE, j]
                _store3(state_o, i, px + gx * kk, py + gy * kk, pz + gz * kk)
                _store3(state_d, i, wx, wy, wz)
                _store3(sb, i, b0, b1, b2)
                _store3(spn, i, tv[T_N, j], tv[T_N + 1, j], tv[T_N + 2, j])
                stf[i] = far
                spdf[i] = prev_pdf
                ses[i] = eta_scale
                slt[i] = lt
                scw[i] = tv[T_CW, j]
                scs[i] = tv[T_CS, j]
                live[kept] = i
                kept += 1
            # ---- the queued shadow rays, each unblocked one's contribution
            occluded_lanes(width, fn_occluded, fn_occluded16, scenes, parts, f, w, ptr, pk, pk_off, so, st, ns,
                           blocked, fn_closest, depth, sidx, sx, last,
                           (keys, tmax, far, surf, pair_sobol, pair_keys, bits, cut_counts, order), cut)
            for s_ in range(ns):
                if not blocked[s_]:
                    i = sidx[s_]
                    radiance[0, i] += sc[0, s_]
                    radiance[1, i] += sc[1, s_]
                    radiance[2, i] += sc[2, s_]
        m_live = kept
        if m_live == 0:
            break
    return closest, shadows
