"""``scenesem bench``: the speed/accuracy trades, measured in one run.

Every section measures one trade on the bundled scene (or any scene) and
prints its baseline, measured in the same run, side by side:

``encode``   per coverage method: encode ms/frame at N = 8 and 16, the whole
             run including stage open, the layer's size (.usda and .usdc);
             baseline ``bbox`` and the targets of issue 2.
``coverage`` ``bbox``, ``edges``, ``exact``, ``visible`` at 1 and 4 rays per
             pixel: time per frame and the precision/recall of every object's
             block set against ``visible`` at 16 sub-pixel rays (the baseline).
``bits``     N x layout: block size, ghost ratio of the r, g, b decode against
             the exact sets (the baseline), bytes per prim per frame, encode
             and decode time.
``render``   raw Embree ceiling vs the mask+id pass vs path tracing
             (``render/bench.py``), peers' numbers measured earlier on this
             machine, and render time against RMSE to a converged reference
             over samples per pixel and maximum depth.
``storage``  the largest N each mask storage round-trips exactly, by writing
             and reading real files (baseline: the UINT mask part).
``decode``   decode time of one frame split into read, verification and
             JSON write (baseline: reading the EXR alone).
``scaling``  ``scenesem run`` on 1 vs 2 workers and the per-task overhead
             (baseline: the same frame rendered and decoded alone).
``peers``    optional (``peers=True``): Mitsuba 3 on the same frame at the same
             spp when ``mitsuba`` is importable (the frame exported to PLY,
             materials and lights mapped, a Lambert units check); Blender's
             ``bpy`` is only detected (its USD importer makes glass cut-out).

A section that fails records its error and the run goes on. Results go to
``report.md``, ``results.json``, ``results.csv`` (long format: section,
variant, metric, value, unit) and one PNG per trade with its Pareto front
(when matplotlib is importable, see :mod:`semantics_cli.tools.bench_plots`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import subprocess
import sys
import time as _time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from semantics_cli.errors import ScenesemError

#: ``progress(n, total=None, info=None)``: n more sections done; ``total`` once, first.
Progress = Callable[..., None]

SECTIONS = ("encode", "coverage", "bits", "render", "storage", "decode", "scaling", "peers")
SECTION_TITLES = {
    "encode": "Encode speed and layer size (issue 2 §7)",
    "coverage": "Coverage methods: time and precision/recall against visible@16 (issue 5 §1)",
    "bits": "Bits and layout: block size, ghosts, bytes, encode/decode time (issue 5 §1)",
    "render": "Render: Embree ceiling, mask pass, path tracing; samples and depth vs RMSE (issue 3 §6, issue 5 §1)",
    "storage": "Mask storage: the largest N that round-trips exactly, found by trying (issue 5 §1)",
    "decode": "Decode time per frame (issue 4 §6)",
    "scaling": "Scaling on Dask: 1 vs 2 workers, per-task overhead (issue 6 §4)",
    "peers": "Peers on the same frame (optional)",
}
DEFAULT_SCENE = Path("data/table.usda")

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


# ------------------------------------------------------------------------- config
@dataclass(frozen=True)
class BenchConfig:
    """Options of one bench run (``None`` picks the full or the quick default).

    Attributes
    ----------
    scene : Path
        The stage to measure (default: the bundled ``data/table.usda``).
    out : Path
        Output folder for report.md, results.json, results.csv, the plots and ``work/``.
    quick : bool
        Tiny sizes (seconds in all): for the smoke test, never for numbers.
    peers : bool
        Run the ``peers`` section (Mitsuba 3 / Blender when importable).
    sections : tuple of str
        Sections to run, a subset of :data:`SECTIONS`, run in that order.
    resolution : (int, int) or None
        Encode, coverage, bits and decode resolution (1920x1080; quick 320x180).
    coverage_frames : str or None
        Frame spec of the coverage study (every 15th frame; quick: 2 frames).
    bits_frames : str or None
        Frame spec of the bits study (every frame; quick: 2 frames).
    frame : float or None
        Time code of the render and decode sections (30, else the first).
    beauty_resolution : (int, int) or None
        Resolution of the render throughput measurement (640x360; quick 96x54).
    render_resolution : (int, int) or None
        Resolution of the samples/depth trade and its reference (256x144; quick 48x27).
    reference_spp : int or None
        Samples per pixel of the converged reference (2048 at max depth 16; quick 16).
    spps, depths : tuple of int or None
        The samples sweep (at max depth 8) and the depth sweep (at ``depth_spp``).
    depth_spp : int or None
        Samples per pixel of the depth sweep (64; quick 4).
    scaling_frames : int or None
        Frames of the scaling run (24; quick 4).
    workers : int
        Render workers (0 = every core; the quick mode uses 1).
    seed : int
        Seed of the random codes (storage) and of the renders.
    """

    scene: Path = DEFAULT_SCENE
    out: Path = Path("bench-out")
    quick: bool = False
    peers: bool = False
    sections: tuple[str, ...] = SECTIONS
    resolution: tuple[int, int] | None = None
    coverage_frames: str | None = None
    bits_frames: str | None = None
    frame: float | None = None
    beauty_resolution: tuple[int, int] | None = None
    render_resolution: tuple[int, int] | None = None
    reference_spp: int | None = None
    spps: tuple[int, ...] | None = None
    depths: tuple[int, ...] | None = None
    depth_spp: int | None = None
    scaling_frames: int | None = None
    workers: int = 0
    seed: int = 0


@dataclass(frozen=True)
class _Plan:
    """The concrete sizes of one run (BenchConfig with every default resolved)."""

    resolution: tuple[int, int]
    encode_bits: tuple[int, ...]
    encode_frames: str | None
    coverage_frames: str | None
    coverage_bits: int
    bits_list: tuple[int, ...]
    bits_frames: str | None
    storage_size: int
    storage_bits: tuple[int, ...]
    beauty_resolution: tuple[int, int]
    beauty_spp: int
    render_resolution: tuple[int, int]
    reference_spp: int
    reference_depth: int
    trade_depth: int
    spps: tuple[int, ...]
    depths: tuple[int, ...]
    depth_spp: int
    decode_bits: int
    decode_repeats: int
    scaling_frames: int
    scaling_resolution: tuple[int, int]
    scaling_spp: int
    workers: int
    cold_cli: bool


def _plan(cfg: BenchConfig) -> _Plan:
    q = cfg.quick
    workers = cfg.workers or (1 if q else (os.cpu_count() or 1))
    return _Plan(
        resolution=tuple(cfg.resolution or ((320, 180) if q else (1920, 1080))),
        encode_bits=(8, 16),
        encode_frames="quick" if q else None,
        coverage_frames=cfg.coverage_frames or ("quick" if q else "every15"),
        coverage_bits=16,
        bits_list=(4, 8, 16) if q else (4, 8, 12, 16, 24, 32, 48, 64),
        bits_frames=cfg.bits_frames or ("quick" if q else None),
        storage_size=16 if q else 128,
        storage_bits=tuple(range(1, 65)),
        beauty_resolution=tuple(cfg.beauty_resolution or ((96, 54) if q else (640, 360))),
        beauty_spp=4 if q else 16,
        render_resolution=tuple(cfg.render_resolution or ((48, 27) if q else (256, 144))),
        reference_spp=int(cfg.reference_spp or (16 if q else 2048)),
        reference_depth=16,
        trade_depth=8,
        spps=tuple(cfg.spps or ((1, 4) if q else (1, 4, 16, 64, 256, 1024))),
        depths=tuple(cfg.depths or ((1, 2, 4) if q else (1, 2, 4, 8, 16))),
        depth_spp=int(cfg.depth_spp or (4 if q else 64)),
        decode_bits=16,
        decode_repeats=1 if q else 3,
        scaling_frames=int(cfg.scaling_frames or (4 if q else 24)),
        scaling_resolution=(64, 36) if q else (320, 180),
        scaling_spp=2 if q else 8,
        workers=int(workers),
        cold_cli=not q,
    )


# ------------------------------------------------------------------------ results
@dataclass
class Table:
    """One printed table: its cells are already formatted strings."""

    title: str
    columns: list[str]
    rows: list[list[str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def markdown(self) -> str:
        """The table as GitHub markdown (title line, header, rows, notes)."""
        def cell(v) -> str:
            return str(v).replace("|", "\\|").replace("\n", " ")

        lines = [f"**{self.title}**", "", "| " + " | ".join(cell(c) for c in self.columns) + " |",
                 "|" + "|".join("---" for _ in self.columns) + "|"]
        lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in self.rows]
        if self.notes:
            lines.append("")
            lines += [f"- {n}" for n in self.notes]
        return "\n".join(lines)


@dataclass
class SectionResult:
    """What one section measured (or why it did not).

    Attributes
    ----------
    name, title : str
    status : str
        ``"ok"``, ``"error"`` or ``"skipped"``.
    seconds : float
        Wall time of the section.
    tables : list of Table
    notes : list of str
    error : str or None
        One line (``Type: message``) when the section failed.
    traceback : str or None
        The full traceback of a failure (results.json only).
    plot : dict or None
        The trade plot: file name, axes and series (see :mod:`semantics_cli.tools.bench_plots`).
    """

    name: str
    title: str
    status: str = "ok"
    seconds: float = 0.0
    tables: list[Table] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    error: str | None = None
    traceback: str | None = None
    plot: dict | None = None


@dataclass(frozen=True)
class Result:
    """One measured number (a row of results.csv)."""

    section: str
    variant: str
    metric: str
    value: float | int | str | bool | None
    unit: str = ""


@dataclass
class BenchReport:
    """Everything one run measured and wrote.

    Attributes
    ----------
    out : Path
    machine : dict
        Platform, CPU model, cores, library versions, load averages.
    sections : list of SectionResult
    results : list of Result
    files : list of Path
        report.md, results.json, results.csv and the plots written.
    total_seconds : float
    """

    out: Path
    machine: dict
    sections: list[SectionResult] = field(default_factory=list)
    results: list[Result] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    total_seconds: float = 0.0

    def section(self, name: str) -> SectionResult:
        """The result of the named section (KeyError when it was not run)."""
        for s in self.sections:
            if s.name == name:
                return s
        raise KeyError(name)

    def summary_lines(self) -> list[str]:
        """What the CLI prints: one line per section, then where the report is.

        Returns
        -------
        lines : list of str
        """
        lines = []
        for s in self.sections:  # loop over sections
            what = f"{s.status} in {s.seconds:.1f} s"
            if s.error:
                what += f": {s.error}"
            lines.append(f"{s.name}: {what}")
        failed = sum(s.status == "error" for s in self.sections)
        lines.append(f"bench done in {self.total_seconds:.1f} s ({failed} section(s) failed); "
                     f"report {self.out / 'report.md'}")
        return lines

    def value(self, section: str, variant: str, metric: str):
        """The value recorded for (section, variant, metric) (KeyError when absent)."""
        for r in self.results:
            if (r.section, r.variant, r.metric) == (section, variant, metric):
                return r.value
        raise KeyError((section, variant, metric))


# -------------------------------------------------------------------- formatting
def _f(x, digits: int = 3) -> str:
    """A number for a table: ``digits`` significant figures, '—' for None/NaN."""
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int | np.integer):
        return f"{int(x):,}"
    x = float(x)
    if not math.isfinite(x):
        return "—" if math.isnan(x) else ("∞" if x > 0 else "−∞")
    if x == 0:
        return "0"
    if abs(x) >= 10**digits:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def _mega(x: float | None) -> str:
    return "—" if x is None else f"{x / 1e6:.2f} M"


def _bytes(n: int | None) -> str:
    if n is None:
        return "—"
    if n >= 1 << 20:
        return f"{n / (1 << 20):.2f} MiB"
    if n >= 1 << 10:
        return f"{n / (1 << 10):.1f} KiB"
    return f"{n} B"


def _met(ok: bool | None) -> str:
    return "—" if ok is None else ("met" if ok else "**missed**")


def _label(t: float) -> str:
    return str(int(t)) if float(t).is_integer() else f"{t:g}"


def pareto_mask(values: np.ndarray, minimize: tuple[bool, ...]) -> np.ndarray:
    """Which points are Pareto-optimal.

    Parameters
    ----------
    values : (n, m) float64
        n points, m objectives (NaN points are never optimal).
    minimize : tuple of m bool
        True where smaller is better, False where larger is better.

    Returns
    -------
    (n,) bool
        True where no other point is at least as good in every objective and
        strictly better in one.
    """
    v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    if v.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    sign = np.where(np.asarray(minimize, dtype=bool), 1.0, -1.0)
    v = v * sign[None, :]  # everything minimised now
    finite = np.all(np.isfinite(v), axis=1)
    le = np.all(v[:, None, :] <= v[None, :, :], axis=2)  # le[j, i]: j at least as good as i everywhere
    lt = np.any(v[:, None, :] < v[None, :, :], axis=2)
    dominated = np.any(le & lt & finite[:, None], axis=0)
    return finite & ~dominated


# --------------------------------------------------------------------- machine
def machine_info() -> dict:
    """Where the numbers come from: platform, CPU, cores, memory, versions, load.

    Returns
    -------
    dict
        JSON-ready values (strings and numbers).
    """
    from importlib import metadata

    cpu, mhz = None, None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():  # loop over lines of a small text file
            if line.startswith("model name") and cpu is None:
                cpu = line.split(":", 1)[1].strip()
            elif line.startswith("cpu MHz") and mhz is None:
                mhz = float(line.split(":", 1)[1])
    except (OSError, ValueError):
        pass
    cpu = cpu or platform.processor() or platform.machine()
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = round(int(line.split()[1]) / (1 << 20), 1)
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    versions = {"python": platform.python_version()}
    for dist in ("scenesem", "numpy", "embreex", "usd-core", "OpenImageIO", "dask", "distributed", "matplotlib"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load = None
    return {
        "platform": platform.platform(),
        "cpu": cpu,
        "cpu_mhz": mhz,
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "memory_gib": mem,
        "versions": versions,
        "load_average_start": load,
    }


# --------------------------------------------------------------------- context
class _Ctx:
    """Shared state of one run: config, plan, work folder, results, the source stage."""

    def __init__(self, cfg: BenchConfig, plan: _Plan):
        self.cfg = cfg
        self.plan = plan
        self.work = Path(cfg.out) / "work"
        self.results: list[Result] = []
        self._stage = None
        self.reference: dict | None = None  # the render section's converged image, reused by peers

    def record(self, section: str, variant: str, metric: str, value, unit: str = "") -> None:
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, float) and not math.isfinite(value):
            value = None
        self.results.append(Result(section, str(variant), metric, value, unit))

    def stage(self):
        if self._stage is None:
            from semantics_cli.usd.stage import StageScene

            self._stage = StageScene.open(self.cfg.scene)
        return self._stage

    def camera_path(self) -> str:
        from semantics_cli.pipeline.encode import choose_camera

        st = self.stage()
        return choose_camera(st.cameras(), None, st.render_settings())

    def times(self, spec: str | None) -> list[float]:
        """Frames of a spec on the source stage ('quick': first and middle; 'every15')."""
        from semantics_cli.model.frames import parse_frames

        st = self.stage()
        a, b = float(st.start_time), float(st.end_time)
        if spec == "quick":
            return sorted({a, float(math.floor((a + b) / 2))})
        if spec == "every15":
            return parse_frames(f"{_label(a)}-{_label(b)}x15", a, b)
        return parse_frames(spec, a, b)

    def frame_spec(self, spec: str | None) -> str | None:
        """A spec the encoder understands (the pseudo specs expanded)."""
        if spec in ("quick", "every15"):
            return ",".join(_label(t) for t in self.times(spec))
        return spec

    def render_time(self) -> float:
        st = self.stage()
        if self.cfg.frame is not None:
            return float(self.cfg.frame)
        return 30.0 if st.start_time <= 30.0 <= st.end_time else float(st.start_time)

    def dir(self, name: str) -> Path:
        d = self.work / name
        d.mkdir(parents=True, exist_ok=True)
        return d


def _shaded_frame(stage, t: float, notes: list[str]):
    """The stage's FrameScene at ``t`` with its materials and lights, as ``scenesem render`` reads them."""
    frame = stage.frame(t)
    try:
        from semantics_cli.usd.shading import read_lights, read_materials
    except ImportError:
        note = "semantics_cli.usd.shading is not importable: rendered with the default material and no lights"
        if note not in notes:
            notes.append(note)
        return frame
    materials, mat_index = read_materials(stage.stage, stage.material_binding_paths(), t)
    lights, _ = read_lights(stage.stage, t)
    frame.materials = materials
    frame.material_index = mat_index
    frame.lights = lights
    return frame


