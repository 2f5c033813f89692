"""The binding's accelerator: a frame's triangles and instanced copies as Embree 4 scenes, traced by compiled loops.

A part (see :mod:`semantics_cli.render.embree.engine`) is one top-level Embree
scene: its soup triangles as one triangle geometry (built exactly as embreex
builds its ``TriangleMesh``: the same float32 soup, the same primitive order,
the same scene flags, so the closest hits are embreex's, bit for bit), and one
instance array per prototype present in it (``RTC_GEOMETRY_TYPE_INSTANCE_ARRAY``:
one geometry, a buffer of the copies' transforms). Each prototype's own scene
(its local triangles: the bottom level) is built once per traversal kind and
kept for as long as the frame's prototype is the same object (a static source
prim's geometry is read once per session), so a moving instancer rebuilds only
its top level. A hit on a copy comes back with the copy in ``HitBatch.inst``
and the prototype's row in ``prim``; ``surface.to_world`` shades it.

Curves (``FrameScene.curves``, :mod:`semantics_cli.render.embree.curves`): each
part holds its objects' curve sets as native curve geometries after the
instance arrays (``KIND_CURVES``) and leaves their tessellation's triangles out
of its soup. A curve hit comes back as a hit on a row of that tessellation
(every per-row table holds for it) with the ray's point in ``HitBatch.p`` and
Embree's unit normal in ``HitBatch.ng`` (:meth:`Accelerator.curve_hits`);
:mod:`semantics_cli.render.curve_hits` makes its interaction.

Nested instancing: ``RTC_MAX_INSTANCE_LEVEL_COUNT`` is 1 in embreex's wheel
(:func:`~semantics_cli.render.embree.library.probe` checks by tracing an
instance of an instance), so instancers inside prototypes are composed into one
level by the reader (each inner copy's transform is outer @ inner: a copy of
the leaf prototype), which is also what the object table holds.
"""

from __future__ import annotations

import threading

import numpy as np

from semantics_cli.render.embree import curves as ecurves
from semantics_cli.render.embree import kernels as ek
from semantics_cli.render.embree import library
from semantics_cli.render.embree.engine import FrameAccelerator
from semantics_cli.render.embree.sources import PartSource
from semantics_cli.render.rays import HitBatch

_NO_INST = np.zeros(0, dtype=np.int64)
_SOUP_KIND = np.zeros(1, dtype=np.int64)  # ek.KIND_SOUP: a tessellation scene's one geometry
_ZERO_BASE = np.zeros(1, dtype=np.int64)

#: Said once by an accelerator that traced native curves.
NATIVE_CURVES_NOTE = (
    "BasisCurves traced as Embree's native curves (round linear/bezier/bspline/catmullRom tubes, normal-oriented "
    "ribbons): the point from the ray, the normal Embree's; where a curve hit needs a point of the triangle soup "
    "(the motion AOV's carried points, primvar and texture inputs) the point of the curve's tessellation under "
    "it stands in (within 5 % of the curve's width)")


