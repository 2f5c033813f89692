"""Embree accelerator: the only module that imports ``embreex``.

The dtype boundary is here and only here: origins, directions and ray
extents are copied to ``_EMBREE_DTYPE`` (float32, writable, C-contiguous)
right before ``EmbreeScene.run``, and embreex's string-keyed result is turned
into a :class:`~semantics_cli.render.rays.HitBatch` at once. Embree's
``tnear`` is fixed at 0, so callers pass origins already offset off surfaces
(see ``surface.py``). A miss has geomID -1 and leaves ``tfar`` at the value
passed in (1e37 by default); we report ``prim = -1`` and ``t = inf``.

Static and dynamic geometry live in two Embree scenes. The static scene is
built once and reused by every frame whose static triangles are bit-identical
to the ones it was built from (checked exactly, so a wrong ``dynamic`` flag
costs a rebuild, never a wrong image); only the dynamic scene is rebuilt per
frame. Closest hits are merged by tracing the dynamic scene with ``tfar``
clipped to the static hit; a ray is occluded if either scene occludes it.
"""

from __future__ import annotations

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from semantics_cli.errors import RenderError
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import kernels
from semantics_cli.render.rays import HitBatch
from semantics_cli.render.surface import SurfaceTable

_EMBREE_DTYPE = np.float32
#: Largest ray extent handed to Embree (embreex's own "no limit").
_EMBREE_FAR = 1e37


def _as_embree(a: np.ndarray) -> np.ndarray:
    """Writable C-contiguous float32 copy (or view) of ``a``."""
    out = np.ascontiguousarray(a, dtype=_EMBREE_DTYPE)
    if not out.flags.writeable:
        out = out.copy()
    return out


def _rows(a: np.ndarray) -> np.ndarray:
    """(3, n) structure-of-arrays vectors -> the (n, 3) float32 rows embreex reads."""
    return _as_embree(np.asarray(a).T)


def _extent(tmax: np.ndarray | float, n: int) -> np.ndarray:
    t = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))
    return np.minimum(t, _EMBREE_FAR).astype(_EMBREE_DTYPE)


class _EmbreePart:
    """One committed Embree scene holding a subset of the frame's triangles."""

    def __init__(self, soup: np.ndarray, global_index: np.ndarray) -> None:
        self.soup = soup  # (m, 3, 3) float32, kept for the exact reuse check
        self.scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self.scene, soup)
        # sentinel: primID -1 (miss) maps to -1
        self.global_index = np.append(global_index.astype(np.int64), -1)
        self.objects: np.ndarray | None = None  # (m + 1,) int32 object of each triangle, -1 sentinel (update)
        # commit now (the BVH is built on the first run), so concurrent queries never race the build
        probe = np.zeros((1, 3), dtype=_EMBREE_DTYPE)
        self.scene.run(probe, probe + np.float32(1.0), dists=np.zeros(1, _EMBREE_DTYPE))

    def intersect(self, o: np.ndarray, d: np.ndarray, tfar: np.ndarray) -> dict:
        return self.scene.run(o, d, dists=tfar, output=1)

    def occluded(self, o: np.ndarray, d: np.ndarray, tfar: np.ndarray) -> np.ndarray:
        return self.scene.run(o, d, dists=tfar, query="OCCLUDED") != -1