# ====================================================================== 1. encode
def _section_encode(ctx: _Ctx, sec: SectionResult) -> None:
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene

    p = ctx.plan
    w, h = p.resolution
    frames_spec = ctx.frame_spec(p.encode_frames)
    work = ctx.dir("encode")
    table = Table(
        f"Encode of {Path(ctx.cfg.scene).name} at {w}×{h}, every frame of the run (baseline: bbox)",
        ["method", "N", "ms/frame", "× bbox", "whole run .usda (s)", "whole run .usdc (s)", "frames",
         "static rows reused", ".usda size", ".usdc size", "targets"],
    )
    base_ms: dict[int, float] = {}
    all_met = True
    for method in ("bbox", "edges", "exact"):  # loop over methods
        for n in p.encode_bits:
            runs = {}
            for ext in ("usda", "usdc"):
                out = work / f"{Path(ctx.cfg.scene).stem}.{method}.n{n}.{ext}"
                rep = encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=out, bits=n, method=method,
                                                frames=frames_spec, resolution=(w, h)))
                runs[ext] = (rep, out.stat().st_size)
            ms = min(runs[e][0].mean_frame_ms for e in runs)  # best of the two runs
            if method == "bbox":
                base_ms[n] = ms
            rep = runs["usdc"][0]
            whole = {e: runs[e][0].total_seconds for e in runs}
            sizes = {e: runs[e][1] for e in runs}
            variant = f"{method} N={n}"
            ctx.record("encode", variant, "ms_per_frame", ms, "ms")
            for e in runs:
                ctx.record("encode", variant, f"whole_run_seconds_{e}", whole[e], "s")
                ctx.record("encode", variant, f"layer_bytes_{e}", sizes[e], "B")
            ctx.record("encode", variant, "frames", len(rep.frames), "")
            ctx.record("encode", variant, "objects", rep.objects, "")
            ctx.record("encode", variant, "static_rows_reused", rep.reused_static, "")
            targets = []
            size_ok = max(sizes.values()) < 5 * (1 << 20)
            targets.append(f"size<5MB {_met(size_ok)}")
            if method == "exact" and n == 16:
                ok = max(whole.values()) < 3.0
                targets.append(f"run<3s {_met(ok)}")
                ctx.record("encode", variant, "target_whole_run_lt_3s", ok, "")
                all_met &= ok
            if method == "bbox":
                ok = max(whole.values()) < 1.0
                targets.append(f"run<1s {_met(ok)}")
                ctx.record("encode", variant, "target_whole_run_lt_1s", ok, "")
                all_met &= ok
            ctx.record("encode", variant, "target_layer_lt_5MB", size_ok, "")
            all_met &= size_ok
            table.rows.append([
                method, str(n), _f(ms), _f(ms / base_ms[n] if base_ms.get(n) else None, 2), _f(whole["usda"]),
                _f(whole["usdc"]), str(len(rep.frames)), _f(rep.reused_static), _bytes(sizes["usda"]),
                _bytes(sizes["usdc"]), "; ".join(targets),
            ])  # fmt: skip
    table.notes += [
        "ms/frame: best of the .usda and .usdc runs, per frame inside encode_scene (stage read, camera, coverage, "
        "codes); static objects under an unchanged camera reuse last frame's rows, as `scenesem encode` does.",
        "whole run: encode_scene from call to written layer, stage open included; not the interpreter start "
        "nor the pxr import (see the cold CLI row below).",
    ]
    sec.tables.append(table)
    if p.cold_cli:
        out = work / "cold_cli.exact.n16.usda"
        cmd = [sys.executable, "-m", "semantics_cli", "encode", str(ctx.cfg.scene), "-o", str(out), "--bits", "16",
               "--method", "exact", "--resolution", f"{w}x{h}"]
        t0 = _time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        dt = _time.perf_counter() - t0
        if proc.returncode == 0:
            ctx.record("encode", "cli exact N=16", "cold_process_seconds", dt, "s")
            sec.notes.append(f"Cold `scenesem encode --bits 16 --method exact` as a new process (interpreter, "
                             f"imports, stage open, {len(ctx.times(None))} frames, write): {dt:.2f} s.")
        else:
            err = (proc.stderr.strip().splitlines() or ["no output"])[-1]
            sec.notes.append(f"the cold CLI run failed (exit {proc.returncode}): {err}")
    sec.notes.append("All encode targets met." if all_met else "Some encode targets were missed (see the table).")


