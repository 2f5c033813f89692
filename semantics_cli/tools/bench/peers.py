"""Section ``peers`` (optional): Mitsuba 3 and Blender Cycles on the same frame, each against its own reference.

Run only when asked (``peers=True`` / ``scenesem bench --peers``), else
recorded as skipped. Mitsuba renders when ``mitsuba`` is importable (the frame
exported by :mod:`.mitsuba_export`, materials and lights mapped): its
``scalar_rgb`` variant, and ``llvm_ad_rgb`` when an LLVM library loads.
Blender Cycles (CPU) renders when a Python with ``bpy`` is found
(``SCENESEM_BPY_PYTHON``, see :mod:`.cycles_export`: the frame built through
bpy's data API, rendered in a child process).

At the throughput resolution (640x360), every renderer renders its own
reference (two halves with other seeds) and 16/64/256 spp, interleaved; the
table gives samples per second, relative RMSE against the renderer's own
reference (visible bulb masked), the time each needs to reach scenesem's
64-spp error, and the error each reaches in 10 s and 60 s (interpolated). The
equal-time table then renders every renderer and pixel filter (scenesem box,
gaussian, gaussian-splat, and the splat with manifold NEE; Mitsuba scalar_rgb
box and gaussian, llvm_ad_rgb gaussian) at the spp its measured samples/s fits in each budget
(``plan.peer_budgets``, 10 s and 60 s by default), against its own reference.
A Lambert, direct-light-only render checks that camera, geometry and light
units agree.
"""

from __future__ import annotations

import copy
import importlib.util
import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from semantics_cli.model.camera import Camera
from semantics_cli.model.frames import frame_label
from semantics_cli.model.scene import FrameScene
from semantics_cli.pipeline.render import shaded_frame
from semantics_cli.render import RenderConfig, RenderPool, render_frame, testscenes
from semantics_cli.tools.bench import cycles_export
from semantics_cli.tools.bench.bound import embree_bound
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.denoise import bright_mask, rel_rmse
from semantics_cli.tools.bench.references import ReferenceStore, frame_digest, own_references, source_digest
from semantics_cli.tools.bench.render import rmse_tonemapped
from semantics_cli.tools.bench.report import SectionResult, Table

TITLE = "Peers on the same frame (optional)"


def _peer_modules() -> list[str]:
    return [m for m in ("mitsuba",) if importlib.util.find_spec(m) is not None]


def lambert_frame(frame: FrameScene) -> FrameScene:
    """A shallow copy of ``frame`` whose opaque materials are plain Lambert (glass kept)."""
    out = copy.copy(frame)
    out.materials = tuple(m if m.is_dielectric else replace(m, use_specular_workflow=True, specular_color=(0.0, 0.0, 0.0))
                          for m in frame.materials)
    return out


def _reference_keys(frame: FrameScene, cam, depth: int, half: int, seeds: tuple[int, int], mitsuba_export,
                    cycles):
    """``key(variant, pixel_filter)`` of a reference for :class:`ReferenceStore`: what its pixels depend on."""
    import semantics_cli

    package = Path(semantics_cli.__file__).parent
    code = {"scenesem": f"{semantics_cli.__version__} {source_digest([package / 'render', package / 'model'])}"}
    if mitsuba_export is not None:
        mi_code = f"{mitsuba_export.mi.__version__} {source_digest([Path(mitsuba_export.__file__)])}"
        code[mitsuba_export.VARIANT] = code[mitsuba_export.LLVM_VARIANT] = mi_code
    if cycles is not None:
        code["cycles"] = f"{cycles[1]} {source_digest([Path(cycles_export.__file__)])}"
    scene = frame_digest(frame, cam)

    def key(variant: str, pixel_filter: str) -> dict:
        return {"renderer": variant, "code": code[variant], "filter": pixel_filter, "frame": scene,
                "resolution": [cam.width, cam.height], "max_depth": depth, "half_spp": half, "seeds": list(seeds)}
    return key


def _cache_note(cached: set, total: int, label, store: ReferenceStore) -> str:
    """Which references came from the store."""
    if store.folder is None:
        return "References rendered in this run (no --reference-cache)."
    if not cached:
        return f"References rendered in this run and kept in {store.folder}."
    return (f"References of {', '.join(sorted(label(k) for k in cached))} read from {store.folder} (rendered by an "
            "earlier run with the same renderer code, frame and settings; their seconds are that run's)"
            + ("." if len(cached) == total else "; the others rendered in this run and kept there."))


