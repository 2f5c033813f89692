"""Refraction chains through smooth glass for manifold next-event estimation (``manifold_nee.py`` uses them).

A chain joins a point ``D`` to a light point ``y`` through ``k`` glass interfaces so that every vertex refracts
by Snell's law (Hanika, Droske and Fascione 2015, "Manifold next event estimation"; the constraint and the
generalised geometry term of Jakob and Marschner 2012). :meth:`ManifoldSolver.solve` seeds it with the glass
crossings of the straight segment ``D -> y`` (smooth-dielectric triangles of the soup only, at most
:data:`MAX_VERTICES`, and no more than the caller's budget), then moves the vertices over the surfaces by
Newton's method until the tangential part of the generalised half vector ``eta_in wi + eta_out wo`` about the
interpolated shading normal is zero at each (two equations per vertex in the barycentrics of its triangle; the
Jacobian by forward differences; steps halved when they do not reduce the residual, a lane that halved
:data:`HALVINGS` times given up; the steps move on the triangles' planes, and a chain converged outside its
triangles is re-projected onto the surfaces by a ray from the vertex before, which must land on the same
object, and solved again). A solved chain is checked (every segment unoccluded, every vertex a refraction on the
side it was seeded, ``y`` facing ``x_k``) and carries its first vertex, the direction ``w0`` from ``D``, the
Fresnel transmittances' product and the generalised geometry term
``G = d omega_0 / dA_y = |cos theta_1| / |x1 - D|^2 * |det d(x1) / d(y)|`` (the implicit function theorem on the
constraint: its central-difference Jacobians in the barycentrics and in ``y``'s tangent plane).

The solve is a deterministic function of ``(D, y)``: the MIS of ``manifold_nee`` rests on it. The Newton steps
and Jacobians run compiled (``manifold_kernels``) with the numpy solve (:meth:`ManifoldSolver._newton_numpy`)
as their reference. The tolerance (:data:`TOLERANCE` on the residual, ``1e-7`` of a direction) and the finite
differences' rounding (``1e-9`` relative in ``G``) are the solve's only error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.render import kernels, manifold_kernels, vec
from semantics_cli.render.bsdf import KIND_GLASS, fresnel_dielectric
from semantics_cli.render.lights import SphereLight, _PlanarLight

#: Longest glass chain a solve follows (a thin shell is 2, a shell and a solid ball behind it 4).
MAX_VERTICES = 4
#: Newton iterations per solve (a solve that has not converged by then fails: the path keeps BSDF weight 1).
#: Chains seeded near a solution converge in 4-6 (quadratically); a lane whose step was halved
#: :data:`HALVINGS` times in a row gives up.
ITERATIONS = 16
HALVINGS = 4
#: Times a lane converged outside its triangles is re-projected onto the surfaces before it gives up.
MOVES = 4
#: Largest constraint residual (the half vector's tangential part, unit directions) of a converged chain.
TOLERANCE = 1e-7
#: Central-difference step of the Jacobians, in barycentric units (and relative to the last segment at ``y``).
STEP = 1e-6
#: The BSDF side's chain matches the solve's when their first vertices lie within this fraction of ``|x1 - D|``
#: (plus 16 ray-origin offsets: the camera path's rays leave lifted surfaces, which moves its chain by about one).
MATCH = 2e-3
_SHORTEN = 1.0 - 2.0**-12


def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


@dataclass
class Chains:
    """Solved chains of one :meth:`ManifoldSolver.solve` call, one column per lane.

    Attributes
    ----------
    ok : (n,) bool
        A valid refraction chain from ``D`` to ``y``.
    count : (n,) int64
        Its glass vertices (0 where not ``ok``).
    first : (3, n) float64
        Its first vertex ``x1``.
    w0 : (3, n) float64
        The unit direction ``D -> x1``.
    g : (n,) float64
        The generalised geometry term ``d omega_0 / dA_y``.
    choice : (n,) float64
        ``prod(T_i)``: the probability that the camera path's Fresnel choices refract at every vertex.
    throughput : (n,) float64
        ``prod(T_i / eta_i^2)``: the radiance carried from ``y`` to ``D``.
    """

    ok: np.ndarray
    count: np.ndarray
    first: np.ndarray
    w0: np.ndarray
    g: np.ndarray
    choice: np.ndarray
    throughput: np.ndarray


class ManifoldSolver:
    """Specular chains through the frame's smooth glass (see the module docstring)."""

    def __init__(self, accel, table, tri_material: np.ndarray, kind: np.ndarray, ior: np.ndarray,
                 robust: bool) -> None:
        self.accel = accel
        self.robust = robust
        f64 = np.float64
        self.p0, self.e1, self.e2 = (np.ascontiguousarray(a.T, dtype=f64) for a in (table.p0, table.e1, table.e2))
        t = self.p0.shape[0]
        self.ng = np.ascontiguousarray(table.ng[:, :t].T, dtype=f64)
        self.smooth = table.n0 is not None
        if self.smooth:
            self.n0, self.dn1, self.dn2 = (np.ascontiguousarray(a.T, dtype=f64)
                                           for a in (table.n0, table.dn1, table.dn2))
        self.offset = np.asarray(table.offset[:t], dtype=f64)
        self.obj = np.asarray(table.tri_object[:t], dtype=np.int64)
        rows = np.asarray(tri_material[:t], dtype=np.int64)
        self.glass = np.asarray(kind, dtype=np.int64)[rows] == KIND_GLASS
        self.ior = np.asarray(ior, dtype=f64)[rows]
        self.area2 = np.linalg.norm(np.cross(self.e1, self.e2), axis=1)  # |e1 x e2|: area per unit (u, v)
        # the glass objects' bounding boxes (lo, hi: (B, 3)): a segment that meets none crosses no glass
        rows = np.flatnonzero(self.glass)
        lo_t = np.minimum(self.p0[rows], np.minimum(self.p0[rows] + self.e1[rows], self.p0[rows] + self.e2[rows]))
        hi_t = np.maximum(self.p0[rows], np.maximum(self.p0[rows] + self.e1[rows], self.p0[rows] + self.e2[rows]))
        objects, which = np.unique(self.obj[rows], return_inverse=True)
        self.box_lo = np.full((objects.size, 3), np.inf)
        self.box_hi = np.full((objects.size, 3), -np.inf)
        np.minimum.at(self.box_lo, which, lo_t)
        np.maximum.at(self.box_hi, which, hi_t)
        pad = 2.0 * float(self.offset.max()) if self.offset.size else 0.0
        self.box_lo -= pad
        self.box_hi += pad
        self._lights = None

    def lights(self, ctx) -> tuple[list, np.ndarray]:
        """The frame's sphere, rect and disk lights (:func:`supports`) with the probability MNEE chooses each (its
        own choice, in proportion to their NEE selection probabilities: every MNEE vertex samples one of them)
        and their CDF."""
        if self._lights is None:
            found = [light for light in ctx.lights.lights if supports(light)]
            weight = np.array([max(float(light.select_prob), 1e-300) for light in found])
            prob = weight / weight.sum()
            self._lights = (list(zip(found, prob, strict=True)), np.cumsum(prob))
        return self._lights

    # ---- seeding -------------------------------------------------------------------------------------------------

    def seed(self, d: np.ndarray, lift: np.ndarray, y: np.ndarray, max_count: np.ndarray):
        """The glass crossings of the straight segments ``d + lift -> y`` (lanes, (3, n) float64).

        Returns (tri (n, K) int64, bary (n, K, 2) float64, count (n,) int64, ok (n,) bool): ``ok`` where the
        segment leaves on ``lift``'s side and crosses 1 .. ``max_count`` (n,) glass triangles of the soup and
        nothing else.
        """
        n = d.shape[1]
        kmax = MAX_VERTICES
        tri = np.full((n, kmax), -1, dtype=np.int64)
        bary = np.zeros((n, kmax, 2))
        count = np.zeros(n, dtype=np.int64)
        direction = y - d
        direction /= np.maximum(np.linalg.norm(direction, axis=0), 1e-300)
        ok = (vec.dot(direction, lift) > 0) & self._meets_glass(d + lift, y)
        origin = d + lift
        alive = ok.copy()
        limit = np.minimum(np.broadcast_to(max_count, (n,)), kmax)
        for j in range(kmax + 1):  # loop over crossings (at most MAX_VERTICES + 1 rays)
            rows = np.flatnonzero(alive)
            if rows.size == 0:
                break
            o, dd = origin[:, rows], direction[:, rows]
            tmax = np.linalg.norm(y[:, rows] - o, axis=0) * _SHORTEN
            hits = self.accel.intersect(_f32(o), _f32(dd), _f32(tmax),
                                        self.robust)
            hit = (hits.prim >= 0) & np.isfinite(hits.t)
            alive[rows[~hit]] = False  # reached y
            glassy = hit.copy()
            prim = np.where(hit, hits.prim, 0)
            glassy &= self.glass[prim] & (prim < self.p0.shape[0])
            if hits.inst is not None:
                glassy &= hits.inst < 0
            if hits.p is not None:
                glassy &= np.isnan(hits.p[0])
            glassy &= j < limit[rows]  # one crossing too many
            stop = rows[hit & ~glassy]
            ok[stop] = False
            alive[stop] = False
            g = np.flatnonzero(glassy)
            if g.size == 0:
                continue
            lanes, pg = rows[g], prim[g]
            tri[lanes, j] = pg
            bary[lanes, j, 0] = hits.u[g]
            bary[lanes, j, 1] = hits.v[g]
            count[lanes] += 1
            p = self.p0[pg] + self.e1[pg] * bary[lanes, j, :1] + self.e2[pg] * bary[lanes, j, 1:]
            side = np.where(np.einsum("ij,ij->i", self.ng[pg], dd[:, g].T) > 0, 1.0, -1.0)
            origin[:, lanes] = (p + self.ng[pg] * (self.offset[pg] * side)[:, None]).T
        ok &= count >= 1
        return tri, bary, count, ok

    def _meets_glass(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(n,) bool: the segments ``a -> b`` ((3, n)) meet some glass object's bounding box (slab test; the
        seed's rays need not be traced for the others: they would cross no glass)."""
        n = a.shape[1]
        hit = np.zeros(n, dtype=bool)
        if self.box_lo.shape[0] == 0 or n == 0:
            return hit
        delta = (b - a).T[:, None, :]  # (n, 1, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / delta
            t0 = (self.box_lo[None] - a.T[:, None, :]) * inv
            t1 = (self.box_hi[None] - a.T[:, None, :]) * inv
        near = np.nan_to_num(np.minimum(t0, t1), nan=-np.inf).max(axis=2)
        far = np.nan_to_num(np.maximum(t0, t1), nan=np.inf).min(axis=2)
        return np.any((near <= far) & (far >= 0.0) & (near <= 1.0), axis=1)

    # ---- the chain's geometry ---------------------------------------------------------------------------------------

    def _tables(self, tri: np.ndarray) -> dict:
        t = {"p0": self.p0[tri], "e1": self.e1[tri], "e2": self.e2[tri], "ng": self.ng[tri]}
        if self.smooth:
            t["n0"], t["dn1"], t["dn2"] = self.n0[tri], self.dn1[tri], self.dn2[tri]
        return t

    @staticmethod
    def _points(tb: dict, bary: np.ndarray) -> np.ndarray:
        return tb["p0"] + tb["e1"] * bary[..., :1] + tb["e2"] * bary[..., 1:]

    def _normals(self, tb: dict, bary: np.ndarray) -> np.ndarray:
        if not self.smooth:
            return tb["ng"]
        ns = tb["n0"] + tb["dn1"] * bary[..., :1] + tb["dn2"] * bary[..., 1:]
        length = np.linalg.norm(ns, axis=-1, keepdims=True)
        return np.where(length > 1e-12, ns / np.maximum(length, 1e-300), tb["ng"])

    @staticmethod
    def _directions(d: np.ndarray, x: np.ndarray, y: np.ndarray):
        """Unit directions (m, k, 3) from each chain point ``x`` towards the point before it (``d`` for the first)
        and the one after it (``y`` for the last)."""
        chain = np.concatenate([d[:, None], x, y[:, None]], axis=1)
        wi = chain[:, :-2] - x
        wi /= np.linalg.norm(wi, axis=-1, keepdims=True)
        wo = chain[:, 2:] - x
        wo /= np.linalg.norm(wo, axis=-1, keepdims=True)
        return wi, wo

    def _residual(self, tb: dict, basis, bary, d, y, eta_in, eta_out) -> np.ndarray:
        """Constraint (m, 2k): the tangential half vector of every vertex in its triangle's fixed basis."""
        x = self._points(tb, bary)
        wi, wo = self._directions(d, x, y)
        h = eta_in[..., None] * wi + eta_out[..., None] * wo
        ns = self._normals(tb, bary)
        r = h - ns * np.sum(h * ns, axis=-1, keepdims=True)
        s, t = basis
        c = np.stack([np.sum(r * s, axis=-1), np.sum(r * t, axis=-1)], axis=-1)
        return c.reshape(c.shape[0], -1)

    def _jacobian(self, tb, basis, bary, d, y, eta_in, eta_out, at=None) -> np.ndarray:
        """d(residual) / d(barycentrics) (m, 2k, 2k): central differences, or forward ones from the residual
        ``at`` ``bary`` when given (Newton's steps: half the evaluations, ``1e-6`` relative)."""
        m, k = bary.shape[:2]
        jac = np.zeros((m, 2 * k, 2 * k))
        for j in range(k):  # loop over the chain's vertices (at most MAX_VERTICES)
            for a in range(2):  # the two barycentrics
                plus = bary.copy()
                plus[:, j, a] += STEP
                high = self._residual(tb, basis, plus, d, y, eta_in, eta_out)
                if at is not None:
                    jac[:, :, 2 * j + a] = (high - at) / STEP
                    continue
                minus = bary.copy()
                minus[:, j, a] -= STEP
                jac[:, :, 2 * j + a] = (high - self._residual(tb, basis, minus, d, y, eta_in, eta_out)) / (2 * STEP)
        return jac

    @staticmethod
    def _basis(n: np.ndarray):
        helper = np.where(np.abs(n[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        s = np.cross(helper, n)
        s /= np.linalg.norm(s, axis=-1, keepdims=True)
        return s, np.cross(n, s)

    # ---- the solve ------------------------------------------------------------------------------------------------

    def solve(self, d: np.ndarray, lift: np.ndarray, y: np.ndarray, ny: np.ndarray, max_count) -> Chains:
        """Chains from ``d`` (its ray origins lifted by ``lift``) to the light points ``y`` (normals ``ny``),
        every array (3, n) float64; at most ``max_count`` (an int or (n,) ints) glass vertices."""
        n = d.shape[1]
        out = Chains(np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64), np.full((3, n), np.nan),
                     np.zeros((3, n)), np.zeros(n), np.zeros(n), np.zeros(n))
        if n == 0:
            return out
        tri, bary, count, ok = self.seed(d, lift, y, max_count)
        with np.errstate(invalid="ignore", divide="ignore"):  # (degenerate trial steps fail by their NaNs)
            for k in np.unique(count[ok]):  # loop over chain lengths (at most MAX_VERTICES)
                rows = np.flatnonzero(ok & (count == k))
                self._solve_group(out, rows, int(k), tri[rows, :k], bary[rows, :k], d[:, rows].T, lift[:, rows].T,
                                  y[:, rows].T, ny[:, rows].T)
        return out

    def _solve_group(self, out: Chains, rows, k, tri, bary, d, lift, y, ny) -> None:
        d, lift, y, ny = (np.ascontiguousarray(a) for a in (d, lift, y, ny))
        tb = self._tables(tri)
        x = self._points(tb, bary)
        prev = np.concatenate([d[:, None], x[:, :-1]], axis=1)
        arrive = np.sum((prev - x) * tb["ng"], axis=-1) > 0  # arriving on the normal's (outside) side
        ior = self.ior[tri]
        eta_in = np.where(arrive, 1.0, ior)
        eta_out = np.where(arrive, ior, 1.0)
        obj = self.obj[tri]
        if kernels.ACTIVE:
            err = self._newton_compiled(tb, tri, bary, d, lift, y, eta_in, eta_out, obj)
        else:
            err = self._newton_numpy(tb, tri, bary, d, lift, y, eta_in, eta_out, obj)
        conv = err < TOLERANCE
        if not conv.any():
            return
        keep = np.flatnonzero(conv)
        sub = {key: v[keep] for key, v in tb.items()}
        tri, bary, d, lift, y, ny = tri[keep], bary[keep], d[keep], lift[keep], y[keep], ny[keep]
        eta_in, eta_out, obj = eta_in[keep], eta_out[keep], obj[keep]
        x = self._points(sub, bary)
        ns = self._normals(sub, bary)
        wi, wo = self._directions(d, x, y)
        ng = sub["ng"]
        side_in = np.sum(wi * ng, axis=-1)
        side_out = np.sum(wo * ng, axis=-1)
        valid = np.all(((side_in > 0) == (eta_in == 1.0)) & (side_in * side_out < 0), axis=1)
        valid &= np.sum((x[:, -1] - y) * ny, axis=-1) > 0  # y faces the last vertex
        valid &= self._visible(x, sub, obj, d, lift, y, wi)
        # Fresnel transmittance and radiance scaling per vertex, as the camera path's refractions apply them
        cos_i = np.clip(np.abs(np.sum(wi * ns, axis=-1)), 1e-6, 1.0)
        eta = eta_out / eta_in
        reflect, _ = fresnel_dielectric(cos_i, eta)
        trans = 1.0 - reflect
        valid &= np.all(trans > 0, axis=1)
        # generalised geometry term: d x1 / d y through the constraint's Jacobians
        jac, jy = self._jacobians(sub, bary, d, y, ny, eta_in, eta_out)
        det = np.linalg.det(jac)
        valid &= np.isfinite(det) & (np.abs(det) > 1e-300)
        jac[~valid] = np.eye(2 * k)
        dx = -np.linalg.solve(jac, jy)[:, :2, :]  # (m, 2, 2): d(u1, v1) / d(y's tangent coordinates)
        da = np.abs(np.linalg.det(dx)) * self.area2[tri[:, 0]]
        seg = x[:, 0] - d
        dist2 = np.sum(seg * seg, axis=-1)
        w0 = seg / np.sqrt(dist2)[:, None]
        g = np.abs(np.sum(ng[:, 0] * w0, axis=-1)) / dist2 * da
        valid &= np.isfinite(g) & (g > 0)
        lanes = rows[keep[valid]]
        out.ok[lanes] = True
        out.count[lanes] = k
        out.first[:, lanes] = x[valid, 0].T
        out.w0[:, lanes] = w0[valid].T
        out.g[lanes] = g[valid]
        out.choice[lanes] = np.prod(trans[valid], axis=1)
        out.throughput[lanes] = np.prod(trans[valid] * (eta_in[valid] / eta_out[valid]) ** 2, axis=1)

    def _newton_numpy(self, tb, tri, bary, d, lift, y, eta_in, eta_out, obj) -> np.ndarray:
        """Newton's method on every lane at once (the reference of ``manifold_kernels.newton``): steps on the
        triangles' planes, a lane converged outside its triangles re-projected (:meth:`_place`, at most
        :data:`MOVES` times) and resumed; ``tri``, ``bary`` and ``tb`` updated in place. Returns each lane's final
        residual (converged on its triangles where below TOLERANCE, else inf)."""
        m, k = bary.shape[:2]
        basis = self._basis(tb["ng"])
        c = self._residual(tb, basis, bary, d, y, eta_in, eta_out)
        err = np.abs(c).max(axis=1)
        err[~np.isfinite(err)] = np.inf
        beta = np.ones(m)
        iters = np.zeros(m, dtype=np.int64)
        moves = np.zeros(m, dtype=np.int64)
        live = np.ones(m, dtype=bool)
        done = np.zeros(m, dtype=bool)
        while True:  # rounds: steps until every live lane converged, then the re-projections
            while True:  # Newton steps of every live, unconverged lane at once
                act = np.flatnonzero(live & ~done & (err >= TOLERANCE))
                out_of_steps = act[iters[act] >= ITERATIONS]
                live[out_of_steps] = False
                act = act[iters[act] < ITERATIONS]
                if act.size == 0:
                    break
                iters[act] += 1
                sub = {key: v[act] for key, v in tb.items()}
                sb = (basis[0][act], basis[1][act])
                jac = self._jacobian(sub, sb, bary[act], d[act], y[act], eta_in[act], eta_out[act], c[act])
                det = np.linalg.det(jac)
                good = np.isfinite(det) & (np.abs(det) > 1e-300)
                live[act[~good]] = False  # singular: the lane fails
                jac[~good] = np.eye(2 * k)
                step = -np.linalg.solve(jac, c[act][..., None])[..., 0].reshape(act.size, k, 2)
                trial = bary[act] + beta[act, None, None] * step
                t_c = self._residual(sub, sb, trial, d[act], y[act], eta_in[act], eta_out[act])
                t_err = np.abs(t_c).max(axis=1)
                better = good & np.isfinite(t_err) & (t_err < err[act])
                take = act[better]
                bary[take] = trial[better]
                c[take] = t_c[better]
                err[take] = t_err[better]
                beta[take] = np.minimum(1.0, 2.0 * beta[take])
                worse = act[good & ~better]
                beta[worse] *= 0.5
                live[worse[beta[worse] < 2.0**-HALVINGS]] = False
            conv = np.flatnonzero(live & ~done)
            inside = np.all((bary[conv, :, 0] >= 0) & (bary[conv, :, 1] >= 0) & (bary[conv].sum(axis=-1) <= 1), axis=1)
            done[conv[inside]] = True
            pl = conv[~inside]
            if pl.size == 0:
                break
            moves[pl] += 1
            live[pl[moves[pl] > MOVES]] = False
            pl = pl[moves[pl] <= MOVES]
            self._replace(tb, tri, bary, obj, d, lift, pl, bary[pl], live, beta)
            basis[0][pl], basis[1][pl] = self._basis(tb["ng"][pl])
            c[pl] = self._residual({key: v[pl] for key, v in tb.items()}, (basis[0][pl], basis[1][pl]), bary[pl],
                                   d[pl], y[pl], eta_in[pl], eta_out[pl])
            err[pl] = np.abs(c[pl]).max(axis=1)
            err[pl[~np.isfinite(err[pl])]] = np.inf
        return np.where(live & done, err, np.inf)

    def _replace(self, tb, tri, bary, obj, d, lift, rows, where, live, beta) -> None:
        """Re-project the lanes ``rows`` at barycentrics ``where`` onto the surfaces (:meth:`_place`); a lane whose
        ray lands elsewhere fails. Its step size starts again at 1."""
        sub = {key: v[rows] for key, v in tb.items()}
        t_tri, t_tb, t_bary, placed = self._place(sub, tri[rows], obj[rows], where, d[rows], lift[rows])
        tri[rows] = t_tri
        bary[rows] = t_bary
        for key in tb:
            tb[key][rows] = t_tb[key]
        live[rows[~placed]] = False
        beta[rows] = 1.0

    def _newton_compiled(self, tb, tri, bary, d, lift, y, eta_in, eta_out, obj) -> np.ndarray:
        """``manifold_kernels.newton`` lane by lane, the lanes it stops outside their triangles re-projected here
        by rays (:meth:`_replace`) between its calls: the same steps as :meth:`_newton_numpy`."""
        m, k = bary.shape[:2]
        status = np.zeros(m, dtype=np.int8)
        beta, err = np.ones(m), np.zeros(m)
        iters = np.zeros(m, dtype=np.int64)
        moves = np.zeros(m, dtype=np.int64)
        live = np.ones(m, dtype=bool)
        while True:  # kernel calls, re-projections between them (a few rounds)
            normals = (tb["n0"], tb["dn1"], tb["dn2"]) if self.smooth else (tb["ng"],) * 3
            manifold_kernels.newton(tb["p0"], tb["e1"], tb["e2"], tb["ng"], *normals, self.smooth, bary, d, y,
                                    eta_in, eta_out, beta, err, iters, status, ITERATIONS, HALVINGS, TOLERANCE, STEP)
            pl = np.flatnonzero(status == manifold_kernels.PLACE)
            if pl.size == 0:
                break
            moves[pl] += 1
            status[pl[moves[pl] > MOVES]] = manifold_kernels.FAILED
            pl = pl[moves[pl] <= MOVES]
            self._replace(tb, tri, bary, obj, d, lift, pl, bary[pl], live, beta)
            status[pl] = np.where(live[pl], manifold_kernels.ACTIVE, manifold_kernels.FAILED)
        return np.where(status == manifold_kernels.CONVERGED, err, np.inf)

    def _jacobians(self, tb, bary, d, y, ny, eta_in, eta_out):
        """The constraint's central-difference Jacobians in the barycentrics (m, 2k, 2k) and in ``y``'s tangent
        coordinates (m, 2k, 2)."""
        sy, ty = self._basis(ny)
        if kernels.ACTIVE:
            m, k = bary.shape[:2]
            jac, jy = np.zeros((m, 2 * k, 2 * k)), np.zeros((m, 2 * k, 2))
            normals = (tb["n0"], tb["dn1"], tb["dn2"]) if self.smooth else (tb["ng"],) * 3
            manifold_kernels.chain_jacobians(tb["p0"], tb["e1"], tb["e2"], tb["ng"], *normals, self.smooth,
                                             np.ascontiguousarray(bary), np.ascontiguousarray(d),
                                             np.ascontiguousarray(y), np.ascontiguousarray(eta_in),
                                             np.ascontiguousarray(eta_out), np.ascontiguousarray(sy),
                                             np.ascontiguousarray(ty), STEP, jac, jy)
            return jac, jy
        basis = self._basis(tb["ng"])
        jac = self._jacobian(tb, basis, bary, d, y, eta_in, eta_out)
        h = STEP * np.linalg.norm(y - self._points(tb, bary)[:, -1], axis=-1, keepdims=True)
        jy = np.stack([(self._residual(tb, basis, bary, d, y + h * e, eta_in, eta_out)
                        - self._residual(tb, basis, bary, d, y - h * e, eta_in, eta_out)) / (2 * h)
                       for e in (sy, ty)], axis=-1)
        return jac, jy

    def _lifted(self, tri, x, toward):
        """Ray origins at chain points ``x`` (m, 3) lifted off their triangles to the side of ``toward``."""
        ng = self.ng[tri]
        side = np.where(np.sum(ng * toward, axis=-1) > 0, 1.0, -1.0)
        return x + ng * (self.offset[tri] * side)[:, None]

    def _place(self, tb, tri, obj, bary, d, lift):
        """The trial barycentrics on the chain's surfaces: in place where inside their triangles, else each
        vertex re-projected by a ray from the one before (it must land on the same object)."""
        tri, bary = tri.copy(), bary.copy()
        tb = {key: v.copy() for key, v in tb.items()}
        inside = np.all((bary[..., 0] >= 0) & (bary[..., 1] >= 0) & (bary.sum(axis=-1) <= 1), axis=1)
        placed = np.ones(tri.shape[0], dtype=bool)
        out = np.flatnonzero(~inside)
        if out.size == 0:
            return tri, tb, bary, placed
        target = self._points({key: v[out] for key, v in tb.items()}, bary[out])
        origin = d[out] + lift[out]
        for j in range(tri.shape[1]):  # loop over the chain's vertices, in order
            ray = target[:, j] - origin
            length = np.linalg.norm(ray, axis=-1)
            ray /= np.maximum(length, 1e-300)[:, None]
            hits = self.accel.intersect(_f32(origin.T), _f32(ray.T),
                                        _f32(2.0 * length), self.robust)
            prim = np.where(hits.prim >= 0, hits.prim, 0)
            good = (hits.prim >= 0) & (prim < self.p0.shape[0]) & (self.obj[prim] == obj[out, j])
            if hits.inst is not None:
                good &= hits.inst < 0
            placed[out[~good]] = False
            tri[out, j] = prim
            bary[out, j, 0] = hits.u
            bary[out, j, 1] = hits.v
            row = self._tables(prim)
            for key in tb:
                tb[key][out, j] = row[key]
            x = self._points(row, bary[out, j])
            origin = self._lifted(prim, x, ray)
        return tri, tb, bary, placed

    def _visible(self, x, tb, obj, d, lift, y, wi) -> np.ndarray:
        """Every segment of the solved chains unoccluded: each vertex the first surface after the one before,
        and nothing between the last one and ``y``."""
        m, k = x.shape[:2]
        ok = np.ones(m, dtype=bool)
        origin = d + lift
        tri_of = None
        for j in range(k):  # loop over the chain's segments
            ray = x[:, j] - origin
            length = np.linalg.norm(ray, axis=-1)
            ray /= length[:, None]
            hits = self.accel.intersect(_f32(origin.T), _f32(ray.T),
                                        _f32(length * (1.0 + 1e-3)), self.robust)
            t = np.where(hits.prim >= 0, hits.t, np.inf)
            ok &= (np.abs(t - length) <= 1e-3 * length + 1e-6) & (self.obj[np.where(hits.prim >= 0, hits.prim, 0)]
                                                                 == obj[:, j])
            tri_of = np.where(hits.prim >= 0, hits.prim, 0)
            origin = x[:, j] + tb["ng"][:, j] * (self.offset[tri_of] * np.where(
                np.sum(tb["ng"][:, j] * wi[:, j], axis=-1) > 0, -1.0, 1.0))[:, None]
        ray = y - origin
        length = np.linalg.norm(ray, axis=-1)
        ray /= length[:, None]
        blocked = self.accel.occluded(_f32(origin.T), _f32(ray.T), _f32(length * _SHORTEN), self.robust)
        return ok & ~np.asarray(blocked, dtype=bool)


def build(ctx) -> ManifoldSolver | None:
    """The frame's solver when ``RenderConfig.manifold_nee`` asks for it and the frame has glass and a sphere,
    rect or disk light (None: nothing for it to do)."""
    if not ctx.config.manifold_nee or not ctx.any_glass or "beauty" not in ctx.config.aovs:
        return None
    if ctx.coverage:  # alpha-blended surfaces pass rays by chance: a chain's visibility would be too (not modelled)
        return None
    if not any(supports(light) for light in ctx.lights.lights):
        return None
    return ManifoldSolver(ctx.accel, ctx.table, ctx.tri_material, ctx.materials.kind, ctx.materials.ior, ctx.robust)


def supports(light) -> bool:
    """Lights MNEE samples: spheres (by their cone, like NEE) and rects and disks (uniformly by area)."""
    return isinstance(light, (SphereLight, _PlanarLight))


def light_point(light, y: np.ndarray) -> np.ndarray:
    """The unit normal (3, n) at points ``y`` of ``light`` on the side it emits to (for a rect or disk: towards
    where its light goes, ``-nz``)."""
    if isinstance(light, SphereLight):
        return (y - np.asarray(light.centre, dtype=np.float64)[:, None]) / light.r
    return np.broadcast_to(-np.asarray(light.nz, dtype=np.float64)[:, None], y.shape).copy()


def area_pdf(light, d: np.ndarray, y: np.ndarray, ny: np.ndarray) -> np.ndarray:
    """The pdf in area measure with which NEE's sampling from ``d`` picks the light's point ``y`` (normal ``ny``):
    a sphere's cone pdf converted (0 where ``y`` is not on the cap ``d`` sees), a rect's or disk's
    ``1 / area``; every array (3, n) float64."""
    if not isinstance(light, SphereLight):
        return np.full(d.shape[1], 1.0 / light.area if light.area > 0 else 0.0)
    c = np.asarray(light.centre, dtype=np.float64)[:, None]
    d2c = np.sum((c - d) ** 2, axis=0)
    v = d - y
    dist2 = np.maximum(np.sum(v * v, axis=0), 1e-300)
    cos_y = np.sum(ny * v, axis=0) / np.sqrt(dist2)
    outside = d2c > light.r * light.r
    pdf = light._pdf_from(np.where(outside, d2c, 1.0))
    return np.where(outside & (cos_y > 0), pdf * cos_y / dist2, 0.0)


def ray_point(light, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Where rays (``o``, unit ``d``: (3, n) float64) that cross ``light`` meet it (the near side of a sphere)."""
    if isinstance(light, SphereLight):
        c = np.asarray(light.centre, dtype=np.float64)[:, None]
        oc = o - c
        b = np.sum(oc * d, axis=0)
        disc = b * b - (np.sum(oc * oc, axis=0) - light.r * light.r)
        return o + d * (-b - np.sqrt(np.maximum(disc, 0.0)))
    nz = np.asarray(light.nz, dtype=np.float64)[:, None]
    t = (light.plane - np.sum(o * nz, axis=0)) / np.sum(d * nz, axis=0)
    return o + d * t