# ==================================================================== 2. coverage
def _section_coverage(ctx: _Ctx, sec: SectionResult) -> None:
    from semantics_cli.frameblock import coverage
    from semantics_cli.frameblock.codec import BlockGrid
    from semantics_cli.frameblock.visible import cover_visible
    from semantics_cli.render import make_accelerator

    p = ctx.plan
    w, h = p.resolution
    st = ctx.stage()
    cam_path = ctx.camera_path()
    times = ctx.times(p.coverage_frames)
    grid = BlockGrid(p.coverage_bits, "seed", w, h)
    methods = ("bbox", "edges", "exact", "visible@1", "visible@4", "visible@16")
    k = len(st.objects)
    inter = {m: np.zeros(k, np.int64) for m in methods}
    size_m = {m: np.zeros(k, np.int64) for m in methods}
    size_v = np.zeros(k, np.int64)
    secs = {m: [] for m in methods}
    update_secs = []
    accel = make_accelerator()
    for t in times:  # loop over frames
        frame = st.frame(t)
        cam = st.camera(cam_path, t, w, h)
        sets = {}
        for m in ("bbox", "edges", "exact"):
            t0 = _time.perf_counter()
            sets[m] = coverage.cover(frame, cam, grid, m)
            secs[m].append(_time.perf_counter() - t0)
        t0 = _time.perf_counter()
        accel.update(frame)
        update_secs.append(_time.perf_counter() - t0)
        for s in (1, 4, 16):
            t0 = _time.perf_counter()
            sets[f"visible@{s}"] = cover_visible(frame, cam, grid, accel, s)
            secs[f"visible@{s}"].append(_time.perf_counter() - t0 + update_secs[-1])
        ref = sets["visible@16"]
        size_v += ref.sum(axis=1)
        for m in methods:
            inter[m] += (sets[m] & ref).sum(axis=1)
            size_m[m] += sets[m].sum(axis=1)
    paths = st.objects
    table = Table(
        f"Coverage at {w}×{h}, N = {grid.bits} seed ({grid.cols}×{grid.rows} blocks), {len(times)} frames "
        f"({', '.join(_label(t) for t in times)}); reference: visible@16",
        ["method", "ms/frame", "precision", "recall", "worst precision (object)", "worst recall (object)",
         "blocks/object-frame", "Pareto"],
    )
    points = []
    for m in methods:
        mm, ii = size_m[m], inter[m]
        precision = ii.sum() / mm.sum() if mm.sum() else float("nan")
        recall = ii.sum() / size_v.sum() if size_v.sum() else float("nan")
        with np.errstate(invalid="ignore", divide="ignore"):
            po = np.where(mm > 0, ii / np.maximum(mm, 1), np.inf)
            ro = np.where(size_v > 0, ii / np.maximum(size_v, 1), np.inf)
        wp = int(np.argmin(po)) if np.isfinite(po).any() else None
        wr = int(np.argmin(ro)) if np.isfinite(ro).any() else None
        ms = 1e3 * float(np.mean(secs[m]))
        points.append((ms, precision, recall))
        variant = m
        ctx.record("coverage", variant, "ms_per_frame", ms, "ms")
        ctx.record("coverage", variant, "precision", float(precision), "")
        ctx.record("coverage", variant, "recall", float(recall), "")
        ctx.record("coverage", variant, "worst_object_precision", float(po[wp]) if wp is not None else None, "")
        ctx.record("coverage", variant, "worst_object_recall", float(ro[wr]) if wr is not None else None, "")
        ctx.record("coverage", variant, "worst_precision_object", paths[wp] if wp is not None else None, "")
        ctx.record("coverage", variant, "worst_recall_object", paths[wr] if wr is not None else None, "")
        ctx.record("coverage", variant, "blocks", int(mm.sum()), "")
        table.rows.append([
            m + (" (reference)" if m == "visible@16" else ""), _f(ms), f"{precision:.4f}", f"{recall:.4f}",
            f"{po[wp]:.3f} ({paths[wp].rsplit('/', 1)[-1]})" if wp is not None else "—",
            f"{ro[wr]:.3f} ({paths[wr].rsplit('/', 1)[-1]})" if wr is not None else "—",
            _f(mm.sum() / (len(times) * k), 3), "",
        ])  # fmt: skip
    front = pareto_mask(np.array(points), (True, False, False))
    for row, opt in zip(table.rows, front, strict=True):
        row[-1] = "★" if opt else ""
    table.notes += [
        "precision = Σ|M ∩ V| / Σ|M|, recall = Σ|M ∩ V| / Σ|V| over every (object, frame); worst = the object "
        "with the lowest value over the frames. V = blocks where one of 16 stratified sub-pixel rays hits the "
        "object first.",
        "ms/frame: the coverage alone, computed fresh every frame (no static reuse); visible includes the "
        f"accelerator update ({1e3 * float(np.mean(update_secs)):.1f} ms/frame). visible@1 samples pixel "
        "centres, which the 4×4 strata of visible@16 do not contain, so its precision can fall below 1.",
        "★ = Pareto-optimal in (time ↓, precision ↑, recall ↑).",
    ]
    sec.tables.append(table)
    sec.plot = {
        "file": "coverage.png", "title": f"Coverage methods at {w}×{h}, N={grid.bits} (vs visible@16)",
        "xlabel": "ms per frame", "ylabel": "precision (recall in labels)", "xlog": True, "ylog": False,
        "series": [{"label": "methods", "x": [pt[0] for pt in points], "y": [pt[1] for pt in points],
                    "names": [f"{m} (R={pt[2]:.3f})" for m, pt in zip(methods, points, strict=True)],
                    "pareto": [bool(v) for v in front]}],
    }  # fmt: skip


# ======================================================================== 3. bits
def _exact_matrix(blocks: list[np.ndarray], k: int, nb: int) -> np.ndarray:
    """(k, nb) bool from per-object block index arrays."""
    lengths = np.array([b.size for b in blocks], dtype=np.int64)
    out = np.zeros((k, nb), dtype=bool)
    if lengths.sum():
        obj = np.repeat(np.arange(k, dtype=np.int64), lengths)
        out[obj, np.concatenate(blocks).astype(np.int64)] = True
    return out


def _section_bits(ctx: _Ctx, sec: SectionResult) -> None:
    from semantics_cli.frameblock.codec import BlockGrid
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.usd import schema as usd_schema
    from semantics_cli.usd.stage import StageScene

    p = ctx.plan
    w, h = p.resolution
    frames_spec = ctx.frame_spec(p.bits_frames)
    work = ctx.dir("bits")
    table = Table(
        f"Bits × layout at {w}×{h}, exact coverage; ghosts measured against the exact :blocks sets "
        "(baseline: seed N = 8, the paper's)",
        ["N", "layout", "blocks", "block px (w×h)", "ghost ratio mean", "ghost ratio worst", "ghosts/claimed",
         ".usdc", "bytes/prim/frame", "encode ms/frame", "decode ms/frame", "Pareto"],
    )
    points = []
    labels = []
    for n in p.bits_list:  # loop over bit counts
        for layout in ("seed", "square"):
            variant = f"{layout} N={n}"
            try:
                grid = BlockGrid(n, layout, w, h)
            except ScenesemError as exc:
                table.rows.append([str(n), layout, "refused", str(exc), *([""] * 8)])
                ctx.record("bits", variant, "refused", str(exc), "")
                continue
            out = work / f"bits.{layout}.n{n}.usdc"
            rep = encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=out, bits=n, layout=layout,
                                            method="exact", frames=frames_spec, resolution=(w, h)))
            size = out.stat().st_size
            enc = usd_schema.read_encoding(StageScene.open(out).stage, None, with_blocks=True)
            k = len(enc.objects)
            grid.decode(enc.codes[0])  # warm the cached bit tables
            ratios, ghosts_total, claimed_total, not_claimed, dec_secs = [], 0, 0, 0, []
            worst = (-1.0, "", 0.0)
            for f, t in enumerate(enc.frames):  # loop over frames
                t0 = _time.perf_counter()
                claimed = grid.decode(enc.codes[f])
                dec_secs.append(_time.perf_counter() - t0)
                exact = _exact_matrix(enc.blocks[f], k, grid.num_blocks)
                ghosts = (claimed & ~exact).sum(axis=1)
                ncl = claimed.sum(axis=1)
                not_claimed += int((exact & ~claimed).sum())
                ghosts_total += int(ghosts.sum())
                claimed_total += int(ncl.sum())
                has = ncl > 0
                r = ghosts[has] / ncl[has]
                ratios.append(r)
                if r.size and r.max() > worst[0]:
                    j = int(np.flatnonzero(has)[np.argmax(r)])
                    worst = (float(r.max()), enc.objects[j], float(t))
            allr = np.concatenate(ratios) if ratios else np.zeros(0)
            mean_r = float(allr.mean()) if allr.size else float("nan")
            bpf = size / (k * len(enc.frames))
            dec_ms = 1e3 * float(np.mean(dec_secs))
            bw, bh = w / grid.cols, h / grid.rows
            for metric, value, unit in (
                ("cols", grid.cols, ""), ("rows", grid.rows, ""), ("block_width_px", bw, "px"),
                ("block_height_px", bh, "px"), ("ghost_ratio_mean", mean_r, ""), ("ghost_ratio_worst", worst[0], ""),
                ("ghost_ratio_worst_object", worst[1], ""), ("ghosts_per_claimed", ghosts_total / max(claimed_total, 1), ""),
                ("exact_blocks_not_claimed", not_claimed, ""), ("layer_bytes_usdc", size, "B"),
                ("bytes_per_prim_per_frame", bpf, "B"), ("encode_ms_per_frame", rep.mean_frame_ms, "ms"),
                ("decode_ms_per_frame", dec_ms, "ms"), ("frames", len(enc.frames), ""), ("objects", k, ""),
            ):  # fmt: skip
                ctx.record("bits", variant, metric, value, unit)
            if not_claimed:
                sec.notes.append(f"{variant}: {not_claimed} exact blocks are not claimed by their codes (a codec bug)")
            points.append((bw * bh, mean_r, bpf))
            labels.append((n, layout))
            table.rows.append([
                str(n) + (" (paper)" if (n, layout) == (8, "seed") else ""), layout, f"{grid.cols}×{grid.rows}",
                f"{bw:.1f}×{bh:.1f}", f"{mean_r:.3f}", f"{worst[0]:.3f}", f"{ghosts_total / max(claimed_total, 1):.3f}",
                _bytes(size), _f(bpf), _f(rep.mean_frame_ms), _f(dec_ms), "",
            ])  # fmt: skip
    if points:
        front = pareto_mask(np.array(points), (True, True, True))
        rows = [r for r in table.rows if r[2] != "refused"]
        for row, opt in zip(rows, front, strict=True):
            row[-1] = "★" if opt else ""
        sec.plot = {
            "file": "bits.png", "title": f"Bits and layout at {w}×{h}: block area vs ghosts",
            "xlabel": "block area (px²)", "ylabel": "mean ghost ratio (ghosts / claimed)", "xlog": True, "ylog": False,
            "series": [
                {"label": lay,
                 "x": [pt[0] for pt, lb in zip(points, labels, strict=True) if lb[1] == lay],
                 "y": [pt[1] for pt, lb in zip(points, labels, strict=True) if lb[1] == lay],
                 "names": [f"N={lb[0]}" for lb in labels if lb[1] == lay],
                 "pareto": [bool(o) for o, lb in zip(front, labels, strict=True) if lb[1] == lay]}
                for lay in ("seed", "square")
            ],
        }  # fmt: skip
    table.notes += [
        "ghost ratio = ghost blocks / claimed blocks of one object in one frame (claimed = every block whose r, g "
        "and b bits are set); mean and worst over (object, frame) pairs with a claim; ghosts/claimed is the total.",
        "bytes/prim/frame = the .usdc layer's size / (objects × frames); decode = BlockGrid.decode of every "
        "object's codes in one frame; encode = encode_scene's ms/frame (exact, static reuse).",
        "★ = Pareto-optimal in (block area ↓, mean ghost ratio ↓, bytes/prim/frame ↓).",
    ]
    sec.tables.append(table)


