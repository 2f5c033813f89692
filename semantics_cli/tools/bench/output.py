"""The bench's output files: report.md, results.json, results.csv and the trade plots.

:func:`write_outputs` writes them all into the run's folder, every file
through :mod:`semantics_cli.io.atomic`; :func:`render_markdown` is the
report.md text. The plots need matplotlib (the optional ``plot`` extra): a
run without it writes the numbers and says why there is no picture.
"""

from __future__ import annotations

import csv
import io
import json
import time as _time
from dataclasses import asdict
from pathlib import Path

from semantics_cli.io.atomic import write_text
from semantics_cli.tools.bench.config import BenchConfig, Plan
from semantics_cli.tools.bench.report import BenchReport, one_line


def _plots(report: BenchReport) -> dict[str, str]:
    """Write one PNG per trade; returns {section: file name or why not}."""
    try:
        # matplotlib is the optional `plot` extra: imported here so that the numbers stand without it
        from semantics_cli.tools.bench import plots
    except ImportError as exc:  # matplotlib missing: the report stands without pictures
        return {s.name: f"no plot ({exc})" for s in report.sections if s.plot}
    written = {}
    for sec in report.sections:  # loop over sections
        if not sec.plot:
            continue
        path = report.out / sec.plot["file"]
        try:
            plots.plot_trade(sec.plot, path)
            written[sec.name] = sec.plot["file"]
            report.files.append(path)
        except Exception as exc:  # noqa: BLE001 - a broken plot must not lose the numbers
            written[sec.name] = f"no plot ({one_line(exc)})"
    return written


def _config_dict(cfg: BenchConfig, plan: Plan) -> dict:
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


def write_outputs(cfg: BenchConfig, plan: Plan, report: BenchReport) -> None:
    """Write report.md, results.json, results.csv and the plots of a finished run into ``report.out``."""
    out = report.out
    plots = _plots(report)
    md = render_markdown(cfg, report, plots)
    write_text(out / "report.md", md)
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
    write_text(out / "results.json", json.dumps(doc, indent=2, default=str) + "\n")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["section", "variant", "metric", "value", "unit"])
    for r in report.results:  # loop over results
        writer.writerow([r.section, r.variant, r.metric, "" if r.value is None else r.value, r.unit])
    write_text(out / "results.csv", buf.getvalue())
    report.files[:0] = [out / "report.md", out / "results.json", out / "results.csv"]
