"""Section ``render``: throughput, and render time against error over samples and depth.

(a)-(c), the Embree ceiling vs the mask+id pass vs path tracing, come from
:mod:`.throughput` (with the peers' numbers measured earlier on this machine);
(d) is render time against RMSE to a converged reference (the baseline) over
samples per pixel and maximum depth. :func:`rmse_tonemapped` is the error
measure the Pareto front, the plot and the ``peers`` section use.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from semantics_cli.model.frames import frame_label
from semantics_cli.pipeline.render import shaded_frame
from semantics_cli.render import RenderConfig, RenderPool, render_frame
from semantics_cli.tools.bench import throughput
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, pareto_mask

TITLE = "Render: Embree ceiling, mask pass, path tracing; samples and depth vs RMSE (issue 3 §6, issue 5 §1)"


def rmse_tonemapped(a: np.ndarray, b: np.ndarray) -> float:
    """RMSE of Reinhard-tonemapped ``x / (1 + x)`` RGB (less dominated by fireflies)."""
    x = np.maximum(a[..., :3].astype(np.float64), 0.0)
    y = np.maximum(b[..., :3].astype(np.float64), 0.0)
    d = x / (1.0 + x) - y / (1.0 + y)
    return float(np.sqrt(np.mean(d * d)))


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the render trades into ``sec`` (see the module docstring)."""
    p = ctx.plan
    st = ctx.stage()
    t = ctx.render_time()
    frame, _ = shaded_frame(st, t)
    tri = int(frame.triangles.shape[0])
    sec.notes.append(f"Frame {frame_label(t)} of {Path(ctx.cfg.scene).name}: {frame.num_objects} objects, {tri:,} triangles, "
                     f"{len(frame.materials)} materials, {len(frame.lights)} lights; {p.workers} render worker(s) "
                     "(one pool of worker processes, started once, for every render below).")
    pool = RenderPool(p.workers) if p.workers > 1 else None
    try:
        throughput.measure(ctx, sec, frame, t)
        _render_trade(ctx, sec, frame, t, pool)
    finally:
        if pool is not None:
            pool.close()


def _error_stats(img: np.ndarray, ref: np.ndarray) -> dict:
    """Linear RMSE, its share from the worst 0.1% of pixels, the RMSE without them, tonemapped RMSE."""
    d = img[..., :3].astype(np.float64) - ref[..., :3].astype(np.float64)
    per_pixel = np.sort(np.sum(d * d, axis=-1).ravel())
    n = per_pixel.size
    top = max(1, int(math.ceil(1e-3 * n)))
    total = float(per_pixel.sum())
    kept = per_pixel[: n - top]
    return {
        "rmse": math.sqrt(total / (3 * n)),
        "firefly_share": float(per_pixel[n - top:].sum() / total) if total > 0 else 0.0,
        "rmse_trimmed": math.sqrt(float(kept.sum()) / (3 * max(kept.size, 1))),
        "rmse_tonemapped": rmse_tonemapped(img, ref),
    }


