"""What a bench run is asked for (:class:`BenchConfig`) and the sizes it resolves to (:class:`Plan`).

:func:`make_plan` is the one place where the full and the quick defaults are
chosen; the sections read only the plan (and the config's scene, seed, frame,
quick and peers flags).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from semantics_cli.tools.bench.names import SECTIONS

DEFAULT_SCENE = Path("data/table.usda")


@dataclass(frozen=True)
class BenchConfig:
    """Options of one bench run (``None`` picks the full or the quick default).

    Attributes
    ----------
    scene : Path
        The stage to measure (default: the bundled ``data/table.usda``).
    out : Path
        Output folder for report.md, results.json, results.csv, the plots and ``work/``.
    quick : bool
        Tiny sizes (seconds in all): for the smoke test, never for numbers.
    peers : bool
        Run the ``peers`` section (Mitsuba 3 / Blender when importable).
    sections : tuple of str
        Sections to run, a subset of :data:`~semantics_cli.tools.bench.names.SECTIONS`,
        run in that order.
    resolution : (int, int) or None
        Encode, coverage, bits and decode resolution (1920x1080; quick 320x180).
    coverage_frames : str or None
        Frame spec of the coverage study (every 15th frame; quick: 2 frames).
    bits_frames : str or None
        Frame spec of the bits study (every frame; quick: 2 frames).
    frame : float or None
        Time code of the render and decode sections (30, else the first).
    beauty_resolution : (int, int) or None
        Resolution of the render throughput measurement (640x360; quick 96x54).
    render_resolution : (int, int) or None
        Resolution of the samples/depth trade and its reference (256x144; quick 48x27).
    reference_spp : int or None
        Samples per pixel of the converged reference (2048 at max depth 16; quick 16).
    spps, depths : tuple of int or None
        The samples sweep (at max depth 8) and the depth sweep (at ``depth_spp``).
    depth_spp : int or None
        Samples per pixel of the depth sweep (64; quick 4).
    scaling_frames : int or None
        Frames of the scaling run (24; quick 4).
    export_frames : int or None
        Frames of the run the export section exports (120 at 1920x1080; quick 4 at 96x54).
    peer_budgets : tuple of float or None
        Render-time budgets (seconds) of the ``peers`` section's equal-time comparison (10 and 60; quick 0.5).
    peer_frames : tuple of str or None
        Frames the ``peers`` section compares, a subset of ``peers.PEER_FRAMES``: ``bundled`` (the stage's
        render frame) and ``glass`` (a heavier numpy-built glass table); default both, quick ``bundled``.
    reference_cache : Path or None
        Folder keeping the ``peers`` section's converged references across runs (None: rendered every run);
        see :mod:`~semantics_cli.tools.bench.references`.
    workers : int
        Render workers (0 = every core; the quick mode uses 1).
    seed : int
        Seed of the random codes (storage) and of the renders.
    """

    scene: Path = DEFAULT_SCENE
    out: Path = Path("bench-out")
    quick: bool = False
    peers: bool = False
    sections: tuple[str, ...] = SECTIONS
    resolution: tuple[int, int] | None = None
    coverage_frames: str | None = None
    bits_frames: str | None = None
    frame: float | None = None
    beauty_resolution: tuple[int, int] | None = None
    render_resolution: tuple[int, int] | None = None
    reference_spp: int | None = None
    spps: tuple[int, ...] | None = None
    depths: tuple[int, ...] | None = None
    depth_spp: int | None = None
    scaling_frames: int | None = None
    export_frames: int | None = None
    peer_budgets: tuple[float, ...] | None = None
    reference_cache: Path | None = None
    workers: int = 0
    seed: int = 0
    peer_frames: tuple[str, ...] | None = None


@dataclass(frozen=True)
class Plan:
    """The concrete sizes of one run (BenchConfig with every default resolved)."""

    resolution: tuple[int, int]
    encode_bits: tuple[int, ...]
    encode_frames: str | None
    coverage_frames: str | None
    coverage_bits: int
    bits_list: tuple[int, ...]
    bits_frames: str | None
    storage_size: int
    storage_bits: tuple[int, ...]
    beauty_resolution: tuple[int, int]
    beauty_spp: int
    render_resolution: tuple[int, int]
    reference_spp: int
    reference_depth: int
    trade_depth: int
    spps: tuple[int, ...]
    depths: tuple[int, ...]
    depth_spp: int
    decode_bits: int
    decode_repeats: int
    scaling_frames: int
    scaling_resolution: tuple[int, int]
    scaling_spp: int
    export_frames: int
    export_resolution: tuple[int, int]
    semantics_frames: int
    peer_budgets: tuple[float, ...]
    workers: int
    cold_cli: bool
    peer_frames: tuple[str, ...] = ("bundled", "glass")
    #: the scale section: instance counts, nested-variant counts, counts with a beauty render and its spp,
    #: counts also run flattened (the baseline), counts whose ids are checked against a flattened ray cast,
    #: the instanced frame of the raw ray rates and their resolution
    scale_copies: tuple[int, ...] = ()
    scale_nested: tuple[int, ...] = ()
    scale_beauty: tuple[int, ...] = ()
    scale_beauty_spp: int = 16
    scale_flatten: tuple[int, ...] = ()
    scale_agreement: tuple[int, ...] = ()
    scale_raw_copies: int = 10_000
    scale_raw_resolution: tuple[int, int] = (1920, 1080)


def make_plan(cfg: BenchConfig) -> Plan:
    """Resolve every ``None`` of ``cfg`` to its full or quick default."""
    q = cfg.quick
    workers = cfg.workers or (1 if q else (os.cpu_count() or 1))
    return Plan(
        resolution=tuple(cfg.resolution or ((320, 180) if q else (1920, 1080))),
        encode_bits=(8, 16),
        encode_frames="quick" if q else None,
        coverage_frames=cfg.coverage_frames or ("quick" if q else "every15"),
        coverage_bits=16,
        bits_list=(4, 8, 16) if q else (4, 8, 12, 16, 24, 32, 48, 64),
        bits_frames=cfg.bits_frames or ("quick" if q else None),
        storage_size=16 if q else 128,
        storage_bits=tuple(range(1, 65)),
        beauty_resolution=tuple(cfg.beauty_resolution or ((96, 54) if q else (640, 360))),
        beauty_spp=4 if q else 16,
        render_resolution=tuple(cfg.render_resolution or ((48, 27) if q else (256, 144))),
        reference_spp=int(cfg.reference_spp or (16 if q else 2048)),
        reference_depth=16,
        trade_depth=8,
        spps=tuple(cfg.spps or ((1, 4) if q else (1, 4, 16, 64, 256, 1024))),
        depths=tuple(cfg.depths or ((1, 2, 4) if q else (1, 2, 4, 8, 16))),
        depth_spp=int(cfg.depth_spp or (4 if q else 64)),
        decode_bits=16,
        decode_repeats=1 if q else 3,
        scaling_frames=int(cfg.scaling_frames or (4 if q else 24)),
        scaling_resolution=(64, 36) if q else (320, 180),
        scaling_spp=2 if q else 8,
        export_frames=int(cfg.export_frames or (4 if q else 120)),
        export_resolution=(96, 54) if q else (1920, 1080),
        semantics_frames=4 if q else 120,
        peer_budgets=tuple(float(b) for b in (cfg.peer_budgets or ((0.5,) if q else (10.0, 60.0)))),
        workers=int(workers),
        cold_cli=not q,
        peer_frames=tuple(cfg.peer_frames or (("bundled",) if q else ("bundled", "glass"))),
        scale_copies=(50, 200) if q else (1_000, 10_000, 100_000, 1_000_000),
        scale_nested=(200,) if q else (10_000, 1_000_000),
        scale_beauty=(200,) if q else (10_000, 1_000_000),
        scale_beauty_spp=2 if q else 16,
        scale_flatten=(50,) if q else (1_000,),
        scale_agreement=(50, 200) if q else (1_000, 10_000),
        scale_raw_copies=200 if q else 10_000,
        scale_raw_resolution=(160, 90) if q else (1920, 1080),
    )