# ===================================================================== 4. render
def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    """RMSE of linear RGB (first three channels)."""
    d = a[..., :3].astype(np.float64) - b[..., :3].astype(np.float64)
    return float(np.sqrt(np.mean(d * d)))


def _rmse_tonemapped(a: np.ndarray, b: np.ndarray) -> float:
    """RMSE of Reinhard-tonemapped ``x / (1 + x)`` RGB (less dominated by fireflies)."""
    x = np.maximum(a[..., :3].astype(np.float64), 0.0)
    y = np.maximum(b[..., :3].astype(np.float64), 0.0)
    d = x / (1.0 + x) - y / (1.0 + y)
    return float(np.sqrt(np.mean(d * d)))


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


def _fallback_render_bench(ctx: _Ctx, frame, cam, table: Table, pool) -> float:
    """(a)-(c) measured with the public renderer API when ``render/bench.py`` is absent.

    (a) is then scenesem's ``Accelerator.intersect`` on the pixel-centre camera
    rays (embreex behind our wrapper: a lower bound of the raw ceiling).
    """
    from semantics_cli.frameblock import coverage
    from semantics_cli.frameblock.codec import BlockGrid
    from semantics_cli.render import RenderConfig, make_accelerator, render_frame
    from semantics_cli.render.camera import generate_camera_rays

    p = ctx.plan
    n = cam.width * cam.height
    accel = make_accelerator(frame)
    rays = generate_camera_rays(cam, np.arange(n, dtype=np.int64), np.array([0.5, 0.5]))
    best = math.inf
    for _ in range(3):  # best of three
        t0 = _time.perf_counter()
        accel.intersect(rays.origins, rays.directions, rays.tmax)
        best = min(best, _time.perf_counter() - t0)
    ceiling = n / best
    grid = BlockGrid(16, "seed", cam.width, cam.height) if cam.width >= 32 and cam.height >= 32 else None
    codes = grid.encode(coverage.cover_exact(frame, cam, grid)) if grid is not None else \
        np.arange(3 * frame.num_objects, dtype=np.uint64).reshape(-1, 3)
    mask = render_frame(frame, cam, RenderConfig(spp=1, aovs=frozenset({"object_id"}), seed=ctx.cfg.seed),
                        accel=accel, object_masks=codes)
    mask_rate = n / mask.stats.seconds
    rc = RenderConfig(spp=p.beauty_spp, max_depth=8, seed=ctx.cfg.seed, workers=p.workers,
                      aovs=frozenset({"beauty"}), filter="gaussian")
    warm = RenderConfig(spp=1, max_depth=1, workers=p.workers, aovs=frozenset({"beauty"}))
    render_frame(frame, cam, warm, accel=accel, pool=pool)  # workers build their accelerators here
    s = render_frame(frame, cam, rc, accel=accel, pool=pool).stats
    ratio = mask_rate / ceiling
    rows = (
        ("(a) Accelerator.intersect, pixel-centre rays, one call", "closest_hit_rays_per_second", ceiling, "rays/s"),
        ("(b) mask + id pass (render_frame, 1 spp, 1 worker)", "mask_pass_rays_per_second", mask_rate, "rays/s"),
        ("(b) / (a)", "mask_pass_ratio", ratio, ""),
        (f"(c) path tracing {p.beauty_spp} spp, depth 8, {p.workers} worker(s)", "beauty_samples_per_second",
         s.samples_per_second, "samples/s"),
        ("(c) seconds", "beauty_seconds", s.seconds, "s"),
        ("(c) intersection (summed over workers)", "intersect_seconds", s.intersect_seconds, "s"),
        ("(c) shading", "shading_seconds", s.shading_seconds, "s"),
        ("(c) overhead (camera rays, film, set-up)", "overhead_seconds", s.overhead_seconds, "s"),
        ("(c) rays (closest + shadow) per second", "rays_per_second", s.rays_per_second, "rays/s"),
        ("(c) rays per camera sample", "rays_per_sample", (s.closest_rays + s.shadow_rays) / max(s.samples, 1), ""),
    )  # fmt: skip
    table.columns = ["measurement", "value", "unit"]
    for label, key, value, unit in rows:
        ctx.record("render", "render_frame", key, value, unit)
        table.rows.append([label, _mega(value) if unit.endswith("/s") else _f(value), unit])
    ok_b, ok_c = ratio >= 0.7, s.samples_per_second >= 1e6
    ctx.record("render", "render_frame", "target_mask_ratio_ge_0.7", ok_b, "")
    ctx.record("render", "render_frame", "target_ge_1M_samples_per_second", ok_c, "")
    table.notes += [
        f"targets: (b) ≥ 70% of (a): {_met(ok_b)}; (c) ≥ 1.0 M samples/s: {_met(ok_c)}.",
        "Measured with the public renderer API because semantics_cli.tools.render_bench is absent: (a) goes through "
        "scenesem's accelerator wrapper, so it is a lower bound of the raw embreex ceiling.",
    ]
    return s.samples_per_second


def _section_render(ctx: _Ctx, sec: SectionResult) -> None:
    from semantics_cli.render import RenderPool

    p = ctx.plan
    st = ctx.stage()
    t = ctx.render_time()
    frame = _shaded_frame(st, t, sec.notes)
    tri = int(frame.triangles.shape[0])
    sec.notes.append(f"Frame {_label(t)} of {Path(ctx.cfg.scene).name}: {frame.num_objects} objects, {tri:,} triangles, "
                     f"{len(frame.materials)} materials, {len(frame.lights)} lights; {p.workers} render worker(s) "
                     "(one pool of worker processes, started once, for every render below).")
    pool = RenderPool(p.workers) if p.workers > 1 else None
    try:
        _render_throughput(ctx, sec, frame, t, pool)
        _render_trade(ctx, sec, frame, t, pool)
    finally:
        if pool is not None:
            pool.close()


def _render_throughput(ctx: _Ctx, sec: SectionResult, frame, t: float, pool) -> None:
    """(a)-(c): render/bench.py's numbers (or the fallback), with the peers' reference numbers beside them."""
    p = ctx.plan
    st = ctx.stage()
    bw, bh = p.beauty_resolution
    cam = st.camera(ctx.camera_path(), t, bw, bh)
    try:
        from semantics_cli.tools.render_bench import run_render_bench
    except ImportError as exc:
        run_render_bench = None
        sec.notes.append(f"semantics_cli.tools.render_bench is not importable ({exc}): (a)-(c) measured with the "
                         "public renderer API instead")
    sps = None
    if run_render_bench is not None:
        import inspect

        params = inspect.signature(run_render_bench).parameters
        wanted = {"workers": p.workers, "quick": ctx.cfg.quick, "beauty_spp": p.beauty_spp,
                  "beauty_size": (bw, bh), "reference_spp": 0}  # (d) is measured by the trade below
        if ctx.cfg.quick:
            wanted["raw_size"] = (bw, bh)
        kwargs = {k: v for k, v in wanted.items() if k in params}
        try:
            raw = run_render_bench(frame, cam, **kwargs)
        except Exception as exc:  # noqa: BLE001 - fall back to the public API, say why
            sec.notes.append(f"run_render_bench failed ({_one_line(exc)}): (a)-(c) measured with the public API")
            run_render_bench = None
        else:
            for key, value in _flatten(raw):
                ctx.record("render", "render_bench", key, value, _unit_of(key))
            sps = _render_bench_tables(ctx, sec, raw)
    if run_render_bench is None:
        table = Table(f"(a) Embree ceiling, (b) mask+id pass, (c) path tracing at {bw}×{bh}, max depth 8",
                      ["measurement", "value", "unit"])
        sps = _fallback_render_bench(ctx, frame, cam, table, pool)
        sec.tables.append(table)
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


def _render_bench_tables(ctx: _Ctx, sec: SectionResult, raw: dict) -> float | None:
    """Tables (a)/(b) and (c) from run_render_bench's dict; returns the best beauty samples/s."""
    p = ctx.plan
    emb, mask, beauty = raw.get("raw_embree", {}), raw.get("mask_pass", {}), raw.get("beauty", {})
    w = p.workers

    def pick(d: dict, *names):
        for n in names:
            if n in d:
                return d[n]
        return None

    a1, a2 = pick(emb, "rays_per_second_1_thread"), pick(emb, f"rays_per_second_{w}_threads", "rays_per_second_2_threads")
    b1, b2 = pick(mask, "rays_per_second_1_worker"), pick(mask, f"rays_per_second_{w}_workers")
    f1, f2 = pick(mask, "fraction_of_raw_1_thread"), pick(mask, f"fraction_of_raw_{w}_threads")
    ab = Table(f"(a) raw embreex ceiling vs (b) the mask+id pass: pixel-centre camera rays, {_f(emb.get('rays'))} rays "
               f"(hit fraction {_f(emb.get('hit_fraction'))})",
               ["measurement", "1 thread / 1 worker", f"2 threads (a) / {w} worker processes (b)", "target"])
    ab.rows.append(["(a) raw embreex closest hit (baseline)", _mega(a1) + " rays/s", _mega(a2) + " rays/s", "—"])
    ab.rows.append(["(b) mask + id pass (render_frame, 1 spp)", _mega(b1) + " rays/s", _mega(b2) + " rays/s", ""])
    ok = None if f1 is None else bool(max(f1, f2 or 0) >= 0.7)
    ab.rows.append(["(b) / (a)", _f(f1), _f(f2), f"≥ 0.70: {_met(ok)}"])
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
        c.rows.append([name.replace("_", " "), f"{(rate or 0) / 1e6:.3f}", _f(st.get("seconds")),
                       _f(st.get("intersect_seconds")), _f(st.get("shading_seconds")), _f(st.get("overhead_seconds")),
                       _f(st.get("closest_rays_per_sample")), _f(st.get("shadow_rays_per_sample")),
                       f"{(st.get('rays_per_second') or 0) / 1e6:.2f}", _met(rate is not None and rate >= 1e6)])
    for name, variant, _, rate in PEER_REFERENCE[:4]:
        c.rows.append([f"[earlier, peers.md] {name} {variant}", rate.replace(" samples/s", ""), *(["—"] * 7), ""])
    ok_c = best is not None and best >= 1e6
    ctx.record("render", "render_bench", "target_ge_1M_samples_per_second", ok_c, "")
    c.notes.append(f"best of this run: {(best or 0) / 1e6:.3f} M samples/s; target ≥ 1.0 M: {_met(ok_c)}. "
                   "Rows marked [earlier] are peers measured before on this machine (peers.md), not in this run.")
    rss = raw.get("peak_rss_mib", {})
    if rss:
        c.notes.append("peak RSS: " + ", ".join(f"{k} {v:.0f} MiB" for k, v in rss.items()))
    sec.tables.append(c)
    return best