def _render_trade(ctx: Context, sec: SectionResult, frame, t: float, pool) -> None:
    """(d): render time against RMSE to a converged reference, over spp and max depth."""
    p = ctx.plan
    rw, rh = p.render_resolution
    cam_t = ctx.stage().camera(ctx.camera_path(), t, rw, rh)

    def render(spp: int, depth: int, seed: int):
        rc = RenderConfig(spp=spp, max_depth=depth, seed=seed, frame_index=int(round(t * 1000)),
                          workers=p.workers, aovs=frozenset({"beauty"}), filter="gaussian")
        return render_frame(frame, cam_t, rc, pool=pool)

    half = max(1, p.reference_spp // 2)
    ref_a = render(half, p.reference_depth, ctx.cfg.seed + 1001)
    ref_b = render(half, p.reference_depth, ctx.cfg.seed + 2002)
    reference = 0.5 * (ref_a.beauty.astype(np.float64) + ref_b.beauty.astype(np.float64))
    floors = {k: 0.5 * v for k, v in _error_stats(ref_a.beauty, ref_b.beauty).items() if k != "firefly_share"}
    ref_seconds = ref_a.stats.seconds + ref_b.stats.seconds
    mean_level = float(np.mean(reference[..., :3]))
    ctx.reference = {"image": reference, "spp": 2 * half, "depth": p.reference_depth, "size": (rw, rh), "time": t}
    for key, value, unit in (("spp", 2 * half, ""), ("max_depth", p.reference_depth, ""), ("seconds", ref_seconds, "s"),
                             ("noise_floor_rmse", floors["rmse"], ""), ("noise_floor_rmse_tonemapped",
                              floors["rmse_tonemapped"], ""), ("mean_linear_value", mean_level, "")):  # fmt: skip
        ctx.record("render", "reference", key, value, unit)
    trade = Table(
        f"(d) Render time vs error at {rw}×{rh} against a {2 * half}-spp, max depth {p.reference_depth} reference "
        f"(the baseline; its own noise ≈ {floors['rmse']:.3g} linear / {floors['rmse_tonemapped']:.3g} tonemapped "
        f"RMSE; mean linear pixel value {mean_level:.3g})",
        ["sweep", "spp", "max depth", "seconds", "M samples/s", "RMSE tonemapped", "RMSE linear",
         "share of worst 0.1% px", "RMSE linear w/o them", "Pareto"],
    )
    runs = [("spp", spp, p.trade_depth) for spp in p.spps] + [("depth", p.depth_spp, d) for d in p.depths]
    points, kinds, stats = [], [], []
    for kind, spp, depth in runs:  # loop over render settings
        r = render(spp, depth, ctx.cfg.seed)
        es = _error_stats(r.beauty, reference)
        stats.append(es)
        points.append((r.stats.seconds, es["rmse_tonemapped"]))
        kinds.append((kind, spp, depth, r.stats.samples_per_second))
        variant = f"spp={spp} depth={depth}"
        ctx.record("render", variant, "seconds", r.stats.seconds, "s")
        ctx.record("render", variant, "samples_per_second", r.stats.samples_per_second, "samples/s")
        for key, value in es.items():
            ctx.record("render", variant, key, value, "")
    front = pareto_mask(np.array(points), (True, True))
    for (secs, _), (kind, spp, depth, sps), es, opt in zip(points, kinds, stats, front, strict=True):
        trade.rows.append([kind, str(spp), str(depth), fmt(secs), f"{sps / 1e6:.2f}", f"{es['rmse_tonemapped']:.4f}",
                           f"{es['rmse']:.4g}", f"{100 * es['firefly_share']:.0f}%", f"{es['rmse_trimmed']:.4g}",
                           "★" if opt else ""])
    trade.notes += [
        f"The spp sweep runs at max depth {p.trade_depth} (the default), the depth sweep at {p.depth_spp} spp; both "
        f"against one reference made of two {half}-spp halves with other seeds (noise floor = error(half A, half B)/2; "
        f"reference time {ref_seconds:.1f} s). Gaussian pixel filter; RMSE over every pixel and RGB channel.",
        "RMSE tonemapped = RMSE of Reinhard x/(1+x) values, the measure the Pareto front and the plot use. On this "
        "scene the error is dominated by rare, very bright samples (paths that reach the small, bright sphere light "
        "through glass: only BSDF sampling finds them): linear RMSE swings with the few pixels that got one (see "
        "the share of the worst 0.1% of pixels and the RMSE without them), and while such samples are rarer than "
        "1 per pixel but brighter than the spp count, more samples put one into more pixels, so even the "
        "tonemapped error can grow with spp. Neither converges in this range; the reference's own noise floor "
        "says how far it is from converged.",
        f"Resolution {rw}×{rh} (not 640×360) so that the {2 * half}-spp reference fits in a few minutes.",
        "★ = Pareto-optimal in (seconds ↓, tonemapped RMSE ↓).",
    ]
    sec.tables.append(trade)

    def series(kind: str, label: str) -> dict:
        sel = [i for i, kd in enumerate(kinds) if kd[0] == kind]
        return {"label": label, "x": [points[i][0] for i in sel], "y": [points[i][1] for i in sel],
                "names": [f"{kinds[i][1]} spp" if kind == "spp" else f"depth {kinds[i][2]}" for i in sel],
                "pareto": [bool(front[i]) for i in sel]}

    sec.plot = {
        "file": "render.png", "title": f"Render time vs error at {rw}×{rh} (reference {2 * half} spp, depth {p.reference_depth})",
        "xlabel": "render seconds", "ylabel": "RMSE of tonemapped x/(1+x)", "xlog": True, "ylog": True,
        "series": [series("spp", f"spp sweep (depth {p.trade_depth})"), series("depth", f"depth sweep ({p.depth_spp} spp)")],
        "hline": {"y": floors["rmse_tonemapped"], "label": "reference noise floor"},
    }  # fmt: skip

