"""What the path-tracing stages exchange: the frame's tables and the structure-of-arrays path state.

pbrt keeps its work items in ``workitems.h``; here they are:

* :class:`FrameContext` - the per-frame, read-only tables (materials, lights,
  sampler, filter, accelerator), built once per frame and per worker;
* :class:`PathState` - the live paths of a sample pass, one column per path;
* :class:`Wavefront` - those paths and the rays they trace next;
* :class:`PassSamples` - the per-sample outputs of a pass, for the film;
* :class:`Scattered` - what a scattering stage returns (next directions, who is alive).

Columns are paths; 3-vectors are ``(3, n)`` (``vec.py``). Stage functions are
in ``path_stages.py`` and ``scatter.py`` (the loop calling them in ``path.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from semantics_cli.model.camera import APERTURE_UNIT, Camera
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import kernels, manifold, vec
from semantics_cli.render.accel import AcceleratorLike
from semantics_cli.render.bsdf import KIND_GLASS, MaterialTable
from semantics_cli.render.caustics import CausticPaths
from semantics_cli.render.config import RenderConfig
from semantics_cli.render.film import PixelFilter
from semantics_cli.render.lights import LightTable
from semantics_cli.render.sampling import PathSampler
from semantics_cli.render.shading import SurfaceShading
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
        #: material row of each triangle (GeomSubsets may differ from their object's), + sentinel for misses
        tri_object = np.asarray(frame.tri_object, dtype=np.int64)
        if frame.tri_material is not None:
            tri_rows = self.materials.resolve(np.asarray(frame.tri_material, dtype=np.int64))
        else:
            tri_rows = self.object_material[tri_object] if k else np.zeros(0, dtype=np.int64)
        tri_rows = _with_prototype_rows(tri_rows, self.table, self.object_material)
        self.tri_material = np.append(tri_rows, self.materials.default_index).astype(np.int64)
        self.lights = LightTable.build(frame.lights, self.table.centre, self.table.radius, config.dome_sampling)
        self.hittable = self.lights.hittable
        self.dome = self.lights.dome
        self.filter = PixelFilter(config.filter)
        self.sampler = PathSampler(config.seed, config.frame_index)
        self.any_emission = bool(np.any(self.materials.emission > 0)) or any(
            m.connected("emissive_color") for m in frame.materials)
        present = np.flatnonzero(np.bincount(self.tri_material[:-1]))  # the rows used (O(t), not a sort)
        self.any_glass = bool(np.any(self.materials.kind[present] == KIND_GLASS))
        self.cam_from_world = camera.cam_from_world
        self.inv_select = (1.0 / self.lights.select_prob).astype(np.float32)
        # material kind per triangle (+1 sentinel for misses); several kinds -> group hits by kind
        self.tri_kind = np.append(self.materials.kind[tri_rows], np.int8(0)).astype(np.int64)
        self.object_kind = np.append(self.materials.kind[self.object_material], np.int8(0)).astype(np.int64)
        self.multi_kind = np.count_nonzero(np.bincount(self.tri_kind[:-1])) > 1
        #: the connected material inputs (textures, primvars, normal maps); None when every input is a constant
        shading = SurfaceShading(frame, self.materials, self.table)
        self.shading = shading if shading.active else None
        #: alpha-blended coverage surfaces: the path tracer's rays draw their chance of passing them
        presence = getattr(accel, "presence", None)
        self.coverage = presence is not None and bool(np.any(presence.tri_mode == 2))
        if hasattr(accel, "curve_triangles"):  # native curve hits need their tessellation's triangle only here
            accel.curve_triangles = bool(self.shading is not None or presence is not None or "hits" in config.aovs)
        #: ray cones (texture footprints) are followed when some material samples a texture
        self.cones = self.shading is not None and self.shading.textures is not None
        self.cone_start = camera_cone(camera)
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
            rows = getattr(accel, "surface_rows", None)  # the accelerator's, when it packed this table
            if rows is None or getattr(accel, "surfaces", None) is not t or rows.shape[0] != t.num_triangles + 1:
                rows = kernels.pack_surfaces(t.p0, t.e1, t.e2, t.ng, t.n0, t.dn1, t.dn2, t.offset)
            self.surface_rows = rows
        #: light paths for caustics (``caustics.CausticPaths``), None when the frame does not trace them
        self.caustics = CausticPaths.build(self)
        #: manifold NEE through glass (``manifold.ManifoldSolver``), None when the frame does not ask for it
        self.manifold = manifold.build(self)

    @property
    def warnings(self) -> tuple[str, ...]:
        """What rendering this frame approximates beyond the stage's own warnings: the lights' (ignored
        features, the fallback dome) and the textures' (images the cache reduced or could not read, for the
        BSDF inputs and for the cut-outs' opacity alike), each line once."""
        lines = list(self.lights.warnings)
        if self.shading is not None:
            lines.extend(self.shading.warnings)
        presence = getattr(self.accel, "presence", None)
        if presence is not None:
            lines.extend(presence.warnings)
        return tuple(dict.fromkeys(lines))



