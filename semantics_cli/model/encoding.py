"""The description of one frameblock encoding: what ``encode`` wrote and every later stage reads.

:class:`EncodingMeta` is the one typed hand-off between the stages: ``encode``
builds it, :mod:`semantics_cli.usd.schema` writes it into the layer's
``customLayerData["frameblock:<name>"]`` and reads it back (the only two places
that know the layer's keys), and ``render``, ``decode`` and ``run`` use its
attributes. Plain data: it imports nothing else of the project.

Layer keys are listed once, in :data:`LAYER_KEYS`, all camelCase as USD's own
are (``sectionRows``, ``sourceSha256``). Layers written before the keys were
unified spelled the source hash ``source_sha256``; they still read.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

#: Version of the layer description (``customLayerData[...]["version"]``).
FORMAT_VERSION = 1

#: The key each field is stored under, in the order they are documented.
LAYER_KEYS = {
    "camera": "camera",
    "resolution": "resolution",
    "conform": "conform",
    "bits": "bits",
    "layout": "layout",
    "cols": "cols",
    "rows": "rows",
    "section_rows": "sectionRows",
    "section_cols": "sectionCols",
    "method": "method",
    "samples": "samples",
    "source": "source",
    "source_sha256": "sourceSha256",
    "frames": "frames",
    "version": "version",
    "subdivision": "subdivision",
}
#: Keys of older layers, read as the field they name.
_LEGACY_KEYS = {"source_sha256": "source_sha256"}


@dataclass(frozen=True)
class SubdivisionRecord:
    """How an encoding refined the stage's subdivision surfaces, and the level of each per frame.

    Stored under ``subdivision`` in the description; ``render`` and ``decode``
    refine every subdivision mesh of an encoded frame to the level recorded
    here, so all three see the same refined surface.

    Attributes
    ----------
    level : int
        -1: chosen per prim and frame (dicing); 0: the control cage; N: fixed.
    dicing_rate : float
        Pixels a refined edge may span (automatic levels).
    max_level : int
        Highest automatic level.
    max_faces : int
        Refined faces a prim may have.
    prims : tuple of str
        The subdivision meshes (``FrameScene.subdivision_levels`` keys).
    levels : tuple of tuple of int
        Per encoded frame, the level of each of ``prims``.
    max_frame_faces : int
        Refined faces the prims of one frame may have together.
    """

    level: int = -1
    dicing_rate: float = 1.0
    max_level: int = 6
    max_faces: int = 1 << 20
    prims: tuple[str, ...] = ()
    levels: tuple[tuple[int, ...], ...] = ()
    max_frame_faces: int = 1 << 21

    def levels_at(self, frame_index: int) -> dict[str, int]:
        """Level per prim of encoded frame ``frame_index`` (empty when not recorded)."""
        if not 0 <= frame_index < len(self.levels):
            return {}
        return dict(zip(self.prims, self.levels[frame_index], strict=True))

    def to_dict(self) -> dict:
        out = {"level": int(self.level), "dicingRate": float(self.dicing_rate), "maxLevel": int(self.max_level),
               "maxFaces": int(self.max_faces), "maxFrameFaces": int(self.max_frame_faces)}
        if self.prims:
            out["prims"] = list(self.prims)
            out["levels"] = [int(v) for row in self.levels for v in row]
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> SubdivisionRecord:
        prims = tuple(str(p) for p in data.get("prims", ()))
        flat = [int(v) for v in data.get("levels", ())]
        n = len(prims)
        levels = tuple(tuple(flat[i:i + n]) for i in range(0, len(flat), n)) if n else ()
        return cls(int(data.get("level", -1)), float(data.get("dicingRate", 1.0)), int(data.get("maxLevel", 6)),
                   int(data.get("maxFaces", 1 << 20)), prims, levels, int(data.get("maxFrameFaces", 1 << 21)))


#: What a layer written before subdivision was supported did: every subdivision mesh as its control cage.
CAGE_RECORD = SubdivisionRecord(level=0)


@dataclass(frozen=True)
class EncodingMeta:
    """One encoding of a stage: camera, image, block grid, method, source and frames.

    Attributes
    ----------
    name : str
        Instance name of the applied ``FrameBlockAPI`` schema (not stored in the
        description: it is the dictionary key's suffix).
    camera : str
        Camera prim path the blocks are laid over.
    resolution : (int, int)
        Image width and height in pixels.
    conform : str
        Aperture conform policy (``expand``, ``crop``, ...).
    bits : int
        Bits per channel N.
    layout : str
        Block grid layout (``seed`` or ``square``).
    cols, rows : int
        Block grid size.
    section_rows, section_cols : int
        Grid of sections (the g bits).
    method : str
        Coverage method (``bbox``, ``edges``, ``exact``, ``visible``).
    samples : int
        Rays per pixel of ``visible``.
    source : str or None
        File name of the encoded scene.
    source_sha256 : str or None
        SHA-256 of the encoded scene's bytes (None for layers that did not record it).
    frames : tuple of float
        Encoded time codes, in order.
    version : int
        :data:`FORMAT_VERSION` of the description.
    subdivision : SubdivisionRecord
        How subdivision surfaces were refined (layers written before this was
        recorded read as :data:`CAGE_RECORD`: they encoded the cage).
    """

    name: str
    camera: str
    resolution: tuple[int, int]
    bits: int
    layout: str = "seed"
    cols: int = 0
    rows: int = 0
    section_rows: int = 0
    section_cols: int = 0
    conform: str = "expand"
    method: str = "exact"
    samples: int = 1
    source: str | None = None
    source_sha256: str | None = None
    frames: tuple[float, ...] = ()
    version: int = FORMAT_VERSION
    subdivision: SubdivisionRecord = CAGE_RECORD

    @property
    def width(self) -> int:
        return self.resolution[0]

    @property
    def height(self) -> int:
        return self.resolution[1]

    def with_frames(self, frames) -> EncodingMeta:
        return replace(self, frames=tuple(float(t) for t in frames))

    def to_layer_dict(self) -> dict:
        """The description as stored in the layer: plain values under :data:`LAYER_KEYS`."""
        values = {
            "camera": self.camera,
            "resolution": [int(v) for v in self.resolution],
            "conform": self.conform,
            "bits": int(self.bits),
            "layout": self.layout,
            "cols": int(self.cols),
            "rows": int(self.rows),
            "section_rows": int(self.section_rows),
            "section_cols": int(self.section_cols),
            "method": self.method,
            "samples": int(self.samples),
            "source": self.source,
            "source_sha256": self.source_sha256,
            "frames": [float(t) for t in self.frames],
            "version": int(self.version),
            "subdivision": self.subdivision.to_dict(),
        }
        return {LAYER_KEYS[k]: v for k, v in values.items() if v is not None}

    @classmethod
    def from_layer_dict(cls, name: str, data: Mapping) -> EncodingMeta:
        """Read a stored description (plain Python values); missing optional keys take defaults.

        Raises
        ------
        KeyError
            ``camera``, ``resolution`` or ``bits`` is missing.
        ValueError, TypeError
            A value of the wrong type.
        """

        def get(field_name, default=None):
            key = LAYER_KEYS[field_name]
            if key in data:
                return data[key]
            legacy = _LEGACY_KEYS.get(field_name)
            return data.get(legacy, default) if legacy else default

        width, height = (int(v) for v in data["resolution"])
        sha = get("source_sha256")
        source = get("source")
        return cls(
            name=name,
            camera=str(data["camera"]),
            resolution=(width, height),
            bits=int(data["bits"]),
            layout=str(get("layout", "seed")),
            cols=int(get("cols", 0)),
            rows=int(get("rows", 0)),
            section_rows=int(get("section_rows", 0)),
            section_cols=int(get("section_cols", 0)),
            conform=str(get("conform", "expand")),
            method=str(get("method", "exact")),
            samples=int(get("samples", 1)),
            source=None if source is None else str(source),
            source_sha256=None if sha is None else str(sha),
            frames=tuple(float(t) for t in get("frames", ())),
            version=int(get("version", FORMAT_VERSION)),
            subdivision=SubdivisionRecord.from_dict(get("subdivision")) if get("subdivision") else CAGE_RECORD,
        )


class BlockLists(Sequence):
    """Per object, its exact covered block indices: one flat array and offsets, read as a list of arrays.

    ``lists[k]`` is object ``k``'s (m_k,) uint32 sorted blocks (a view). A
    million objects as a list of a million small arrays would cost a Python
    object each; consumers that know this class (the layer writer, decode's
    pair tables) use :attr:`data` and :attr:`offsets` directly.
    """

    def __init__(self, data, offsets) -> None:
        self.data = np.ascontiguousarray(data, dtype=np.uint32)
        self.offsets = np.ascontiguousarray(offsets, dtype=np.int64)

    @classmethod
    def from_pairs(cls, obj, blk, k: int) -> BlockLists:
        """From (object, block) pairs sorted by object (then block), for ``k`` objects."""
        offsets = np.searchsorted(np.asarray(obj), np.arange(k + 1))
        return cls(blk, offsets)

    @classmethod
    def from_lists(cls, lists) -> BlockLists:
        """From a sequence of per-object arrays."""
        if isinstance(lists, BlockLists):
            return lists
        sizes = np.array([len(b) for b in lists], dtype=np.int64)  # loop over the objects' arrays
        data = np.concatenate([np.asarray(b, dtype=np.uint32) for b in lists]) if len(lists) else np.zeros(0)
        return cls(data, np.concatenate([[0], np.cumsum(sizes)]))

    def __len__(self) -> int:
        return int(self.offsets.shape[0]) - 1

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]  # loop over the slice's objects
        if k < 0:
            k += len(self)
        if not 0 <= k < len(self):
            raise IndexError(k)
        return self.data[self.offsets[k]:self.offsets[k + 1]]

    @property
    def sizes(self):
        """(k,) int64 blocks per object."""
        return np.diff(self.offsets)

    def owners(self):
        """(m,) int64 object of each entry of :attr:`data`."""
        return np.repeat(np.arange(len(self), dtype=np.int64), self.sizes)

    def gather(self, objects):
        """(data of ``objects`` concatenated in that order, their sizes)."""
        objects = np.asarray(objects, dtype=np.int64)
        sizes = self.sizes[objects]
        starts = self.offsets[objects]
        first = np.cumsum(sizes) - sizes
        at = np.repeat(starts - first, sizes) + np.arange(int(sizes.sum()), dtype=np.int64)
        return self.data[at], sizes
