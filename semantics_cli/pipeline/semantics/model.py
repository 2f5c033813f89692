"""The per-frame semantics document of ``scenesem decode``: its model (its JSON text: :mod:`.jsontext`).

One JSON document per decoded frame (``schemas/semantics.schema.json``,
:data:`SCHEMA_VERSION`) says, for every frameblock, which objects lie in it and
how far they are, and for every object where it is, how it is placed, how much of
it is seen and what is near it: the paper's section IV.C semantics (``d``, ``t``,
``r``, ``s`` and neighbours within a cutoff), plus the verification of the mask.

Everything here is numpy over arrays of objects, blocks, pixels or (object,
block) pairs; Python loops run over chunks of objects only (bounded memory): the
objects' records are written as text column by column (:mod:`.records`; the dict
records of :meth:`FrameSemantics.to_dict`, one per object, are the reference). The
block table and the (block, object) pair table are written **column-wise** (one
JSON array per field) so no Python code ever loops over blocks.

Conventions (the JSON schema repeats them)
------------------------------------------
* Matrices are 4x4, row-major nested lists, acting on **column** vectors
  (``p_world = world_from_object @ p_object``, translation in the last column):
  the transpose of USD's row-vector ``GfMatrix4d``.
* Pixels: x right, y down from the top-left corner; pixel (x, y) covers
  ``[x, x+1) x [y, y+1)``. Integer boxes ``[x0, y0, x1, y1]`` have exclusive
  upper bounds; continuous boxes are in pixel units.
* Lengths and distances are in scene units; angles in degrees; depth is the
  camera-space distance along the view axis (the ``Z`` AOV).
* Decomposition: ``world_from_object = T @ R @ S`` with ``R`` a rotation
  (det +1), ``S = diag(scale)``, shear discarded. ``rotate_xyz`` are USD
  ``xformOp:rotateXYZ`` angles (X applied first, then Y, then Z: ``R = Rz @ Ry @ Rx``);
  ``orientation`` is the same rotation as a unit quaternion ``[w, x, y, z]``
  with ``w >= 0``. A mirrored transform (negative determinant) gets one negative
  scale (the axis whose flip leaves the rotation closest to identity). A zero
  scale axis gets scale 0 and the rotation is completed from the other two axes
  (or is the identity when fewer than two axes are non-degenerate): never NaN.
* Occlusion: ``1 - visible_pixels / unoccluded_pixels``, where
  ``unoccluded_pixels`` counts the pixel centres covered by the object's own
  projected, near/far-clipped triangles (what a render of the object alone
  would show at one sample per pixel, the mask AOV's sampling), united with the
  object's visible pixels so the ratio always lies in [0, 1]; null when
  ``unoccluded_pixels`` is 0.
* ``centre``: the centre of the object's world axis-aligned bounds (its
  triangles' world vertices at the frame's time code; per instance for native
  and PointInstancer instances). It is where the object *is*, whatever its
  transform: geometry authored in world space has an identity transform and a
  ``translate`` at the origin, but its true ``centre``.
* ``d`` (the paper's "distance to centre of frameblock"): from the object's
  ``centre`` to the world point of the block centre on the camera's near plane
  (the origin of the primary ray through the block's centre pixel coordinate).
  ``ray_distance``: from the object's ``centre`` to that ray (a half line
  starting on the near plane). Neighbours: centre-to-centre distance within the
  cutoff, with ``gap`` the distance between the two world bounds boxes (0 when
  they touch or overlap).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model.camera import Camera
from semantics_cli.pipeline.semantics import records
from semantics_cli.pipeline.semantics.geometry import (
    MAX_NEIGHBOURS,
    block_centre_rays,
    bounds_centres,
    decompose_transforms,
    point_ray_distances,
)
from semantics_cli.pipeline.semantics.jsontext import (  # BlockText, dumps, frame_number: re-exported
    BLOCKS_TOKEN,
    BlockText,
    camera_record,
    dumps,
    float_rows,
    fragment,
    frame_number,
    nullable,
)
from semantics_cli.pipeline.semantics.records import (
    OBJECT_CHUNK,
    object_columns,
    object_dicts,
    paths_text,
    records_text,
)

SCHEMA_VERSION = "scenesem.semantics/1"

#: Longest list written for any verification category (the full count is always given).
LIST_CAP = 20

#: Ghost kinds of a (block, object) pair, as stored in ``BlockPairs.ghost`` (defined with the records).
GHOST_NONE, GHOST_OCCLUDED, GHOST_AMBIGUITY = records.GHOST_NONE, records.GHOST_OCCLUDED, records.GHOST_AMBIGUITY
GHOST_NAMES = (None, "occluded", "ambiguity")
#: Most paths one object's ``shares_code_with`` lists (see :data:`.records.MAX_SHARED_PATHS`).
MAX_SHARED_PATHS = records.MAX_SHARED_PATHS


#: Stands for the objects in the document until their text is put in (see :data:`BLOCKS_TOKEN`).
OBJECTS_TOKEN = "\x00objects\x00"


@dataclass
class ObjectTable:
    """The objects a frame's semantics describe, index = JSON ``objects[i].index``.

    Attributes
    ----------
    paths : tuple of str or None
        Prim paths (Cryptomatte names without a stage; None for an unnamed ID).
    anchors : tuple of str or None
        Editable prim of each object (None without a stage).
    labels : tuple of tuple of str
        UsdSemantics labels of every taxonomy.
    present : (k,) bool
        Has geometry at this time (stage), or is listed by the manifest / image.
    world_from_object : (k, 4, 4) float64 or None
        None without a stage; rows of objects missing from the stage are NaN.
    codes : (k, 3) uint64 or None
        The encoding's r, g, b at this frame.
    bits : int
    crypto_ids : (k,) uint32 or None
        Cryptomatte ID bits (Cryptomatte decoding only).
    bounds : (k, 2, 3) float64 or None
        World axis-aligned bounds of each object's triangles (NaN: none).
    taxonomies : tuple of tuple of (str, tuple of str)
        Per object, ``(taxonomy, labels nearest first)`` pairs; empty: unknown or unlabelled.
    """

    paths: tuple
    anchors: tuple
    labels: tuple
    present: np.ndarray
    world_from_object: np.ndarray | None
    codes: np.ndarray | None
    bits: int
    crypto_ids: np.ndarray | None = None
    bounds: np.ndarray | None = None
    taxonomies: tuple = ()

    @property
    def size(self) -> int:
        return len(self.paths)


@dataclass
class BlockPairs:
    """The (block, object) pair table, sorted by block then object.

    Attributes
    ----------
    block, obj : (m,) int64
    pixels : (m,) int64
        Pixels of the block attributed to the object.
    coverage : (m,) float64
        Fraction of the block's pixels the object covers (mask: pixels / block
        pixels; Cryptomatte: summed matte / block pixels).
    nearest_depth : (m,) float64
        Smallest ``Z`` of the object's pixels in the block; NaN when none / no Z.
    claimed : (m,) bool or None
        The encoding's code claims the block (None without an encoding).
    ghost : (m,) int8
        :data:`GHOST_NONE`, :data:`GHOST_OCCLUDED` or :data:`GHOST_AMBIGUITY`.
    visible : (m,) bool
    """

    block: np.ndarray
    obj: np.ndarray
    pixels: np.ndarray
    coverage: np.ndarray
    nearest_depth: np.ndarray
    claimed: np.ndarray | None
    ghost: np.ndarray
    visible: np.ndarray


@dataclass
class PixelStats:
    """Per-object image-space results.

    Attributes
    ----------
    visible : (k,) int64
    tight : (k, 4) int64 ; has_tight : (k,) bool
    loose : (k, 4) float64 or None ; has_loose : (k,) bool or None
    unoccluded : (k,) int64 or None
    object_of_pixel : (h * w,) int64 or None
        Object index per pixel (-1 background, -2 unknown), kept for the per-object motion.
    """

    visible: np.ndarray
    tight: np.ndarray
    has_tight: np.ndarray
    loose: np.ndarray | None = None
    has_loose: np.ndarray | None = None
    unoccluded: np.ndarray | None = None
    object_of_pixel: np.ndarray | None = None


@dataclass
class Verification:
    """What checking a render against its encoding found (JSON ``verification``).

    ``status`` is ``"verified"``, ``"failed"`` or ``"unverified"`` (no encoding to
    check against). ``failures`` holds one line per failed check, ``notes`` one
    line per remark that does not fail the frame. Each category is JSON-ready:
    counts plus a list capped at :data:`LIST_CAP` items (``count`` is the full
    number of items, ``more`` how many were left out).
    """

    status: str = "unverified"
    failures: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    object_pixels: int = 0
    background_pixels: int = 0
    foreign_codes: dict = field(default_factory=lambda: {"pixels": 0, **capped([], 0)})
    code_mismatches: dict = field(default_factory=lambda: {"pixels": 0, **capped([], 0)})
    foreign_objects: dict = field(default_factory=lambda: {"pixels": 0, **capped([], 0)})
    misses: dict = field(default_factory=lambda: {"pixels": 0, "pairs": 0, **capped([], 0)})
    ghosts: dict = field(default_factory=lambda: {"occluded": 0, "ambiguity": 0, **capped([], 0)})
    exact_set: dict = field(default_factory=lambda: {"not_claimed": 0, "visible_outside": 0, **capped([], 0)})
    shared_codes: dict = field(default_factory=lambda: capped([], 0))
    header: dict = field(default_factory=dict)
    provenance: dict | None = None
    erased: dict | None = None
    recast: dict | None = None

    @property
    def ghost_total(self) -> int:
        return int(self.ghosts["occluded"]) + int(self.ghosts["ambiguity"])

    def summary(self) -> dict:
        """Counts only, for the sequence index and the CLI."""
        return {
            "foreign_code_pixels": int(self.foreign_codes["pixels"]),
            "foreign_codes": int(self.foreign_codes["count"]),
            "code_mismatch_pixels": int(self.code_mismatches["pixels"]),
            "foreign_object_pixels": int(self.foreign_objects["pixels"]),
            "missed_pixels": int(self.misses["pixels"]),
            "missed_blocks": int(self.misses["pairs"]),
            "ghost_occluded": int(self.ghosts["occluded"]),
            "ghost_ambiguity": int(self.ghosts["ambiguity"]),
            "exact_not_claimed": int(self.exact_set["not_claimed"]),
            "shared_code_groups": int(self.shared_codes["count"]),
            "erased_blocks": int(self.erased["blocks"]) if self.erased else 0,
            "recast_mismatches": int(self.recast["mismatches"]) if self.recast else 0,
            "object_pixels": int(self.object_pixels),
            "background_pixels": int(self.background_pixels),
        }

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "failures": list(self.failures),
            "notes": list(self.notes),
            "object_pixels": int(self.object_pixels),
            "background_pixels": int(self.background_pixels),
            "foreign_codes": self.foreign_codes,
            "code_mismatches": self.code_mismatches,
            "foreign_objects": self.foreign_objects,
            "misses": self.misses,
            "ghosts": self.ghosts,
            "exact_set": self.exact_set,
            "shared_codes": self.shared_codes,
            "header": self.header,
            "provenance": self.provenance,
            "erased": self.erased,
            "recast": self.recast,
        }


def capped(items: list, count: int, cap: int = LIST_CAP) -> dict:
    """``{"count": total, "items": the first cap items, "more": total - shown}``."""
    shown = list(items[:cap])
    return {"count": int(count), "items": shown, "more": int(count) - len(shown)}


@dataclass
class SourceInfo:
    """Where the object pixels came from (JSON ``source``)."""

    kind: str  # "mask", "mask_preview", "image", "cryptomatte"
    detail: str
    id_aov: bool = False
    depth_aov: bool = False
    cryptomatte_layer: str | None = None

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "detail": self.detail,
            "id_aov": bool(self.id_aov),
            "depth_aov": bool(self.depth_aov),
            "cryptomatte_layer": self.cryptomatte_layer,
        }


@dataclass
class FrameSemantics:
    """Everything one frame's JSON holds, as arrays; :meth:`to_dict` makes the JSON.

    Attributes
    ----------
    time : float
        USD time code.
    render : str
        The decoded image file.
    grid : BlockGrid
    encoding : str or None
    source : SourceInfo
    camera : Camera or None
    objects : ObjectTable
    stats : PixelStats
    pairs : BlockPairs
    verification : Verification
    cutoff : float
        Neighbour distance cutoff (scene units).
    block_pixels : (num_blocks,) int64
    """

    time: float
    render: str
    grid: BlockGrid
    encoding: str | None
    source: SourceInfo
    camera: Camera | None
    objects: ObjectTable
    stats: PixelStats
    pairs: BlockPairs
    verification: Verification
    cutoff: float
    block_pixels: np.ndarray
    shares: list = field(default_factory=list)
    provenance: dict | None = None
    #: per-object screen-space motion (:mod:`semantics_cli.pipeline.semantics.motion`; None: no motion AOV)
    motion: object | None = None

    def to_dict(self) -> dict:
        """The JSON document (plain Python types; null where a value does not exist)."""
        rays = block_centre_rays(self.grid, self.camera) if self.camera is not None else None
        doc = self._document(rays)
        doc["blocks"] = self._blocks(rays)
        return doc

    def to_json(self, cache: BlockText | None = None) -> str:
        """The document's JSON text (see :meth:`iter_json`)."""
        return "".join(self.iter_json(cache))

    def to_json_parts(self, cache: BlockText | None = None) -> list[str]:
        """The pieces of :meth:`iter_json` as a list."""
        return list(self.iter_json(cache))

    def iter_json(self, cache: BlockText | None = None):
        """``dumps(self.to_dict())`` as the pieces whose concatenation it is, made as they are asked for (a writer
        that writes each as it comes never holds a million objects' text at once), with the block table's fields that stay the same from frame to frame
        (everything but ``pairs_start``) taken as text from ``cache`` when its grid and camera rays are
        this frame's (and put there otherwise)."""
        rays = block_centre_rays(self.grid, self.camera) if self.camera is not None else None
        tf = self._transforms()
        doc = self._document(rays, tf, objects=False)
        doc["blocks"] = BLOCKS_TOKEN
        text = dumps(doc)
        here = f'"blocks":{fragment(BLOCKS_TOKEN)}'
        there = f'"objects":{fragment(OBJECTS_TOKEN)}'
        if text.count(here) != 1 or text.count(there) != 1:  # cannot happen (no string holds NUL): the plain way
            doc["blocks"] = self._blocks(rays)
            doc["objects"] = self._objects(tf)
            yield dumps(doc)
            return
        # the objects' text in chunks of records (a million objects' records never held at once), the keys in
        # dumps' sorted order ("blocks" before "objects")
        head, _, rest = text.partition(here)
        middle, _, tail = rest.partition(there)
        yield from (head, '"blocks":', self._blocks_text(rays, cache if cache is not None else BlockText()), middle,
                    '"objects":[')
        cols = self._columns(tf)
        paths = paths_text(self.objects.paths)
        for c0 in range(0, self.objects.size, OBJECT_CHUNK):  # chunks of records, written as text column-wise
            yield ("," if c0 else "") + records_text(cols, c0, min(self.objects.size, c0 + OBJECT_CHUNK), paths)
        yield "]"
        yield tail

    def _blocks_text(self, rays, cache: BlockText) -> str:
        """The JSON text of :meth:`_blocks` (its keys in sorted order, as :func:`dumps` writes them)."""
        grid = self.grid
        key = (grid.bits, grid.layout, grid.width, grid.height, np.asarray(self.block_pixels, np.int64).tobytes(),
               None if rays is None else (np.asarray(rays[0], np.float64).tobytes(),
                                          np.asarray(rays[1], np.float64).tobytes()))
        if cache.key != key:
            full = self._blocks(rays)
            del full["pairs_start"]
            fixed = {name: fragment(value) for name, value in full.items()}
            names = sorted([*fixed, "pairs_start"])
            cut = names.index("pairs_start")
            cache.head = ",".join(f"{fragment(n)}:{fixed[n]}" for n in names[:cut])  # the block table's fields
            cache.tail = ",".join(f"{fragment(n)}:{fixed[n]}" for n in names[cut + 1:])
            cache.key = key
        first = np.searchsorted(self.pairs.block, np.arange(grid.num_blocks + 1))
        parts = [cache.head, f'"pairs_start":{fragment(first.tolist())}', cache.tail]
        return "{" + ",".join(p for p in parts if p) + "}"

    def _transforms(self):
        """(decomposed transforms, finite (k,) bool) of the objects, or None without transforms."""
        if self.objects.world_from_object is None:
            return None
        finite = np.all(np.isfinite(self.objects.world_from_object.reshape(self.objects.size, -1)), axis=1)
        safe = np.where(finite[:, None, None], self.objects.world_from_object, np.eye(4))
        return decompose_transforms(safe), finite

    def _document(self, rays, tf=None, objects: bool = True) -> dict:
        """Every field of :meth:`to_dict` but ``blocks`` (``objects`` False: :data:`OBJECTS_TOKEN` for them)."""
        grid = self.grid
        if tf is None:
            tf = self._transforms()
        doc = {
            "schema": SCHEMA_VERSION,
            "frame": frame_number(self.time),
            "time_code": float(self.time),
            "render": self.render,
            "resolution": [int(grid.width), int(grid.height)],
            "encoding": self.encoding,
            "bits": int(grid.bits),
            "layout": grid.layout,
            "cols": int(grid.cols),
            "rows": int(grid.rows),
            "block_size": [grid.width / grid.cols, grid.height / grid.rows],
            "neighbour_cutoff": float(self.cutoff),
            "neighbour_limit": MAX_NEIGHBOURS,
            "source": self.source.to_dict(),
            "provenance": self.provenance,
            "camera": camera_record(self.camera) if self.camera is not None else None,
            "objects": self._objects(tf) if objects else OBJECTS_TOKEN,
            "block_objects": self._pairs(rays, tf),
            "verification": self.verification.to_dict(),
        }
        if self.motion is not None:
            doc["motion"] = self.motion.frame_dict()
        return doc

    # -------------------------------------------------------------- pieces
    def _centres(self) -> np.ndarray | None:
        """(k, 3) world centres of the objects' bounds (NaN: no geometry); None without a stage."""
        if self.objects.bounds is None or self.objects.world_from_object is None:
            return None
        return bounds_centres(self.objects.bounds)

    def _objects(self, tf) -> list[dict]:
        return list(object_dicts(self._columns(tf)))

    def _columns(self, tf):
        """The per-object columns of the ``objects`` records (:mod:`.records`)."""
        return object_columns(self.objects, self.stats, self.pairs, self.shares, self.motion, self.cutoff, tf,
                              self._centres(), MAX_NEIGHBOURS)

    def _blocks(self, rays) -> dict:
        grid = self.grid
        nb = grid.num_blocks
        ids = np.arange(nb, dtype=np.int64)
        r, g, b = grid.bit_indices(grid.block_rows, grid.block_cols)
        first = np.searchsorted(self.pairs.block, np.arange(nb + 1))
        return {
            "count": int(nb),
            "i": grid.block_rows.tolist(),
            "j": grid.block_cols.tolist(),
            "bounds": grid.block_pixel_bounds(ids).tolist(),
            "bits": np.stack([r, g, b], axis=1).tolist(),
            "pixel_count": self.block_pixels.tolist(),
            "centre_near_plane": float_rows(rays[0]) if rays is not None else None,
            "centre_direction": float_rows(rays[1]) if rays is not None else None,
            "pairs_start": first.tolist(),
        }

    def _pairs(self, rays, tf) -> dict:
        p = self.pairs
        m = p.block.size
        d = ray_d = None
        centres = self._centres()
        if rays is not None and tf is not None and centres is not None:
            pos = centres[p.obj]
            d, ray_d = point_ray_distances(np.nan_to_num(pos), rays[0][p.block], rays[1][p.block])
            bad = ~tf[1][p.obj] | ~np.all(np.isfinite(pos), axis=1)
            d = np.where(bad, np.nan, d)
            ray_d = np.where(bad, np.nan, ray_d)
        ghost = np.array(GHOST_NAMES, dtype=object)[p.ghost]
        return {
            "count": int(m),
            "block": p.block.tolist(),
            "object": p.obj.tolist(),
            "d": nullable(d) if d is not None else None,
            "ray_distance": nullable(ray_d) if ray_d is not None else None,
            "nearest_depth": nullable(p.nearest_depth),
            "pixels": p.pixels.tolist(),
            "coverage": p.coverage.astype(np.float64).tolist(),
            "visible": p.visible.tolist(),
            "claimed": p.claimed.tolist() if p.claimed is not None else None,
            "ghost": ghost.tolist(),
        }
