"""Cut-outs and coverage for every ray: the accelerator wrapper that continues rays past absent surfaces.

A material's opacity decides where its surface is (``Material.presence``):

* ``cutout`` (``opacityThreshold > 0``): the surface exists where
  ``opacity >= opacityThreshold`` and is opaque there (leaves, fences);
* ``blend`` (a connected opacity without a threshold, displayOpacity): the
  surface exists with probability ``opacity`` (alpha coverage). Rays of the
  path tracer draw that chance from their own sample numbers (so beauty, its
  Cryptomatte coverage and shadow rays see partial coverage); every
  deterministic query (the pixel-centre mask / id / depth / normal pass,
  decode's re-cast, ``encode --method visible``) counts the surface where
  ``opacity >= 0.5``.

Embree via embreex has no filter callbacks, so :class:`CutoutAccelerator`
wraps the accelerator and continues rays past absent hits: the rays whose
closest hit is on a cut-out triangle are tested (opacity looked up at the hit,
vectorised), and those that pass are traced again from just past the hit (the
hit point pushed to the far side of the triangle by its self-intersection
offset, the remaining extent), round after round, at most :data:`MAX_LAYERS`
rounds; a ray still passing after the last one keeps its last hit (counted in
:attr:`CutoutAccelerator.counters` as ``exhausted``). Occlusion rays go
through a scene of the opaque objects first (any hit blocks), then through a
scene of the cut-out objects alone with the same rounds. Every caller of the
accelerator (the path tracer's closest hits and shadow rays, the pixel-centre
pass, ``render.primary_hits``, decode's re-cast, the ``visible`` coverage)
gets this; a frame without cut-out or coverage materials pays one attribute
check per query. ``bbox``, ``edges`` and ``exact`` coverage stay geometric:
a superset of what cut-outs show.

The opacity lookups use the finest mip level kept (deterministic queries) and
the node's ordinary filtering; a ray's continuation offsets it by the
triangle's ray offset (``surface.py``), so a hit within that distance behind
a cut-out surface is skipped.
"""

from __future__ import annotations

import threading

import numpy as np

from semantics_cli.model.scene import FrameScene, restrict_frame
from semantics_cli.render import vec
from semantics_cli.render.bsdf import MaterialTable
from semantics_cli.render.rays import HitBatch
from semantics_cli.render.shading import SurfaceShading

__all__ = ["MAX_LAYERS", "CutoutAccelerator", "Presence"]

#: Rounds a ray may be continued past absent surfaces (its layers of cut-outs) before its hit is kept.
MAX_LAYERS = 32
_MODE = {"": 0, "cutout": 1, "blend": 2}
_GOLDEN = np.float32(0.6180339887)
_F32 = np.float32


