"""Section ``stages``: where one frame's render time goes, stage by stage of the wavefront loop.

One frame of the scene is path-traced on one worker (beauty, depth 8, the
plan's beauty resolution and spp) with every AOV, and the integrator's own
per-stage clock (:attr:`semantics_cli.render.integrator.RenderStats.stage_seconds`,
always on) is reported beside the baseline of the same run: the render call's
wall time. Stage seconds add up to the work inside the tiles; the rest of the
wall time is frame set-up (film, tables) and EXR-free bookkeeping.
"""

from __future__ import annotations

import time as _time

from semantics_cli.model.frames import frame_label
from semantics_cli.render import RenderConfig, make_accelerator, render_frame
from semantics_cli.render.path import STAGE_NAMES
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt

TITLE = "Integrator stages: seconds per stage of one frame (issue 9 §3)"


def run(ctx: Context, sec: SectionResult) -> None:
    """Time every stage of one frame into ``sec`` (see the module docstring)."""
    p = ctx.plan
    t, frame, camera = ctx.render_scene(p.beauty_resolution)
    w, h = p.beauty_resolution
    accel = make_accelerator(frame)
    cfg = RenderConfig(spp=p.beauty_spp, max_depth=8, frame_index=int(round(t * 1000)),
                       aovs=frozenset({"beauty", "object_id", "depth", "normal", "crypto"}))
    render_frame(frame, camera, RenderConfig(spp=1, aovs=cfg.aovs), accel=accel)  # warm-up: BVH build
    t0 = _time.perf_counter()
    result = render_frame(frame, camera, cfg, accel=accel)
    wall = _time.perf_counter() - t0
    stages = result.stats.stage_seconds
    total = sum(stages.values())
    table = Table(
        f"Frame {frame_label(t)} at {w}×{h}, {p.beauty_spp} spp, depth 8, 1 worker, all AOVs "
        f"(baseline: the render call, {fmt(wall, 3)} s wall)",
        ["stage", "seconds", "share of stages", "share of wall", "µs per camera sample"],
    )
    samples = w * h * p.beauty_spp
    for name in STAGE_NAMES:  # loop over the loop's named stages
        s = stages.get(name, 0.0)
        ctx.record("stages", name, "seconds", s, "s")
        table.rows.append([name, fmt(s, 4), f"{100 * s / total:.1f} %" if total else "–",
                           f"{100 * s / wall:.1f} %" if wall else "–", fmt(1e6 * s / samples, 3)])
    table.rows.append(["all stages", fmt(total, 4), "100 %", f"{100 * total / wall:.1f} %" if wall else "–",
                       fmt(1e6 * total / samples, 3)])
    ctx.record("stages", "all", "seconds", total, "s")
    ctx.record("stages", "render_call", "wall_seconds", wall, "s")
    table.notes.append("Stage clocks are wall seconds summed over tiles (one worker here, so they are the "
                       "frame's own); the gap to the wall time is per-frame set-up outside the tile loop.")
    sec.tables.append(table)
