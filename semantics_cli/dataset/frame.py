"""One rendered frame with its semantics, read on first use (see :mod:`semantics_cli.dataset`)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from semantics_cli.dataset.sources import SemanticsRef, read_semantics
from semantics_cli.errors import DatasetError, ScenesemError
from semantics_cli.io.exr import read_exr_parts
from semantics_cli.model import aovs


class Frame:
    """One frame: its semantics JSON and its render, read on first use (see the module docstring).

    Attributes
    ----------
    json_path : Path
        The semantics JSON.
    """

    def __init__(self, ref: SemanticsRef):
        self.json_path = Path(ref.json)
        self._frame = ref.frame
        self._semantics: dict | None = None
        self._beauty_native: np.ndarray | None = None
        self._beauty: np.ndarray | None = None
        self._ids: np.ndarray | None = None
        self._mask: np.ndarray | None = None
        self._id_aov: np.ndarray | None = None
        self._table: np.ndarray | None = None
        self._object_pixels: np.ndarray | None = None
        self._manifest: dict[int, str] | None = None
        self._flow = None  # motion.FlowChannels, read on first use

    def __repr__(self) -> str:
        return f"Frame({self.json_path})"

    # ------------------------------------------------------------ the JSON
    @property
    def semantics(self) -> dict:
        """The semantics JSON (``schemas/semantics.schema.json``), read once."""
        if self._semantics is None:
            self._semantics = read_semantics(self.json_path)
        return self._semantics

    @property
    def frame(self) -> float:
        """The frame number (time code)."""
        if self._semantics is None and self._frame is not None:
            return self._frame
        return float(self.semantics["frame"])

    @property
    def status(self) -> str:
        """Verification status: ``verified``, ``failed`` or ``unverified``."""
        return str(self.semantics["verification"].get("status"))

    @property
    def render_path(self) -> Path:
        """The render (the JSON's ``render``, relative to the JSON)."""
        render = self.semantics["render"]
        if not isinstance(render, str) or not render:
            raise DatasetError(f"{self.json_path}: names no render")
        return Path(os.path.normpath(self.json_path.parent / render))

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the render, from the JSON."""
        w, h = self.semantics["resolution"]
        return int(w), int(h)

    @property
    def paths(self) -> list[str | None]:
        """Prim path of every object, by ``objects[].index``."""
        return [o["path"] for o in self.semantics["objects"]]

    # ------------------------------------------------------------ pixels
    def load(self, beauty: bool = True, ids: bool = True, codes: bool = True) -> Frame:
        """Read what is asked and not yet read, in one open of the render; returns self.

        Parameters
        ----------
        beauty : bool
            The ``beauty`` part.
        ids : bool
            The ``id.object`` channel (checked against the JSON).
        codes : bool
            With ``ids``, also the exact mask channels (``mask``).
        """
        wanted: dict[str, Sequence[str] | None] = {}
        if beauty and self._beauty_native is None:
            wanted[aovs.PART_BEAUTY] = None
        codes = codes and ids
        if (ids and self._id_aov is None) or (codes and self._mask is None):
            wanted[aovs.PART_MASK] = None if codes else [aovs.ID_CHANNEL]
        if not wanted:
            return self
        render = self.render_path
        if not render.is_file():
            raise DatasetError(f"{render}: render missing (named by {self.json_path})")
        try:
            parts = read_exr_parts(render, wanted)
        except ScenesemError as exc:
            if aovs.PART_MASK in wanted and repr(aovs.ID_CHANNEL) in str(exc):
                raise DatasetError(
                    f"{render}: no exact id AOV ({aovs.PART_MASK!r} part, {aovs.ID_CHANNEL!r} channel): "
                    "render with the id AOV"
                ) from None
            raise DatasetError(f"{render}: {str(exc).removeprefix(f'{render}: ')}") from None
        if aovs.PART_BEAUTY in wanted:
            self._set_beauty(render, parts.get(aovs.PART_BEAUTY))
        if aovs.PART_MASK in wanted:
            self._set_mask(render, parts.get(aovs.PART_MASK))
        return self

    def _check_size(self, render: Path, part) -> None:
        if (part.width, part.height) != self.size:
            raise DatasetError(
                f"{render}: the render is {part.width}x{part.height}, {self.json_path.name} says "
                f"{self.size[0]}x{self.size[1]}"
            )

    def _set_beauty(self, render: Path, part) -> None:
        if part is None:
            raise DatasetError(f"{render}: no {aovs.PART_BEAUTY!r} part (render with the beauty AOV)")
        self._check_size(render, part)
        names = [c for c in aovs.BEAUTY_CHANNELS if c in part.channels]
        if names[:3] != ["R", "G", "B"]:
            raise DatasetError(f"{render}: the beauty part has no R, G, B channels")
        self._beauty_native = part.pixels if list(part.channels) == names else part.select(names)
        self._beauty = None

    def _set_mask(self, render: Path, part) -> None:
        if part is None or aovs.ID_CHANNEL not in part.channels:
            raise DatasetError(
                f"{render}: no exact id AOV ({aovs.PART_MASK!r} part, {aovs.ID_CHANNEL!r} channel): "
                "render with the id AOV"
            )
        self._check_size(render, part)
        doc = self.semantics
        raw = part.channel(aovs.ID_CHANNEL)
        manifest = _manifest(render, part.attributes)
        if len(set(manifest.values())) != len(manifest):
            raise DatasetError(f"{render}: the id manifest names one object under several ids")
        objects = doc["objects"]
        k = len(objects)
        index_of_path = {o["path"]: int(o["index"]) for o in objects if o.get("path") is not None}
        top = max(int(raw.max(initial=0)), max(manifest, default=-1) + 1)
        table = np.full(top + 1, -2, dtype=np.int32)  # id value -> JSON object index
        table[0] = -1
        known = np.zeros(top + 1, dtype=bool)
        known[0] = True
        for rid, path in manifest.items():  # loop over the render's objects
            if 0 <= rid < top:
                table[rid + 1] = index_of_path.get(path, -2)
                known[rid + 1] = True
        counts = np.bincount(raw.reshape(-1), minlength=top + 1)
        unnamed = np.flatnonzero((counts > 0) & ~known)
        if unnamed.size:
            raise DatasetError(f"{render}: id {int(unnamed[0])} has pixels but the id manifest does not name it")
        listed = table >= 0  # per id value, so the counts below need no second pass over the pixels
        per_object = np.bincount(table[listed], weights=counts[listed], minlength=k)[:k].astype(np.int64)
        source = doc.get("source") or {}
        if source.get("kind") == "mask" and source.get("id_aov"):
            said = np.array([int(o.get("visible_pixels") or 0) for o in objects], dtype=np.int64)
            bad = np.flatnonzero(per_object != said)
            if bad.size:
                o = objects[int(bad[0])]
                raise DatasetError(
                    f"{render}: its id AOV disagrees with {self.json_path.name}: {o['path']} has "
                    f"{int(per_object[bad[0]])} id pixels, the JSON says {int(said[bad[0]])} "
                    "(rendered again since the decode? decode it again)"
                )
            foreign = int(counts[table == -2].sum())
            said_foreign = int(((doc["verification"].get("foreign_objects") or {}).get("pixels")) or 0)
            if foreign != said_foreign:
                extra = [p for r, p in manifest.items() if p not in index_of_path and counts[r + 1] > 0]
                what = f"names {extra[0]}, which {self.json_path.name} does not list" if extra else "disagrees"
                raise DatasetError(
                    f"{render}: its id manifest {what} ({foreign} pixels of unlisted objects, "
                    f"the JSON counts {said_foreign})"
                )
        self._object_pixels = per_object
        self._id_aov = raw
        self._manifest = manifest
        self._table = table
        self._ids = None  # made from the table on first use
        bits = int(doc["bits"])
        names = aovs.mask_channels(bits)
        if all(c in part.channels for c in names):
            self._mask = aovs.join_words(part.select(names), bits)

    @property
    def beauty(self) -> np.ndarray:
        """(h, w, 4) float32 linear RGBA of the render (RGB when it has no alpha)."""
        if self._beauty is None:
            native = self.beauty_native
            self._beauty = native if native.dtype == np.float32 else native.astype(np.float32)
        return self._beauty

    @property
    def beauty_native(self) -> np.ndarray:
        """The beauty as stored: (h, w, 4 | 3) float16 (HALF) or float32 (FLOAT)."""
        if self._beauty_native is None:
            self.load(beauty=True, ids=False)
        return self._beauty_native

    @property
    def ids(self) -> np.ndarray:
        """(h, w) int32 object index per pixel (``semantics["objects"]``), -1 background, -2 unlisted."""
        if self._ids is None:
            self._ids = self._object_table()[self.id_aov]
        return self._ids

    @property
    def id_aov(self) -> np.ndarray:
        """(h, w) uint32, the render's ``id.object`` values as stored (0 background, else manifest index + 1)."""
        if self._id_aov is None:
            self.load(beauty=False, ids=True, codes=False)
        return self._id_aov

    @property
    def mask(self) -> np.ndarray:
        """(h, w, 3) uint64 exact frameblock code r, g, b of every pixel."""
        if self._mask is None:
            self.load(beauty=False, ids=True, codes=True)
        if self._mask is None:
            raise DatasetError(f"{self.render_path}: no exact mask channels for {self.semantics['bits']} bits")
        return self._mask

    def _object_table(self) -> np.ndarray:
        """(m,) int32: JSON object index of every id value (-1 background, -2 unlisted)."""
        if self._table is None:
            self.load(beauty=False, ids=True, codes=False)
        return self._table

    def id_values(self, indices) -> np.ndarray:
        """The ``id.object`` value of each JSON object index (0 for an object the render does not name)."""
        table = self._object_table()
        value_of = np.zeros(len(self.semantics["objects"]), np.int64)
        listed = np.flatnonzero(table >= 0)
        value_of[table[listed]] = listed
        return value_of[np.asarray(indices, dtype=np.int64)]

    @property
    def object_pixels(self) -> np.ndarray:
        """(k,) int64 id-AOV pixels of every object, by ``objects[].index``."""
        if self._object_pixels is None:
            self.load(beauty=False, ids=True, codes=False)
        return self._object_pixels

    def object_index(self, path: str) -> int:
        """``objects[].index`` of a prim path."""
        for o in self.semantics["objects"]:  # loop over objects
            if o["path"] == path:
                return int(o["index"])
        raise DatasetError(f"{self.json_path}: no object {path}")

    def object_mask(self, path: str) -> np.ndarray:
        """(h, w) bool, the pixels of one object (by prim path), from the exact id AOV."""
        return self.ids == self.object_index(path)

    def object_masks(self) -> dict[str, np.ndarray]:
        """{prim path: (h, w) bool} for every object with pixels, in ``objects`` order."""
        ids, counts = self.ids, self.object_pixels
        return {o["path"]: ids == o["index"] for o in self.semantics["objects"] if counts[o["index"]] > 0}

    # ------------------------------------------------------------ motion
    def _motion(self):
        if self._flow is None:
            from semantics_cli.dataset.motion import read_flow

            flow = read_flow(self.render_path, self.json_path)
            if flow.flow_fwd.shape[:2] != (self.size[1], self.size[0]):
                h, w = flow.flow_fwd.shape[:2]
                raise DatasetError(f"{self.render_path}: the render is {w}x{h}, {self.json_path.name} says "
                                   f"{self.size[0]}x{self.size[1]}")
            self._flow = flow
        return self._flow

    @property
    def has_flow(self) -> bool:
        """Whether the render holds the motion AOV (``--aovs ...,motion``); reads its header only."""
        if self._flow is not None:
            return True
        from semantics_cli.dataset.motion import motion_header

        return motion_header(self.render_path) is not None

    @property
    def flow_fwd(self) -> np.ndarray:
        """(h, w, 2) float32 forward flow: pixels (x right, y down) to where each pixel's point is at t + step."""
        return self._motion().flow_fwd

    @property
    def flow_bwd(self) -> np.ndarray:
        """(h, w, 2) float32 backward flow: to where each pixel's point is at t - step."""
        return self._motion().flow_bwd

    @property
    def occluded_fwd(self) -> np.ndarray:
        """(h, w) bool: the point is hidden, off screen or behind the camera at t + step."""
        return self._motion().occluded_fwd

    @property
    def occluded_bwd(self) -> np.ndarray:
        """(h, w) bool: the same at t - step."""
        return self._motion().occluded_bwd

    @property
    def flow_times(self) -> tuple[float | None, float | None]:
        """(t + step, t - step) the flows go to; None for a held side (outside the stage's range: all 0)."""
        flow = self._motion()
        return flow.fwd_time, flow.bwd_time

    def release(self) -> None:
        """Forget the pixels read so far (the JSON stays)."""
        self._beauty_native = self._beauty = self._ids = self._mask = self._id_aov = self._object_pixels = None
        self._table = None
        self._flow = None


def _manifest(render: Path, attributes: dict) -> dict[int, str]:
    try:
        return aovs.id_manifest_of(attributes)
    except ValueError as exc:
        raise DatasetError(f"{render}: {exc}") from None
