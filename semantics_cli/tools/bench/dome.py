"""Section ``dome``: the speed cost of an HDRI dome, and what sampling it by luminance buys.

The bench frame (its geometry and materials) is lit by one light in three
ways, in one pool of workers and alternated round by round so the machine's
load falls on each alike:

* ``constant dome``: a constant dome (the baseline);
* ``hdri dome``: the bundled ``dome`` example's sky (:func:`semantics_cli.usd.example_dome.sun_sky`,
  512 x 256, a sun of 1 degree radius bringing most of the light), sampled by luminance (the default);
* ``hdri dome, uniform``: the same sky sampled uniformly over the sphere.

(a) Throughput: camera samples per second at the render section's resolution
and spp, max depth 8, the median of the rounds, and the HDRI's ratio to the
constant dome. (b) Quality at equal samples, on the bundled ``dome`` example
(built into the work folder: the same sky, opaque and glass spheres on a
floor) at the trade resolution and max depth 1 (direct light: the dome's
sampling is all that differs; deeper paths add caustics through glass that
only BSDF sampling finds, whichever the dome's sampling), a few spp by
luminance and uniformly against a converged reference (two halves with other
seeds, luminance sampling): relative linear RMSE over every pixel and over the
diffuse objects' (floor, red ball, box: the glass and gold spheres show the
sun itself, a tiny bright image either sampling aliases alike at low spp),
tonemapped RMSE and the brightest pixel over the reference's.
"""

from __future__ import annotations

import dataclasses
import statistics

import numpy as np

from semantics_cli.model.environment import EnvironmentImage
from semantics_cli.model.scene import Light
from semantics_cli.pipeline.render import shaded_frame
from semantics_cli.render import RenderConfig, RenderPool, render_frame
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.render import rmse_tonemapped
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, mega
from semantics_cli.usd.example_dome import SKY_SIZE, build_dome, sun_sky
from semantics_cli.usd.stage import StageScene

TITLE = "Dome: samples/s under a constant vs an HDRI dome; luminance vs uniform sampling of the HDRI (issue 20 §6)"
#: Throughput rounds (each renders every variant once, in turn).
ROUNDS = 3
QUALITY_SPPS = (4, 16)


