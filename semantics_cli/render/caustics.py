"""Caustic light paths: light tracing through glass to the camera, combined with the camera paths by MIS.

Why: on the bundled table nearly all of a beauty's variance is caustics
(``scenesem bench --section variance``): paths camera -> diffuse point D ->
glass ... glass -> the small sphere light (L S+ D E). Shadow rays stop at
glass, so only BSDF sampling at D can find the light, with the probability of
hitting a 1 cm bulb through a lens, and every such sample is a firefly.
Traced from the light the same paths are easy: leave the light towards the
glass, follow the Fresnel choices through it, and at the first diffuse or
glossy point D connect to the camera with one shadow ray (pbrt's and Veach's
light tracing, the t = 1 strategy of bidirectional path tracing).

What is traced: ``RenderConfig.light_paths`` light paths per camera sample
(each tile traces those of its pixels' share; their keys are their own, so a
render stays a pure function of its seed). A light path starts on a sphere,
rect or disk light chosen in proportion to its flux towards the glass, at a
point uniform by area, in a direction uniform in the cone that holds every
line from the light to the glass objects' bounding sphere (so no path that
can reach glass first is missed); its first hit must be glass, its last
vertex D the first diffuse/glossy one after at least one glass vertex, within
``max_depth`` vertices. Only those paths (L S+ D E) are deposited: paths
without glass stay the camera paths' alone (their NEE is better).

MIS: a path L S+ D E is made by two strategies, the camera path hitting the
light after D's BSDF sample (``path.add_light_emission``, weight 1 before) and
a light path; each weights it by the power heuristic of the two pdfs times
their sample counts (spp for the pixel, ``light_paths x spp x pixels`` light
paths for the frame). The pdfs follow pbrt's convention for smooth
dielectric vertices (pdf 1, then converted to area measure), in which every
segment's squared distance cancels from their ratio::

    R = (N_L p_light) / (N p_camera)
      = (N_L / N) * sel * (1 / A) * p_cone(w) * prod(cos at each vertex, arriving from the light side)
        / (q(film) * J * cos_D / d^2 * pdf_bsdf(D) * prod(cos at each vertex, arriving from the camera side))

with ``q`` the pixel filter's density of camera samples at the film point
(box and gaussian-splat 1, gaussian its tabulated pdf), ``J`` the camera's
film-area-per-solid-angle ``f^2 / (s_x s_y cos^3)``. The camera paths carry
the running ratio in ``PathState.lt_ratio``; both sides compute it from the same
path, so the weights add up to 1 and the estimator stays unbiased
(``tests/test_render_caustics.py`` compares renders with and without against
each other and against a converged reference).

Deposits: a light path's value times the filter's footprint ``K_j`` at
every pixel ``j`` it reaches (box: its own pixel; gaussian: the filter's
pdf around each pixel centre; gaussian-splat: the splat weight, added to
the numerator only), scaled by ``spp / N_L`` so that the film's division by
its weight sum gives the pixel's estimate. Each tile returns its deposits
(pixel, rgb); the frame's film adds them in tile order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.render import caustic_kernels, kernels, vec
from semantics_cli.render.bsdf import KIND_GLASS, KIND_GLOSSY, GlossyLobes, dielectric_sample, lambert_eval
from semantics_cli.render.curve_hits import curves_to_world
from semantics_cli.render.film import GAUSSIAN_RADIUS, SPLAT_RADIUS, splat_weight
from semantics_cli.render.lights import SphereLight, _PlanarLight
from semantics_cli.render.sampling import (
    PAIR_BSDF,
    PAIR_LIGHT,
    PAIR_SELECT,
    orthonormal_basis,
    pair_index,
    to_local,
    to_world,
    uniform_cone,
)
from semantics_cli.render.surface import Interaction, interact
from semantics_cli.render.surface import to_world as copies_to_world

_LUMA = np.array([0.2126, 0.7152, 0.0722])
_SHORTEN = 1.0 - 2.0**-12
#: Cells of :attr:`CausticPaths.pdf_grid` (the gaussian filter's pdf over its diameter).
_PDF_CELLS = 1 << 16
#: Light paths' keys live above every pixel index of a frame (``pixel + KEY_OFFSET``).
KEY_OFFSET = 1 << 30


@dataclass
class CausticLight:
    """One light the light paths start on: the prepared light, its cone towards the glass, its selection."""

    light: object
    axis: np.ndarray  # (3,) unit, from the light's centre towards the glass bounds' centre
    one_minus_cos: float  # the cone's 1 - cos(theta_max) (2: the whole sphere)
    area: float
    select: float = 0.0

    @property
    def cone_pdf(self) -> float:
        return 1.0 / (2.0 * np.pi * self.one_minus_cos)


def pdf_table(k: np.ndarray, knots: np.ndarray) -> tuple:
    """The grid ``knots[k]`` (``k`` (cells,) the knot of each cell, non-decreasing) as the compiled kernels read
    it (``caustic_kernels._cell_pdf``): ``(block, start, knots, shift)`` with ``block`` (cells >> shift,) uint16
    the knot of each block's first cell, ``start`` (knots + 1,) int32 the first cell of each knot (the last
    entry: the cells), so that a cell's knot is ``block[c >> shift] + (c >= start[block[c >> shift] + 1])``:
    the same knot, checked here for every cell (``shift``: the widest blocks crossing one knot at most, 16
    cells for the gaussian's 1024 knots over 65536 cells, whose narrowest knot spans 26). 20 KB instead of the
    grid's 512 KB: a lookup per camera path and per light vertex, and the grid missed the caches between Embree
    calls (its loads: 12% of the fused bounce's profile samples on a loaded machine, 1% with this table)."""
    cells = k.shape[0]
    start = np.searchsorted(k, np.arange(knots.shape[0] + 1), side="left").astype(np.int32)
    start[-1] = cells
    c = np.arange(cells)
    for shift in (4, 3, 2, 1, 0):
        block = k[::1 << shift].astype(np.uint16)
        b = block[c >> shift].astype(np.int64)
        if np.array_equal(b + (c >= start[b + 1]), k):
            return block, start, np.asarray(knots, dtype=np.float64), np.int64(shift)
    raise AssertionError("unreachable: shift 0 reproduces every cell")


class CausticPaths:
    """The frame's tables for light paths (built by :meth:`build`; None when they cannot help)."""

    def __init__(self, lights: list[CausticLight], camera, pixel_filter, config, width: int, height: int) -> None:
        self.lights = lights
        self.cdf = np.cumsum([c.select for c in lights])
        self.cdf[-1] = 1.0
        self.filter = pixel_filter
        self.per_pixel = max(1, int(round(config.light_paths * config.spp)))
        #: light paths of the frame per camera sample of a pixel: N_L / N
        self.count_ratio = self.per_pixel * width * height / config.spp
        self.spp = config.spp
        self.max_depth = config.max_depth
        m = np.asarray(camera.world_from_cam, dtype=np.float64)
        self.ex, self.ey, self.ez, self.eye = m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3]
        self.width, self.height = width, height
        self.focal = camera.focal_length
        self.hap, self.vap = camera.horizontal_aperture, camera.vertical_aperture
        self.hoff, self.voff = camera.horizontal_offset, camera.vertical_offset
        self.near, self.far = camera.near, camera.far
        sx, sy = self.hap / width, self.vap / height
        self.jacobian0 = self.focal * self.focal / (sx * sy)  # J = jacobian0 / cos^3
        #: the gaussian filter's 1-D pdf on a uniform grid of offsets over (-radius, radius): the tabulated
        #: piecewise-constant pdf (``film.PixelFilter``) at each cell's centre, so a lookup is one index (the
        #: MIS weights of both strategies read the same table: any such weight keeps the estimate unbiased)
        self.pdf_grid = np.zeros(1)
        #: the same grid as the compiled kernels read it (:func:`pdf_table`, ``caustic_kernels._cell_pdf``)
        self.pdf_table = pdf_table(np.zeros(1, dtype=np.int64), np.zeros(1))
        if pixel_filter.name == "gaussian":
            centres = (np.arange(_PDF_CELLS) + 0.5) / _PDF_CELLS * (2.0 * GAUSSIAN_RADIUS) - GAUSSIAN_RADIUS
            xs, dxs = pixel_filter._x, pixel_filter._dx
            k = np.clip(np.searchsorted(xs, centres, side="right") - 1, 0, dxs.shape[0] - 1)
            knots = 1.0 / (dxs.shape[0] * dxs)
            self.pdf_grid = np.take(knots, k)
            self.pdf_table = pdf_table(k, knots)
        #: the camera as ``caustic_kernels.start_ratios`` reads it
        self.camera_row = np.concatenate([self.eye, self.ex, self.ey, self.ez, [
            self.focal, self.hap, self.vap, self.hoff, self.voff, self.near, self.far, self.jacobian0]])

    @classmethod
    def build(cls, ctx) -> CausticPaths | None:
        """For a frame with glass, a sphere/rect/disk light and a perspective camera, with ``light_paths > 0`` and
        no ``clamp`` (clamping, the biased alternative, bounds each camera sample; light paths are not samples)."""
        cfg, camera = ctx.config, ctx.camera
        if (cfg.light_paths <= 0 or cfg.clamp > 0 or "beauty" not in cfg.aovs or camera.is_orthographic
                or not ctx.any_glass or ctx.coverage):
            # a clamped render keeps its camera samples' bound; alpha-blended coverage is drawn from each camera
            # path's own numbers (render/cutout.py), which a light path does not have: no light paths for either
            return None
        glass = np.flatnonzero(ctx.materials.kind[ctx.tri_material[:-1]] == KIND_GLASS)  # per triangle (subsets)
        if glass.size == 0 or cfg.max_depth < 2:
            return None
        points = _glass_points(ctx, glass)
        lo, hi = np.nanmin(points, axis=1), np.nanmax(points, axis=1)
        centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
        points = points[:, np.isfinite(points).all(axis=0)]
        lights = []
        for light in ctx.lights.lights:  # a handful of lights
            if isinstance(light, SphereLight):
                origin, size, area = light.centre, light.r, light.area
            elif isinstance(light, _PlanarLight):
                origin, area = light.centre, light.area
                size = float(np.sqrt(light.ex[:, 0] @ light.ex[:, 0] + light.ey[:, 0] @ light.ey[:, 0]))
            else:
                continue
            if not area > 0:
                continue
            axis, omc = glass_cone(points, centre, radius, origin, size)
            lum = float(_LUMA @ light.radiance)
            c = CausticLight(light, axis, float(omc), float(area))
            c.select = lum * area * 2.0 * np.pi * omc  # flux into the cone, up to the cosine
            lights.append(c)
        total = sum(c.select for c in lights)
        if not lights or not total > 0:
            return None
        for c in lights:
            c.select /= total
        return cls(lights, camera, ctx.filter, cfg, camera.width, camera.height)

    # ------------------------------------------------------------------ the camera
    def film(self, p: np.ndarray):
        """Film coordinates of world points ``p`` (3, n): px, py (pixels), distance and unit direction to the eye,
        the cosine to the view axis, and whether the camera's rays reach the point (in front, near..far)."""
        v = vec.column(self.eye) - np.asarray(p, dtype=np.float64)  # towards the eye
        dist = np.sqrt(vec.dot(v, v))
        w = v / np.maximum(dist, 1e-300)
        cz = -(self.ez @ v)  # the camera's -Z component of (p - eye) ... as seen from the eye
        cx = -(self.ex @ v)
        cy = -(self.ey @ v)
        z = -cz  # distance along the view axis (positive in front)
        ok = z > 0
        safe = np.where(ok, z, 1.0)
        fx = cx / safe * self.focal
        fy = cy / safe * self.focal
        px = ((fx - self.hoff) / (0.5 * self.hap) + 1.0) * (0.5 * self.width)
        py = (1.0 - (fy - self.voff) / (0.5 * self.vap)) * (0.5 * self.height)
        ok &= (z > self.near) & (z < self.far)
        cos_view = np.where(ok, safe / np.maximum(dist, 1e-300), 1.0)
        return px, py, dist, w, cos_view, ok, z

    def density(self, px: np.ndarray, py: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``q``: the density (per pixel area) of one camera sample of pixel (x, y) at film point (px, py)."""
        ox, oy = px - x - 0.5, py - y - 0.5
        if self.filter.name == "gaussian":
            return self._gauss_pdf(ox) * self._gauss_pdf(oy)
        return ((np.abs(ox) <= 0.5) & (np.abs(oy) <= 0.5)).astype(np.float64)

    def kernel(self, px: np.ndarray, py: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``K``: what a unit of radiance at film point (px, py) adds to pixel (x, y)'s weighted sum."""
        if self.filter.name == "gaussian-splat":
            return splat_weight(px - x - 0.5) * splat_weight(py - y - 0.5)
        return self.density(px, py, x, y)

    @property
    def reach(self) -> int:
        """Pixels on either side of a film point's own pixel that its footprint can reach."""
        r = {"gaussian": GAUSSIAN_RADIUS, "gaussian-splat": SPLAT_RADIUS}.get(self.filter.name, 0.5)
        return int(np.ceil(r - 0.5 + 1e-9))

    def _gauss_pdf(self, o: np.ndarray) -> np.ndarray:
        """The gaussian filter's 1-D pdf at offsets ``o`` from the pixel centre (:attr:`pdf_grid`; 0 outside)."""
        cell = np.floor((np.asarray(o, dtype=np.float64) + GAUSSIAN_RADIUS) * (_PDF_CELLS / (2.0 * GAUSSIAN_RADIUS)))
        inside = (cell >= 0) & (cell < _PDF_CELLS)
        return np.where(inside, np.take(self.pdf_grid, np.clip(cell, 0, _PDF_CELLS - 1).astype(np.int64)), 0.0)

    # ------------------------------------------------------------------ the camera paths' side
    def start_ratio(self, p, ng, wi, prev_pdf, pixel) -> np.ndarray:
        """``lt_ratio`` after the first (diffuse/glossy) vertex D of camera paths: prod(cos from the light side) /
        (q J cos_D / d^2 pdf_bsdf), the part of R that D and the camera make (0 where nothing can follow)."""
        gaussian = self.filter.name == "gaussian"
        if kernels.ACTIVE:
            c32 = np.ascontiguousarray  # one compiled signature, whatever views the stages pass
            return caustic_kernels.start_ratios(c32(p, dtype=np.float32), c32(ng, dtype=np.float32),
                                                c32(wi, dtype=np.float32), c32(prev_pdf, dtype=np.float32),
                                                c32(pixel, dtype=np.int64), self.camera_row,
                                                np.array([self.width, self.height], dtype=np.int64), gaussian,
                                                self.pdf_table, GAUSSIAN_RADIUS)
        px, py, dist, w, cos_view, ok, _ = self.film(p)
        if gaussian:
            y, x = np.divmod(np.asarray(pixel, dtype=np.int64), self.width)
            q = self.density(px, py, x, y)
        else:  # uniform in its own pixel square: density 1 there
            q = np.ones(px.shape[0])
        cos_cam = np.abs(vec.dot(ng, w))
        jac = self.jacobian0 / np.maximum(cos_view, 1e-12) ** 3
        den = q * jac * cos_cam / np.maximum(dist * dist, 1e-300) * prev_pdf
        good = ok & (den > 0)
        return np.where(good, np.abs(vec.dot(ng, wi)) / np.where(good, den, 1.0), 0.0)

    def light_weight(self, light, o: np.ndarray, d: np.ndarray, ratio: np.ndarray) -> np.ndarray:
        """The camera strategy's MIS weight (n,) of rays (o, d) hitting ``light`` (a prepared light) with ``ratio``."""
        c = next((c for c in self.lights if c.light is light), None)
        if c is None:
            return np.ones(ratio.shape[0], dtype=np.float32)
        o64 = np.asarray(o, dtype=np.float64)
        d64 = np.asarray(d, dtype=np.float64)
        if isinstance(light, SphereLight):
            oc = o64 - vec.column(light.centre)
            b = vec.dot(oc, d64)
            disc = np.maximum(light.r * light.r - vec.dot(oc - d64 * b, oc - d64 * b), 0.0)
            t = -b - np.sqrt(disc)
            n = (oc + d64 * t) / light.r
            cos_l = np.abs(vec.dot(n, d64))
        else:
            cos_l = np.abs(vec.dot(vec.column(light.nz), d64))
        inside = vec.dot(-d64, vec.column(c.axis)) >= 1.0 - c.one_minus_cos
        r = self.count_ratio * c.select / c.area * c.cone_pdf * ratio / np.maximum(cos_l, 1e-12)
        r = np.where(inside, r, 0.0)
        with np.errstate(over="ignore"):
            return (1.0 / (1.0 + r * r)).astype(np.float32)

    @staticmethod
    def advance_ratio(ratio, glass, ng, wo, wi) -> np.ndarray:
        """``lt_ratio`` after a vertex: times cos(wi) / cos(wo) at glass (pbrt's delta convention), 0 elsewhere.

        Only the paths still carrying a ratio are computed (after the first bounces, few)."""
        out = np.zeros(ratio.shape[0])
        live = np.flatnonzero((ratio > 0) & glass)
        if live.size:
            g, o, i = vec.take(ng, live), vec.take(wo, live), vec.take(wi, live)
            cos_o = np.abs(vec.dot(g, o)).astype(np.float64)
            cos_i = np.abs(vec.dot(g, i)).astype(np.float64)
            out[live] = np.where(cos_o > 0, np.take(ratio, live) * cos_i / np.where(cos_o > 0, cos_o, 1.0), 0.0)
        return out

    # ------------------------------------------------------------------ the light paths
    def trace(self, ctx, tile) -> tuple[np.ndarray, np.ndarray, int, int]:
        """The light paths of ``tile``'s pixels: deposits (pixel (m,) int64, rgb (m, 3) float64), rays traced
        (closest, shadow)."""
        n = tile.count * self.per_pixel
        pixel = tile.start + np.repeat(np.arange(tile.count, dtype=np.int64), self.per_pixel)
        sample = np.tile(np.arange(self.per_pixel, dtype=np.int64), tile.count)
        keys = ctx.sampler.path_keys(pixel + KEY_OFFSET, sample)
        us, _ = ctx.sampler.get2d(pair_index(0, PAIR_SELECT), keys)
        choice = np.minimum(np.searchsorted(self.cdf, us, side="right"), len(self.lights) - 1)
        u0, u1 = ctx.sampler.get2d(pair_index(0, PAIR_LIGHT), keys)
        v0, v1 = ctx.sampler.get2d(pair_index(0, PAIR_BSDF), keys)
        origin = np.zeros((3, n))
        normal = np.zeros((3, n))
        direction = np.zeros((3, n), dtype=np.float32)
        beta = np.zeros((3, n))
        lt_pdf = np.zeros(n)
        for j, c in enumerate(self.lights):  # a handful of lights
            r = np.flatnonzero(choice == j)
            if r.size == 0:
                continue
            light = c.light
            if isinstance(light, SphereLight):
                z = 1.0 - 2.0 * u0[r].astype(np.float64)
                s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
                phi = 2.0 * np.pi * u1[r].astype(np.float64)
                nrm = np.stack([s * np.cos(phi), s * np.sin(phi), z])
                pts = vec.column(light.centre) + light.r * nrm
            else:
                pts = light._point(u0[r], u1[r])
                nrm = np.broadcast_to(vec.column(-light.nz), (3, r.size))
            axis = vec.column(c.axis.astype(np.float32))
            t, b = orthonormal_basis(axis)
            local = uniform_cone(v0[r], v1[r], np.float32(c.one_minus_cos))
            w = to_world(local, np.broadcast_to(t, (3, r.size)), np.broadcast_to(b, (3, r.size)),
                         np.broadcast_to(axis, (3, r.size)))
            cos_l = vec.dot(nrm, w.astype(np.float64))
            pdf = c.select / c.area * c.cone_pdf
            origin[:, r], normal[:, r], direction[:, r] = pts, nrm, w
            beta[:, r] = vec.column(light.radiance) * (np.maximum(cos_l, 0.0) / pdf)
            lt_pdf[r] = np.where(cos_l > 0, pdf, 0.0)
        alive = lt_pdf > 0
        ratio_light = np.ones(n)  # prod of cosines arriving from the light side (the light strategy's)
        # prod of cosines arriving from the camera side: first the light's own (the camera strategy's last
        # conversion to area measure)
        ratio_camera = np.abs(vec.dot(normal, direction.astype(np.float64)))
        scale = 2.0 * ctx.table.radius
        o = (origin + normal * (1e-6 * scale)).astype(np.float32)
        rows = np.flatnonzero(alive)
        o, d = o[:, rows], direction[:, rows]
        glass_seen = np.zeros(rows.size, dtype=bool)
        out_pixel, out_rgb = [], []
        closest = shadow = 0
        for vertex in range(1, self.max_depth + 1):  # vertices from the light: at most max_depth
            if rows.size == 0:
                break
            hits = ctx.accel.intersect(o, d, np.inf, ctx.robust)
            closest += rows.size
            keep = np.flatnonzero(hits.hit)
            rows, glass_seen = rows[keep], glass_seen[keep]
            if rows.size == 0:
                break
            si, mat, d, hit_uv = _interactions(ctx, hits, keep, d)
            table = ctx.materials
            if ctx.shading is not None:  # textured inputs at the hits, the finest texture level (no ray cone)
                # only where they are read: glass (its normal, ior) and opaque hits after glass (connected to the
                # camera); an opaque first hit ends the light path, and the shading keeps every hit's kind
                read = (np.take(table.kind, mat) == KIND_GLASS) | glass_seen
                table, mat, si = ctx.shading.evaluate(mat, *hit_uv, si, None, read)
            kind = np.take(table.kind, mat)
            is_glass = kind == KIND_GLASS
            cos_in = np.abs(vec.dot(si.ng, d)).astype(np.float64)
            ratio_light[rows] *= cos_in
            # opaque after glass: D, connected to the camera; opaque first: not a caustic (the camera paths' own)
            conn = np.flatnonzero(~is_glass & glass_seen)
            if conn.size:
                pix, rgb, sent = self._connect(ctx, rows[conn], si, conn, mat[conn], kind[conn], d[:, conn], beta,
                                               lt_pdf, ratio_light, ratio_camera, table)
                shadow += sent
                out_pixel.append(pix)
                out_rgb.append(rgb)
            g = np.flatnonzero(is_glass)
            if vertex == self.max_depth or g.size == 0:
                break
            # through the glass: the same Fresnel choice as the camera paths (path.scatter_dielectric)
            gr = rows[g]
            gd = d[:, g]
            ior = np.take(table.ior, mat[g])
            front = si.front[g]
            eta = np.where(front, ior, np.float32(1.0) / ior)
            ns, ng = vec.take(si.ns, g), vec.take(si.ng, g)
            u, _ = ctx.sampler.get2d(pair_index(vertex, PAIR_BSDF), np.take(keys, gr))
            wi, sc, refracted = dielectric_sample(-gd, ns, eta, u)
            side = vec.dot(wi, ng)
            bad = np.where(refracted, side >= 0, side <= 0)
            if bad.any():
                b = np.flatnonzero(bad)
                wi_g, sc_g, refr_g = dielectric_sample(vec.take(-gd, b), vec.take(ng, b), eta[b], u[b])
                for comp in range(3):  # three components
                    wi[comp, b] = wi_g[comp]
                sc[b] = sc_g
                refracted[b] = refr_g
                side[b] = vec.dot(wi_g, vec.take(ng, b))
            ok = np.where(refracted, side < 0, side > 0)
            # radiance along the light's direction gains eta^2 entering a denser medium: 1 / the camera's scale
            beta[:, gr] *= (1.0 / sc.astype(np.float64))
            ratio_camera[gr] *= np.abs(vec.dot(ng, wi)).astype(np.float64)
            sgn = np.where(side >= 0, np.float32(1.0), np.float32(-1.0))
            origins = vec.take(si.p, g) + ng * (np.take(si.offset, g) * sgn)
            keep = np.flatnonzero(ok)
            rows, o, d = gr[keep], origins[:, keep], wi[:, keep]
            glass_seen = np.ones(rows.size, dtype=bool)
        if not out_pixel:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), closest, shadow
        return np.concatenate(out_pixel), np.concatenate(out_rgb), closest, shadow

    def _connect(self, ctx, rows, si, cols, mat, kind, d, beta, lt_pdf, ratio_light, ratio_camera, table):
        """Connect light-path vertices D (columns ``cols`` of ``si``) to the camera; their deposits and rays sent."""
        p = vec.take(si.p, cols)
        ng, ns = vec.take(si.ng, cols), vec.take(si.ns, cols)
        px, py, dist, w, cos_view, ok, z = self.film(p)
        w32 = w.astype(np.float32)
        # the camera must be on the side the light arrived from (reflection) and the pixel footprint in the image
        reach = self.reach
        ok &= (vec.dot(w32, ng) > 0) & (px > -reach) & (px < self.width + reach) & (py > -reach)
        ok &= py < self.height + reach
        t, b = orthonormal_basis(ns)
        wo_l = to_local(w32, t, b, ns)  # towards the camera: the camera path's wo
        wi_l = to_local(-d, t, b, ns)  # towards the previous light vertex: the camera path's wi
        ok &= (wo_l[2] > 0) & (wi_l[2] > 0)
        diffuse = np.take(table.diffuse, mat, axis=1)
        glossy = kind == KIND_GLOSSY
        f_cos = np.zeros((3, cols.size), dtype=np.float32)
        pdf = np.zeros(cols.size, dtype=np.float32)
        lam = np.flatnonzero(~glossy)
        if lam.size:
            fc, pd = lambert_eval(vec.take(wi_l, lam), vec.take(diffuse, lam))
            f_cos[:, lam], pdf[lam] = fc, pd
        gl = np.flatnonzero(glossy)
        if gl.size:
            m = mat[gl]
            coat = np.take(table.coat, m) if table.any_coat else None
            lobes = GlossyLobes(vec.take(wo_l, gl), vec.take(diffuse, gl), np.take(table.f0, m, axis=1),
                                np.take(table.alpha, m), coat, None if coat is None else np.take(table.coat_alpha, m))
            fc, pd = lobes.eval(vec.take(wi_l, gl))
            f_cos[:, gl], pdf[gl] = fc, pd
        ok &= pdf > 0
        sel = np.flatnonzero(ok)
        if sel.size == 0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), 0
        rows, p, ng, w32 = rows[sel], vec.take(p, sel), vec.take(ng, sel), vec.take(w32, sel)
        px, py, dist, cos_view, z = px[sel], py[sel], dist[sel], cos_view[sel], z[sel]
        cos_wi = np.maximum(wi_l[2, sel].astype(np.float64), 1e-12)
        f = f_cos[:, sel].astype(np.float64) / cos_wi  # the BSDF (f_cos / cos(wi))
        cos_cam = np.abs(vec.dot(ng, w32)).astype(np.float64)
        jac = self.jacobian0 / np.maximum(cos_view, 1e-12) ** 3
        geom = cos_cam / (dist * dist) * jac
        value = beta[:, rows] * f * geom  # the light path's value per unit of the filter footprint K
        # the camera strategy's pdf of this path, up to q (per pixel): cos_D / d^2 J pdf_bsdf prod(cos, camera side)
        cam = geom * pdf[sel].astype(np.float64) * ratio_camera[rows]
        light = self.count_ratio * lt_pdf[rows] * ratio_light[rows]
        # occlusion between D and the camera's near plane
        origin = p + ng * np.take(si.offset, cols[sel])
        tmax = dist * np.maximum(0.0, 1.0 - self.near / np.maximum(z, 1e-300)) * _SHORTEN
        blocked = ctx.accel.occluded(origin, w32, tmax, ctx.robust)
        sent = int(sel.size)
        vis = np.flatnonzero(~blocked)
        if vis.size == 0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), sent
        value, cam, light, px, py = value[:, vis], cam[vis], light[vis], px[vis], py[vis]
        # every pixel of the footprint: (2 reach + 1)^2 taps around the film point's own pixel
        ix, iy = np.floor(px).astype(np.int64), np.floor(py).astype(np.int64)
        taps = np.arange(-reach, reach + 1)
        dx, dy = (a.ravel() for a in np.meshgrid(taps, taps, indexing="xy"))
        x = ix[:, None] + dx[None, :]
        y = iy[:, None] + dy[None, :]
        inside = (x >= 0) & (x < self.width) & (y >= 0) & (y < self.height)
        k = self.kernel(px[:, None], py[:, None], x, y)
        q = self.density(px[:, None], py[:, None], x, y) if self.filter.name == "gaussian" else \
            self.density(px, py, ix, iy)[:, None]
        with np.errstate(over="ignore", divide="ignore"):
            inv = cam[:, None] * q / np.maximum(light[:, None], 1e-300)  # 1 / R: the camera strategy over this one
            weight = np.where(q > 0, 1.0 / (1.0 + inv * inv), 1.0)
        amount = k * weight * inside / self.count_ratio  # (1 / N_L) of the estimate, times the film's spp
        keep = amount > 0
        path_i, tap_i = np.nonzero(keep)
        pix = (y * self.width + x)[path_i, tap_i]
        rgb = (value[:, path_i] * amount[path_i, tap_i]).T
        return pix, rgb, sent


