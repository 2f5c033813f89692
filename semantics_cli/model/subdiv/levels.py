"""Which subdivision level a prim needs in a frame: a renderer's dicing rate, capped.

:class:`SubdivisionOptions` says how levels are chosen (``--subdivision-level``):

* ``level = None`` (the default, *auto*): per prim and frame, the level at
  which the prim's refined edges project to about ``dicing_rate`` pixels (1 px,
  a renderer's usual dicing rate). Each level halves the edges, so the level is
  ``round(log2(edge in pixels / dicing_rate))``: refined edges of typical length
  span 0.7 to 1.4 times the rate. The edge is the root-mean-square length of the
  cage's edges, scaled by the largest scale of any copy and projected at the
  smallest depth of the prims' bounds (the nearest part of the prim sets the
  level of all of it: a prim receding far from the camera is refined more than
  its far side needs). The level is at least 1, at least the largest finite
  crease/corner sharpness (so semi-sharp creases decay before the limit is
  taken, up to the cap) and at most ``max_level``; a prim entirely behind the
  camera gets level 1, and a frame read without a camera :data:`LEVEL_WITHOUT_CAMERA`.
* ``level = 0``: the control cage, not refined (scenesem's behaviour before
  subdivision was supported).
* ``level = N``: every subdivision mesh refined N times.

Either way the level is lowered until the prim's refined faces fit
``max_faces`` (:data:`MAX_FACES`), which bounds the memory a prim's refinement
holds (measured: about 500 bytes of stencils per refined face, 261 MB for a
524,288-quad torus, so ~0.5 GB at the cap, plus the triangles every renderer
holds), and then, highest levels first, until all the frame's refined faces fit
``max_frame_faces`` (:data:`MAX_FRAME_FACES`: about 1 GB of stencils and 4
million triangles) (:func:`fit_frame_budget`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from semantics_cli.model.encoding import SubdivisionRecord

__all__ = [
    "DICING_RATE",
    "LEVEL_WITHOUT_CAMERA",
    "MAX_FACES",
    "MAX_FRAME_FACES",
    "MAX_LEVEL",
    "SubdivisionOptions",
    "choose_level",
    "faces_table",
    "fit_frame_budget",
    "levels_digest",
    "options_for_level",
    "screen_edge_pixels",
]

#: Default target length of a refined edge on screen, in pixels.
DICING_RATE = 1.0
#: Default highest automatic level (4**6 = 4096 refined faces per cage quad).
MAX_LEVEL = 6
#: Default cap on one prim's refined faces (~0.5 GB of stencils).
MAX_FACES = 1 << 20
#: Default cap on the refined faces of every subdivision prim of one frame together (~1 GB of stencils).
MAX_FRAME_FACES = 1 << 21
#: Level of an automatic choice when the frame is read without a camera.
LEVEL_WITHOUT_CAMERA = 2
#: Highest level ``--subdivision-level`` accepts.
LEVEL_LIMIT = 10


@dataclass(frozen=True)
class SubdivisionOptions:
    """How subdivision levels are chosen (see the module docstring).

    Attributes
    ----------
    level : int or None
        None: automatic; 0: the cage; N >= 1: fixed.
    dicing_rate : float
        Pixels a refined edge may span (automatic levels).
    max_level : int
        Highest automatic level.
    max_faces : int
        Refined faces one prim may have (any mode but the cage).
    max_frame_faces : int
        Refined faces all the prims of one frame may have together.
    """

    level: int | None = None
    dicing_rate: float = DICING_RATE
    max_level: int = MAX_LEVEL
    max_faces: int = MAX_FACES
    max_frame_faces: int = MAX_FRAME_FACES

    def __post_init__(self) -> None:
        if self.level is not None and not (0 <= int(self.level) <= LEVEL_LIMIT):
            raise ValueError(f"subdivision level must be in 0..{LEVEL_LIMIT}, got {self.level}")
        if not (math.isfinite(self.dicing_rate) and self.dicing_rate > 0):
            raise ValueError(f"dicing rate must be a positive number of pixels, got {self.dicing_rate}")
        if not 1 <= self.max_level <= LEVEL_LIMIT:
            raise ValueError(f"max subdivision level must be in 1..{LEVEL_LIMIT}, got {self.max_level}")
        if self.max_faces < 1 or self.max_frame_faces < 1:
            raise ValueError(f"max refined faces must be >= 1, got {self.max_faces} / {self.max_frame_faces}")

    @property
    def cage(self) -> bool:
        return self.level == 0

    @property
    def automatic(self) -> bool:
        return self.level is None

    def describe(self) -> str:
        """One line for headers and notes: ``auto (1 px, max level 6, 1048576 faces)``, ``level 3`` or ``cage``."""
        if self.cage:
            return "cage"
        cap = f"{self.max_faces} faces"
        if self.automatic:
            return f"auto ({self.dicing_rate:g} px, max level {self.max_level}, {cap})"
        return f"level {self.level} ({cap})"

    def record(self, prims=(), levels=()) -> SubdivisionRecord:
        """The encoded layer's record of these options (and of the levels chosen per frame)."""
        return SubdivisionRecord(-1 if self.level is None else int(self.level), float(self.dicing_rate),
                                 int(self.max_level), int(self.max_faces), tuple(prims),
                                 tuple(tuple(int(v) for v in row) for row in levels), int(self.max_frame_faces))

    @classmethod
    def of_record(cls, record: SubdivisionRecord) -> SubdivisionOptions:
        """The options an encoding's record says it used."""
        return cls(None if record.level < 0 else int(record.level), record.dicing_rate, record.max_level,
                   record.max_faces, record.max_frame_faces)


