"""Section ``manifold``: what manifold NEE through glass (``--manifold-nee``) trades, same frames and same run.

The bench frame and the glass table (``testscenes.table_frame(detail=2)``, the peers' heavier frame) at the trade
resolution, Gaussian-splat filter, max depth 8: each rendered without the flag (the fused bounce) and with it (the
wavefront stages with the refraction chains, ``render/manifold_nee.py``). Their samples/s are measured alternately
(A, B, A, B, ...; medians), then each budget's samples from those rates are rendered with a few seeds, and the
relative RMSE of each against one converged render without the flag (the same image: the estimator is unbiased),
the bright bulb masked as the peers bench does. The flag pays where its error at equal time is the lower one.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

import numpy as np

from semantics_cli.model.frames import frame_label
from semantics_cli.render import RenderConfig, RenderPool, render_frame, testscenes
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.denoise import bright_mask, rel_rmse
from semantics_cli.tools.bench.report import SectionResult, Table

TITLE = "Manifold NEE through glass: samples/s and error at equal time (issue 24 §4)"


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure both settings' rates and equal-time errors on the two frames into ``sec``."""
    p = ctx.plan
    quick = ctx.cfg.quick
    w, h = p.render_resolution
    t, bundled, bundled_cam = ctx.render_scene((w, h))
    frames = [(f"frame {frame_label(t)}", bundled, bundled_cam, int(round(t * 1000))),
              ("the glass table", testscenes.table_frame(0.0, detail=2), testscenes.table_camera(w, h), 0)]
    budgets = (0.3,) if quick else (2.0, 8.0)
    seeds = 1 if quick else 4
    rounds = 1 if quick else 3
    calib = 2 if quick else 16
    pool = RenderPool(p.workers) if p.workers > 1 else None
    table = Table(
        f"{w}×{h}, max depth 8, Gaussian-splat filter, {p.workers} worker(s); rates: {rounds} alternated rounds at "
        f"{calib} spp (medians); errors: {seeds} seed(s) per cell against a {p.reference_spp}-spp render without "
        "the flag",
        ["frame", "M samples/s without / with", "with / without",
         *(c for b in budgets for c in (f"rel. RMSE in {b:g} s without", "with", "with / without"))],
    )
    try:
        for name, frame, cam, index in frames:  # the two frames
            base = RenderConfig(spp=calib, max_depth=8, workers=p.workers, frame_index=index, seed=ctx.cfg.seed,
                                aovs=frozenset({"beauty"}), filter="gaussian-splat")
            flag = {False: base, True: replace(base, manifold_nee=True)}
            for cfg in flag.values():  # warm-up: kernels loaded in every worker
                render_frame(frame, cam, replace(cfg, spp=1), pool=pool)
            ref = render_frame(frame, cam, replace(base, spp=p.reference_spp, seed=ctx.cfg.seed + 9009),
                               pool=pool).beauty[..., :3].astype(np.float64)
            keep = ~bright_mask(ref)
            rates: dict[bool, list[float]] = {False: [], True: []}
            for _ in range(rounds):  # A, B, A, B, ...
                for on, cfg in flag.items():
                    t0 = time.perf_counter()
                    render_frame(frame, cam, cfg, pool=pool)
                    rates[on].append(w * h * calib / (time.perf_counter() - t0))
            rate = {on: statistics.median(v) for on, v in rates.items()}
            row = [name, f"{rate[False] / 1e6:.2f} / {rate[True] / 1e6:.2f}", f"{rate[True] / rate[False]:.2f}"]
            for on in (False, True):
                ctx.record("manifold", f"{name} manifold_nee={on}", "samples_per_second", rate[on], "samples/s")
            for budget in budgets:  # equal time
                err = {}
                for on, cfg in flag.items():
                    spp = max(1, int(round(budget * rate[on] / (w * h))))
                    errs = [rel_rmse(render_frame(frame, cam, replace(cfg, spp=spp, seed=ctx.cfg.seed + 10 + s),
                                                  pool=pool).beauty[..., :3], ref, keep) for s in range(seeds)]
                    err[on] = float(np.sqrt(np.mean(np.square(errs))))
                    ctx.record("manifold", f"{name} manifold_nee={on} budget={budget:g}s", "rel_rmse", err[on], "")
                    ctx.record("manifold", f"{name} manifold_nee={on} budget={budget:g}s", "spp", spp, "")
                row += [f"{err[False]:.4f}", f"{err[True]:.4f}", f"{err[True] / err[False]:.2f}"]
            table.rows.append(row)
    finally:
        if pool is not None:
            pool.close()
    table.notes += [
        "Without the flag: the fused bounce (camera paths, caustic light paths). With it: the wavefront stages, "
        "the caustic light paths still compiled, and at every diffuse or glossy vertex past the first hit a "
        "refraction chain through the glass to a sphere, rect or disk light, MIS-weighted against BSDF sampling.",
        "rel. RMSE: the root mean square over the seeds of each render's relative RMSE (linear, bulb masked) "
        "against the reference; the reference has the noise of its own samples (through-glass fireflies "
        "included), which both settings' errors share.",
    ]
    sec.tables.append(table)
