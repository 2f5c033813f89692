"""Reference accelerator in plain numpy: brute-force Moller-Trumbore in float64.

Same class name, attributes and methods as ``accel_embree.Accelerator`` (the
trimesh ``ray_triangle`` / ``ray_pyembree`` pairing) so tests can run both and
compare. It tests every ray against every triangle, in chunks that keep the
(rays x triangles) temporaries under ``_CHUNK_ELEMENTS``: meant for small test
meshes, not for rendering. Like Embree it uses ``tnear = 0``.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model.scene import FrameScene, flatten_instances
from semantics_cli.render.rays import HitBatch
from semantics_cli.render.surface import SurfaceTable

_CHUNK_ELEMENTS = 1 << 22


class Accelerator:
    """Brute-force closest-hit and occlusion queries (float64).

    Parameters
    ----------
    frame : FrameScene, optional
        Frame to build for (same as calling :meth:`update`).
    """

    backend = "numpy"

    def __init__(self, frame: FrameScene | None = None) -> None:
        self.static_builds = 0
        self.dynamic_builds = 0
        self.expect_still_rays = False  # a hint the brute force has no use for
        self.notes: list[str] = []
        self.frame: FrameScene | None = None
        self.surfaces: SurfaceTable | None = None
        if frame is not None:
            self.update(frame)

    def update(self, frame: FrameScene) -> None:
        """Use ``frame``'s triangles (no acceleration structure to build; instanced copies flattened)."""
        if frame is self.frame:
            return
        flat = flatten_instances(frame)
        self.surfaces = SurfaceTable.from_frame(flat)
        tris = np.asarray(flat.triangles, dtype=np.int64).reshape(-1, 3)
        pts = np.asarray(flat.vertices, dtype=np.float64)[tris]  # (t, 3, 3) float64
        self._p0 = pts[:, 0]
        self._e1 = pts[:, 1] - pts[:, 0]
        self._e2 = pts[:, 2] - pts[:, 0]
        self.frame = frame
        self.static_builds += 1

    def _closest(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray) -> tuple[np.ndarray, ...]:
        table = self.surfaces
        if table is None:
            raise RenderError("accelerator used before update(frame)")
        n = origins.shape[1]
        m = table.num_triangles
        best_t = np.full(n, np.inf)
        best_prim = np.full(n, -1, dtype=np.int64)
        best_u = np.zeros(n)
        best_v = np.zeros(n)
        if m == 0 or n == 0:
            return best_t, best_prim, best_u, best_v
        p0, e1, e2 = self._p0, self._e1, self._e2
        d_all = np.asarray(directions, dtype=np.float64).T
        o_all = np.asarray(origins, dtype=np.float64).T
        step = max(1, _CHUNK_ELEMENTS // m)
        for start in range(0, n, step):
            sl = slice(start, min(n, start + step))
            o = o_all[sl][:, None, :]
            d = d_all[sl][:, None, :]
            pvec = np.cross(d, e2[None])
            det = np.einsum("rtk,tk->rt", pvec, e1)
            ok = np.abs(det) > 1e-300
            inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
            tvec = o - p0[None]
            u = np.einsum("rtk,rtk->rt", tvec, pvec) * inv
            qvec = np.cross(tvec, e1[None])
            v = np.einsum("rtk,rtk->rt", d, qvec) * inv
            t = np.einsum("rtk,tk->rt", qvec, e2) * inv
            valid = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= tmax[sl][:, None])
            t = np.where(valid, t, np.inf)
            j = np.argmin(t, axis=1)
            rows = np.arange(t.shape[0])
            tj = t[rows, j]
            hit = np.isfinite(tj)
            best_t[sl] = tj
            best_prim[sl] = np.where(hit, j, -1)
            best_u[sl] = np.where(hit, u[rows, j], 0.0)
            best_v[sl] = np.where(hit, v[rows, j], 0.0)
        return best_t, best_prim, best_u, best_v

    def intersect(
        self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float, robust: bool = True
    ) -> HitBatch:
        """Closest hits; same contract as ``accel_embree.Accelerator.intersect``.

        Parameters
        ----------
        origins : (3, n) float64
        directions : (3, n) float32
        tmax : (n,) float64 or float
        robust : bool
            Ignored (this reference has a single traversal).

        Returns
        -------
        HitBatch
        """
        n = origins.shape[1]
        tm = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))
        t, prim, u, v = self._closest(origins, directions, tm)
        table = self.surfaces
        return HitBatch(
            t.astype(np.float32),
            prim,
            np.take(table.tri_object, prim),
            u.astype(np.float32),
            v.astype(np.float32),
            np.take(table.ng, prim, axis=1),
        )

    def occluded(
        self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float, robust: bool = True
    ) -> np.ndarray:
        """(n,) bool: anything within ``[0, tmax]`` along rays ``origins`` (3, n), ``directions`` (3, n)."""
        n = origins.shape[1]
        tm = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))
        return self._closest(origins, directions, tm)[1] >= 0