def lights(world_from_dome: np.ndarray) -> dict[str, tuple[Light, str]]:
    """The variants: (the one light, its dome sampling) by name."""
    sky = EnvironmentImage("bench:sun_sky", "sun_sky (generated)", sun_sky(*SKY_SIZE))
    constant = Light("/BenchDome", "dome", world_from_dome, (0.35, 0.38, 0.45))
    hdri = Light("/BenchDome", "dome", world_from_dome, (1.0, 1.0, 1.0), texture=sky)
    return {"constant dome": (constant, "luminance"), "hdri dome": (hdri, "luminance"),
            "hdri dome, uniform": (hdri, "uniform")}


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure (a) throughput and (b) equal-spp quality into ``sec`` (see the module docstring)."""
    p = ctx.plan
    st = ctx.stage()
    t = ctx.render_time()
    base, _ = shaded_frame(st, t)
    turn = np.eye(4)
    if st.up_axis == "Z":  # the sky's pole on the stage's up axis (the Z-pole offset of a DomeLight_1)
        turn[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
    variants = lights(turn)
    frames = {name: (dataclasses.replace(base, lights=(light,)), sampling)
              for name, (light, sampling) in variants.items()}
    pool = RenderPool(p.workers) if p.workers > 1 else None
    try:
        _throughput(ctx, sec, frames, t, pool)
        _quality(ctx, sec, pool)
    finally:
        if pool is not None:
            pool.close()


def _throughput(ctx: Context, sec: SectionResult, frames: dict, t: float, pool) -> None:
    p = ctx.plan
    bw, bh = p.beauty_resolution
    cam = ctx.stage().camera(ctx.camera_path(), t, bw, bh)
    rates: dict[str, list[float]] = {name: [] for name in frames}
    rounds = 1 if ctx.cfg.quick else ROUNDS
    for _ in range(rounds + 1):  # the first round warms the workers (compiled kernels, the sky's tables) up
        for name, (frame, sampling) in frames.items():  # loop over the variants, in turn
            rc = RenderConfig(spp=p.beauty_spp, max_depth=p.trade_depth, seed=ctx.cfg.seed, workers=p.workers,
                              aovs=frozenset({"beauty"}), filter="gaussian", dome_sampling=sampling)
            rates[name].append(render_frame(frame, cam, rc, pool=pool).stats.samples_per_second)
    table = Table(f"(a) Camera samples/s at {bw}×{bh}, {p.beauty_spp} spp, max depth {p.trade_depth}, "
                  f"{p.workers} worker(s) (median of {rounds} round(s), variants alternated)",
                  ["light", "M samples/s", "rounds", "vs constant dome"])
    base = statistics.median(rates["constant dome"][1:] or rates["constant dome"])
    for name, values in rates.items():  # loop over the variants
        timed = values[1:] or values
        med = statistics.median(timed)
        ctx.record("dome", name, "samples_per_second", med, "samples/s")
        ctx.record("dome", name, "ratio_to_constant", med / base if base > 0 else None, "")
        table.rows.append([name, mega(med).replace(" M", ""), " / ".join(f"{v / 1e6:.2f}" for v in timed),
                           f"{med / base:.2f}×" if base > 0 else "—"])
    table.notes.append("The same frame, materials and pool for every variant; only the light differs: a constant "
                       "dome, or the bundled example's 512×256 sun-and-sky HDRI (texture lookups on escaped rays, "
                       "its luminance distribution sampled for next-event estimation).")
    sec.tables.append(table)


def _quality(ctx: Context, sec: SectionResult, pool) -> None:
    p = ctx.plan
    rw, rh = p.render_resolution
    folder = ctx.work / "dome"
    folder.mkdir(parents=True, exist_ok=True)
    build_dome(folder / "dome.usda")
    st = StageScene.open(folder / "dome.usda")
    frame, _ = shaded_frame(st, 1.0)
    cam = st.camera("/World/Camera", 1.0, rw, rh)
    depth = 1

    def render(spp: int, seed: int, sampling: str, ids: bool = False):
        rc = RenderConfig(spp=spp, max_depth=depth, seed=seed, workers=p.workers, filter="gaussian",
                          aovs=frozenset({"beauty", "object_id"} if ids else {"beauty"}), dome_sampling=sampling)
        r = render_frame(frame, cam, rc, pool=pool)
        return (r.beauty[..., :3].astype(np.float64), r.object_id) if ids else r.beauty[..., :3].astype(np.float64)

    ref_spp = max(2, min(p.reference_spp, 16 if ctx.cfg.quick else 512))
    half = ref_spp // 2
    ref_a, object_id = render(half, ctx.cfg.seed + 1001, "luminance", ids=True)
    reference = 0.5 * (ref_a + render(half, ctx.cfg.seed + 2002, "luminance"))
    mats = [frame.materials[i] if i >= 0 else None for i in frame.material_index]
    diffuse_objects = np.array([m is not None and m.opacity >= 1.0 and m.metallic == 0.0 for m in mats] + [False])
    diffuse = diffuse_objects[object_id]  # pixel-centre ids; -1 (sky) takes the appended False

    def rel_rmse(img: np.ndarray, where: np.ndarray) -> float:
        level = float(reference[where].mean()) if where.any() else 0.0
        return float(np.sqrt(np.mean((img[where] - reference[where]) ** 2))) / level if level > 0 else float("nan")

    table = Table(f"(b) The dome example at equal samples, {rw}×{rh}, max depth {depth} (direct light), against a "
                  f"{2 * half}-spp reference (luminance sampling)",
                  ["sampling", "spp", "relative RMSE", "relative RMSE, diffuse objects", "RMSE tonemapped",
                   "brightest pixel / reference's"])
    everywhere = np.ones(object_id.shape, dtype=bool)
    for spp in ((4,) if ctx.cfg.quick else QUALITY_SPPS):  # loop over sample counts
        for sampling in ("luminance", "uniform"):  # loop over the two strategies
            img = render(spp, ctx.cfg.seed, sampling)
            rel, rel_d = rel_rmse(img, everywhere), rel_rmse(img, diffuse)
            tm = rmse_tonemapped(img, reference)
            peak = float(img.max() / max(reference.max(), 1e-30))
            variant = f"{sampling} spp={spp}"
            for key, value in (("relative_rmse", rel), ("relative_rmse_diffuse", rel_d), ("rmse_tonemapped", tm),
                               ("peak_over_reference", peak)):
                ctx.record("dome", variant, key, value, "")
            table.rows.append([sampling, str(spp), fmt(rel), fmt(rel_d), fmt(tm), fmt(peak)])
    table.notes.append("Uniform sphere sampling finds the sun (0.01 % of the sphere, most of the light) in one light "
                       "sample of thousands: its error is the sun's fireflies; luminance sampling sends most light "
                       "samples to it. Both are unbiased; the sampling is chosen by RenderConfig.dome_sampling "
                       "(luminance unless a test or this bench asks otherwise).")
    sec.tables.append(table)
