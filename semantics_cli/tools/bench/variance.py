"""Section ``variance``: which paths carry a beauty render's bright samples, and how much of the error they make.

The render path is not changed for it: :class:`PathTally` wraps the wavefront
loop's stage functions (:mod:`semantics_cli.render.path`, ``path_stages``) for the duration
of one render in this process (one worker), and splits every camera sample's
radiance by the event that added it:

* ``light seen by the camera``: a camera ray crossing a sphere/rect/disk light;
* ``light through glass only``: a light hit by a ray whose every bounce so far
  was a smooth dielectric (the bulb seen in or through glass: E S+ L);
* ``caustic``: a light hit right after a dielectric bounce, with a diffuse or
  glossy vertex earlier on the path (L S+ D ... E: only BSDF sampling finds it,
  with MIS weight 1, because glass blocks shadow rays);
* ``light by BSDF sampling (MIS)``: a light hit right after a diffuse/glossy
  bounce, power-heuristic weighted against light sampling;
* ``NEE sun`` / ``NEE local light``: next-event estimation's shadow rays
  (infinite extent: the distant light; finite: a sphere, rect or disk light),
  each split by whether a dielectric bounce came before the vertex (``after glass``);
* ``dome``: escaped rays' dome radiance.

Per category it reports the share of the image's mean, the share of the
estimator's variance (per-pixel sample variance / spp, summed over pixels; the
categories' variances add up to the total's when they are uncorrelated, which
the table checks), the share of the brightest 0.1 % of samples' radiance and
the largest single sample; and by depth (scattering events before the
contribution) the same shares. The variance of the mean is the expected
squared error against the converged image (the estimator is unbiased), and
the section checks that too: the measured squared error of the same render
against a reference of ``plan.reference_spp`` samples.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from semantics_cli.model.frames import frame_label
from semantics_cli.render import (
    RenderConfig,
    RenderPool,
    fused,
    make_accelerator,
    path,
    path_stages,
    render_frame,
    testscenes,
)
from semantics_cli.render.bsdf import KIND_GLASS
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.denoise import bright_mask, rel_rmse
from semantics_cli.tools.bench.report import SectionResult, Table

TITLE = "Beauty variance: which paths carry the bright samples (issue 24 §4)"

#: Contribution categories, in report order.
CATEGORIES = (
    "light seen by the camera",
    "light through glass only",
    "caustic (light after glass, D before)",
    "light by BSDF sampling (MIS)",
    "NEE sun",
    "NEE sun after glass",
    "NEE local light",
    "NEE local light after glass",
    "dome",
)
_C = {name: i for i, name in enumerate(CATEGORIES)}
#: Caustic light paths per camera sample of the "with light paths" renders (``RenderConfig.light_paths``'s default).
LIGHT_PATHS = RenderConfig().light_paths
#: Depth bins (scattering events before the contribution): 0 .. MAX_DEPTH_BIN, the last one open.
MAX_DEPTH_BIN = 8


class PathTally:
    """Per-sample contributions by category and depth, gathered by wrapping ``render.path``'s stages.

    Use as a context manager around :func:`render_frame` with ``workers=1`` (the wrappers live in this
    process); :attr:`per_pixel` then holds, per pixel, the sum and sum of squares of each category's
    per-sample values (mean RGB), and :attr:`top` the brightest samples' categories.
    """

    def __init__(self, width: int, height: int) -> None:
        n = width * height
        self.width, self.height = width, height
        self.sum = np.zeros((len(CATEGORIES), n))
        self.sum2 = np.zeros((len(CATEGORIES), n))
        self.total_sum = np.zeros(n)
        self.total_sum2 = np.zeros(n)
        self.depth_sum = np.zeros((MAX_DEPTH_BIN + 1, n))
        self.depth_sum2 = np.zeros((MAX_DEPTH_BIN + 1, n))
        self.samples = np.zeros(n)
        self.peak = np.zeros(len(CATEGORIES))
        self._tops: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._saved: dict = {}
        self._pass = None  # per-pass arrays while a pass is traced

    # ------------------------------------------------------------------ wrapping
    def __enter__(self) -> PathTally:
        # the loop (render.path) calls the stages by its own names; scatter_by_kind (render.path_stages) calls
        # trace_shadow_rays by that module's
        self._wrapped = [(path, "trace_pass"), (path, "intersect"), (path, "add_light_emission"),
                         (path, "handle_escaped"), (path, "scatter_by_kind"), (path_stages, "trace_shadow_rays")]
        for module, name in self._wrapped:  # the stages that add radiance or change a path's history
            self._saved[name] = getattr(module, name)
        self._fused = fused.ENABLED
        fused.ENABLED = False  # the fused bounce has no stages to wrap: the wavefront's are tallied
        for module, name in self._wrapped:
            setattr(module, name, getattr(self, f"_{name}"))
        return self

    def __exit__(self, *exc) -> None:
        for module, name in self._wrapped:
            setattr(module, name, self._saved[name])
        fused.ENABLED = self._fused

    def _trace_pass(self, ctx, tile, sample_pass, film, stats, clock) -> None:
        n = tile.count * sample_pass.samples
        self._pass = {
            "cat": np.zeros((len(CATEGORIES), n)), "by_depth": np.zeros((MAX_DEPTH_BIN + 1, n)),
            "glass": np.zeros(n, dtype=bool), "opaque": np.zeros(n, dtype=bool), "depth": -1,
        }
        self._saved["trace_pass"](ctx, tile, sample_pass, film, stats, clock)
        q = self._pass
        pixel = tile.start + np.arange(n) // sample_pass.samples
        cat, by_depth = q["cat"], q["by_depth"]
        total = cat.sum(axis=0)
        for c in range(len(CATEGORIES)):  # a handful of categories
            np.add.at(self.sum[c], pixel, cat[c])
            np.add.at(self.sum2[c], pixel, cat[c] * cat[c])
            self.peak[c] = max(self.peak[c], float(cat[c].max(initial=0.0)))
        for d in range(MAX_DEPTH_BIN + 1):  # depth bins
            np.add.at(self.depth_sum[d], pixel, by_depth[d])
            np.add.at(self.depth_sum2[d], pixel, by_depth[d] * by_depth[d])
        np.add.at(self.total_sum, pixel, total)
        np.add.at(self.total_sum2, pixel, total * total)
        np.add.at(self.samples, pixel, 1.0)
        keep = max(1, n // 200)  # this pass's brightest samples (the 0.1 % of the frame are among them)
        top = np.argpartition(total, n - keep)[n - keep:] if n > keep else np.arange(n)
        self._tops.append((total[top], cat[:, top], by_depth[:, top]))
        self._pass = None

    def _intersect(self, ctx, wave, *args, **kwargs):
        self._pass["depth"] += 1
        return self._saved["intersect"](ctx, wave, *args, **kwargs)

    def _add(self, category: int, slots: np.ndarray, rgb: np.ndarray) -> None:
        value = rgb.mean(axis=0)
        np.add.at(self._pass["cat"][category], slots, value)
        np.add.at(self._pass["by_depth"][min(self._pass["depth"], MAX_DEPTH_BIN)], slots, value)

    @staticmethod
    def _rows(wave):
        paths = wave.paths
        return paths if wave.live is None else paths.take(wave.live), wave.live

    def _add_light_emission(self, ctx, wave, hits, depth=0) -> None:
        before = wave.paths.radiance.copy()
        self._saved["add_light_emission"](ctx, wave, hits, depth)
        delta = wave.paths.radiance - before
        rows = np.flatnonzero(np.any(delta != 0, axis=0))
        if rows.size == 0:
            return
        q = self._pass
        slots = wave.paths.slot[rows]
        prev_pdf = wave.paths.prev_pdf[rows]
        d = delta[:, rows]
        if q["depth"] == 0:
            self._add(_C["light seen by the camera"], slots, d)
            return
        bsdf = prev_pdf > 0
        caustic = ~bsdf & q["opaque"][slots]
        only_glass = ~bsdf & ~q["opaque"][slots]
        for mask, name in ((bsdf, "light by BSDF sampling (MIS)"), (caustic, "caustic (light after glass, D before)"),
                           (only_glass, "light through glass only")):  # three kinds of light hit
            if mask.any():
                self._add(_C[name], slots[mask], d[:, mask])

    def _handle_escaped(self, ctx, wave, hits, sample_radiance) -> None:
        before = wave.paths.radiance.copy()
        self._saved["handle_escaped"](ctx, wave, hits, sample_radiance)
        delta = wave.paths.radiance - before
        rows = np.flatnonzero(np.any(delta != 0, axis=0))
        if rows.size:
            self._add(_C["dome"], wave.paths.slot[rows], delta[:, rows])

    def _scatter_by_kind(self, ctx, depth, paths, si, directions, mat, kind_bounds, stats, clock, table=None):
        q = self._pass
        glass = (ctx.materials if table is None else table).kind[mat] == KIND_GLASS
        # NEE at this vertex (inside the stage) sees the path's history before it: mark after the stage
        out = self._saved["scatter_by_kind"](ctx, depth, paths, si, directions, mat, kind_bounds, stats, clock, table)
        q["glass"][paths.slot[glass]] = True
        q["opaque"][paths.slot[~glass]] = True
        return out

    def _trace_shadow_rays(self, ctx, paths, shadow, *args) -> int:
        before = paths.radiance.copy()
        n = self._saved["trace_shadow_rays"](ctx, paths, shadow, *args)
        if shadow.rows.size == 0:
            return n
        delta = (paths.radiance - before)[:, shadow.rows]
        # ``paths`` is one material kind's columns of the pass: its slots index the pass's arrays
        slots = paths.slot[shadow.rows]
        after_glass = self._pass["glass"][slots]
        local = np.isfinite(np.asarray(shadow.tmax, dtype=np.float64))
        for sel, name in ((~local & ~after_glass, "NEE sun"), (~local & after_glass, "NEE sun after glass"),
                          (local & ~after_glass, "NEE local light"),
                          (local & after_glass, "NEE local light after glass")):  # four kinds of shadow ray
            if sel.any():
                self._add(_C[name], slots[sel], delta[:, sel])
        return n

    # ------------------------------------------------------------------ results
    def summary(self) -> dict:
        """Per category and depth bin: share of the mean, of the variance, of the top 0.1 % samples; peaks."""
        s = np.maximum(self.samples, 1.0)
        mean = self.sum / s
        var = np.maximum(self.sum2 / s - mean * mean, 0.0) / s  # variance of each pixel's mean
        dmean = self.depth_sum / s
        dvar = np.maximum(self.depth_sum2 / s - dmean * dmean, 0.0) / s
        tmean = self.total_sum / s
        tvar = float(np.sum(np.maximum(self.total_sum2 / s - tmean * tmean, 0.0) / s))
        totals = np.concatenate([t[0] for t in self._tops])
        cats = np.concatenate([t[1] for t in self._tops], axis=1)
        depths = np.concatenate([t[2] for t in self._tops], axis=1)
        keep = max(1, int(round(1e-3 * float(self.samples.sum()))))
        top = np.argsort(totals)[-keep:]
        top_total = float(totals[top].sum()) or 1.0
        return {
            "mean_share": mean.sum(axis=1) / max(float(tmean.sum()), 1e-300),
            "variance_share": var.sum(axis=1) / max(tvar, 1e-300),
            "top_share": cats[:, top].sum(axis=1) / top_total,
            "peak": self.peak,
            "depth_mean_share": dmean.sum(axis=1) / max(float(tmean.sum()), 1e-300),
            "depth_variance_share": dvar.sum(axis=1) / max(tvar, 1e-300),
            "depth_top_share": depths[:, top].sum(axis=1) / top_total,
            "total_variance": tvar,
            "category_variance_sum": float(var.sum()),
            "image": tmean.reshape(self.height, self.width),
            "top_samples": keep,
            "top_threshold": float(totals[top].min()) if top.size else 0.0,
        }


def tally_render(frame, camera, config: RenderConfig, accel=None) -> tuple[dict, object]:
    """Render ``frame`` once in this process under a :class:`PathTally`; (its summary, the render result).

    The camera paths alone: ``config``'s caustic light paths are turned off (their deposits are not samples).
    """
    tally = PathTally(camera.width, camera.height)
    rc = replace(config, workers=1, light_paths=0.0)
    with tally:
        result = render_frame(frame, camera, rc, accel=accel)
    return tally.summary(), result


def _frames(ctx: Context):
    """(name, title, frame, camera, time) of the bundled frame and the heavier glass table (as ``peers``)."""
    w, h = ctx.plan.render_resolution
    t, frame, camera = ctx.render_scene((w, h))
    out = [("bundled", f"frame {frame_label(t)} of {Path(ctx.cfg.scene).name}", frame, camera, t)]
    if "glass" in ctx.plan.peer_frames:
        g = testscenes.table_frame(0.0, detail=2)
        out.append(("glass", "the glass table (testscenes, detail 2)", g, testscenes.table_camera(w, h), 0.0))
    return out


def run(ctx: Context, sec: SectionResult) -> None:
    """Split the beauty's samples by path type on each frame (see the module docstring)."""
    spp = 4 if ctx.cfg.quick else 64
    for name, title, frame, camera, t in _frames(ctx):  # the bundled frame, the glass table
        _one_frame(ctx, sec, name, title, frame, camera, t, spp)


