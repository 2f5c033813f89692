"""The embreex reference accelerator: embreex's ``TriangleMesh`` under the shared Embree engine.

embreex binds Embree 4's triangle meshes only; this accelerator is the tested
reference the own binding (:mod:`semantics_cli.render.embree`) is compared
with, pixel for pixel, and what scenesem traces with when numba is missing.
It traces instanced copies (``FrameScene.instances``) flattened into one
world-space soup (:func:`~semantics_cli.model.scene.flatten_instances`), and
says so once (:attr:`Accelerator.notes`). How frames are split into a static
and a moving part, and how queries run over them, is
:mod:`semantics_cli.render.embree.engine`'s.

The dtype boundary is here and only here: origins, directions and ray
extents are float32, writable, C-contiguous right before ``EmbreeScene.run``,
and embreex's string-keyed result is folded into the caller's hit arrays at
once. Embree's ``tnear`` is fixed at 0, so callers pass origins already offset
off surfaces (see ``surface.py``). A miss has geomID -1 and leaves ``tfar`` at
the value passed in; we report ``prim = -1`` and ``t = inf``.
"""

from __future__ import annotations

import threading

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from semantics_cli.model.scene import FrameScene, flatten_instances
from semantics_cli.render import kernels
from semantics_cli.render.embree import engine
from semantics_cli.render.embree.engine import FEW_RAYS, extent, rows
from semantics_cli.render.embree.sources import PartSource, as_embree

__all__ = ["FEW_RAYS", "WHOLE_SCENE_STATIC_SHARE", "Accelerator", "EmbreexPart"]

_EMBREE_DTYPE = np.float32
_rows, _extent, _as_embree = rows, extent, as_embree  # the names the benchmarks use

#: See :data:`semantics_cli.render.embree.engine.WHOLE_SCENE_STATIC_SHARE` (this accelerator reads its own copy).
WHOLE_SCENE_STATIC_SHARE = engine.WHOLE_SCENE_STATIC_SHARE

#: Said once by an accelerator that flattened instanced copies.
FLATTENED_NOTE = ("instanced copies traced flattened into one triangle soup by embreex ({copies} copies, "
                  "{triangles} triangles): install numba (pip install 'scenesem[jit]') for Embree instancing")


#: Said once by an accelerator that traced BasisCurves as their tessellation (the binding traces them natively).
CURVES_NOTE = ("embreex traced BasisCurves as their tessellation (triangles within 5 % of the curve's width), not as "
               "Embree's native curves: install numba (pip install 'scenesem[jit]') for the native curves")


def _committed_scene(soup: np.ndarray, robust: bool):
    """An Embree scene of the triangle soup, committed (its BVH built) before any query can race the build."""
    scene = rtcore_scene.EmbreeScene(robust=robust)
    TriangleMesh(scene, soup)
    probe = np.zeros((1, 3), dtype=_EMBREE_DTYPE)
    scene.run(probe, probe + np.float32(1.0), dists=np.zeros(1, _EMBREE_DTYPE))
    return scene