def _glass_points(ctx, glass: np.ndarray) -> np.ndarray:
    """(3, n) float64 world points whose convex hull holds every glass triangle (surface rows ``glass``): the
    soup's glass vertices (each once: marked, not sorted), and the world bounds' corners of every instanced copy
    whose prototype has glass rows (NaN where a copy has no bounds)."""
    frame = ctx.frame
    tri = np.asarray(frame.triangles, dtype=np.int64)
    soup = glass[glass < tri.shape[0]]
    parts = []
    if soup.size:
        verts = np.asarray(frame.vertices, dtype=np.float64)
        used = np.zeros(verts.shape[0], dtype=bool)
        used[tri[soup].reshape(-1)] = True
        parts.append(np.ascontiguousarray(verts[used].T))
    it = getattr(ctx.table, "instances", None)
    if it is not None and soup.size < glass.size and it.proto_row.size:
        rows = glass[glass >= it.proto_row[0]]
        protos = np.unique(np.searchsorted(it.proto_row, rows, side="right") - 1)
        base = it.prototypes.copy_base
        copies = np.concatenate([np.arange(base[q], base[q + 1]) for q in protos])  # loop over prototypes
        b = np.asarray(frame.bounds, dtype=np.float64)[it.prototypes.copy_object[copies]]  # (c, 2, 3)
        box = np.stack([np.stack([b[:, (i >> k) & 1, k] for k in range(3)]) for i in range(8)])  # 8 corners
        parts.append(box.transpose(1, 0, 2).reshape(3, -1))
    return np.concatenate(parts, axis=1)