def _one_frame(ctx: Context, sec: SectionResult, name: str, title: str, frame, camera, t: float, spp: int) -> None:
    """The tables of one frame: the split by category and by depth, then the camera paths vs the light paths."""
    p = ctx.plan
    accel = make_accelerator(frame)
    # the camera paths alone (no caustic light paths): where their variance comes from
    cfg = RenderConfig(spp=spp, max_depth=p.trade_depth, seed=ctx.cfg.seed, frame_index=int(round(t * 1000)),
                       aovs=frozenset({"beauty"}), filter="gaussian", light_paths=0.0)
    s, result = tally_render(frame, camera, cfg, accel)
    # the reference: the converged image (two halves, other seeds, the plan's workers, light paths on: the
    # same image, reached sooner)
    half = max(2, p.reference_spp // 2)
    pool = RenderPool(p.workers) if p.workers > 1 else None
    try:
        def render(spp_: int, seed: int, light_paths: float):
            rc = replace(cfg, spp=spp_, seed=seed, workers=p.workers, light_paths=light_paths)
            r = render_frame(frame, camera, rc, pool=pool, accel=None if pool is not None else accel)
            return r.beauty[..., :3].astype(np.float64), r.stats.seconds

        halves = [render(half, seed, LIGHT_PATHS)[0] for seed in (ctx.cfg.seed + 1001, ctx.cfg.seed + 2002)]
        reference_rgb = 0.5 * (halves[0] + halves[1])
        keep = ~bright_mask(reference_rgb)
        render(1, 0, LIGHT_PATHS)  # warm-up
        fix = Table(f"{title}: the camera paths alone vs with the caustic light paths ({LIGHT_PATHS:g} per camera "
                    f"sample; render/caustics.py), {spp} spp, {p.workers} worker(s), against the same reference",
                    ["render", "seconds", "M samples/s", "rel. RMSE", "rel. RMSE × √seconds (equal time)",
                     "mean / reference's"])
        for label, lp in (("camera paths alone", 0.0), ("with light paths", LIGHT_PATHS)):  # two variants
            img_, secs = render(spp, ctx.cfg.seed, lp)
            rel = rel_rmse(img_, reference_rgb, keep)
            level = float(np.mean(img_[keep])) / float(np.mean(reference_rgb[keep]))
            fix.rows.append([label, f"{secs:.2f}", f"{camera.width * camera.height * spp / secs / 1e6:.3f}",
                             f"{rel:.4f}", f"{rel * np.sqrt(secs):.4f}", f"{level:.4f}"])
            for key, value in (("seconds", secs), ("rel_rmse", rel), ("rel_rmse_equal_time", rel * np.sqrt(secs)),
                               ("mean_ratio", level)):
                ctx.record("variance", f"{name}: {label}", key, value, "")
        fix.notes.append(f"rel. RMSE as in the peers section (visible bulb masked: {100 * (~keep).mean():.1f} % "
                         "of the pixels); equal time = the error scaled to one second by the Monte Carlo rate; "
                         "the mean ratio shows the two estimators converge to the same image.")
    finally:
        if pool is not None:
            pool.close()
    reference = reference_rgb.mean(axis=-1)
    refs = [h_.mean(axis=-1) for h_ in halves]
    img = result.beauty[..., :3].astype(np.float64).mean(axis=-1)
    sq_err = float(np.sum((img - reference) ** 2))
    ref_noise = float(np.sum((refs[0] - refs[1]) ** 2)) / 4.0  # the reference's own squared error
    decomposition = float(np.max(np.abs(s["image"] - img)) / max(float(np.max(np.abs(img))), 1e-30))
    w, h = camera.width, camera.height
    table = Table(
        f"{title} at {w}×{h}, {spp} spp, max depth {p.trade_depth}, Gaussian filter, 1 worker: each camera "
        "sample's radiance (mean RGB) split by the event that added it",
        ["category", "share of the mean", "share of the variance", f"share of the brightest {s['top_samples']} "
         "samples", "largest sample"],
    )
    for c, cname in enumerate(CATEGORIES):  # one row per category
        if s["mean_share"][c] == 0 and s["peak"][c] == 0:
            continue
        table.rows.append([cname, f"{100 * s['mean_share'][c]:.1f} %", f"{100 * s['variance_share'][c]:.1f} %",
                           f"{100 * s['top_share'][c]:.1f} %", f"{s['peak'][c]:.4g}"])
        for key in ("mean_share", "variance_share", "top_share", "peak"):
            ctx.record("variance", f"{name}: {cname}", key, float(s[key][c]), "")
    sec.tables.append(table)
    depth = Table(f"{title}: the same samples by depth (scattering events before the contribution)",
                  ["depth", "share of the mean", "share of the variance",
                   f"share of the brightest {s['top_samples']} samples"])
    for d in range(MAX_DEPTH_BIN + 1):  # depth bins
        if s["depth_mean_share"][d] == 0:
            continue
        depth.rows.append([str(d) if d < MAX_DEPTH_BIN else f"{d}+", f"{100 * s['depth_mean_share'][d]:.1f} %",
                           f"{100 * s['depth_variance_share'][d]:.1f} %", f"{100 * s['depth_top_share'][d]:.1f} %"])
        for key in ("depth_mean_share", "depth_variance_share", "depth_top_share"):
            ctx.record("variance", f"{name}: depth {d}", key, float(s[key][d]), "")
    sec.tables.append(depth)
    for key, value in (("total_variance", s["total_variance"]), ("squared_error", sq_err),
                       ("reference_squared_error", ref_noise), ("decomposition_error", decomposition)):
        ctx.record("variance", name, key, value, "")
    table.notes += [
        f"Variance = Σ over pixels of the sample variance / spp of each pixel's mean (mean RGB): "
        f"{s['total_variance']:.4g} for the whole radiance; the categories' variances add up to "
        f"{100 * s['category_variance_sum'] / max(s['total_variance'], 1e-300):.0f} % of it (the rest is "
        "their covariance). The same render's squared error against a "
        f"{2 * half}-spp reference (two halves, other seeds): {sq_err:.4g}, of which the reference's own noise "
        f"≈ {ref_noise:.4g}; so the variance is the error.",
        f"The brightest samples: the {s['top_samples']} samples (0.1 %) above {s['top_threshold']:.4g}. The "
        f"categories add up to the render's image to {decomposition:.1e} (relative, largest pixel).",
    ]
    sec.tables.append(fix)