class EmbreexPart:
    """A subset of the frame's triangles as embreex scenes: robust traversal, and fast on demand."""

    def __init__(self, source: PartSource, owner=None) -> None:
        self.source = source
        self._scenes: dict = {}  # robust flag -> committed scene
        self._lock = threading.Lock()
        # sentinel: primID -1 (miss) maps to -1
        self.global_index = np.append(source.rows.astype(np.int64), -1)
        self.objects: np.ndarray | None = None  # (m + 1,) int32 object of each triangle, -1 sentinel

    def rebind(self, source: PartSource) -> None:
        """The same triangles at other positions in this frame's triangle list."""
        self.source = PartSource(self.source.soup, source.rows, ())
        self.global_index = np.append(source.rows.astype(np.int64), -1)

    def set_tables(self, surfaces) -> None:
        self.objects = np.take(surfaces.tri_object, self.global_index)  # the sentinel -1 -> -1

    def scene_for(self, robust: bool):
        """The Embree scene with robust (True) or fast (False) traversal, built on first use."""
        scene = self._scenes.get(robust)
        if scene is None:
            with self._lock:
                scene = self._scenes.get(robust)
                if scene is None:
                    scene = self._scenes[robust] = _committed_scene(self.source.soup, robust)
        return scene

    def closest(self, o, d, tfar, robust, first, prim, t, u, v, inst) -> None:
        """Fold this part's closest hits into the frame's arrays (``tfar`` shrinks to them)."""
        res = self.scene_for(robust).run(o, d, dists=tfar, output=1)
        if kernels.ACTIVE:
            kernels.merge_hits(first, prim, t, u, v, res["primID"], res["geomID"], res["tfar"], res["u"], res["v"],
                               self.global_index)
            return
        if first:
            prim[:] = np.take(self.global_index, res["primID"])  # primID -1 -> the sentinel -1
            u[:], v[:] = res["u"], res["v"]
            t[:] = np.where(res["geomID"] == -1, np.float32(np.inf), res["tfar"])
            return
        got = np.flatnonzero(res["geomID"] != -1)
        if got.size:
            prim[got] = np.take(self.global_index, res["primID"][got])
            u[got] = res["u"][got]
            v[got] = res["v"][got]
            t[got] = res["tfar"][got]

    def objects_first(self, o, d, tfar, shrink: bool = False) -> np.ndarray:
        """Object (n,) int32 of each ray's closest hit here (-1: miss); ``shrink``: ``tfar`` shrinks to the hits."""
        if shrink:
            return np.take(self.objects, self.scene_for(True).run(o, d, dists=tfar, output=1)["primID"])
        return np.take(self.objects, self.scene_for(True).run(o, d, dists=tfar))

    def objects_into(self, o, d, tfar, first, out) -> None:
        """Write the objects of the rays that hit something here into ``out`` (``first``: misses get -1)."""
        prim = self.scene_for(True).run(o, d, dists=tfar)
        if first:
            out[:] = np.take(self.objects, prim)
            return
        got = np.flatnonzero(prim != -1)
        out[got] = np.take(self.objects, prim[got])

    def raw_prims(self, o, d, tfar, width: int = 1) -> np.ndarray:
        """(embreex traces its own way: ``width`` is the own binding's packet width, ignored here)"""
        return self.scene_for(True).run(o, d, dists=tfar)

    def raw_occluded(self, o, d, tfar, blocked, width: int = 1) -> None:
        self.occluded(o, d, tfar, True, blocked)

    def occluded(self, o, d, tfar, robust, blocked) -> None:
        """Set ``blocked`` where this part occludes a ray not yet blocked."""
        rest = np.flatnonzero(~blocked)
        if rest.size == blocked.size:
            blocked[:] = self.scene_for(robust).run(o, d, dists=tfar, query="OCCLUDED") != -1
        elif rest.size:
            hit = self.scene_for(robust).run(np.take(o, rest, axis=0), np.take(d, rest, axis=0), dists=np.take(tfar, rest),
                                             query="OCCLUDED") != -1
            blocked[rest[hit]] = True


class Accelerator(engine.FrameAccelerator):
    """Closest-hit and occlusion queries over a frame's triangles with embreex (instanced copies flattened).

    See :class:`semantics_cli.render.embree.engine.FrameAccelerator` for the parts and the attributes.
    """

    binding = "embreex"
    part_type = EmbreexPart

    def static_share(self) -> float:
        return WHOLE_SCENE_STATIC_SHARE

    def traced_frame(self, frame: FrameScene) -> FrameScene:
        if frame.curves and not any("curves as their tessellation" in n for n in self.notes):
            self.notes.append(CURVES_NOTE)
        if not frame.instances:
            return frame
        note = FLATTENED_NOTE.format(copies=sum(m.num_copies for m in frame.instances),  # loop over prototypes
                                     triangles=frame.num_instanced_triangles)
        if not any(n.startswith(note[:40]) for n in self.notes):
            self.notes.append(note)
        return flatten_instances(frame)