def glass_cone(points: np.ndarray, centre: np.ndarray, radius: float, origin: np.ndarray,
               size: float) -> tuple[np.ndarray, float]:
    """(axis, 1 - cos theta) of a cone from ``origin`` (a light's centre; its points lie within ``size`` of it)
    that holds every direction from a point of the light to a point of the glass: to the convex hull of
    ``points`` (3, n) (finite), whose bounds' centre and half diagonal are ``centre`` and ``radius``.

    The axis points at ``centre``. Two bounds hold, the tighter is taken: the ball of radius ``radius + size``
    around ``centre`` (every line from a light point to the glass ends in it), and the largest angle of any
    point's direction from the axis plus the angle ``asin(size / |point - origin|)`` by which a light point can
    turn that direction (a cap of half-angle under pi is convex on the sphere, so holding the points'
    directions from every light point it holds the hull's). The second is the tight one when the glass is far
    from round (a half-dome's box, a sphere inside a shell): on the glass table 25.4 degrees against 33.3, so
    1.7x the light paths reach the glass. Every direction (2.0, the whole sphere) when the light is among the
    glass."""
    v = centre - origin
    d = float(np.linalg.norm(v))
    reach = radius + size
    if not d > reach:  # the light is among the glass: every direction
        return np.array([0.0, 0.0, 1.0]), 2.0
    axis = v / d
    sin2 = (reach / d) ** 2
    ball = sin2 / (1.0 + np.sqrt(max(0.0, 1.0 - sin2)))
    w = points - origin[:, None]
    dist = np.sqrt(vec.dot(w, w))
    if points.shape[1] == 0 or not dist.min() > size:
        return axis, float(ball)
    cos_a = np.clip(vec.dot(vec.column(axis), w) / dist, -1.0, 1.0)
    # the angles only where the largest sum can be: a point whose angle from the axis is short of the widest by
    # more than the light's turn can vary cannot be it
    turn_lo, turn_hi = np.arcsin(size / dist.max()), np.arcsin(size / dist.min())
    widest = float(np.arccos(cos_a.min()))
    near = cos_a <= np.cos(max(0.0, widest - (turn_hi - turn_lo))) + 1e-9  # (+: the widest is in, rounded)
    turn = np.arccos(cos_a[near]) + np.arcsin(size / dist[near])
    theta = float(turn.max()) * (1.0 + 1e-6) + 1e-12  # a hair wider: rounding (float32 included) leaves none out
    if theta >= np.pi:
        return axis, float(ball)
    return axis, float(min(ball, 2.0 * np.sin(0.5 * theta) ** 2))


