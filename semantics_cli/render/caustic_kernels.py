"""Compiled parts of the caustic light paths' MIS (numba, through ``jit._jit``).

The reference is the numpy code of :mod:`semantics_cli.render.caustics`
(``CausticPaths.start_ratio``); :func:`start_ratios` computes the same
ratio per camera path in one float64 loop (the projection onto the film, the
filter's density there, the camera's Jacobian, the cosines), where numpy
makes a dozen whole-array temporaries. Nothing here imports numba itself.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render.jit import _jit


@_jit
def start_ratios(p, ng, wi, prev_pdf, pixel, cam, width, gaussian, pdf_grid, radius):
    """``CausticPaths.start_ratio`` of (3, n) float32 ``p``, ``ng``, ``wi``, (n,) ``prev_pdf`` and ``pixel``.

    ``cam`` (20,) float64: eye (3), ex (3), ey (3), ez (3), focal, hap, vap, hoff, voff, near, far, jacobian0
    (``CausticPaths.camera_row``); ``width`` (2,) int64: the image's width and height in pixels; ``gaussian``: the filter's density is its
    pdf (``CausticPaths.pdf_grid`` over (-radius, radius)) rather than 1.
    """
    n = p.shape[1]
    out = np.zeros(n)
    w_px = width[0]
    h_px = width[1]
    cells = pdf_grid.shape[0]
    scale = cells / (2.0 * radius)
    for i in range(n):
        vx = cam[0] - np.float64(p[0, i])
        vy = cam[1] - np.float64(p[1, i])
        vz = cam[2] - np.float64(p[2, i])
        dist = np.sqrt(vx * vx + vy * vy + vz * vz)
        if not dist > 0.0:
            continue
        cx = -(cam[3] * vx + cam[4] * vy + cam[5] * vz)
        cy = -(cam[6] * vx + cam[7] * vy + cam[8] * vz)
        z = cam[9] * vx + cam[10] * vy + cam[11] * vz
        if not (z > cam[17] and z < cam[18]):  # near < z < far
            continue
        q = 1.0
        if gaussian:
            fx = cx / z * cam[12]
            fy = cy / z * cam[12]
            px = ((fx - cam[15]) / (0.5 * cam[13]) + 1.0) * (0.5 * w_px)
            py = (1.0 - (fy - cam[16]) / (0.5 * cam[14])) * (0.5 * h_px)
            y = pixel[i] // w_px
            x = pixel[i] - y * w_px
            for o in (px - x - 0.5, py - y - 0.5):  # the separable pdf's two factors
                cell = np.floor((o + radius) * scale)
                if not (cell >= 0.0 and cell < cells):
                    q = 0.0
                    break
                q *= pdf_grid[int(cell)]
        cos_view = z / dist
        jac = cam[19] / (cos_view * cos_view * cos_view)
        cos_cam = abs(np.float64(ng[0, i]) * vx + np.float64(ng[1, i]) * vy + np.float64(ng[2, i]) * vz) / dist
        den = q * jac * cos_cam / (dist * dist) * np.float64(prev_pdf[i])
        if den > 0.0:
            cos_i = abs(np.float64(ng[0, i]) * np.float64(wi[0, i]) + np.float64(ng[1, i]) * np.float64(wi[1, i])
                        + np.float64(ng[2, i]) * np.float64(wi[2, i]))
            out[i] = cos_i / den
    return out
