"""Section ``motion``: the motion AOV checked by warping, its round trip, and its cost beside the mask pass.

On the bundled table seen by an orbiting camera (``scenesem example table-orbit``,
3 degrees per frame):

* **Warp**: frames t and t + 1 are rendered with the motion AOV; frame t + 1 is
  warped back to t with ``flow_fwd`` (backward warping: the warped pixel x is
  frame t + 1 bilinearly sampled at x + flow_fwd(x)) and compared with frame t on
  the pixels not occluded at t + 1 (PSNR of the clamped sRGB values, peak 1),
  beside the zero-flow baseline (frame t + 1 as it is) and the same warp with
  the flow negated (x - flow_fwd(x)). Both the beauty (path traced: its noise
  and the glass, which shows what lies behind rather than the surface the flow
  follows, bound every warp's PSNR) and the first-hit albedo (what the flow's
  surface points carry) are compared.
* **Round trip**: |flow_fwd(t)(x) + flow_bwd(t + 1)(x + flow_fwd(t)(x))| on the
  pixels not occluded either way, flow_bwd bilinearly sampled; about 0 for rigid
  motion.
* **Cost** per 1920x1080 frame, one process, the same frames timed in turn
  (medians): the mask pass (``--aovs mask,id``: object ids of the pixel-centre
  rays), the pixel-centre pass with the hits the motion carries (triangle and
  barycentrics instead of ids alone), and the motion itself (both directions:
  carrying, projection, occlusion lookups) from kept neighbour passes, as
  ``render``/``run`` of consecutive frames have them.
"""

from __future__ import annotations

import time as _time

import numpy as np

from semantics_cli.model.frames import frame_label
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt

TITLE = "Motion vectors: warp PSNR, round trip and cost beside the mask pass (issue 22 §4-5)"


def bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``img`` (h, w, c) sampled at continuous pixel coordinates (pixel centres at +0.5), and where inside.

    Returns
    -------
    values : (n, c) float64
    inside : (n,) bool
        The position lies between pixel centres of the image (no extrapolation).
    """
    h, w = img.shape[:2]
    fx, fy = np.asarray(x, dtype=np.float64) - 0.5, np.asarray(y, dtype=np.float64) - 0.5
    inside = (fx >= 0) & (fx <= w - 1) & (fy >= 0) & (fy <= h - 1)
    fx, fy = np.clip(fx, 0, w - 1), np.clip(fy, 0, h - 1)
    x0, y0 = np.minimum(np.floor(fx).astype(np.int64), w - 2), np.minimum(np.floor(fy).astype(np.int64), h - 2)
    ax, ay = (fx - x0)[:, None], (fy - y0)[:, None]
    flat = img.reshape(h * w, -1).astype(np.float64)
    v00, v01 = flat[y0 * w + x0], flat[y0 * w + x0 + 1]
    v10, v11 = flat[(y0 + 1) * w + x0], flat[(y0 + 1) * w + x0 + 1]
    return (1 - ay) * ((1 - ax) * v00 + ax * v01) + ay * ((1 - ax) * v10 + ax * v11), inside


def _srgb(rgb: np.ndarray) -> np.ndarray:
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64)), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR (dB, peak 1) of two (n, c) arrays in [0, 1]."""
    mse = float(np.mean((a - b) ** 2)) if a.size else float("nan")
    return 10.0 * np.log10(1.0 / mse) if mse > 0 else float("inf")


def warp_scores(frame_t: np.ndarray, frame_next: np.ndarray, flow: np.ndarray, valid: np.ndarray) -> dict:
    """PSNR of ``frame_next`` warped back to ``frame_t`` with ``flow`` (h, w, 2), its negation and zero flow.

    Compared on the pixels where ``valid`` (h, w) holds and every warp samples inside the image.
    """
    h, w = frame_t.shape[:2]
    ys, xs = np.divmod(np.arange(h * w), w)
    cx, cy = xs + 0.5, ys + 0.5
    f = flow.reshape(-1, 2).astype(np.float64)
    ref = _srgb(frame_t.reshape(h * w, -1))
    nxt = _srgb(frame_next)
    warped, in_a = bilinear(nxt, cx + f[:, 0], cy + f[:, 1])
    negated, in_b = bilinear(nxt, cx - f[:, 0], cy - f[:, 1])
    keep = valid.reshape(-1) & in_a & in_b
    zero = nxt.reshape(h * w, -1)
    return {"flow": psnr(warped[keep], ref[keep]), "negated": psnr(negated[keep], ref[keep]),
            "zero": psnr(zero[keep], ref[keep]), "pixels": int(keep.sum())}


