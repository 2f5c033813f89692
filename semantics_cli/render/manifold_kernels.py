"""Compiled Newton steps and Jacobians of manifold NEE's chains (``manifold.ManifoldSolver``), lane by lane.

The numpy solve (``ManifoldSolver._newton_numpy``, the tested reference) evaluates the constraint for every
lane of a chain length at once, 2k + 1 times per Newton step: at a few thousand lanes that is numpy's per-call
overhead many times over. Here one lane runs its steps to the end in compiled code, with the same residual
(the tangential generalised half vector about the interpolated shading normal, in the triangle's fixed basis),
the same forward-difference Jacobian, Gaussian elimination with partial pivoting for the step, and the same
step control (a step that does not lower the residual is halved; ``halvings`` in a row give up). A step that
would leave a vertex's triangle stops the lane with its trial barycentrics (status :data:`PLACE`): the caller
re-projects them by rays (Embree, ``ManifoldSolver._place``) and resumes. :func:`chain_jacobians` gives the
central-difference Jacobians the generalised geometry term needs.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.jit import _jit

#: Lane states of :func:`newton`.
ACTIVE, CONVERGED, FAILED, PLACE = 0, 1, 2, 3


@_jit(inline=True)
def _residual(p0, e1, e2, ng, n0, dn1, dn2, smooth, i, k, b, d, y, ein, eout, x, c):
    """Constraint ``c`` (2k,) of lane ``i`` at barycentrics ``b`` (k, 2) (``x`` (k, 3) scratch)."""
    for j in range(k):  # the chain's points
        for a in range(3):  # coordinates
            x[j, a] = p0[i, j, a] + e1[i, j, a] * b[j, 0] + e2[i, j, a] * b[j, 1]
    for j in range(k):  # the chain's vertices
        wi0 = (d[i, 0] if j == 0 else x[j - 1, 0]) - x[j, 0]
        wi1 = (d[i, 1] if j == 0 else x[j - 1, 1]) - x[j, 1]
        wi2 = (d[i, 2] if j == 0 else x[j - 1, 2]) - x[j, 2]
        wo0 = (y[i, 0] if j == k - 1 else x[j + 1, 0]) - x[j, 0]
        wo1 = (y[i, 1] if j == k - 1 else x[j + 1, 1]) - x[j, 1]
        wo2 = (y[i, 2] if j == k - 1 else x[j + 1, 2]) - x[j, 2]
        li = np.sqrt(wi0 * wi0 + wi1 * wi1 + wi2 * wi2)
        lo = np.sqrt(wo0 * wo0 + wo1 * wo1 + wo2 * wo2)
        h0 = ein[i, j] * wi0 / li + eout[i, j] * wo0 / lo
        h1 = ein[i, j] * wi1 / li + eout[i, j] * wo1 / lo
        h2 = ein[i, j] * wi2 / li + eout[i, j] * wo2 / lo
        g0, g1, g2 = ng[i, j, 0], ng[i, j, 1], ng[i, j, 2]
        if smooth:
            s0 = n0[i, j, 0] + dn1[i, j, 0] * b[j, 0] + dn2[i, j, 0] * b[j, 1]
            s1 = n0[i, j, 1] + dn1[i, j, 1] * b[j, 0] + dn2[i, j, 1] * b[j, 1]
            s2 = n0[i, j, 2] + dn1[i, j, 2] * b[j, 0] + dn2[i, j, 2] * b[j, 1]
            ln = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
            if ln > 1e-12:
                s0, s1, s2 = s0 / ln, s1 / ln, s2 / ln
            else:
                s0, s1, s2 = g0, g1, g2
        else:
            s0, s1, s2 = g0, g1, g2
        hn = h0 * s0 + h1 * s1 + h2 * s2
        r0, r1, r2 = h0 - hn * s0, h1 - hn * s1, h2 - hn * s2
        # the basis of the geometric normal (ManifoldSolver._basis)
        if abs(g0) < 0.9:
            q0, q1, q2 = 0.0, -g2, g1  # cross((1, 0, 0), n)
        else:
            q0, q1, q2 = g2, 0.0, -g0  # cross((0, 1, 0), n)
        lq = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        q0, q1, q2 = q0 / lq, q1 / lq, q2 / lq
        t0, t1, t2 = g1 * q2 - g2 * q1, g2 * q0 - g0 * q2, g0 * q1 - g1 * q0
        c[2 * j] = r0 * q0 + r1 * q1 + r2 * q2
        c[2 * j + 1] = r0 * t0 + r1 * t1 + r2 * t2


@_jit(inline=True)
def _largest(c):
    e = 0.0
    for v in c:  # components
        a = abs(v)
        if a != a:  # NaN: a degenerate trial
            return np.inf
        if a > e:
            e = a
    return e


@_jit(inline=True)
def _step(jac, c, delta) -> bool:
    """``delta = -jac^-1 c`` by Gaussian elimination with partial pivoting (``jac`` overwritten); False if
    singular."""
    n = c.shape[0]
    for r in range(n):  # right-hand side
        delta[r] = -c[r]
    for col in range(n):  # elimination
        piv = col
        for r in range(col + 1, n):  # pivot search
            if abs(jac[r, col]) > abs(jac[piv, col]):
                piv = r
        if not abs(jac[piv, col]) > 1e-300:
            return False
        if piv != col:
            for q in range(n):  # swap rows
                jac[col, q], jac[piv, q] = jac[piv, q], jac[col, q]
            delta[col], delta[piv] = delta[piv], delta[col]
        for r in range(col + 1, n):  # eliminate below
            f = jac[r, col] / jac[col, col]
            for q in range(col, n):  # the row
                jac[r, q] -= f * jac[col, q]
            delta[r] -= f * delta[col]
    for col in range(n - 1, -1, -1):  # back substitution
        acc = delta[col]
        for q in range(col + 1, n):  # solved terms
            acc -= jac[col, q] * delta[q]
        delta[col] = acc / jac[col, col]
    return True


@_jit
def newton(p0, e1, e2, ng, n0, dn1, dn2, smooth, bary, d, y, ein, eout, beta, err, iters, status,
           max_iter, halvings, tol, step):
    """Newton steps of every lane whose ``status`` is :data:`ACTIVE` (m lanes, chains of k = ``bary.shape[1]``
    vertices; tables (m, k, 3), ``bary`` (m, k, 2) updated in place, ``beta``, ``err``, ``iters`` per lane in and
    out); the steps stay on the triangles' planes (barycentrics past their edges included), and a lane ends
    :data:`CONVERGED` (``err < tol`` inside its triangles), :data:`PLACE` (converged outside some: the caller
    re-projects it onto the surfaces and resumes it) or :data:`FAILED`."""
    m, k = bary.shape[0], bary.shape[1]
    n = 2 * k
    c = np.zeros(n)
    ct = np.zeros(n)
    jac = np.zeros((n, n))
    delta = np.zeros(n)
    b = np.zeros((k, 2))
    bp = np.zeros((k, 2))
    x = np.zeros((k, 3))
    floor = 2.0 ** -halvings
    for i in range(m):  # lanes
        if status[i] != ACTIVE:
            continue
        for j in range(k):  # vertices
            b[j, 0], b[j, 1] = bary[i, j, 0], bary[i, j, 1]
        _residual(p0, e1, e2, ng, n0, dn1, dn2, smooth, i, k, b, d, y, ein, eout, x, c)
        e = _largest(c)
        while True:  # Newton steps
            if e < tol:
                inside = True
                for j in range(k):  # converged on the triangles themselves?
                    if not (b[j, 0] >= 0.0 and b[j, 1] >= 0.0 and b[j, 0] + b[j, 1] <= 1.0):
                        inside = False
                status[i] = CONVERGED if inside else PLACE  # else the caller re-projects it
                break
            if iters[i] >= max_iter:
                status[i] = FAILED
                break
            iters[i] += 1
            for col in range(n):  # forward differences
                for j in range(k):  # vertices
                    bp[j, 0], bp[j, 1] = b[j, 0], b[j, 1]
                bp[col // 2, col % 2] += step
                _residual(p0, e1, e2, ng, n0, dn1, dn2, smooth, i, k, bp, d, y, ein, eout, x, ct)
                for r in range(n):  # rows
                    jac[r, col] = (ct[r] - c[r]) / step
            if not _step(jac, c, delta):
                status[i] = FAILED
                break
            for j in range(k):  # the trial point, on the triangles' planes
                bp[j, 0] = b[j, 0] + beta[i] * delta[2 * j]
                bp[j, 1] = b[j, 1] + beta[i] * delta[2 * j + 1]
            _residual(p0, e1, e2, ng, n0, dn1, dn2, smooth, i, k, bp, d, y, ein, eout, x, ct)
            et = _largest(ct)
            if et < e:
                for j in range(k):  # accept
                    b[j, 0], b[j, 1] = bp[j, 0], bp[j, 1]
                for r in range(n):  # its residual
                    c[r] = ct[r]
                e = et
                beta[i] = min(1.0, 2.0 * beta[i])
            else:
                beta[i] *= 0.5
                if beta[i] < floor:
                    status[i] = FAILED
                    break
        for j in range(k):  # write back
            bary[i, j, 0], bary[i, j, 1] = b[j, 0], b[j, 1]
        err[i] = e


@_jit
def chain_jacobians(p0, e1, e2, ng, n0, dn1, dn2, smooth, bary, d, y, ein, eout, sy, ty, step, jac, jy):
    """Central-difference Jacobians of the constraint in the barycentrics (``jac`` (m, 2k, 2k)) and in ``y``'s
    tangent coordinates along ``sy``, ``ty`` (m, 3) (``jy`` (m, 2k, 2), step ``step * |y - x_k|``)."""
    m, k = bary.shape[0], bary.shape[1]
    n = 2 * k
    hi = np.zeros(n)
    lo = np.zeros(n)
    b = np.zeros((k, 2))
    x = np.zeros((k, 3))
    yy = np.zeros((m, 3))
    for i in range(m):  # lanes
        for col in range(n):  # barycentric columns
            for j in range(k):  # vertices
                b[j, 0], b[j, 1] = bary[i, j, 0], bary[i, j, 1]
            b[col // 2, col % 2] += step
            _residual(p0, e1, e2, ng, n0, dn1, dn2, smooth, i, k, b, d, y, ein, eout, x, hi)
            b[col // 2, col % 2] -= 2.0 * step
            _residual(p0, e1, e2, ng, n0, dn1, dn2, smooth, i, k, b, d, y, ein, eout, x, lo)
            for r in range(n):  # rows
                jac[i, r, col] = (hi[r] - lo[r]) / (2.0 * step)
        for j in range(k):  # vertices
            b[j, 0], b[j, 1] = bary[i, j, 0], bary[i, j, 1]
        # the last point, for the step along y's tangent plane
        xl = np.zeros(3)
        for a in range(3):  # coordinates
            xl[a] = p0[i, k - 1, a] + e1[i, k - 1, a] * b[k - 1, 0] + e2[i, k - 1, a] * b[k - 1, 1]
        h = step * np.sqrt((y[i, 0] - xl[0]) ** 2 + (y[i, 1] - xl[1]) ** 2 + (y[i, 2] - xl[2]) ** 2)
        for col in range(2):  # y's tangent directions
            for sign in range(2):  # +h, -h
                for a in range(3):  # coordinates
                    e = sy[i, a] if col == 0 else ty[i, a]
                    yy[i, a] = y[i, a] + (h if sign == 0 else -h) * e
                _residual(p0, e1, e2, ng, n0, dn1, dn2, smooth, i, k, b, d, yy, ein, eout, x,
                          hi if sign == 0 else lo)
            for r in range(n):  # rows
                jy[i, r, col] = (hi[r] - lo[r]) / (2.0 * h)
