"""Converged references of the peers section, kept across bench runs.

A reference is the mean of two independent renders (other seeds) at half the
reference sample count each: by far the longest part of a peers run (seven
renderer/filter pairs at 2048 spp), and the one part whose time is not
measured. :class:`ReferenceStore` keeps each one in a folder (``scenesem
bench --reference-cache DIR``) under a key that names everything its pixels
depend on: renderer and variant, its version and the source of the code that
renders (scenesem's render and model packages, or the exporter that maps the
frame to the peer), the pixel filter, resolution, depth, the half sample
count and seeds, and a digest of the frame itself (geometry, materials,
lights, camera). Change any of them and the reference is rendered again; a
file whose stored key differs from the one asked for is never used.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Callable, Iterable
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np

from semantics_cli.io.atomic import write_bytes

#: Version of the stored file layout (part of every key).
STORE_FORMAT = 1
#: Dataclass fields that are messages for the user, not inputs of a render.
_NOT_INPUTS = frozenset({"warnings"})


def source_digest(paths: Iterable[Path]) -> str:
    """SHA-256 over the ``.py`` files of ``paths`` (files, or folders searched recursively), in path order."""
    h = hashlib.sha256()
    files: list[Path] = []
    for p in map(Path, paths):  # loop over the given files and folders
        files.extend(sorted(p.rglob("*.py")) if p.is_dir() else [p])
    for f in files:  # loop over source files
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _feed(h, value) -> None:
    """Hash ``value``: arrays by dtype, shape and bytes; dataclasses field by field; the rest by ``repr``."""
    if isinstance(value, np.ndarray):
        h.update(f"{value.dtype.str}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif is_dataclass(value) and not isinstance(value, type):
        h.update(type(value).__name__.encode())
        for f in fields(value):  # loop over the fields of one record
            if f.name in _NOT_INPUTS:
                continue
            h.update(f.name.encode())
            _feed(h, getattr(value, f.name))
    elif isinstance(value, (tuple, list)):
        h.update(f"[{len(value)}".encode())
        for v in value:  # loop over the items of one (short) record list
            _feed(h, v)
    else:
        h.update(repr(value).encode())


def frame_digest(*parts) -> str:
    """SHA-256 of what a render reads: the frame scene, the camera, any further settings."""
    h = hashlib.sha256()
    for part in parts:  # loop over the inputs
        _feed(h, part)
    return h.hexdigest()


class ReferenceStore:
    """References by key in ``folder`` (``None``: nothing kept, every reference rendered)."""

    def __init__(self, folder: str | Path | None) -> None:
        self.folder = Path(folder) if folder is not None else None

    @staticmethod
    def _canonical(key: dict) -> str:
        return json.dumps({"format": STORE_FORMAT, **key}, sort_keys=True, separators=(",", ":"))

    def path(self, key: dict) -> Path | None:
        if self.folder is None:
            return None
        return self.folder / (hashlib.sha256(self._canonical(key).encode()).hexdigest()[:32] + ".npz")

    def load(self, key: dict) -> tuple[np.ndarray, float] | None:
        """The stored image and the seconds it took to render, or None when absent or stored under another key."""
        path = self.path(key)
        if path is None or not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["key"]) != self._canonical(key):
                    return None
                return np.array(data["image"]), float(data["seconds"])
        except (OSError, KeyError, ValueError):
            return None  # unreadable: rendered again and overwritten

    def save(self, key: dict, image: np.ndarray, seconds: float) -> None:
        path = self.path(key)
        if path is None:
            return
        buf = io.BytesIO()
        np.savez_compressed(buf, key=np.array(self._canonical(key)), image=np.asarray(image),
                            seconds=np.float64(seconds))
        write_bytes(path, buf.getvalue())


def own_references(store: ReferenceStore, renders: dict, key_of: Callable[[object], dict], half: int,
                   seeds: tuple[int, int]) -> tuple[dict, dict, set]:
    """Each renderer's reference: the mean of two ``half``-spp renders with ``seeds``, or the stored one.

    ``renders`` maps a name to ``render(spp, seed) -> (image, seconds)``; the
    references not in ``store`` are rendered interleaved (first half of every
    one, then the second halves) and stored. Returns references, render
    seconds (as stored for the cached ones) and the names found in the store.
    """
    reference: dict = {}
    seconds: dict = {}
    cached: set = set()
    for name in renders:  # loop over renderers: what the store has
        hit = store.load(key_of(name))
        if hit is not None:
            reference[name], seconds[name] = hit
            cached.add(name)
    halves: dict = {name: [] for name in renders if name not in reference}
    for seed in seeds:  # the two halves
        for name in halves:  # interleaved
            img, secs = renders[name](half, seed)
            halves[name].append(img)
            seconds[name] = seconds.get(name, 0.0) + secs
    for name, (a, b) in halves.items():  # loop over renderers rendered now
        reference[name] = 0.5 * (a + b)
        store.save(key_of(name), reference[name], seconds[name])
    return reference, seconds, cached
