"""Work units of a frame: tiles, the sample passes inside a tile, and what a traced tile reports.

A frame is split into tiles of consecutive pixels (row-major): ``centre`` tiles
(one ray per pixel centre, for ``object_id``/``mask``/``depth``/``normal``/``hits``) and
``beauty`` tiles of at most ``batch_size // spp`` pixels (path tracing and
Cryptomatte coverage). A beauty tile with more samples than ``batch_size``
paths traces them in sample passes (:func:`plan_passes`), so memory is bounded
whatever the resolution and spp. Tiles and passes depend only on the image size
and the config, never on the worker count: with stateless sampling this is what
keeps the image bit-identical for any number of workers. A small frame (or one
at few spp) still has :data:`MIN_BEAUTY_TILES` beauty tiles, not the one or few
``batch_size`` would give (one tile is one worker's: a 320x180 frame at 4 spp
was a single tile, and at 16 spp four, three of them long). The last two tiles'
worth of pixels of a frame with many tiles go in quarter-size tiles, so that no
worker is left waiting for one long tile at the end.

A traced tile returns a :class:`TileOutput`: its arrays for the film and its
:class:`TileStats` (wall seconds per stage, rays traced), which the frame sums
over tiles and workers. :class:`StageClock` charges wall time to stage names.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from semantics_cli.render.config import RenderConfig

#: AOVs traced by centre tiles and by beauty tiles.
CENTRE_AOVS = frozenset({"object_id", "depth", "normal", "hits"})
BEAUTY_AOVS = frozenset({"beauty", "crypto"})
#: Largest centre tile (one ray per pixel).
_CENTRE_TILE = 1 << 16
#: The last ``_TAPER_TILES`` full beauty tiles' pixels are traced as tiles ``_TAPER_SPLIT`` times smaller, so
#: the workers finish a frame together (the wait for the last long tile is what idles the others).
_TAPER_TILES = 2
_TAPER_SPLIT = 4
#: Beauty tiles a frame has at least (when it has that many pixels): enough for the workers to share it.
MIN_BEAUTY_TILES = 16
#: ... but no tile of fewer paths than this: a tile's fixed costs (its arrays, its trip to a worker) stay small.
_MIN_TILE_PATHS = 1 << 14


@dataclass(frozen=True)
class Tile:
    """A unit of work: pixels ``start .. start + count - 1``; ``kind`` is "beauty" or "centre"."""

    kind: str
    start: int
    count: int


@dataclass(frozen=True)
class SamplePass:
    """Samples ``first_sample .. first_sample + samples - 1`` of every pixel of a beauty tile, traced together."""

    first_sample: int
    samples: int


def plan_tiles(width: int, height: int, config: RenderConfig) -> list[Tile]:
    """The frame's work units; they depend only on size and config, never on the worker count."""
    num = width * height
    tiles: list[Tile] = []
    if config.aovs & CENTRE_AOVS:
        step = min(config.batch_size, _CENTRE_TILE)
        tiles += [Tile("centre", s, min(step, num - s)) for s in range(0, num, step)]
    if config.aovs & BEAUTY_AOVS:
        step = max(1, config.batch_size // config.spp)
        if num // step < MIN_BEAUTY_TILES:  # a small frame, or few spp: smaller tiles, for the workers to share
            step = min(step, max(-(-num // MIN_BEAUTY_TILES), _MIN_TILE_PATHS // config.spp, 1))
        # full tiles, then the tail (the last _TAPER_TILES full tiles and the partial one) in smaller ones
        full = num // step
        head = (full - _TAPER_TILES) * step if full > 2 * _TAPER_TILES else num
        tiles += [Tile("beauty", s, min(step, head - s)) for s in range(0, head, step)]
        small = max(1, step // _TAPER_SPLIT)
        tiles += [Tile("beauty", s, min(small, num - s)) for s in range(head, num, small)]
    # beauty tiles first: they are the long ones (better load balance)
    tiles.sort(key=lambda t: t.kind != "beauty")
    return tiles


def plan_passes(pixels: int, config: RenderConfig) -> list[SamplePass]:
    """The sample passes of a beauty tile of ``pixels`` pixels: at most ``batch_size`` paths each."""
    per_pass = max(1, min(config.spp, config.batch_size // max(1, pixels)))
    return [SamplePass(s, min(per_pass, config.spp - s)) for s in range(0, config.spp, per_pass)]


@dataclass
class TileStats:
    """What tracing tiles cost; sums over tiles and workers (:meth:`merge`).

    Attributes
    ----------
    stage_seconds : dict of str to float
        Wall seconds per stage name (``path.STAGE_NAMES``).
    closest_rays, shadow_rays : int
        Rays traced.
    cutout_rays, cutout_exhausted : int
        Rays continued past absent (cut-out or coverage) surfaces, once per layer crossed; rays that crossed
        ``cutout.MAX_LAYERS`` of them and kept their last hit (``render/cutout.py``).
    beauty_path : str
        How beauty paths were traced (``fused.beauty_path``: ``fused`` or ``wavefront: <why>``); "" without any.
    """

    stage_seconds: dict[str, float] = field(default_factory=dict)
    closest_rays: int = 0
    shadow_rays: int = 0
    cutout_rays: int = 0
    cutout_exhausted: int = 0
    beauty_path: str = ""

    def merge(self, other: TileStats) -> None:
        for name, seconds in other.stage_seconds.items():  # loop over stage names
            self.stage_seconds[name] = self.stage_seconds.get(name, 0.0) + seconds
        self.closest_rays += other.closest_rays
        self.shadow_rays += other.shadow_rays
        self.cutout_rays += other.cutout_rays
        self.cutout_exhausted += other.cutout_exhausted
        self.beauty_path = self.beauty_path or other.beauty_path  # one frame: the same on every tile


class StageClock:
    """Charges wall time to stage names: ``lap(name)`` adds the seconds since the previous lap (or the start)."""

    def __init__(self, stage_seconds: dict[str, float]) -> None:
        self.stage_seconds = stage_seconds
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.stage_seconds[name] = self.stage_seconds.get(name, 0.0) + (now - self._last)
        self._last = now


@dataclass
class TileOutput:
    """What tracing one tile returns: named arrays for ``film.FrameFilm.add`` and its cost."""

    tile: Tile
    arrays: dict
    stats: TileStats = field(default_factory=TileStats)
