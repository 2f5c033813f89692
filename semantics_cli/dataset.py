"""Rendered frames with their semantics, for training code that stays in Python.

``semantics_cli.dataset.open(source)`` returns a :class:`Dataset`: a sequence
(``len``, indexing, slicing, iteration) of :class:`Frame` objects, one per
semantics JSON, in frame order. A frame reads nothing until asked: its
``semantics`` dict on first use, its render's pixels on first use of
``beauty`` / ``ids`` / ``mask``, and keeps them until the frame object is
dropped; the dataset itself holds only file paths, so memory does not grow
with the number of frames. Only JSON and EXR are read (numpy and OpenImageIO,
never USD).

``source`` is one of
  * a ``scenesem run`` output folder (it reads ``semantics/index.jsonl``), or a
    folder holding one ``*.index.jsonl`` / ``index.jsonl`` (``scenesem decode``'s index);
  * a ``.jsonl`` index file;
  * a JSON file pattern with a frame placeholder, e.g. ``'out/semantics/table.####.json'``;
  * one semantics JSON file.

Frames an index lists as failed (no JSON was written) are not in the dataset;
:attr:`Dataset.failed` counts them.

Arrays of a frame (h, w = the render's size):
  * ``beauty`` : (h, w, 4) float32 linear RGBA (3 channels if the render has no A);
  * ``ids`` : (h, w) int32, each pixel's index into ``semantics["objects"]``
    (from the exact ``id.object`` AOV), -1 for background, -2 for an object the
    JSON does not list;
  * ``mask`` : (h, w, 3) uint64, the exact r, g, b frameblock code of each pixel;
  * ``object_mask(path)`` : (h, w) bool; ``object_masks()`` : {path: (h, w) bool}
    for every object with pixels (k masks: k * h * w bytes).

Reading the ids checks the render against the JSON: the render must be the
JSON's size, every id must be in the render's id manifest, and (for a JSON
decoded from this id AOV) every object's id pixels must number its
``visible_pixels``; a disagreement raises :class:`~semantics_cli.errors.DatasetError`.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semantics_cli.errors import DatasetError, ScenesemError
from semantics_cli.io.exr import read_exr_parts
from semantics_cli.model import aovs

__all__ = ["SCHEMA", "Dataset", "Frame", "SemanticsRef", "open", "semantics_files"]

#: The ``schema`` value of scenesem's semantics JSON.
SCHEMA = "scenesem.semantics/1"
_PLACEHOLDER = re.compile(r"#+(?:\.#+)?|%0?\d*d")
_NUMBER = r"(-?\d+(?:\.\d+)?)"


@dataclass(frozen=True)
class SemanticsRef:
    """One semantics JSON of a source, before it is read.

    Attributes
    ----------
    json : Path
        The semantics JSON.
    frame : float or None
        The frame number the index or the file name gives (None: unknown until read).
    """

    json: Path
    frame: float | None


def _index_path(folder: Path) -> Path | None:
    for candidate in (folder / "semantics" / "index.jsonl", folder / "index.jsonl"):
        if candidate.is_file():
            return candidate
    found = sorted(folder.glob("*.index.jsonl"))
    if len(found) == 1:
        return found[0]
    if len(found) > 1:
        raise DatasetError(f"{folder}: several indexes ({', '.join(p.name for p in found)}); pass one of them")
    return None


def _read_index(index: Path) -> tuple[list[SemanticsRef], int]:
    """The JSONs an index lists (moved folders are followed: a missing path is looked for beside the index).

    Reads both index forms: ``scenesem run``'s (``json``, ``exr``) and ``scenesem decode``'s
    (``output``, ``render``); a null path is a frame that failed.
    """
    refs: list[SemanticsRef] = []
    failed = 0
    try:
        lines = index.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{index}: cannot read the index ({exc})") from None
    for number, line in enumerate(lines, 1):  # loop over frames
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            frame = rec.get("frame")
            name = rec["json"] if "json" in rec else rec["output"]  # run's index / decode's index
        except (ValueError, AttributeError, KeyError, TypeError):
            raise DatasetError(
                f"{index}:{number}: not a scenesem index line (JSON with 'frame' and 'json' or 'output')"
            ) from None
        if not name:
            failed += 1  # the frame failed in the run: no semantics were written
            continue
        path = Path(name)
        if not path.is_absolute() or not path.exists():
            beside = index.parent / path.name
            path = beside if beside.exists() or not path.is_absolute() else path
        refs.append(SemanticsRef(path, float(frame) if isinstance(frame, int | float) else None))
    return refs, failed


def _glob_pattern(pattern: str) -> list[SemanticsRef]:
    p = Path(pattern)
    if _PLACEHOLDER.search(p.parent.as_posix()):
        raise DatasetError(f"{pattern}: only the file name may hold the frame placeholder")
    folder = p.parent
    regex = re.compile("^" + _NUMBER.join(re.escape(part) for part in _PLACEHOLDER.split(p.name)) + "$")
    glob = _PLACEHOLDER.sub("*", p.name)
    refs = []
    for candidate in folder.glob(glob) if folder.is_dir() else ():  # loop over files
        m = regex.match(candidate.name)
        if m:
            refs.append(SemanticsRef(candidate, float(m.group(1))))
    if not refs:
        raise DatasetError(f"{pattern}: no file matches")
    return sorted(refs, key=lambda r: (r.frame, r.json.name))


def semantics_files(source: str | os.PathLike[str]) -> tuple[list[SemanticsRef], int]:
    """The semantics JSONs of a source, in frame order, and the number of frames an index lists as failed.

    Parameters
    ----------
    source : str or path-like
        A run folder, an index, a JSON pattern or one JSON (see the module docstring).

    Returns
    -------
    refs : list of SemanticsRef
    failed : int

    Raises
    ------
    DatasetError
        Nothing found, or a source of another kind.
    """
    text = os.fspath(source)
    path = Path(text)
    if _PLACEHOLDER.search(path.name):
        return _glob_pattern(text), 0
    if path.is_dir():
        index = _index_path(path)
        if index is None:
            raise DatasetError(
                f"{path}: no semantics index (semantics/index.jsonl of a run, or a decode's *.index.jsonl); "
                "pass a JSON pattern such as 'semantics/name.####.json'"
            )
        refs, failed = _read_index(index)
    elif path.suffix == ".jsonl" and path.is_file():
        refs, failed = _read_index(path)
    elif path.is_file():
        refs, failed = [SemanticsRef(path, None)], 0
    elif not path.exists():
        raise DatasetError(f"{path}: no such file or folder")
    else:
        raise DatasetError(f"{path}: not a run folder, an index, a JSON pattern or a semantics JSON")
    if not refs and not failed:
        raise DatasetError(f"{path}: the index lists no frames")
    return refs, failed


def read_semantics(path: Path) -> dict:
    """A semantics JSON as a dict, refusing anything that is not scenesem's."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such semantics JSON") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: cannot read ({exc})") from None
    try:
        doc = json.loads(text)
    except ValueError:
        raise DatasetError(f"{path}: not JSON") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        found = doc.get("schema") if isinstance(doc, dict) else type(doc).__name__
        raise DatasetError(f"{path}: not a scenesem semantics JSON (schema {found!r}, expected {SCHEMA!r})")
    for key in ("objects", "render", "resolution", "verification", "bits"):
        if key not in doc:
            raise DatasetError(f"{path}: not a complete scenesem semantics JSON (no {key!r})")
    return doc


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

    def release(self) -> None:
        """Forget the pixels read so far (the JSON stays)."""
        self._beauty_native = self._beauty = self._ids = self._mask = self._id_aov = self._object_pixels = None
        self._table = None


