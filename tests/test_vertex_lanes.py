"""A group's opaque vertices in lanes (``render/vertex_lanes``) against the per-vertex code, bit for bit.

The references are the compiled wavefront's own kernels, run vertex by vertex:
``bsdf_kernels.scatter_opaque`` (the BSDF sampling stage: direction, throughput,
pdf, alive) and ``light_kernels._shading_frame`` + ``_nee_contribution`` (the
NEE stage's per-vertex evaluation), on random vertices that mix diffuse and
glossy ones (rough and nearly smooth, grazing, below the horizon, delta lights
without MIS). The lanes must give the same floats, and the loop must be
vectorised (packed square roots in its machine code: the point of the lanes; twelve output rows of a 2-D
array were more aliasing checks than LLVM's vectoriser makes, so the buffers are flat).
"""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.render import kernels

pytestmark = pytest.mark.skipif(not kernels.COMPILED, reason="needs numba (the compiled kernels)")

if kernels.COMPILED:
    import numba

    from semantics_cli.render import vertex_lanes as vl
    from semantics_cli.render.jit import _jit
    from semantics_cli.render.light_kernels import _nee_contribution, _shading_frame

    @_jit
    def _nee_reference(glossy, n_, l_, g_, d_, b_, le_, pl_, inv_sel_, mats, diffuse, f0, alpha):
        """Per vertex, the NEE stage's evaluation: (contribution x3, shadow ray traced) as (4, n)."""
        n = n_.shape[1]
        ref = np.zeros((4, n), dtype=np.float32)
        for k in range(n):
            frame, lobes = _shading_frame(glossy[k], n_[0, k], n_[1, k], n_[2, k], d_[0, k], d_[1, k], d_[2, k],
                                          mats[k], diffuse, f0, alpha)
            c0, c1, c2, ok = _nee_contribution(glossy[k], frame, lobes, n_[0, k], n_[1, k], n_[2, k], g_[0, k],
                                               g_[1, k], g_[2, k], b_[0, k], b_[1, k], b_[2, k], l_[0, k], l_[1, k],
                                               l_[2, k], le_[0, k], le_[1, k], le_[2, k], pl_[k], inv_sel_[k])
            ref[0, k], ref[1, k], ref[2, k], ref[3, k] = c0, c1, c2, np.float32(1.0 if ok else 0.0)
        return ref

    # the lanes' loop compiled here (the render's copy may come from the on-disk cache), so its code can be read
    _lanes_only = numba.njit(nogil=True, error_model="numpy", cache=False)(vl.opaque_lanes.py_func)


def _unit(rng, shape):
    v = rng.normal(size=shape)
    return (v / np.linalg.norm(v, axis=0)).astype(np.float32)


