"""The subdivision side of :class:`~semantics_cli.usd.stage.StageScene`: which level each subdivision mesh gets.

:class:`SubdivisionLevels` is a part of the stage facade (a mixin: it uses the
facade's object table, reader, stats and warnings): it finds the stage's
subdivision meshes, reads their cages (once when static), chooses each prim's
level per frame (:func:`~semantics_cli.model.subdiv.levels.choose_level`, the
frame's face budget) and refines them to the limit (cached per static prim and
level); :mod:`semantics_cli.usd.subdivision` does the reading and refining.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model import camera as camera_model
from semantics_cli.model.subdiv.levels import (
    SubdivisionOptions,
    choose_level,
    faces_table,
    fit_frame_budget,
    screen_edge_pixels,
)
from semantics_cli.usd.geometry import Local, subdivision_warning
from semantics_cli.usd.instancing import Frame
from semantics_cli.usd.subdivision import Cage, SubdivisionReader, is_subdivision, refined_primvars
from semantics_cli.usd.traversal import Group, Source

__all__ = ["SubdivisionLevels"]


class SubdivisionLevels:
    """Subdivision levels and refined meshes of a :class:`~semantics_cli.usd.stage.StageScene` (see the module)."""

    def _init_subdivision(self, options: SubdivisionOptions) -> None:
        self._subdiv_reader = SubdivisionReader()
        self._subdiv_sources = {key: src for key, src in self._table.sources.items()
                                if src.kind == "Mesh" and is_subdivision(src.prim)}
        self._subdiv_groups: dict[str, list[Group]] = {key: [] for key in self._subdiv_sources}
        for g in self._table.groups:
            if g.source.key in self._subdiv_groups:
                self._subdiv_groups[g.source.key].append(g)
        self._subdiv_static = {key: all(g.static for g in groups) for key, groups in self._subdiv_groups.items()}
        self._static_cages: dict[str, tuple[Cage | None, list[str]]] = {}
        self._refined_cache: dict[tuple[str, int], tuple[Local | None, str | None]] = {}
        self._frame_cages: dict[str, tuple[Cage | None, list[str]]] = {}
        self._frame_levels: dict[str, int] = {}
        self._static_levels: tuple = ()
        self.subdivision_seconds = 0.0
        self.set_subdivision(options)

    @property
    def subdivision(self) -> SubdivisionOptions:
        """How subdivision surfaces are refined (:meth:`set_subdivision`)."""
        return self._subdivision

    def set_subdivision(self, options: SubdivisionOptions) -> None:
        """Choose how subdivision surfaces are refined from the next frame on.

        Automatic levels by default; ``SubdivisionOptions(level=0)`` reads them
        as their control cage, ``level=N`` refines every one N times. The
        stage's warnings gain one line saying which (the approximation made).
        """
        self._subdivision = options
        self._static_block = None
        self._static_levels = ()
        self._add_warnings(subdivision_warning([src.prim for src in self._subdiv_sources.values()],
                                               [src.name for src in self._subdiv_sources.values()], options))

    @property
    def subdivision_prims(self) -> tuple[str, ...]:
        """The names (``FrameScene.subdivision_levels`` keys) of the stage's subdivision meshes."""
        return tuple(src.name for src in self._subdiv_sources.values())

    def _cage(self, src: Source, fr: Frame) -> tuple[Cage | None, list[str]]:
        """``src``'s cage at ``fr``: read once per frame, or once when static."""
        static = self._subdiv_static[src.key] and not src.varying
        if static and src.key in self._static_cages:
            return self._static_cages[src.key]
        if src.key not in self._frame_cages:
            self.stats["prim_reads"] += 1
            points, notes = None, []
            if src.skin is not None:  # a skinned subdivision mesh: its skinned points are the cage's
                skin = src.skin.evaluate(fr.tc, fr.xf)
                points = None if skin.deformed is None else skin.deformed.points
                notes = [skin.warning] if skin.warning else []
            cage, more = self._subdiv_reader.cage(src.prim, src.name, fr.tc, points)
            self._frame_cages[src.key] = (cage, notes + more)
        if static:
            self._static_cages[src.key] = self._frame_cages[src.key]
        return self._frame_cages[src.key]

    def _choose_levels(self, fr: Frame, camera: camera_model.Camera | None, levels: dict[str, int] | None) -> list[str]:
        """Set ``_frame_levels`` (source key -> level) for this frame; returns the notes choosing made."""
        options = self._subdivision
        chosen: dict[str, int] = {}
        notes: list[str] = []
        for key, src in self._subdiv_sources.items():  # subdivision prims
            if levels is not None and src.name in levels:
                chosen[key] = max(int(levels[src.name]), 0)
                continue
            if options.cage:
                chosen[key] = 0
                continue
            cage, _ = self._cage(src, fr)
            if cage is None:
                chosen[key] = 0
                continue
            pixels = None
            if camera is not None and options.automatic:
                mats = [fr.place(g.placement) for g in self._subdiv_groups[key]]
                shown = np.concatenate([m[p] for m, p in mats]) if mats else np.zeros((0, 4, 4))
                pixels = screen_edge_pixels(cage.edge, shown, cage.bounds, camera)
            level, note = choose_level(options, cage.surface, pixels)
            chosen[key] = level
            if note:
                notes.append(f"{src.name}: {note}")
        choosing = [key for key, lv in chosen.items()
                    if lv >= 1 and (levels is None or self._subdiv_sources[key].name not in levels)]
        if choosing:  # every prim's refined faces together within the frame's budget
            surfaces = [self._cage(self._subdiv_sources[key], fr)[0] for key in choosing]
            table = faces_table([c.surface if c is not None else None for c in surfaces])
            wanted = np.array([chosen[key] for key in choosing])
            fitted = fit_frame_budget(wanted, table, options.max_frame_faces)
            if (fitted < wanted).any():
                notes.append(f"subdivision levels of {int(np.count_nonzero(fitted < wanted))} prim(s) lowered so the "
                             f"frame's refined faces fit {options.max_frame_faces}")
            chosen.update(zip(choosing, (int(v) for v in fitted), strict=True))
        self._frame_levels = chosen
        return notes

    def _refined_local(self, src: Source, fr: Frame, level: int) -> tuple[Local | None, str | None]:
        """``src`` refined to ``level`` and taken to the limit (cached for static prims)."""
        static = self._subdiv_static[src.key] and not src.varying
        if static and (src.key, level) in self._refined_cache:
            return self._refined_cache[(src.key, level)]
        cage, notes = self._cage(src, fr)
        if cage is None:
            result = (None, "; ".join(notes) or f"{src.name}: skipped")
        else:
            local = self._subdiv_reader.local(cage, level)
            if not np.isfinite(local.points).all():
                result = (None, f"{src.name}: non-finite limit positions: skipped")
            else:  # the primvars the materials read, refined with the surface, and the materialBind subsets
                local, more = refined_primvars(local, src.prim, self._reader.primvar_names, fr.tc, src.name)
                result = (local, "; ".join(notes + more) or None)
        if static:  # one level kept per static prim (a moving camera changes it)
            for other in [k for k in self._refined_cache if k[0] == src.key]:
                del self._refined_cache[other]
            self._refined_cache[(src.key, level)] = result
        return result
