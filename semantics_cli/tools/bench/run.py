"""One bench run: :func:`run_bench` runs the selected sections and writes the outputs.

Owns the driver (validation, the section loop with its failure policy, the
progress callback) and :func:`machine_info`, where the numbers come from.
A section that fails records its error and the run goes on.
"""

from __future__ import annotations

import os
import platform
import time as _time
import traceback
from importlib import metadata
from pathlib import Path

from semantics_cli.errors import ScenesemError
from semantics_cli.model.progress import Progress
from semantics_cli.tools.bench.config import BenchConfig, make_plan
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.output import write_outputs
from semantics_cli.tools.bench.report import BenchReport, SectionResult, one_line
from semantics_cli.tools.bench.sections import REGISTRY, SECTIONS


def machine_info() -> dict:
    """Where the numbers come from: platform, CPU, cores, memory, versions, load.

    Returns
    -------
    dict
        JSON-ready values (strings and numbers).
    """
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
    plan = make_plan(cfg)
    out = Path(cfg.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ScenesemError(f"cannot create {out}: {exc.strerror}") from None
    ctx = Context(cfg, plan)
    report = BenchReport(out=out, machine=machine_info())
    selected = [s for s in SECTIONS if s in cfg.sections]
    if progress:
        progress(0, total=len(selected))
    for name in selected:  # loop over sections
        section = REGISTRY[name]
        sec = SectionResult(name, section.title)
        t0 = _time.perf_counter()
        try:
            section.run(ctx, sec)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # noqa: BLE001 - one failing section must not stop the others
            sec.status = "error"
            sec.error = one_line(exc)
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
    write_outputs(cfg, plan, report)
    return report

