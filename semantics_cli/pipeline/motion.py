"""The motion AOV of a render session: neighbour frames, their pixel-centre passes (kept), the flow.

For frame t and ``--motion-step S`` the flow goes to t + S (forward) and t - S
(backward). Each direction needs the neighbour frame's geometry (to carry the
pixel-centre hits of t on their own triangles, :mod:`semantics_cli.model.motion`)
and its camera, and the neighbour's own pixel-centre pass (its depth and hit
triangle, for the occlusion test). A :class:`FramePrep` holds one time's frame,
camera and pixel-centre pass; the render session keeps the preps of the times
it will need again (:class:`MotionTracker`), so when ``render``/``run`` render
consecutive frames S apart every frame's pixel centres are traced once: a
neighbour's pass is kept and becomes that frame's own centre AOVs (object id,
mask, depth, normal: the same deterministic rays, so the same pixels) when it
is rendered. Traced for the motion alone, and never rendered: the neighbours
of the first and last frame of a sequence, every neighbour when the frames are
not S apart (``--frames 1-120x10`` with S = 1), and a neighbour across the edge
of a ``run`` task's batch of frames on another worker.

Ends of the authored range: a neighbour time outside the stage's authored
``startTimeCode .. endTimeCode`` is *held* (the frame does not exist; USD holds
values there): that side's flow and occlusion are 0 everywhere, and its header
time says ``held``.

Neighbour geometry is built by :func:`neighbour_geometry` alone, so a reader
whose triangles depend on per-frame choices (a refinement level picked from the
camera) can build the neighbour with the choices of the frame the points come
from (``FrameScene.subdivision_levels``, ``StageScene.frame(t, levels=...)``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from semantics_cli.model import motion
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene

#: Times closer than this (time codes) are one frame (``1.1 + 0.1`` and ``1.2``).
_TIME_EPS = 1e-6


@dataclass
class FramePrep:
    """One time code as the session renders it: world frame and camera, what is traced, its centre pass.

    Attributes
    ----------
    time : float
    frame, camera : FrameScene, Camera
        World space, shaded (materials and lights).
    traced, traced_camera : FrameScene, Camera
        What is ray traced (recentred, :func:`semantics_cli.render.recentre.recentre`).
    warnings : list of str
        From reading its materials and lights.
    centre : dict or None
        Its pixel-centre pass once traced: ``object_id`` (h, w) int32, ``prim`` (h, w) int64,
        ``bary`` (h, w, 2) float32, and ``depth``/``normal`` when the render asks for them.
    """

    time: float
    frame: FrameScene
    camera: Camera
    traced: FrameScene
    traced_camera: Camera
    warnings: list[str] = field(default_factory=list)
    centre: dict | None = None
    _tris: motion.ObjectTriangles | None = None
    _surface: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def tris(self) -> motion.ObjectTriangles:
        """The frame's (object, triangle within object) table."""
        if self._tris is None:
            self._tris = motion.ObjectTriangles.from_frame(self.frame)
        return self._tris

    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        """Its pixel-centre surface points projected with its camera: ``(pixels (h*w, 2), depth (h*w,))``.

        The points are the hits' barycentric points of their triangles in the world frame (so within float
        rounding of the pixel centres); ``depth`` is along the view axis, ``inf`` on background.
        """
        if self._surface is None:
            from semantics_cli.render.motion import surface_pixels

            self._surface = surface_pixels(self.frame, self.camera, self.centre["prim"], self.centre["bary"])
        return self._surface


def rules_note(step: float, authored_range: tuple[float, float] | None) -> str:
    """The motion AOV's rules, said once per render or run (how its approximations show in the pixels)."""
    held = (f"a neighbour outside the stage's time range {authored_range[0]:g}..{authored_range[1]:g} is held (that "
            "side's flow and occlusion are 0)") if authored_range else "the stage authors no time range: no side is held"
    return (f"motion: flow to t - {step:g} and t + {step:g}, the pixel-centre hit carried on its own triangle; {held}; "
            f"occluded where hidden by a surface nearer by more than {motion.OCCLUSION_TOLERANCE:.1%} of the depth, "
            "off screen or behind the camera; objects whose triangle count changes get flow 0, marked occluded")


def neighbour_geometry(stage, time: float, like: FrameScene) -> FrameScene:
    """The stage's frame at ``time`` built to carry the points of ``like`` (another time's frame).

    The one place neighbour geometry is made: where the reader's triangles depend on
    choices made per frame (``like.subdivision_levels``), the neighbour is built with
    the same ones, so each object keeps its triangle count.
    """
    levels = getattr(like, "subdivision_levels", None)
    if levels is None:
        return stage.frame(time)
    return stage.frame(time, levels=levels)


def same_choices(a: FrameScene, b: FrameScene) -> bool:
    """Whether two frames were built with the same per-frame choices (so one carries the other's points)."""
    la, lb = getattr(a, "subdivision_levels", None), getattr(b, "subdivision_levels", None)
    if la is None or lb is None:
        return la is None and lb is None
    return bool(np.array_equal(np.asarray(la), np.asarray(lb)))


