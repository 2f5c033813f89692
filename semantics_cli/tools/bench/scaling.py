"""Section ``scaling``: ``scenesem run`` on 1 vs 2 Dask workers and the per-task overhead.

The baseline is the same frames rendered and decoded alone in this process,
warm, before and after the Dask runs.
"""

from __future__ import annotations

import os
import time as _time
from dataclasses import replace
from pathlib import Path

import numpy as np

from semantics_cli.errors import ScenesemError
from semantics_cli.io import exr
from semantics_cli.model.frames import frame_label
from semantics_cli.pipeline.decode import decode_frame_files
from semantics_cli.pipeline.encode import encode_scene
from semantics_cli.pipeline.render import RenderSession
from semantics_cli.pipeline.run import RunConfig, run_pipeline
from semantics_cli.render import accel
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, met

TITLE = "Scaling on Dask: 1 vs 2 workers, per-task overhead (issue 6 §4)"


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the Dask scaling into ``sec`` (see the module docstring)."""
    p = ctx.plan
    st = ctx.stage()
    a = float(st.start_time)
    n = p.scaling_frames
    spec = f"{frame_label(a)}-{frame_label(a + n - 1)}"
    w, h = p.scaling_resolution
    run_options = dict(frames=spec, encode=dict(resolution=(w, h)), render=dict(spp=p.scaling_spp))
    run_cfg = RunConfig.of(Path(ctx.cfg.scene), ctx.work, **run_options)
    # the same frames rendered and decoded alone in this process (stage open, accelerator and decoder warm),
    # before and after the Dask runs, as the baseline of the per-task overhead
    alone_dir = ctx.dir("scaling_alone")
    enc = alone_dir / "alone.encoded.usda"
    encode_scene(replace(run_cfg.encode, output=enc))
    session = RenderSession(replace(run_cfg.render, scene=enc, output=str(alone_dir / "f.####.exr")))
    json_pattern = str(alone_dir / "f.####.json")
    probe = [a + i for i in range(1, min(n, 4))] or [a]

    def alone_times() -> list[float]:
        out = []
        for t in probe:  # loop over a few frames
            t0 = _time.perf_counter()
            res = session.render(t)
            decode_frame_files(encoded=enc, exr=res.path, output=json_pattern, time=t)
            out.append(_time.perf_counter() - t0)
        return out

    warm = session.render(a)
    decode_frame_files(encoded=enc, exr=warm.path, output=json_pattern, time=a)
    before = alone_times()
    runs = {}
    saved_env = dict(os.environ)  # a LocalCluster's nanny writes its pre-spawn environment into this process
    try:
        for workers in (1, 2):  # loop over worker counts
            out = ctx.work / f"scaling_{workers}w"
            rep = run_pipeline(RunConfig.of(Path(ctx.cfg.scene), out, workers=workers, **run_options))
            failed = [f for f in rep.frames if f.status == "failed"]
            if failed:
                raise ScenesemError(f"scenesem run with {workers} worker(s): {len(failed)} frames failed, "
                                    f"e.g. {failed[0].error}")
            runs[workers] = rep
    finally:
        os.environ.clear()
        os.environ.update(saved_env)
    after = alone_times()
    # dask is the optional `dist` extra: imported here, where run_pipeline has just needed it, so that
    # the bench package (and its other sections) import without it
    import dask

    pre_spawn = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    alone = float(np.median(before + after))
    table = Table(
        f"`scenesem run` of {n} frames at {w}×{h}, {p.scaling_spp} spp (LocalCluster, one single-threaded worker "
        f"process per worker); baseline: 1 worker",
        ["workers", "wall (s)", "encode (s)", "frames wall (s)", "speed-up", "cluster start (s)",
         "submit→last result (s)", "speed-up (frames only)", "task median (s)", "frames/s"],
    )
    base = runs[1]
    for workers, rep in runs.items():
        frames_wall = rep.wall_seconds - rep.encode_seconds
        tasks = [f.task_seconds for f in rep.frames if f.status == "done"]
        sp = (base.wall_seconds - base.encode_seconds) / frames_wall if frames_wall > 0 else None
        ctx.record("scaling", f"{workers} workers", "wall_seconds", rep.wall_seconds, "s")
        ctx.record("scaling", f"{workers} workers", "encode_seconds", rep.encode_seconds, "s")
        ctx.record("scaling", f"{workers} workers", "speedup_vs_1", sp, "×")
        ctx.record("scaling", f"{workers} workers", "task_median_seconds", float(np.median(tasks)), "s")
        sp_frames = base.frames_seconds / rep.frames_seconds if rep.frames_seconds > 0 else None
        ctx.record("scaling", f"{workers} workers", "cluster_seconds", rep.cluster_seconds, "s")
        ctx.record("scaling", f"{workers} workers", "frames_seconds", rep.frames_seconds, "s")
        ctx.record("scaling", f"{workers} workers", "speedup_frames_only_vs_1", sp_frames, "×")
        table.rows.append([str(workers), fmt(rep.wall_seconds), fmt(rep.encode_seconds), fmt(frames_wall),
                           fmt(sp, 3) + "×" if sp else "—", fmt(rep.cluster_seconds), fmt(rep.frames_seconds),
                           fmt(sp_frames, 3) + "×" if sp_frames else "—",
                           fmt(float(np.median(tasks))), fmt(n / frames_wall)])
    sp2 = (base.wall_seconds - base.encode_seconds) / (runs[2].wall_seconds - runs[2].encode_seconds)
    ok = sp2 >= 1.7
    ctx.record("scaling", "2 workers", "target_speedup_ge_1.7", ok, "")
    tasks1 = [f.task_seconds for f in base.frames if f.status == "done"]
    in_task = float(np.median(tasks1))
    per_task_wall = (base.wall_seconds - base.encode_seconds) / n
    ctx.record("scaling", "alone", "frame_seconds", alone, "s")
    ctx.record("scaling", "alone", "frame_seconds_before", float(np.median(before)), "s")
    ctx.record("scaling", "alone", "frame_seconds_after", float(np.median(after)), "s")
    ctx.record("scaling", "1 worker", "task_overhead_seconds", in_task - alone, "s")
    ctx.record("scaling", "1 worker", "scheduler_overhead_per_frame_seconds", per_task_wall - in_task, "s")
    table.notes += [
        f"speed-up (2 vs 1 worker, frames wall = wall − encode, cluster start-up included): {sp2:.2f}× — "
        f"target ≥ 1.7×: {met(ok)}. Without the cluster start-up (first submit to last result): "
        f"{base.frames_seconds / max(runs[2].frames_seconds, 1e-9):.2f}×.",
        f"per-task overhead: a frame's median time inside a task (1 worker) {in_task:.3f} s vs the same work "
        f"alone — render + decode of frames {', '.join(frame_label(t) for t in probe)} in this process, warm — "
        f"{alone:.3f} s (median; {np.median(before):.3f} s before the runs, {np.median(after):.3f} s after): "
        f"{in_task - alone:+.3f} s; scheduler + cluster share per frame on 1 worker "
        f"((frames wall)/frames − task) {per_task_wall - in_task:+.3f} s.",
        "Dask starts its worker processes with the environment "
        + (", ".join(f"{k}={v}" for k, v in pre_spawn.items()) or "(none)")
        + " (distributed.nanny.pre-spawn-environ); the alone baseline runs in this process without it.",
    ]
    sec.tables.append(table)
    sec.tables.append(semantics_job(ctx))


def semantics_job(ctx: Context) -> Table:
    """The whole semantics job (encode + ``--aovs mask,id`` + decode) at ``resolution``, N = 16, 1 and 2 workers.

    Each is one ``run_pipeline`` call timed as a whole (the CLI adds only its
    import time); baselines in the same run: 1 worker, and 2 workers with one
    frame per task (what ``run`` submitted before frames were batched).
    """
    p = ctx.plan
    a = float(ctx.stage().start_time)
    n = p.semantics_frames
    w, h = p.resolution
    opts = dict(frames=f"{frame_label(a)}-{frame_label(a + n - 1)}", encode=dict(bits=16, resolution=(w, h)),
                render=dict(aovs=("mask", "id")))
    rows = []
    saved_env = dict(os.environ)
    try:
        runs = [("1 worker", 1, 0, "zip"), ("2 workers, 1 frame per task", 2, 1, "zip"),
                ("2 workers, batched", 2, 0, "zip")]
        if exr.openexr_version() >= (3, 5):  # the faster codec, when this OpenImageIO can write it
            runs.append(("2 workers, batched, --compression zstd", 2, 0, "zstd"))
        for label, workers, batch, codec in runs:  # loop over the runs
            out = ctx.work / f"semantics_{workers}w_{batch}_{codec}"
            t0 = _time.perf_counter()
            job = dict(opts, render=dict(opts["render"], compression=codec))
            rep = run_pipeline(RunConfig.of(Path(ctx.cfg.scene), out, workers=workers, batch=batch, **job))
            wall = _time.perf_counter() - t0
            bad = [f for f in rep.frames if f.status == "failed" or not f.verified]
            if bad:
                raise ScenesemError(f"semantics job ({label}): {len(bad)} frames failed or did not verify")
            rows.append((label, workers, wall, rep))
    finally:
        os.environ.clear()
        os.environ.update(saved_env)
    three = _three_commands(ctx, opts, n, w, h)
    bound, rays = embree_bound(ctx, [a + i for i in range(n)], w, h)
    table = Table(
        f"The semantics job: `scenesem run --aovs mask,id --bits 16`, {n} frames at {w}×{h}, verified "
        "(one run_pipeline call each, in this process); baselines: 1 worker, and one Embree thread tracing the "
        "job's pixel-centre rays",
        ["run", "wall (s)", "encode (s)", "cluster start (s)", "frames (s)", "render / frame (s)",
         "decode / frame (s)", "speed-up vs 1 worker", "vs Embree, 1 thread"],
    )
    base = rows[0][2]
    for label, _workers, wall, rep in rows:
        render = float(np.median([f.render_seconds for f in rep.frames]))
        decode = float(np.median([f.decode_seconds for f in rep.frames]))
        ctx.record("semantics_job", label, "wall_seconds", wall, "s")
        ctx.record("semantics_job", label, "speedup_vs_1", base / wall, "×")
        ctx.record("semantics_job", label, "vs_embree_1_thread", wall / bound, "×")
        table.rows.append([label, fmt(wall), fmt(rep.encode_seconds), fmt(rep.cluster_seconds),
                           fmt(rep.frames_seconds), fmt(render), fmt(decode), fmt(base / wall, 3) + "×",
                           fmt(wall / bound, 3) + "×"])
    ctx.record("semantics_job", "Embree alone, 1 thread", "seconds", bound, "s")
    ctx.record("semantics_job", "Embree alone, 1 thread", "rays", rays, "")
    table.rows.append([f"baseline: Embree alone, 1 thread, the job's {rays / 1e6:.1f} M pixel-centre rays "
                       "(scene builds and ray generation not timed)", fmt(bound), "", "", "", "", "", "", "1×"])
    job = rows[2][2]
    table.notes.append(
        f"the job on 2 workers (batched) took {job:.1f} s = {job / bound:.2f}× one Embree thread tracing its "
        f"{rays / 1e6:.1f} M rays ({bound:.1f} s, {rays / bound / 1e6:.2f} M rays/s) — target ≤ 0.75×: "
        f"{met(job <= 0.75 * bound) if (n, w, h) == (120, 1920, 1080) else 'n/a (not that job)'}; "
        f"= {2 * job / bound:.2f}× the 2-core bound (half the 1-thread time).")
    sp = base / rows[2][2]
    ctx.record("semantics_job", "three commands", "wall_seconds", three, "s")
    ctx.record("semantics_job", "2 workers, batched", "speedup_vs_three_commands", three / rows[2][2], "×")
    table.rows.append(["baseline: encode, render (2 workers), decode as three commands", fmt(three), "", "", "",
                       "", "", fmt(base / three, 3) + "×"])
    table.notes += [
        f"`run` on 2 workers vs the same job as three commands (encode_scene, render_sequence with 2 render "
        f"workers, decode_sequence; what the CLI's encode, render and decode do): {three:.1f} s vs "
        f"{rows[2][2]:.1f} s, {three / rows[2][2]:.2f}×.",
        f"2 workers (batched) vs 1 worker: {sp:.2f}× — target ≥ 1.8×: {met(sp >= 1.8)}; whole job on 2 workers "
        f"{rows[2][2]:.1f} s — target < 40 s at 1920×1080 × 120 frames: "
        f"{met(rows[2][2] < 40.0) if (n, w, h) == (120, 1920, 1080) else 'n/a (not that job)'}.",
        f"batching: 2 workers with one frame per task took {rows[1][2]:.1f} s, batched {rows[2][2]:.1f} s "
        f"({rows[1][2] / rows[2][2]:.2f}×).",
    ]
    if len(rows) > 3:
        zstd = rows[3][2]
        ctx.record("semantics_job", rows[3][0], "speedup_vs_zip", rows[2][2] / zstd, "×")
        table.notes.append(
            f"EXR codec: the batched job writing zstd instead of zip took {zstd:.1f} s ({rows[2][2] / zstd:.2f}× "
            f"zip's; {base / zstd:.2f}× 1 worker with zip) — target < 40 s: "
            f"{met(zstd < 40.0) if (n, w, h) == (120, 1920, 1080) else 'n/a (not that job)'}; zstd files need "
            "OpenEXR 3.5 or newer to read.")
    return table



def embree_bound(ctx: Context, times: list[float], w: int, h: int) -> tuple[float, int]:
    """Seconds one Embree thread takes to trace every pixel-centre ray of the semantics job, and the ray count.

    Each frame's ``w`` × ``h`` camera rays through one Embree scene of that frame's
    triangles, primitive ids only — the render section's raw measurement (a), on
    every frame of the job; the scene builds and the ray generation are not timed.
    """
    embree = accel.accel_embree  # the Embree adapter module
    st = ctx.stage()
    path = ctx.camera_path()
    seconds, rays = 0.0, 0
    for t in times:  # loop over the job's frames
        camera = st.camera(path, t, w, h)
        acc = embree.Accelerator(st.frame(t))
        generated = generate_camera_rays(camera, np.arange(w * h), np.array([0.5, 0.5]))
        o, d = embree._rows(generated.origins), embree._rows(generated.directions)
        acc.raw_closest_prims(o[:1], d[:1])  # the scene built outside the timing
        t0 = _time.perf_counter()
        acc.raw_closest_prims(o, d)
        seconds += _time.perf_counter() - t0
        rays += w * h
    return seconds, rays


def _three_commands(ctx: Context, opts: dict, n: int, w: int, h: int) -> float:
    """Wall seconds of the semantics job as ``scenesem encode``, ``render --aovs mask,id`` and ``decode`` do it."""
    from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    out = ctx.dir("semantics_three_commands")
    enc = out / "table.encoded.usda"
    renders = str(out / "renders" / "table.####.exr")
    t0 = _time.perf_counter()
    encode_scene(replace(RunConfig.of(Path(ctx.cfg.scene), out, **opts).encode, output=enc))
    render_sequence(RenderJobConfig(scene=enc, output=renders, aovs=("mask", "id"), workers=2))
    rep = decode_sequence(DecodeConfig(encoded=enc, renders=renders, output=str(out / "semantics" / "table.####.json")))
    wall = _time.perf_counter() - t0
    bad = [f for f in rep.frames if f.status != "verified"]
    if bad or len(rep.frames) != n:
        raise ScenesemError(f"semantics job as three commands: {len(bad)} of {len(rep.frames)} frames not verified")
    return wall
