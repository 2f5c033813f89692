"""Section ``coverage``: coverage methods, their time and their precision/recall.

``bbox``, ``edges``, ``exact`` and ``visible`` at 1 and 4 rays per pixel: time
per frame and the precision/recall of every object's block set against
``visible`` at 16 sub-pixel rays (the baseline).
"""

from __future__ import annotations

import time as _time

import numpy as np

from semantics_cli.frameblock import coverage
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.frameblock.visible import cover_visible
from semantics_cli.model.frames import frame_label
from semantics_cli.render import make_accelerator
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, pareto_mask

TITLE = "Coverage methods: time and precision/recall against visible@16 (issue 5 §1)"


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the coverage trade into ``sec`` (see the module docstring)."""
    p = ctx.plan
    w, h = p.resolution
    st = ctx.stage()
    cam_path = ctx.camera_path()
    times = ctx.times(p.coverage_frames)
    grid = BlockGrid(p.coverage_bits, "seed", w, h)
    methods = ("bbox", "edges", "exact", "visible@1", "visible@4", "visible@16")
    k = len(st.objects)
    inter = {m: np.zeros(k, np.int64) for m in methods}
    size_m = {m: np.zeros(k, np.int64) for m in methods}
    size_v = np.zeros(k, np.int64)
    secs = {m: [] for m in methods}
    update_secs = []
    accel = make_accelerator()
    for t in times:  # loop over frames
        frame = st.frame(t)
        cam = st.camera(cam_path, t, w, h)
        sets = {}
        for m in ("bbox", "edges", "exact"):
            t0 = _time.perf_counter()
            sets[m] = coverage.cover(frame, cam, grid, m)
            secs[m].append(_time.perf_counter() - t0)
        t0 = _time.perf_counter()
        accel.update(frame)
        update_secs.append(_time.perf_counter() - t0)
        for s in (1, 4, 16):
            t0 = _time.perf_counter()
            sets[f"visible@{s}"] = cover_visible(frame, cam, grid, accel, s)
            secs[f"visible@{s}"].append(_time.perf_counter() - t0 + update_secs[-1])
        ref = sets["visible@16"]
        size_v += ref.sum(axis=1)
        for m in methods:
            inter[m] += (sets[m] & ref).sum(axis=1)
            size_m[m] += sets[m].sum(axis=1)
    paths = st.objects
    table = Table(
        f"Coverage at {w}×{h}, N = {grid.bits} seed ({grid.cols}×{grid.rows} blocks), {len(times)} frames "
        f"({', '.join(frame_label(t) for t in times)}); reference: visible@16",
        ["method", "ms/frame", "precision", "recall", "worst precision (object)", "worst recall (object)",
         "blocks/object-frame", "Pareto"],
    )
    points = []
    for m in methods:
        mm, ii = size_m[m], inter[m]
        precision = ii.sum() / mm.sum() if mm.sum() else float("nan")
        recall = ii.sum() / size_v.sum() if size_v.sum() else float("nan")
        with np.errstate(invalid="ignore", divide="ignore"):
            po = np.where(mm > 0, ii / np.maximum(mm, 1), np.inf)
            ro = np.where(size_v > 0, ii / np.maximum(size_v, 1), np.inf)
        wp = int(np.argmin(po)) if np.isfinite(po).any() else None
        wr = int(np.argmin(ro)) if np.isfinite(ro).any() else None
        ms = 1e3 * float(np.mean(secs[m]))
        points.append((ms, precision, recall))
        variant = m
        ctx.record("coverage", variant, "ms_per_frame", ms, "ms")
        ctx.record("coverage", variant, "precision", float(precision), "")
        ctx.record("coverage", variant, "recall", float(recall), "")
        ctx.record("coverage", variant, "worst_object_precision", float(po[wp]) if wp is not None else None, "")
        ctx.record("coverage", variant, "worst_object_recall", float(ro[wr]) if wr is not None else None, "")
        ctx.record("coverage", variant, "worst_precision_object", paths[wp] if wp is not None else None, "")
        ctx.record("coverage", variant, "worst_recall_object", paths[wr] if wr is not None else None, "")
        ctx.record("coverage", variant, "blocks", int(mm.sum()), "")
        table.rows.append([
            m + (" (reference)" if m == "visible@16" else ""), fmt(ms), f"{precision:.4f}", f"{recall:.4f}",
            f"{po[wp]:.3f} ({paths[wp].rsplit('/', 1)[-1]})" if wp is not None else "—",
            f"{ro[wr]:.3f} ({paths[wr].rsplit('/', 1)[-1]})" if wr is not None else "—",
            fmt(mm.sum() / (len(times) * k), 3), "",
        ])  # fmt: skip
    front = pareto_mask(np.array(points), (True, False, False))
    for row, opt in zip(table.rows, front, strict=True):
        row[-1] = "★" if opt else ""
    table.notes += [
        "precision = Σ|M ∩ V| / Σ|M|, recall = Σ|M ∩ V| / Σ|V| over every (object, frame); worst = the object "
        "with the lowest value over the frames. V = blocks where one of 16 stratified sub-pixel rays hits the "
        "object first.",
        "ms/frame: the coverage alone, computed fresh every frame (no static reuse); visible includes the "
        f"accelerator update ({1e3 * float(np.mean(update_secs)):.1f} ms/frame). visible@1 samples pixel "
        "centres, which the 4×4 strata of visible@16 do not contain, so its precision can fall below 1.",
        "★ = Pareto-optimal in (time ↓, precision ↑, recall ↑).",
    ]
    sec.tables.append(table)
    sec.plot = {
        "file": "coverage.png", "title": f"Coverage methods at {w}×{h}, N={grid.bits} (vs visible@16)",
        "xlabel": "ms per frame", "ylabel": "precision (recall in labels)", "xlog": True, "ylog": False,
        "series": [{"label": "methods", "x": [pt[0] for pt in points], "y": [pt[1] for pt in points],
                    "names": [f"{m} (R={pt[2]:.3f})" for m, pt in zip(methods, points, strict=True)],
                    "pareto": [bool(v) for v in front]}],
    }  # fmt: skip

