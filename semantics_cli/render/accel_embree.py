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
The dynamic scene is built when a query first needs it. The pixel-centre
pass (:meth:`Accelerator.closest_objects`) traces one scene of every triangle
instead, built once per frame when it is first asked for: one traversal and
primitive ids only cost less than two traversals and a full hit record, as
long as rebuilding the static triangles every frame stays cheap
(:data:`WHOLE_SCENE_STATIC_SHARE`; beyond it the two scenes are traced). A
still camera's pixel centres (the same prepared rays every frame) keep their
closest static hits between frames (:class:`_StaticHits`): from then on only
the moving triangles are traced, each ray clipped to its static hit.
"""

from __future__ import annotations

import threading
import weakref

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


#: Fewer rays than this in one pixel-centre query (decode's re-cast of sampled pixels) never build the whole
#: frame's scene for themselves, nor have their static hits kept: the static and moving scenes answer them.
FEW_RAYS = 1 << 13

#: The pixel-centre pass traces one scene of the whole frame when the static triangles are at most this many
#: times the moving ones (rebuilding them every frame then costs at most that many times the moving scene's own
#: build); beyond, the static scene is kept and the two are traced one after the other.
WHOLE_SCENE_STATIC_SHARE = 2.0


def _committed_scene(soup: np.ndarray, robust: bool):
    """An Embree scene of the triangle soup, committed (its BVH built) before any query can race the build."""
    scene = rtcore_scene.EmbreeScene(robust=robust)
    TriangleMesh(scene, soup)
    probe = np.zeros((1, 3), dtype=_EMBREE_DTYPE)
    scene.run(probe, probe + np.float32(1.0), dists=np.zeros(1, _EMBREE_DTYPE))
    return scene


class _EmbreePart:
    """A subset of the frame's triangles as Embree scenes: robust traversal, and fast on demand.

    The robust scene (Embree's ``RTC_SCENE_FLAG_ROBUST``) answers every query by
    default and is the only one the pixel-centre pass traces; the fast one
    (Embree's default traversal) serves the beauty's rays when the render asks
    for it (``RenderConfig.traversal``). Each is built, from the same triangles,
    on its first query.
    """

    def __init__(self, soup: np.ndarray, global_index: np.ndarray) -> None:
        self.soup = soup  # (m, 3, 3) float32, kept for the exact reuse check
        self._scenes: dict = {}  # robust flag -> committed scene
        self._lock = threading.Lock()
        # sentinel: primID -1 (miss) maps to -1
        self.global_index = np.append(global_index.astype(np.int64), -1)
        self.objects: np.ndarray | None = None  # (m + 1,) int32 object of each triangle, -1 sentinel (update)

    def scene_for(self, robust: bool):
        """The Embree scene with robust (True) or fast (False) traversal, built on first use."""
        scene = self._scenes.get(robust)
        if scene is None:
            with self._lock:
                scene = self._scenes.get(robust)
                if scene is None:
                    scene = self._scenes[robust] = _committed_scene(self.soup, robust)
        return scene

    @property
    def scene(self):
        """The robust scene (the pixel-centre pass's)."""
        return self.scene_for(True)

    def intersect(self, o: np.ndarray, d: np.ndarray, tfar: np.ndarray, robust: bool = True) -> dict:
        return self.scene_for(robust).run(o, d, dists=tfar, output=1)

    def occluded(self, o: np.ndarray, d: np.ndarray, tfar: np.ndarray, robust: bool = True) -> np.ndarray:
        return self.scene_for(robust).run(o, d, dists=tfar, query="OCCLUDED") != -1


class _StaticHits:
    """The static scene's closest hits of rays traced frame after frame (a still camera's pixel centres).

    Keyed by the ray arrays themselves (the caller prepares them once and passes
    the same objects every frame), their extents, and the static scene they
    were traced through: a rebuilt static scene (its triangles changed) or other
    rays trace anew. A ray's closest static hit does not depend on the moving
    triangles, so tracing those alone with their extents clipped to it gives
    the frame's closest hit, as tracing one scene of every triangle does. Rays
    are noted the first time and their hits kept from the second, so a moving
    camera's rays (new arrays every frame) cost nothing here; the arrays are
    held by weak reference, and what was kept for them goes when they do.
    """

    def __init__(self) -> None:
        # id(origin rows) -> (weakref origins, weakref directions, extents, static part[, objects, distances])
        self._seen: dict[int, tuple] = {}
        self._hits: dict[int, tuple] = {}
        self._lock = threading.Lock()

    @staticmethod
    def _same(entry: tuple, o, d, tfar, static) -> bool:
        return entry[0]() is o and entry[1]() is d and entry[3] is static and np.array_equal(entry[2], tfar)

    def get(self, o, d, tfar, static):
        """The kept (objects, distances) of these rays through ``static``, or None."""
        entry = self._hits.get(id(o))
        return entry[4:] if entry is not None and self._same(entry, o, d, tfar, static) else None

    def seen_before(self, o, d, tfar, static) -> bool:
        """Whether these rays were traced through ``static`` before (noting them if not)."""
        with self._lock:
            self._prune()
            entry = self._seen.get(id(o))
            if entry is not None and self._same(entry, o, d, tfar, static):
                return True
            self._seen[id(o)] = (weakref.ref(o), weakref.ref(d), tfar.copy(), static)
            return False

    def fill(self, o, d, tfar, static):
        """Trace the rays through ``static`` and keep its hits: (objects, distances)."""
        res = static.intersect(o, d, tfar.copy())
        obj = np.take(static.objects, res["primID"])
        t = np.array(res["tfar"], dtype=_EMBREE_DTYPE)  # a miss leaves the ray's extent as it was
        with self._lock:
            self._hits[id(o)] = (weakref.ref(o), weakref.ref(d), tfar.copy(), static, obj, t)
        return obj, t

    def _prune(self) -> None:
        """Forget rays that are gone, and hits through a static scene that is no longer the latest."""
        for table in (self._seen, self._hits):
            for key in [k for k, e in table.items() if e[0]() is None or e[1]() is None]:
                del table[key]
        statics = {id(e[3]) for e in self._seen.values()}
        for key in [k for k, e in self._hits.items() if id(e[3]) not in statics]:
            del self._hits[key]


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
    static_hit_reuses : int
        Pixel-centre queries whose static hits came from an earlier frame.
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
        self._whole: _EmbreePart | None = None
        self._dynamic_src: tuple[np.ndarray, np.ndarray] | None = None
        self._tri_object = np.zeros(0, dtype=np.int64)
        self._build_lock = threading.Lock()  # lazy builds: threads of one pool share the accelerator
        self._static_hits = _StaticHits()  # the pixel-centre pass of a still camera
        self.static_hit_reuses = 0  # pixel-centre queries answered from kept static hits
        #: True when the caller knows its camera is still: static hits are kept from the first frame on, not
        #: the second (a moving camera's first sight of its rays costs a static-then-moving trace instead of one)
        self.expect_still_rays = False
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
        # the moving triangles' scene is built when a query first needs it (see _parts, _whole_part)
        self._dynamic = None
        self._whole = None
        self._dynamic_src = (_as_embree(verts[tris[dynamic_index]]), dynamic_index) if dynamic_index.size else None
        self._tri_object = tri_object
        self.surfaces = SurfaceTable.from_frame(frame)
        if self._static is not None:  # the centre pass maps primID -> object in one take
            self._static.objects = self._objects_of(self._static)
        self.frame = frame

    def _objects_of(self, part: _EmbreePart) -> np.ndarray:
        return np.append(self._tri_object[part.global_index[:-1]], -1).astype(np.int32)

    def _parts(self) -> tuple[_EmbreePart | None, _EmbreePart | None]:
        """The static scene and this frame's dynamic one (built on first use)."""
        if self._dynamic is None and self._dynamic_src is not None:
            with self._build_lock:
                if self._dynamic is None:
                    part = _EmbreePart(*self._dynamic_src)
                    part.objects = self._objects_of(part)
                    self.dynamic_builds += 1
                    self._dynamic = part
        return self._static, self._dynamic

    def _query_parts(self) -> tuple[_EmbreePart | None, _EmbreePart | None]:
        """The scenes a closest-hit or occlusion query traces, in order: the whole frame's one, or static then dynamic."""
        if self._dynamic_src is not None and self.whole_pays():
            return self._whole_part(), None
        return self._parts()

    def whole_pays(self) -> bool:
        """Whether one scene of every triangle is worth building this frame (see :data:`WHOLE_SCENE_STATIC_SHARE`)."""
        if self._dynamic_src is None or self._static is None:
            return True
        return self._static.soup.shape[0] <= WHOLE_SCENE_STATIC_SHARE * self._dynamic_src[0].shape[0]

    def _whole_part(self) -> _EmbreePart | None:
        """One scene of every triangle of the frame, for the pixel-centre pass (built on first use per frame).

        Tracing one scene costs less than tracing the static and then the dynamic
        one (measured on the bundled scene at 1080p: the whole build included, in
        ``scenesem bench``'s mask-pass row), and needs only the primitive ids.
        The closest hit of a ray is the same either way: each ray-triangle test
        does not depend on the scene it is in.
        """
        if self._dynamic_src is None:
            return self._static
        if not self.whole_pays():
            return None
        if self._whole is None:
            with self._build_lock:
                if self._whole is None:
                    soup, index = self._dynamic_src
                    if self._static is not None:
                        soup = np.concatenate([self._static.soup, soup])
                        index = np.concatenate([self._static.global_index[:-1], index])
                    part = _EmbreePart(soup, index)
                    part.objects = self._objects_of(part)
                    self.dynamic_builds += 1
                    self._whole = part
        return self._whole

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _ray_rows(origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float):
        """The rays as Embree reads them (see :meth:`prepare_rays`), in one compiled pass when kernels are on."""
        if kernels.ACTIVE:
            t = np.asarray(tmax, dtype=np.float64)
            return kernels.ray_rows(origins, directions, t.reshape(-1) if t.ndim else t.reshape(1), _EMBREE_FAR)
        return _rows(origins), _rows(directions), _extent(tmax, origins.shape[1])

    def intersect(
        self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float, robust: bool = True
    ) -> HitBatch:
        """Closest hits.

        Parameters
        ----------
        origins : (3, n) float64 or float32
            World-space origins (offset off any surface they leave).
        directions : (3, n) float32
            Unit directions.
        tmax : (n,) float64 or float
            Largest accepted hit distance (``inf`` for none).
        robust : bool
            Embree's robust traversal (default); False: its fast one, which may
            let a ray through a shared edge (``RenderConfig.traversal``).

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
            return self._intersect_compiled(o, d, tfar, robust)
        prim = np.full(n, -1, dtype=np.int64)
        u = np.zeros(n, dtype=np.float32)
        v = np.zeros(n, dtype=np.float32)
        t = np.full(n, np.inf, dtype=np.float32)
        first = True
        for part in self._query_parts():
            if part is None:
                continue
            if first:
                res = part.intersect(o, d, tfar, robust)  # tfar shrinks in place on hits: later parts must be closer
                prim = np.take(part.global_index, res["primID"])  # primID -1 -> the sentinel -1
                u, v = res["u"], res["v"]
                t = np.where(res["geomID"] == -1, np.float32(np.inf), res["tfar"])  # a copy: tfar is reused
                first = False
                continue
            res = part.intersect(o, d, tfar, robust)  # tfar is clipped to the closest hit so far
            got = np.flatnonzero(res["geomID"] != -1)
            if got.size:
                prim[got] = np.take(part.global_index, res["primID"][got])
                u[got] = res["u"][got]
                v[got] = res["v"][got]
                t[got] = res["tfar"][got]
        return HitBatch(t, prim, np.take(table.tri_object, prim), u, v, np.take(table.ng, prim, axis=1))

    def _intersect_compiled(self, o: np.ndarray, d: np.ndarray, tfar: np.ndarray, robust: bool) -> HitBatch:
        """:meth:`intersect` on prepared rays with the hits folded and looked up by compiled kernels."""
        n = o.shape[0]
        prim = np.full(n, -1, dtype=np.int64)
        t = np.full(n, np.inf, dtype=np.float32)
        u = np.zeros(n, dtype=np.float32)
        v = np.zeros(n, dtype=np.float32)
        first = True
        for part in self._query_parts():
            if part is not None:
                res = part.intersect(o, d, tfar, robust)  # tfar shrinks in place on hits: later parts must be closer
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
        """:meth:`closest_objects` of rays from :meth:`prepare_rays`; ``tfar`` may be overwritten.

        Rays prepared once and traced again (a still camera's pixel centres, the
        same arrays every frame) over unchanged static triangles reuse the
        static scene's hits: from the second such frame on only the moving
        triangles are traced, clipped to the static hit (see :class:`_StaticHits`).
        """
        if self.surfaces is None:
            raise RenderError("accelerator used before update(frame)")
        static = self._static
        few = o.shape[0] < FEW_RAYS
        if static is not None and not few:
            hits = self._static_hits.get(o, d, tfar, static)
            if hits is not None:
                self.static_hit_reuses += 1
            elif self._static_hits.seen_before(o, d, tfar, static) or self.expect_still_rays:
                hits = self._static_hits.fill(o, d, tfar, static)
            if hits is not None:
                obj_static, t_static = hits
                obj = obj_static.copy()
                if self._dynamic_src is not None:
                    _, dynamic = self._parts()
                    prim = dynamic.scene.run(o, d, dists=t_static.copy())  # only hits closer than the static one
                    got = np.flatnonzero(prim != -1)
                    obj[got] = np.take(dynamic.objects, prim[got])
                return obj
        if few and self._whole is None and static is not None and self._dynamic_src is not None:
            whole = None  # a few rays (decode's re-cast of sampled pixels): not worth a scene of their own
        else:
            whole = self._whole_part()
        if whole is not None:
            return np.take(whole.objects, whole.scene.run(o, d, dists=tfar))  # primID -1 -> the sentinel -1
        static, dynamic = self._parts()
        if static is None and dynamic is None:
            return np.full(o.shape[0], -1, dtype=np.int32)
        # much static geometry, little moving: the static scene (hits clip tfar), then the dynamic one
        obj = np.take(static.objects, static.intersect(o, d, tfar)["primID"])
        prim = dynamic.scene.run(o, d, dists=tfar)  # clipped to the static hit: a hit here is closer
        got = np.flatnonzero(prim != -1)
        obj[got] = np.take(dynamic.objects, prim[got])
        return obj

    def raw_closest_prims(self, origin_rows: np.ndarray, direction_rows: np.ndarray) -> np.ndarray:
        """Benchmark hook: Embree closest hits on prepared rays through one scene of the whole frame.

        The leanest query Embree offers (primitive ids only), on the scene the
        pixel-centre pass traces; its scene build is not included.
        """
        whole = self._whole_part()
        tfar = np.full(origin_rows.shape[0], _EMBREE_FAR, dtype=_EMBREE_DTYPE)
        if whole is not None:
            return whole.scene.run(origin_rows, direction_rows, dists=tfar)
        prim = np.full(origin_rows.shape[0], -1, dtype=np.int32)
        for part in self._parts():  # the static scene clips the dynamic one's rays
            if part is not None:
                got = part.scene.run(origin_rows, direction_rows, dists=tfar, output=1)["primID"]
                prim = np.where(got != -1, got, prim)
        return prim

    def raw_closest_hits(self, origin_rows: np.ndarray, direction_rows: np.ndarray, tfar: np.ndarray) -> np.ndarray:
        """Benchmark hook: like :meth:`raw_closest_prims` with each ray's extent ``tfar`` (overwritten) kept.

        Rows as :meth:`prepare_rays` makes them (the Embree-only bound of ``scenesem bench --section peers``
        retraces a render's own rays with it).
        """
        whole = self._whole_part()
        if whole is not None:
            return whole.scene.run(origin_rows, direction_rows, dists=tfar)
        prim = np.full(origin_rows.shape[0], -1, dtype=np.int32)
        for part in self._parts():  # the static scene clips the dynamic one's rays
            if part is not None:
                got = part.scene.run(origin_rows, direction_rows, dists=tfar, output=1)["primID"]
                prim = np.where(got != -1, got, prim)
        return prim

    def raw_occluded(self, origin_rows: np.ndarray, direction_rows: np.ndarray, tfar: np.ndarray) -> np.ndarray:
        """Benchmark hook: Embree occlusion of prepared rays (:meth:`prepare_rays`) through the frame's scenes."""
        blocked = np.zeros(origin_rows.shape[0], dtype=bool)
        for part in self._query_parts():
            if part is not None:
                blocked |= part.occluded(origin_rows, direction_rows, tfar)
        return blocked

    def occluded(
        self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float, robust: bool = True
    ) -> np.ndarray:
        """Whether anything lies along each ray within ``(0, tmax)``.

        Parameters
        ----------
        origins : (3, n) float64 or float32
        directions : (3, n) float32
        tmax : (n,) float64 or float
        robust : bool
            As in :meth:`intersect`.

        Returns
        -------
        (n,) bool
        """
        n = origins.shape[1]
        o, d, tfar = self._ray_rows(origins, directions, tmax)
        blocked = np.zeros(n, dtype=bool)
        static, dynamic = self._query_parts()
        if static is not None:
            blocked = static.occluded(o, d, tfar, robust)
        if dynamic is not None:
            rest = np.flatnonzero(~blocked)
            if rest.size:
                blocked[rest] = dynamic.occluded(
                    np.take(o, rest, axis=0), np.take(d, rest, axis=0), np.take(tfar, rest), robust
                )
        return blocked