class BindingPart:
    """One part of a frame as Embree scenes of the own binding: robust traversal, and fast on demand."""

    def __init__(self, source: PartSource, owner: Accelerator) -> None:
        self.source = source
        self.owner = owner
        self._scenes: dict[bool, library.Scene] = {}
        self._tess_scene: library.Scene | None = None
        self._lock = threading.Lock()
        # the part's curve sets as Embree buffers, made once (the part is kept while its curves are the same)
        self.curve_buffers = tuple(ecurves.buffers(cs) for cs in source.curves)  # loop over curve sets
        self._layout(source)
        self.row_object = np.full(1, -1, dtype=np.int32)
        self.copy_object = np.full(1, -1, dtype=np.int32)

    def _layout(self, source: PartSource) -> None:
        """Per top-level geometry (soup first, then one instance array per set): kind, first row, copies."""
        soup = source.soup.shape[0] > 0
        g = int(soup) + len(source.instances)
        self.kind = np.full(g, ek.KIND_INSTANCES, dtype=np.int64)
        if soup:
            self.kind[0] = ek.KIND_SOUP
        self.copy_base = np.zeros(g, dtype=np.int64)
        counts = [s.copies.shape[0] for s in source.instances]  # loop over instance sets
        self.copy_base[int(soup):] = np.concatenate([[0], np.cumsum(counts)[:-1]]) if counts else []
        self.copy_index = np.concatenate([s.copies for s in source.instances]) if counts else _NO_INST
        self.soup_rows = np.ascontiguousarray(source.rows, dtype=np.int64)
        self.base = np.zeros(g, dtype=np.int64)
        if self.curve_buffers:  # one geometry per curve set after the instance arrays: segment -> a tessellation row
            segs = [np.asarray(b.segment_object, dtype=np.int64) for b in self.curve_buffers]
            sizes = np.array([x.size for x in segs], dtype=np.int64)
            curve_base = self.soup_rows.size + np.concatenate([[0], np.cumsum(sizes)[:-1]])
            self.kind = np.concatenate([self.kind, np.full(sizes.size, ek.KIND_CURVES, dtype=np.int64)])
            self.base = np.concatenate([self.base, curve_base.astype(np.int64)])
            self.copy_base = np.concatenate([self.copy_base, np.zeros(sizes.size, dtype=np.int64)])
            self.soup_rows = np.concatenate([self.soup_rows, source.object_row[np.concatenate(segs)]])

    def rebind(self, source: PartSource) -> None:
        """The same geometry at other positions of this frame's triangle and copy lists."""
        self.source = PartSource(self.source.soup, source.rows, source.instances, self.source.curves,
                                 self.source.tess, source.tess_rows, source.object_row)
        self._layout(self.source)

    def set_tables(self, surfaces) -> None:
        self.row_object = surfaces.tri_object
        inst = surfaces.instances
        if inst is not None:
            self.copy_object = inst.object
            first = int(self.source.soup.shape[0] > 0)
            for k, s in enumerate(self.source.instances):  # loop over instance sets
                self.base[first + k] = inst.proto_row[s.proto]

    def scene_for(self, robust: bool) -> library.Scene:
        """The Embree scene with robust (True) or fast (False) traversal, built on first use."""
        scene = self._scenes.get(robust)
        if scene is None:
            with self._lock:
                scene = self._scenes.get(robust)
                if scene is None:
                    scene = self._scenes[robust] = self._build(robust)
        return scene

    def _build(self, robust: bool) -> library.Scene:
        scene = library.Scene(robust)
        soup = self.source.soup
        if soup.shape[0]:
            m = soup.shape[0]
            scene.add_triangles(soup.reshape(-1, 3), np.arange(3 * m, dtype=np.uint32).reshape(m, 3))
        for s in self.source.instances:  # loop over instance sets (one per prototype)
            scene.add_instances(self.owner.prototype_scene(s.mesh, robust), s.transforms)
        for b in self.curve_buffers:  # loop over curve sets (after the instance arrays, as in _layout)
            scene.add_curves(b.kind, b.points, b.index, b.normals, b.flags)
        return scene.commit()

    def tess_scene(self) -> library.Scene | None:
        """The part's curve tessellation as one triangle scene (None: no curves), built on first use."""
        if self.source.tess is None or not self.source.tess.shape[0]:
            return None
        if self._tess_scene is None:
            with self._lock:
                if self._tess_scene is None:
                    tess = self.source.tess
                    m = tess.shape[0]
                    scene = library.Scene(True)
                    scene.add_triangles(tess.reshape(-1, 3), np.arange(3 * m, dtype=np.uint32).reshape(m, 3))
                    self._tess_scene = scene.commit()
        return self._tess_scene

    def _tables(self):
        return self.soup_rows, self.kind, self.base, self.copy_base, self.copy_index

    def closest(self, o, d, tfar, robust, first, prim, t, u, v, inst, cng=None) -> None:
        """Fold this part's closest hits into the frame's arrays (``tfar`` shrinks to them); ``cng`` (n, 3):
        Embree's normal of each curve hit, NaN for the other hits written (``kernels.intersect_curves``)."""
        scene = self.scene_for(robust)
        copies = inst if inst is not None else np.zeros(o.shape[0], dtype=np.int64)
        if cng is not None:
            ek.intersect_curves(self.owner.fn_intersect, scene.handle, o, d, tfar, first, prim, copies, t, u, v, cng,
                                *self._tables())
            return
        ek.intersect(self.owner.fn_intersect, scene.handle, o, d, tfar, first, prim, copies, t, u, v, *self._tables())

    def objects_into(self, o, d, tfar, first, out) -> None:
        """Objects of the rays' closest hits here into ``out`` (``first``: misses get -1); ``tfar`` shrinks."""
        scene = self.scene_for(True)
        ek.closest_objects(self.owner.fn_intersect, scene.handle, o, d, tfar, first, out, *self._tables(),
                           self.row_object, self.copy_object)

    def objects_first(self, o, d, tfar, shrink: bool = False) -> np.ndarray:
        out = np.full(o.shape[0], -1, dtype=np.int32)
        self.objects_into(o, d, tfar, True, out)
        return out

    def raw_prims(self, o, d, tfar, width: int = 1) -> np.ndarray:
        if width == 1:
            return ek.closest_prims(self.owner.fn_intersect, self.scene_for(True).handle, o, d, tfar)
        return ek.closest_prims_packets(self.owner.fn_intersect16, self.scene_for(True).handle, o, d, tfar, width)

    def raw_occluded(self, o, d, tfar, blocked, width: int = 1) -> None:
        if width == 1:
            self.occluded(o, d, tfar, True, blocked)
        else:
            ek.occluded_packets(self.owner.fn_occluded16, self.scene_for(True).handle, o, d, tfar, blocked, width)

    def occluded(self, o, d, tfar, robust, blocked) -> None:
        ek.occluded(self.owner.fn_occluded, self.scene_for(robust).handle, o, d, tfar, blocked)