def options_for_level(level: int | None) -> SubdivisionOptions | None:
    """``--subdivision-level`` as options: None (not given) -> None, -1 (``auto``) -> automatic, N -> level N.

    Raises
    ------
    ValueError
        N outside 0..:data:`LEVEL_LIMIT`.
    """
    if level is None:
        return None
    return SubdivisionOptions(level=None if int(level) < 0 else int(level))


def levels_digest(levels: dict[str, int]) -> str:
    """A short digest of one frame's subdivision levels (the EXR header's ``scenesem/subdivisionLevels``)."""
    import hashlib

    text = ";".join(f"{k}={int(v)}" for k, v in sorted(levels.items()))
    return hashlib.sha256(text.encode()).hexdigest()[:16] if text else ""


def screen_edge_pixels(edge: float, mats: np.ndarray, local_bounds: np.ndarray, camera) -> float:
    """Pixels a cage edge spans at the nearest depth of any copy (0: every copy is behind the camera).

    Parameters
    ----------
    edge : float
        The cage's (root-mean-square) edge length in local space.
    mats : (k, 4, 4) float64
        Column-vector local-to-world transforms of the copies shown.
    local_bounds : (2, 3) float64
        The cage's local bounds.
    camera : semantics_cli.model.camera.Camera
    """
    mats = np.asarray(mats, dtype=np.float64)
    if mats.shape[0] == 0 or edge <= 0:
        return 0.0
    lin = mats[:, :3, :3]
    scale = np.sqrt(np.max(np.linalg.eigvalsh(np.einsum("kji,kjl->kil", lin, lin)), axis=1))  # spectral norms
    lo, hi = np.asarray(local_bounds, dtype=np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    world = corners @ lin.transpose(0, 2, 1) + mats[:, None, :3, 3]  # (k, 8, 3)
    cam = camera.cam_from_world
    depth = -(world @ cam[2, :3] + cam[2, 3])  # (k, 8) distance along the view axis
    if camera.is_orthographic:
        ahead = (depth.max(axis=1) > 0).any()
        px = max(camera.width / (camera.horizontal_aperture * 0.1), camera.height / (camera.vertical_aperture * 0.1))
        return float(edge * scale.max() * px) if ahead else 0.0
    ahead = depth.max(axis=1) > 0
    if not ahead.any():
        return 0.0
    nearest = np.maximum(depth.min(axis=1), max(camera.near, 1e-9))[ahead]
    px_per_unit = max(camera.width / camera.horizontal_aperture, camera.height / camera.vertical_aperture)
    return float(np.max(edge * scale[ahead] * camera.focal_length * px_per_unit / nearest))


def choose_level(options: SubdivisionOptions, surface, edge_pixels: float | None) -> tuple[int, str | None]:
    """The level of one prim in one frame, and a note when the face cap lowered it.

    Parameters
    ----------
    options : SubdivisionOptions
    surface : semantics_cli.model.subdiv.SubdivisionSurface
    edge_pixels : float or None
        :func:`screen_edge_pixels` of the prim (None: no camera).
    """
    if options.cage:
        return 0, None
    if options.automatic:
        if edge_pixels is None:
            level = LEVEL_WITHOUT_CAMERA
        elif edge_pixels <= options.dicing_rate:
            level = 1
        else:
            level = round(math.log2(edge_pixels / options.dicing_rate))
        level = max(level, math.ceil(min(surface.max_sharpness(), options.max_level)))
        level = int(min(max(level, 1), options.max_level))
    else:
        level = int(options.level)
    wanted = level
    while level > 1 and surface.faces_at(level) > options.max_faces:  # levels
        level -= 1
    note = None
    if level < wanted:
        note = (f"subdivision level lowered from {wanted} to {level} (at most {options.max_faces} refined faces "
                "per prim)")
    return level, note


def faces_table(surfaces) -> np.ndarray:
    """(p, LEVEL_LIMIT + 1) int64: refined faces of every surface at every level (a None surface: 0).

    Parameters
    ----------
    surfaces : sequence of SubdivisionSurface or None
    """
    level = np.arange(LEVEL_LIMIT + 1, dtype=np.int64)
    out = np.zeros((len(surfaces), level.size), dtype=np.int64)
    for i, s in enumerate(surfaces):  # prims (two integers each)
        if s is not None:
            out[i] = [s.faces_at(int(v)) for v in level]
    return out


def fit_frame_budget(levels: np.ndarray, faces_at, budget: int) -> np.ndarray:
    """Lower the highest levels first until the prims' refined faces fit ``budget`` (never below 1).

    Parameters
    ----------
    levels : (p,) int
        The level chosen for each prim (0: a cage, not refined, not counted).
    faces_at : (p, LEVEL_LIMIT + 1) int
        Refined faces of each prim at each level.
    budget : int

    Returns
    -------
    (p,) int64
    """
    levels = np.asarray(levels, dtype=np.int64).copy()
    faces_at = np.asarray(faces_at, dtype=np.int64)
    rows = np.arange(levels.size)
    for _ in range(LEVEL_LIMIT):  # one pass per level lowered
        refined = levels >= 1
        if not refined.any() or faces_at[rows, levels][refined].sum() <= budget:
            break
        top = levels[refined].max()
        if top <= 1:
            break
        levels[refined & (levels == top)] -= 1
    return levels
