"""Section ``denoise``: error of the raw and the denoised beauty at 4/16/64 spp, and the denoise time per frame.

Each spp renders the bench frame once (beauty + the albedo AOV, max depth 8,
Gaussian filter) and denoises it with Intel Open Image Denoise guided by the
first-hit albedo and normal (``render --denoise``); both are compared with a
converged reference of two half-spp renders with other seeds. Error measures:
relative linear RMSE (divided by the reference's mean) with the pixels within
2 px of very bright ones (the visible bulb: brighter than 4x the reference's
99th percentile) left out, and the RMSE of tonemapped
``x / (1 + x)`` values over every pixel. The denoise time is the wall time of
one ``denoise_beauty`` call at the render resolution and at the throughput
resolution (640x360), after one warm-up call (OIDN loads its weights once per process).
"""

from __future__ import annotations

import time

import numpy as np

from semantics_cli.model.frames import frame_label
from semantics_cli.pipeline.render import shaded_frame
from semantics_cli.render import RenderConfig, RenderPool, render_frame
from semantics_cli.render.denoise import denoise_beauty, denoiser_available, denoiser_version
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.render import rmse_tonemapped
from semantics_cli.tools.bench.report import SectionResult, Table

TITLE = "Denoise: raw vs Open Image Denoise beauty at 4/16/64 spp, denoise time per frame (issue 11 §3)"
SPPS = (4, 16, 64)


def bright_mask(ref: np.ndarray, grow: int = 2) -> np.ndarray:
    """(h, w) bool: pixels within ``grow`` px of one brighter than 4x the reference's 99th percentile."""
    peak = ref[..., :3].max(axis=-1)
    bright = peak > 4.0 * float(np.percentile(peak, 99))
    for _ in range(grow):  # a few dilation steps
        b = bright.copy()
        b[1:] |= bright[:-1]
        b[:-1] |= bright[1:]
        b[:, 1:] |= bright[:, :-1]
        b[:, :-1] |= bright[:, 1:]
        bright = b
    return bright


def rel_rmse(img: np.ndarray, ref: np.ndarray, keep: np.ndarray) -> float:
    """Linear RMSE over ``keep`` pixels and RGB, divided by the reference's mean there."""
    d = img[..., :3].astype(np.float64) - ref[..., :3].astype(np.float64)
    level = float(np.mean(ref[..., :3][keep]))
    return float(np.sqrt(np.mean((d * d)[keep]))) / level if level > 0 else float("nan")


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure raw vs denoised error and the denoise time into ``sec``."""
    if not denoiser_available():
        sec.status = "skipped"
        sec.notes.append("pyoidn is not installed (pip install 'scenesem[denoise]'): nothing to measure.")
        return
    p = ctx.plan
    st = ctx.stage()
    t = ctx.render_time()
    frame, _ = shaded_frame(st, t)
    rw, rh = p.render_resolution
    cam = st.camera(ctx.camera_path(), t, rw, rh)
    depth = p.trade_depth
    ref_spp = max(2, min(p.reference_spp, 16 if ctx.cfg.quick else 1024))
    pool = RenderPool(p.workers) if p.workers > 1 else None
    try:
        def render(spp: int, seed: int, guides: bool = True):
            aov = {"beauty", "albedo"} if guides else {"beauty"}
            rc = RenderConfig(spp=spp, max_depth=depth, seed=seed, frame_index=int(round(t * 1000)),
                              workers=p.workers, aovs=frozenset(aov), filter="gaussian")
            return render_frame(frame, cam, rc, pool=pool)

        half = ref_spp // 2
        ref = 0.5 * (render(half, ctx.cfg.seed + 1001, False).beauty.astype(np.float64)
                     + render(half, ctx.cfg.seed + 2002, False).beauty.astype(np.float64))
        keep = ~bright_mask(ref)
        table = Table(
            f"Raw vs denoised beauty at {rw}×{rh}, max depth {depth}, Gaussian filter, against a {2 * half}-spp "
            f"reference; frame {frame_label(t)}",
            ["spp", "render s", "denoise s", "rel. RMSE raw", "rel. RMSE denoised", "tonemapped RMSE raw",
             "tonemapped RMSE denoised"],
        )
        denoise_beauty(np.zeros((8, 8, 3), np.float32))  # warm-up: OIDN's device and weights load once
        for spp in SPPS:  # loop over sample counts
            r = render(spp, ctx.cfg.seed)
            t0 = time.perf_counter()
            out = denoise_beauty(r.beauty[..., :3], r.albedo, r.guide_normal)
            dt = time.perf_counter() - t0
            raw_e, dn_e = rel_rmse(r.beauty, ref, keep), rel_rmse(out, ref, keep)
            raw_t, dn_t = rmse_tonemapped(r.beauty, ref), rmse_tonemapped(out, ref)
            v = f"spp={spp}"
            for metric, value, unit in (("render_seconds", r.stats.seconds, "s"), ("denoise_seconds", dt, "s"),
                                        ("rel_rmse_raw", raw_e, ""), ("rel_rmse_denoised", dn_e, ""),
                                        ("rmse_tonemapped_raw", raw_t, ""), ("rmse_tonemapped_denoised", dn_t, "")):
                ctx.record("denoise", v, metric, value, unit)
            table.rows.append([str(spp), f"{r.stats.seconds:.2f}", f"{dt:.3f}", f"{raw_e:.4f}", f"{dn_e:.4f}",
                               f"{raw_t:.4f}", f"{dn_t:.4f}"])
        bw, bh = p.beauty_resolution
        big = np.abs(np.random.default_rng(0).normal(0.2, 0.1, (bh, bw, 3))).astype(np.float32)
        aux = np.full((bh, bw, 3), 0.5, np.float32)
        t0 = time.perf_counter()
        denoise_beauty(big, aux, aux)
        dt_big = time.perf_counter() - t0
        ctx.record("denoise", f"{bw}x{bh}", "denoise_seconds", dt_big, "s")
        table.notes += [
            f"Intel Open Image Denoise {denoiser_version()} (pyoidn, CPU, RT filter, HDR, quality high) guided by the "
            "first-hit albedo and shading normal averaged over the beauty's samples.",
            f"rel. RMSE: linear, divided by the reference mean, {100 * (1 - keep.mean()):.1f}% of pixels (within 2 px "
            "of the visible bulb) left out; tonemapped RMSE: x/(1+x), every pixel.",
            "The raw linear error is dominated by rare, very bright samples (caustic paths through the glass "
            "to the small sphere light) and jumps between sample counts; the denoiser spreads them out, so its "
            "linear error is far lower while the tonemapped one shows the gain on ordinary pixels.",
            f"Denoise time per {bw}×{bh} frame (colour + albedo + normal): {dt_big:.3f} s.",
        ]
        sec.tables.append(table)
    finally:
        if pool is not None:
            pool.close()
