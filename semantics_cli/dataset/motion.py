"""Motion for training: a frame's flow channels, and (t - step, t, t + step) frame triplets.

A render made with ``--aovs ...,motion`` holds, in its ``aux`` part, forward and
backward flow (pixels, x right, y down: position at t +/- step minus position
at t) and their occlusion (1 where the point is hidden, off screen or behind
the camera at t +/- step); its header names the step and the neighbour times
(``held`` where the neighbour lies outside the stage's time range: that side is
all 0). :class:`~semantics_cli.dataset.frame.Frame` exposes them as
``flow_fwd``/``flow_bwd`` and ``occluded_fwd``/``occluded_bwd``;
:func:`triplets` pairs each frame with its neighbours for interpolation
training.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from semantics_cli.errors import DatasetError, ScenesemError
from semantics_cli.io.exr import read_exr_header, read_exr_parts
from semantics_cli.model import aovs


@dataclass(frozen=True)
class FlowChannels:
    """The motion AOV of one render.

    Attributes
    ----------
    flow_fwd, flow_bwd : (h, w, 2) float32
        Pixels, x right, y down.
    occluded_fwd, occluded_bwd : (h, w) bool
    step : float or None
        The render's ``--motion-step``.
    fwd_time, bwd_time : float or None
        The neighbour times the flows go to (None: held, that side is 0).
    """

    flow_fwd: np.ndarray
    flow_bwd: np.ndarray
    occluded_fwd: np.ndarray
    occluded_bwd: np.ndarray
    step: float | None
    fwd_time: float | None
    bwd_time: float | None


def motion_header(render: Path) -> dict | None:
    """The aux part's header of a render with the motion AOV; None when it has none (or cannot be read)."""
    try:
        headers = read_exr_header(render)
    except ScenesemError:
        return None
    aux = next((h for h in headers if h.name == aovs.PART_AUX), None)
    if aux is None or not all(c in aux.channels for c in aovs.MOTION_CHANNELS):
        return None
    return dict(aux.attributes)


def read_flow(render: Path, named_by: Path) -> FlowChannels:
    """The motion channels of ``render`` (named by the semantics JSON ``named_by``).

    Raises
    ------
    DatasetError
        The render is missing or has no motion AOV.
    """
    if not render.is_file():
        raise DatasetError(f"{render}: render missing (named by {named_by})")
    try:
        parts = read_exr_parts(render, {aovs.PART_AUX: list(aovs.MOTION_CHANNELS)})
    except ScenesemError as exc:
        raise DatasetError(f"{render}: no motion AOV ({str(exc).removeprefix(f'{render}: ')}): render with "
                           "--aovs ...,motion") from None
    aux = parts.get(aovs.PART_AUX)
    if aux is None:
        raise DatasetError(f"{render}: no motion AOV (no {aovs.PART_AUX!r} part): render with --aovs ...,motion")
    planes = aux.select(list(aovs.MOTION_CHANNELS)).astype(np.float32, copy=False)
    head = aux.attributes
    return FlowChannels(
        flow_fwd=np.ascontiguousarray(planes[..., 0:2]), flow_bwd=np.ascontiguousarray(planes[..., 3:5]),
        occluded_fwd=planes[..., 2] != 0.0, occluded_bwd=planes[..., 5] != 0.0,
        step=aovs.flow_time(head.get(aovs.H_MOTION_STEP)),
        fwd_time=aovs.flow_time(head.get(aovs.H_FLOW_FWD_TIME)),
        bwd_time=aovs.flow_time(head.get(aovs.H_FLOW_BWD_TIME)),
    )  # fmt: skip


class Triplet(NamedTuple):
    """Three frames ``step`` apart: the middle one is what an interpolator learns to make from the others."""

    previous: object  # Frame at t - step
    current: object  # Frame at t
    next: object  # Frame at t + step
    step: float


def triplets(source, step: float | None = None, include_unverified: bool = False) -> Iterator[Triplet]:
    """Every (t - step, t, t + step) triplet of a source's frames, in frame order.

    Parameters
    ----------
    source : Dataset, or anything :func:`semantics_cli.dataset.open` takes
    step : float, optional
        Time codes between the frames of a triplet. Default: the motion step of
        the first render made with the motion AOV, else the smallest spacing of
        the frames.
    include_unverified : bool
        Also frames whose verification status is not ``verified`` (default: such a
        frame is in no triplet).

    Yields
    ------
    Triplet
        Frames with their semantics (``frame.semantics``) and, when rendered
        with it, their flow (``frame.flow_fwd`` ...).
    """
    from semantics_cli.dataset import Dataset
    from semantics_cli.dataset import open as open_dataset

    data = source if isinstance(source, Dataset) else open_dataset(source)
    frames = [f for f in data if include_unverified or f.status == "verified"]  # loop over frames
    times = np.array([f.frame for f in frames], dtype=np.float64)
    order = np.argsort(times, kind="stable")
    frames = [frames[i] for i in order.tolist()]
    times = times[order]
    if step is None:
        step = _default_step(frames, times)
    if step is None or not step > 0:
        return
    tol = 1e-6 * max(1.0, abs(step))
    for i, frame in enumerate(frames):  # loop over frames
        lo = np.searchsorted(times, times[i] - step - tol)
        hi = np.searchsorted(times, times[i] + step - tol)
        if lo < len(times) and abs(times[lo] - (times[i] - step)) <= tol and \
                hi < len(times) and abs(times[hi] - (times[i] + step)) <= tol:
            yield Triplet(frames[lo], frame, frames[hi], float(step))


def _default_step(frames, times: np.ndarray) -> float | None:
    for frame in frames:  # the first frame rendered with the motion AOV decides
        head = motion_header(frame.render_path)
        if head is not None and aovs.flow_time(head.get(aovs.H_MOTION_STEP)):
            return aovs.flow_time(head.get(aovs.H_MOTION_STEP))
    gaps = np.diff(np.unique(times))
    return float(gaps.min()) if gaps.size else None
