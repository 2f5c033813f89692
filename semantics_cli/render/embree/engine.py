"""What both Embree accelerators share: a frame split into a static and a moving part, queries over the parts.

The static part (the objects ``FrameScene.dynamic`` does not flag) is built
once and reused by every frame whose static geometry is bit-identical to the
one it was built from (checked exactly, so a wrong ``dynamic`` flag costs a
rebuild, never a wrong image); the moving part is rebuilt per frame, when a
query first needs it. Closest hits are merged by tracing the moving part with
the ray extents clipped to the static hit; a ray is occluded if either part
occludes it. The pixel-centre pass (:meth:`FrameAccelerator.closest_objects`)
traces one part of the whole frame instead, built once per frame when it is
first asked for: one traversal and object ids only cost less than two
traversals and a full hit record, as long as rebuilding the static part every
frame stays cheap (:data:`WHOLE_SCENE_STATIC_SHARE`; beyond it the two parts
are traced). A still camera's pixel centres (the same prepared rays every
frame) keep their closest static hits between frames (:class:`StaticHits`):
from then on only the moving part is traced, each ray clipped to its static hit.

A part's content is a :class:`~semantics_cli.render.embree.sources.PartSource`: soup triangles (float32, the rows of
the frame's :class:`~semantics_cli.render.surface.SurfaceTable` they are) and,
for the binding, instance sets (a prototype and the transforms of some of its
copies). How a part is built and traced is the backend's
(``accel_embree.EmbreexPart``: embreex's ``TriangleMesh``, the tested
reference; ``embree.accelerator.BindingPart``: the own binding, with
instances). Which traversal a query uses: ``robust`` (Embree's
``RTC_SCENE_FLAG_ROBUST``, every pixel-centre query) or fast
(``RenderConfig.traversal``), each built from the same content on first use.
"""

from __future__ import annotations

import threading
import weakref

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import kernels
from semantics_cli.render.embree.sources import PartSource, as_embree, split_sources
from semantics_cli.render.rays import HitBatch
from semantics_cli.render.surface import SurfaceTable
from semantics_cli.render.surface_frames import SurfaceBuilder, pack_rows

_EMBREE_DTYPE = np.float32
#: Largest ray extent handed to Embree (embreex's own "no limit").
EMBREE_FAR = 1e37

#: Fewer rays than this in one pixel-centre query (decode's re-cast of sampled pixels) never build the whole
#: frame's part for themselves, nor have their static hits kept: the static and moving parts answer them.
FEW_RAYS = 1 << 13

#: The pixel-centre pass traces one part of the whole frame when the static part is at most this many
#: times the moving one (rebuilding it every frame then costs at most that many times the moving part's own
#: build); beyond, the static part is kept and the two are traced one after the other.
WHOLE_SCENE_STATIC_SHARE = 2.0


def rows(a: np.ndarray) -> np.ndarray:
    """(3, n) structure-of-arrays vectors -> the (n, 3) float32 rows Embree reads."""
    return as_embree(np.asarray(a).T)


def extent(tmax: np.ndarray | float, n: int) -> np.ndarray:
    t = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))
    return np.minimum(t, EMBREE_FAR).astype(_EMBREE_DTYPE)