def round_trip(fwd: np.ndarray, fwd_occluded: np.ndarray, bwd_next: np.ndarray, bwd_next_occluded: np.ndarray,
               ids: np.ndarray, ids_next: np.ndarray) -> np.ndarray:
    """|fwd(x) + bwd_next(x + fwd(x))| (n,) on the pixels of an object (``ids`` (h, w) > 0) visible both ways
    whose four bilinear taps in the next frame all show that same object (no blend across a silhouette)."""
    h, w = fwd.shape[:2]
    ys, xs = np.divmod(np.arange(h * w), w)
    f = fwd.reshape(-1, 2).astype(np.float64)
    px, py = xs + 0.5 + f[:, 0], ys + 0.5 + f[:, 1]
    back, inside = bilinear(bwd_next, px, py)
    occ_back, _ = bilinear(bwd_next_occluded[..., None].astype(np.float64), px, py)
    same = np.ones(h * w, dtype=bool)
    x0 = np.clip(np.floor(px - 0.5).astype(np.int64), 0, w - 2)
    y0 = np.clip(np.floor(py - 0.5).astype(np.int64), 0, h - 2)
    flat_next, flat = ids_next.reshape(-1), ids.reshape(-1)
    for dy in (0, 1):  # the four taps
        for dx in (0, 1):
            same &= flat_next[(y0 + dy) * w + x0 + dx] == flat
    keep = (flat > 0) & ~fwd_occluded.reshape(-1) & inside & (occ_back[:, 0] == 0.0) & same
    return np.linalg.norm(f[keep] + back[keep], axis=1)


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the motion AOV into ``sec`` (see the module docstring)."""
    from semantics_cli.io.exr import read_exr
    from semantics_cli.model import aovs
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
    from semantics_cli.usd.example import build_table

    q = ctx.cfg.quick
    work = ctx.dir("motion")
    scene = work / "table-orbit.usda"
    build_table(scene, orbit=True)
    t = 30.0
    w, h = (64, 36) if q else (480, 270)
    spp = 2 if q else 32
    out = work / "r.####.exr"
    render_sequence(RenderJobConfig(scene=scene, output=str(out), frames=f"{frame_label(t)}-{frame_label(t + 1)}",
                                    spp=spp, max_depth=4, resolution=(w, h), workers=ctx.plan.workers,
                                    aovs=("beauty", "albedo", "id", "depth", "motion")))
    frames = {}
    for tt in (t, t + 1):  # the two frames
        parts = read_exr(str(out).replace("####", f"{int(tt):04d}"))
        aux = parts[aovs.PART_AUX]
        frames[tt] = {
            "beauty": parts[aovs.PART_BEAUTY].select(("R", "G", "B")).astype(np.float32),
            "albedo": aux.select(aovs.ALBEDO_CHANNELS),
            "fwd": aux.select(aovs.FLOW_FWD_CHANNELS[:2]), "fwd_occ": aux.channel(aovs.FLOW_FWD_CHANNELS[2]) != 0,
            "bwd": aux.select(aovs.FLOW_BWD_CHANNELS[:2]), "bwd_occ": aux.channel(aovs.FLOW_BWD_CHANNELS[2]) != 0,
            "id": parts[aovs.PART_MASK].channel(aovs.ID_CHANNEL),
        }  # fmt: skip
    a, b = frames[t], frames[t + 1]
    valid = ~a["fwd_occ"]
    flow_len = np.hypot(a["fwd"][..., 0], a["fwd"][..., 1])
    table = Table(f"Warp frame {frame_label(t + 1)} back to {frame_label(t)} of the orbiting table, {w}×{h}, "
                  f"{spp} spp: PSNR (dB) on the pixels not occluded at t + 1",
                  ["image", "flow_fwd", "zero flow (baseline)", "negated flow", "pixels"])
    for name in ("beauty", "albedo"):  # the two images compared
        s = warp_scores(a[name], b[name], a["fwd"], valid)
        table.rows.append([name, fmt(s["flow"]), fmt(s["zero"]), fmt(s["negated"]), fmt(s["pixels"])])
        for key in ("flow", "zero", "negated"):
            ctx.record("motion", f"warp_{name}", f"psnr_{key}", s[key], "dB")
    table.notes.append(f"flow length on those pixels: median {fmt(float(np.median(flow_len[valid])))} px, "
                       f"99th percentile {fmt(float(np.percentile(flow_len[valid], 99)))} px.")
    sec.tables.append(table)
    errors = round_trip(a["fwd"], a["fwd_occ"], b["bwd"], b["bwd_occ"], a["id"], b["id"])
    trip = Table(f"Round trip |flow_fwd({frame_label(t)}) + flow_bwd({frame_label(t + 1)}) at the carried point| "
                 "(px), object pixels visible both ways, their four bilinear taps on the same object",
                 ["pixels", "mean", "median", "99th percentile", "max"])
    stats = [float(np.mean(errors)), float(np.median(errors)), float(np.percentile(errors, 99)), float(errors.max())] \
        if errors.size else [float("nan")] * 4
    trip.rows.append([fmt(int(errors.size)), *(fmt(v) for v in stats)])
    trip.notes.append("flow_bwd is sampled bilinearly between pixel centres, so flow that bends within a pixel "
                      "(perspective, the hinge rotations) leaves a small residue; the table's parts are rigid.")
    for name, v in zip(("mean", "median", "p99", "max"), stats, strict=True):
        ctx.record("motion", "round_trip", name, v, "px")
    sec.tables.append(trip)
    sec.tables.append(_cost(ctx, scene, t, (96, 54) if q else (1920, 1080), 1 if q else 3))


def _cost(ctx: Context, scene, t: float, size: tuple[int, int], rounds: int) -> Table:
    """Mask pass, hits pass and the motion from kept neighbours, per frame, timed in turn."""
    from semantics_cli.pipeline.motion import FramePrep, MotionTracker
    from semantics_cli.pipeline.render import shaded_frame
    from semantics_cli.render import RenderConfig, make_accelerator, render_frame
    from semantics_cli.render.path import clear_centre_rays
    from semantics_cli.render.recentre import recentre, trace_origin
    from semantics_cli.usd.stage import StageScene

    stage = StageScene.open(scene)
    camera_path = "/Camera"
    w, h = size
    accel = make_accelerator()
    preps = {}
    for tt in (t - 1, t, t + 1):  # the frame and its two neighbours
        frame, _ = shaded_frame(stage, tt)
        cam = stage.camera(camera_path, tt, w, h)
        traced, traced_cam = recentre(frame, cam, trace_origin(frame))
        preps[tt] = FramePrep(tt, frame, cam, traced, traced_cam)
    tracker = MotionTracker(1.0, stage.authored_range)
    times = {"mask": [], "hits": [], "motion": []}
    for _ in range(rounds):  # rounds, each timing the three in turn
        for tt, prep in preps.items():  # a moving camera: new rays every frame, as in a sequence
            clear_centre_rays()
            accel.update(prep.traced)
            t0 = _time.perf_counter()
            render_frame(prep.traced, prep.traced_camera, RenderConfig(aovs={"object_id"}, spp=1), accel=accel)
            t1 = _time.perf_counter()
            res = render_frame(prep.traced, prep.traced_camera, RenderConfig(aovs={"object_id", "hits"}, spp=1),
                               accel=accel)
            t2 = _time.perf_counter()
            if tt == t:
                times["mask"].append(t1 - t0)
                times["hits"].append(t2 - t1)
            prep.centre = {"object_id": res.object_id, "prim": res.prim, "bary": res.bary}
            prep._surface = None
        for tt in (t - 1, t + 1):  # in a sequence the neighbours' surface points are their own frames' (kept)
            preps[tt].surface()
        t0 = _time.perf_counter()
        tracker.compute(stage, preps[t], preps[t + 1], preps[t - 1])
        times["motion"].append(_time.perf_counter() - t0)
    mask, hits, motion = (1e3 * float(np.median(times[k])) for k in ("mask", "hits", "motion"))
    extra = hits - mask + motion
    table = Table(f"Cost per {w}×{h} frame of the orbiting table (frame {frame_label(t)}; one process, "
                  f"medians of {rounds} rounds, timed in turn)", ["step", "ms/frame", "× mask pass"])
    for name, ms in (("mask pass (object ids of the pixel-centre rays): baseline", mask),
                     ("pixel-centre pass with hits (triangle + barycentrics)", hits),
                     ("motion from kept neighbour passes: the frame's surface points, carry, project, occlusion "
                      "(both directions)", motion),
                     ("motion AOV's extra cost: hits − mask + motion", extra)):
        table.rows.append([name, fmt(ms), fmt(ms / mask if mask > 0 else float("nan"))])
    for key, ms in (("mask_pass", mask), ("hits_pass", hits), ("motion", motion), ("extra", extra)):
        ctx.record("motion", "cost", f"{key}_ms", ms, "ms")
    table.notes.append("No ray is traced for the carried points; the occlusion test is one lookup of the "
                       "neighbour's pixel-centre depth. In a sequence the neighbours' passes are each frame's own "
                       "(render/run keep them), so the table's last row is all the motion AOV adds per frame.")
    return table
