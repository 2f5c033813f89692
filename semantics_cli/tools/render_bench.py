"""Renderer benchmark: ``run_render_bench(frame, camera) -> dict`` (called by ``make bench``).

Measures, on the given frame:

(a) ``raw_embree``: Embree closest-hit rays/s on the frame's 1920x1080 pixel-centre
    camera rays, already float32 (n, 3) rows: nothing but ``EmbreeScene.run`` on
    the static scene then the dynamic one (as every query does); one thread,
    and two threads over halves of the batch.
(b) ``mask_pass``: the object-id / mask AOV pass alone (one pixel-centre ray per
    pixel through ``render_frame``, camera rays and result handling included) in
    rays/s, and its ratio to (a) on the same number of workers.
(c) ``beauty``: path tracing at 640x360, ``max_depth`` 8, in camera samples/s
    with the time breakdown (intersection / shading / overhead, rays per
    sample), for 1 worker and for ``workers`` processes and threads.
(d) ``convergence``: RMSE of the beauty RGB at 16 / 64 / 256 spp against a
    ``reference_spp`` render with another seed, with wall times. The reference
    has noise of its own: the measured RMSE is ``sqrt(e^2 + e_ref^2)``. Linear
    RMSE is dominated by rare bright paths (caustics of small lights through
    glass), so the RMSE of Reinhard-tonemapped values ``x / (1 + x)`` is given too.

Peak RSS of this process and of its worker processes is included
(``resource.getrusage``). Nothing is printed; the caller formats the dict.
"""

from __future__ import annotations

import dataclasses
import resource
import threading
import time

import numpy as np

from semantics_cli.model.scene import Camera, FrameScene, conform_aperture
from semantics_cli.render.accel import has_embree, make_accelerator
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.render.config import RenderConfig
from semantics_cli.render.integrator import render_frame
from semantics_cli.render.parallel import RenderPool


def _resized(camera: Camera, width: int, height: int) -> Camera:
    ha, va = conform_aperture(camera.horizontal_aperture, camera.vertical_aperture, width, height, "expand")
    return dataclasses.replace(camera, width=width, height=height, horizontal_aperture=ha, vertical_aperture=va)


