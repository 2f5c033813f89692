"""Where a dataset's frames come from: run folders, indexes, JSON patterns and single semantics JSONs.

:func:`semantics_files` turns a source (see :mod:`semantics_cli.dataset`) into the
semantics JSONs it holds, in frame order; :func:`read_semantics` reads one,
refusing anything that is not scenesem's.
"""

from __future__ import annotations

import gzip
import json
import os
import re
import zlib
from dataclasses import dataclass
from pathlib import Path

from semantics_cli.errors import DatasetError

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
    """The JSONs an index lists: a relative path is relative to the index's folder (what scenesem writes); of an
    older index's absolute paths, moved and copied folders are followed (a JSON of the same name beside the index is
    the one meant, else the path recorded).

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
        beside = index.parent / path.name
        if not path.is_absolute() and (index.parent / path).exists():
            path = index.parent / path  # relative to the index's folder, as scenesem writes indexes now
        elif path.is_absolute() and beside.is_file() and path.parent.resolve() != index.parent.resolve():
            path = beside  # a copied folder: its own JSONs (and so renders), not the original's the index names
        elif not path.is_absolute() or not path.exists():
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
    """A semantics JSON as a dict (plain or gzip-compressed, as ``decode -o '....json.gz'`` writes it), refusing
    anything that is not scenesem's."""
    try:
        data = Path(path).read_bytes()
        if data[:2] == b"\x1f\x8b":  # gzip-compressed (decode's ``.json.gz`` output), whatever the name says
            data = gzip.decompress(data)
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such semantics JSON") from None
    except (gzip.BadGzipFile, EOFError, zlib.error):
        raise DatasetError(f"{path}: a damaged gzip stream, not a semantics JSON") from None
    except UnicodeDecodeError:  # e.g. a render given where its JSON is meant
        raise DatasetError(f"{path}: not a semantics JSON (not UTF-8 text); give a run folder, an index, "
                           "a JSON pattern such as 'semantics/name.####.json' or one semantics JSON") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read ({exc.strerror or exc})") from None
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
