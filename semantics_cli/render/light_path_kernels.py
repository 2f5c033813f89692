"""The caustic light paths in one compiled call per batch (numba, through ``kernels._jit``), Embree per ray.

:func:`trace_light_paths` is ``caustics.CausticPaths.trace`` (the numpy
reference, whose docstring says what is traced and why) as one loop over the
light-path vertices and, in each, over the paths still alive, calling
``rtcIntersect1`` / ``rtcOccluded1`` through the binding's addresses like the
fused bounce (``fused_kernels``): the light's point and direction, the hits,
the Fresnel choices through glass, the connection of the first diffuse/glossy
vertex after glass to the camera (its film point, BSDF, camera Jacobian, the
shadow ray towards the near plane) and the deposits over the filter's
footprint with their MIS weights. The same random numbers as the reference,
the same deposits in the same order; float64 arithmetic that numpy does with
BLAS (the camera's axes times the point) may differ in the last bit, so the
deposits agree to float64 rounding (``tests/test_render_fused.py``).
Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.bsdf_kernels import (
    _F0,
    _F1,
    _INV_PI,
    _basis,
    _dielectric,
    _glossy_eval,
    _lobe_terms,
    _max,
)
from semantics_cli.render.caustic_kernels import _cell_pdf
from semantics_cli.render.embree.kernels import _call3, _record
from semantics_cli.render.embree.library import RAYHIT_FLOATS
from semantics_cli.render.fused_cutouts import _tables, through_apart
from semantics_cli.render.fused_hits import _closest, _load, _placed_point, _store3
from semantics_cli.render.fused_shading_kernels import connected
from semantics_cli.render.fused_shading_lanes import W_ROWS, WI_ROWS, bent_normal, queue, shade_lanes
from semantics_cli.render.jit import _jit
from semantics_cli.render.kernels import _uniforms
from semantics_cli.render.light_kernels import _cone_local, _rect_or_disk
from semantics_cli.render.vertex_lanes import LANES

#: Light kinds of ``cl_kind``; pixel filters of ``filt``.
LP_SPHERE, LP_RECT, LP_DISK = 0, 1, 2
FILTER_BOX, FILTER_GAUSSIAN, FILTER_SPLAT = 0, 1, 2
#: Columns of the caustic lights' float64 rows (``fused.light_path_tables``).
LP_F64 = 24
#: What :func:`_vertex` parks of a group's hits: float32 rows ``pf`` (point, geometric and shading normals, the
#: offset) and int64 rows ``pi`` (the path, its queue column (-1: none, -2: no hit), material row, front side).
PF_P, PF_G, PF_N, PF_OFF, PF_ROWS = 0, 3, 6, 9, 10
PI_I, PI_Q, PI_M, PI_FRONT, PI_ROWS = 0, 1, 2, 3, 4


@_jit(inline=True)
def _gauss_pdf(o, pdf_grid, radius):
    """``CausticPaths._gauss_pdf`` of one offset (``pdf_grid``: ``CausticPaths.pdf_table``)."""
    pdf = _cell_pdf(pdf_grid, o, radius)
    return pdf if pdf >= 0.0 else 0.0


@_jit(inline=True)
def _density(filt, px, py, x, y, pdf_grid, radius):
    ox = px - x - 0.5
    oy = py - y - 0.5
    if filt == FILTER_GAUSSIAN:
        return _gauss_pdf(ox, pdf_grid, radius) * _gauss_pdf(oy, pdf_grid, radius)
    return 1.0 if (abs(ox) <= 0.5 and abs(oy) <= 0.5) else 0.0


@_jit(inline=True)
def _splat(d, alpha, cutoff):
    """``film.splat_weight`` of one distance."""
    return max(0.0, np.exp(alpha * d * d) - cutoff)


@_jit
def _grown(pix, rgb, m, need):
    """``pix`` (c,) and ``rgb`` (c, 3) with room for ``need`` rows at least (twice the room), their first ``m``
    rows kept."""
    size = max(2 * pix.shape[0], need)
    p = np.zeros(size, dtype=pix.dtype)
    r = np.zeros((size, 3))
    p[:m] = pix[:m]
    r[:m] = rgb[:m]
    return p, r


@_jit
def trace_light_paths(fn_closest, fn_occluded, scenes, parts, rows0, rows1, far,
                      keys, start_u, max_depth, pair_sobol, pair_keys, bits,
                      surf, smooth, tri_material, mat_kind, diffuse_tab, f0_tab, alpha_tab, ior_tab,
                      cl_kind, cl64, cl32, cdf, cam, image, filt, pdf_grid, radius, reach, splat_alpha,
                      splat_cut, count_ratio, scale, shorten,
                      geo_off, geo_kind, geo_base, copy_base, copy_index, xf, nxf, inst_offset, inst_object,
                      tess_scenes, tess_off, tess_rows, curve_radius, tri_object,
                      sh_block, shaded, sh_int, sh_flt, sh_tri, sh_tex, cut, cut_counts):
    """The light paths of path keys ``keys`` (n,) uint64 whose first pairs ``start_u`` (5, n) float32 (the light's
    choice, its point, the direction: ``PathSampler.get2d`` of pairs ``pair_index(0, PAIR_SELECT)``'s first,
    ``PAIR_LIGHT``, ``PAIR_BSDF``, drawn beforehand by the vectorised kernels) are given: deposits (pixel (m,) int64, rgb (m, 3) float64) and the
    closest and shadow rays traced.

    Embree, random numbers and the frame's tables as in :func:`fused_kernels.trace_paths` (the bounce scenes:
    ``scenes[1]``, shadow rays ``scenes[2]``). The caustic lights (``CausticPaths.lights``): kinds
    (``LP_*``), float64 rows (centre 0-2, radius 3, nz 4-6, ex 7-9, ey 10-12, radiance 13-15, the cone's axis
    16-18, the light path's pdf ``select / area * cone_pdf`` 19) and float32 rows (axis 0-2, its 1 - cos 3), the
    selection cdf. The camera: ``CausticPaths.camera_row``, image (2,) width and height; the filter ``FILTER_*``,
    its pdf table and radius, the footprint's ``reach`` in pixels, ``film.splat_weight``'s exponent factor and
    cut-off; ``count_ratio`` (N_L / N), the scene's diameter ``scale`` (the light points' offset), the shadow
    rays' ``shorten``. Instanced copies and native curves: the tables of :func:`fused_kernels.trace_paths`, then
    the triangles' objects (``tri_object``). ``shaded``: the hits of connected materials that the light paths read
    (glass, and anything after glass) evaluate their inputs (``fused_shading_lanes.shade_lanes``: the numbers of
    ``fused_shading_kernels.shade_hit``, the finest texture level as ``CausticPaths.trace`` reads them: no ray
    cone) into the material tables' last ``LANES`` columns (the float32 ones rows of ``sh_block``:
    ``fused_shading.scratch_materials(lanes=LANES)``). ``cut``: the frame's cut-outs
    (``fused_presence.cutout_tables``; off without any): the closest hits go on past absent surfaces and the
    camera connections through the opaque then the cut-out objects' scenes, as ``CutoutAccelerator`` does (cut-outs
    only: a frame with coverage surfaces traces no light paths, ``CausticPaths.build``), the rays continued and
    exhausted counted into ``cut_counts`` (2,) int64.
    """
    n = keys.shape[0]
    width, height = image[0], image[1]
    taps = 2 * reach + 1
    # the deposits: grown as needed (most light paths deposit nothing; n * taps^2 zeroed rows cost more
    # page faults than the paths themselves)
    out_pix = np.zeros(max(64, n // 8 * taps), dtype=np.int64)
    out_rgb = np.zeros((out_pix.shape[0], 3))
    m_out = 0
    raw, off = _record(16)
    f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
    w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
    ptr = raw.ctypes.data + off
    closest = 0
    shadows = 0
    # ---- the light paths' first rays (``CausticPaths.trace`` before its loop)
    so = np.zeros((3, n), dtype=np.float32)
    sd = np.zeros((3, n), dtype=np.float32)
    beta = np.zeros((3, n))
    lt_pdf = np.zeros(n)
    ratio_light = np.ones(n)
    ratio_camera = np.zeros(n)
    glass_seen = np.zeros(n, dtype=np.bool_)
    live = np.zeros(n, dtype=np.int64)
    count = cl_kind.shape[0]
    m_live = 0
    pf = np.zeros((PF_ROWS, LANES), dtype=np.float32)  # a group's hits, parked for the rest of their vertex
    pi = np.zeros((PI_ROWS, LANES), dtype=np.int64)
    lf = np.zeros(W_ROWS * LANES, dtype=np.float32)  # their connected inputs' lanes (``fused_shading_lanes``)
    li = np.zeros(WI_ROWS * LANES, dtype=np.int64)
    wf = np.zeros(W_ROWS * LANES, dtype=np.float32)
    wi = np.zeros(WI_ROWS * LANES, dtype=np.int64)
    for i in range(n):
        us, u0, u1, v0, v1 = start_u[0, i], start_u[1, i], start_u[2, i], start_u[3, i], start_u[4, i]
        j = 0
        u = np.float64(us)
        while j < count and cdf[j] <= u:
            j += 1
        if j > count - 1:
            j = count - 1
        row = cl64[j]
        if cl_kind[j] == LP_SPHERE:
            z = 1.0 - 2.0 * np.float64(u0)
            s = np.sqrt(max(0.0, 1.0 - z * z))
            phi = 2.0 * np.pi * np.float64(u1)
            n0, n1, n2 = s * np.cos(phi), s * np.sin(phi), z
            r = row[3]
            p0, p1, p2 = row[0] + r * n0, row[1] + r * n1, row[2] + r * n2
        else:
            a, b = _rect_or_disk(cl_kind[j] == LP_RECT, u0, u1)
            p0 = row[7] * a + row[10] * b + row[0]
            p1 = row[8] * a + row[11] * b + row[1]
            p2 = row[9] * a + row[12] * b + row[2]
            n0, n1, n2 = -row[4], -row[5], -row[6]
        ax, ay, az = cl32[j, 0], cl32[j, 1], cl32[j, 2]
        tx, ty, tz, bx, by, bz = _basis(ax, ay, az)
        l0, l1, l2 = _cone_local(v0, v1, cl32[j, 3])
        wx = tx * l0 + bx * l1 + ax * l2
        wy = ty * l0 + by * l1 + ay * l2
        wz = tz * l0 + bz * l1 + az * l2
        cos_l = n0 * np.float64(wx) + n1 * np.float64(wy) + n2 * np.float64(wz)
        pdf = row[19]
        for c in range(3):
            beta[c, i] = row[13 + c] * (max(cos_l, 0.0) / pdf)
        lt_pdf[i] = pdf if cos_l > 0 else 0.0
        ratio_camera[i] = abs(cos_l)
        e = 1e-6 * scale
        so[0, i] = np.float32(p0 + n0 * e)
        so[1, i] = np.float32(p1 + n1 * e)
        so[2, i] = np.float32(p2 + n2 * e)
        _store3(sd, i, wx, wy, wz)
        if lt_pdf[i] > 0:
            live[m_live] = i
            m_live += 1
    # ---- vertices from the light: at most max_depth, each one compiled call with room for every deposit it
    # can make (a live path that went through glass deposits at most taps^2 pixels per vertex)
    for vertex in range(1, max_depth + 1):
        if m_live == 0:
            break
        closest += m_live
        seen = 0
        for idx in range(m_live):
            if glass_seen[live[idx]]:
                seen += 1
        need = m_out + seen * taps * taps
        if need > out_pix.shape[0]:
            out_pix, out_rgb = _grown(out_pix, out_rgb, m_out, need)
        m_live, m_out, s_add = _vertex(fn_closest, fn_occluded, scenes, parts, rows0, rows1, far, keys, vertex,
                                       max_depth, pair_sobol, pair_keys, bits, surf, smooth, tri_material, mat_kind,
                                       diffuse_tab, f0_tab, alpha_tab, ior_tab, cam, width, height, filt, pdf_grid,
                                       radius, reach, splat_alpha, splat_cut, count_ratio, shorten, f, w, ptr, so, sd,
                                       beta, lt_pdf, ratio_light, ratio_camera, glass_seen, live, m_live, out_pix,
                                       out_rgb, m_out, geo_off, geo_kind, geo_base, copy_base, copy_index, xf, nxf,
                                       inst_offset, tess_scenes, tess_off, tess_rows, curve_radius, tri_object,
                                       sh_block, shaded, sh_int, sh_flt, sh_tri, sh_tex, cut, cut_counts, pf, pi, lf,
                                       li, wf, wi)
        shadows += s_add
    return out_pix[:m_out].copy(), out_rgb[:m_out].copy(), closest, shadows


@_jit(nrt=False)
def _vertex(fn_closest, fn_occluded, scenes, parts, rows0, rows1, far, keys, vertex, max_depth, pair_sobol,
            pair_keys, bits, surf, smooth, tri_material, mat_kind, diffuse_tab, f0_tab, alpha_tab, ior_tab, cam,
            width, height, filt, pdf_grid, radius, reach, splat_alpha, splat_cut, count_ratio, shorten, f, w, ptr,
            so, sd, beta, lt_pdf, ratio_light, ratio_camera, glass_seen, live, m_live, out_pix, out_rgb, m_out,
            geo_off, geo_kind, geo_base, copy_base, copy_index, xf, nxf, inst_offset, tess_scenes, tess_off, tess_rows,
            curve_radius, tri_object, sh_block, shaded, sh_int, sh_flt, sh_tri, sh_tex, cut, cut_counts, pf, pi, lf,
            li, wf, wi):
    """Vertex ``vertex`` of the ``m_live`` light paths ``live`` of :func:`trace_light_paths`, compiled without
    numba's runtime (``render/jit._jit``): every array is the caller's, ``out_pix`` / ``out_rgb`` with room for
    taps^2 deposits per live path that went through glass after ``m_out``. ``LANES`` paths at a time: their hits
    (what the rest of the vertex reads parked in ``pf`` / ``pi``, rows ``PF_*`` / ``PI_*``), the hits on connected
    materials evaluated together (``fused_shading_lanes.shade_lanes`` in ``lf`` / ``li`` / ``wf`` / ``wi``, each
    into its own scratch column of the material tables), then the rest of each path's vertex in the same order.
    Returns (paths alive after it, deposits, shadow rays)."""
    kept = 0
    shadows = 0
    scratch = mat_kind.shape[0] - LANES  # the first of the lanes' columns (``scratch_materials(lanes=LANES)``)
    sh_kind = mat_kind
    cuts = cut[0]
    tabs = _tables(cut)
    for g0 in range(0, m_live, LANES):  # groups of paths: the hits, their connected inputs in lanes, the rest
        gn = min(LANES, m_live - g0)
        nq = 0
        for j in range(gn):
            i = live[g0 + j]
            pi[PI_I, j] = i
            pi[PI_Q, j] = -2
            ox, oy, oz = so[0, i], so[1, i], so[2, i]
            dx, dy, dz = sd[0, i], sd[1, i], sd[2, i]
            if cuts:  # on past absent surfaces (``CutoutAccelerator.intersect`` without a chance)
                first = through_apart(fn_closest, 1, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, far, np.inf,
                                      far, rows0, rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, 0, surf,
                                      _F0, tabs, cut_counts)
            else:
                first = _closest(fn_closest, 1, scenes, parts, f, w, ptr, ox, oy, oz, dx, dy, dz, far, rows0, rows1,
                                 geo_off, geo_kind, geo_base, copy_base, copy_index, 0)
            hit, prim, copy, curve, tfar, a, bb, cx, cy, cz = first
            if not hit:
                continue
            px, py, pz, gx, gy, gz, nx, ny, nz, front, offset, prim, a, bb = _placed_point(
                copy, curve, surf, prim, a, bb, ox, oy, oz, dx, dy, dz, tfar, cx, cy, cz, smooth, xf, nxf,
                inst_offset, fn_closest, f, w, ptr, tess_scenes, tess_off, tess_rows, curve_radius, tri_object)
            m = tri_material[prim]
            pi[PI_Q, j] = -1
            if shaded and (mat_kind[m] == 2 or glass_seen[i]) and connected(m, sh_int):  # inputs where read
                queue(lf, li, nq, a, bb, tfar, dx, dy, dz, gx, gy, gz, nx, ny, nz, _F0, _F0, m, prim, front,
                      scratch + nq)
                pi[PI_Q, j] = nq
                nq += 1
            pi[PI_M, j] = m
            pi[PI_FRONT, j] = 1 if front else 0
            pf[PF_P, j], pf[PF_P + 1, j], pf[PF_P + 2, j] = px, py, pz
            pf[PF_G, j], pf[PF_G + 1, j], pf[PF_G + 2, j] = gx, gy, gz
            pf[PF_N, j], pf[PF_N + 1, j], pf[PF_N + 2, j] = nx, ny, nz
            pf[PF_OFF, j] = offset
        if nq > 0:  # the group's hits on connected materials together (``fused_shading_lanes``; the finest level)
            shade_lanes(nq, lf, li, wf, wi, sh_kind, sh_block, sh_int, sh_flt, sh_tri, sh_tex)
        for j in range(gn):
            q = pi[PI_Q, j]
            if q == -2:  # no hit
                continue
            i = pi[PI_I, j]
            dx, dy, dz = sd[0, i], sd[1, i], sd[2, i]
            px, py, pz = pf[PF_P, j], pf[PF_P + 1, j], pf[PF_P + 2, j]
            gx, gy, gz = pf[PF_G, j], pf[PF_G + 1, j], pf[PF_G + 2, j]
            offset = pf[PF_OFF, j]
            front = pi[PI_FRONT, j] != 0
            if q >= 0:
                m = scratch + q
                nx, ny, nz = bent_normal(lf, q)
            else:
                m = pi[PI_M, j]
                nx, ny, nz = pf[PF_N, j], pf[PF_N + 1, j], pf[PF_N + 2, j]
            glass = mat_kind[m] == 2
            ratio_light[i] *= np.float64(abs(gx * dx + gy * dy + gz * dz))
            if not glass:
                if glass_seen[i]:
                    # ---- D after glass: connected to the camera (``CausticPaths._connect``)
                    vx = cam[0] - np.float64(px)
                    vy = cam[1] - np.float64(py)
                    vz = cam[2] - np.float64(pz)
                    dist = np.sqrt(vx * vx + vy * vy + vz * vz)
                    sdist = max(dist, 1e-300)
                    ex, ey, ez = vx / sdist, vy / sdist, vz / sdist
                    cx = -(cam[3] * vx + cam[4] * vy + cam[5] * vz)
                    cy = -(cam[6] * vx + cam[7] * vy + cam[8] * vz)
                    zc = cam[9] * vx + cam[10] * vy + cam[11] * vz
                    ok = zc > 0
                    safe = zc if ok else 1.0
                    fx = cx / safe * cam[12]
                    fy = cy / safe * cam[12]
                    fpx = ((fx - cam[15]) / (0.5 * cam[13]) + 1.0) * (0.5 * width)
                    fpy = (1.0 - (fy - cam[16]) / (0.5 * cam[14])) * (0.5 * height)
                    ok = ok and zc > cam[17] and zc < cam[18]
                    cos_view = safe / sdist if ok else 1.0
                    w0, w1, w2 = np.float32(ex), np.float32(ey), np.float32(ez)
                    ok = (ok and w0 * gx + w1 * gy + w2 * gz > _F0 and fpx > -reach and fpx < width + reach
                          and fpy > -reach and fpy < height + reach)
                    tx, ty, tz, bx, by, bz = _basis(nx, ny, nz)
                    wox = w0 * tx + w1 * ty + w2 * tz
                    woy = w0 * bx + w1 * by + w2 * bz
                    woz = w0 * nx + w1 * ny + w2 * nz
                    wix = -dx * tx + -dy * ty + -dz * tz
                    wiy = -dx * bx + -dy * by + -dz * bz
                    wiz = -dx * nx + -dy * ny + -dz * nz
                    ok = ok and woz > _F0 and wiz > _F0
                    d0, d1, d2 = diffuse_tab[0, m], diffuse_tab[1, m], diffuse_tab[2, m]
                    if mat_kind[m] == 1:
                        f00, f01, f02, alpha = f0_tab[0, m], f0_tab[1, m], f0_tab[2, m], alpha_tab[m]
                        ps, dp0, dp1, dp2, lam_o, inv4, pss, pdop = _lobe_terms(wox, woy, woz, d0, d1, d2, f00, f01,
                                                                                f02, alpha)
                        fc0, fc1, fc2, pdf_b = _glossy_eval(wox, woy, woz, wix, wiy, wiz, f00, f01, f02, alpha, ps,
                                                            dp0, dp1, dp2, lam_o, inv4, pss, pdop)
                    else:
                        pdf_b = _max(wiz, _F0) * _INV_PI
                        fc0, fc1, fc2 = d0 * pdf_b, d1 * pdf_b, d2 * pdf_b
                    ok = ok and pdf_b > _F0
                    if ok:
                        cos_wi = max(np.float64(wiz), 1e-12)
                        cos_cam = np.float64(abs(gx * w0 + gy * w1 + gz * w2))
                        jac = cam[19] / max(cos_view, 1e-12) ** 3
                        geom = cos_cam / (dist * dist) * jac
                        val0 = beta[0, i] * (np.float64(fc0) / cos_wi) * geom
                        val1 = beta[1, i] * (np.float64(fc1) / cos_wi) * geom
                        val2 = beta[2, i] * (np.float64(fc2) / cos_wi) * geom
                        camp = geom * np.float64(pdf_b) * ratio_camera[i]
                        lightp = count_ratio * lt_pdf[i] * ratio_light[i]
                        st = dist * max(0.0, 1.0 - cam[17] / max(zc, 1e-300)) * shorten
                        st32 = np.float32(st if st <= far or st != st else far)
                        blocked = False
                        sx, sy, sz = px + gx * offset, py + gy * offset, pz + gz * offset
                        if cuts:  # the opaque objects' scenes, then the cut-out ones' past absent surfaces
                            opaque = cut[12]
                            for q in range(opaque.shape[1]):
                                if not blocked:
                                    _load(f, w, sx, sy, sz, w0, w1, w2, st32)
                                    _call3(fn_occluded, opaque[0, q], ptr, 0)
                                    blocked = f[8] < _F0
                            if not blocked:
                                h, _, _, _, t_, _, _, _, _, _ = through_apart(
                                    fn_closest, 0, cut[13], cut[14], f, w, ptr, sx, sy, sz, w0, w1, w2, st32, st, far,
                                    cut[15], cut[16], cut[17], cut[18], cut[19], cut[20], cut[21], 0, surf, _F0,
                                    tabs, cut_counts)
                                blocked = h and np.float64(t_) < st
                        else:
                            for q in range(parts):
                                if not blocked:
                                    _load(f, w, sx, sy, sz, w0, w1, w2, st32)
                                    _call3(fn_occluded, scenes[2, q], ptr, 0)
                                    blocked = f[8] < _F0
                        shadows += 1
                        if not blocked:
                            ix = np.int64(np.floor(fpx))
                            iy = np.int64(np.floor(fpy))
                            qown = _density(filt, fpx, fpy, ix, iy, pdf_grid, radius)
                            for ty_ in range(-reach, reach + 1):
                                for tx_ in range(-reach, reach + 1):
                                    x = ix + tx_
                                    y = iy + ty_
                                    inside = x >= 0 and x < width and y >= 0 and y < height
                                    if filt == FILTER_SPLAT:
                                        kf = (_splat(fpx - x - 0.5, splat_alpha, splat_cut)
                                              * _splat(fpy - y - 0.5, splat_alpha, splat_cut))
                                    else:
                                        kf = _density(filt, fpx, fpy, x, y, pdf_grid, radius)
                                    qf = kf if filt == FILTER_GAUSSIAN else qown
                                    inv = camp * qf / max(lightp, 1e-300)
                                    weight = 1.0 / (1.0 + inv * inv) if qf > 0 else 1.0
                                    amount = kf * weight * (1.0 if inside else 0.0) / count_ratio
                                    if amount > 0:
                                        out_pix[m_out] = y * width + x
                                        out_rgb[m_out, 0] = val0 * amount
                                        out_rgb[m_out, 1] = val1 * amount
                                        out_rgb[m_out, 2] = val2 * amount
                                        m_out += 1
                continue
            if vertex == max_depth:
                continue
            # ---- through the glass: the camera paths' Fresnel choice
            ub, _ = _uniforms(keys[i], 1 + vertex * 4 + 1, pair_sobol, pair_keys, bits)
            ior = ior_tab[m]
            eta = ior if front else _F1 / ior
            wx, wy, wz, sc, refracted = _dielectric(-dx, -dy, -dz, nx, ny, nz, eta, ub)
            sd_ = wx * gx + wy * gy + wz * gz
            if (sd_ >= _F0) if refracted else (sd_ <= _F0):
                wx, wy, wz, sc, refracted = _dielectric(-dx, -dy, -dz, gx, gy, gz, eta, ub)
                sd_ = wx * gx + wy * gy + wz * gz
            ok = (sd_ < _F0) if refracted else (sd_ > _F0)
            inv_sc = 1.0 / np.float64(sc)
            for c in range(3):
                beta[c, i] *= inv_sc
            ratio_camera[i] *= np.float64(abs(gx * wx + gy * wy + gz * wz))
            kk = offset * (_F1 if sd_ >= _F0 else -_F1)
            _store3(so, i, px + gx * kk, py + gy * kk, pz + gz * kk)
            _store3(sd, i, wx, wy, wz)
            glass_seen[i] = True
            if ok:
                live[kept] = i
                kept += 1
    return kept, m_out, shadows
