"""Section ``stages``: where one frame's render time goes, stage by stage of the wavefront loop.

One frame of the scene is path-traced on one worker (beauty, depth 8, the
plan's beauty resolution and spp) with every AOV, and the integrator's own
per-stage clock (:attr:`semantics_cli.render.integrator.RenderStats.stage_seconds`,
always on) is reported beside the baseline of the same run: the render call's
wall time. Stage seconds add up to the work inside the tiles; the rest of the
wall time is frame set-up (film, tables) and EXR-free bookkeeping.

With numba installed the frame is rendered twice, interleaved: with the numpy
reference stages and with the compiled kernels (``render/kernels.py``), each
after its own warm-up render (whose time, compiling or loading the kernels,
is reported too).
"""

from __future__ import annotations

import time as _time

from semantics_cli.model.frames import frame_label
from semantics_cli.render import RenderConfig, fused, kernels, make_accelerator, render_frame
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
    backends = ("numpy", "numba") if kernels.COMPILED else ("numpy",)
    saved = kernels.ACTIVE, fused.ENABLED
    fused.ENABLED = False  # stage by stage: the compiled wavefront (the fused bounce is one stage, fused_paths)
    runs: dict[str, tuple[dict, float, float]] = {}
    try:
        for backend in backends:  # loop over the kernel implementations (two)
            kernels.ACTIVE = backend == "numba"
            t0 = _time.perf_counter()
            render_frame(frame, camera, RenderConfig(spp=1, aovs=cfg.aovs), accel=accel)  # warm-up: BVH, kernels
            warm = _time.perf_counter() - t0
            t0 = _time.perf_counter()
            result = render_frame(frame, camera, cfg, accel=accel)
            runs[backend] = (result.stats.stage_seconds, _time.perf_counter() - t0, warm)
    finally:
        kernels.ACTIVE, fused.ENABLED = saved
    samples = w * h * p.beauty_spp
    head = ["stage"]
    for backend in backends:  # two
        head += [f"{backend} s", f"{backend} share", f"{backend} µs/sample"]
    walls = ", ".join(f"{b} {fmt(runs[b][1], 3)} s" for b in backends)
    table = Table(
        f"Frame {frame_label(t)} at {w}×{h}, {p.beauty_spp} spp, depth 8, 1 worker, all AOVs "
        f"(baseline: the render call, {walls} wall; the compiled wavefront, SCENESEM_FUSED=off)",
        head + (["numpy / numba"] if len(backends) == 2 else []),
    )
    for name in (*STAGE_NAMES, "all stages"):  # loop over the loop's named stages
        row = [name]
        for backend in backends:  # two
            stages, wall, _ = runs[backend]
            total = sum(stages.values())
            sec_ = total if name == "all stages" else stages.get(name, 0.0)
            suffix = "" if backend == "numpy" else "_numba"
            ctx.record("stages", "all" if name == "all stages" else name, "seconds" + suffix, sec_, "s")
            row += [fmt(sec_, 4), f"{100 * sec_ / total:.1f} %" if total else "–", fmt(1e6 * sec_ / samples, 3)]
        if len(backends) == 2:
            a, b = (sum(runs[x][0].values()) if name == "all stages" else runs[x][0].get(name, 0.0) for x in backends)
            row.append(f"{a / b:.2f}×" if b > 0 else "–")
        table.rows.append(row)
    for backend in backends:  # two
        suffix = "" if backend == "numpy" else "_numba"
        ctx.record("stages", "render_call", "wall_seconds" + suffix, runs[backend][1], "s")
        ctx.record("stages", "warm_up", "wall_seconds" + suffix, runs[backend][2], "s")
    table.notes.append("Stage clocks are wall seconds summed over tiles (one worker here, so they are the "
                       "frame's own); the gap to the wall time is per-frame set-up outside the tile loop.")
    if len(backends) == 2:
        table.notes.append("With the kernels the surface interactions are computed in the compaction pass: "
                           "compare numpy's compact + interaction with numba's compact.")
        table.notes.append(f"Warm-up render (1 spp): numpy {fmt(runs['numpy'][2], 3)} s, numba "
                           f"{fmt(runs['numba'][2], 3)} s (compiles the kernels, or loads them from numba's cache).")
    else:
        table.notes.append("numba is not installed (pip install 'scenesem[jit]'): numpy stages only.")
    sec.tables.append(table)
