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

Motion (renders made with ``--aovs ...,motion``, :mod:`semantics_cli.dataset.motion`):
  * ``flow_fwd``, ``flow_bwd`` : (h, w, 2) float32, pixels, x right, y down: where each
    pixel's surface point is at t + step / t - step minus where it is at t;
  * ``occluded_fwd``, ``occluded_bwd`` : (h, w) bool, hidden / off screen / behind the camera there;
  * :func:`triplets` yields (t - step, t, t + step) frames for interpolation training.

Reading the ids checks the render against the JSON: the render must be the
JSON's size, every id must be in the render's id manifest, and (for a JSON
decoded from this id AOV) every object's id pixels must number its
``visible_pixels``; a disagreement raises :class:`~semantics_cli.errors.DatasetError`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence

import numpy as np

from semantics_cli.dataset.frame import Frame
from semantics_cli.dataset.motion import FlowChannels, Triplet, triplets
from semantics_cli.dataset.sources import SCHEMA, SemanticsRef, read_semantics, semantics_files

__all__ = ["SCHEMA", "Dataset", "FlowChannels", "Frame", "SemanticsRef", "Triplet", "open", "read_semantics",
           "semantics_files", "triplets"]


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
