"""Compiled parts of the caustic light paths' MIS (numba, through ``jit._jit``).

The reference is the numpy code of :mod:`semantics_cli.render.caustics`
(``CausticPaths.start_ratio``); :func:`start_ratios` computes the same
ratio per camera path in one float64 loop (the projection onto the film, the
filter's density there, the camera's Jacobian, the cosines), where numpy
makes a dozen whole-array temporaries; its body, :func:`_start_ratio`, is
what the fused bounce (``fused_kernels``) calls per path. Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.jit import _jit


@_jit(inline=True)
def _cell_pdf(pdf_grid, o, radius):
    """``CausticPaths._gauss_pdf`` of one offset ``o`` (float64) from the grid as ``caustics.pdf_table`` holds it:
    -1 outside (-radius, radius)."""
    block, start, knots, shift = pdf_grid
    cells = start[start.shape[0] - 1]
    cell = np.floor((o + radius) * (cells / (2.0 * radius)))
    if cell >= 0.0 and cell < cells:
        c = np.int64(cell)
        k = np.int64(block[c >> shift])
        if c >= start[k + 1]:  # the block crosses into the next knot before this cell
            k += 1
        return knots[k]
    return -1.0


@_jit(inline=True)
def _start_ratio(px, py, pz, gx, gy, gz, wx, wy, wz, prev_pdf, pixel, cam, w_px, h_px, gaussian, pdf_grid, radius):
    """:func:`start_ratios` of one camera path (float32 point, normal, next direction, pdf; its frame pixel)."""
    vx = cam[0] - np.float64(px)
    vy = cam[1] - np.float64(py)
    vz = cam[2] - np.float64(pz)
    dist = np.sqrt(vx * vx + vy * vy + vz * vz)
    if not dist > 0.0:
        return 0.0
    cx = -(cam[3] * vx + cam[4] * vy + cam[5] * vz)
    cy = -(cam[6] * vx + cam[7] * vy + cam[8] * vz)
    z = cam[9] * vx + cam[10] * vy + cam[11] * vz
    if not (z > cam[17] and z < cam[18]):  # near < z < far
        return 0.0
    q = 1.0
    if gaussian:
        fx = cx / z * cam[12]
        fy = cy / z * cam[12]
        fpx = ((fx - cam[15]) / (0.5 * cam[13]) + 1.0) * (0.5 * w_px)
        fpy = (1.0 - (fy - cam[16]) / (0.5 * cam[14])) * (0.5 * h_px)
        y = pixel // w_px
        x = pixel - y * w_px
        for o in (fpx - x - 0.5, fpy - y - 0.5):  # the separable pdf's two factors
            pdf = _cell_pdf(pdf_grid, o, radius)
            if pdf < 0.0:  # outside the grid
                q = 0.0
                break
            q *= pdf
    cos_view = z / dist
    jac = cam[19] / (cos_view * cos_view * cos_view)
    cos_cam = abs(np.float64(gx) * vx + np.float64(gy) * vy + np.float64(gz) * vz) / dist
    den = q * jac * cos_cam / (dist * dist) * np.float64(prev_pdf)
    if den > 0.0:
        cos_i = abs(np.float64(gx) * np.float64(wx) + np.float64(gy) * np.float64(wy) + np.float64(gz) * np.float64(wz))
        return cos_i / den
    return 0.0


@_jit
def start_ratios(p, ng, wi, prev_pdf, pixel, cam, width, gaussian, pdf_grid, radius):
    """``CausticPaths.start_ratio`` of (3, n) float32 ``p``, ``ng``, ``wi``, (n,) ``prev_pdf`` and ``pixel``.

    ``cam`` (20,) float64: eye (3), ex (3), ey (3), ez (3), focal, hap, vap, hoff, voff, near, far, jacobian0
    (``CausticPaths.camera_row``); ``width`` (2,) int64: the image's width and height in pixels; ``gaussian``: the filter's density is its
    pdf (``CausticPaths.pdf_table``: the grid over (-radius, radius) as each cell's knot and the knots' pdfs)
    rather than 1.
    """
    n = p.shape[1]
    out = np.zeros(n)
    for i in range(n):
        out[i] = _start_ratio(p[0, i], p[1, i], p[2, i], ng[0, i], ng[1, i], ng[2, i], wi[0, i], wi[1, i], wi[2, i],
                              prev_pdf[i], pixel[i], cam, width[0], width[1], gaussian, pdf_grid, radius)
    return out