class Accelerator(FrameAccelerator):
    """Closest-hit and occlusion queries over a frame with the own Embree 4 binding, instanced copies as instances.

    The same interface and attributes as the embreex reference
    (:class:`semantics_cli.render.accel_embree.Accelerator`), and the same hits on
    the same triangles; see :class:`~semantics_cli.render.embree.engine.FrameAccelerator`.
    """

    binding = "embree4"
    part_type = BindingPart
    native_curves = True
    _curves = False
    #: curve hits get the tessellation triangle under them (:meth:`curve_hits`); False: the prim's first
    #: tessellation row at u = v = 0, for frames whose shading reads no per-triangle data there (no primvar,
    #: texture or cut-out inputs, no motion AOV: the render's ``FrameContext`` decides per frame)
    curve_triangles = True

    def traces_curves(self) -> bool:
        return self._curves

    def curve_hits(self, hits, o, d, cng):
        """Complete the native curve hits (rows where ``cng`` is a normal): the point from the ray, Embree's unit
        normal, and the triangle of the curve's own tessellation under the hit (a ray from just outside the
        hit along the normal, inwards, through the parts' tessellation scenes; its barycentrics), so the hit's
        row, object, material and every per-row table are a triangle of that curve prim. Where that ray finds
        none of the prim's triangles (the round ends of linear tubes), or :attr:`curve_triangles` is off, the
        prim's first tessellation row at u = v = 0 stands in."""
        at = np.flatnonzero(~np.isnan(cng[:, 0]))
        if at.size == 0:
            return hits
        n = hits.prim.shape[0]
        ng = cng[at].astype(np.float32)
        length = np.sqrt((ng * ng).sum(axis=1))
        ok = length > 0
        unit = np.where(ok[:, None], ng / np.where(ok, length, 1)[:, None], -d[at]).astype(np.float32)
        p = (o[at] + hits.t[at, None] * d[at]).astype(np.float32)
        obj = hits.object[at]
        r = self._curve_radius[obj]
        eps = np.float32(0.25) * r
        origin = np.ascontiguousarray(p + unit * eps[:, None], dtype=np.float32)
        direction = np.ascontiguousarray(-unit, dtype=np.float32)
        tfar = (eps + 2.0 * r).astype(np.float32)
        tprim = np.full(at.size, -1, dtype=np.int64)
        tt = np.full(at.size, np.inf, dtype=np.float32)
        tu = np.zeros(at.size, dtype=np.float32)
        tv = np.zeros(at.size, dtype=np.float32)
        copies = np.zeros(at.size, dtype=np.int64)
        first = True
        for part in self._query_parts() if self.curve_triangles else ():  # static and moving, or the whole frame's
            scene = None if part is None else part.tess_scene()
            if scene is None:
                continue
            ek.intersect(self.fn_intersect, scene.handle, origin, direction, tfar, first, tprim, copies, tt, tu, tv,
                         part.source.tess_rows, _SOUP_KIND, _ZERO_BASE, _ZERO_BASE, _NO_INST)
            first = False
        if not self.curve_triangles:
            tprim[:] = -1
        table = self.surfaces
        good = (tprim >= 0) & (np.take(table.tri_object, tprim) == obj)
        prim = hits.prim.copy()
        u, v = hits.u.copy(), hits.v.copy()
        prim[at] = np.where(good, tprim, prim[at])
        u[at] = np.where(good, tu, 0.0)
        v[at] = np.where(good, tv, 0.0)
        normals = np.array(hits.ng)
        normals[:, at] = unit.T
        points = np.full((3, n), np.nan, dtype=np.float32)
        points[:, at] = p.T
        return HitBatch(hits.t, prim, hits.object, u, v, normals, hits.inst, points)

    def __init__(self, frame=None) -> None:
        lib = library.library()
        library.device()  # made (and probed) before any scene
        self.fn_intersect = lib.addresses["rtcIntersect1"]
        self.fn_occluded = lib.addresses["rtcOccluded1"]
        self.fn_intersect16 = lib.addresses["rtcIntersect16"]
        self.fn_occluded16 = lib.addresses["rtcOccluded16"]
        self.native_packets = library.device().facts.native_packets  # the packet widths Embree runs natively
        self._prototypes: dict[tuple[int, int, bool], tuple[object, library.Scene]] = {}
        self._proto_lock = threading.Lock()
        self.prototype_builds = 0
        super().__init__(frame)

    def prototype_scene(self, mesh, robust: bool) -> library.Scene:
        """The bottom-level scene of an instanced prototype (its local triangles), built once per traversal kind."""
        key = (id(mesh.vertices), id(mesh.triangles), robust)
        entry = self._prototypes.get(key)
        if entry is not None and entry[0].vertices is mesh.vertices and entry[0].triangles is mesh.triangles:
            return entry[1]
        with self._proto_lock:
            entry = self._prototypes.get(key)
            if entry is not None and entry[0].vertices is mesh.vertices and entry[0].triangles is mesh.triangles:
                return entry[1]
            scene = library.Scene(robust)
            scene.add_triangles(np.asarray(mesh.vertices, dtype=np.float32), mesh.triangles)
            scene.commit()
            self._prototypes[key] = (mesh, scene)
            self.prototype_builds += 1
            return scene

    def update(self, frame) -> None:
        if frame is self.frame:
            return
        super().update(frame)
        self._curves = bool(frame.curves) and frame.curve_tris is not None
        if self._curves:
            radius = np.zeros(frame.num_objects + 1)
            for cs in frame.curves:  # loop over curve sets
                np.maximum.at(radius, np.repeat(np.asarray(cs.curve_object, dtype=np.int64), cs.vertex_counts),
                              0.5 * np.asarray(cs.widths, dtype=np.float64))
            self._curve_radius = radius.astype(np.float32)
            if NATIVE_CURVES_NOTE not in self.notes:
                self.notes.append(NATIVE_CURVES_NOTE)
        # prototypes this frame no longer draws go (the parts that instance them keep their own references)
        alive = {(id(m.vertices), id(m.triangles)) for m in frame.instances}  # loop over instanced meshes
        with self._proto_lock:
            for key in [k for k in self._prototypes if k[:2] not in alive]:
                del self._prototypes[key]