def camera_cone(camera: Camera) -> tuple[float, float]:
    """(width at the camera, spread angle) of a camera ray's cone: one pixel wide where it meets the scene.

    Perspective: width 0, spread = the vertical field of view per pixel row (small-angle); orthographic: the
    pixel's width in world units, spread 0.
    """
    if camera.is_orthographic:
        return float(camera.vertical_aperture * APERTURE_UNIT / camera.height), 0.0
    return 0.0, float(camera.vertical_aperture / camera.focal_length / camera.height)


def _with_prototype_rows(tri_rows: np.ndarray, table: SurfaceTable, object_material: np.ndarray) -> np.ndarray:
    """Material rows of the surface table's rows: the soup's, then each instanced prototype's triangles with its
    copies' material (one per prototype: readers instance only copies bound to one constant material)."""
    it = table.instances
    if it is None or not it.prototypes.meshes:
        return tri_rows
    protos = it.prototypes
    extra = [np.full(m.triangles.shape[0], object_material[protos.copies(p)[0]], dtype=np.int64)
             for p, m in enumerate(protos.meshes)]  # loop over prototypes
    return np.concatenate([np.asarray(tri_rows, dtype=np.int64), *extra])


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
    cone_width, cone_spread : (n,) float32 or None
        The ray cone of the path's current ray (width at its origin in world units, spread in radians), which
        chooses texture mip levels (``render/shading.py``); kept only when the frame has textures.
    lt_ratio : (n,) float64 or None
        The caustic light paths' MIS ratio so far (``caustics.py``), kept only when the frame traces them.
    mn_origin, mn_lift, mn_first : (3, n) float64 or None
        Manifold NEE (``manifold_nee.py``, kept only when the frame asks for it): the path's last opaque vertex,
        its ray-origin offset, and the first glass vertex after it.
    mn_pdf : (n,) float64 or None
        The BSDF strategy's pdf of the chain so far: the opaque vertex's sample pdf times the Fresnel choices'.
    mn_count : (n,) int32 or None
        Refractions since the last opaque vertex; -1 where no chain is followed (first hits, reflections).
    """

    slot: np.ndarray
    keys: np.ndarray
    beta: np.ndarray
    radiance: np.ndarray
    prev_pdf: np.ndarray
    prev_ns: np.ndarray | None
    eta_scale: np.ndarray | None
    cone_width: np.ndarray | None = None
    cone_spread: np.ndarray | None = None
    lt_ratio: np.ndarray | None = None
    mn_origin: np.ndarray | None = None
    mn_lift: np.ndarray | None = None
    mn_first: np.ndarray | None = None
    mn_pdf: np.ndarray | None = None
    mn_count: np.ndarray | None = None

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
