"""Section ``export``: ``scenesem export coco`` of a whole run, seconds per frame and peak memory.

The section encodes, renders and decodes the bundled sequence as ``scenesem
encode`` / ``render`` / ``decode`` do (120 frames at 1920x1080; 1 spp, max depth 1
and the AOVs beauty, mask, id and depth, since the export's cost does not depend
on the beauty's quality; renders are resumed between bench runs), then measures, each in a fresh process so that peak RSS is the
export's own: the baseline — reading every frame's EXR parts the export reads
(beauty, ``id.object``) and nothing else, in one process —, the export on one
worker (the same single process, so the ratio to the baseline is the export's
own work: tonemap, PNG, RLE, JSON), on ``workers`` processes (the target: under
30 s for 120 frames at 1080p on 2 cores), and on a quarter of the frames (peak
memory must not grow with the number of frames).

Run as ``python -m semantics_cli.tools.bench.export KIND SOURCE OUT WORKERS`` it
performs one measurement and prints it as JSON (what the section calls).
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time as _time
from pathlib import Path

from semantics_cli.errors import ScenesemError
from semantics_cli.model.frames import frame_label
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, met, size_text

TITLE = "COCO export: seconds per frame and peak memory (issue 13 §5)"
TARGET_SECONDS = 30.0  # 120 frames at 1920x1080 on 2 cores


def _peak_rss_kib() -> int:
    """This process's peak resident set (VmHWM: its own, unlike ``ru_maxrss``, which keeps the forking
    parent's size across exec)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():  # a few dozen lines
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # Linux: KiB


