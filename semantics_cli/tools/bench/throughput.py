"""The render section's throughput measurement: (a) raw Embree, (b) the mask pass, (c) path tracing.

:func:`run_render_bench` measures, on one frame:

(a) ``raw_embree``: Embree closest-hit rays/s on the frame's 1920x1080 pixel-centre
    camera rays, already float32 (n, 3) rows: nothing but ``EmbreeScene.run``
    (primitive ids only) on the one scene of the whole frame that the pixel-centre
    pass traces, its build not timed; one thread, and two threads over halves of
    the batch.
(b) ``mask_pass``: the object-id / mask AOV pass alone (one pixel-centre ray per
    pixel through ``render_frame``, camera rays and result handling included) in
    rays/s, and its ratio to (a) on the same number of workers: every ray traced
    through the whole frame's scene (rays prepared once, every object taken as
    moving), with the rays generated every frame (a moving camera), and a still
    camera's next frame (the static triangles' hits kept: only the moving ones traced).
(c) ``beauty``: path tracing at 640x360, ``max_depth`` 8, in camera samples/s
    with the time breakdown (intersection / shading / overhead, rays per
    sample), for 1 worker and for ``workers`` processes and threads.

Peak RSS of this process and of its worker processes is included
(``resource.getrusage``). It returns a plain dict; :func:`measure` records it
(variant ``render_bench``) and prints the tables (a)/(b) and (c), beside the
peers' numbers measured earlier on this machine (:data:`PEER_REFERENCE`).
The samples/depth trade (d) is the render section's own (:mod:`.render`).
"""

from __future__ import annotations

import dataclasses
import resource
import threading
import time

import numpy as np

from semantics_cli.model.camera import Camera, conform_aperture
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import accel
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.render.config import RenderConfig
from semantics_cli.render.integrator import render_frame
from semantics_cli.render.parallel import RenderPool
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, mega, met, one_line

#: Numbers measured earlier on this machine (../shared/notes/peers.md); never re-measured by the bench.
PEER_REFERENCE = (
    # (renderer, variant, seconds at 16 / 64 / 256 spp or None, samples/s text)
    ("Blender 5.0.1 Cycles CPU, 2 threads", "path", (5.37, 21.26, 84.02), "0.69–0.70 M samples/s"),
    ("Mitsuba 3.9.1 scalar_rgb", "path", (6.98, 27.41, 103.67), "0.53–0.57 M samples/s"),
    ("Mitsuba 3.9.1 scalar_rgb", "aov + path", (11.58, 48.79, 208.25), "0.28–0.32 M samples/s"),
    ("Mitsuba 3.9.1 llvm_ad_rgb", "path", (2.25, 6.46, 29.86), "1.6–2.3 M samples/s"),
    ("Mitsuba 3.9.1 llvm_ad_rgb", "aov + path", (5.14, 17.41, 71.62), "0.72–0.85 M samples/s"),
    ("embreex 4.4, 2 threads", "closest hit / occlusion only", None, "9–10.6 / 16–19 M rays/s"),
)
PEER_SOURCE = "../shared/notes/peers.md: a 9,992-triangle table, frame 30, 640×360, measured earlier on this machine"


# ------------------------------------------------------------------ measurement
def _resized(camera: Camera, width: int, height: int) -> Camera:
    ha, va = conform_aperture(camera.horizontal_aperture, camera.vertical_aperture, width, height, "expand")
    return dataclasses.replace(camera, width=width, height=height, horizontal_aperture=ha, vertical_aperture=va)


def best_seconds(fn, repeats: int) -> float:
    """The fastest of ``repeats`` calls of ``fn()``, in wall seconds."""
    best = np.inf
    for _ in range(repeats):  # loop over repeats
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _raw_embree(frame: FrameScene, camera: Camera, repeats: int) -> dict:
    embree = accel.accel_embree  # the Embree adapter module (only called when accel.has_embree)
    acc = embree.Accelerator(frame)
    n = camera.width * camera.height
    rays = generate_camera_rays(camera, np.arange(n), np.array([0.5, 0.5]))
    o = embree._rows(rays.origins)
    d = embree._rows(rays.directions)
    acc.raw_closest_prims(o[:1], d[:1])  # build the frame's one scene outside the timing
    one = best_seconds(lambda: acc.raw_closest_prims(o, d), repeats)
    half = n // 2

    def two_threads() -> None:
        parts = [(o[:half], d[:half]), (o[half:], d[half:])]
        threads = [threading.Thread(target=acc.raw_closest_prims, args=p) for p in parts]
        for th in threads:
            th.start()
        for th in threads:
            th.join()

    two = best_seconds(two_threads, repeats)
    hits = acc.raw_closest_prims(o, d) >= 0
    return {
        "rays": n,
        "hit_fraction": float(np.mean(hits)),
        "rays_per_second_1_thread": n / one,
        "rays_per_second_2_threads": n / two,
    }


