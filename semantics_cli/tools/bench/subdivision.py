"""Section ``subdivision``: what refining subdivision surfaces to the limit costs per frame.

Two tables, measured in the same run:

* the bench's scene (the bundled Table has no subdivision mesh): the stage's
  frame read with subdivision at its default (automatic levels) against
  ``--subdivision-level 0``, interleaved — a scene without subdivision meshes
  must read at the same speed;
* the bundled subdivision example (``scenesem example subdiv``: an animated
  torus, a creased box, an open sheet) at the bench's resolution: per frame the
  levels chosen, the triangles, the refinement time (``StageScene.subdivision_seconds``:
  the first frame builds the stencils, later frames only re-evaluate the
  animated points) and the whole frame read; then every fixed level 1..5 and
  the cage. The same seconds are in ``run.json`` (``frames[].subdivision_seconds``,
  ``timings.subdivision_seconds``).
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np

from semantics_cli.model.subdiv.levels import SubdivisionOptions
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt
from semantics_cli.usd.example_subdiv import build_subdiv
from semantics_cli.usd.stage import StageScene

TITLE = "Subdivision surfaces: refinement time per frame (issue 21 §2, §4)"


def _camera(stage: StageScene, width: int, height: int, t: float):
    cams = stage.cameras()
    return stage.camera(cams[0], t, width, height) if cams else None


def _plain_scene(ctx: Context, sec: SectionResult, repeats: int) -> None:
    """The bench's scene read with automatic subdivision and with the cage, alternately (same run)."""
    w, h = ctx.plan.resolution
    scene = Path(ctx.cfg.scene)
    t = ctx.render_time()
    seconds = {"auto": [], "cage": []}
    for _ in range(repeats):  # interleaved rounds
        for name, options in (("auto", SubdivisionOptions()), ("cage", SubdivisionOptions(level=0))):
            stage = StageScene.open(scene, subdivision=options)
            cam = _camera(stage, w, h, t)
            t0 = _time.perf_counter()
            for k in range(3):  # the first frame builds the static block, then two more
                stage.frame(t + k, camera=cam)
            seconds[name].append((_time.perf_counter() - t0) / 3)
    auto, cage = float(np.median(seconds["auto"])), float(np.median(seconds["cage"]))
    n_sub = len(StageScene.open(scene).subdivision_prims)
    table = Table(f"{scene.name}: stage frame read per frame, automatic subdivision vs --subdivision-level 0 "
                  f"({repeats} interleaved rounds of 3 frames, medians)", ["variant", "s / frame", "vs cage"])
    table.rows.append(["automatic levels (default)", fmt(auto), f"{auto / cage:.2f}×" if cage else "—"])
    table.rows.append(["--subdivision-level 0 (baseline)", fmt(cage), "1×"])
    table.notes.append(f"{n_sub} subdivision mesh(es) in the scene" + ("" if n_sub else
                       ": the subdivision code does nothing but look for them"))
    ctx.record("subdivision", "plain_auto", "frame_seconds", auto, "s")
    ctx.record("subdivision", "plain_cage", "frame_seconds", cage, "s")
    sec.tables.append(table)


def _example(ctx: Context, sec: SectionResult) -> None:
    w, h = ctx.plan.resolution
    path = ctx.dir("subdivision") / "subdiv.usda"
    build_subdiv(path)
    table = Table(f"Subdivision example at {w}×{h}: per frame (levels Ring/Box/Sheet; refinement is part of the "
                  f"frame read)", ["variant", "frame", "levels", "triangles", "refinement s", "frame read s"])
    variants = [("auto", SubdivisionOptions())] + [(f"level {n}", SubdivisionOptions(level=n)) for n in range(1, 6)]
    variants.append(("cage (level 0)", SubdivisionOptions(level=0)))
    for name, options in variants:  # a handful of variants
        stage = StageScene.open(path, subdivision=options)
        for t in (1.0, 2.0, 3.0):  # the example's frames
            cam = _camera(stage, w, h, t)
            t0 = _time.perf_counter()
            fs = stage.frame(t, camera=cam)
            read = _time.perf_counter() - t0
            levels = "/".join(str(fs.subdivision_levels.get(p, 0)) for p in stage.subdivision_prims)
            table.rows.append([name, f"{t:g}", levels, fmt(int(fs.triangles.shape[0])), fmt(stage.subdivision_seconds),
                               fmt(read)])
            ctx.record("subdivision", f"{name} frame {t:g}", "refinement_seconds", stage.subdivision_seconds, "s")
            ctx.record("subdivision", f"{name} frame {t:g}", "frame_seconds", read, "s")
            ctx.record("subdivision", f"{name} frame {t:g}", "triangles", int(fs.triangles.shape[0]), "")
    table.notes.append("Frame 1 builds every prim's stencils (topology refined once); frames 2 and 3 re-evaluate "
                       "only the animated Ring's points (the Box and Sheet are static: their refined triangles "
                       "are reused).")
    sec.tables.append(table)


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure into ``sec`` (see the module docstring)."""
    _plain_scene(ctx, sec, repeats=2 if ctx.cfg.quick else 5)
    _example(ctx, sec)