def _cpu_seconds() -> float:
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _measure(kind: str, source: str, out: str, workers: int) -> dict:
    """One measurement in this (fresh) process: ``read`` (the baseline) or ``export``."""
    from semantics_cli.dataset import Frame, semantics_files
    from semantics_cli.io.exr import read_exr_parts
    from semantics_cli.model import aovs

    refs, _ = semantics_files(source)
    result: dict = {"frames": len(refs)}
    cpu0 = _cpu_seconds()
    if kind == "read":
        renders = [Frame(r).render_path for r in refs]  # the JSONs are read before the clock starts
        t0 = _time.perf_counter()
        for path in renders:  # loop over frames
            read_exr_parts(path, {aovs.PART_BEAUTY: None, aovs.PART_MASK: [aovs.ID_CHANNEL]})
        result["seconds"] = _time.perf_counter() - t0
    else:
        from semantics_cli.tools.export.coco import CocoConfig, export_coco

        t0 = _time.perf_counter()
        report = export_coco(CocoConfig(source=source, output=Path(out), workers=workers))
        result["seconds"] = _time.perf_counter() - t0
        result["images"], result["annotations"] = report.images, report.annotations
        result["workers"] = report.workers
        images = Path(out) / "images"
        result["png_bytes"] = sum(p.stat().st_size for p in images.iterdir())
        result["json_bytes"] = (Path(out) / "annotations.json").stat().st_size
    result["cpu_seconds"] = _cpu_seconds() - cpu0  # this process and its finished workers (their start-up too)
    result["rss_self_kib"] = _peak_rss_kib()
    # the largest worker; an upper bound (it includes this process's size when the worker was started)
    result["rss_children_kib"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return result


def _fresh(kind: str, source: Path, out: Path, workers: int) -> dict:
    """:func:`_measure` in a new Python process; its last output line is the JSON."""
    cmd = [sys.executable, "-m", "semantics_cli.tools.bench.export", kind, str(source), str(out), str(workers)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["no output"])[-1]
        raise ScenesemError(f"export bench ({kind}, {workers} worker(s)) failed: {last}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _make_run(ctx: Context, frames: int) -> Path:
    """Encode, render (resumed: frames kept from an earlier bench) and decode; returns the semantics folder."""
    from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    p = ctx.plan
    st = ctx.stage()
    a = float(st.start_time)
    spec = f"{frame_label(a)}-{frame_label(a + frames - 1)}"
    out = ctx.dir("export_run")
    stem = Path(ctx.cfg.scene).stem
    encoded = out / f"{stem}.encoded.usda"
    encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=encoded, bits=16, frames=spec,
                              resolution=p.export_resolution))
    renders = str(out / "renders" / f"{stem}.####.exr")
    render_sequence(RenderJobConfig(scene=encoded, output=renders, frames=spec, spp=1, max_depth=1,
                                    aovs=("beauty", "mask", "id", "depth"), workers=p.workers, resume=True))
    rep = decode_sequence(DecodeConfig(encoded=encoded, renders=renders, output=str(out / "semantics" / f"{stem}.####.json"),
                                       frames=spec))
    bad = [f for f in rep.frames if f.error]
    if bad:
        raise ScenesemError(f"the run to export lost {len(bad)} frame(s), e.g. {bad[0].error}")
    return out / "semantics"


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the export into ``sec`` (see the module docstring)."""
    p = ctx.plan
    n = p.export_frames
    w, h = p.export_resolution
    t0 = _time.perf_counter()
    run_dir = _make_run(ctx, n)
    run_seconds = _time.perf_counter() - t0
    # a quarter of the frames, through an index of their own
    index = next(run_dir.glob("*.index.jsonl"))
    lines = [json.loads(line) for line in index.read_text().splitlines()[: max(1, n // 4)]]
    for rec in lines:  # the index names its files relative to itself: this one lies elsewhere
        rec.update({key: str((index.parent / rec[key]).resolve()) for key in ("output", "render") if rec[key]})
    quarter = ctx.dir("export_quarter") / "quarter.index.jsonl"
    quarter.write_text("".join(json.dumps(rec) + "\n" for rec in lines))
    work = ctx.dir("export_out")
    rows = [
        ("baseline: read the EXRs (beauty + id.object), 1 process", _fresh("read", run_dir, work / "none", 1)),
        ("export, 1 worker", _fresh("export", run_dir, work / "one", 1)),
        (f"export, {p.workers} workers", _fresh("export", run_dir, work / "all", p.workers)),
        (f"export, {p.workers} workers, first {max(1, n // 4)} frames", _fresh("export", quarter, work / "quarter",
                                                                             p.workers)),
    ]  # fmt: skip
    table = Table(
        f"`scenesem export coco` of a {n}-frame run at {w}×{h} (each row a fresh process; peak RSS of the "
        "process (VmHWM) and of its largest worker (ru_maxrss, an upper bound)); baseline: reading the same EXR "
        "parts alone",
        ["run", "frames", "seconds", "s/frame", "× baseline", "CPU s/frame", "peak RSS (process)",
         "peak RSS (largest worker)"],
    )
    base = rows[0][1]["seconds"] / max(rows[0][1]["frames"], 1)
    for label, r in rows:  # loop over the measurements
        per = r["seconds"] / max(r["frames"], 1)
        cpu = r["cpu_seconds"] / max(r["frames"], 1)
        table.rows.append([label, str(r["frames"]), fmt(r["seconds"]), fmt(per), fmt(per / base, 3) + "×", fmt(cpu),
                           size_text(r["rss_self_kib"] * 1024),
                           size_text(r["rss_children_kib"] * 1024) if r["rss_children_kib"] else "—"])
        variant = label.split(":")[0].replace(", ", " ")
        ctx.record("export", variant, "seconds", r["seconds"], "s")
        ctx.record("export", variant, "seconds_per_frame", per, "s")
        ctx.record("export", variant, "cpu_seconds_per_frame", cpu, "s")
        ctx.record("export", variant, "peak_rss_bytes", r["rss_self_kib"] * 1024, "B")
        ctx.record("export", variant, "peak_worker_rss_bytes", r["rss_children_kib"] * 1024, "B")
    full, part = rows[2][1], rows[3][1]
    ok = n >= 120 and (w, h) == (1920, 1080) and p.workers <= 2 and full["seconds"] < TARGET_SECONDS
    ctx.record("export", "target", f"lt_{TARGET_SECONDS:.0f}s_120_frames_1080p", ok if n >= 120 else None, "")
    peak = max(full["rss_self_kib"], full["rss_children_kib"])
    peak_part = max(part["rss_self_kib"], part["rss_children_kib"])
    ctx.record("export", "memory", "peak_ratio_all_vs_quarter", peak / max(peak_part, 1), "×")
    cpu_all = full["cpu_seconds"]
    table.notes += [
        f"CPU time (the process and its workers, the workers' start-up included) is the load-independent figure: "
        f"exporting "
        f"{full['frames']} frames took {cpu_all:.1f} CPU s, i.e. {cpu_all / 2:.1f} s of wall time on 2 idle cores.",
        f"target: {n} frames in {full['seconds']:.1f} s on {p.workers} worker(s) — under {TARGET_SECONDS:.0f} s "
        f"for 120 frames at 1920×1080 on 2 cores: {met(ok) if n >= 120 else '— (quick run)'}.",
        f"memory: the largest process peaked at {size_text(peak * 1024)} exporting {full['frames']} frames and "
        f"{size_text(peak_part * 1024)} exporting {part['frames']} ({peak / max(peak_part, 1):.2f}×): frames are "
        "streamed, only a few counters per frame stay in memory.",
        f"dataset: {full['images']} images ({size_text(full['png_bytes'])} PNG), {full['annotations']} annotations, "
        f"annotations.json {size_text(full['json_bytes'])}.",
        f"making the run (encode, render 1 spp at max depth 1 resumed from an earlier bench, decode): "
        f"{run_seconds:.1f} s, not part of the figures above.",
    ]
    sec.tables.append(table)


if __name__ == "__main__":
    kind_, source_, out_, workers_ = sys.argv[1:5]
    sys.stdout.write(json.dumps(_measure(kind_, source_, out_, int(workers_))) + "\n")  # the child's one result line