def _error_stats(img: np.ndarray, ref: np.ndarray) -> dict:
    """Linear RMSE, its share from the worst 0.1% of pixels, the RMSE without them, tonemapped RMSE."""
    d = img[..., :3].astype(np.float64) - ref[..., :3].astype(np.float64)
    per_pixel = np.sort(np.sum(d * d, axis=-1).ravel())
    n = per_pixel.size
    top = max(1, int(math.ceil(1e-3 * n)))
    total = float(per_pixel.sum())
    kept = per_pixel[: n - top]
    return {
        "rmse": math.sqrt(total / (3 * n)),
        "firefly_share": float(per_pixel[n - top:].sum() / total) if total > 0 else 0.0,
        "rmse_trimmed": math.sqrt(float(kept.sum()) / (3 * max(kept.size, 1))),
        "rmse_tonemapped": _rmse_tonemapped(img, ref),
    }


def _render_trade(ctx: _Ctx, sec: SectionResult, frame, t: float, pool) -> None:
    """(d): render time against RMSE to a converged reference, over spp and max depth."""
    from semantics_cli.render import RenderConfig, render_frame

    p = ctx.plan
    rw, rh = p.render_resolution
    cam_t = ctx.stage().camera(ctx.camera_path(), t, rw, rh)

    def render(spp: int, depth: int, seed: int):
        rc = RenderConfig(spp=spp, max_depth=depth, seed=seed, frame_index=int(round(t * 1000)),
                          workers=p.workers, aovs=frozenset({"beauty"}), filter="gaussian")
        return render_frame(frame, cam_t, rc, pool=pool)

    half = max(1, p.reference_spp // 2)
    ref_a = render(half, p.reference_depth, ctx.cfg.seed + 1001)
    ref_b = render(half, p.reference_depth, ctx.cfg.seed + 2002)
    reference = 0.5 * (ref_a.beauty.astype(np.float64) + ref_b.beauty.astype(np.float64))
    floors = {k: 0.5 * v for k, v in _error_stats(ref_a.beauty, ref_b.beauty).items() if k != "firefly_share"}
    ref_seconds = ref_a.stats.seconds + ref_b.stats.seconds
    mean_level = float(np.mean(reference[..., :3]))
    ctx.reference = {"image": reference, "spp": 2 * half, "depth": p.reference_depth, "size": (rw, rh), "time": t}
    for key, value, unit in (("spp", 2 * half, ""), ("max_depth", p.reference_depth, ""), ("seconds", ref_seconds, "s"),
                             ("noise_floor_rmse", floors["rmse"], ""), ("noise_floor_rmse_tonemapped",
                              floors["rmse_tonemapped"], ""), ("mean_linear_value", mean_level, "")):  # fmt: skip
        ctx.record("render", "reference", key, value, unit)
    trade = Table(
        f"(d) Render time vs error at {rw}×{rh} against a {2 * half}-spp, max depth {p.reference_depth} reference "
        f"(the baseline; its own noise ≈ {floors['rmse']:.3g} linear / {floors['rmse_tonemapped']:.3g} tonemapped "
        f"RMSE; mean linear pixel value {mean_level:.3g})",
        ["sweep", "spp", "max depth", "seconds", "M samples/s", "RMSE tonemapped", "RMSE linear",
         "share of worst 0.1% px", "RMSE linear w/o them", "Pareto"],
    )
    runs = [("spp", spp, p.trade_depth) for spp in p.spps] + [("depth", p.depth_spp, d) for d in p.depths]
    points, kinds, stats = [], [], []
    for kind, spp, depth in runs:  # loop over render settings
        r = render(spp, depth, ctx.cfg.seed)
        es = _error_stats(r.beauty, reference)
        stats.append(es)
        points.append((r.stats.seconds, es["rmse_tonemapped"]))
        kinds.append((kind, spp, depth, r.stats.samples_per_second))
        variant = f"spp={spp} depth={depth}"
        ctx.record("render", variant, "seconds", r.stats.seconds, "s")
        ctx.record("render", variant, "samples_per_second", r.stats.samples_per_second, "samples/s")
        for key, value in es.items():
            ctx.record("render", variant, key, value, "")
    front = pareto_mask(np.array(points), (True, True))
    for (secs, _), (kind, spp, depth, sps), es, opt in zip(points, kinds, stats, front, strict=True):
        trade.rows.append([kind, str(spp), str(depth), _f(secs), f"{sps / 1e6:.2f}", f"{es['rmse_tonemapped']:.4f}",
                           f"{es['rmse']:.4g}", f"{100 * es['firefly_share']:.0f}%", f"{es['rmse_trimmed']:.4g}",
                           "★" if opt else ""])
    trade.notes += [
        f"The spp sweep runs at max depth {p.trade_depth} (the default), the depth sweep at {p.depth_spp} spp; both "
        f"against one reference made of two {half}-spp halves with other seeds (noise floor = error(half A, half B)/2; "
        f"reference time {ref_seconds:.1f} s). Gaussian pixel filter; RMSE over every pixel and RGB channel.",
        "RMSE tonemapped = RMSE of Reinhard x/(1+x) values, the measure the Pareto front and the plot use. On this "
        "scene the error is dominated by rare, very bright samples (paths that reach the small, bright sphere light "
        "through glass: only BSDF sampling finds them): linear RMSE swings with the few pixels that got one (see "
        "the share of the worst 0.1% of pixels and the RMSE without them), and while such samples are rarer than "
        "1 per pixel but brighter than the spp count, more samples put one into more pixels, so even the "
        "tonemapped error can grow with spp. Neither converges in this range; the reference's own noise floor "
        "says how far it is from converged.",
        f"Resolution {rw}×{rh} (not 640×360) so that the {2 * half}-spp reference fits in a few minutes.",
        "★ = Pareto-optimal in (seconds ↓, tonemapped RMSE ↓).",
    ]
    sec.tables.append(trade)

    def series(kind: str, label: str) -> dict:
        sel = [i for i, kd in enumerate(kinds) if kd[0] == kind]
        return {"label": label, "x": [points[i][0] for i in sel], "y": [points[i][1] for i in sel],
                "names": [f"{kinds[i][1]} spp" if kind == "spp" else f"depth {kinds[i][2]}" for i in sel],
                "pareto": [bool(front[i]) for i in sel]}

    sec.plot = {
        "file": "render.png", "title": f"Render time vs error at {rw}×{rh} (reference {2 * half} spp, depth {p.reference_depth})",
        "xlabel": "render seconds", "ylabel": "RMSE of tonemapped x/(1+x)", "xlog": True, "ylog": True,
        "series": [series("spp", f"spp sweep (depth {p.trade_depth})"), series("depth", f"depth sweep ({p.depth_spp} spp)")],
        "hline": {"y": floors["rmse_tonemapped"], "label": "reference noise floor"},
    }  # fmt: skip


# ==================================================================== 5. storage
def _random_codes(rng: np.random.Generator, n: int, size: int) -> np.ndarray:
    """(size, size, 3) uint64 codes of ``n`` bits: edge values, single bits, then random words."""
    full = (1 << n) - 1
    flat = rng.integers(0, 1 << n, size=size * size * 3, dtype=np.uint64, endpoint=False) if n < 64 else \
        rng.integers(0, np.iinfo(np.uint64).max, size=size * size * 3, dtype=np.uint64, endpoint=True)
    special = [0, 1, full, full - 1, 1 << (n - 1), full >> 1] + [1 << b for b in range(n)]
    special = np.array(special, dtype=np.uint64)
    m = min(special.size, flat.size)
    flat[:m] = special[:m]
    return flat.reshape(size, size, 3)


def _decode_unit(values: np.ndarray, n: int) -> np.ndarray:
    """rint(v * (2^n - 1)) in float64 -> uint64, saturating where it leaves the uint64 range."""
    scaled = np.rint(values.astype(np.float64) * float((1 << n) - 1))
    ok = np.isfinite(scaled) & (scaled >= 0) & (scaled < 2.0**64)
    out = np.full(values.shape, np.iinfo(np.uint64).max, dtype=np.uint64)
    out[ok] = scaled[ok].astype(np.uint64)
    return out


def _storage_round_trip(kind: str, codes: np.ndarray, n: int, path: Path) -> tuple[np.ndarray, int]:
    """Write ``codes`` in one storage, read it back as decode does; returns (decoded, file bytes)."""
    from semantics_cli.io import exr, images
    from semantics_cli.model import aovs

    full = float((1 << n) - 1)
    unit = codes.astype(np.float64) / full
    if kind == "EXR UINT":
        part = exr.ExrPart(aovs.PART_MASK, aovs.mask_channels(n), aovs.split_words(codes, n), "uint")
        exr.write_exr(path, [part])
        back = exr.read_exr(path)[aovs.PART_MASK].select(aovs.mask_channels(n))  # by name: EXR sorts channels
        out = aovs.join_words(back, n)
    elif kind in ("EXR FLOAT", "EXR HALF"):
        dtype, storage = (np.float32, "float") if kind == "EXR FLOAT" else (np.float16, "half")
        part = exr.ExrPart(aovs.PART_AUX, aovs.PREVIEW_CHANNELS, unit.astype(dtype), storage)
        exr.write_exr(path, [part])
        back = exr.read_exr(path)[aovs.PART_AUX].select(aovs.PREVIEW_CHANNELS)
        out = _decode_unit(back, n)
    else:  # PNG 8 / PNG 16
        dtype = np.uint8 if kind == "PNG 8-bit" else np.uint16
        top = float(np.iinfo(dtype).max)
        images.write_png(path, np.rint(unit * top).astype(dtype))
        back, _ = images.read_image_any(path)
        out = _decode_unit(back[..., :3].astype(np.float64) / top, n)
    return out, path.stat().st_size


def _decode_accepts(kind: str, n: int) -> bool:
    """Does semantics_cli.pipeline.decode accept this storage for n bits (its declared limit)?"""
    from semantics_cli.errors import DecodeError
    from semantics_cli.pipeline.decode import codes_from_samples

    if kind == "EXR UINT":
        return True  # the UINT part holds 64 bits in two words (aovs.mask_words)
    dtype = {"EXR FLOAT": np.float32, "EXR HALF": np.float16, "PNG 8-bit": np.uint8, "PNG 16-bit": np.uint16}[kind]
    try:
        codes_from_samples(np.zeros((1, 1, 3), dtype=dtype), n, kind)
    except DecodeError:
        return False
    return True


def _section_storage(ctx: _Ctx, sec: SectionResult) -> None:
    p = ctx.plan
    work = ctx.dir("storage")
    rng = np.random.default_rng(ctx.cfg.seed)
    kinds = (("EXR UINT", "exr"), ("EXR FLOAT", "exr"), ("EXR HALF", "exr"), ("PNG 8-bit", "png"), ("PNG 16-bit", "png"))
    table = Table(
        f"Largest N that round-trips exactly ({p.storage_size}×{p.storage_size} px × 3 random codes per n, "
        f"every n = 1..64 tried; baseline: EXR UINT)",
        ["storage", "largest exact N (multiple of 4)", "largest exact n (any)", "first failing N", "wrong codes there",
         "bytes/px at largest N", "decode accepts up to N", "agrees", "Pareto"],
    )
    points = []
    for kind, ext in kinds:  # loop over storages
        exact_ns, wrong_of, size_at = [], {}, {}
        for n in p.storage_bits:  # loop over bit counts (every n, not only the codec's multiples of 4)
            codes = _random_codes(rng, n, p.storage_size)
            out, nbytes = _storage_round_trip(kind, codes, n, work / f"{kind.replace(' ', '_')}.n{n}.{ext}")
            wrong_of[n] = float(np.mean(out != codes))
            ctx.record("storage", kind, f"wrong_fraction_n{n}", wrong_of[n], "")
            size_at[n] = nbytes
            if wrong_of[n] == 0.0:
                exact_ns.append(n)
        valid = [n for n in exact_ns if n % 4 == 0]  # the codec's N
        largest = max(valid) if valid else None
        largest_any = max(exact_ns) if exact_ns else None
        fails4 = [n for n in p.storage_bits if n % 4 == 0 and wrong_of[n] > 0]
        first_fail = fails4[0] if fails4 else None
        contiguous = largest_any is not None and exact_ns == [b for b in p.storage_bits if b <= largest_any]
        accepts = [n for n in p.storage_bits if n % 4 == 0 and _decode_accepts(kind, n)]
        limit = max(accepts) if accepts else None
        agrees = limit == largest
        ctx.record("storage", kind, "largest_exact_bits", largest, "bits")
        ctx.record("storage", kind, "largest_exact_bits_any_n", largest_any, "bits")
        ctx.record("storage", kind, "first_failing_bits", first_fail, "bits")
        ctx.record("storage", kind, "decode_accepts_up_to_bits", limit, "bits")
        ctx.record("storage", kind, "decode_limit_agrees", agrees, "")
        bpp = size_at[largest] / (p.storage_size**2) if largest else None
        ctx.record("storage", kind, "bytes_per_pixel_at_largest", bpp, "B")
        if not contiguous and largest_any is not None:
            sec.notes.append(f"{kind}: exact for n = {exact_ns}, not every n up to {largest_any}")
        points.append((bpp if bpp is not None else float("nan"), float(largest or 0)))
        table.rows.append([
            kind, str(largest) if largest else "none", str(largest_any) if largest_any else "none",
            str(first_fail) if first_fail else "— (all exact)",
            f"{100 * wrong_of[first_fail]:.1f}%" if first_fail else "—", _f(bpp),
            str(limit) if limit else "none", "yes" if agrees else "**no**", "",
        ])  # fmt: skip
    front = pareto_mask(np.array(points), (True, False))
    for row, opt in zip(table.rows, front, strict=True):
        row[-1] = "★" if opt else ""
    table.notes += [
        "Written with semantics_cli.io.exr (write_exr / write_png, zip compression), read back with read_exr / "
        "read_image_any as decode does; float and PNG storages hold the paper's shader colour code/(2^N−1) "
        "(PNG: rounded to the 8/16-bit range) and decode as rint(v·(2^N−1)); UINT holds the code itself, two "
        "32-bit words per channel above N = 32.",
        "Codes per N: 0, 1, 2^N−1, 2^N−2, 2^(N−1), every single bit, then uniform random N-bit words.",
        "'decode accepts' = the limit semantics_cli.pipeline.decode enforces before decoding (codes_from_samples); "
        "'agrees' = it equals the measured largest exact N.",
        "★ = Pareto-optimal in (bytes/px ↓, largest exact N ↑); bytes/px of random codes (a worst case for compression).",
    ]
    sec.tables.append(table)
    sec.plot = {
        "file": "storage.png", "title": "Mask storage: size vs the largest exact N",
        "xlabel": "bytes per pixel (random codes, at the largest exact N)", "ylabel": "largest exact N (bits)",
        "xlog": False, "ylog": False,
        "series": [{"label": "storages", "x": [pt[0] for pt in points], "y": [pt[1] for pt in points],
                    "names": [k for k, _ in kinds], "pareto": [bool(v) for v in front]}],
    }  # fmt: skip


# ===================================================================== 6. decode
def _render_exr(encoded: Path, pattern: str, t: float, spp: int, workers: int, notes: list[str]) -> Path:
    """Render frame ``t`` of an encoded stage to one EXR as ``scenesem render`` does; returns its path."""
    from semantics_cli.pipeline.render import RenderJobConfig, RenderSession

    jcfg = RenderJobConfig(scene=encoded, output=pattern, frames=_label(t), spp=spp, workers=workers)
    session = RenderSession(jcfg)
    try:
        return session.render(t).path
    except ImportError:
        # the shading reader is not there yet: the same parts, without materials and lights
        from semantics_cli.io.exr import write_exr
        from semantics_cli.pipeline.render import build_parts
        from semantics_cli.render import RenderConfig, render_frame

        plan, stage = session.plan, session.stage
        frame = _shaded_frame(stage, t, notes)
        camera = stage.camera(plan.camera, t, plan.width, plan.height, plan.conform)
        codes = plan.code_rows[plan.encoding.frame_index(t)] if plan.code_rows is not None else None
        rc = RenderConfig(spp=spp, max_depth=jcfg.max_depth, seed=jcfg.seed, frame_index=int(round(t * 1000)),
                          workers=workers, filter=jcfg.filter)
        result = render_frame(frame, camera, rc, object_masks=codes)
        path = session.output_path(t)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_exr(path, build_parts(result, plan, jcfg, t, stage.objects, codes))
        return path


def _section_decode(ctx: _Ctx, sec: SectionResult) -> None:
    from semantics_cli.io import exr
    from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence, read_mask
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene

    p = ctx.plan
    w, h = p.resolution
    t = ctx.render_time()
    work = ctx.dir("decode")
    stem = Path(ctx.cfg.scene).stem
    encoded = work / f"{stem}.encoded.usda"
    encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=encoded, bits=p.decode_bits, method="exact",
                              frames=_label(t), resolution=(w, h)))
    pattern = str(work / "renders" / f"{stem}.####.exr")
    exr_path = _render_exr(encoded, pattern, t, 1, p.workers, sec.notes)
    out_pattern = str(work / "semantics" / f"{stem}.####.json")
    keys = ("read", "scene", "verify", "semantics", "write")
    per = {k: [] for k in keys}
    calls, reads, masks, statuses = [], [], [], []
    for _ in range(p.decode_repeats):  # loop over repeats
        t0 = _time.perf_counter()
        exr.read_exr(exr_path)
        reads.append(_time.perf_counter() - t0)
        t0 = _time.perf_counter()
        read_mask(exr_path, p.decode_bits)
        masks.append(_time.perf_counter() - t0)
        t0 = _time.perf_counter()
        rep = decode_sequence(DecodeConfig(encoded=encoded, renders=pattern, output=out_pattern))
        calls.append(_time.perf_counter() - t0)
        fo = rep.frames[0]
        if fo.error:
            raise ScenesemError(f"decode of frame {_label(t)} failed: {fo.error}")
        statuses.append(fo.status)
        for k in keys:
            per[k].append(float(fo.seconds.get(k, 0.0)))
    med = {k: float(np.median(v)) for k, v in per.items()}
    frame_total = sum(med.values())
    table = Table(
        f"Decode of one {w}×{h} frame at N = {p.decode_bits} ({p.decode_repeats} run(s), medians; "
        f"baseline: reading the EXR alone)",
        ["step", "seconds", "share"],
    )
    labels = {"read": "read (EXR mask part + header checks)", "scene": "scene (stage frame + camera)",
              "verify": "verification (attribution, block checks)", "semantics": "semantics (per-object statistics)",
              "write": "JSON write (text + atomic rename)"}
    for k in keys:
        table.rows.append([labels[k], _f(med[k]), f"{100 * med[k] / frame_total:.0f}%" if frame_total else "—"])
        ctx.record("decode", "frame", f"{k}_seconds", med[k], "s")
    ok = frame_total < 0.5
    table.rows.append(["**per frame (sum)**", _f(frame_total), _met(ok) + " (< 0.5 s)"])
    table.rows.append(["baseline: exr.read_exr of every part", _f(float(np.median(reads))), ""])
    table.rows.append(["baseline: decode.read_mask alone", _f(float(np.median(masks))), ""])
    table.rows.append(["decode_sequence call (stage open, encoding read, index)", _f(float(np.median(calls))), ""])
    ctx.record("decode", "frame", "frame_seconds", frame_total, "s")
    ctx.record("decode", "frame", "target_lt_0.5s", ok, "")
    ctx.record("decode", "read_exr", "seconds", float(np.median(reads)), "s")
    ctx.record("decode", "read_mask", "seconds", float(np.median(masks)), "s")
    ctx.record("decode", "decode_sequence", "seconds", float(np.median(calls)), "s")
    ctx.record("decode", "frame", "status", statuses[-1], "")
    ctx.record("decode", "frame", "exr_bytes", exr_path.stat().st_size, "B")
    table.notes.append(f"Render: frame {_label(t)}, 1 spp, every AOV ({_bytes(exr_path.stat().st_size)} EXR); "
                       f"decode status: {statuses[-1]}.")
    sec.tables.append(table)