class Presence:
    """Where the frame's surfaces are, per hit (see the module docstring).

    Attributes
    ----------
    tri_mode : (t + 1,) int8
        0: always there, 1: cut-out, 2: coverage (sentinel 0 for misses).
    active : bool
        Some triangle has a cut-out or coverage material.
    """

    def __init__(self, frame: FrameScene, table):
        t = frame.triangles.shape[0]
        materials = frame.materials
        mode = np.array([_MODE[m.presence] for m in materials] + [0], dtype=np.int8)
        if frame.tri_material is not None:
            rows = np.asarray(frame.tri_material, dtype=np.int64)
        elif frame.num_objects:
            rows = np.asarray(frame.material_index, dtype=np.int64)[np.asarray(frame.tri_object, dtype=np.int64)]
        else:
            rows = np.zeros(0, dtype=np.int64)
        rows = np.where((rows >= 0) & (rows < len(materials)), rows, len(materials))
        # the rows of instanced prototypes (after the soup's, see surface.py): always there (readers instance
        # only copies of one constant material without cut-outs)
        extra = max(int(table.num_triangles) - t, 0) if table is not None else 0
        rows = np.concatenate([rows, np.full(extra, len(materials), dtype=np.int64)])
        self.tri_rows = np.append(rows, len(materials)).astype(np.int64)
        self.tri_mode = mode[self.tri_rows]
        self.active = bool(self.tri_mode[:t].any())
        self.materials = materials
        self.mode = mode
        self._shading = None
        if self.active:
            self._shading = SurfaceShading(frame, MaterialTable.from_materials(materials), table)
            if self._shading.textures is None:
                from semantics_cli.render.textures import FrameTextures, texture_nodes

                if texture_nodes(frame):
                    self._shading.textures = FrameTextures(frame)

    @property
    def warnings(self) -> list[str]:
        """The opacity textures' warnings (images the texture cache reduced or could not read)."""
        return self._shading.warnings if self._shading is not None else []

    def objects(self, frame: FrameScene) -> np.ndarray:
        """(k,) bool: objects with at least one cut-out or coverage triangle."""
        k = frame.num_objects
        out = np.zeros(k, dtype=bool)
        t = frame.triangles.shape[0]
        sel = np.flatnonzero(self.tri_mode[:t] > 0)
        out[np.asarray(frame.tri_object, dtype=np.int64)[sel]] = True
        return out

    def opacity(self, prim: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(n,) float32 opacity at hits (the material's constant where opacity is not connected)."""
        rows = self.tri_rows[prim]
        out = np.ones(prim.shape[0], dtype=_F32)
        for row in np.unique(rows).tolist():  # loop over the cut-out materials hit (a handful)
            if self.mode[row] == 0:
                continue
            sel = np.flatnonzero(rows == row)
            material = self.materials[row]
            conn = next((c for c in material.connections if c.input == "opacity"), None)
            if conn is None:
                out[sel] = material.opacity
            else:
                out[sel] = self._shading.connection_value(conn, prim[sel], u[sel], v[sel], None)[0]
        return out

    def absent(self, prim: np.ndarray, u: np.ndarray, v: np.ndarray, chance: np.ndarray | None) -> np.ndarray:
        """(n,) bool: the surface is not there at these hits (rays go on); ``chance`` (n,) uniforms for coverage."""
        rows = self.tri_rows[prim]
        mode = self.mode[rows]
        opacity = self.opacity(prim, u, v)
        threshold = np.array([m.opacity_threshold for m in self.materials] + [0.0], dtype=_F32)[rows]
        cut = (mode == 1) & (opacity < threshold)
        if chance is None:
            blend = (mode == 2) & (opacity < _F32(0.5))
        else:
            blend = (mode == 2) & (chance >= opacity)
        return cut | blend


class _Counters(threading.local):
    def __init__(self):
        self.rays = 0  # rays continued past an absent surface (once per ray and round)
        self.rounds = 0  # continuation rounds traced
        self.exhausted = 0  # rays that passed MAX_LAYERS absent surfaces and kept their last hit


class CutoutAccelerator:
    """An accelerator that lets rays through absent surfaces (see the module docstring).

    Parameters
    ----------
    inner : accelerator
        Traces everything (``accel_embree.Accelerator`` or ``accel_numpy.Accelerator``).
    factory : callable
        Makes another accelerator of the same backend (the opaque and cut-out scenes of occlusion rays).

    Attributes
    ----------
    presence : Presence or None
        The frame's cut-outs (None: none, every query goes straight to ``inner``).
    counters : thread-local
        ``rays``, ``rounds``, ``exhausted`` (see the module docstring) of the calling thread.
    """

    def __init__(self, inner, factory) -> None:
        self.__dict__["inner"] = inner
        self.__dict__["_factory"] = factory
        self.__dict__["presence"] = None
        self.__dict__["_occlusion"] = None
        self.__dict__["counters"] = _Counters()
        self.__dict__["_lock"] = threading.Lock()

    # ------------------------------------------------------------------ delegation
    def __getattr__(self, name):
        value = getattr(self.inner, name)
        if name == "closest_objects_prepared":
            return self._closest_objects_prepared
        if name == "closest_objects":
            return self._closest_objects
        return value

    def __setattr__(self, name, value):
        setattr(self.inner, name, value)  # e.g. expect_still_rays

    def update(self, frame: FrameScene) -> None:
        """Prepare for ``frame`` (the inner accelerator, and the frame's cut-outs)."""
        if frame is self.inner.frame and self.__dict__.get("_frame") is frame:
            return
        self.inner.update(frame)
        presence = Presence(frame, self.inner.surfaces) if any(m.presence for m in frame.materials) else None
        self.__dict__["presence"] = presence if presence is not None and presence.active else None
        self.__dict__["_occlusion"] = None
        self.__dict__["_frame"] = frame

    # ------------------------------------------------------------------ queries
    def intersect(self, origins, directions, tmax, robust: bool = True, chance: np.ndarray | None = None) -> HitBatch:
        """Closest hits that are there (``chance``: (n,) uniforms for coverage surfaces; None: deterministic)."""
        hits = self.inner.intersect(origins, directions, tmax, robust)
        if self.presence is None:
            return hits
        return self._continue(self.inner, None, origins, directions, tmax, hits, robust, chance)

    def occluded(self, origins, directions, tmax, robust: bool = True, chance: np.ndarray | None = None) -> np.ndarray:
        """Whether a surface that is there lies along each ray within ``(0, tmax)``."""
        if self.presence is None:
            return self.inner.occluded(origins, directions, tmax, robust)
        opaque, cut, cut_index = self._occlusion_scenes()
        n = origins.shape[1]
        blocked = np.zeros(n, dtype=bool) if opaque is None else opaque.occluded(origins, directions, tmax, robust)
        rest = np.flatnonzero(~blocked)
        if rest.size == 0 or cut is None:
            return blocked
        t = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))[rest]
        o, d = vec.take(origins, rest), vec.take(directions, rest)
        u_rest = None if chance is None else np.take(chance, rest)
        hits = _remap(cut.intersect(o, d, t, robust), cut_index, self.inner.surfaces)
        hits = self._continue(cut, cut_index, o, d, t, hits, robust, u_rest)
        blocked[rest] = hits.hit & (hits.t < t)
        return blocked

    def _closest_objects(self, origins, directions, tmax) -> np.ndarray:
        return self._fix_objects(self.inner.closest_objects(origins, directions, tmax), origins, directions, tmax)

    def _closest_objects_prepared(self, o, d, tfar) -> np.ndarray:
        if self.presence is None:
            return self.inner.closest_objects_prepared(o, d, tfar)
        keep = tfar.copy()
        obj = self.inner.closest_objects_prepared(o, d, tfar)
        return self._fix_objects(obj, o.T, d.T, keep.astype(np.float64))

    def _fix_objects(self, obj, origins, directions, tmax) -> np.ndarray:
        """Objects of rays whose closest hit is a cut-out object's, traced again with the cut-outs applied."""
        if self.presence is None:
            return obj
        cut_objects = self._cut_objects()
        redo = np.flatnonzero((obj >= 0) & cut_objects[np.maximum(obj, 0)])
        if redo.size == 0:
            return obj
        t = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (origins.shape[1],))[redo]
        o = np.ascontiguousarray(vec.take(origins, redo), dtype=np.float32)
        d = np.ascontiguousarray(vec.take(directions, redo), dtype=np.float32)
        hits = self.intersect(o, d, t)
        out = np.array(obj, dtype=np.int32)
        out[redo] = hits.object
        return out

    # ------------------------------------------------------------------ continuation
    def _cut_objects(self) -> np.ndarray:
        cache = self.__dict__.get("_cut_objects_of")
        frame = self.inner.frame
        if cache is None or cache[0] is not frame:
            cache = (frame, self.presence.objects(frame))
            self.__dict__["_cut_objects_of"] = cache
        return cache[1]

    def _occlusion_scenes(self):
        """(opaque accelerator or None, cut-out accelerator or None, global triangle index of the cut-out one)."""
        got = self._occlusion
        if got is not None and got[0] is self.inner.frame:
            return got[1:]
        with self._lock:
            got = self._occlusion
            if got is None or got[0] is not self.inner.frame:
                frame = self.inner.frame
                cut_objects = self._cut_objects()
                # kept across frames: each keeps its static BVH while its triangles do not change
                kept = self.__dict__.setdefault("_occlusion_accels", [None, None])
                opaque = cut = None
                if (~cut_objects & frame.present).any():
                    opaque = kept[0] = kept[0] or self._factory()
                    opaque.update(restrict_frame(frame, ~cut_objects))
                cut_tris = cut_objects[np.asarray(frame.tri_object, dtype=np.int64)]
                cut_index = np.flatnonzero(cut_tris)
                if cut_index.size:
                    cut = kept[1] = kept[1] or self._factory()
                    cut.update(restrict_frame(frame, cut_objects))
                got = (frame, opaque, cut, cut_index)
                self.__dict__["_occlusion"] = got
        return got[1:]

    def _continue(self, accel, index, origins, directions, tmax, hits: HitBatch, robust, chance) -> HitBatch:
        """Trace the rays whose hit is absent again past it, round after round (``index``: accel's prims -> global)."""
        presence = self.presence
        table = self.inner.surfaces
        n = hits.prim.shape[0]
        prim = np.array(hits.prim, dtype=np.int64)
        t = np.array(hits.t, dtype=np.float32)
        u = np.array(hits.u, dtype=np.float32)
        v = np.array(hits.v, dtype=np.float32)
        inst = None if hits.inst is None else np.array(hits.inst, dtype=np.int64)  # instanced copies (never cut-outs)
        active = np.flatnonzero((prim >= 0) & (presence.tri_mode[np.maximum(prim, 0)] > 0))
        if active.size == 0:
            return hits
        extent = np.broadcast_to(np.asarray(tmax, dtype=np.float64), (n,))
        counters = self.counters
        # native curve hits (HitBatch.p): their points and normals follow the continued rays
        cp = None if hits.p is None else np.array(hits.p)
        cn = None if hits.p is None else np.array(hits.ng)
        for layer in range(MAX_LAYERS):  # loop over layers of absent surfaces (bounded)
            if active.size == 0:
                break
            p = prim[active]
            rolled = None if chance is None else (np.take(chance, active) + _F32(layer) * _GOLDEN) % _F32(1.0)
            go = active[presence.absent(p, u[active], v[active], rolled)]
            if go.size == 0:
                break
            if layer == MAX_LAYERS - 1:
                counters.exhausted += int(go.size)
                break
            counters.rays += int(go.size)
            counters.rounds += 1
            pg = prim[go]
            d = vec.take(directions, go)
            ng = np.take(table.ng, pg, axis=1)
            point = np.take(table.p0, pg, axis=1) + np.take(table.e1, pg, axis=1) * u[go] + \
                np.take(table.e2, pg, axis=1) * v[go]
            side = np.where(vec.dot(d, ng) > 0, _F32(1.0), _F32(-1.0))
            start = point + ng * (side * np.take(table.offset, pg))
            remaining = extent[go] - t[go]
            more = accel.intersect(start, d, np.maximum(remaining, 0.0), robust)
            if index is not None:
                more = _remap(more, index, table)
            got = more.prim >= 0
            if inst is not None:
                inst[go] = np.where(got, more.inst if more.inst is not None else -1, -1)
            prim[go] = np.where(got, more.prim, -1)
            t[go] = np.where(got, t[go] + more.t, np.float32(np.inf))
            u[go] = np.where(got, more.u, 0.0)
            v[go] = np.where(got, more.v, 0.0)
            if more.p is not None or cp is not None:
                if cp is None:
                    cp, cn = np.full((3, n), np.nan, dtype=np.float32), np.array(hits.ng)
                cp[:, go] = np.where(got, more.p, np.nan) if more.p is not None else np.nan
                cn[:, go] = more.ng
            active = go[got & (presence.tri_mode[np.maximum(more.prim, 0)] > 0)]
        obj, ng = np.take(table.tri_object, prim), np.take(table.ng, prim, axis=1)
        if inst is not None:
            from semantics_cli.render.embree.engine import instance_hits

            obj, ng = instance_hits(table, prim, inst, obj, ng)
        if cp is not None:
            curve = ~np.isnan(cp[0])
            ng = np.where(curve, cn, ng).astype(np.float32)
            cp = cp if curve.any() else None
        return HitBatch(t, prim, obj, u, v, ng, inst, cp)


def _remap(hits: HitBatch, index: np.ndarray, table) -> HitBatch:
    """Hits of a restricted frame's accelerator with their triangles as the whole frame's."""
    prim = np.where(hits.prim >= 0, index[np.maximum(hits.prim, 0)], -1)
    return HitBatch(hits.t, prim, np.take(table.tri_object, prim), hits.u, hits.v, np.take(table.ng, prim, axis=1))
