"""What the path-tracing stages exchange: the frame's tables and the structure-of-arrays path state.

pbrt keeps its work items in ``workitems.h``; here they are:

* :class:`FrameContext` - the per-frame, read-only tables (materials, lights,
  sampler, filter, accelerator), built once per frame and per worker;
* :class:`PathState` - the live paths of a sample pass, one column per path;
* :class:`Wavefront` - those paths and the rays they trace next;
* :class:`PassSamples` - the per-sample outputs of a pass, for the film;
* :class:`Scattered` - what a scattering stage returns (next directions, who is alive).

Columns are paths; 3-vectors are ``(3, n)`` (``vec.py``). Stage functions are
in ``path.py`` and ``scatter.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from semantics_cli.model.scene import Camera, FrameScene
from semantics_cli.render import kernels, vec
from semantics_cli.render.accel import AcceleratorLike
from semantics_cli.render.bsdf import KIND_GLASS, MaterialTable
from semantics_cli.render.config import RenderConfig
from semantics_cli.render.film import PixelFilter
from semantics_cli.render.lights import LightTable
from semantics_cli.render.sampling import PathSampler
from semantics_cli.render.surface import SurfaceTable


class FrameContext:
    """The tables every stage reads for one frame (built once per frame and per worker; read-only after).

    Parameters
    ----------
    frame : FrameScene
    camera : Camera
    config : RenderConfig
    accel : accelerator
        Updated for ``frame`` here if it is not.
    """

    def __init__(self, frame: FrameScene, camera: Camera, config: RenderConfig, accel: AcceleratorLike) -> None:
        if accel.frame is not frame:
            accel.update(frame)
        self.frame = frame
        self.camera = camera
        self.config = config
        self.accel = accel
        self.table: SurfaceTable = accel.surfaces
        self.materials = MaterialTable.from_materials(frame.materials)
        k = frame.num_objects
        mi = np.asarray(frame.material_index, dtype=np.int64) if k else np.zeros(0, dtype=np.int64)
        self.object_material = self.materials.resolve(mi)
        self.lights = LightTable.build(frame.lights, self.table.centre, self.table.radius, config.dome_sampling)
        self.hittable = self.lights.hittable
        self.dome = self.lights.dome
        self.filter = PixelFilter(config.filter)
        self.sampler = PathSampler(config.seed, config.frame_index)
        self.any_emission = bool(np.any(self.materials.emission > 0))
        present = np.unique(self.object_material) if k else np.zeros(0, dtype=np.int64)
        self.any_glass = bool(np.any(self.materials.kind[present] == KIND_GLASS))
        self.cam_from_world = camera.cam_from_world
        self.inv_select = (1.0 / self.lights.select_prob).astype(np.float32)
        # material kind per object (+1 sentinel for misses); several kinds -> group hits by kind
        self.object_kind = np.append(self.materials.kind[self.object_material], np.int8(0)).astype(np.int64)
        self.multi_kind = np.unique(self.object_kind[:-1]).shape[0] > 1
        self.guides = "albedo" in config.aovs
        #: Embree traversal of the beauty's rays past the camera's, and of the camera rays (their hits are the
        #: Cryptomatte coverage, kept robust like every pixel-centre AOV)
        self.robust = config.traversal == "robust"
        self.robust_primary = self.robust or "crypto" in config.aovs
        self.first_hit_albedo = self.materials.first_hit_albedo() if self.guides else None
        #: the lights as ``kernels.nee_lights`` reads them (compiled kernels only)
        self.light_kernel_tables = self.lights.kernel_tables() if kernels.ACTIVE else None
        #: a textured dome's arrays for the kernels (``LightTable.env_kernel_tables``)
        self.env_kernel_tables = self.lights.env_kernel_tables() if kernels.ACTIVE else None
        #: the triangle table as ``kernels.interact`` reads it (one row per triangle; compiled kernels only)
        self.surface_rows = None
        if kernels.ACTIVE:
            t = self.table
            self.surface_rows = kernels.pack_surfaces(t.p0, t.e1, t.e2, t.ng, t.n0, t.dn1, t.dn2, t.offset)



@dataclass
class PathState:
    """Live path state; columns are paths.

    Attributes
    ----------
    slot : (n,) int64
        Slot of the path's sample in the pass (unique): its column of ``PassSamples``.
    keys : (n,) uint64
        Sample identity for ``PathSampler``.
    beta : (3, n) float32
        Path throughput.
    radiance : (3, n) float32
        Radiance gathered so far (written to the slot when the path ends).
    prev_pdf : (n,) float32
        Solid-angle pdf of the BSDF sample that made the current ray; 0 = camera ray or delta bounce.
    prev_ns : (3, n) float32 or None
        Shading normal of the previous vertex (dome MIS), kept only with an untextured dome light.
    eta_scale : (n,) float32 or None
        Product of eta^2 over refractions (Russian roulette), kept only with glass.
    """

    slot: np.ndarray
    keys: np.ndarray
    beta: np.ndarray
    radiance: np.ndarray
    prev_pdf: np.ndarray
    prev_ns: np.ndarray | None
    eta_scale: np.ndarray | None

    def __len__(self) -> int:
        return int(self.slot.shape[0])

    def take(self, index: np.ndarray) -> PathState:
        """The paths ``index`` (n,) int64 (copies)."""
        return PathState(*(None if getattr(self, f.name) is None else vec.take(getattr(self, f.name), index)
                           for f in fields(self)))  # fmt: skip

    def slice(self, rows: slice) -> PathState:
        """The paths ``rows`` (views: in-place updates reach this state)."""
        return PathState(*(None if getattr(self, f.name) is None else getattr(self, f.name)[..., rows]
                           for f in fields(self)))  # fmt: skip

    @staticmethod
    def concat(parts: list[PathState]) -> PathState:
        out = []
        for f in fields(PathState):
            values = [getattr(q, f.name) for q in parts]
            out.append(None if values[0] is None else np.concatenate(values, axis=-1))
        return PathState(*out)


@dataclass
class Wavefront:
    """Paths in flight and the rays they trace next.

    Attributes
    ----------
    paths : PathState
    origins, directions : (3, m) float32
        The rays.
    tmax : (m,) float64 or float
        Ray extents (camera rays: to the far plane; later bounces: ``inf``).
    live : (m,) int64 or None
        Ray ``i`` belongs to path ``live[i]`` (paths are compacted lazily, after
        the next intersection); None: rays and paths are aligned.
    """

    paths: PathState
    origins: np.ndarray
    directions: np.ndarray
    tmax: np.ndarray | float
    live: np.ndarray | None


@dataclass
class PassSamples:
    """Per-sample arrays of one sample pass (column = slot).

    Attributes
    ----------
    pixel : (n,) int64
        Tile-local pixel of each sample.
    weight : (n,) float32
        Filter weight.
    radiance : (3, n) float32
        Radiance estimate, written as paths end.
    primary_hit : (n,) bool or None
        The camera ray hit an object (set at depth 0).
    albedo, normal : (3, n) float32 or None
        First-hit albedo and shading normal (zeros on a miss), only with the ``albedo`` AOV.
    offset : (n, 2) float64 or None
        Position inside the pixel, only with a splatting filter (``film.TileFilm.splat``).
    """

    pixel: np.ndarray
    weight: np.ndarray
    radiance: np.ndarray
    primary_hit: np.ndarray | None = None
    albedo: np.ndarray | None = None
    normal: np.ndarray | None = None
    offset: np.ndarray | None = None


@dataclass
class Scattered:
    """Paths after a scattering stage, aligned with the vertices they left.

    Attributes
    ----------
    paths : PathState
        ``beta``, ``prev_pdf`` (and ``prev_ns``, ``eta_scale``) updated.
    directions : (3, n) float32
        Directions of the next rays.
    alive : (n,) bool
        Paths that continue.
    side : (n,) float32
        +1 where the next ray leaves on the side of the face-forward geometric normal, -1 (refraction) against it.
    """

    paths: PathState
    directions: np.ndarray
    alive: np.ndarray
    side: np.ndarray

    @staticmethod
    def concat(parts: list[Scattered]) -> Scattered:
        """The parts' columns in order (one part: itself)."""
        if len(parts) == 1:
            return parts[0]
        return Scattered(
            PathState.concat([q.paths for q in parts]),
            np.concatenate([q.directions for q in parts], axis=1),
            np.concatenate([q.alive for q in parts]),
            np.concatenate([q.side for q in parts]),
        )


def add_columns(target: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
    """``target[:, cols] += values`` for unique ``cols`` (per row: 1-D fancy indexing is faster)."""
    for comp in range(target.shape[0]):  # three components
        target[comp, cols] += values[comp]


def end_paths(sample_radiance: np.ndarray, paths: PathState, rows: np.ndarray | None) -> None:
    """Write the gathered radiance of ending paths (``rows`` of ``paths``, None = all) to their slots."""
    slot = paths.slot if rows is None else np.take(paths.slot, rows)
    radiance = paths.radiance if rows is None else vec.take(paths.radiance, rows)
    for comp in range(3):  # three components
        sample_radiance[comp, slot] = radiance[comp]
