"""Section ``peers`` (optional): Mitsuba 3 on the same frame at the same spp.

Run only when asked (``peers=True`` / ``scenesem bench --peers``), else
recorded as skipped. Mitsuba renders when ``mitsuba`` is importable (the frame
exported by :mod:`.mitsuba_export`, materials and lights mapped, a Lambert
units check); Blender's ``bpy`` is only detected (its USD importer makes glass
cut-out). The error is measured against the render section's reference when
that section ran at the same size and time.
"""

from __future__ import annotations

import copy
import importlib.util
from dataclasses import replace

import numpy as np

from semantics_cli.model.frames import frame_label
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import RenderConfig, RenderPool, render_frame
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.render import rmse_tonemapped
from semantics_cli.tools.bench.report import SectionResult, Table, fmt

TITLE = "Peers on the same frame (optional)"


def _peer_modules() -> list[str]:
    return [m for m in ("mitsuba", "bpy") if importlib.util.find_spec(m) is not None]


def lambert_frame(frame: FrameScene) -> FrameScene:
    """A shallow copy of ``frame`` whose opaque materials are plain Lambert (glass kept)."""
    out = copy.copy(frame)
    out.materials = tuple(m if m.is_dielectric else replace(m, use_specular_workflow=True, specular_color=(0.0, 0.0, 0.0))
                          for m in frame.materials)
    return out


def run(ctx: Context, sec: SectionResult) -> None:
    """Compare with the peers found into ``sec`` (see the module docstring)."""
    if not ctx.cfg.peers:
        sec.status = "skipped"
        sec.notes.append("not requested (pass peers=True / `scenesem bench --peers`)")
        return
    found = _peer_modules()
    table = Table("Peers found", ["renderer", "status"])
    for m in ("mitsuba", "bpy"):
        status = "not installed"
        if m in found:
            status = "importable: compared below" if m == "mitsuba" else (
                "importable, not compared: Blender's USD importer turns opacity into cut-out alpha, so it would "
                "not render the same glass")
        table.rows.append([m, status])
        ctx.record("peers", m, "installed", m in found, "")
    sec.tables.append(table)
    if "mitsuba" not in found:
        sec.notes.append("mitsuba is not installed: no side-by-side render here. The render section's reference "
                         "numbers were measured earlier on this machine (peers.md).")
        return
    # mitsuba is not a dependency of scenesem: its exporter (which imports it) is imported once it is found
    from semantics_cli.tools.bench import mitsuba_export

    p = ctx.plan
    t, frame, cam = ctx.render_scene(p.render_resolution)
    rw, rh = p.render_resolution
    spps = (4,) if ctx.cfg.quick else (16, 64)
    depth = p.trade_depth
    pool = RenderPool(p.workers) if p.workers > 1 else None

    def ours(fr, spp: int, seed: int, max_depth: int = depth):
        rc = RenderConfig(spp=spp, max_depth=max_depth, seed=seed, frame_index=int(round(t * 1000)),
                          workers=p.workers, aovs=frozenset({"beauty"}), filter="gaussian")
        return render_frame(fr, cam, rc, pool=pool)

    try:
        ref = ctx.reference
        if ref is not None and ref["size"] == (rw, rh) and ref["time"] == t:
            reference, ref_what = ref["image"], f"the render section's {ref['spp']}-spp, depth {ref['depth']} reference"
        else:
            ref_spp = 16 if ctx.cfg.quick else max(64, p.reference_spp // 4)
            reference = ours(frame, ref_spp, ctx.cfg.seed + 3003, p.reference_depth).beauty.astype(np.float64)
            ref_what = f"a {ref_spp}-spp, depth {p.reference_depth} scenesem image"
        ours(frame, 1, ctx.cfg.seed, 1)  # warm: the pool's workers build their accelerators here
        cmp = Table(
            f"Same frame {frame_label(t)}, {rw}×{rh}, max depth {depth}; RMSE of tonemapped x/(1+x) against {ref_what} "
            "(baseline: scenesem)",
            ["renderer", "spp", "seconds", "M samples/s", "RMSE tonemapped", "mean pixel value"],
        )
        for spp in spps:  # loop over sample counts
            r = ours(frame, spp, ctx.cfg.seed)
            e = rmse_tonemapped(r.beauty, reference)
            cmp.rows.append([f"scenesem ({p.workers} worker(s))", str(spp), fmt(r.stats.seconds),
                             f"{r.stats.samples_per_second / 1e6:.2f}", f"{e:.4g}", fmt(float(np.mean(r.beauty[..., :3])))])
            ctx.record("peers", f"scenesem spp={spp}", "seconds", r.stats.seconds, "s")
            ctx.record("peers", f"scenesem spp={spp}", "rmse_tonemapped", e, "")
        for mi_run in mitsuba_export.render_mitsuba(frame, cam, spps, depth, ctx.cfg.seed, ctx.dir("peers/mitsuba"),
                                                 sec.notes):
            e = rmse_tonemapped(mi_run["image"], reference)
            sps = rw * rh * mi_run["spp"] / mi_run["seconds"]
            cmp.rows.append([mi_run["renderer"], str(mi_run["spp"]), fmt(mi_run["seconds"]), f"{sps / 1e6:.2f}", f"{e:.4g}",
                             fmt(float(np.mean(mi_run["image"][..., :3])))])
            ctx.record("peers", f"mitsuba spp={mi_run['spp']}", "seconds", mi_run["seconds"], "s")
            ctx.record("peers", f"mitsuba spp={mi_run['spp']}", "rmse_tonemapped", e, "")
        # the units check: Lambert instead of the glossy lobes, direct light only -> the images must agree
        lam = lambert_frame(frame)
        check_spp = 16 if ctx.cfg.quick else 64
        ours_lam = float(np.mean(ours(lam, check_spp, ctx.cfg.seed, max_depth=1).beauty[..., :3]))
        mi_runs = mitsuba_export.render_mitsuba(lam, cam, (check_spp,), 1, ctx.cfg.seed, ctx.dir("peers/mitsuba"),
                                                sec.notes, lambert=True)
        mi_lam = float(np.mean(mi_runs[0]["image"][..., :3]))
        ctx.record("peers", "lambert depth=1", "scenesem_mean", ours_lam, "")
        ctx.record("peers", "lambert depth=1", "mitsuba_mean", mi_lam, "")
        ctx.record("peers", "lambert depth=1", "ratio", ours_lam / mi_lam if mi_lam else None, "")
        cmp.notes += [
            f"Units check (opaque materials made Lambert, glass kept, max depth 1, {check_spp} spp): mean pixel "
            f"value scenesem {ours_lam:.4g} vs Mitsuba {mi_lam:.4g} (ratio {ours_lam / mi_lam:.4f}): camera, "
            "geometry and light units agree when the BSDFs do.",
            "Mitsuba gets `principled` for scenesem's diffuse + GGX lobes (Disney diffuse differs, most at grazing "
            "angles), `dielectric` for glass, and an occluding sphere for the sphere light; so its RMSE against "
            "scenesem's reference includes model differences and levels off.",
            "Mitsuba runs its scalar_rgb variant on its own thread pool (every core).",
        ]
        sec.tables.append(cmp)
    finally:
        if pool is not None:
            pool.close()

