"""Manifold next-event estimation (MNEE) through smooth glass, combined with BSDF sampling by MIS: the
wavefront's stages (``path_stages.scatter_by_kind`` and ``add_light_emission`` call them; the chains are
``manifold.ManifoldSolver``'s).

Why: a diffuse point behind glass (inside a glass dome, under a glass pane, in a
car behind its windscreen) is lit by a small light only along paths
``D S+ L`` whose glass vertices refract. Shadow rays stop at glass, the caustic
light paths (``caustics.py``) connect to the camera by a straight line and so
cannot reach a point the camera sees *through* glass, and BSDF sampling finds
the light with the probability of hitting it through a lens: the glass table's
dome pixels hold 86 % of its beauty's variance (README "Manifold NEE").

What: at a diffuse or glossy vertex ``D`` that is not the camera's first hit, a
sample point ``y`` on a sphere, rect or disk light (chosen among those in
proportion to their NEE probabilities, with the vertex's own NEE uniforms;
a sphere's point by its cone as NEE samples it, a rect's or disk's by area);
when the straight segment ``D -> y`` crosses only smooth glass of the soup, the
refraction chain ``manifold.ManifoldSolver.solve`` finds from it adds

    beta * f(D, wo, w0) |cos| * prod(T_i / eta_i^2) * Le * G / (P_sel p_A(y)) * w_m

with ``w0`` the direction to ``x1``, ``T_i = 1 - F_i`` the Fresnel
transmittances, ``eta_i^2`` the same radiance scaling the camera path's
refractions apply, ``p_A`` the light's sampling pdf in area measure at ``y``
and ``G = d omega_0 / dA_y`` the chain's generalised geometry term.

MIS: the solve is a deterministic function of ``(D, y)``, so the strategy's pdf
of a path ``x`` with endpoints ``D, y`` is ``P_sel p_A(y)`` where
``solve(D, y)`` returns ``x`` and 0 elsewhere. The BSDF-sampled camera path that
reaches the light through the same kind of chain (after a non-first diffuse or
glossy vertex, refractions only) evaluates that indicator itself
(:func:`bsdf_weights`: the solve from its ``D`` to its own light point, the same
chain length and first vertex), and both sides weigh by the power heuristic of
``P_sel p_A(y)`` and ``pdf_bsdf(w0) prod(T_i) G``: the weights add up to 1 on
every path, so the estimator stays unbiased where the solve fails (those paths
keep BSDF weight 1). The bias left is the solve's tolerance and rounding
(``manifold.py``): far below any render's noise.

Where it applies (``RenderConfig.manifold_nee``): sphere, rect and disk lights
(not distant ones, nor domes), chains of refractions on the triangle soup (not
on instanced copies or native curves), non-first vertices (first hits: the
caustic light paths); not in frames with alpha-blended coverage surfaces. Frames that ask for it run the wavefront
stages (``fused.fallback_reason``).
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render import vec
from semantics_cli.render.bsdf import GlossyLobes, fresnel_dielectric, lambert_eval
from semantics_cli.render.manifold import MATCH, MAX_VERTICES, area_pdf, light_point, ray_point
from semantics_cli.render.sampling import PAIR_LIGHT, orthonormal_basis, pair_index, to_local
from semantics_cli.render.wavefront import add_columns


def _bsdf(ctx, v, rows: np.ndarray, w0: np.ndarray):
    """``f_cos`` (3, m) and the BSDF-sampling pdf (m,) of the opaque vertices ``v``'s columns ``rows`` towards
    ``w0`` (3, m) float64 (0 below either hemisphere)."""
    si = v.si
    table = v.table if v.table is not None else ctx.materials
    ns = vec.take(si.ns, rows)
    t, b = orthonormal_basis(ns)
    wo_l = to_local(-vec.take(v.directions, rows), t, b, ns)
    mat = np.take(v.mat, rows)
    diffuse = np.take(table.diffuse, mat, axis=1)
    wi = w0.astype(np.float32)
    wi_l = to_local(wi, t, b, ns)
    if v.glossy:
        coat = np.take(table.coat, mat) if table.any_coat else None
        lobes = GlossyLobes(wo_l, diffuse, np.take(table.f0, mat, axis=1), np.take(table.alpha, mat), coat,
                            None if coat is None else np.take(table.coat_alpha, mat))
        f_cos, pdf = lobes.eval(wi_l)
    else:
        f_cos, pdf = lambert_eval(wi_l, diffuse)
    good = (wo_l[2] > 0) & (wi_l[2] > 0) & (vec.dot(wi, vec.take(si.ng, rows)) > 0)
    return np.where(good, f_cos, 0).astype(np.float64), np.where(good, pdf, 0).astype(np.float64)


def add_light(ctx, depth: int, paths, v) -> None:
    """MNEE at one kind's opaque vertices ``v`` (columns of ``paths``; a light of its own choosing, sampled with the
    vertices' NEE uniforms): the chains' light added to ``paths.radiance``, MIS-weighted against BSDF sampling."""
    solver = ctx.manifold
    budget = min(MAX_VERTICES, ctx.config.max_depth - depth - 1)
    n = len(paths)
    if solver is None or depth == 0 or budget < 1 or n == 0:
        return
    lights, cdf = solver.lights(ctx)
    choice = np.minimum(np.searchsorted(cdf, v.u_select, side="right"), len(lights) - 1)
    lu0, lu1 = ctx.sampler.get2d(pair_index(depth, PAIR_LIGHT), paths.keys)
    si = v.si
    for j, (light, sel) in enumerate(lights):  # loop over the sphere, rect and disk lights
        r = np.flatnonzero(choice == j)
        if r.size == 0:
            continue
        p32 = vec.take(si.p, r)
        wi, dist, _, _ = light.sample(p32, vec.take(si.ns, r), lu0[r], lu1[r])
        d = p32.astype(np.float64)
        y = d + wi.astype(np.float64) * dist
        ny = light_point(light, y)
        lift = vec.take(si.ng, r).astype(np.float64) * np.take(si.offset, r).astype(np.float64)
        chains = solver.solve(d, lift, y, ny, budget)
        pa = area_pdf(light, d, y, ny)
        good = np.flatnonzero(chains.ok & (dist > 0) & (pa > 0))
        if good.size == 0:
            continue
        rows = r[good]
        f_cos, pdf_b = _bsdf(ctx, v, rows, chains.w0[:, good])
        g = chains.g[good]
        p_m = sel * pa[good]
        p_b = pdf_b * chains.choice[good] * g
        w = p_m * p_m / (p_m * p_m + p_b * p_b)
        scale = chains.throughput[good] * g / p_m * w
        contrib = vec.take(paths.beta, rows).astype(np.float64) * f_cos * scale
        contrib *= np.asarray(light.radiance, dtype=np.float64)[:, None]
        add_columns(paths.radiance, rows, contrib.astype(np.float32))


def leave_opaque(ctx, depth: int, paths, si) -> None:
    """Remember each opaque vertex as the start of a chain the BSDF sample may follow (not at first hits)."""
    if paths.mn_count is None:
        return
    paths.mn_origin[...] = si.p
    paths.mn_lift[...] = si.ng.astype(np.float64) * si.offset.astype(np.float64)
    paths.mn_pdf[...] = paths.prev_pdf
    paths.mn_count[...] = 0 if depth > 0 else -1


def cross_glass(ctx, paths, si, directions: np.ndarray, mat: np.ndarray, side: np.ndarray, table=None) -> None:
    """Carry the chains through one kind's glass vertices: a refraction multiplies the BSDF strategy's pdf by
    its Fresnel choice's probability, a reflection ends the chain (MNEE makes refractions only)."""
    if paths.mn_count is None:
        return
    count = paths.mn_count
    live = count >= 0
    refr = np.flatnonzero(live & (side < 0))
    count[live & (side >= 0)] = -1
    if refr.size == 0:
        return
    table = ctx.materials if table is None else table
    ior = np.take(table.ior, np.take(mat, refr)).astype(np.float64)
    eta = np.where(np.take(si.front, refr), ior, 1.0 / ior)
    wo = -vec.take(directions, refr).astype(np.float64)
    cos_i = np.clip(np.sum(wo * vec.take(si.ns, refr), axis=0), 1e-6, 1.0)
    reflect, _ = fresnel_dielectric(cos_i, eta)
    paths.mn_pdf[refr] *= 1.0 - reflect
    count[refr] += 1
    first = refr[count[refr] == 1]
    paths.mn_first[:, first] = vec.take(si.p, first)


