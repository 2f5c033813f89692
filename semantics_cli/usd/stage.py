"""Read a USD stage into the numpy scene model (:mod:`semantics_cli.model.scene`).

:class:`StageScene` owns one opened ``Usd.Stage`` and turns it, one time code at
a time, into a :class:`~semantics_cli.model.scene.FrameScene` of world-space triangles,
plus cameras and stage metadata. Nothing outside ``semantics_cli/usd/`` sees pxr.

This module is the facade: opening, metadata, frames and the caching below.
The rest of the reading is in its own modules, each with its part of the spec:

* :mod:`semantics_cli.usd.traversal`: what is an object (the object table:
  traversal, purpose, visibility, native instances, PointInstancers, labels);
* :mod:`semantics_cli.usd.instancing`: where each object's copies are per frame;
* :mod:`semantics_cli.usd.geometry`: meshes and implicit gprims as triangles;
* :mod:`semantics_cli.usd.skinning`: UsdSkel deformation of skinned prims
  (points, normals, rigid transforms), applied before the prims are placed, so
  every consumer of a frame sees the skinned geometry;
* :mod:`semantics_cli.usd.camera`: cameras and render settings;
* :mod:`semantics_cli.usd.diagnostics`: pxr diagnostics are trapped
  (``Tf.DiagnosticTrap``), never printed; they are reported as warnings
  prefixed ``usd:``.

Caching
-------
An object whose geometry attributes and placement (its own and every
ancestor's transform and visibility; for instances the instancer's
per-instance attributes) cannot vary over time is evaluated once and its
world triangles reused on every frame. Dynamic objects are re-evaluated, but
their source prim is read only if its own geometry varies (otherwise the
local-space triangles are reused and just placed again). A prototype shared by
many instances is read once per frame. :attr:`StageScene.stats` counts it.
A skinned prim is dynamic only when its deformation may vary (animated joints
or blend-shape weights, varying influences or transforms between skeleton and
prim); :attr:`StageScene.skinning_seconds` is the time its skinning took.
One ``UsdGeom.XformCache`` is made per frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdLux, UsdShade  # the package __init__ registered our plugin first

from semantics_cli.errors import SceneError
from semantics_cli.model import mesh as meshlib
from semantics_cli.model import scene
from semantics_cli.model.info import LightInfo, ObjectInfo, RenderSettings, StageInfo
from semantics_cli.usd import camera as usdcam
from semantics_cli.usd.curves import curves_note, merge_curve_sets
from semantics_cli.usd.diagnostics import diagnostic_lines, tf_error_message, trap, usd_errors
from semantics_cli.usd.geometry import IDENTITY, GprimReader, Local, Placed, place_copies, subdivision_warning
from semantics_cli.usd.instancing import Frame
from semantics_cli.usd.traversal import WORLD_PREDICATE, Group, ObjectTable, Source

__all__ = ["INSTANCE_MIN_TRIANGLES", "INSTANCING_MODES", "StageScene"]

#: A prototype whose copies hold at least this many triangles in all is kept instanced (``FrameScene.instances``:
#: its local triangles once, a transform per copy) instead of flattened into the soup; flattened, a triangle
#: costs 550-730 bytes across reader, coverage and Embree, so this is about 0.6 GB.
INSTANCE_MIN_TRIANGLES = 1 << 20
#: ``auto``: instance prototypes past :data:`INSTANCE_MIN_TRIANGLES`; ``always``: every prototype with two or more
#: copies; ``never``: flatten everything (the soup of every copy, as before instancing existed).
INSTANCING_MODES = ("auto", "always", "never")
#: Environment variable choosing the mode when :meth:`StageScene.open` is not told (commands inherit it).
INSTANCING_ENV = "SCENESEM_INSTANCING"


def instancing_mode(mode: str | None = None) -> str:
    """The instancing mode: ``mode``, else ``$SCENESEM_INSTANCING``, else ``auto``."""
    import os

    chosen = (mode or os.environ.get(INSTANCING_ENV, "") or "auto").strip().lower()
    if chosen not in INSTANCING_MODES:
        raise SceneError(f"instancing mode {chosen!r} (from {INSTANCING_ENV} or the caller): expected one of "
                         f"{', '.join(INSTANCING_MODES)}")
    return chosen


@dataclass
class _Block:
    """Placed groups concatenated: per-object transforms, bounds and presence, one triangle soup."""

    mats: np.ndarray  # (k, 4, 4)
    bounds: np.ndarray  # (k, 2, 3)
    present: np.ndarray  # (k,) bool
    vertices: np.ndarray  # (v, 3)
    triangles: np.ndarray  # (t, 3) int64 into vertices
    tri_object: np.ndarray  # (t,) int32
    normals: np.ndarray  # (v, 3)
    edge_mask: np.ndarray  # (t, 3) bool
    warnings: list[str]
    curve_tris: np.ndarray | None = None  # (t,) bool: the triangle tessellates a BasisCurves curve
    curves: list = field(default_factory=list)  # CurveSets (world space) of the placed curves prims
    instances: tuple[scene.InstancedMesh, ...] = ()  # copies kept out of the soup (see INSTANCE_MIN_TRIANGLES)

    @classmethod
    def empty(cls, k: int) -> _Block:
        """``k`` objects, none placed (identity transforms, NaN bounds, absent)."""
        return cls(
            np.tile(IDENTITY, (k, 1, 1)),
            np.full((k, 2, 3), np.nan),
            np.zeros(k, bool),
            np.zeros((0, 3)),
            np.zeros((0, 3), np.int64),
            np.zeros(0, np.int32),
            np.zeros((0, 3)),
            np.zeros((0, 3), dtype=bool),
            [],
            np.zeros(0, dtype=bool),
        )


_SOUP = ("vertices", "triangles", "tri_object", "normals", "edge_mask", "curve_tris")


class _Soup:
    """A :class:`_Block` being extended group by group (the block itself is not changed)."""

    def __init__(self, start: _Block):
        self.mats = start.mats.copy()
        self.bounds = start.bounds.copy()
        self.present = start.present.copy()
        self.parts: dict[str, list[np.ndarray]] = {name: [getattr(start, name)] for name in _SOUP}
        self.warnings = list(start.warnings)
        self.curves = list(start.curves)
        self.offset = start.vertices.shape[0]
        self.tri_offset = start.triangles.shape[0]
        self.edge_offset = int(np.count_nonzero(start.edge_mask))
        self.instances = list(start.instances)

    def add(self, g: Group, placed: Placed) -> None:
        s = slice(g.first, g.first + g.count)
        self.mats[s], self.bounds[s], self.present[s] = placed.mats, placed.bounds, placed.present
        self.warnings.extend(placed.warnings)
        if placed.prototype is not None:  # instanced: the copies stay out of the soup, which keeps its order
            local = placed.prototype
            self.instances.append(scene.InstancedMesh(
                local.points, local.triangles, local.normals, placed.copy_object, local.polygon_edges,
                self.offset, self.tri_offset, self.edge_offset))
            return
        nt = placed.triangles.shape[0]
        edge_mask = placed.edge_mask if placed.edge_mask is not None else np.ones((nt, 3), dtype=bool)
        curve_tris = np.full(nt, bool(placed.curves))
        for name, part in zip(
            _SOUP,
            (placed.vertices, placed.triangles + self.offset, placed.tri_object, placed.normals, edge_mask,
             curve_tris),
            strict=True,
        ):
            self.parts[name].append(part)
        self.curves.extend(placed.curves)
        self.offset += placed.vertices.shape[0]
        self.tri_offset += nt
        self.edge_offset += int(np.count_nonzero(edge_mask))

    def block(self) -> _Block:
        parts = {name: np.concatenate(arrays) for name, arrays in self.parts.items()}
        return _Block(self.mats, self.bounds, self.present, warnings=self.warnings, curves=self.curves,
                      instances=tuple(self.instances), **parts)


def authored_time_range(path: str | Path) -> tuple[float, float] | None:
    """The time range a USD file authors, as :attr:`StageScene.authored_range`, without composing the stage.

    A stage's range is its root layer's ``startTimeCode``/``endTimeCode`` (both
    must be authored), so reading that one layer is enough. None when either is
    missing or the file cannot be read (opening it later reports why).
    """
    with trap() as caught:
        try:
            layer = Sdf.Layer.FindOrOpen(str(path))
        except Tf.ErrorException:
            layer = None
        caught.Clear()
    if layer is None or not (layer.HasStartTimeCode() and layer.HasEndTimeCode()):
        return None
    return float(layer.startTimeCode), float(layer.endTimeCode)


class StageScene:
    """One opened USD stage, read frame by frame into :class:`~semantics_cli.model.scene.FrameScene`.

    Use :meth:`open`; the constructor is internal.

    Attributes
    ----------
    warnings : list of str
        Every distinct warning seen so far (open, traversal, frames).
    stats : dict of str to int
        ``static_objects`` / ``dynamic_objects`` (objects whose world triangles
        are cached / re-evaluated), ``prim_reads`` (times geometry was read
        from a USD prim), ``frames`` (frames built), ``sources`` (distinct prims
        read), ``groups``, ``instanced_objects`` (objects of the last frame drawn
        as instanced copies, see :data:`INSTANCE_MIN_TRIANGLES`).
    tessellation : semantics_cli.model.mesh.Tessellation
    """

    def __init__(self, stage, tessellation: meshlib.Tessellation, warnings: list[str], instancing: str = "auto"):
        self._stage = stage
        self.tessellation = tessellation
        #: see :data:`INSTANCING_MODES`
        self.instancing = instancing_mode(instancing)
        self._instanced: dict[str, bool] = {}  # source key -> whether its copies are instanced (decided once)
        self.warnings: list[str] = []
        self._seen: set[str] = set()
        self._add_warnings(warnings)
        self._reader = GprimReader(tessellation)
        self._static_block: _Block | None = None
        self._cameras: list[str] | None = None
        self.stats = {
            "static_objects": 0,
            "dynamic_objects": 0,
            "prim_reads": 0,
            "frames": 0,
            "sources": 0,
            "groups": 0,
        }
        with trap() as caught:
            self._table = ObjectTable(stage, self.root_layer_path)
            self._add_warnings(self._table.warnings)
            self._add_warnings(subdivision_warning([src.prim for src in self._table.sources.values()],
                                                   [src.name for src in self._table.sources.values()]))
            self._add_warnings(curves_note([src.kind for src in self._table.sources.values()],
                                           [src.name for src in self._table.sources.values()],
                                           tessellation.curve_tolerance))
            self._add_warnings(diagnostic_lines(caught))
        table = self._table
        static = int(np.count_nonzero(~table.dynamic))
        self.stats.update(
            static_objects=static,
            dynamic_objects=len(table.paths) - static,
            sources=len(table.sources),
            groups=len(table.groups),
            instanced_objects=0,
        )
        self._paths = tuple(table.paths)  # the object table as every frame and caller shares it
        self._anchors = tuple(table.anchors)
        self._copies: dict[str, int] = {}  # source key -> objects drawing it (over every group)
        for g in table.groups:  # loop over groups
            self._copies[g.source.key] = self._copies.get(g.source.key, 0) + g.count

    # ------------------------------------------------------------ opening
    @classmethod
    def open(cls, path: str | Path, tessellation: meshlib.Tessellation | None = None,
             instancing: str | None = None) -> StageScene:
        """Open a USD file (usd, usda, usdc, usdz).

        Parameters
        ----------
        path : str or Path
        tessellation : semantics_cli.model.mesh.Tessellation, optional
            Resolution of implicit gprims and crease angle (defaults: 32 slices,
            16 stacks, 30 degrees).
        instancing : {"auto", "always", "never"}, optional
            Which copies of a prototype frames keep instanced (:data:`INSTANCING_MODES`; default
            ``$SCENESEM_INSTANCING`` or ``auto``).

        Returns
        -------
        StageScene

        Raises
        ------
        SceneError
            The file is missing, a directory, not USD, or cannot be parsed.
        """
        tessellation = tessellation or meshlib.Tessellation()
        p = Path(path)
        if not p.exists():
            raise SceneError(f"USD file not found: {p}")
        if p.is_dir():
            raise SceneError(f"{p} is a directory, not a USD file")
        with trap() as caught:
            try:
                stage = Usd.Stage.Open(str(p), Usd.Stage.LoadAll)
            except Tf.ErrorException as exc:
                caught.Clear()
                raise SceneError(f"cannot open USD stage {p}: {tf_error_message(exc)}") from None
            lines = diagnostic_lines(caught)
        if stage is None:
            detail = lines[0][5:] if lines else "not a USD file"
            raise SceneError(f"cannot open USD stage {p}: {detail}")
        return cls(stage, tessellation, lines, instancing_mode(instancing))

    def _add_warnings(self, lines) -> None:
        for line in lines:
            if line not in self._seen:
                self._seen.add(line)
                self.warnings.append(line)

    # ----------------------------------------------------------- metadata
    @property
    def stage(self):
        """The ``Usd.Stage`` (for other ``semantics_cli.usd`` modules only)."""
        return self._stage

    @property
    def start_time(self) -> float:
        return float(self._stage.GetStartTimeCode())

    @property
    def end_time(self) -> float:
        return float(self._stage.GetEndTimeCode())

    @property
    def has_authored_range(self) -> bool:
        return bool(self._stage.HasAuthoredTimeCodeRange())

    @property
    def authored_range(self) -> tuple[float, float] | None:
        """(start, end) when the stage authors its time range, else None (what ``--frames`` is checked against)."""
        return (self.start_time, self.end_time) if self.has_authored_range else None

    @property
    def time_codes_per_second(self) -> float:
        return float(self._stage.GetTimeCodesPerSecond())

    @property
    def frames_per_second(self) -> float:
        return float(self._stage.GetFramesPerSecond())

    @property
    def up_axis(self) -> str:
        """``"Y"`` or ``"Z"``."""
        return str(UsdGeom.GetStageUpAxis(self._stage))

    @property
    def meters_per_unit(self) -> float:
        return float(UsdGeom.GetStageMetersPerUnit(self._stage))

    @property
    def root_layer_path(self) -> str:
        layer = self._stage.GetRootLayer()
        return layer.realPath or layer.identifier

    @property
    def skinning_seconds(self) -> float:
        """Time spent skinning (UsdSkel queries and the deformation maths) in every frame built so far."""
        return self._table.skinning.seconds

    # ------------------------------------------------------ object table
    @property
    def objects(self) -> tuple[str, ...]:
        """Object paths, the same for every frame (index = object id)."""
        return self._paths

    @property
    def anchors(self) -> tuple[str, ...]:
        """Per object, the editable prim its encoding is authored on."""
        return self._anchors

    @usd_errors
    def material_binding_paths(self) -> list[str]:
        """Per object, the path of its bound material (all-purpose binding), '' if none."""
        out: list[str] = []
        for g in self._table.groups:
            material, _ = UsdShade.MaterialBindingAPI(g.rep_prim).ComputeBoundMaterial()
            path = str(material.GetPath()) if material else ""
            out.extend([path] * g.count)
        return out

    # --------------------------------------------------------- geometry
    def _local(self, src: Source, fr: Frame) -> tuple[Local | None, str | None]:
        """``src``'s local geometry at ``fr``: read once per frame, or once when static."""
        if not src.varying and src.cached is not None:
            return src.cached
        if src.key in fr.local:
            return fr.local[src.key]
        self.stats["prim_reads"] += 1
        if src.skin is None:
            result = self._reader.read(src.prim, src.kind, src.name, fr.tc)
        else:
            skin = src.skin.evaluate(fr.tc, fr.xf)
            local, warning = self._reader.read(src.prim, src.kind, src.name, fr.tc, deformed=skin.deformed)
            result = (local, warning or skin.warning)
        if not src.varying:
            src.cached = result
        fr.local[src.key] = result
        return result

    def _place_group(self, g: Group, fr: Frame) -> Placed:
        local, warning = self._local(g.source, fr)
        mats, present = fr.place(g.placement)
        if g.source.skin is not None and g.source.skin.rigid:
            rigid = g.source.skin.evaluate(fr.tc, fr.xf).rigid  # a rigid binding moves the prim as a whole
            if rigid is not None:
                mats = mats @ rigid
        instanced = self._instances(g.source, local)
        return place_copies(local, warning, mats, present, g.first, g.placement.paths, fr.time, instanced)

    def _instances(self, src: Source, local: Local | None) -> bool:
        """Whether ``src``'s copies stay instanced (decided at its first geometry, then kept for the session).

        Curves (their world-space CurveSets go with the soup) and skinned prims (deformed per binding) are
        always flattened.
        """
        if src.key in self._instanced:
            return self._instanced[src.key]
        if local is None or self.instancing == "never" or local.curves is not None or src.skin is not None:
            return False
        copies = self._copies.get(src.key, 1)
        decided = copies >= 2 and (self.instancing == "always"
                                   or copies * local.triangles.shape[0] >= INSTANCE_MIN_TRIANGLES)
        self._instanced[src.key] = decided
        return decided

    # ------------------------------------------------------------- frames
    @usd_errors
    def frame(self, time: float) -> scene.FrameScene:
        """World-space triangles of every object at one time code.

        Parameters
        ----------
        time : float
            USD time code.

        Returns
        -------
        semantics_cli.model.scene.FrameScene
            ``materials`` is empty and ``material_index`` all -1 (filled by the
            materials module from :meth:`material_binding_paths`); ``lights`` empty.
        """
        time = float(time)
        if not math.isfinite(time):
            raise SceneError(f"time code {time} is not finite")
        fr = Frame(time)
        table = self._table
        k = len(table.paths)
        with trap() as caught:
            if self._static_block is None:
                static = _Soup(_Block.empty(k))
                for g in table.groups:
                    if g.static:
                        static.add(g, self._place_group(g, fr))
                self._static_block = static.block()
            soup = _Soup(self._static_block)
            for g in table.groups:
                if not g.static:
                    soup.add(g, self._place_group(g, fr))
            labels = table.labels(fr.tc)
            taxonomies = table.taxonomies(fr.tc)
            soup.warnings.extend(fr.warnings)
            soup.warnings.extend(diagnostic_lines(caught))
        block = soup.block()
        warnings = list(dict.fromkeys(block.warnings))
        self._add_warnings(warnings)
        self.stats["frames"] += 1
        tri_object = block.tri_object.astype(np.int32, copy=False)
        present = block.present
        drawn = np.bincount(tri_object, minlength=k)[:k] > 0
        for mesh in block.instances:  # loop over instanced prototypes
            drawn[mesh.copy_object] = True
        present &= drawn
        self.stats["instanced_objects"] = sum(m.num_copies for m in block.instances)  # loop over prototypes
        dynamic = table.dynamic.copy()
        all_tris = block.triangles.astype(np.int64, copy=False)
        tri_idx, edge_idx = np.nonzero(block.edge_mask)
        edges = np.stack([all_tris[tri_idx, edge_idx], all_tris[tri_idx, (edge_idx + 1) % 3]], axis=1)
        return scene.FrameScene(
            time=time,
            paths=self._paths,
            anchors=self._anchors,
            vertices=block.vertices,
            triangles=all_tris,
            tri_object=tri_object,
            world_from_object=block.mats,
            bounds=block.bounds,
            present=present,
            material_index=np.full(k, -1, dtype=np.int32),
            normals=block.normals,
            materials=(),
            labels=labels,
            lights=(),
            taxonomies=taxonomies,
            dynamic=dynamic,
            warnings=warnings,
            edges=edges,
            edge_object=tri_object[tri_idx],
            curves=merge_curve_sets(block.curves),
            curve_tris=block.curve_tris if block.curve_tris.any() else None,
            instances=block.instances,
        )

    # ------------------------------------------------------------ cameras
    @usd_errors
    def cameras(self) -> list[str]:
        """Paths of every UsdGeom.Camera (instance proxies included), in traversal order."""
        if self._cameras is None:
            self._cameras = usdcam.camera_paths(self._stage)
        return list(self._cameras)

    @usd_errors
    def camera(
        self, path: str, time: float, width: int, height: int, conform: str = "expand"
    ) -> scene.Camera:
        """A camera at a time code, its aperture conformed to ``width / height``.

        Parameters
        ----------
        path : str
            Camera prim path.
        time : float
        width, height : int
            Image resolution in pixels.
        conform : str
            One of :data:`semantics_cli.model.scene.CONFORM_POLICIES`.

        Returns
        -------
        semantics_cli.model.scene.Camera
            ``world_from_cam`` is rigid: like ``Gf.Frustum`` (USD's own frustum,
            ``SetPositionAndRotationFromMatrix``), the scale and shear of the
            camera's transform are dropped, so clipping range and orthographic
            window stay in world units under a scaled ancestor.

        Raises
        ------
        SceneError
            Unknown path (the message lists the stage's cameras), bad resolution,
            bad policy or a degenerate camera.
        """
        prim = usdcam.camera_prim(self._stage, path)
        if prim is None:
            available = ", ".join(self.cameras()) or "none"
            raise SceneError(f"no camera {path!r} in {self.root_layer_path} (cameras: {available})")
        return usdcam.camera_at(prim, path, time, width, height, conform)

    @usd_errors
    def render_settings(self) -> RenderSettings | None:
        """The stage's UsdRender.Settings (the nominated one, else the first found); None when it has none."""
        return usdcam.read_render_settings(self._stage)

    # ------------------------------------------------------- info, bounds
    @usd_errors
    def bounds_world(self, time: float) -> np.ndarray:
        """Stage world bounds at a time code (default and render purposes).

        From ``UsdGeom.BBoxCache``; when that is empty or not finite (e.g. a
        mesh with infinite points) the union of this reader's object bounds at
        that frame is used instead.

        Returns
        -------
        (2, 3) float64
            Min and max corners; all NaN when nothing has bounds.
        """
        cache = UsdGeom.BBoxCache(Usd.TimeCode(float(time)), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
        with trap() as caught:
            rng = cache.ComputeWorldBound(self._stage.GetPseudoRoot()).ComputeAlignedRange()
            caught.Clear()
        if not rng.IsEmpty():
            box = np.array([rng.GetMin(), rng.GetMax()], dtype=np.float64)
            if np.isfinite(box).all():
                return box
        fs = self.frame(time)
        b = fs.bounds[fs.present]
        if b.shape[0] == 0:
            return np.full((2, 3), np.nan)
        return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])

    @usd_errors
    def info(self) -> StageInfo:
        """What ``scenesem info`` reports: metadata, cameras and objects at the start time, materials, lights."""
        t0 = self.start_time
        fs = self.frame(t0)
        tri_counts = np.bincount(fs.tri_object, minlength=fs.num_objects)
        for mesh in fs.instances:  # loop over instanced prototypes
            tri_counts[mesh.copy_object] += mesh.triangles.shape[0]
        objects = [
            ObjectInfo(
                path=fs.paths[k],
                anchor=fs.anchors[k],
                type=str(self._table.groups[self._table.object_group[k]].source.kind),
                triangles=int(tri_counts[k]),
                present=bool(fs.present[k]),
                dynamic=bool(fs.dynamic[k]),
            )
            for k in range(fs.num_objects)
        ]
        cameras = [usdcam.camera_summary(self._stage, path, t0) for path in self.cameras()]
        materials, lights = [], []
        for prim in self._stage.Traverse(WORLD_PREDICATE):
            if prim.IsA(UsdShade.Material):
                materials.append(str(prim.GetPath()))
            if prim.HasAPI(UsdLux.LightAPI):
                lights.append(LightInfo(path=str(prim.GetPath()), type=str(prim.GetTypeName())))
        box = self.bounds_world(t0)
        return StageInfo(
            path=self.root_layer_path,
            start_time=self.start_time,
            end_time=self.end_time,
            has_authored_range=self.has_authored_range,
            time_codes_per_second=self.time_codes_per_second,
            frames_per_second=self.frames_per_second,
            up_axis=self.up_axis,
            meters_per_unit=self.meters_per_unit,
            cameras=cameras,
            render_settings=self.render_settings(),
            objects=objects,
            materials=materials,
            lights=lights,
            bounds=box.tolist() if np.isfinite(box).all() else None,
            stats=dict(self.stats),
            warnings=list(self.warnings),
        )
