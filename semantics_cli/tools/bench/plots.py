"""PNG plots of the bench trades (matplotlib: the optional ``plot`` extra).

:func:`plot_trade` draws one section's ``plot`` spec. This module imports
matplotlib at its top; :mod:`.output` imports it lazily, so that without
matplotlib the report is written without pictures. Only the object-oriented
API is used (``Figure`` + the Agg canvas): no pyplot, no global backend switch.
"""

from __future__ import annotations

import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from semantics_cli.io.atomic import atomic_output

_MARKERS = ("o", "s", "^", "D", "v", "P")


def plot_trade(spec: dict, path: str | os.PathLike[str]) -> None:
    """Draw one trade: every variant as a labelled point, the Pareto front marked.

    Parameters
    ----------
    spec : dict
        ``title``, ``xlabel``, ``ylabel``, ``xlog``, ``ylog`` and ``series``: a list of
        ``{"label", "x": [..], "y": [..], "names": [..], "pareto": [bool, ..]}``;
        optionally ``hline: {"y", "label"}`` (a reference level).
    path : path-like
        The PNG to write (atomically, see :func:`semantics_cli.io.atomic.atomic_output`).
    """
    fig = Figure(figsize=(7.5, 5.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    front_x: list[float] = []
    front_y: list[float] = []
    for i, series in enumerate(spec.get("series", [])):  # loop over a few series
        x = np.asarray(series.get("x", []), dtype=np.float64)
        y = np.asarray(series.get("y", []), dtype=np.float64)
        ok = np.isfinite(x) & np.isfinite(y)
        if spec.get("xlog"):
            ok &= x > 0
        if spec.get("ylog"):
            ok &= y > 0
        names = list(series.get("names", [""] * len(x)))
        pareto = np.asarray(series.get("pareto", [False] * len(x)), dtype=bool)
        ax.scatter(x[ok], y[ok], marker=_MARKERS[i % len(_MARKERS)], s=36, label=series.get("label"), zorder=3)
        shown = zip(x[ok], y[ok], np.asarray(names, dtype=object)[ok], strict=True)
        for j, (xi, yi, name) in enumerate(shown):  # one label per variant, alternating above and below
            ax.annotate(str(name), (xi, yi), textcoords="offset points", xytext=(5, 5 if j % 2 == 0 else -11),
                        fontsize=7)
        sel = ok & pareto
        front_x.extend(x[sel].tolist())
        front_y.extend(y[sel].tolist())
    if front_x:
        order = np.argsort(front_x)
        fx, fy = np.asarray(front_x)[order], np.asarray(front_y)[order]
        ax.scatter(fx, fy, s=140, facecolors="none", edgecolors="crimson", linewidths=1.4, zorder=4,
                   label="Pareto front")
        ax.plot(fx, fy, color="crimson", linewidth=1.0, linestyle="--", zorder=2)
    hline = spec.get("hline")
    if hline and np.isfinite(hline.get("y", np.nan)) and (not spec.get("ylog") or hline["y"] > 0):
        ax.axhline(hline["y"], color="grey", linestyle=":", linewidth=1.0, label=hline.get("label"))
    if spec.get("xlog"):
        ax.set_xscale("log")
    if spec.get("ylog"):
        ax.set_yscale("log")
    ax.set_xlabel(spec.get("xlabel", ""))
    ax.set_ylabel(spec.get("ylabel", ""))
    ax.set_title(spec.get("title", ""), fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png")