def _best(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):  # loop over repeats
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _raw_embree(frame: FrameScene, camera: Camera, repeats: int) -> dict:
    from semantics_cli.render import accel_embree

    accel = accel_embree.Accelerator(frame)
    n = camera.width * camera.height
    rays = generate_camera_rays(camera, np.arange(n), np.array([0.5, 0.5]))
    o = accel_embree._rows(rays.origins)
    d = accel_embree._rows(rays.directions)
    one = _best(lambda: accel.raw_closest_hits(o, d), repeats)
    half = n // 2

    def two_threads() -> None:
        parts = [(o[:half], d[:half]), (o[half:], d[half:])]
        threads = [threading.Thread(target=accel.raw_closest_hits, args=p) for p in parts]
        for th in threads:
            th.start()
        for th in threads:
            th.join()

    two = _best(two_threads, repeats)
    hits = accel.raw_closest_hits(o, d)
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
    spp_list: tuple[int, ...] = (16, 64, 256),
    reference_spp: int = 1024,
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
    spp_list : tuple of int
        Sample counts of the convergence study.
    reference_spp : int
        Samples per pixel of the convergence reference (0 skips (d)).
    beauty_spp : int
        Samples per pixel of the throughput measurement (c).
    beauty_size, raw_size : (int, int)
        Resolutions of (c, d) and of (a, b).
    repeats : int
        Best-of count for (a) and (b).
    quick : bool
        One repeat, 4 spp for (c), no convergence study (d).

    Returns
    -------
    dict
        ``raw_embree``, ``mask_pass``, ``beauty``, ``convergence``, ``peak_rss_mib``, ``triangles``.
    """
    if quick:
        repeats, beauty_spp, reference_spp = 1, min(beauty_spp, 4), 0
    out: dict = {"triangles": int(np.asarray(frame.triangles).shape[0]), "objects": frame.num_objects}
    big = _resized(camera, *raw_size)
    small = _resized(camera, *beauty_size)
    if has_embree:
        out["raw_embree"] = _raw_embree(frame, big, repeats)
    with RenderPool(workers, "process") as pool, RenderPool(workers, "thread") as tpool:
        # (b) the mask + id pass alone
        accel = make_accelerator(frame)
        id_cfg = RenderConfig(spp=1, aovs={"object_id"})
        render_frame(frame, big, id_cfg, accel=accel)  # warm-up (BVH build)
        n = big.width * big.height
        one = _best(lambda: render_frame(frame, big, id_cfg, accel=accel), repeats)
        par_cfg = dataclasses.replace(id_cfg, workers=workers)
        render_frame(frame, big, par_cfg, pool=pool)
        par = _best(lambda: render_frame(frame, big, par_cfg, pool=pool), repeats)
        mask = {"rays_per_second_1_worker": n / one, f"rays_per_second_{workers}_workers": n / par}
        if "raw_embree" in out:
            mask["fraction_of_raw_1_thread"] = mask["rays_per_second_1_worker"] / out["raw_embree"]["rays_per_second_1_thread"]
            mask[f"fraction_of_raw_{workers}_threads"] = (
                mask[f"rays_per_second_{workers}_workers"] / out["raw_embree"]["rays_per_second_2_threads"]
            )
        out["mask_pass"] = mask
        # (c) beauty throughput
        beauty_cfg = RenderConfig(spp=beauty_spp, max_depth=8, aovs={"beauty"}, batch_size=1 << 16)
        beauty = {"spp": beauty_spp, "width": small.width, "height": small.height}
        beauty["1_worker"] = _stats(render_frame(frame, small, beauty_cfg, accel=accel))
        proc_cfg = dataclasses.replace(beauty_cfg, workers=workers, parallel="process")
        render_frame(frame, small, dataclasses.replace(proc_cfg, spp=1), pool=pool)  # workers warm
        beauty[f"{workers}_processes"] = _stats(render_frame(frame, small, proc_cfg, pool=pool))
        thr_cfg = dataclasses.replace(beauty_cfg, workers=workers, parallel="thread")
        beauty[f"{workers}_threads"] = _stats(render_frame(frame, small, thr_cfg, pool=tpool))
        out["beauty"] = beauty
        # (d) convergence against a high-spp reference
        if reference_spp > 0:
            conv_cfg = RenderConfig(max_depth=8, workers=workers, aovs={"beauty"}, batch_size=1 << 16)
            ref = render_frame(frame, small, dataclasses.replace(conv_cfg, spp=reference_spp, seed=1_000_003), pool=pool)
            ref_rgb = ref.beauty[..., :3].astype(np.float64)
            ref_tone = ref_rgb / (1.0 + ref_rgb)
            rows = []
            for spp in spp_list:  # loop over sample counts
                res = render_frame(frame, small, dataclasses.replace(conv_cfg, spp=spp), pool=pool)
                rgb = res.beauty[..., :3].astype(np.float64)
                rmse = float(np.sqrt(np.mean((rgb - ref_rgb) ** 2)))
                rmse_tone = float(np.sqrt(np.mean((rgb / (1.0 + rgb) - ref_tone) ** 2)))
                rows.append(
                    {
                        "spp": spp,
                        "seconds": res.stats.seconds,
                        "samples_per_second": res.stats.samples_per_second,
                        "rmse": rmse,
                        "relative_rmse": rmse / float(np.mean(ref_rgb)) if np.mean(ref_rgb) > 0 else float("nan"),
                        "rmse_tonemapped": rmse_tone,
                    }
                )
            out["convergence"] = {"reference_spp": reference_spp, "reference_seconds": ref.stats.seconds, "runs": rows}
    out["peak_rss_mib"] = {
        "main": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "largest_worker": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0,
    }
    return out