# ==================================================================== 7. scaling
def _section_scaling(ctx: _Ctx, sec: SectionResult) -> None:
    from semantics_cli.pipeline.decode import decode_frame_files
    from semantics_cli.pipeline.encode import encode_scene
    from semantics_cli.pipeline.render import RenderSession
    from semantics_cli.pipeline.run import RunConfig, run_pipeline

    p = ctx.plan
    st = ctx.stage()
    a = float(st.start_time)
    n = p.scaling_frames
    spec = f"{_label(a)}-{_label(a + n - 1)}"
    w, h = p.scaling_resolution
    run_options = dict(frames=spec, encode=dict(resolution=(w, h)), render=dict(spp=p.scaling_spp))
    run_cfg = RunConfig.of(Path(ctx.cfg.scene), ctx.work, **run_options)
    # the same frames rendered and decoded alone in this process (stage open, accelerator and decoder warm),
    # before and after the Dask runs, as the baseline of the per-task overhead
    alone_dir = ctx.dir("scaling_alone")
    enc = alone_dir / "alone.encoded.usda"
    encode_scene(replace(run_cfg.encode, output=enc))
    session = RenderSession(replace(run_cfg.render, scene=enc, output=str(alone_dir / "f.####.exr")))
    json_pattern = str(alone_dir / "f.####.json")
    probe = [a + i for i in range(1, min(n, 4))] or [a]

    def alone_times() -> list[float]:
        out = []
        for t in probe:  # loop over a few frames
            t0 = _time.perf_counter()
            res = session.render(t)
            decode_frame_files(encoded=enc, exr=res.path, output=json_pattern, time=t)
            out.append(_time.perf_counter() - t0)
        return out

    warm = session.render(a)
    decode_frame_files(encoded=enc, exr=warm.path, output=json_pattern, time=a)
    before = alone_times()
    runs = {}
    saved_env = dict(os.environ)  # a LocalCluster's nanny writes its pre-spawn environment into this process
    try:
        for workers in (1, 2):  # loop over worker counts
            out = ctx.work / f"scaling_{workers}w"
            rep = run_pipeline(RunConfig.of(Path(ctx.cfg.scene), out, workers=workers, **run_options))
            failed = [f for f in rep.frames if f.status == "failed"]
            if failed:
                raise ScenesemError(f"scenesem run with {workers} worker(s): {len(failed)} frames failed, "
                                    f"e.g. {failed[0].error}")
            runs[workers] = rep
    finally:
        os.environ.clear()
        os.environ.update(saved_env)
    after = alone_times()
    try:
        import dask

        pre_spawn = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    except ImportError:
        pre_spawn = {}
    alone = float(np.median(before + after))
    table = Table(
        f"`scenesem run` of {n} frames at {w}×{h}, {p.scaling_spp} spp (LocalCluster, one single-threaded worker "
        f"process per worker); baseline: 1 worker",
        ["workers", "wall (s)", "encode (s)", "frames wall (s)", "speed-up", "cluster start (s)",
         "submit→last result (s)", "speed-up (frames only)", "task median (s)", "frames/s"],
    )
    base = runs[1]
    for workers, rep in runs.items():
        frames_wall = rep.wall_seconds - rep.encode_seconds
        tasks = [f.task_seconds for f in rep.frames if f.status == "done"]
        sp = (base.wall_seconds - base.encode_seconds) / frames_wall if frames_wall > 0 else None
        ctx.record("scaling", f"{workers} workers", "wall_seconds", rep.wall_seconds, "s")
        ctx.record("scaling", f"{workers} workers", "encode_seconds", rep.encode_seconds, "s")
        ctx.record("scaling", f"{workers} workers", "speedup_vs_1", sp, "×")
        ctx.record("scaling", f"{workers} workers", "task_median_seconds", float(np.median(tasks)), "s")
        sp_frames = base.frames_seconds / rep.frames_seconds if rep.frames_seconds > 0 else None
        ctx.record("scaling", f"{workers} workers", "cluster_seconds", rep.cluster_seconds, "s")
        ctx.record("scaling", f"{workers} workers", "frames_seconds", rep.frames_seconds, "s")
        ctx.record("scaling", f"{workers} workers", "speedup_frames_only_vs_1", sp_frames, "×")
        table.rows.append([str(workers), _f(rep.wall_seconds), _f(rep.encode_seconds), _f(frames_wall),
                           _f(sp, 3) + "×" if sp else "—", _f(rep.cluster_seconds), _f(rep.frames_seconds),
                           _f(sp_frames, 3) + "×" if sp_frames else "—",
                           _f(float(np.median(tasks))), _f(n / frames_wall)])
    sp2 = (base.wall_seconds - base.encode_seconds) / (runs[2].wall_seconds - runs[2].encode_seconds)
    ok = sp2 >= 1.7
    ctx.record("scaling", "2 workers", "target_speedup_ge_1.7", ok, "")
    tasks1 = [f.task_seconds for f in base.frames if f.status == "done"]
    in_task = float(np.median(tasks1))
    per_task_wall = (base.wall_seconds - base.encode_seconds) / n
    ctx.record("scaling", "alone", "frame_seconds", alone, "s")
    ctx.record("scaling", "alone", "frame_seconds_before", float(np.median(before)), "s")
    ctx.record("scaling", "alone", "frame_seconds_after", float(np.median(after)), "s")
    ctx.record("scaling", "1 worker", "task_overhead_seconds", in_task - alone, "s")
    ctx.record("scaling", "1 worker", "scheduler_overhead_per_frame_seconds", per_task_wall - in_task, "s")
    table.notes += [
        f"speed-up (2 vs 1 worker, frames wall = wall − encode, cluster start-up included): {sp2:.2f}× — "
        f"target ≥ 1.7×: {_met(ok)}. Without the cluster start-up (first submit to last result): "
        f"{base.frames_seconds / max(runs[2].frames_seconds, 1e-9):.2f}×.",
        f"per-task overhead: a frame's median time inside a task (1 worker) {in_task:.3f} s vs the same work "
        f"alone — render + decode of frames {', '.join(_label(t) for t in probe)} in this process, warm — "
        f"{alone:.3f} s (median; {np.median(before):.3f} s before the runs, {np.median(after):.3f} s after): "
        f"{in_task - alone:+.3f} s; scheduler + cluster share per frame on 1 worker "
        f"((frames wall)/frames − task) {per_task_wall - in_task:+.3f} s.",
        "Dask starts its worker processes with the environment "
        + (", ".join(f"{k}={v}" for k, v in pre_spawn.items()) or "(none)")
        + " (distributed.nanny.pre-spawn-environ); the alone baseline runs in this process without it.",
    ]
    sec.tables.append(table)


