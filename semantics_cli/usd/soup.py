"""A frame's placed groups as one triangle soup, or kept instanced: the blocks :class:`~semantics_cli.usd.stage.StageScene` joins.

:class:`Block` is placed groups concatenated (per-object transforms, bounds and
presence, one triangle soup with its normals, edge masks, material bindings and
primvars, and the prototypes kept instanced); :class:`Soup` extends a block group
by group. Whether a prototype's copies are flattened into the soup or kept
instanced is the instancing mode (:func:`instancing_mode`,
:data:`INSTANCE_MIN_TRIANGLES`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from semantics_cli.errors import SceneError
from semantics_cli.model import scene
from semantics_cli.model.textures import Primvar
from semantics_cli.usd.geometry import IDENTITY, Placed
from semantics_cli.usd.materials import MaterialLibrary
from semantics_cli.usd.traversal import Group

__all__ = ["INSTANCE_MIN_TRIANGLES", "INSTANCING_ENV", "INSTANCING_MODES", "instancing_mode"]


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
    chosen = (mode or os.environ.get(INSTANCING_ENV, "") or "auto").strip().lower()
    if chosen not in INSTANCING_MODES:
        raise SceneError(f"instancing mode {chosen!r} (from {INSTANCING_ENV} or the caller): expected one of "
                         f"{', '.join(INSTANCING_MODES)}")
    return chosen


@dataclass
class Block:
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
    tri_binding: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))  # (t,) MaterialLibrary ids
    primvars: dict = field(default_factory=dict)  # name -> Primvar, corners aligned with triangles
    instances: tuple[scene.InstancedMesh, ...] = ()  # copies kept out of the soup (see INSTANCE_MIN_TRIANGLES)

    @classmethod
    def empty(cls, k: int) -> Block:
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


_SOUP = ("vertices", "triangles", "tri_object", "normals", "edge_mask", "curve_tris", "tri_binding")


class Soup:
    """A :class:`Block` being extended group by group (the block itself is not changed)."""

    def __init__(self, start: Block, library: MaterialLibrary):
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
        self.library = library
        # name -> [(first triangle, values, corner rows)], the start block's primvars first
        self.primvars: dict[str, list] = {name: [(0, pv.values, pv.corners)] for name, pv in start.primvars.items()}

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
        binding = self.library.object_binding[placed.tri_object]
        subset_ids = self.library.subset_bindings(g.first, placed.subsets) if placed.tri_subset is not None else None
        if subset_ids is not None and nt:
            mine = np.where(placed.tri_subset >= 0, subset_ids[np.maximum(placed.tri_subset, 0)], -1)
            binding = np.where(mine >= 0, mine, binding).astype(np.int32)
        for name, part in zip(
            _SOUP,
            (placed.vertices, placed.triangles + self.offset, placed.tri_object, placed.normals, edge_mask,
             curve_tris, binding),
            strict=True,
        ):
            self.parts[name].append(part)
        for name, (values, corners) in placed.primvars.items():  # loop over the source's primvars
            self.primvars.setdefault(name, []).append((self.tri_offset, values, corners))
        self.curves.extend(placed.curves)
        self.offset += placed.vertices.shape[0]
        self.tri_offset += nt
        self.edge_offset += int(np.count_nonzero(edge_mask))

    def block(self) -> Block:
        parts = {name: np.concatenate(arrays) for name, arrays in self.parts.items()}
        return Block(self.mats, self.bounds, self.present, warnings=self.warnings, curves=self.curves,
                      primvars=_join_primvars(self.primvars, self.tri_offset), instances=tuple(self.instances),
                      **parts)


def _join_primvars(pieces: dict[str, list], triangles: int) -> dict[str, Primvar]:
    """One Primvar per name from the pieces of each source: value tables stacked, corner rows offset (-1 elsewhere)."""
    out = {}
    for name, parts in pieces.items():  # loop over primvar names
        width = max(values.shape[1] for _, values, _ in parts)
        corners = np.full((triangles, 3), -1, dtype=np.int32)
        tables, rows = [], 0
        for start, values, part in parts:  # loop over the sources that author it
            if values.shape[1] < width:  # the same name with fewer components elsewhere: pad with zeros
                values = np.pad(values, ((0, 0), (0, width - values.shape[1])))
            tables.append(values)
            n = part.shape[0]
            corners[start:start + n] = np.where(part >= 0, part + rows, -1)
            rows += values.shape[0]
        out[name] = Primvar(np.concatenate(tables).astype(np.float32, copy=False), corners)
    return out