def _interactions(ctx, hits, keep: np.ndarray, d: np.ndarray):
    """The surface interactions, material rows and directions of the light paths' rays ``keep`` that hit, and the
    hits' (prim, u, v) (``path.compact_and_interact``'s compiled pass when the kernels are on, bit-identical;
    frames with instanced copies take the numpy pass, whose hits on copies are made world-space)."""
    instanced = hits.inst is not None and ctx.table.instances is not None
    if kernels.ACTIVE and ctx.surface_rows is not None and not instanced:
        p, ng, ns, front, offset, obj, mat, dirs = kernels.interact_at(
            keep, True, ctx.surface_rows, ctx.table.n0 is not None, ctx.table.tri_object, ctx.tri_material,
            hits.prim, hits.u, hits.v, d)
        uv = (np.take(hits.prim, keep), np.take(hits.u, keep), np.take(hits.v, keep)) if ctx.shading is not None \
            else None
        si = Interaction(p, ng, ns, front, offset, obj)
        curves_to_world(si, hits, keep, d)  # native curve hits: their own point and normal
        return si, mat, dirs, uv
    h = hits.take(keep)
    d = d[:, keep]
    si = copies_to_world(ctx.table, interact(ctx.table, h.prim, h.u, h.v, h.ng, h.object, d), h.inst, h.prim, h.u,
                         h.v, d)  # hits on instanced copies made world-space
    curves_to_world(si, h, None, d)
    return si, np.take(ctx.tri_material, h.prim), d, (h.prim, h.u, h.v)