def bsdf_weights(ctx, depth: int, light, paths, rows: np.ndarray, origins: np.ndarray,
                 directions: np.ndarray) -> np.ndarray:
    """MIS weights (m,) of the light found by BSDF-sampled rays (``origins``, ``directions``, (3, m)) of the
    paths ``rows`` at loop depth ``depth``, whose chains from their last opaque vertex are refractions only:
    1 where the solve from that vertex to the ray's light point would not make the same chain."""
    dd = directions.astype(np.float64)
    dd /= np.linalg.norm(dd, axis=0)
    y = ray_point(light, origins.astype(np.float64), dd)
    ny = light_point(light, y)
    d = vec.take(paths.mn_origin, rows)
    lift = vec.take(paths.mn_lift, rows)
    count = np.take(paths.mn_count, rows).astype(np.int64)
    first = vec.take(paths.mn_first, rows)
    budget = np.minimum(MAX_VERTICES, ctx.config.max_depth - depth + count)
    chains = ctx.manifold.solve(d, lift, y, ny, budget)
    reach = np.linalg.norm(first - d, axis=0)
    near = MATCH * reach + 16.0 * np.linalg.norm(lift, axis=0)
    same = chains.ok & (chains.count == count) & (np.linalg.norm(chains.first - first, axis=0) <= near)
    p_b = np.take(paths.mn_pdf, rows) * chains.g
    sel = dict((id(q), s) for q, s in ctx.manifold.lights(ctx)[0])[id(light)]
    p_m = sel * area_pdf(light, d, y, ny)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = p_b * p_b / (p_b * p_b + p_m * p_m)
    return np.where(same & (p_m > 0) & np.isfinite(w), w, 1.0).astype(np.float32)