class Accelerator:
    """Closest-hit and occlusion queries over a frame's triangles with Embree.

    Parameters
    ----------
    frame : FrameScene, optional
        Frame to build for (same as calling :meth:`update`).

    Attributes
    ----------
    static_builds, dynamic_builds : int
        How many times each Embree scene was (re)built: the static one only
        when the static triangles change.
    surfaces : SurfaceTable
        The current frame's per-triangle table.
    frame : FrameScene
        The frame last passed to :meth:`update`.
    """

    backend = "embree"

    def __init__(self, frame: FrameScene | None = None) -> None:
        self.static_builds = 0
        self.dynamic_builds = 0
        self._static: _EmbreePart | None = None
        self._dynamic: _EmbreePart | None = None
        self.frame: FrameScene | None = None
        self.surfaces: SurfaceTable | None = None
        if frame is not None:
            self.update(frame)

    # ------------------------------------------------------------------ building
    def update(self, frame: FrameScene) -> None:
        """Prepare for ``frame``: reuse the static Embree scene if its triangles are unchanged.

        Parameters
        ----------
        frame : FrameScene
            ``frame.dynamic`` (k,) bool selects the objects rebuilt every frame;
            None means every object is static. Passing the same frame object
            again is a no-op (frames are not modified once rendered).
        """
        if frame is self.frame:
            return
        tris = np.asarray(frame.triangles, dtype=np.int64).reshape(-1, 3)
        tri_object = np.asarray(frame.tri_object, dtype=np.int64)
        if tri_object.shape[0] != tris.shape[0]:
            raise RenderError(f"frame has {tris.shape[0]} triangles but {tri_object.shape[0]} tri_object entries")
        if frame.dynamic is None:
            tri_dynamic = np.zeros(tris.shape[0], dtype=bool)
        else:
            tri_dynamic = np.asarray(frame.dynamic, dtype=bool)[tri_object]
        static_index = np.flatnonzero(~tri_dynamic)
        dynamic_index = np.flatnonzero(tri_dynamic)
        verts = np.asarray(frame.vertices, dtype=np.float64)
        static_soup = _as_embree(verts[tris[static_index]])
        if static_index.size == 0:
            self._static = None
        elif self._static is None or not np.array_equal(self._static.soup, static_soup):
            self._static = _EmbreePart(static_soup, static_index)
            self.static_builds += 1
        else:
            # same triangles, possibly at other positions in this frame's triangle list
            self._static.global_index = np.append(static_index, -1)
        if dynamic_index.size:
            self._dynamic = _EmbreePart(_as_embree(verts[tris[dynamic_index]]), dynamic_index)
            self.dynamic_builds += 1
        else:
            self._dynamic = None
        self.surfaces = SurfaceTable.from_frame(frame)
        for part in (self._static, self._dynamic):  # the centre pass maps primID -> object in one take
            if part is not None:
                part.objects = np.append(tri_object[part.global_index[:-1]], -1).astype(np.int32)
        self.frame = frame

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _ray_rows(origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float):
        """The rays as Embree reads them (see :meth:`prepare_rays`), in one compiled pass when kernels are on."""
        if kernels.ACTIVE:
            t = np.asarray(tmax, dtype=np.float64)
            return kernels.ray_rows(origins, directions, t.reshape(-1) if t.ndim else t.reshape(1), _EMBREE_FAR)
        return _rows(origins), _rows(directions), _extent(tmax, origins.shape[1])

    def intersect(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float) -> HitBatch:
        """Closest hits.

        Parameters
        ----------
        origins : (3, n) float64 or float32
            World-space origins (offset off any surface they leave).
        directions : (3, n) float32
            Unit directions.
        tmax : (n,) float64 or float
            Largest accepted hit distance (``inf`` for none).

        Returns
        -------
        HitBatch
        """
        n = origins.shape[1]
        table = self.surfaces
        if table is None:
            raise RenderError("accelerator used before update(frame)")
        o, d, tfar = self._ray_rows(origins, directions, tmax)
        if kernels.ACTIVE:
            return self._intersect_compiled(o, d, tfar)
        prim = np.full(n, -1, dtype=np.int64)
        u = np.zeros(n, dtype=np.float32)
        v = np.zeros(n, dtype=np.float32)
        t = np.full(n, np.inf, dtype=np.float32)
        first = True
        for part in (self._static, self._dynamic):
            if part is None:
                continue
            if first:
                res = part.intersect(o, d, tfar)  # tfar shrinks in place on hits: later parts must be closer
                prim = np.take(part.global_index, res["primID"])  # primID -1 -> the sentinel -1
                u, v = res["u"], res["v"]
                t = np.where(res["geomID"] == -1, np.float32(np.inf), res["tfar"])  # a copy: tfar is reused
                first = False
                continue
            res = part.intersect(o, d, tfar)  # tfar is clipped to the closest hit so far
            got = np.flatnonzero(res["geomID"] != -1)
            if got.size:
                prim[got] = np.take(part.global_index, res["primID"][got])
                u[got] = res["u"][got]
                v[got] = res["v"][got]
                t[got] = res["tfar"][got]
        return HitBatch(t, prim, np.take(table.tri_object, prim), u, v, np.take(table.ng, prim, axis=1))

    def _intersect_compiled(self, o: np.ndarray, d: np.ndarray, tfar: np.ndarray) -> HitBatch:
        """:meth:`intersect` on prepared rays with the hits folded and looked up by compiled kernels."""
        n = o.shape[0]
        prim = np.full(n, -1, dtype=np.int64)
        t = np.full(n, np.inf, dtype=np.float32)
        u = np.zeros(n, dtype=np.float32)
        v = np.zeros(n, dtype=np.float32)
        first = True
        for part in (self._static, self._dynamic):
            if part is not None:
                res = part.intersect(o, d, tfar)  # tfar shrinks in place on hits: later parts must be closer
                kernels.merge_hits(first, prim, t, u, v, res["primID"], res["geomID"], res["tfar"], res["u"], res["v"],
                                   part.global_index)
                first = False
        obj, ng = kernels.hit_tables(prim, self.surfaces.tri_object, self.surfaces.ng)
        return HitBatch(t, prim, obj, u, v, ng)

    def closest_objects(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float) -> np.ndarray:
        """Object index of each ray's closest hit (-1: miss); the same hits as :meth:`intersect`.

        The pixel-centre pass needs nothing else, so neither the barycentrics nor
        the normals are gathered: the static scene is traced for its distances
        (which clip the dynamic scene's rays, as in :meth:`intersect`), the
        dynamic one for its triangle indices only, and each part's primID maps
        to its object through one precomputed table.

        Returns
        -------
        (n,) int32
        """
        return self.closest_objects_prepared(*self.prepare_rays(origins, directions, tmax))

    @staticmethod
    def prepare_rays(origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float):
        """Rays as Embree reads them: (n, 3) float32 origin and direction rows, (n,) float32 extents.

        A caller that traces the same rays every frame (a still camera's pixel
        centres) prepares them once; pass a copy of the extents to each query
        (Embree shrinks them in place).
        """
        return _rows(origins), _rows(directions), _extent(tmax, origins.shape[1])

    def closest_objects_prepared(self, o: np.ndarray, d: np.ndarray, tfar: np.ndarray) -> np.ndarray:
        """:meth:`closest_objects` of rays from :meth:`prepare_rays`; ``tfar`` is overwritten."""
        if self.surfaces is None:
            raise RenderError("accelerator used before update(frame)")
        n = o.shape[0]
        obj: np.ndarray | None = None
        for part in (self._static, self._dynamic):
            if part is None:
                continue
            if obj is None:
                if self._dynamic is not None and part is self._static:
                    prim = part.intersect(o, d, tfar)["primID"]  # tfar shrinks in place on hits
                else:  # the last part traced: its triangle indices are all we need
                    prim = part.scene.run(o, d, dists=tfar)
                obj = np.take(part.objects, prim)  # primID -1 -> the sentinel -1
                continue
            prim = part.scene.run(o, d, dists=tfar)  # clipped to the static hit: a hit here is closer
            got = np.flatnonzero(prim != -1)
            obj[got] = np.take(part.objects, prim[got])
        return np.full(n, -1, dtype=np.int32) if obj is None else obj

    def raw_closest_hits(self, origin_rows: np.ndarray, direction_rows: np.ndarray) -> np.ndarray:
        """Benchmark hook: Embree closest hits on prepared rays through both scenes, nothing else.

        Parameters
        ----------
        origin_rows, direction_rows : (n, 3) float32
            Writable C-contiguous rows (see ``_rows``).

        Returns
        -------
        (n,) bool
            Hit anything (static scene, then the dynamic one up to the static hit).
        """
        got = np.zeros(origin_rows.shape[0], dtype=bool)
        tfar = np.full(origin_rows.shape[0], _EMBREE_FAR, dtype=_EMBREE_DTYPE)
        for part in (self._static, self._dynamic):
            if part is not None:
                got |= part.scene.run(origin_rows, direction_rows, dists=tfar, output=1)["geomID"] != -1
        return got

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float) -> np.ndarray:
        """Whether anything lies along each ray within ``(0, tmax)``.

        Parameters
        ----------
        origins : (3, n) float64 or float32
        directions : (3, n) float32
        tmax : (n,) float64 or float

        Returns
        -------
        (n,) bool
        """
        n = origins.shape[1]
        o, d, tfar = self._ray_rows(origins, directions, tmax)
        blocked = np.zeros(n, dtype=bool)
        if self._static is not None:
            blocked = self._static.occluded(o, d, tfar)
        if self._dynamic is not None:
            rest = np.flatnonzero(~blocked)
            if rest.size:
                blocked[rest] = self._dynamic.occluded(
                    np.take(o, rest, axis=0), np.take(d, rest, axis=0), np.take(tfar, rest)
                )
        return blocked
