"""Section ``sequence``: frames in sequence at a production size, what the renderer keeps from the frame before.

A render of frame after frame keeps what did not change (``render/surface_frames.py``: the triangle table
built from the previous frame's, the static Embree part's triangles, the packed rows; ``render/transfer.py``:
a pool sends each frame as a delta). The section renders the glass table at ``detail=12`` (861,116 triangles,
41,472 of them moving: three rings turn) frame after frame, 1 spp beauty, and alternates, frame by frame,
the sequence as it runs with the same frames set up from scratch (``forget_frames``) or, through a pool,
sent complete (``RenderPool.resend``): the same run, the same frames, the same bytes out.
"""

from __future__ import annotations

import statistics
from dataclasses import replace

from semantics_cli.render import RenderConfig, RenderPool, make_accelerator, render_frame, testscenes
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table

TITLE = "Frames in sequence: what is kept from the frame before against a set-up from scratch, same run"
#: ``testscenes.table_frame``'s detail (12: 861,116 triangles) and the frames rendered after the first.
DETAIL, FRAMES = 12, 12


def _alternate(frames, render, baseline) -> dict[str, list]:
    """Render ``frames`` after the first, every second one after ``baseline()``: {"kept": [...], "baseline": [...]}
    of ``render(frame)``'s results."""
    out: dict[str, list] = {"kept": [], "baseline": []}
    render(frames[0])
    for i, frame in enumerate(frames[1:]):  # loop over frames
        kind = "baseline" if i % 2 else "kept"
        if kind == "baseline":
            baseline()
        out[kind].append(render(frame))
    return out


def run(ctx: Context, sec: SectionResult) -> None:
    """Per-frame time of a sequence, kept against from scratch (one worker) and delta against complete (a pool)."""
    p = ctx.plan
    quick = ctx.cfg.quick
    detail = 1 if quick else DETAIL
    frames = [testscenes.table_frame(float(t), detail=detail) for t in range(5 if quick else FRAMES + 1)]
    w, h = (160, 90) if quick else p.beauty_resolution
    cam = testscenes.table_camera(w, h)
    cfg = RenderConfig(spp=1, max_depth=8, workers=1, aovs=frozenset({"beauty"}))
    tris = frames[0].triangles.shape[0]
    moving = int(frames[0].dynamic[frames[0].tri_object].sum())
    table = Table(f"The glass table at detail {detail} ({tris:,} triangles, {moving:,} moving) at {w}×{h}, 1 spp, "
                  "frame after frame, medians", ["renderer", "variant", "seconds per frame", "outside the stages",
                                                 "array MB sent per frame", "ratio"])

    accel = make_accelerator(None, "embree")

    def one(frame):
        r = render_frame(frame, cam, cfg, accel=accel)
        return r.stats.seconds, r.stats.seconds - sum(r.stats.stage_seconds.values()), None

    rows = {"one worker": _alternate(frames, one, accel.forget_frames)}
    names = {"one worker": ("kept from the frame before", "set up from scratch")}
    workers = p.workers
    if workers > 1:
        with RenderPool(workers) as pool:
            pcfg = replace(cfg, workers=workers)

            def pooled(frame):
                r = render_frame(frame, cam, pcfg, pool=pool)
                return r.stats.seconds, None, pool.sent_bytes

            rows[f"{workers} workers"] = _alternate(frames, pooled, pool.resend)
            names[f"{workers} workers"] = ("a delta against the frame before", "complete")
    else:
        sec.notes.append("One worker: the pool's delta against complete frames is not measured.")
    for label, got in rows.items():  # the renderers (one worker, a pool)
        med = {k: statistics.median(v[0] for v in vals) for k, vals in got.items()}
        for kind, variant in zip(("kept", "baseline"), names[label], strict=True):
            vals = got[kind]
            outside = [v[1] for v in vals if v[1] is not None]
            sent = [v[2] for v in vals if v[2] is not None]
            table.rows.append([label, variant, f"{med[kind]:.3f}",
                               f"{statistics.median(outside):.3f}" if outside else "",
                               f"{statistics.median(sent) / 1e6:.2f}" if sent else "",
                               f"{med['baseline'] / med[kind]:.2f}x" if kind == "kept" else "1"])
            ctx.record("sequence", f"{label} {variant}", "seconds_per_frame", med[kind], "s")
        ctx.record("sequence", label, "speedup_kept_vs_baseline", med["baseline"] / med["kept"], "")
    table.notes.append("Alternated frame by frame in one run: every second frame is set up from scratch "
                       "(`forget_frames`) or sent to the pool complete (`RenderPool.resend`); the images are the same "
                       "bytes either way (tests/test_render_frames.py).")
    sec.tables.append(table)
