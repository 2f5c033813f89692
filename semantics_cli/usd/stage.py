"""Read a USD stage into the numpy scene model (:mod:`semantics_cli.model.scene`).

:class:`StageScene` owns one opened ``Usd.Stage`` and turns it, one time code at
a time, into a :class:`~semantics_cli.model.scene.FrameScene` of world-space triangles,
plus cameras and stage metadata. Nothing outside ``semantics_cli/usd/`` sees pxr.

This module is the facade: opening, metadata, frames and the caching below;
two parts of the facade live beside it (:class:`StageScene` inherits them):
:mod:`semantics_cli.usd.stage_subdivision` (each subdivision mesh's level per
frame, its cage and refined mesh) and :mod:`semantics_cli.usd.stage_info`
(cameras, render settings, world bounds, ``info``); :mod:`semantics_cli.usd.soup`
joins a frame's placed groups into one soup or keeps them instanced (the
instancing mode), :mod:`semantics_cli.usd.time_range` reads a file's time range.
The rest of the reading is in its own modules, each with its part of the spec:

* :mod:`semantics_cli.usd.traversal`: what is an object (the object table:
  traversal, purpose, visibility, native instances, PointInstancers, labels);
* :mod:`semantics_cli.usd.instancing`: where each object's copies are per frame;
* :mod:`semantics_cli.usd.geometry`: meshes, implicit gprims, curves and points as triangles
  (:mod:`semantics_cli.usd.primvars`: their primvars per corner, their materialBind subsets);
* :mod:`semantics_cli.usd.subdivision`: subdivision meshes refined to the limit,
  at the level this facade chooses per prim and frame
  (:func:`~semantics_cli.model.subdiv.levels.choose_level`, the camera given to
  :meth:`StageScene.frame`, the stage's :class:`~semantics_cli.model.subdiv.levels.SubdivisionOptions`);
* :mod:`semantics_cli.usd.skinning`: UsdSkel deformation of skinned prims
  (points, normals, rigid transforms), applied before the prims are placed, so
  every consumer of a frame sees the skinned geometry;
* :mod:`semantics_cli.usd.materials`: which material each object and face shows (read once while static;
  :mod:`semantics_cli.usd.shading`, :mod:`semantics_cli.usd.network`, :mod:`semantics_cli.usd.materialx`);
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
A static subdivision mesh keeps its refined triangles for the level it got; when
the camera moves and its level changes, the static objects are placed again.
A skinned prim is dynamic only when its deformation may vary (animated joints
or blend-shape weights, varying influences or transforms between skeleton and
prim); :attr:`StageScene.skinning_seconds` is the time its skinning took.
One ``UsdGeom.XformCache`` is made per frame.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pxr import Tf, Usd, UsdGeom  # the package __init__ registered our plugin first

from semantics_cli.errors import SceneError
from semantics_cli.io.textures import cache_footprint
from semantics_cli.model import camera as camera_model
from semantics_cli.model import memory as memmodel
from semantics_cli.model import mesh as meshlib
from semantics_cli.model import scene
from semantics_cli.model.subdiv.levels import SubdivisionOptions
from semantics_cli.model.textures import TextureNode
from semantics_cli.usd.curves import curves_note, merge_curve_sets
from semantics_cli.usd.diagnostics import diagnostic_lines, tf_error_message, trap, usd_errors
from semantics_cli.usd.geometry import GprimReader, Local, Placed, place_copies
from semantics_cli.usd.instancing import Frame
from semantics_cli.usd.materials import MaterialLibrary, attach_materials
from semantics_cli.usd.points import points_note
from semantics_cli.usd.soup import (  # the instancing mode: re-exported
    INSTANCE_MIN_TRIANGLES,
    INSTANCING_ENV,
    INSTANCING_MODES,
    Block,
    Soup,
    instancing_mode,
)
from semantics_cli.usd.stage_info import StageQueries
from semantics_cli.usd.stage_subdivision import SubdivisionLevels
from semantics_cli.usd.time_range import authored_time_range
from semantics_cli.usd.traversal import Group, ObjectTable, Source

__all__ = ["INSTANCE_MIN_TRIANGLES", "INSTANCING_ENV", "INSTANCING_MODES", "StageScene", "authored_time_range",
           "instancing_mode"]


class StageScene(SubdivisionLevels, StageQueries):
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

    def __init__(self, stage, tessellation: meshlib.Tessellation, warnings: list[str],
                 subdivision: SubdivisionOptions | None = None, instancing: str = "auto"):
        self._stage = stage
        self.tessellation = tessellation
        #: see :data:`INSTANCING_MODES`
        self.instancing = instancing_mode(instancing)
        self._instanced: dict[str, bool] = {}  # source key -> whether its copies are instanced (decided once)
        self.warnings: list[str] = []
        self._seen: set[str] = set()
        self._add_warnings(warnings)
        self._static_block: Block | None = None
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
            self._add_warnings(curves_note([src.kind for src in self._table.sources.values()],
                                           [src.name for src in self._table.sources.values()],
                                           tessellation.curve_tolerance))
            self._add_warnings(points_note([src.kind for src in self._table.sources.values()],
                                           [src.name for src in self._table.sources.values()], tessellation))
            # the materials first: they name the primvars the geometry reader reads per corner
            self._library = MaterialLibrary(stage, self._table.groups, len(self._table.paths))
            self._add_warnings(self._library.read(self.start_time)[2])
            self._reader = GprimReader(tessellation, self._library.primvar_names)
            self._add_warnings(diagnostic_lines(caught))
        self._init_subdivision(subdivision or SubdivisionOptions())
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
        self._source_objects: dict[str, list[slice]] = {}  # source key -> the object ranges of its groups
        for g in table.groups:  # loop over groups
            self._source_objects.setdefault(g.source.key, []).append(slice(g.first, g.first + g.count))
        for g in table.groups:  # loop over groups
            self._copies[g.source.key] = self._copies.get(g.source.key, 0) + g.count

    # ------------------------------------------------------------ opening
    @classmethod
    def open(cls, path: str | Path, tessellation: meshlib.Tessellation | None = None,
             subdivision: SubdivisionOptions | None = None, instancing: str | None = None) -> StageScene:
        """Open a USD file (usd, usda, usdc, usdz).

        Parameters
        ----------
        path : str or Path
        tessellation : semantics_cli.model.mesh.Tessellation, optional
            Resolution of implicit gprims and crease angle (defaults: 32 slices,
            16 stacks, 30 degrees).
        subdivision : semantics_cli.model.subdiv.levels.SubdivisionOptions, optional
            How subdivision surfaces are refined (default: automatic levels; see
            :meth:`set_subdivision`).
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
        return cls(stage, tessellation, lines, subdivision, instancing_mode(instancing))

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
        return [self._library.paths[i] for i in self._library.object_binding.tolist()]

    # --------------------------------------------------------- geometry
    def _local(self, src: Source, fr: Frame) -> tuple[Local | None, str | None]:
        """``src``'s local geometry at ``fr``: read once per frame, or once when static."""
        level = self._frame_levels.get(src.key, 0)
        if level > 0:
            return self._refined_local(src, fr, level)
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
        instanced = self._instances(g.source, local, fr)
        return place_copies(local, warning, mats, present, g.first, g.placement.paths, fr.time, instanced)

    def _instances(self, src: Source, local: Local | None, fr: Frame) -> bool:
        """Whether ``src``'s copies stay instanced (decided at its first geometry, then kept for the session).

        A subdivision surface is instanced as its refined limit mesh (one level per prim and frame, chosen
        from all its copies, so every copy shares it). Curves (their world-space CurveSets go with the soup),
        skinned prims (deformed per binding), prims with primvars (displayColor, texture coordinates:
        per-triangle corners the soup carries) or GeomSubset materials, and prims whose copies are bound to
        different materials or to one with connected inputs (textures read per triangle) or a cut-out or
        coverage opacity (``render/cutout.py`` continues rays per soup triangle) are always flattened: a
        prototype's triangles are shaded with one constant, opaque material.
        """
        if src.key in self._instanced:
            return self._instanced[src.key]
        if (local is None or self.instancing == "never" or local.curves is not None or src.skin is not None
                or local.primvars or local.tri_subset is not None):
            return False
        copies = self._copies.get(src.key, 1)
        decided = copies >= 2 and (self.instancing == "always"
                                   or copies * local.triangles.shape[0] >= INSTANCE_MIN_TRIANGLES)
        if decided:
            bindings = np.unique(np.concatenate([self._library.object_binding[r]
                                                 for r in self._source_objects[src.key]]))  # its groups
            materials, rows, _ = self._library.read(fr.time)
            row = int(rows[bindings[0]]) if bindings.size == 1 else -2
            decided = bindings.size == 1 and (row < 0 or not (materials[row].connections or materials[row].presence))
        self._instanced[src.key] = decided
        return decided

    @usd_errors
    def geometry_counts(self, time: float | None = None) -> memmodel.GeometryCounts:
        """What :meth:`frame` would build at ``time``, counted without building it (for the memory estimates).

        Per group (objects sharing a source and a placement): the source's triangles,
        vertices and authored polygon edges as read once (the read is cached for static
        sources, so the frame reuses it), and the number of objects placing it (the
        table's entries: instances absent at that frame included, an upper bound).
        No instance transform is evaluated and nothing is copied. ``instanced`` says which groups
        :meth:`frame` keeps instanced (the same decision, taken here if it was not yet).
        """
        fr = Frame(float(self.start_time if time is None else time))
        groups = self._table.groups
        tris = np.zeros(len(groups), np.int64)
        verts = np.zeros(len(groups), np.int64)
        edges = np.zeros(len(groups), np.int64)
        copies = np.zeros(len(groups), np.int64)
        instanced = np.zeros(len(groups), bool)
        with trap() as caught:
            for i, g in enumerate(groups):  # loop over groups (sources x placements), not over copies
                local, _ = self._local(g.source, fr)
                copies[i] = g.placement.count
                if local is not None:
                    instanced[i] = self._instances(g.source, local, fr)  # the decision frame() takes
                    tris[i] = local.triangles.shape[0]
                    verts[i] = local.points.shape[0]
                    edges[i] = (int(np.count_nonzero(local.polygon_edges)) if local.polygon_edges is not None
                                else 3 * tris[i])
            self._add_warnings(diagnostic_lines(caught))
        materials = self._library.read(fr.time)[0]
        keys = [key for m in materials for c in m.connections if isinstance(c.node, TextureNode)
                for key in c.node.image.keys]  # loop over the materials' connected inputs
        texture_bytes = cache_footprint(keys) if keys else 0
        return memmodel.GeometryCounts.of(tris, verts, edges, copies, len(self._table.paths), texture_bytes,
                                          instanced)

    def _check_fits(self, groups, fr: Frame) -> None:
        """Refuse, in one line, to flatten copies whose triangles cannot fit in the memory left.

        The last guard for what the estimates did not foresee (a stage opened without
        one, or memory taken by others since): the flattened soup is allocated all at
        once, and a kernel kill would leave no message and no output.
        """
        tris = verts = edges = 0
        for g in groups:  # loop over groups, not copies
            local = g.source.cached if g.source.cached is not None else fr.local.get(g.source.key)
            local = local[0] if local is not None else None
            if local is None or self._instances(g.source, local, fr):  # instanced copies are not flattened
                continue
            n = g.placement.count
            tris += n * local.triangles.shape[0]
            verts += n * local.points.shape[0]
            edges += n * (int(np.count_nonzero(local.polygon_edges)) if local.polygon_edges is not None
                          else 3 * local.triangles.shape[0])
        counts = memmodel.GeometryCounts.of([tris], [verts], [edges], [1], len(self._table.paths))
        need = memmodel.geometry_bytes(counts)
        free = memmodel.available_memory()
        if free and need > free:
            raise SceneError(
                f"{self.root_layer_path}: time {fr.time:g}: the flattened frame ({tris:,} triangles after instancing, "
                f"about {memmodel.format_size(need)}) does not fit in the {memmodel.format_size(free)} of memory "
                f"available: render fewer instances, or on a machine with more memory"
            )

    # ------------------------------------------------------------- frames
    @usd_errors
    def frame(self, time: float, camera: camera_model.Camera | None = None,
              levels: dict[str, int] | None = None) -> scene.FrameScene:
        """World-space triangles of every object at one time code.

        Parameters
        ----------
        time : float
            USD time code.
        camera : semantics_cli.model.camera.Camera, optional
            The camera the frame is seen by: automatic subdivision levels are
            chosen so refined edges project to about ``dicing_rate`` pixels in
            it (without one, automatic levels are
            :data:`~semantics_cli.model.subdiv.levels.LEVEL_WITHOUT_CAMERA`).
        levels : dict of str to int, optional
            Subdivision level per subdivision prim (keyed like
            ``FrameScene.subdivision_levels``), used instead of choosing:
            pass another frame's ``subdivision_levels`` to get the same refined
            topology (same triangles in the same order, only the points moved),
            e.g. for motion vectors at ``t ± step``, or the levels an encoding
            recorded. Prims not listed are chosen as usual.

        Returns
        -------
        semantics_cli.model.scene.FrameScene
            With its ``materials``, ``material_index`` (and ``tri_material`` where
            GeomSubsets bind materials), the primvars they read and the image source
            of their textures (:mod:`semantics_cli.usd.materials`); ``lights`` empty
            (see :func:`semantics_cli.usd.shading.read_lights`).
            ``subdivision_levels`` holds the level each subdivision prim got.
        """
        time = float(time)
        if not math.isfinite(time):
            raise SceneError(f"time code {time} is not finite")
        fr = Frame(time)
        table = self._table
        k = len(table.paths)
        with trap() as caught:
            t_sub = self._subdiv_reader.seconds
            self._frame_cages = {}
            subdiv_notes = self._choose_levels(fr, camera, levels)
            static_levels = tuple(sorted((key, lv) for key, lv in self._frame_levels.items()
                                         if self._subdiv_static[key]))
            if static_levels != self._static_levels:
                self._static_block = None  # a static prim's level changed (the camera moved)
                self._static_levels = static_levels
            for g in table.groups:  # read every source first (cached when static), then check the copies fit
                if self._static_block is None or not g.static:
                    self._local(g.source, fr)
            self._check_fits([g for g in table.groups if self._static_block is None or not g.static], fr)
            if self._static_block is None:
                static = Soup(Block.empty(k), self._library)
                for g in table.groups:
                    if g.static:
                        static.add(g, self._place_group(g, fr))
                self._static_block = static.block()
            soup = Soup(self._static_block, self._library)
            for g in table.groups:
                if not g.static:
                    soup.add(g, self._place_group(g, fr))
            labels = table.labels(fr.tc)
            taxonomies = table.taxonomies(fr.tc)
            materials, rows, material_warnings = self._library.read(time)
            soup.warnings.extend(subdiv_notes)
            soup.warnings.extend(fr.warnings)
            soup.warnings.extend(material_warnings)
            soup.warnings.extend(diagnostic_lines(caught))
        block = soup.block()
        self._frame_cages = {}
        self.subdivision_seconds = self._subdiv_reader.seconds - t_sub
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
        fs = scene.FrameScene(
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
            subdivision_levels={self._subdiv_sources[key].name: lv for key, lv in self._frame_levels.items()},
            curves=merge_curve_sets(block.curves),
            curve_tris=block.curve_tris if block.curve_tris.any() else None,
            primvars=block.primvars,
            instances=block.instances,
        )
        attach_materials(fs, materials, rows, self._library.object_binding, block.tri_binding,
                         self._library.has_subsets)
        return fs
