"""Section ``scale``: production-size scenes, memory and time vs instance count, and the binding's raw ray rate.

The scene is ``scenesem example instances``: a PointInstancer of N copies of a
1,560-triangle ball at 640x360 (:mod:`semantics_cli.usd.example_instances`),
for N in the plan's counts (10^3 .. 10^6), plus the nested variant (instancers
of instancers, composed into one level). Every measurement is one fresh
``scenesem`` process (the CLI exactly as a user runs it), its wall time and its
peak resident memory (``ru_maxrss`` of the child and the processes it waited
for, from ``os.wait4``):

* (a) ``encode --method exact`` then ``render --aovs mask,id --spp 1``, and their
  sum: the targets (10^4: under 5 s and 1 GB; 10^6: under 60 s and 4 GB);
* (b) ``render --aovs beauty --spp 16`` beside them;
* (c) the baseline: the same commands with ``SCENESEM_INSTANCING=never`` (the
  soup of every copy, as scenesem read the scene before instancing) at the
  counts the plan lets flatten;
* (d) id AOV agreement: the instanced render's ``id.object`` against a ray cast
  of the flattened scene (embreex on the flattened triangles, the reference) at
  the same pixel centres, at the counts that flatten;
* (e) raw rays/s on the same rays: embreex's ``EmbreeScene.run`` against the
  binding's compiled ``rtcIntersect1`` loop and its packets of 4, 8 and 16, on the
  bench scene's frame at 1920x1080 (pixel centres, primitive ids only) and on
  the 10^4-ball frame (instanced, and flattened for embreex).

The plot is log-log: seconds and peak MiB against the instance count (the
triangle count is 1,560 times it).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import threading
import time as _time
from pathlib import Path

import numpy as np

from semantics_cli.model.scene import flatten_instances
from semantics_cli.render import make_accelerator
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, met
from semantics_cli.usd.example_instances import BALL_TRIANGLES, build_instances
from semantics_cli.usd.stage import StageScene

TITLE = "Scale: a PointInstancer of N balls, time and peak memory vs instance count; raw Embree ray rates (issue 24)"

#: The targets of issue 24: copies -> (seconds, MiB) for encode + mask/id render.
TARGETS = {10_000: (5.0, 1024.0), 1_000_000: (60.0, 4096.0)}


@dataclasses.dataclass
class Run:
    """One child process: its wall seconds, CPU seconds and peak resident MiB."""

    seconds: float
    cpu: float
    peak_mib: float


#: Run in a small launcher process: it forks the measured command and reports that child's own usage. (A
#: process forked straight from the bench inherits the bench's peak resident set as its ``ru_maxrss``, which
#: survives ``exec``; a grandchild of a small launcher starts from the launcher's.)
_LAUNCHER = """
import json, os, subprocess, sys, time
t0 = time.perf_counter()
p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
err = p.stderr.read()
_, status, usage = os.wait4(p.pid, 0)
print(json.dumps({"seconds": time.perf_counter() - t0, "cpu": usage.ru_utime + usage.ru_stime,
                  "peak_kib": usage.ru_maxrss, "code": os.waitstatus_to_exitcode(status),
                  "error": err.decode(errors="replace").strip().splitlines()[-1:]}))
