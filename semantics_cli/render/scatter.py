"""Scattering stages per material kind, and light sampling (NEE + MIS) at opaque vertices.

Diffuse (Lambert) and glossy (diffuse + GGX: metals and the specular
workflow) vertices run, in order: :func:`prepare_opaque` (local shading frame,
lobes), :func:`sample_light` (one light chosen per vertex, power-heuristic MIS
against the BSDF pdf), :func:`trace_shadow_rays` (occlusion; visible
contributions added to the path), then :func:`scatter_diffuse` or
:func:`scatter_glossy` (BSDF sampling of the next direction). Dielectric
(glass) vertices are delta: :func:`scatter_dielectric` chooses reflection or
refraction by Fresnel and does no light sampling (shadow rays are blocked by
glass, light reaches through it only along sampled paths).

Every stage works on one kind's columns (``PathState.slice`` views: what it
adds to the gathered radiance and its updates of ``beta``, ``prev_pdf``,
``prev_ns`` and ``eta_scale``, made in place, reach the pass's state) and returns a
``Scattered``; the BSDF physics is in ``bsdf.py``, the lights' in ``lights.py``.
Notation as in ``path.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.render import kernels, vec
from semantics_cli.render.bsdf import KIND_GLOSSY, GlossyLobes, dielectric_sample, lambert_eval
from semantics_cli.render.sampling import (
    PAIR_BSDF,
    PAIR_LIGHT,
    PAIR_ROULETTE,
    PAIR_SELECT,
    cosine_hemisphere,
    orthonormal_basis,
    pair_index,
    power_heuristic,
    to_local,
    to_world,
)
from semantics_cli.render.surface import Interaction
from semantics_cli.render.wavefront import FrameContext, PathState, Scattered, add_columns

_F32 = np.float32
#: Shadow rays stop this fraction short of the sampled light point.
SHADOW_SHORTEN = 1.0 - 2.0**-12


@dataclass
class OpaqueVertices:
    """Diffuse or glossy vertices of one material kind, ready for light and BSDF sampling.

    Attributes
    ----------
    si : Interaction
    t, b : (3, n) float32
        Tangent frame about ``si.ns``.
    facing : (n,) bool
        ``wo`` is above the shading hemisphere.
    diffuse : (3, n) float32
        Diffuse reflectance.
    lobes : GlossyLobes or None
        The diffuse + GGX mixture (glossy kind), None for Lambert.
    u_select, u_lobe : (n,) float32
        Uniforms choosing the light (NEE) and the glossy lobe (BSDF sampling).
    glossy : bool
        The glossy kind (else Lambert).
    directions : (3, n) float32
        The incoming rays' directions.
    mat : (n,) int64
        Material rows.

    With the compiled kernels (``kernels.ACTIVE``) ``t``, ``b``, ``facing``,
    ``diffuse`` and ``lobes`` are None: the kernels rebuild them per vertex from
    ``si.ns``, ``directions`` and ``mat``.
    """

    si: Interaction
    t: np.ndarray | None
    b: np.ndarray | None
    facing: np.ndarray | None
    diffuse: np.ndarray | None
    lobes: GlossyLobes | None
    u_select: np.ndarray
    u_lobe: np.ndarray
    glossy: bool = False
    directions: np.ndarray | None = None
    mat: np.ndarray | None = None
    table: object = None  # the MaterialTable ``mat`` indexes (per hit in textured frames)


@dataclass
class ShadowRays:
    """Light samples to test for occlusion: ``rows`` of the paths (ascending) and their rays and contributions (m columns)."""

    rows: np.ndarray
    origins: np.ndarray
    directions: np.ndarray
    tmax: np.ndarray
    contribution: np.ndarray


def prepare_opaque(
    ctx: FrameContext, depth: int, kind: int, paths: PathState, si: Interaction, directions: np.ndarray,
    mat: np.ndarray, table=None,
) -> OpaqueVertices:
    """The local shading frame and BSDF of diffuse (``KIND_LAMBERT``) or glossy (``KIND_GLOSSY``) vertices.

    ``table``: the MaterialTable ``mat`` indexes (default the frame's). Vertices with a clearcoat always take
    the numpy stages (the compiled kernels have no coat lobe).
    """
    table = ctx.materials if table is None else table
    u_select, u_lobe = ctx.sampler.get2d(pair_index(depth, PAIR_SELECT), paths.keys)
    glossy = kind == KIND_GLOSSY
    coat = np.take(table.coat, mat) if glossy and table.any_coat else None
    if coat is not None and not coat.any():
        coat = None
    if kernels.ACTIVE and ctx.light_kernel_tables is not None and coat is None:
        return OpaqueVertices(si, None, None, None, None, None, u_select, u_lobe, glossy, directions, mat, table)
    ns = si.ns
    t, b = orthonormal_basis(ns)
    wo_l = to_local(-directions, t, b, ns)
    facing = wo_l[2] > 0
    diffuse = np.take(table.diffuse, mat, axis=1)
    lobes = None
    if kind == KIND_GLOSSY:
        lobes = GlossyLobes(wo_l, diffuse, np.take(table.f0, mat, axis=1), np.take(table.alpha, mat),
                            coat, None if coat is None else np.take(table.coat_alpha, mat))
    return OpaqueVertices(si, t, b, facing, diffuse, lobes, u_select, u_lobe, glossy, directions, mat, table)


def mis_weight_light(light_pdf: np.ndarray, bsdf_pdf: np.ndarray) -> np.ndarray:
    """Weight (n,) float32 of a light sample: 1 for delta / NEE-only lights (pdf 0)."""
    return np.where(light_pdf > 0, power_heuristic(light_pdf, bsdf_pdf), _F32(1.0)).astype(np.float32, copy=False)


def sample_light(ctx: FrameContext, depth: int, paths: PathState, v: OpaqueVertices) -> ShadowRays:
    """Next-event estimation: one light sample per vertex, MIS-weighted; the shadow rays of those that can add light.

    The contribution is ``beta * f_cos * Le / pdf_light * w_mis / select_prob``.
    """
    si = v.si
    ns, ng, p = si.ns, si.ng, si.p
    n = p.shape[1]
    lu0, lu1 = ctx.sampler.get2d(pair_index(depth, PAIR_LIGHT), paths.keys)
    if v.t is None:  # vertices prepared for the compiled kernels
        m = v.table if v.table is not None else ctx.materials
        kinds, f64, f32, select32, inv_select = ctx.light_kernel_tables
        return ShadowRays(*kernels.nee_lights(
            v.glossy, p, ns, ng, si.offset, v.directions, v.mat, m.diffuse, m.f0, m.alpha, paths.beta, lu0, lu1,
            v.u_select, kinds, f64, f32, ctx.lights.cdf, select32, inv_select, SHADOW_SHORTEN, ctx.env_kernel_tables,
        ))
    lights = ctx.lights.lights
    if len(lights) == 1:
        wi, dist, le, pdf_l = lights[0].sample(p, ns, lu0, lu1)
        inv_sel = _F32(1.0 / lights[0].select_prob)
        pdf_l = pdf_l * _F32(lights[0].select_prob)
    else:
        choice = ctx.lights.choose(v.u_select)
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
        inv_sel = np.take(ctx.inv_select, choice)
    wi_l = to_local(wi, v.t, v.b, ns)
    if v.lobes is not None:
        f_cos, pdf_b = v.lobes.eval(wi_l)
    else:
        f_cos, pdf_b = lambert_eval(wi_l, v.diffuse)
    w = mis_weight_light(pdf_l, pdf_b) * inv_sel
    contrib = paths.beta * f_cos
    contrib *= le
    contrib *= w
    ok = (vec.dot(wi, ng) > 0) & v.facing & (np.maximum(np.maximum(contrib[0], contrib[1]), contrib[2]) > 0)
    if ok.all():  # common (e.g. every first hit under the sun): no gathers
        send, origins, d = np.arange(n), p + ng * si.offset, np.asarray(dist)
    else:
        send = np.flatnonzero(ok)
        origins = vec.take(p, send) + vec.take(ng, send) * np.take(si.offset, send)
        d = np.take(dist, send)
        wi, contrib = vec.take(wi, send), vec.take(contrib, send)
    tmax = np.where(np.isfinite(d), d * SHADOW_SHORTEN, np.inf)
    return ShadowRays(send, origins, wi, tmax, contrib)


def trace_shadow_rays(ctx: FrameContext, paths: PathState, shadow: ShadowRays, depth: int | None = None) -> int:
    """Add the contributions of unoccluded shadow rays to the paths; returns the number of rays traced.

    With coverage materials a shadow ray's chance of passing them is its path's ``PAIR_ROULETTE`` spare at
    ``depth``, rotated by one half (None: the deterministic opacity >= 0.5 rule).
    """
    if shadow.rows.size == 0:
        return 0
    if ctx.coverage and depth is not None:
        keys = np.take(paths.keys, shadow.rows)
        chance = (ctx.sampler.get2d(pair_index(depth, PAIR_ROULETTE), keys)[1] + _F32(0.5)) % _F32(1.0)
        blocked = ctx.accel.occluded(shadow.origins, shadow.directions, shadow.tmax, ctx.robust, chance)
    else:
        blocked = ctx.accel.occluded(shadow.origins, shadow.directions, shadow.tmax, ctx.robust)
    if shadow.rows.size == len(paths):  # every path sent one (rows = 0 .. n-1): add in place, no gathers
        paths.radiance += np.where(blocked, _F32(0.0), shadow.contribution)
        return int(shadow.rows.size)
    visible = np.flatnonzero(~blocked)
    add_columns(paths.radiance, shadow.rows[visible], vec.take(shadow.contribution, visible))
    return int(shadow.rows.size)


def _leave_opaque(
    paths: PathState, v: OpaqueVertices, wi_l: np.ndarray, pdf: np.ndarray, good: np.ndarray, weight: np.ndarray
) -> Scattered:
    """Continue opaque vertices' paths along local ``wi_l`` with BSDF ``weight``; the rest of ``good`` ends."""
    si = v.si
    wi = to_world(wi_l, v.t, v.b, si.ns)
    good &= (vec.dot(wi, si.ng) > 0) & v.facing
    # in place: ``paths`` may be a view of one kind's columns of the pass's state
    paths.beta *= weight
    paths.beta *= good
    paths.prev_pdf[...] = pdf
    if paths.prev_ns is not None:
        paths.prev_ns[...] = si.ns
    return Scattered(paths, wi, good, np.ones(good.shape[0], dtype=np.float32))


def _scatter_opaque_compiled(
    ctx: FrameContext, paths: PathState, v: OpaqueVertices, bu0: np.ndarray, bu1: np.ndarray
) -> Scattered:
    """``scatter_diffuse`` / ``scatter_glossy`` through ``kernels.scatter_opaque`` (the path state in place)."""
    m, si = (v.table if v.table is not None else ctx.materials), v.si
    has_ns = paths.prev_ns is not None
    wi, good = kernels.scatter_opaque(v.glossy, si.ns, si.ng, v.directions, v.mat, m.diffuse, m.f0, m.alpha,
                                      v.u_lobe, bu0, bu1, paths.beta, paths.prev_pdf,
                                      paths.prev_ns if has_ns else _NO_VECTORS, has_ns)
    return Scattered(paths, wi, good, np.ones(good.shape[0], dtype=np.float32))


_NO_VECTORS = np.zeros((3, 0), dtype=np.float32)
_NO_VALUES = np.zeros(0, dtype=np.float32)


def scatter_diffuse(ctx: FrameContext, depth: int, paths: PathState, v: OpaqueVertices) -> Scattered:
    """Lambert vertices: cosine-weighted next directions, ``beta *= diffuseColor``."""
    bu0, bu1 = ctx.sampler.get2d(pair_index(depth, PAIR_BSDF), paths.keys)
    if kernels.ACTIVE and v.t is None:
        return _scatter_opaque_compiled(ctx, paths, v, bu0, bu1)
    wi_l = cosine_hemisphere(bu0, bu1)
    pdf = wi_l[2] * _F32(1.0 / np.pi)
    good = pdf > 0
    return _leave_opaque(paths, v, wi_l, pdf, good, v.diffuse)


def scatter_glossy(ctx: FrameContext, depth: int, paths: PathState, v: OpaqueVertices) -> Scattered:
    """Glossy vertices (diffuse + GGX: metals, specular workflow): sample the lobe mixture, ``beta *= f_cos / pdf``."""
    bu0, bu1 = ctx.sampler.get2d(pair_index(depth, PAIR_BSDF), paths.keys)
    if kernels.ACTIVE and v.t is None:
        return _scatter_opaque_compiled(ctx, paths, v, bu0, bu1)
    wi_l, f_cos, pdf = v.lobes.sample(v.u_lobe, bu0, bu1)
    good = pdf > 0
    return _leave_opaque(paths, v, wi_l, pdf, good, f_cos * (_F32(1.0) / np.where(good, pdf, _F32(1.0))))


def scatter_dielectric(
    ctx: FrameContext, depth: int, paths: PathState, si: Interaction, directions: np.ndarray, mat: np.ndarray,
    table=None,
) -> Scattered:
    """Smooth dielectric vertices: Fresnel-weighted choice of reflection or refraction (a delta bounce)."""
    ns, ng = si.ns, si.ng
    table = ctx.materials if table is None else table
    u, _ = ctx.sampler.get2d(pair_index(depth, PAIR_BSDF), paths.keys)
    if kernels.ACTIVE:
        has_ns, has_eta = paths.prev_ns is not None, paths.eta_scale is not None
        wi, alive, side = kernels.scatter_dielectric(
            ns, ng, si.front, directions, mat, table.ior, u, paths.beta, paths.prev_pdf,
            paths.prev_ns if has_ns else _NO_VECTORS, has_ns, paths.eta_scale if has_eta else _NO_VALUES, has_eta,
        )
        return Scattered(paths, wi, alive, side)
    ior = np.take(table.ior, mat)
    eta = np.where(si.front, ior, _F32(1.0) / ior)
    wo = -directions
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
    # in place: ``paths`` may be a view of one kind's columns of the pass's state
    paths.beta *= scale
    paths.beta *= alive
    paths.prev_pdf[...] = 0.0
    if paths.prev_ns is not None:
        paths.prev_ns[...] = ns
    if paths.eta_scale is not None:
        paths.eta_scale *= np.where(refracted, eta * eta, _F32(1.0))
    return Scattered(paths, wi, alive, np.where(side >= 0, _F32(1.0), _F32(-1.0)))