def run(ctx: Context, sec: SectionResult) -> None:
    """Compare with the peers found into ``sec`` (see the module docstring)."""
    if not ctx.cfg.peers:
        sec.status = "skipped"
        sec.notes.append("not requested (pass peers=True / `scenesem bench --peers`)")
        return
    found = _peer_modules()
    bpy_python, bpy_version = cycles_export.bpy_python()  # (None, why not) without bpy
    cycles = (bpy_python, bpy_version) if bpy_python else None
    table = Table("Peers found", ["renderer", "status"])
    for m in ("mitsuba", "bpy"):
        status = "not installed"
        if m == "mitsuba" and m in found:
            status = "importable: compared below"
        elif m == "bpy":
            status = f"Blender {bpy_version} in {bpy_python}: compared below" if cycles else bpy_version
        table.rows.append([m, status])
        ctx.record("peers", m, "installed", m in found if m == "mitsuba" else cycles is not None, "")
    sec.tables.append(table)
    if "mitsuba" not in found and cycles is None:
        sec.notes.append("neither mitsuba nor bpy is installed: no side-by-side render here. The render section's "
                         "reference numbers were measured earlier on this machine (peers.md).")
        return
    # mitsuba is not a dependency of scenesem: its exporter (which imports it) is imported once it is found
    mitsuba_export = None
    if "mitsuba" in found:
        from semantics_cli.tools.bench import mitsuba_export

    p = ctx.plan
    half = max(2, p.reference_spp // 2)
    seeds = (ctx.cfg.seed + 1001, ctx.cfg.seed + 2002)  # the two halves of every reference
    store = ReferenceStore(ctx.cfg.reference_cache)
    pool = RenderPool(p.workers) if p.workers > 1 else None
    try:
        for pf in peer_frames(ctx):  # loop over the compared frames (the bundled one, the heavier glass table)
            key = _reference_keys(pf.frame, pf.camera, p.trade_depth, half, seeds, mitsuba_export, cycles)

            def references(renders: dict, key_of, key=key) -> tuple[dict, dict, set]:
                """Each renderer's own reference (``key_of(name)`` = (variant, filter)), or the stored one."""
                return own_references(store, renders, lambda name: key(*key_of(name)), half, seeds)

            bound = _embree_bound(ctx, sec, pf, mitsuba_export)
            known, llvm_ok = _equal_error(ctx, sec, pf, pool, mitsuba_export, cycles, store, references, bound)
            if mitsuba_export is not None:  # the filters at equal time: scenesem's and Mitsuba's
                _equal_time(ctx, sec, pf, pool, mitsuba_export, known, llvm_ok, store, references)
            if pf.name == "bundled":
                _units_check(ctx, sec, pf.frame, pf.time, pool, mitsuba_export, cycles)
    finally:
        if pool is not None:
            pool.close()


@dataclass(frozen=True)
class PeerFrame:
    """One frame the peers render: its name (``PEER_FRAMES``), title, scene, camera at the beauty resolution."""

    name: str
    title: str
    frame: FrameScene
    camera: Camera
    time: float

    def variant(self, label: str) -> str:
        """A results row's variant: the bundled frame's as before, the others' prefixed with their name."""
        return label if self.name == "bundled" else f"{self.name}: {label}"


#: Samples per pixel of each renderer's warm-up render: enough tiles for every scenesem worker (a 1-spp frame is one
#: tile, so the other worker loaded its kernels during the first timed render: measured +0.3-0.6 s at 320x180).
WARMUP_SPP = 16

#: The frames ``peers`` can compare (``BenchConfig.peer_frames``): frame 30 of the bench's stage, and a heavier
#: glass table built in numpy (``testscenes.table_frame(detail=2)``: 31,036 triangles, a glass dome and sphere,
#: metal rings, a small bright sphere light).
PEER_FRAMES = ("bundled", "glass")


def peer_frames(ctx: Context) -> list[PeerFrame]:
    """The frames this run compares, in :data:`PEER_FRAMES` order."""
    bw, bh = ctx.plan.beauty_resolution
    out = []
    for name in PEER_FRAMES:  # two frames at most
        if name not in ctx.plan.peer_frames:
            continue
        if name == "bundled":
            st = ctx.stage()
            t = ctx.render_time()
            frame, _ = shaded_frame(st, t)
            title = f"frame {frame_label(t)} of {Path(ctx.cfg.scene).name}"
            out.append(PeerFrame(name, title, frame, st.camera(ctx.camera_path(), t, bw, bh), t))
        else:
            frame = testscenes.table_frame(0.0, detail=2)
            title = (f"the glass table (testscenes.table_frame, detail 2: {frame.triangles.shape[0]:,} triangles, "
                     "glass dome and sphere, metal rings, a 0.25-unit sphere light)")
            out.append(PeerFrame(name, title, frame, testscenes.table_camera(bw, bh), 0.0))
    return out


def _embree_bound(ctx: Context, sec: SectionResult, pf: PeerFrame, mitsuba_export=None) -> dict:
    """The Embree-only bound of scenesem's paths on ``pf`` (:mod:`.bound`), recorded; {} without Embree.

    With Mitsuba's llvm_ad_rgb available, its own tracer is timed on the same recorded rays too
    (``mitsuba_export.trace_rates``): how fast the peer's ray tracing alone is, beside scenesem's Embree.
    """
    p = ctx.plan
    spp = 1 if ctx.cfg.quick else 4
    rc = RenderConfig(spp=spp, max_depth=p.trade_depth, seed=ctx.cfg.seed + 4004, frame_index=int(round(pf.time * 1000)),
                      aovs=frozenset({"beauty"}), filter="gaussian")
    also = None
    if mitsuba_export is not None and mitsuba_export.llvm_available()[0]:
        def also(closest, shadow):
            with tempfile.TemporaryDirectory() as folder:
                return mitsuba_export.trace_rates(pf.frame, pf.camera, closest, shadow, Path(folder), [])
    out = embree_bound(pf.frame, pf.camera, rc, also=also)
    for k, v in out.items():
        ctx.record("peers", pf.variant("Embree-only bound"), k, v, "")
    return out


def time_to_error(points: list[tuple[float, float]], target: float) -> tuple[float, bool]:
    """Seconds at which the error reaches ``target``, from (seconds, error) points; and whether it was extrapolated.

    Log-log interpolation between the two measured points around ``target``;
    outside the measured range, the nearest point extrapolated with error ∝ 1/sqrt(time)
    (the Monte Carlo rate).
    """
    pts = sorted((s, e) for s, e in points if s > 0 and e > 0)
    if not pts or not target > 0:
        return float("nan"), False
    for (s0, e0), (s1, e1) in zip(pts, pts[1:], strict=False):  # loop over measured intervals
        if min(e0, e1) <= target <= max(e0, e1) and e0 != e1:
            f = (np.log(target) - np.log(e0)) / (np.log(e1) - np.log(e0))
            return float(np.exp(np.log(s0) + f * (np.log(s1) - np.log(s0)))), False
    s, e = min(pts, key=lambda q: abs(np.log(q[1] / target)))
    return float(s * (e / target) ** 2), True


def error_at_time(points: list[tuple[float, float]], seconds: float) -> tuple[float, bool]:
    """Error at a time budget from (seconds, error) points (log-log interpolation, 1/sqrt(time) outside)."""
    pts = sorted((s, e) for s, e in points if s > 0 and e > 0)
    if not pts:
        return float("nan"), False
    for (s0, e0), (s1, e1) in zip(pts, pts[1:], strict=False):  # loop over measured intervals
        if s0 <= seconds <= s1 and s1 > s0:
            f = (np.log(seconds) - np.log(s0)) / (np.log(s1) - np.log(s0))
            return float(np.exp(np.log(e0) + f * (np.log(e1) - np.log(e0)))), False
    s, e = pts[0] if seconds < pts[0][0] else pts[-1]
    return float(e * np.sqrt(s / seconds)), True


def _equal_error(ctx: Context, sec: SectionResult, pf: PeerFrame, pool, mitsuba_export,
                 cycles, store: ReferenceStore, references, bound: dict) -> tuple[dict, bool]:
    """Every renderer at 16/64/256 spp against its own reference, interleaved; samples/s, error, equal error/time.

    Returns the references by (renderer, pixel filter) for :func:`_equal_time`, and whether llvm_ad_rgb renders.
    """
    p = ctx.plan
    bw, bh = p.beauty_resolution
    frame, cam, t = pf.frame, pf.camera, pf.time
    spps = (4,) if ctx.cfg.quick else (16, 64, 256)
    half = max(2, p.reference_spp // 2)
    depth = p.trade_depth
    folder = ctx.dir(f"peers/{pf.name}/mitsuba")

    def scenesem(spp: int, seed: int):
        rc = RenderConfig(spp=spp, max_depth=depth, seed=seed, frame_index=int(round(t * 1000)),
                          workers=p.workers, aovs=frozenset({"beauty"}), filter="gaussian")
        r = render_frame(frame, cam, rc, pool=pool)
        return r.beauty[..., :3].astype(np.float64), r.stats.seconds

    def mitsuba(variant: str):
        def render(spp: int, seed: int):
            run_ = mitsuba_export.render_mitsuba(frame, cam, (spp,), depth, seed, folder, sec.notes, variant=variant)[0]
            return run_["image"][..., :3], run_["seconds"]
        return render

    def blender(spp: int, seed: int):
        run_ = cycles_export.render_cycles(frame, cam, (spp,), depth, seed, ctx.dir(f"peers/{pf.name}/cycles"), sec.notes,
                                           cycles[0], threads=p.workers)[0]
        cycles_warmup.append(run_["warmup_seconds"])
        return run_["image"], run_["seconds"]

    renderers = {f"scenesem ({p.workers} worker(s))": scenesem}
    keys = {f"scenesem ({p.workers} worker(s))": ("scenesem", "gaussian")}
    llvm_ok = False
    if mitsuba_export is not None:
        name = f"Mitsuba {mitsuba_export.mi.__version__} {mitsuba_export.VARIANT}"
        renderers[name] = mitsuba(mitsuba_export.VARIANT)
        keys[name] = (mitsuba_export.VARIANT, "gaussian")
        llvm_ok, why = mitsuba_export.llvm_available()
        if llvm_ok:
            name = f"Mitsuba {mitsuba_export.mi.__version__} {mitsuba_export.LLVM_VARIANT}"
            renderers[name] = mitsuba(mitsuba_export.LLVM_VARIANT)
            keys[name] = (mitsuba_export.LLVM_VARIANT, "gaussian")
        else:
            sec.notes.append(f"Mitsuba llvm_ad_rgb left out: {why} (LLVM 14/15 abort compiling its kernels on AVX2 "
                             "and AVX-512 machines alike; Debian's libllvm19 works, DRJIT_LIBLLVM_PATH selects the "
                             "library).")
    cycles_warmup: list[float] = []
    if cycles is not None:
        name = f"Blender {cycles[1]} Cycles CPU"
        renderers[name] = blender
        keys[name] = ("cycles", "gaussian")
    load_start = os.getloadavg()
    for render in renderers.values():  # warm-up: pool workers build accelerators, the LLVM kernels compile
        render(WARMUP_SPP, 0)
    # each renderer's own reference: two independent halves with other seeds (or kept from an earlier run)
    reference, ref_seconds, cached = references(renderers, keys.__getitem__)
    bright = np.zeros((bh, bw), dtype=bool)
    for ref in reference.values():  # the visible bulb, as any renderer sees it
        bright |= bright_mask(ref)
    keep = ~bright
    # two error measures: linear (relative, bulb masked; firefly-dominated here) and tonemapped x/(1+x)
    metrics = {"rel. RMSE": lambda img, ref: rel_rmse(img, ref, keep), "tonemapped RMSE": rmse_tonemapped}
    runs: dict[str, list[tuple[int, float, dict]]] = {name: [] for name in renderers}
    for spp in spps:  # loop over sample counts
        for name, render in renderers.items():  # interleaved
            img, secs = render(spp, ctx.cfg.seed)
            errs = {m: f(img, reference[name]) for m, f in metrics.items()}
            runs[name].append((spp, secs, errs))
            row = pf.variant(f"{name} spp={spp}")
            ctx.record("peers", row, "seconds", secs, "s")
            ctx.record("peers", row, "samples_per_second", bw * bh * spp / secs, "samples/s")
            ctx.record("peers", row, "rel_rmse", errs["rel. RMSE"], "")
            ctx.record("peers", row, "rmse_tonemapped", errs["tonemapped RMSE"], "")
    load_end = os.getloadavg()
    ours = next(iter(renderers))
    target_spp = 64 if 64 in spps else spps[-1]
    budgets = (10.0, 60.0)
    for metric in metrics:  # one table per error measure
        target = next(errs[metric] for spp, _, errs in runs[ours] if spp == target_spp)
        table = Table(
            f"{metric}: {pf.title} at {bw}×{bh}, max depth {depth} (Mitsuba max_depth {depth + 1}, "
            f"Cycles max_bounces {cycles_export.max_bounces(depth)}), "
            f"Gaussian pixel filter, beauty only; each renderer against its own {2 * half}-spp reference "
            f"(two {half}-spp halves)",
            ["renderer", *(f"M samples/s @{s}" for s in spps), "of the Embree-only bound",
             *(f"{metric} @{s}" for s in spps),
             f"time to scenesem's {target_spp}-spp error", *(f"{metric} in {b:g} s" for b in budgets)],
        )
        key = "rel_rmse" if metric == "rel. RMSE" else "rmse_tonemapped"
        for name, rs in runs.items():  # one row per renderer
            pts = [(secs, errs[metric]) for _, secs, errs in rs]
            t_eq, extra = time_to_error(pts, target)
            at = [error_at_time(pts, b) for b in budgets]
            ctx.record("peers", pf.variant(name), f"seconds_to_target_{key}", t_eq, "s")
            for b, (e, _) in zip(budgets, at, strict=True):
                ctx.record("peers", pf.variant(name), f"{key}_at_{b:g}s", e, "")
            rates = [bw * bh * spp / secs for spp, secs, _ in rs]
            share = "–"
            if bound.get("bound_samples_per_second"):
                shares = [r / bound["bound_samples_per_second"] for r in rates]
                share = " / ".join(f"{100 * x:.0f} %" for x in shares)
                for spp, x in zip(spps, shares, strict=True):
                    ctx.record("peers", pf.variant(f"{name} spp={spp}"), "share_of_embree_bound", x, "")
            table.rows.append([name, *(f"{r / 1e6:.2f}" for r in rates), share,
                               *(f"{errs[metric]:.4f}" for _, _, errs in rs), f"{'~' if extra else ''}{t_eq:.3g} s",
                               *(f"{'~' if x else ''}{e:.4f}" for e, x in at)])
        sec.tables.append(table)
    table.notes += [
        "rel. RMSE = linear RMSE against the renderer's own reference divided by that reference's mean, over the "
        f"pixels away from the visible bulb ({100 * bright.mean():.1f}% left out: within 2 px of a pixel brighter "
        "than 4x the 99th percentile in any reference); the renderers' brightness differs (BSDF models), so each "
        "is measured against itself. On this scene it is dominated by rare, very bright caustic samples (in the "
        "references too); tonemapped RMSE = RMSE of x/(1+x) over every pixel, far less so.",
        "Seconds are the render call alone (Mitsuba: mi.render, not the scene load; scenesem: render_frame with a "
        "pool started once; Cycles: bpy.ops.render.render in a child process after a 1-spp warm-up render there, "
        "not the bpy import nor the scene build, but with Cycles' own scene sync and BVH build), after one warm-up "
        "render each; renders interleaved (references, then each spp for every renderer in turn).",
        "Time to error and error at a budget: log-log interpolation between measured points; '~' = extrapolated "
        "with error ∝ 1/sqrt(time).",
        "Reference seconds: " + ", ".join(f"{n} {s:.0f} s" for n, s in ref_seconds.items()) + ". "
        + _cache_note(cached, len(reference), str, store),
        f"Load average (1/5/15 min) at start {tuple(round(x, 2) for x in load_start)}, at end "
        f"{tuple(round(x, 2) for x in load_end)}: other jobs on the machine slow every renderer alike only "
        "if the load stays level.",
        f"Mitsuba threads: its own pool on every core ({os.cpu_count()}); scenesem: {p.workers} worker process(es)"
        + (f"; Cycles: {p.workers} thread(s)." if cycles else "."),
        "Mean of each reference relative to scenesem's (bulb masked): " + ", ".join(
            f"{n} {float(np.mean(r[keep])) / float(np.mean(reference[ours][keep])):.3f}" for n, r in reference.items())
        + " (the BSDF models differ; the units check below compares Lambert surfaces).",
    ]
    if bound:
        table.notes.append(
            "Embree-only bound (same run): scenesem's own rays of this frame (a "
            f"{bound['samples'] / (bw * bh):.0f}-spp render recorded in this process: "
            f"{bound['closest_rays_per_sample']:.2f} closest-hit + {bound['shadow_rays_per_sample']:.2f} shadow rays "
            "per sample) traced again by Embree alone on 2 threads: "
            f"{bound['closest_rays_per_second_2_threads'] / 1e6:.2f} M closest-hit and "
            f"{bound['occlusion_rays_per_second_2_threads'] / 1e6:.2f} M occlusion rays/s, so "
            f"{bound['bound_samples_per_second'] / 1e6:.2f} M samples/s if shading and sampling were free "
            f"(1 thread: {bound['bound_samples_per_second_1_thread'] / 1e6:.2f} M). 'of the Embree-only bound' = "
            f"samples/s at {' / '.join(str(s) for s in spps)} spp over it; the other renderers' paths differ (their rays per sample are "
            "not measured), so their share is of scenesem's bound.")
        if bound.get("mitsuba_closest_rays_per_second"):
            table.notes.append(
                f"The same rays through Mitsuba's own tracer ({mitsuba_export.LLVM_VARIANT}: its Embree 3, the whole "
                f"batch as one wavefront, packets of its vector width; {bound['mitsuba_threads']} threads): "
                f"{bound['mitsuba_closest_rays_per_second'] / 1e6:.2f} M closest-hit and "
                f"{bound['mitsuba_occlusion_rays_per_second'] / 1e6:.2f} M occlusion rays/s (1 thread: "
                f"{bound['mitsuba_closest_rays_per_second_1_thread'] / 1e6:.2f} / "
                f"{bound['mitsuba_occlusion_rays_per_second_1_thread'] / 1e6:.2f} M; scenesem's Embree 1 thread: "
                f"{bound['closest_rays_per_second_1_thread'] / 1e6:.2f} / "
                f"{bound['occlusion_rays_per_second_1_thread'] / 1e6:.2f} M).")
    if cycles is not None:
        b = cycles_export.max_bounces(depth)
        table.notes.append(
            f"Cycles: CPU, {p.workers} thread(s), max_bounces {b} (every bounce type {b}: Cycles' 0 is direct light), "
            "clamps off (sample_clamp_direct/indirect 0), filter glossy 0, caustics on, no denoising, no adaptive "
            "sampling, light threshold 0, fixed seed, light tree on, Gaussian pixel filter width "
            f"{cycles_export.FILTER_WIDTH:g} px (sigma {cycles_export.SCENESEM_GAUSSIAN_SIGMA:g} px, scenesem's); "
            "Principled BSDF (glass: transmission 1, roughness 0, the material's IOR), the sun as a delta sun, the "
            "sphere light as a point light of that radius (soft falloff off); a 1-spp Cycles render took "
            f"{min(cycles_warmup):.2f}-{max(cycles_warmup):.2f} s (the most its sync and BVH build can add).")
    return {keys[name]: (ref, ref_seconds[name], name in cached) for name, ref in reference.items()}, llvm_ok


#: The equal-time table's row of scenesem with manifold NEE (``RenderConfig.manifold_nee``; the splat filter).
MANIFOLD = ("scenesem", "gaussian-splat, --manifold-nee")


def _equal_time(ctx: Context, sec: SectionResult, pf: PeerFrame, pool, mitsuba_export, known: dict,
                llvm_ok: bool, store: ReferenceStore, references) -> None:
    """Each renderer and pixel filter at the spp that fits each time budget, against its own reference.

    scenesem with ``box``, ``gaussian`` and ``gaussian-splat`` (and the splat with ``--manifold-nee``, against the
    splat's reference: the same image), Mitsuba scalar_rgb with ``box`` and ``gaussian``
    (and llvm_ad_rgb ``gaussian`` when it renders): samples/s measured at a calibration spp, then ``spp =
    budget * rate / pixels`` rendered and its actual time reported; the references ``known`` from
    :func:`_equal_error` are reused, the others rendered here (two halves, other seeds).
    """
    p = ctx.plan
    bw, bh = p.beauty_resolution
    frame, cam, t = pf.frame, pf.camera, pf.time
    half = max(2, p.reference_spp // 2)
    depth = p.trade_depth
    calib_spp = 2 if ctx.cfg.quick else 16
    folder = ctx.dir(f"peers/{pf.name}/mitsuba")
    version = mitsuba_export.mi.__version__

    def scenesem(pixel_filter: str, manifold_nee: bool = False):
        def render(spp: int, seed: int):
            rc = RenderConfig(spp=spp, max_depth=depth, seed=seed, frame_index=int(round(t * 1000)),
                              workers=p.workers, aovs=frozenset({"beauty"}), filter=pixel_filter,
                              manifold_nee=manifold_nee)
            r = render_frame(frame, cam, rc, pool=pool)
            return r.beauty[..., :3].astype(np.float64), r.stats.seconds
        return render

    def mitsuba(variant: str, rfilter: str):
        def render(spp: int, seed: int):
            run_ = mitsuba_export.render_mitsuba(frame, cam, (spp,), depth, seed, folder, sec.notes, variant=variant,
                                                 rfilter=rfilter)[0]
            return run_["image"][..., :3], run_["seconds"]
        return render

    renderers = {("scenesem", f): scenesem(f) for f in ("box", "gaussian", "gaussian-splat")}
    # manifold NEE (--manifold-nee): the same image as the splat's (unbiased), so the splat's reference
    renderers[MANIFOLD] = scenesem("gaussian-splat", manifold_nee=True)
    for f in ("box", "gaussian"):
        renderers[(mitsuba_export.VARIANT, f)] = mitsuba(mitsuba_export.VARIANT, f)
    if llvm_ok:
        renderers[(mitsuba_export.LLVM_VARIANT, "gaussian")] = mitsuba(mitsuba_export.LLVM_VARIANT, "gaussian")

    def label(key) -> str:
        return (f"scenesem ({p.workers} worker(s))" if key[0] == "scenesem" else f"Mitsuba {version} {key[0]}")

    load_start = os.getloadavg()
    for render in renderers.values():  # warm-up
        render(WARMUP_SPP, 0)
    todo = {k: r for k, r in renderers.items() if k not in known and k != MANIFOLD}
    reference, ref_seconds, cached = references(todo, lambda k: k)
    for k, (ref, secs, was_cached) in known.items():  # the ones _equal_error has
        if k in renderers:
            reference[k], ref_seconds[k] = ref, secs
            if was_cached:
                cached.add(k)
    reference[MANIFOLD] = reference[("scenesem", "gaussian-splat")]
    bright = np.zeros((bh, bw), dtype=bool)
    for ref in reference.values():  # the visible bulb, as any renderer and filter sees it
        bright |= bright_mask(ref)
    keep = ~bright
    # samples per second at the calibration spp, interleaved
    rate = {}
    for key, render in renderers.items():
        _, secs = render(calib_spp, ctx.cfg.seed + 3003)
        rate[key] = bw * bh * calib_spp / secs
        ctx.record("peers", pf.variant(f"{label(key)} {key[1]} calibration"), "samples_per_second", rate[key],
                   "samples/s")
    budgets = p.peer_budgets
    runs: dict = {k: [] for k in renderers}
    for budget in budgets:  # each budget, every renderer in turn
        for key, render in renderers.items():
            spp = max(1, int(round(budget * rate[key] / (bw * bh))))
            img, secs = render(spp, ctx.cfg.seed)
            rel = rel_rmse(img, reference[key], keep)
            runs[key].append((spp, secs, rel, rel * np.sqrt(secs / budget), rmse_tonemapped(img, reference[key])))
            name = pf.variant(f"{label(key)} {key[1]} budget={budget:g}s")
            ctx.record("peers", name, "spp", spp, "")
            ctx.record("peers", name, "seconds", secs, "s")
            ctx.record("peers", name, "rel_rmse", rel, "")
            ctx.record("peers", name, "rel_rmse_at_budget", runs[key][-1][3], "")
            ctx.record("peers", name, "rmse_tonemapped", runs[key][-1][4], "")
    load_end = os.getloadavg()
    table = Table(
        f"Equal time: {pf.title} at {bw}×{bh}, max depth {depth}, beauty only, each renderer and pixel "
        f"filter at the spp its calibration rate fits in each budget; against its own {2 * half}-spp reference",
        ["renderer", "pixel filter", f"M samples/s @{calib_spp}",
         *(c for b in budgets for c in (f"spp in {b:g} s", "seconds", "rel. RMSE", f"rel. RMSE at {b:g} s",
                                        "tonemapped RMSE"))],
    )
    for key, rs in runs.items():  # one row per renderer and filter
        table.rows.append([label(key), key[1], f"{rate[key] / 1e6:.2f}",
                           *(c for spp, secs, rel, at, tm in rs
                             for c in (str(spp), f"{secs:.1f}", f"{rel:.4f}", f"{at:.4f}", f"{tm:.4f}"))])
    ours, theirs = ("scenesem", "gaussian-splat"), (mitsuba_export.VARIANT, "gaussian")
    verdicts, lowest = [], []
    for i, budget in enumerate(budgets):  # scenesem's splat filter vs Mitsuba's default filter
        ratio = runs[ours][i][3] / runs[theirs][i][3]
        box_ratio = runs[("scenesem", "box")][i][3] / runs[(mitsuba_export.VARIANT, "box")][i][3]
        ctx.record("peers", pf.variant("equal time"), f"rel_rmse_ratio_splat_vs_mitsuba_gaussian_{budget:g}s", ratio,
                   "")
        ctx.record("peers", pf.variant("equal time"), f"rel_rmse_ratio_box_vs_mitsuba_box_{budget:g}s", box_ratio, "")
        verdicts.append(f"{budget:g} s: {ratio:.2f} ({'no worse' if ratio <= 1.0 else 'worse'}; box vs box "
                        f"{box_ratio:.2f})")
        # the measure: scenesem's best filter against the best of every other renderer and filter
        best_ours = min((k for k in runs if k[0] == "scenesem"), key=lambda k: runs[k][i][3])
        best_theirs = min((k for k in runs if k[0] != "scenesem"), key=lambda k: runs[k][i][3])
        best = runs[best_ours][i][3] / runs[best_theirs][i][3]
        ctx.record("peers", pf.variant("equal time"), f"rel_rmse_ratio_best_vs_best_peer_{budget:g}s", best, "")
        lowest.append(f"{budget:g} s: scenesem {best_ours[1]} {runs[best_ours][i][3]:.3f} vs {label(best_theirs)} "
                      f"{best_theirs[1]} {runs[best_theirs][i][3]:.3f} = {best:.2f}")
    table.notes += [
        "Lowest rel. RMSE at the budget, scenesem's best filter against the best other renderer and filter: "
        + "; ".join(lowest) + ".",
        "scenesem gaussian-splat vs Mitsuba scalar_rgb gaussian (the same filter), rel. RMSE at the budget, ratio: "
        + "; ".join(verdicts) + ".",
        "rel. RMSE as in the table above (bulb masked: "
        f"{100 * bright.mean():.1f}% of the pixels, from every reference here); 'rel. RMSE at B s' scales the "
        "measured error to the budget with the Monte Carlo rate (× sqrt(seconds / B)), so that a render that "
        "overran or finished early is compared fairly. Each filter converges to its own image (a Gaussian blurs), "
        "so each renderer and filter has its own reference.",
        "Calibration: one render each at the calibration spp after a warm-up; then the budgets, every renderer "
        "in turn. Reference seconds: " + ", ".join(f"{label(k)} {k[1]} {s:.0f} s" for k, s in ref_seconds.items())
        + ". " + _cache_note(cached, len(reference), lambda k: f"{label(k)} {k[1]}", store),
        f"Load average (1/5/15 min) at start {tuple(round(x, 2) for x in load_start)}, at end "
        f"{tuple(round(x, 2) for x in load_end)}.",
    ]
    sec.tables.append(table)


def _units_check(ctx: Context, sec: SectionResult, frame, t: float, pool, mitsuba_export, cycles=None) -> None:
    """Lambert instead of the glossy lobes, direct light only: the images' means must agree."""
    p = ctx.plan
    rw, rh = p.render_resolution
    cam = ctx.stage().camera(ctx.camera_path(), t, rw, rh)
    lam = lambert_frame(frame)
    check_spp = 16 if ctx.cfg.quick else 64
    rc = RenderConfig(spp=check_spp, max_depth=1, seed=ctx.cfg.seed, frame_index=int(round(t * 1000)),
                      workers=p.workers, aovs=frozenset({"beauty"}), filter="gaussian")
    ours_lam = float(np.mean(render_frame(lam, cam, rc, pool=pool).beauty[..., :3]))
    if cycles is not None:
        cy_lam = float(np.mean(cycles_export.render_cycles(lam, cam, (check_spp,), 1, ctx.cfg.seed, ctx.dir(
            "peers/cycles-lambert"), sec.notes, cycles[0], lambert=True, threads=p.workers)[0]["image"]))
        ctx.record("peers", "lambert depth=1", "cycles_mean", cy_lam, "")
        sec.notes.append(f"Units check, Cycles ({rw}×{rh}, the same Lambert frame, max_bounces 0, {check_spp} spp): "
                         f"mean pixel value scenesem {ours_lam:.4g} vs Cycles {cy_lam:.4g} (ratio "
                         f"{ours_lam / cy_lam:.4f}).")
    if mitsuba_export is None:
        return
    mi_runs = mitsuba_export.render_mitsuba(lam, cam, (check_spp,), 1, ctx.cfg.seed, ctx.dir("peers/mitsuba"),
                                            sec.notes, lambert=True)
    mi_lam = float(np.mean(mi_runs[0]["image"][..., :3]))
    ctx.record("peers", "lambert depth=1", "scenesem_mean", ours_lam, "")
    ctx.record("peers", "lambert depth=1", "mitsuba_mean", mi_lam, "")
    ctx.record("peers", "lambert depth=1", "ratio", ours_lam / mi_lam if mi_lam else None, "")
    sec.notes += [
        f"Units check ({rw}×{rh}, opaque materials made Lambert, glass kept, max depth 1, {check_spp} spp): mean "
        f"pixel value scenesem {ours_lam:.4g} vs Mitsuba {mi_lam:.4g} (ratio {ours_lam / mi_lam:.4f}): camera, "
        "geometry and light units agree when the BSDFs do.",
        "Mitsuba gets `principled` for scenesem's diffuse + GGX lobes (Disney diffuse differs, most at grazing "
        "angles), `dielectric` for glass, and an occluding sphere for the sphere light; each renderer is "
        "therefore measured against its own reference.",
    ]
