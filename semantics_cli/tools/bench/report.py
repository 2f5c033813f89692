"""The bench's report model: what a run measured, and how a number becomes a table cell.

Owns :class:`Result` (one measured number, a row of results.csv),
:class:`Table` (one printed table of formatted cells), :class:`SectionResult`
(what one section measured, or why not), :class:`BenchReport` (the whole run),
the cell formatters every section shares (:func:`fmt`, :func:`mega`,
:func:`size_text`, :func:`met`, :func:`time_label`), :func:`pareto_mask` (the
★ column of every trade table) and :func:`one_line` (an error in one line).
Nothing here measures or writes a file (see :mod:`.output`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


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
        The trade plot: file name, axes and series (see :mod:`semantics_cli.tools.bench.plots`).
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
def fmt(x, digits: int = 3) -> str:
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


def mega(x: float | None) -> str:
    """A rate in millions (``"1.23 M"``), '—' for None."""
    return "—" if x is None else f"{x / 1e6:.2f} M"


def size_text(n: int | None) -> str:
    """A file size in B, KiB or MiB, '—' for None."""
    if n is None:
        return "—"
    if n >= 1 << 20:
        return f"{n / (1 << 20):.2f} MiB"
    if n >= 1 << 10:
        return f"{n / (1 << 10):.1f} KiB"
    return f"{n} B"


def met(ok: bool | None) -> str:
    """A target's verdict: 'met', '**missed**' or '—' (not measured)."""
    return "—" if ok is None else ("met" if ok else "**missed**")


def one_line(exc: BaseException) -> str:
    """``Type: first line of the message`` of an exception."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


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