def _manifest(render: Path, attributes: dict) -> dict[int, str]:
    try:
        return aovs.id_manifest_of(attributes)
    except ValueError as exc:
        raise DatasetError(f"{render}: {exc}") from None


class Dataset(Sequence):
    """The frames of one source, in frame order; frames are made (and read) on access.

    Attributes
    ----------
    refs : list of SemanticsRef
    failed : int
        Frames the index lists as failed (no semantics JSON), not in the dataset.
    """

    def __init__(self, refs: list[SemanticsRef], failed: int = 0):
        self.refs = list(refs)
        self.failed = failed

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return Dataset(self.refs[i])
        if not isinstance(i, int | np.integer):
            raise TypeError(f"dataset indices are integers or slices, not {type(i).__name__}")
        return Frame(self.refs[i])

    def __iter__(self) -> Iterator[Frame]:
        for ref in self.refs:  # loop over frames
            yield Frame(ref)

    def __repr__(self) -> str:
        return f"Dataset({len(self)} frames)"


def open(source: str | os.PathLike[str]) -> Dataset:  # noqa: A001 - the API's name, as in builtins.open
    """The frames of a run folder, index, JSON pattern or JSON file (see the module docstring)."""
    refs, failed = semantics_files(source)
    return Dataset(refs, failed)