# ====================================================================== 8. peers
def _peer_modules() -> list[str]:
    import importlib.util

    return [m for m in ("mitsuba", "bpy") if importlib.util.find_spec(m) is not None]


def _write_ply(path: Path, vertices: np.ndarray, normals: np.ndarray | None, triangles: np.ndarray) -> None:
    """A binary little-endian PLY of one triangle mesh (float32 positions/normals, int32 indices)."""
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals is not None else [])
    vtx = np.zeros(vertices.shape[0], dtype=[(n, "<f4") for n in names])
    for i, n in enumerate(names[:3]):
        vtx[n] = vertices[:, i]
    if normals is not None:
        for i, n in enumerate(names[3:]):
            vtx[n] = normals[:, i]
    faces = np.zeros(triangles.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = triangles
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {vtx.size}"]
    header += [f"property float {n}" for n in names]
    header += [f"element face {faces.size}", "property list uchar int vertex_indices", "end_header"]
    path.write_bytes(("\n".join(header) + "\n").encode("ascii") + vtx.tobytes() + faces.tobytes())


def _mitsuba_scene(frame, camera, spp: int, max_depth: int, seed: int, folder: Path, notes: list[str],
                   lambert: bool = False) -> dict:
    """The frame as a Mitsuba 3 scene dict, mapped as scenesem's renderer reads it.

    Meshes go through PLY files (one per object); glass -> ``dielectric``, glossy ->
    ``roughplastic`` (GGX, alpha = roughness^2) or ``principled`` when metallic, Lambert ->
    ``diffuse``; lights follow ``render/lights.py``'s units (Mitsuba's sphere
    emitters occlude, scenesem's do not). Depth: Mitsuba counts the camera
    segment, so its ``max_depth`` is scenesem's + 1. ``lambert`` maps every
    opaque material to ``diffuse`` (the units check, see :func:`_lambert_frame`).
    """
    import mitsuba as mi

    def xf(m: np.ndarray):
        return mi.ScalarTransform4f(np.asarray(m, dtype=np.float64).tolist())

    d: dict = {"type": "scene"}
    ha, fl = camera.horizontal_aperture, camera.focal_length
    if camera.is_orthographic or camera.horizontal_offset or camera.vertical_offset:
        notes.append("the camera is orthographic or has film offsets: Mitsuba gets a centred perspective camera")
    pos = camera.world_from_cam[:3, 3]
    fwd = -camera.world_from_cam[:3, 2]
    up = camera.world_from_cam[:3, 1]
    d["camera"] = {
        "type": "perspective", "fov_axis": "x", "fov": float(np.degrees(2.0 * np.arctan(0.5 * ha / fl))),
        "near_clip": float(max(camera.near, 1e-4)), "far_clip": float(camera.far),
        "to_world": mi.ScalarTransform4f().look_at(origin=pos.tolist(), target=(pos + fwd).tolist(), up=up.tolist()),
        "film": {"type": "hdrfilm", "width": int(camera.width), "height": int(camera.height),
                 "rfilter": {"type": "gaussian"}, "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
    }  # fmt: skip
    d["integrator"] = {"type": "path", "max_depth": int(max_depth) + 1, "rr_depth": 4}
    mats = list(frame.materials)
    for k in range(frame.num_objects):  # loop over objects (prims)
        tris = frame.triangles[frame.tri_object == k]
        if tris.shape[0] == 0:
            continue
        used, local = np.unique(tris.ravel(), return_inverse=True)
        ply = folder / f"object_{k:05d}.ply"
        normals = frame.normals[used] if frame.normals is not None else None
        _write_ply(ply, frame.vertices[used], normals, local.reshape(-1, 3).astype(np.int32))
        mi_index = int(frame.material_index[k]) if k < len(frame.material_index) else -1
        mat = mats[mi_index] if 0 <= mi_index < len(mats) else None
        shape: dict = {"type": "ply", "filename": str(ply), "face_normals": normals is None}
        if mat is None:
            shape["bsdf"] = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.18, 0.18, 0.18]}}
        elif mat.is_dielectric:
            shape["bsdf"] = {"type": "dielectric", "int_ior": float(mat.ior if mat.ior > 0 else 1.5), "ext_ior": 1.0}
        elif lambert:
            shape["bsdf"] = {"type": "diffuse", "reflectance": {"type": "rgb", "value": list(mat.diffuse_color)}}
        else:
            shape["bsdf"] = {"type": "principled", "base_color": {"type": "rgb", "value": list(mat.diffuse_color)},
                             "roughness": float(mat.roughness), "metallic": float(mat.metallic),
                             "eta": float(mat.ior if mat.ior > 1 else 1.5)}
        if mat is not None and any(c > 0 for c in mat.emissive_color):
            shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": list(mat.emissive_color)}}
        d[f"object_{k}"] = shape
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # Mitsuba's rectangle/disk face +Z, UsdLux ones emit along -Z
    for i, light in enumerate(frame.lights):  # loop over lights
        m = np.asarray(light.world_from_light, dtype=np.float64)
        lin = np.asarray(light.radiance, dtype=np.float64)
        scale = abs(np.linalg.det(m[:3, :3])) ** (1.0 / 3.0)
        if light.kind == "distant":
            half = np.radians(light.angle) / 2.0
            if light.normalize or light.angle == 0:
                irr = lin
            elif half <= np.pi / 2:
                irr = lin * np.pi * np.sin(half) ** 2
            else:
                irr = lin * (2.0 - np.sin(half) ** 2) * np.pi
            d[f"light_{i}"] = {"type": "directional", "direction": (-m[:3, 2]).tolist(),
                               "irradiance": {"type": "rgb", "value": irr.tolist()}}
        elif light.kind == "sphere":
            r = light.radius * scale
            area = 4.0 * np.pi * r * r
            if light.treat_as_point:
                inten = lin / 4.0 if light.normalize else lin * np.pi * r * r
                d[f"light_{i}"] = {"type": "point", "position": m[:3, 3].tolist(),
                                   "intensity": {"type": "rgb", "value": inten.tolist()}}
            else:
                rad = lin / area if light.normalize else lin
                d[f"light_{i}"] = {"type": "sphere", "center": m[:3, 3].tolist(), "radius": float(r),
                                   "emitter": {"type": "area", "radiance": {"type": "rgb", "value": rad.tolist()}},
                                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}}}
        elif light.kind in ("rect", "disk"):
            sx, sy = (light.width / 2, light.height / 2) if light.kind == "rect" else (light.radius, light.radius)
            to_world = m @ np.diag([sx, sy, 1.0, 1.0]) @ flip
            area = (4 * sx * sy if light.kind == "rect" else np.pi * sx * sy) * abs(np.linalg.det(m[:3, :3])) ** (2 / 3)
            rad = lin / area if light.normalize else lin
            d[f"light_{i}"] = {"type": "rectangle" if light.kind == "rect" else "disk", "to_world": xf(to_world),
                               "emitter": {"type": "area", "radiance": {"type": "rgb", "value": rad.tolist()}}}
        elif light.kind == "dome":
            d[f"light_{i}"] = {"type": "constant", "radiance": {"type": "rgb", "value": lin.tolist()}}
    return d


