"""Section ``encode``: encode speed and layer size per coverage method.

Per method (``bbox``, ``edges``, ``exact``) and N = 8, 16: encode ms/frame (and
of it the UsdSkel skinning), the whole run including stage open, the layer's size (.usda and .usdc);
baseline ``bbox`` and the targets of issue 2. The full run adds a cold
``scenesem encode`` in a new process.
"""

from __future__ import annotations

import subprocess
import sys
import time as _time
from pathlib import Path

from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, met, size_text

TITLE = "Encode speed and layer size (issue 2 §7)"


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the encode trade into ``sec`` (see the module docstring)."""
    p = ctx.plan
    w, h = p.resolution
    frames_spec = ctx.frame_spec(p.encode_frames)
    work = ctx.dir("encode")
    table = Table(
        f"Encode of {Path(ctx.cfg.scene).name} at {w}×{h}, every frame of the run (baseline: bbox)",
        ["method", "N", "ms/frame", "× bbox", "skinning ms/frame", "whole run .usda (s)", "whole run .usdc (s)",
         "frames", "static rows reused", ".usda size", ".usdc size", "targets"],
    )
    base_ms: dict[int, float] = {}
    all_met = True
    for method in ("bbox", "edges", "exact"):  # loop over methods
        for n in p.encode_bits:
            runs = {}
            for ext in ("usda", "usdc"):
                out = work / f"{Path(ctx.cfg.scene).stem}.{method}.n{n}.{ext}"
                rep = encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=out, bits=n, method=method,
                                                frames=frames_spec, resolution=(w, h)))
                runs[ext] = (rep, out.stat().st_size)
            ms = min(runs[e][0].mean_frame_ms for e in runs)  # best of the two runs
            skin_ms = min(runs[e][0].skinning_ms_per_frame for e in runs)
            if method == "bbox":
                base_ms[n] = ms
            rep = runs["usdc"][0]
            whole = {e: runs[e][0].total_seconds for e in runs}
            sizes = {e: runs[e][1] for e in runs}
            variant = f"{method} N={n}"
            ctx.record("encode", variant, "ms_per_frame", ms, "ms")
            ctx.record("encode", variant, "skinning_ms_per_frame", skin_ms, "ms")
            for e in runs:
                ctx.record("encode", variant, f"whole_run_seconds_{e}", whole[e], "s")
                ctx.record("encode", variant, f"layer_bytes_{e}", sizes[e], "B")
            ctx.record("encode", variant, "frames", len(rep.frames), "")
            ctx.record("encode", variant, "objects", rep.objects, "")
            ctx.record("encode", variant, "static_rows_reused", rep.reused_static, "")
            targets = []
            size_ok = max(sizes.values()) < 5 * (1 << 20)
            targets.append(f"size<5MB {met(size_ok)}")
            if method == "exact" and n == 16:
                ok = max(whole.values()) < 3.0
                targets.append(f"run<3s {met(ok)}")
                ctx.record("encode", variant, "target_whole_run_lt_3s", ok, "")
                all_met &= ok
            if method == "bbox":
                ok = max(whole.values()) < 1.0
                targets.append(f"run<1s {met(ok)}")
                ctx.record("encode", variant, "target_whole_run_lt_1s", ok, "")
                all_met &= ok
            ctx.record("encode", variant, "target_layer_lt_5MB", size_ok, "")
            all_met &= size_ok
            table.rows.append([
                method, str(n), fmt(ms), fmt(ms / base_ms[n] if base_ms.get(n) else None, 2), fmt(skin_ms),
                fmt(whole["usda"]),
                fmt(whole["usdc"]), str(len(rep.frames)), fmt(rep.reused_static), size_text(sizes["usda"]),
                size_text(sizes["usdc"]), "; ".join(targets),
            ])  # fmt: skip
    table.notes += [
        "ms/frame: best of the .usda and .usdc runs, per frame inside encode_scene (stage read, camera, coverage, "
        "codes); static objects under an unchanged camera reuse last frame's rows, as `scenesem encode` does.",
        "whole run: encode_scene from call to written layer, stage open included; not the interpreter start "
        "nor the pxr import (see the cold CLI row below).",
        "skinning ms/frame: of ms/frame, the UsdSkel skinning of the stage's skinned prims (0 without any; only "
        "frames where a skinned prim's animation can change are skinned).",
    ]
    sec.tables.append(table)
    if p.cold_cli:
        out = work / "cold_cli.exact.n16.usda"
        cmd = [sys.executable, "-m", "semantics_cli", "encode", str(ctx.cfg.scene), "-o", str(out), "--bits", "16",
               "--method", "exact", "--resolution", f"{w}x{h}"]
        t0 = _time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        dt = _time.perf_counter() - t0
        if proc.returncode == 0:
            ctx.record("encode", "cli exact N=16", "cold_process_seconds", dt, "s")
            sec.notes.append(f"Cold `scenesem encode --bits 16 --method exact` as a new process (interpreter, "
                             f"imports, stage open, {len(ctx.times(None))} frames, write): {dt:.2f} s.")
        else:
            err = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            sec.notes.append(f"the cold CLI run failed (exit {proc.returncode}): {err}")
    sec.notes.append("All encode targets met." if all_met else "Some encode targets were missed (see the table).")