def _stats(result) -> dict:
    s = result.stats
    rays = s.closest_rays + s.shadow_rays
    return {
        "seconds": s.seconds,
        "samples_per_second": s.samples_per_second,
        "intersect_seconds": s.intersect_seconds,
        "shading_seconds": s.shading_seconds,
        "overhead_seconds": s.overhead_seconds,
        "closest_rays_per_sample": s.closest_rays / max(s.samples, 1),
        "shadow_rays_per_sample": s.shadow_rays / max(s.samples, 1),
        "rays_per_second": rays / s.seconds if s.seconds > 0 else 0.0,
        "workers": s.workers,
    }


def run_render_bench(
    frame: FrameScene,
    camera: Camera,
    workers: int = 2,
    beauty_spp: int = 16,
    beauty_size: tuple[int, int] = (640, 360),
    raw_size: tuple[int, int] = (1920, 1080),
    repeats: int = 3,
    quick: bool = False,
) -> dict:
    """Benchmark the renderer on one frame (see the module docstring).

    Parameters
    ----------
    frame : FrameScene
        With materials and lights filled in.
    camera : Camera
        Resized (aperture re-conformed, "expand") to each benchmark resolution.
    workers : int
        Worker processes for the parallel measurements.
    beauty_spp : int
        Samples per pixel of the throughput measurement (c).
    beauty_size, raw_size : (int, int)
        Resolutions of (c) and of (a, b).
    repeats : int
        Best-of count for (a) and (b).
    quick : bool
        One repeat and at most 4 spp for (c).

    Returns
    -------
    dict
        ``raw_embree`` (when Embree is there), ``mask_pass``, ``beauty``, ``peak_rss_mib``,
        ``triangles``, ``objects``.
    """
    if quick:
        repeats, beauty_spp = 1, min(beauty_spp, 4)
    out: dict = {"triangles": int(np.asarray(frame.triangles).shape[0]), "objects": frame.num_objects}
    big = _resized(camera, *raw_size)
    small = _resized(camera, *beauty_size)
    if accel.has_embree:
        out["raw_embree"] = _raw_embree(frame, big, repeats)
    with RenderPool(workers, "process") as pool, RenderPool(workers, "thread") as tpool:
        # (b) the mask + id pass alone: every ray traced through the whole frame's scene (the rays prepared once
        # per process as for a still camera, every object taken as moving so that nothing is kept between
        # frames); a camera that moves every frame (its rays generated each time); and a still camera's next
        # frame (the static triangles' hits kept: only the moving ones traced)
        acc = accel.make_accelerator(frame)
        id_cfg = RenderConfig(spp=1, aovs={"object_id"})
        n = big.width * big.height
        all_moving = dataclasses.replace(frame, dynamic=np.ones(frame.num_objects, dtype=bool))
        moves = iter(range(1, 1 << 20))

        def moved(camera: Camera) -> Camera:  # the camera a hair further along x: new rays, the same scene
            m = camera.world_from_cam.copy()
            m[0, 3] += 1e-7 * next(moves) * max(1.0, abs(m[0, 3]))
            return dataclasses.replace(camera, world_from_cam=m)

        render_frame(all_moving, big, id_cfg, accel=acc)  # warm-up (BVH build)
        one = best_seconds(lambda: render_frame(all_moving, big, id_cfg, accel=acc), repeats)
        moving = best_seconds(lambda: render_frame(frame, moved(big), id_cfg, accel=acc), repeats)
        for _ in range(3):  # the still camera's first frames: rays noted, then their static hits kept
            render_frame(frame, big, id_cfg, accel=acc)
        still = best_seconds(lambda: render_frame(frame, big, id_cfg, accel=acc), repeats)
        par_cfg = dataclasses.replace(id_cfg, workers=workers)
        render_frame(all_moving, big, par_cfg, pool=pool)
        par = best_seconds(lambda: render_frame(all_moving, big, par_cfg, pool=pool), repeats)
        for _ in range(3):
            render_frame(frame, big, par_cfg, pool=pool)
        par_still = best_seconds(lambda: render_frame(frame, big, par_cfg, pool=pool), repeats)
        mask = {"rays_per_second_1_worker": n / one, f"rays_per_second_{workers}_workers": n / par,
                "rays_per_second_1_worker_moving_camera": n / moving,
                "rays_per_second_1_worker_still_camera": n / still,
                f"rays_per_second_{workers}_workers_still_camera": n / par_still,
                "static_triangles": int(np.count_nonzero(~np.asarray(frame.dynamic)[frame.tri_object]))
                if frame.dynamic is not None else int(np.asarray(frame.triangles).shape[0])}
        if "raw_embree" in out:
            mask["fraction_of_raw_1_thread"] = mask["rays_per_second_1_worker"] / out["raw_embree"]["rays_per_second_1_thread"]
            mask[f"fraction_of_raw_{workers}_threads"] = (
                mask[f"rays_per_second_{workers}_workers"] / out["raw_embree"]["rays_per_second_2_threads"]
            )
        out["mask_pass"] = mask
        # (c) beauty throughput
        beauty_cfg = RenderConfig(spp=beauty_spp, max_depth=8, aovs={"beauty"}, batch_size=1 << 16)
        beauty = {"spp": beauty_spp, "width": small.width, "height": small.height}
        beauty["1_worker"] = _stats(render_frame(frame, small, beauty_cfg, accel=acc))
        proc_cfg = dataclasses.replace(beauty_cfg, workers=workers, parallel="process")
        render_frame(frame, small, dataclasses.replace(proc_cfg, spp=1), pool=pool)  # workers warm
        beauty[f"{workers}_processes"] = _stats(render_frame(frame, small, proc_cfg, pool=pool))
        fast_cfg = dataclasses.replace(proc_cfg, traversal="fast")  # the beauty's rays through Embree's fast traversal
        render_frame(frame, small, dataclasses.replace(fast_cfg, spp=1), pool=pool)  # the fast BVH built
        beauty[f"{workers}_processes_traversal_fast"] = _stats(render_frame(frame, small, fast_cfg, pool=pool))
        thr_cfg = dataclasses.replace(beauty_cfg, workers=workers, parallel="thread")
        beauty[f"{workers}_threads"] = _stats(render_frame(frame, small, thr_cfg, pool=tpool))
        out["beauty"] = beauty
    out["peak_rss_mib"] = {
        "main": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "largest_worker": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
    }
    return out


