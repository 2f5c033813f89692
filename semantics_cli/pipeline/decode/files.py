"""The files ``scenesem decode`` writes besides renders: a frame's semantics JSON (plain or gzip) and the index's name.

:func:`write_semantics` writes one frame's JSON atomically (gzip-compressed,
deterministically, when the name ends in ``.json.gz``), :func:`read_semantics`
reads either form back, :func:`default_index_path` names a run's JSON Lines
index from the output pattern. The driver is :mod:`.sequence`.
"""

from __future__ import annotations

import gzip
import json
import os
import re
from pathlib import Path

from semantics_cli.errors import DecodeError
from semantics_cli.io.atomic import atomic_output, write_bytes, write_text
from semantics_cli.model.frames import strip_placeholders


def default_index_path(output: str) -> Path:
    """``<dir>/<output name without placeholders>.index.jsonl`` for an output pattern."""
    p = Path(output)
    stem = strip_placeholders(p.name)
    for suffix in (".json.gz", ".json"):
        if stem.lower().endswith(suffix):
            stem = stem[: -len(suffix)]
            break
    stem = re.sub(r"[._-]{2,}", ".", stem).strip("._- ") or "semantics"
    return p.parent / f"{stem}.index.jsonl"


def write_semantics(path: Path, text) -> None:
    """Write a frame's semantics JSON atomically; gzip-compressed when ``path`` ends in ``.json.gz``.

    ``text``: the JSON, or an iterable of the pieces whose concatenation it is (written as they come; gzip
    joins them first). An exception while the pieces are made leaves no file.
    The gzip stream is deterministic (no file name, mtime 0), so identical
    semantics give identical files in either form.
    """
    if Path(path).name.lower().endswith(".gz"):
        text = text if isinstance(text, str) else "".join(text)
        write_bytes(path, gzip.compress(text.encode("utf-8"), compresslevel=6, mtime=0), error=DecodeError)
    elif isinstance(text, str):
        write_text(path, text, error=DecodeError)
    else:
        with atomic_output(path, error=DecodeError) as tmp, open(tmp, "xb") as fh:
            for part in text:  # the pieces in order
                fh.write(part.encode("utf-8"))


def read_semantics(path: str | os.PathLike[str]) -> dict:
    """A semantics JSON written by decode, plain (``.json``) or gzip-compressed (``.json.gz``).

    Raises
    ------
    OSError, ValueError
        Unreadable file, not gzip where ``.gz`` says so, or not JSON.
    """
    data = Path(path).read_bytes()
    if data[:2] == b"\x1f\x8b":  # the gzip magic, whatever the name says
        data = gzip.decompress(data)
    return json.loads(data.decode("utf-8"))