def test_opaque_lanes_are_the_per_vertex_nee_and_bsdf_sampling_bit_for_bit_and_vectorised():
    rng = np.random.default_rng(11)
    n = 4096
    nrm = _unit(rng, (3, n))
    geo = _unit(rng, (3, n))
    geo = np.where((geo * nrm).sum(axis=0) < 0, -geo, geo).astype(np.float32)
    geo[:, :64] = nrm[:, :64]  # flat shading among the bent normals
    view = _unit(rng, (3, n))
    view = np.where((view * nrm).sum(axis=0) > 0, -view, view).astype(np.float32)  # rays arriving from above
    view[:, 64:96] = -view[:, 64:96]  # and some from below the shading normal (killed: woz <= 0)
    light = _unit(rng, (3, n))
    light = np.where((light * geo).sum(axis=0) < 0, -light, light).astype(np.float32)
    light[:, :8] = nrm[:, :8]  # straight up, and grazing ones among the random
    m = 8
    diffuse = rng.uniform(0, 1, (3, m)).astype(np.float32)
    f0 = rng.uniform(0.02, 1, (3, m)).astype(np.float32)
    alpha = np.array([0.001, 0.01, 0.05, 0.2, 0.5, 0.9, 1.0, 0.3], dtype=np.float32)
    mats = rng.integers(0, m, n).astype(np.int64)
    glossy = rng.uniform(size=n) < 0.7
    b = rng.uniform(0, 2, (3, n)).astype(np.float32)
    le = rng.uniform(0, 50, (3, n)).astype(np.float32)
    pl = np.where(rng.uniform(size=n) < 0.2, 0.0, rng.uniform(0.01, 30, n)).astype(np.float32)  # delta lights: 0
    inv_sel = rng.uniform(1, 4, n).astype(np.float32)
    u = rng.uniform(0, 1, (3, n)).astype(np.float32)
    u[:2, :16] = np.float32(0.0)  # the disk's centre, and its rim
    u[0, 16:32] = np.float32(1.0) - np.float32(2.0 ** -24)

    q = np.zeros((vl.V_ROWS, n), dtype=np.float32)
    q[vl.V_N:vl.V_N + 3] = nrm
    q[vl.V_D:vl.V_D + 3] = view
    q[vl.V_G:vl.V_G + 3] = geo
    q[vl.V_DIF:vl.V_DIF + 3] = diffuse[:, mats]
    q[vl.V_F0:vl.V_F0 + 3] = np.where(glossy, f0[:, mats], 0)
    q[vl.V_ALPHA] = np.where(glossy, alpha[mats], 0)
    q[vl.V_GLOSSY] = glossy
    q[vl.V_L:vl.V_L + 3] = light
    q[vl.V_LE:vl.V_LE + 3] = le
    q[vl.V_PL] = pl
    q[vl.V_INV_SEL] = inv_sel
    q[vl.V_B:vl.V_B + 3] = b
    q[vl.V_U:vl.V_U + 2] = u[:2]
    q[vl.V_LOBE] = u[2]
    out = np.zeros((vl.O_ROWS, n), dtype=np.float32)
    for c in range(0, n, vl.LANES):  # a group's lanes at a time, in the flat buffers the bounce fills
        flat_q = np.ascontiguousarray(q[:, c:c + vl.LANES]).ravel()
        flat_out = np.zeros(vl.O_ROWS * vl.LANES, dtype=np.float32)
        vl.disk_angles(flat_q, vl.LANES)
        vl.opaque_lanes(flat_q, flat_out, vl.LANES)
        out[:, c:c + vl.LANES] = flat_out.reshape(vl.O_ROWS, vl.LANES)

    # NEE: the same contributions where a shadow ray is traced, the same decision everywhere
    ref = _nee_reference(glossy, nrm, light, geo, view, b, le, pl, inv_sel, mats, diffuse, f0, alpha)
    np.testing.assert_array_equal(out[vl.O_OK], ref[3])
    ok = ref[3] > 0
    assert 0.3 * n < ok.sum() < n
    np.testing.assert_array_equal(out[vl.O_C:vl.O_C + 3, ok], ref[:3, ok])

    # BSDF sampling: the wavefront's stage on each kind's vertices
    alive = np.zeros(n, dtype=bool)
    beta = np.zeros((3, n), dtype=np.float32)
    pdf = np.zeros(n, dtype=np.float32)
    dirs = np.zeros((3, n), dtype=np.float32)
    for kind in (True, False):
        s = np.flatnonzero(glossy == kind)
        b_s, p_s = b[:, s].copy(), np.zeros(s.size, np.float32)
        d_s, good = kernels.scatter_opaque(kind, nrm[:, s].copy(), geo[:, s].copy(), view[:, s].copy(), mats[s],
                                           diffuse, f0, alpha, u[2, s].copy(), u[0, s].copy(), u[1, s].copy(),
                                           b_s, p_s, np.zeros((3, s.size), np.float32), False)
        alive[s], beta[:, s], pdf[s], dirs[:, s] = good, b_s, p_s, d_s
    np.testing.assert_array_equal(out[vl.O_ALIVE] > 0, alive)
    assert 0.5 * n < alive.sum() < n
    mask = np.where(alive, np.float32(1), np.float32(0))
    np.testing.assert_array_equal(b * out[vl.O_WT:vl.O_WT + 3] * mask, beta)
    np.testing.assert_array_equal(out[vl.O_PDF], pdf)
    np.testing.assert_array_equal(out[vl.O_W:vl.O_W + 3], dirs)

    _lanes_only(np.zeros(vl.V_ROWS * vl.LANES, np.float32), np.zeros(vl.O_ROWS * vl.LANES, np.float32), 16)
    asm = "\n".join(_lanes_only.inspect_asm().values())
    assert "sqrtps" in asm  # vsqrtps (AVX) / sqrtps (SSE): lanes evaluated together