@dataclass(frozen=True)
class MotionArrays:
    """The motion AOV of one frame: (h, w, 2) float32 flows and (h, w) float32 0/1 occlusion, and the times."""

    flow_fwd: np.ndarray
    occluded_fwd: np.ndarray
    flow_bwd: np.ndarray
    occluded_bwd: np.ndarray
    fwd_time: float | None  # None: held
    bwd_time: float | None
    #: (k, 2) float64 per object (stage order): its world bounds' centre projected at t +/- step minus at t,
    #: pixels; NaN where the object is absent in either frame, its centre is behind a camera, or the side is held
    bounds_fwd: np.ndarray | None = None
    bounds_bwd: np.ndarray | None = None

    def bounds_json(self) -> str:
        """The ``scenesem/boundsMotion`` header: ``{"fwd": [[dx, dy] | null, ...], "bwd": [...]}``."""
        def rows(a):
            return [None if not np.isfinite(r).all() else [round(float(r[0]), 4), round(float(r[1]), 4)]
                    for r in a]  # loop over objects
        return json.dumps({"fwd": rows(self.bounds_fwd), "bwd": rows(self.bounds_bwd)}, separators=(",", ":"))

    def planes(self) -> np.ndarray:
        """(h, w, 6) float32 in :data:`semantics_cli.model.aovs.MOTION_CHANNELS` order."""
        return np.concatenate([self.flow_fwd, self.occluded_fwd[..., None],
                               self.flow_bwd, self.occluded_bwd[..., None]], axis=-1).astype(np.float32)


def bounds_motion(frame: FrameScene, camera: Camera, other: FramePrep | None) -> np.ndarray:
    """(k, 2) float64: each object's world-bounds centre projected in ``other`` minus in this frame (NaN: none)."""
    k = frame.num_objects
    out = np.full((k, 2), np.nan)
    if other is None:
        return out
    here, there = motion.bounds_centres(frame), motion.bounds_centres(other.frame)
    ok = np.isfinite(here).all(axis=1) & np.isfinite(there).all(axis=1)
    idx = np.flatnonzero(ok)
    a, _, front_a = camera.project(here[idx])
    b, _, front_b = other.camera.project(there[idx])
    good = front_a & front_b
    out[idx[good]] = b[good] - a[good]
    return out


class MotionTracker:
    """Which neighbour times a frame needs and which preps to keep (see the module docstring)."""

    def __init__(self, step: float, authored_range: tuple[float, float] | None):
        self.step = float(step)
        self.range = authored_range
        self.preps: dict[int, FramePrep] = {}
        self.extra_centre_traces = 0  # neighbours traced for the motion alone (so far)
        self.centre_passes = 0  # pixel-centre passes traced (frames' own and neighbours')
        self.varying_topology: dict[str, float] = {}  # object path -> first time seen

    @staticmethod
    def key(time: float) -> int:
        return int(round(float(time) / _TIME_EPS))

    def held(self, time: float) -> bool:
        if self.range is None:
            return False
        lo, hi = self.range
        return not (lo - _TIME_EPS <= time <= hi + _TIME_EPS)

    def neighbours(self, t: float) -> tuple[float | None, float | None]:
        """(t + step, t - step), None for a held side."""
        fwd, bwd = t + self.step, t - self.step
        return (None if self.held(fwd) else fwd), (None if self.held(bwd) else bwd)

    def get(self, time: float) -> FramePrep | None:
        return self.preps.get(self.key(time))

    def put(self, prep: FramePrep) -> None:
        self.preps[self.key(prep.time)] = prep

    def forget_before(self, t: float) -> None:
        """Drop the preps no frame from ``t`` on needs (times before ``t - step``)."""
        limit = self.key(t - self.step)
        for k in [k for k in self.preps if k < limit]:
            del self.preps[k]

    def compute(self, stage, prep: FramePrep, fwd: FramePrep | None, bwd: FramePrep | None) -> MotionArrays:
        """Both directions of frame ``prep``'s motion (its centre pass traced; neighbours None when held)."""
        from semantics_cli.render.motion import flow_towards

        h, w = prep.camera.height, prep.camera.width
        pixels, _ = prep.surface()
        prim = prep.centre["prim"].reshape(-1)
        bary = prep.centre["bary"].reshape(-1, 2)
        out = []
        bounds = []
        for other in (fwd, bwd):  # the two directions
            bounds.append(bounds_motion(prep.frame, prep.camera, other))
            if other is None:  # held: 0 everywhere
                flow, occluded = np.zeros((h * w, 2), dtype=np.float32), np.zeros(h * w, dtype=np.float32)
            else:
                geometry = other.frame if same_choices(prep.frame, other.frame) else \
                    neighbour_geometry(stage, other.time, prep.frame)
                tris = other.tris if geometry is other.frame else motion.ObjectTriangles.from_frame(geometry)
                self._note_topology(prep, tris, geometry, prim, other.time)
                _, other_depth = other.surface()
                flow, occluded = flow_towards(prep.frame, prep.tris, geometry, tris, prim, bary, pixels,
                                              other.camera, other_depth, other.centre["prim"].reshape(-1))
            out.append((flow.reshape(h, w, 2), occluded.reshape(h, w)))
        (ff, of), (fb, ob) = out
        return MotionArrays(ff, of, fb, ob, None if fwd is None else fwd.time, None if bwd is None else bwd.time,
                            bounds[0], bounds[1])

    def _note_topology(self, prep: FramePrep, tris: motion.ObjectTriangles, geometry: FrameScene, prim: np.ndarray,
                       other_time: float) -> None:
        """Remember the objects seen at t whose points cannot be carried to ``geometry`` (triangle count changes,
        or absent there)."""
        hit_tri = np.zeros(np.asarray(prep.frame.tri_object).size + 1, dtype=bool)
        hit_tri[prim] = True  # -1 (background) marks the extra last entry
        seen = np.zeros(prep.frame.num_objects, dtype=bool)
        seen[np.asarray(prep.frame.tri_object)[hit_tri[:-1]]] = True
        bad = seen & ((prep.tris.counts != tris.counts) | ~np.asarray(geometry.present, dtype=bool))
        for k in np.flatnonzero(bad).tolist():  # the objects concerned (few)
            path = prep.frame.paths[k]
            if path not in self.varying_topology:
                self.varying_topology[path] = other_time