"""


def child(args: list[str], env: dict | None = None, module: str = "semantics_cli") -> Run:
    """Run ``python -m MODULE ARGS`` in a fresh process (through the launcher); raise with its last error line."""
    import json

    out = subprocess.run([sys.executable, "-c", _LAUNCHER, sys.executable, "-m", module, *args],
                         capture_output=True, text=True, env={**os.environ, **(env or {})}, check=False)
    if out.returncode:
        raise RuntimeError(f"the bench's launcher failed: {out.stderr.strip().splitlines()[-1:]}")
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if got["code"]:
        raise RuntimeError(f"{module} {args[0]} failed ({got['code']}): {(got['error'] or ['(no output)'])[0]}")
    return Run(got["seconds"], got["cpu"], got["peak_kib"] / 1024.0)


def _pipeline(folder: Path, scene: Path, env: dict | None, beauty_spp: int | None) -> dict[str, Run]:
    """encode + mask/id render (and the beauty) of one scene."""
    enc = folder / "encoded.usdc"
    runs = {"encode": child(["encode", str(scene), "-o", str(enc), "--method", "exact"], env)}
    runs["render"] = child(["render", str(enc), "-o", str(folder / "mask.####.exr"), "--aovs", "mask,id",
                            "--spp", "1"], env)
    if beauty_spp:
        runs["beauty"] = child(["render", str(enc), "-o", str(folder / "beauty.####.exr"), "--aovs", "beauty",
                                "--spp", str(beauty_spp)], env)
    return runs


def _id_agreement(scene: Path, exr: Path) -> float:
    """Fraction of pixels whose ``id.object`` equals a ray cast of the flattened scene (embreex)."""
    from semantics_cli.io.exr import read_exr
    from semantics_cli.model import aovs

    stage = StageScene.open(scene, instancing="always")
    frame = stage.frame(1)
    camera = stage.camera("/Camera", 1, 640, 360)
    flat = flatten_instances(frame)
    acc = make_accelerator(flat, "embreex")
    rays = generate_camera_rays(camera, np.arange(640 * 360), np.array([0.5, 0.5]))
    want = acc.closest_objects(rays.origins, rays.directions, rays.tmax) + 1  # id.object: index + 1, 0 background
    part = read_exr(exr)[aovs.PART_MASK]
    got = part.pixels[..., list(part.channels).index(aovs.ID_CHANNEL)].reshape(-1).astype(np.int64)
    return float(np.mean(got == want))


def _raw_rates(frame, camera, repeats: int = 3) -> dict[str, float]:
    """Closest-hit rays/s on the frame's pixel-centre rays: embreex, the binding's loop (1 and 2 threads), packets."""
    from semantics_cli.render.accel_embree import Accelerator as Reference
    from semantics_cli.render.embree import kernels as ek
    from semantics_cli.render.embree import library
    from semantics_cli.render.embree.accelerator import Accelerator as Binding

    n = camera.width * camera.height
    rays = generate_camera_rays(camera, np.arange(n), np.array([0.5, 0.5]))
    out = {}
    ref = Reference(flatten_instances(frame))
    bind = Binding(frame)
    o, d, _ = bind.prepare_rays(rays.origins, rays.directions, np.inf)
    addr = library.library().addresses
    ref.raw_closest_prims(o[:1], d[:1])
    bind.raw_closest_prims(o[:1], d[:1])
    scene = bind._whole_part().scene_for(True).handle  # noqa: SLF001 - the leanest query on the binding's scene

    def best(fn) -> float:
        times = []
        for _ in range(repeats):  # a few repeats, the best kept
            t0 = _time.perf_counter()
            fn()
            times.append(_time.perf_counter() - t0)
        return n / min(times)

    def two(fn) -> float:
        half = n // 2

        def run() -> None:
            threads = [threading.Thread(target=fn, args=(o[s], d[s])) for s in (slice(0, half), slice(half, n))]
            for th in threads:
                th.start()
            for th in threads:
                th.join()

        return best(run)

    far = np.full(n, 1e37, dtype=np.float32)
    out["embreex, 1 thread"] = best(lambda: ref.raw_closest_prims(o, d))
    out["embreex, 2 threads"] = two(ref.raw_closest_prims)
    out["binding rtcIntersect1 loop, 1 thread"] = best(lambda: ek.closest_prims(addr["rtcIntersect1"], scene, o, d,
                                                                                 far.copy()))
    out["binding rtcIntersect1 loop, 2 threads"] = two(bind.raw_closest_prims)
    for width in (4, 8, 16):  # the packet widths
        out[f"binding rtcIntersect{width} packets, 1 thread"] = best(
            lambda w=width: ek.closest_prims_packets(addr[f"rtcIntersect{w}"], scene, o, d, far.copy(), w))
    return out


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure (a)-(e) into ``sec`` (see the module docstring)."""
    p = ctx.plan
    work = ctx.dir("scale")
    table = Table(
        "PointInstancer of N × 1,560-triangle balls, 640×360, one fresh `scenesem` process per command: wall s / "
        "peak MiB (encode --method exact, render --aovs mask,id --spp 1; beauty: render --aovs beauty --spp "
        f"{p.scale_beauty_spp})",
        ["scene", "copies", "triangles", "encode", "render mask,id", "encode + render", "CPU s", "beauty", "target",
         "met"],
    )
    series = {"seconds (encode + mask,id render)": [], "peak MiB": []}
    cases = [(n, False) for n in p.scale_copies] + [(n, True) for n in p.scale_nested]
    for copies, nested in cases:  # loop over the scene sizes
        name = f"{'nested' if nested else 'instancer'}-{copies}"
        scene = work / f"{name}.usdc"
        build_instances(scene, copies, nested=nested)
        folder = ctx.dir(f"scale/{name}")
        beauty = p.scale_beauty_spp if copies in p.scale_beauty else None
        runs = _pipeline(folder, scene, None, beauty)
        total = runs["encode"].seconds + runs["render"].seconds
        peak = max(runs["encode"].peak_mib, runs["render"].peak_mib)
        target = TARGETS.get(copies) if not nested else None
        ok = None if target is None else (total < target[0] and peak < target[1])
        for step, r in runs.items():  # encode, render (, beauty)
            ctx.record("scale", name, f"{step}_seconds", r.seconds, "s")
            ctx.record("scale", name, f"{step}_cpu_seconds", r.cpu, "s")
            ctx.record("scale", name, f"{step}_peak_mib", r.peak_mib, "MiB")
        ctx.record("scale", name, "total_seconds", total, "s")
        table.rows.append([
            "nested instancers" if nested else "instancer", f"{copies:,}", f"{copies * BALL_TRIANGLES:,}",
            f"{fmt(runs['encode'].seconds)} s / {runs['encode'].peak_mib:.0f}",
            f"{fmt(runs['render'].seconds)} s / {runs['render'].peak_mib:.0f}", f"{fmt(total)} s / {peak:.0f}",
            fmt(runs["encode"].cpu + runs["render"].cpu),
            f"{fmt(runs['beauty'].seconds)} s / {runs['beauty'].peak_mib:.0f}" if "beauty" in runs else "",
            f"< {target[0]:g} s, < {target[1]:.0f} MiB" if target else "", met(ok) if ok is not None else "",
        ])
        if not nested:
            series["seconds (encode + mask,id render)"].append((copies, total))
            series["peak MiB"].append((copies, peak))
        if copies in p.scale_agreement:  # in a process of its own: the flattened scene is large
            result = folder / "agreement.txt"
            child([str(scene), str(folder / "mask.0001.exr"), str(result)], module="semantics_cli.tools.bench.scale")
            agree = float(result.read_text())
            ctx.record("scale", name, "id_agreement_with_flattened", agree, "")
            table.notes.append(f"{name}: the id AOV agrees with a ray cast of the flattened scene (embreex) on "
                               f"{100 * agree:.3f} % of the pixels")
        if copies in p.scale_flatten:
            flat = ctx.dir(f"scale/{name}-flattened")
            base = _pipeline(flat, scene, {"SCENESEM_INSTANCING": "never"}, None)
            b_total = base["encode"].seconds + base["render"].seconds
            b_peak = max(base["encode"].peak_mib, base["render"].peak_mib)
            ctx.record("scale", f"{name} flattened", "total_seconds", b_total, "s")
            ctx.record("scale", f"{name} flattened", "peak_mib", b_peak, "MiB")
            same = (folder / "encoded.usdc").read_bytes() == (flat / "encoded.usdc").read_bytes()
            ctx.record("scale", name, "encoded_layer_identical_to_flattened", same, "")
            table.rows.append([
                "the same, flattened (baseline)", f"{copies:,}", f"{copies * BALL_TRIANGLES:,}",
                f"{fmt(base['encode'].seconds)} s / {base['encode'].peak_mib:.0f}",
                f"{fmt(base['render'].seconds)} s / {base['render'].peak_mib:.0f}", f"{fmt(b_total)} s / {b_peak:.0f}",
                fmt(base["encode"].cpu + base["render"].cpu), "", f"encoded layer {'identical' if same else 'differs'}",
                "",
            ])
    sec.tables.append(table)
    # (e) raw ray rates on the same rays
    rates = Table("Closest-hit rays/s on the same pixel-centre rays (primitive ids only; best of 3)",
                  ["frame", "query", "M rays/s"])
    t, frame, camera = ctx.render_scene(p.scale_raw_resolution)
    for query, rate in _raw_rates(frame, camera).items():  # a handful of queries
        rates.rows.append([f"bench scene, frame {t:g}, {camera.width}×{camera.height}", query, fmt(rate / 1e6)])
        ctx.record("scale", f"raw {query}", "rays_per_second", rate, "1/s")
    scene = work / f"instancer-{p.scale_raw_copies}.usdc"
    if not scene.exists():
        build_instances(scene, p.scale_raw_copies)
    stage = StageScene.open(scene, instancing="always")
    balls = stage.frame(1)
    w, h = p.scale_raw_resolution
    for query, rate in _raw_rates(balls, stage.camera("/Camera", 1, w, h)).items():  # a handful of queries
        rates.rows.append([f"{p.scale_raw_copies:,} balls (embreex: flattened), {w}×{h}", query, fmt(rate / 1e6)])
        ctx.record("scale", f"raw balls {query}", "rays_per_second", rate, "1/s")
    rates.notes.append("the binding traces the same Embree scene embreex builds (the same float32 soup and flags); "
                       "the accelerator uses the rtcIntersect1 loop")
    sec.tables.append(rates)
    sec.plot = {
        "file": "scale.png", "title": "PointInstancer of N balls: encode + mask,id render (fresh processes)",
        "xlabel": "instances (× 1,560 triangles)", "ylabel": "seconds, peak MiB", "xlog": True, "ylog": True,
        "series": [{"label": label, "x": [x for x, _ in pts], "y": [y for _, y in pts],
                    "names": [f"{x:,}" for x, _ in pts], "pareto": [False] * len(pts)}
                   for label, pts in series.items()],
    }


if __name__ == "__main__":  # the id agreement, run by the section in a process of its own
    Path(sys.argv[3]).write_text(repr(_id_agreement(Path(sys.argv[1]), Path(sys.argv[2]))))