# ------------------------------------------------------------------ the report
def _flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    out = []
    for key, v in d.items():  # loop over a small result dict
        name = f"{prefix}{key}"
        if isinstance(v, dict):
            out += _flatten(v, name + ".")
        elif isinstance(v, bool | int | float | str | np.generic) or v is None:
            out.append((name, v.item() if isinstance(v, np.generic) else v))
    return out


def _unit_of(key: str) -> str:
    k = key.lower()
    for needle, unit in (("rays_per_second", "rays/s"), ("rays_per_s", "rays/s"), ("samples_per_second", "samples/s"),
                         ("samples_per_s", "samples/s"), ("seconds", "s"), ("_ms", "ms"), ("ratio", ""),
                         ("rmse", "")):  # fmt: skip
        if needle in k:
            return unit
    return ""


def measure(ctx: Context, sec: SectionResult, frame: FrameScene, t: float) -> None:
    """(a)-(c) on ``frame`` at time ``t``, with the peers' reference numbers beside them."""
    p = ctx.plan
    st = ctx.stage()
    bw, bh = p.beauty_resolution
    cam = st.camera(ctx.camera_path(), t, bw, bh)
    sizes = {"raw_size": (bw, bh)} if ctx.cfg.quick else {}
    sps = None
    try:
        raw = run_render_bench(frame, cam, workers=p.workers, quick=ctx.cfg.quick, beauty_spp=p.beauty_spp,
                               beauty_size=(bw, bh), **sizes)
    except Exception as exc:  # noqa: BLE001 - the trade (d) below still stands: say why (a)-(c) do not
        sec.notes.append(f"run_render_bench failed ({one_line(exc)}): no (a)-(c) in this run")
    else:
        for key, value in _flatten(raw):
            ctx.record("render", "render_bench", key, value, _unit_of(key))
        sps = _tables(ctx, sec, raw)
    peer = Table(
        f"Peers — reference numbers measured EARLIER on this machine, NOT in this run ({PEER_SOURCE}); "
        "scenesem's row is this run's (c) throughput turned into seconds",
        ["renderer", "variant", "16 / 64 / 256 spp at 640×360 (s)", "throughput"],
    )
    if sps:
        est = [640 * 360 * n / sps for n in (16, 64, 256)]
        peer.rows.append([f"**scenesem (this run, {p.workers} worker(s))**", "path, from (c)",
                          " / ".join(f"{v:.2f}" for v in est), f"{sps / 1e6:.2f} M samples/s"])
    for name, variant, secs, rate in PEER_REFERENCE:
        peer.rows.append([f"{name} (earlier)", variant, " / ".join(f"{v:.2f}" for v in secs) if secs else "—", rate])
    sec.tables.append(peer)