def _lambert_frame(frame):
    """A shallow copy of ``frame`` whose opaque materials are plain Lambert (glass kept)."""
    import copy
    from dataclasses import replace

    out = copy.copy(frame)
    out.materials = tuple(m if m.is_dielectric else replace(m, use_specular_workflow=True, specular_color=(0.0, 0.0, 0.0))
                          for m in frame.materials)
    return out


def _run_mitsuba(ctx: _Ctx, sec: SectionResult, frame, cam, spps: tuple[int, ...], depth: int,
                 lambert: bool = False) -> list[dict]:
    import mitsuba as mi

    variant = "scalar_rgb"
    mi.set_variant(variant)
    folder = ctx.dir("peers/mitsuba")
    runs = []
    for spp in spps:  # loop over sample counts
        scene = mi.load_dict(_mitsuba_scene(frame, cam, spp, depth, ctx.cfg.seed, folder, sec.notes, lambert))
        t0 = _time.perf_counter()
        img = mi.render(scene, spp=spp)
        arr = np.array(img, dtype=np.float64)
        runs.append({"spp": spp, "seconds": _time.perf_counter() - t0, "image": arr.reshape(cam.height, cam.width, -1),
                     "renderer": f"Mitsuba {mi.__version__} {variant}"})
    return runs


def _section_peers(ctx: _Ctx, sec: SectionResult) -> None:
    from semantics_cli.render import RenderConfig, RenderPool, render_frame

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
    p = ctx.plan
    st = ctx.stage()
    t = ctx.render_time()
    frame = _shaded_frame(st, t, sec.notes)
    rw, rh = p.render_resolution
    cam = st.camera(ctx.camera_path(), t, rw, rh)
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
            f"Same frame {_label(t)}, {rw}×{rh}, max depth {depth}; RMSE of tonemapped x/(1+x) against {ref_what} "
            "(baseline: scenesem)",
            ["renderer", "spp", "seconds", "M samples/s", "RMSE tonemapped", "mean pixel value"],
        )
        for spp in spps:  # loop over sample counts
            r = ours(frame, spp, ctx.cfg.seed)
            e = _rmse_tonemapped(r.beauty, reference)
            cmp.rows.append([f"scenesem ({p.workers} worker(s))", str(spp), _f(r.stats.seconds),
                             f"{r.stats.samples_per_second / 1e6:.2f}", f"{e:.4g}", _f(float(np.mean(r.beauty[..., :3])))])
            ctx.record("peers", f"scenesem spp={spp}", "seconds", r.stats.seconds, "s")
            ctx.record("peers", f"scenesem spp={spp}", "rmse_tonemapped", e, "")
        for run in _run_mitsuba(ctx, sec, frame, cam, spps, depth):
            e = _rmse_tonemapped(run["image"], reference)
            sps = rw * rh * run["spp"] / run["seconds"]
            cmp.rows.append([run["renderer"], str(run["spp"]), _f(run["seconds"]), f"{sps / 1e6:.2f}", f"{e:.4g}",
                             _f(float(np.mean(run["image"][..., :3])))])
            ctx.record("peers", f"mitsuba spp={run['spp']}", "seconds", run["seconds"], "s")
            ctx.record("peers", f"mitsuba spp={run['spp']}", "rmse_tonemapped", e, "")
        # the units check: Lambert instead of the glossy lobes, direct light only -> the images must agree
        lam = _lambert_frame(frame)
        check_spp = 16 if ctx.cfg.quick else 64
        ours_lam = float(np.mean(ours(lam, check_spp, ctx.cfg.seed, max_depth=1).beauty[..., :3]))
        mi_lam = float(np.mean(_run_mitsuba(ctx, sec, lam, cam, (check_spp,), 1, lambert=True)[0]["image"][..., :3]))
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


# ======================================================================== driver
_RUNNERS = {
    "encode": _section_encode,
    "coverage": _section_coverage,
    "bits": _section_bits,
    "render": _section_render,
    "storage": _section_storage,
    "decode": _section_decode,
    "scaling": _section_scaling,
    "peers": _section_peers,
}


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def _atomic_write(path: Path, data: str | bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data, encoding="utf-8")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def run_bench(cfg: BenchConfig, progress: Progress | None = None) -> BenchReport:
    """Run the selected sections and write report.md, results.json, results.csv and the plots.

    Parameters
    ----------
    cfg : BenchConfig
    progress : callable, optional
        ``progress(0, total=N)`` once, then ``progress(1, info="...")`` after each section.

    Returns
    -------
    BenchReport

    Raises
    ------
    ScenesemError
        Unknown section names or a missing scene (a failing section is recorded, not raised).
    """
    unknown = [s for s in cfg.sections if s not in SECTIONS]
    if unknown:
        raise ScenesemError(f"unknown bench section(s) {', '.join(unknown)}; choose from {', '.join(SECTIONS)}")
    if not Path(cfg.scene).is_file():
        raise ScenesemError(f"scene not found: {cfg.scene}")
    t_start = _time.perf_counter()
    plan = _plan(cfg)
    out = Path(cfg.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenesemError(f"cannot create {out}: {exc.strerror}") from None
    ctx = _Ctx(cfg, plan)
    report = BenchReport(out=out, machine=machine_info())
    selected = [s for s in SECTIONS if s in cfg.sections]
    if progress:
        progress(0, total=len(selected))
    for name in selected:  # loop over sections
        sec = SectionResult(name, SECTION_TITLES[name])
        t0 = _time.perf_counter()
        if name == "peers" and not cfg.peers:
            sec.status = "skipped"
            sec.notes.append("not requested (pass peers=True / `scenesem bench --peers`)")
        else:
            try:
                _RUNNERS[name](ctx, sec)
            except KeyboardInterrupt:
                raise
            except Exception as exc:  # noqa: BLE001 - one failing section must not stop the others
                sec.status = "error"
                sec.error = _one_line(exc)
                sec.traceback = traceback.format_exc()
        sec.seconds = _time.perf_counter() - t0
        report.sections.append(sec)
        if progress:
            progress(1, info=f"{name}: {sec.status} in {sec.seconds:.1f} s")
    try:
        report.machine["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        report.machine["load_average_end"] = None
    report.results = ctx.results
    report.total_seconds = _time.perf_counter() - t_start
    _write_outputs(cfg, plan, report)
    return report


# ------------------------------------------------------------------------ output
def _plots(report: BenchReport) -> dict[str, str]:
    """Write one PNG per trade; returns {section: file name or why not}."""
    try:
        from semantics_cli.tools import bench_plots
    except ImportError as exc:  # matplotlib missing: the report stands without pictures
        return {s.name: f"no plot ({exc})" for s in report.sections if s.plot}
    written = {}
    for sec in report.sections:  # loop over sections
        if not sec.plot:
            continue
        path = report.out / sec.plot["file"]
        try:
            bench_plots.plot_trade(sec.plot, path)
            written[sec.name] = sec.plot["file"]
            report.files.append(path)
        except Exception as exc:  # noqa: BLE001 - a broken plot must not lose the numbers
            written[sec.name] = f"no plot ({_one_line(exc)})"
    return written


def _config_dict(cfg: BenchConfig, plan: _Plan) -> dict:
    def plain(v):
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        return v

    return {"config": {k: plain(v) for k, v in asdict(cfg).items()},
            "plan": {k: plain(v) for k, v in asdict(plan).items()}}


def render_markdown(cfg: BenchConfig, report: BenchReport, plots: dict[str, str]) -> str:
    """The report.md text of a finished run."""
    m = report.machine
    v = m.get("versions", {})
    lines = [
        "# scenesem bench",
        "",
        f"Scene `{cfg.scene}`, {'QUICK mode (tiny sizes: a smoke test, not numbers)' if cfg.quick else 'full mode'}, "
        f"{_time.strftime('%Y-%m-%d %H:%M:%S %Z')}, {report.total_seconds:.1f} s in all. "
        f"Sections: {', '.join(f'{s.name} ({s.status}, {s.seconds:.1f} s)' for s in report.sections)}.",
        "",
        "## Machine",
        "",
        "| | |",
        "|---|---|",
        f"| platform | {m.get('platform')} |",
        f"| CPU | {m.get('cpu')}" + (f" @ {m['cpu_mhz']:.0f} MHz" if m.get("cpu_mhz") else "") + " |",
        f"| cores | {m.get('cores')} ({m.get('usable_cores')} usable) |",
        f"| memory | {m.get('memory_gib')} GiB |",
        f"| load average (1/5/15 min) at start / end | {m.get('load_average_start')} / {m.get('load_average_end')} |",
        "| versions | " + ", ".join(f"{k} {val}" for k, val in v.items() if val) + " |",
        "",
        "Every number below comes from this one run. The machine has 2 cores shared with other jobs, so timings are "
        "noisy (±20% or worse when the load average is above 0); accuracy numbers (precision, recall, ghosts, RMSE, "
        "exactness) are deterministic for a given seed.",
        "",
    ]
    for i, sec in enumerate(report.sections, start=1):  # loop over sections
        lines += [f"## {i}. {sec.title}", ""]
        if sec.status == "error":
            lines += [f"**Section failed:** `{sec.error}` (traceback in results.json). The other sections ran.", ""]
        elif sec.status == "skipped":
            lines += ["Skipped.", ""]
        for note in sec.notes:
            lines += [f"- {note}"]
        if sec.notes:
            lines.append("")
        for table in sec.tables:
            lines += [table.markdown(), ""]
        if sec.name in plots:
            what = plots[sec.name]
            lines += [f"![{sec.name}]({what})" if what.endswith(".png") else f"_{what}_", ""]
        lines += [f"_{sec.seconds:.1f} s_", ""]
    return "\n".join(lines)


def _write_outputs(cfg: BenchConfig, plan: _Plan, report: BenchReport) -> None:
    out = report.out
    plots = _plots(report)
    md = render_markdown(cfg, report, plots)
    _atomic_write(out / "report.md", md)
    doc = {
        "schema": "scenesem.bench/1",
        **_config_dict(cfg, plan),
        "machine": report.machine,
        "total_seconds": report.total_seconds,
        "sections": [
            {"name": s.name, "title": s.title, "status": s.status, "seconds": s.seconds, "error": s.error,
             "traceback": s.traceback, "notes": s.notes, "plot": plots.get(s.name),
             "tables": [asdict(t) for t in s.tables]}
            for s in report.sections
        ],
        "results": [asdict(r) for r in report.results],
    }  # fmt: skip
    _atomic_write(out / "results.json", json.dumps(doc, indent=2, default=str) + "\n")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["section", "variant", "metric", "value", "unit"])
    for r in report.results:  # loop over results
        writer.writerow([r.section, r.variant, r.metric, "" if r.value is None else r.value, r.unit])
    _atomic_write(out / "results.csv", buf.getvalue())
    report.files[:0] = [out / "report.md", out / "results.json", out / "results.csv"]
