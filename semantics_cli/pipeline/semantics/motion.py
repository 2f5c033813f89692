"""Per-object screen-space motion for the semantics JSON, from a render's motion AOV.

A render with ``--aovs ...,motion`` (see :mod:`semantics_cli.pipeline.motion`) holds
per-pixel forward and backward flow with occlusion in its ``aux`` part and, in
that part's ``scenesem/boundsMotion`` header, each object's world-bounds centre
projected at t +/- step minus at t. :func:`frame_motion` reads both (from the
parts a ``run`` task has just written, or from the file) and
:func:`object_motion` reduces the flow per object: the mean flow over the
object's pixels at t whose point is not occluded on that side (``null`` when
there is none), with the pixel count it is the mean of.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semantics_cli.errors import DecodeError, ImageError
from semantics_cli.model import aovs


@dataclass(frozen=True)
class FlowImage:
    """The motion AOV of one render.

    Attributes
    ----------
    planes : (h * w, 6) float32
        :data:`~semantics_cli.model.aovs.MOTION_CHANNELS` per pixel.
    step : float or None
        ``scenesem/motionStep``.
    fwd_time, bwd_time : float or None
        The neighbour times (None: held).
    bounds : dict of str to (m, 2) float64
        ``fwd``/``bwd`` bounds-centre motion per id-manifest object (NaN: none), as the header gives it.
    """

    planes: np.ndarray
    step: float | None
    fwd_time: float | None
    bwd_time: float | None
    bounds: dict


def _bounds(text, where: str) -> dict:
    if not text:
        return {}
    try:
        doc = json.loads(text)
        return {side: np.array([[np.nan, np.nan] if r is None else r for r in doc[side]], dtype=np.float64)
                .reshape(-1, 2) for side in ("fwd", "bwd")}
    except (ValueError, KeyError, TypeError):
        raise DecodeError(f"{where}: the {aovs.H_BOUNDS_MOTION} header is not the JSON scenesem writes") from None


def frame_motion(render: str | Path, parts: list | None = None) -> FlowImage | None:
    """The motion AOV of ``render`` (from ``parts`` when given, else the file); None when it has none."""
    from semantics_cli.io import exr

    names = list(aovs.MOTION_CHANNELS)
    if parts is not None:
        aux = next((p for p in parts if p.name == aovs.PART_AUX), None)
        if aux is None or not all(c in aux.channels for c in names):
            return None
        planes = aux.select(names).reshape(-1, len(names))
        head = aux.attributes
    else:
        try:
            headers = exr.read_exr_header(render)
        except ImageError:
            return None
        aux = next((hd for hd in headers if hd.name == aovs.PART_AUX), None)
        if aux is None or not all(c in aux.channels for c in names):
            return None
        planes = exr.read_exr_channels(render, names, part=aovs.PART_AUX).reshape(-1, len(names))
        head = aux.attributes
    step, fwd, bwd = (aovs.flow_time(head.get(k)) for k in (aovs.H_MOTION_STEP, aovs.H_FLOW_FWD_TIME,
                                                           aovs.H_FLOW_BWD_TIME))
    return FlowImage(np.asarray(planes, dtype=np.float32), step, fwd, bwd,
                     _bounds(head.get(aovs.H_BOUNDS_MOTION), str(render)))


@dataclass(frozen=True)
class ObjectMotion:
    """Per-object motion of one frame (k = the JSON's objects).

    Attributes
    ----------
    flow : dict of str to (k, 2) float64
        ``fwd``/``bwd`` mean flow of the object's pixels not occluded on that side (NaN: none).
    pixels : dict of str to (k,) int64
        How many pixels each mean is over.
    bounds : dict of str to (k, 2) float64
        ``fwd``/``bwd`` bounds-centre motion (NaN: none).
    step, fwd_time, bwd_time : float or None
    """

    flow: dict
    pixels: dict
    bounds: dict
    step: float | None
    fwd_time: float | None
    bwd_time: float | None

    def frame_dict(self) -> dict:
        """The document-level ``motion`` record."""
        return {"step": self.step, "fwd_time": self.fwd_time, "bwd_time": self.bwd_time}

    def object_dict(self, i: int) -> dict:
        """Object ``i``'s ``motion`` record."""
        def pair(a):
            r = a[i]
            return [float(r[0]), float(r[1])] if np.isfinite(r).all() else None

        return {
            "flow_fwd": pair(self.flow["fwd"]), "flow_bwd": pair(self.flow["bwd"]),
            "flow_fwd_pixels": int(self.pixels["fwd"][i]), "flow_bwd_pixels": int(self.pixels["bwd"][i]),
            "bounds_flow_fwd": pair(self.bounds["fwd"]), "bounds_flow_bwd": pair(self.bounds["bwd"]),
        }  # fmt: skip


def object_motion(flow: FlowImage, object_of_pixel: np.ndarray, paths, id_paths: dict | None) -> ObjectMotion:
    """Reduce ``flow`` per object.

    Parameters
    ----------
    flow : FlowImage
    object_of_pixel : (h * w,) int64
        JSON object index per pixel (-1 background, -2 unknown).
    paths : sequence of str
        The JSON's object paths (k).
    id_paths : dict of int to str or None
        The render's id manifest (the order of the bounds header).
    """
    k = len(paths)
    obj = np.asarray(object_of_pixel, dtype=np.int64).reshape(-1)
    mine = obj >= 0
    means, counts, bounds = {}, {}, {}
    where = {p: i for i, p in enumerate(paths)}
    # the render's id-manifest rows -> JSON objects, once for both sides (a dict lookup per object)
    pairs = [(rid, where[path]) for rid, path in (id_paths or {}).items() if path in where and rid >= 0]
    rid_of = np.array([r for r, _ in pairs], dtype=np.int64)
    json_of = np.array([j for _, j in pairs], dtype=np.int64)
    for side, first, to in (("fwd", 0, flow.fwd_time), ("bwd", 3, flow.bwd_time)):  # the two directions
        seen = mine & (flow.planes[:, first + 2] == 0.0) & (to is not None)  # a held side has no flow
        o = obj[seen]
        n = np.bincount(o, minlength=k)[:k]
        sx = np.bincount(o, weights=flow.planes[seen, first].astype(np.float64), minlength=k)[:k]
        sy = np.bincount(o, weights=flow.planes[seen, first + 1].astype(np.float64), minlength=k)[:k]
        with np.errstate(invalid="ignore", divide="ignore"):
            means[side] = np.where(n[:, None] > 0, np.stack([sx, sy], axis=1) / n[:, None], np.nan)
        counts[side] = n.astype(np.int64)
        b = np.full((k, 2), np.nan)
        rows = flow.bounds.get(side)
        if rows is not None and rid_of.size:
            ok = rid_of < rows.shape[0]
            b[json_of[ok]] = rows[rid_of[ok]]
        bounds[side] = b
    return ObjectMotion(means, counts, bounds, flow.step, flow.fwd_time, flow.bwd_time)