def _tables(ctx: Context, sec: SectionResult, raw: dict) -> float | None:
    """Tables (a)/(b) and (c) from run_render_bench's dict; returns the best beauty samples/s."""
    p = ctx.plan
    emb, mask, beauty = raw.get("raw_embree", {}), raw.get("mask_pass", {}), raw.get("beauty", {})
    w = p.workers
    a1, a2 = emb.get("rays_per_second_1_thread"), emb.get("rays_per_second_2_threads")
    b1, b2 = mask.get("rays_per_second_1_worker"), mask.get(f"rays_per_second_{w}_workers")
    f1, f2 = mask.get("fraction_of_raw_1_thread"), mask.get(f"fraction_of_raw_{w}_threads")
    ab = Table(f"(a) raw embreex ceiling vs (b) the mask+id pass: pixel-centre camera rays, {fmt(emb.get('rays'))} rays "
               f"(hit fraction {fmt(emb.get('hit_fraction'))})",
               ["measurement", "1 thread / 1 worker", f"2 threads (a) / {w} worker processes (b)", "target"])
    ab.rows.append(["(a) raw embreex closest hit (baseline)", mega(a1) + " rays/s", mega(a2) + " rays/s", "—"])
    ab.rows.append(["(b) mask + id pass (render_frame, 1 spp)", mega(b1) + " rays/s", mega(b2) + " rays/s", ""])
    ok = None if f2 is None else bool(f2 >= 0.7)
    ab.rows.append(["(b) / (a)", fmt(f1), fmt(f2), f"≥ 0.70 on {w}: {met(ok)}"])
    mv = mask.get("rays_per_second_1_worker_moving_camera")
    ab.rows.append(["(b) with the rays generated every frame (a moving camera)", mega(mv) + " rays/s", "—",
                    f"{fmt(mv / a1 if mv and a1 else None)} of (a)"])
    s1, s2 = mask.get("rays_per_second_1_worker_still_camera"), mask.get(f"rays_per_second_{w}_workers_still_camera")
    ab.rows.append(["(b) a still camera's next frame (static hits kept, only the moving triangles traced)",
                    mega(s1) + " rays/s", mega(s2) + " rays/s",
                    f"{fmt(s1 / a1 if s1 and a1 else None)} / {fmt(s2 / a2 if s2 and a2 else None)} of (a)"])
    ab.notes.append("(b) traces every ray through the one scene of the whole frame that (a) traces, the same rays, "
                    "prepared once per process as for a still camera, every object taken as moving (nothing kept "
                    "between frames); the next row generates the rays every frame; the last is a still camera's "
                    f"frame in a sequence, the hits on the {fmt(mask.get('static_triangles'))} static triangles "
                    "kept from an earlier frame: what `run` and `render` do on the bundled scene.")
    ctx.record("render", "render_bench", "target_mask_ratio_ge_0.7", ok, "")
    sec.tables.append(ab)
    runs = [(k, v) for k, v in beauty.items() if isinstance(v, dict)]
    c = Table(f"(c) path tracing at {beauty.get('width')}×{beauty.get('height')}, {beauty.get('spp')} spp, max depth 8 "
              "(seconds of intersection/shading/overhead summed over workers)",
              ["run", "M samples/s", "seconds", "intersect (s)", "shading (s)", "overhead (s)", "closest rays/sample",
               "shadow rays/sample", "M rays/s", "target ≥ 1.0 M"])
    best = None
    for name, st in runs:  # loop over the few configurations
        rate = st.get("samples_per_second")
        best = rate if best is None or (rate or 0) > best else best
        c.rows.append([name.replace("_", " "), f"{(rate or 0) / 1e6:.3f}", fmt(st.get("seconds")),
                       fmt(st.get("intersect_seconds")), fmt(st.get("shading_seconds")), fmt(st.get("overhead_seconds")),
                       fmt(st.get("closest_rays_per_sample")), fmt(st.get("shadow_rays_per_sample")),
                       f"{(st.get('rays_per_second') or 0) / 1e6:.2f}", met(rate is not None and rate >= 1e6)])
    for name, variant, _, rate in PEER_REFERENCE[:4]:
        c.rows.append([f"[earlier, peers.md] {name} {variant}", rate.replace(" samples/s", ""), *(["—"] * 7), ""])
    ok_c = best is not None and best >= 1e6
    ctx.record("render", "render_bench", "target_ge_1M_samples_per_second", ok_c, "")
    c.notes.append(f"best of this run: {(best or 0) / 1e6:.3f} M samples/s; target ≥ 1.0 M: {met(ok_c)}. "
                   "Rows marked [earlier] are peers measured before on this machine (peers.md), not in this run.")
    rss = raw.get("peak_rss_mib", {})
    if rss:
        c.notes.append("peak RSS: " + ", ".join(f"{k} {v:.0f} MiB" for k, v in rss.items()))
    sec.tables.append(c)
    return best