class StaticHits:
    """The static part's closest hits of rays traced frame after frame (a still camera's pixel centres).

    Keyed by the ray arrays themselves (the caller prepares them once and passes
    the same objects every frame), their extents, and the static part they
    were traced through: a rebuilt static part (its geometry changed) or other
    rays trace anew. A ray's closest static hit does not depend on the moving
    geometry, so tracing that alone with the extents clipped to it gives the
    frame's closest hit, as tracing one part of everything does. Rays are noted
    the first time and their hits kept from the second, so a moving camera's
    rays (new arrays every frame) cost nothing here; the arrays are held by
    weak reference, and what was kept for them goes when they do.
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

    def fill(self, o, d, tfar, static, trace):
        """Trace the rays through ``static`` (``trace(o, d, t) -> objects``, ``t`` shrinking to the hits) and
        keep its hits: (objects, distances; a miss keeps the ray's extent)."""
        t = tfar.copy()
        obj = trace(o, d, t)
        with self._lock:
            self._hits[id(o)] = (weakref.ref(o), weakref.ref(d), tfar.copy(), static, obj, t)
        return obj, t

    def _prune(self) -> None:
        """Forget rays that are gone, and hits through a static part that is no longer the latest."""
        for table in (self._seen, self._hits):
            for key in [k for k, e in table.items() if e[0]() is None or e[1]() is None]:
                del table[key]
        statics = {id(e[3]) for e in self._seen.values()}
        for key in [k for k, e in self._hits.items() if id(e[3]) not in statics]:
            del self._hits[key]


class FrameAccelerator:
    """Closest-hit and occlusion queries over a frame with Embree; ``part_type`` is the backend.

    Parameters
    ----------
    frame : FrameScene, optional
        Frame to build for (same as calling :meth:`update`).

    Attributes
    ----------
    static_builds, dynamic_builds : int
        How many times each part was (re)built: the static one only when the static geometry changes.
    static_hit_reuses : int
        Pixel-centre queries whose static hits came from an earlier frame.
    surfaces : SurfaceTable
        The current frame's per-triangle table (and instance table).
    frame : FrameScene
        The frame last passed to :meth:`update`.
    notes : list of str
        What the accelerator says once about how it traces (e.g. instancing flattened).
    """

    backend = "embree"
    #: the part class: ``part_type(source, owner)`` builds the Embree scenes of a PartSource
    part_type: type = type(None)
    #: the backend traces ``FrameScene.curves`` as native curves instead of their tessellation's triangles
    native_curves = False

    def __init__(self, frame: FrameScene | None = None) -> None:
        self.static_builds = 0
        self.dynamic_builds = 0
        self._static = None
        self._dynamic = None
        self._whole = None
        self._dynamic_src: PartSource | None = None
        self._build_lock = threading.Lock()  # lazy builds: threads of one pool share the accelerator
        self._static_hits = StaticHits()  # the pixel-centre pass of a still camera
        self.static_hit_reuses = 0  # pixel-centre queries answered from kept static hits
        #: True when the caller knows its camera is still: static hits are kept from the first frame on, not
        #: the second (a moving camera's first sight of its rays costs a static-then-moving trace instead of one)
        self.expect_still_rays = False
        self.frame: FrameScene | None = None
        self.surfaces: SurfaceTable | None = None
        #: the triangle table as the compiled kernels read it (``kernels.pack_surfaces``; None: kernels off)
        self.surface_rows: np.ndarray | None = None
        self._surface_builder = SurfaceBuilder()  # a frame's table from the previous frame's where it can
        self.notes: list[str] = []
        if frame is not None:
            self.update(frame)

    # ------------------------------------------------------------------ building
    def traced_frame(self, frame: FrameScene) -> FrameScene:
        """The frame as this backend traces it (the embreex reference flattens instances)."""
        return frame

    def update(self, frame: FrameScene) -> None:
        """Prepare for ``frame``: reuse the static part if its geometry is unchanged.

        Parameters
        ----------
        frame : FrameScene
            ``frame.dynamic`` (k,) bool selects the objects rebuilt every frame;
            None means every object is static. Passing the same frame object
            again is a no-op (frames are not modified once rendered).
        """
        if frame is self.frame:
            return
        traced = self.traced_frame(frame)
        surfaces = self._surface_builder.build(traced)
        changes = self._surface_builder.changes
        # the static part and the packed rows are kept from the last frame only when they are that frame's (an
        # update that failed half way leaves the builder a frame ahead of them)
        if changes is not None and changes.previous is not self.surfaces:
            changes = None
        kept = self._static.source if self._static is not None and changes is not None else None
        static_src, dynamic_src = split_sources(traced, surfaces, self.native_curves, kept,
                                                None if changes is None else changes.rows)
        if static_src is None:
            self._static = None
        elif self._static is None or not (static_src is self._static.source
                                          or self._static.source.same_geometry(static_src)):
            self._static = self.part_type(static_src, self)
            self.static_builds += 1
        else:
            # the same geometry, possibly at other positions in this frame's triangle and copy lists
            self._static.rebind(static_src)
        # the moving part is built when a query first needs it (see _parts, _whole_part)
        self._dynamic = None
        self._whole = None
        self._dynamic_src = dynamic_src
        self.surface_rows = (pack_rows(surfaces, changes, self.surface_rows, kernels.pack_surfaces)
                             if kernels.ACTIVE else None)
        self.surfaces = surfaces
        if self._static is not None:
            self._static.set_tables(surfaces)
        self.frame = frame

    def forget_frames(self) -> None:
        """Keep nothing from the frames before for the next one's triangle table and packed rows (they are built
        from scratch; the static part is still compared with the next frame's): what a sequence saves is then
        measurable against it in the same run (``scenesem bench --section sequence``)."""
        self._surface_builder = SurfaceBuilder()

    def _new_part(self, source: PartSource):
        part = self.part_type(source, self)
        part.set_tables(self.surfaces)
        self.dynamic_builds += 1
        return part

    def _parts(self):
        """The static part and this frame's moving one (built on first use)."""
        if self._dynamic is None and self._dynamic_src is not None:
            with self._build_lock:
                if self._dynamic is None:
                    self._dynamic = self._new_part(self._dynamic_src)
        return self._static, self._dynamic

    def _query_parts(self):
        """The parts a closest-hit or occlusion query traces, in order: the whole frame's (when it pays, or once a
        beauty render built it for this frame: ``fused.beauty_parts``), or static then moving."""
        if self._dynamic_src is not None and (self._whole is not None or self.whole_pays()):
            return self._whole_part(), None
        return self._parts()

    def whole_pays(self) -> bool:
        """Whether one part of the whole frame is worth building this frame (see :data:`WHOLE_SCENE_STATIC_SHARE`)."""
        if self._dynamic_src is None or self._static is None:
            return True
        return self._static.source.size <= self.static_share() * self._dynamic_src.size

    def static_share(self) -> float:
        """:data:`WHOLE_SCENE_STATIC_SHARE` (read at every call, so it can be changed)."""
        return WHOLE_SCENE_STATIC_SHARE

    def _whole_part(self):
        """One part of the whole frame, for the pixel-centre pass (built on first use per frame).

        Tracing one part costs less than tracing the static and then the moving
        one (measured on the bundled scene at 1080p: the whole build included, in
        ``scenesem bench``'s mask-pass row), and needs only the object ids.
        The closest hit of a ray is the same either way: each ray-triangle test
        does not depend on the scene it is in.
        """
        if self._dynamic_src is None:
            return self._static
        if self._whole is None and not self.whole_pays():  # once built for the frame (beauty_parts) it is used
            return None
        if self._whole is None:
            with self._build_lock:
                if self._whole is None:
                    source = PartSource.concat(self._static.source if self._static is not None else None,
                                               self._dynamic_src)
                    self._whole = self._new_part(source)
        return self._whole

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _ray_rows(origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float):
        """The rays as Embree reads them (see :meth:`prepare_rays`), in one compiled pass when kernels are on."""
        if kernels.ACTIVE:
            t = np.asarray(tmax, dtype=np.float64)
            return kernels.ray_rows(origins, directions, t.reshape(-1) if t.ndim else t.reshape(1), EMBREE_FAR)
        return rows(origins), rows(directions), extent(tmax, origins.shape[1])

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
            ``inst`` is set when the frame has instanced copies.
        """
        n = origins.shape[1]
        table = self.surfaces
        if table is None:
            raise RenderError("accelerator used before update(frame)")
        o, d, tfar = self._ray_rows(origins, directions, tmax)
        prim = np.full(n, -1, dtype=np.int64)
        t = np.full(n, np.inf, dtype=np.float32)
        u = np.zeros(n, dtype=np.float32)
        v = np.zeros(n, dtype=np.float32)
        inst = np.full(n, -1, dtype=np.int64) if table.instances is not None else None
        # native curves: Embree's normal of each curve hit (NaN elsewhere), see curve_hits
        cng = np.full((n, 3), np.nan, dtype=np.float32) if self.traces_curves() else None
        first = True
        for part in self._query_parts():
            if part is not None:  # tfar shrinks: later parts are closer
                if cng is None:
                    part.closest(o, d, tfar, robust, first, prim, t, u, v, inst)
                else:
                    part.closest(o, d, tfar, robust, first, prim, t, u, v, inst, cng=cng)
                first = False
        if kernels.ACTIVE:
            obj, ng = kernels.hit_tables(prim, table.tri_object, table.ng)
        else:
            obj, ng = np.take(table.tri_object, prim), np.take(table.ng, prim, axis=1)
        if inst is not None:
            obj, ng = instance_hits(table, prim, inst, obj, ng)
        hits = HitBatch(t, prim, obj, u, v, ng, inst)
        return hits if cng is None else self.curve_hits(hits, o, d, cng)

    def traces_curves(self) -> bool:
        """Whether this frame's parts hold native curves (their hits need :meth:`curve_hits`)."""
        return False

    def curve_hits(self, hits: HitBatch, o: np.ndarray, d: np.ndarray, cng: np.ndarray) -> HitBatch:
        """``hits`` with its native curve hits completed (the binding's; see its accelerator)."""
        return hits

    def closest_objects(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float) -> np.ndarray:
        """Object index of each ray's closest hit (-1: miss); the same hits as :meth:`intersect`.

        The pixel-centre pass needs nothing else, so neither the barycentrics nor
        the normals are gathered: the static part is traced for its distances
        (which clip the moving part's rays, as in :meth:`intersect`), the moving
        one for its objects only.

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
        return rows(origins), rows(directions), extent(tmax, origins.shape[1])

    def closest_objects_prepared(self, o: np.ndarray, d: np.ndarray, tfar: np.ndarray) -> np.ndarray:
        """:meth:`closest_objects` of rays from :meth:`prepare_rays`; ``tfar`` may be overwritten.

        Rays prepared once and traced again (a still camera's pixel centres, the
        same arrays every frame) over an unchanged static part reuse its hits:
        from the second such frame on only the moving part is traced, clipped to
        the static hit (see :class:`StaticHits`).
        """
        if self.surfaces is None:
            raise RenderError("accelerator used before update(frame)")
        static = self._static
        few = o.shape[0] < FEW_RAYS
        n = o.shape[0]
        if static is not None and not few:
            hits = self._static_hits.get(o, d, tfar, static)
            if hits is not None:
                self.static_hit_reuses += 1
            elif self._static_hits.seen_before(o, d, tfar, static) or self.expect_still_rays:
                hits = self._static_hits.fill(o, d, tfar, static, lambda *ray: static.objects_first(*ray, shrink=True))
            if hits is not None:
                obj_static, t_static = hits
                obj = obj_static.copy()
                if self._dynamic_src is not None:
                    _, dynamic = self._parts()
                    dynamic.objects_into(o, d, t_static.copy(), False, obj)  # only hits closer than the static one
                return obj
        if few and self._whole is None and static is not None and self._dynamic_src is not None:
            whole = None  # a few rays (decode's re-cast of sampled pixels): not worth a part of their own
        else:
            whole = self._whole_part()
        if whole is not None:
            return whole.objects_first(o, d, tfar)
        static, dynamic = self._parts()
        if static is None and dynamic is None:
            return np.full(n, -1, dtype=np.int32)
        # much static geometry, little moving: the static part (hits clip tfar), then the moving one
        obj = static.objects_first(o, d, tfar, shrink=True)
        dynamic.objects_into(o, d, tfar, False, obj)  # clipped to the static hit: a hit here is closer
        return obj

    def raw_closest_prims(self, origin_rows: np.ndarray, direction_rows: np.ndarray) -> np.ndarray:
        """Benchmark hook: Embree closest hits on prepared rays through one part of the whole frame.

        The leanest query Embree offers (primitive ids only), on the part the
        pixel-centre pass traces; its build is not included.
        """
        tfar = np.full(origin_rows.shape[0], EMBREE_FAR, dtype=_EMBREE_DTYPE)
        return self.raw_closest_hits(origin_rows, direction_rows, tfar)

    def raw_closest_hits(self, origin_rows: np.ndarray, direction_rows: np.ndarray, tfar: np.ndarray,
                         width: int = 1) -> np.ndarray:
        """Benchmark hook: like :meth:`raw_closest_prims` with each ray's extent ``tfar`` (overwritten) kept.

        Rows as :meth:`prepare_rays` makes them (the Embree-only bound of ``scenesem bench --section peers``
        retraces a render's own rays with it); ``width`` 16: in 16-wide packets of consecutive rays.
        """
        whole = self._whole_part()
        if whole is not None:
            return whole.raw_prims(origin_rows, direction_rows, tfar, width)
        prim = np.full(origin_rows.shape[0], -1, dtype=np.int32)
        for part in self._parts():  # the static part clips the moving one's rays
            if part is not None:
                got = part.raw_prims(origin_rows, direction_rows, tfar, width)
                prim = np.where(got != -1, got, prim)
        return prim

    def raw_occluded(self, origin_rows: np.ndarray, direction_rows: np.ndarray, tfar: np.ndarray,
                     width: int = 1) -> np.ndarray:
        """Benchmark hook: Embree occlusion of prepared rays (:meth:`prepare_rays`) through the frame's parts
        (``width`` as in :meth:`raw_closest_hits`)."""
        blocked = np.zeros(origin_rows.shape[0], dtype=bool)
        for part in self._query_parts():
            if part is not None:
                part.raw_occluded(origin_rows, direction_rows, tfar, blocked, width)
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
        for part in self._query_parts():
            if part is not None:
                part.occluded(o, d, tfar, robust, blocked)
        return blocked


def instance_hits(table: SurfaceTable, prim: np.ndarray, inst: np.ndarray, obj: np.ndarray, ng: np.ndarray):
    """Objects and world geometric normals of hits on instanced copies (``inst >= 0``), the others kept."""
    at = np.flatnonzero(inst >= 0)
    if at.size == 0:
        return obj, ng
    it = table.instances
    copy = inst[at]
    obj = obj.copy()
    obj[at] = it.object[copy]
    local = np.take(table.ng, prim[at], axis=1)
    nxf = it.nxf[copy]
    w = np.stack([nxf[:, 3 * r] * local[0] + nxf[:, 3 * r + 1] * local[1] + nxf[:, 3 * r + 2] * local[2]
                  for r in range(3)])
    length = np.sqrt((w * w).sum(axis=0))
    ng = ng.copy()
    ng[:, at] = w / np.where(length > 0, length, np.float32(1.0))
    return obj, ng
