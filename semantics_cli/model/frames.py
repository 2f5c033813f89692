"""Frame specifications and frame-number file patterns (pure Python).

Frame specs
-----------
A spec is a comma-separated list of items; each item is one of

* ``12``            a single time code (``-5`` and ``1.5`` are fine),
* ``1-120``         an inclusive range, step 1,
* ``1-120x2``       an inclusive range with a step (``:`` is accepted for ``x``;
                    fractional steps such as ``1-2x0.25`` work),
* ``-5--1``         negative bounds: the first ``-`` after a number separates.

``None`` means the stage's range ``start..end`` with step 1 (a stage whose start
equals its end gives one frame). Frames keep the order written; a frame listed
twice is kept once (first occurrence). Values are rounded to 9 decimals so
``0.1`` steps do not accumulate binary noise. More than :data:`MAX_FRAMES`
frames is refused: a stage authored with time codes ``-1e7..1e7`` must be
given an explicit spec.

Patterns
--------
:func:`expand_pattern` replaces frame placeholders in an output path:

* a run of ``#`` (``####``) -> the frame zero-padded to the run's length,
* USD's fixed-precision form ``###.##`` -> ``f"{frame:0{width}.{precision}f}"``
  (as ``usdrecord`` writes it: width counts every character of the run),
* printf ``%d`` / ``%04d`` -> the same as a run of that many ``#``.

Zero padding counts the sign like printf does: ``-5`` with ``####`` is ``-005``.
Fractional frames without an explicit precision keep their shortest decimal
fraction after the padded integer part: ``1.5`` with ``####`` is ``0001.5``,
``-1.25`` is ``-001.25``.
"""

from __future__ import annotations

import math
import re

#: Upper bound on the number of frames one spec may expand to.
MAX_FRAMES = 1_000_000

_NUM = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
_ITEM = re.compile(rf"^\s*(?P<a>{_NUM})\s*(?:-\s*(?P<b>{_NUM})\s*(?:[x:]\s*(?P<s>{_NUM})\s*)?)?$")
_DECIMALS = 9


def _number(text: str, spec: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"frame spec {spec!r}: {text!r} is not a finite number")
    return value


def _range_count(a: float, b: float, step: float) -> int:
    """Number of values ``a + k*step <= b`` (k >= 0), tolerant to rounding."""
    return int(math.floor((b - a) / step + 1e-9)) + 1


def _expand(items: list[tuple[float, float, float]], label: str) -> list[float]:
    total = sum(_range_count(a, b, s) for a, b, s in items)
    if total > MAX_FRAMES:
        raise ValueError(
            f"{label} expands to {total} frames; at most {MAX_FRAMES} are allowed (give a smaller range)"
        )
    seen: set[float] = set()
    frames: list[float] = []
    for a, b, s in items:
        for k in range(_range_count(a, b, s)):
            value = round(a + k * s, _DECIMALS) + 0.0  # + 0.0 turns -0.0 into 0.0
            if value not in seen:
                seen.add(value)
                frames.append(value)
    if not frames:
        raise ValueError(f"{label} selects no frames")
    return frames


def parse_frames(spec: str | None, start: float, end: float) -> list[float]:
    """Expand a frame spec into a list of USD time codes.

    Parameters
    ----------
    spec : str or None
        Frame spec (see the module docstring); None selects ``start..end`` step 1.
    start, end : float
        The stage's start and end time codes (used when ``spec`` is None).

    Returns
    -------
    list of float
        Time codes in the order written, duplicates removed.

    Raises
    ------
    ValueError
        One-line message for a malformed spec, an empty selection, a range whose
        end precedes its start, a non-positive step, or more than :data:`MAX_FRAMES` frames.
    """
    if spec is None:
        if not (math.isfinite(start) and math.isfinite(end)):
            raise ValueError(f"stage time range {start}..{end} is not finite")
        if end < start:
            raise ValueError(
                f"stage time range {start:g}..{end:g} is empty (end before start): give --frames"
            )
        return _expand([(float(start), float(end), 1.0)], f"stage time range {start:g}..{end:g}")
    if not spec.strip():
        raise ValueError("frame spec is empty")
    items: list[tuple[float, float, float]] = []
    for part in spec.split(","):
        m = _ITEM.match(part)
        if m is None:
            raise ValueError(
                f"frame spec {spec!r}: cannot parse {part.strip()!r} (expected N, A-B or A-BxSTEP)"
            )
        a = _number(m["a"], spec)
        if m["b"] is None:
            items.append((a, a, 1.0))
            continue
        b = _number(m["b"], spec)
        step = _number(m["s"], spec) if m["s"] is not None else 1.0
        if step <= 0:
            raise ValueError(f"frame spec {spec!r}: step must be positive in {part.strip()!r}")
        if b < a:
            raise ValueError(f"frame spec {spec!r}: range {part.strip()!r} ends before it starts")
        items.append((a, b, step))
    return _expand(items, f"frame spec {spec!r}")


def outside_range_warning(spec: str | None, times: list[float], authored: tuple[float, float] | None) -> str | None:
    """The one-line warning for ``--frames`` outside the stage's authored time range, else None.

    USD holds the first and last authored values outside the range, so such
    frames are legal (they repeat the ends of the animation) but nearly always a
    typo (``500-600`` on a ``1..120`` stage). A reversed range (``endTimeCode``
    before ``startTimeCode``) holds no frame: any ``--frames`` gets a warning that
    names the range reversed. ``encode``, ``render`` and ``run`` all call this.

    Parameters
    ----------
    spec : str or None
        The frame spec as written; None (the stage's own range) never warns.
    times : list of float
        The time codes ``spec`` selects.
    authored : (float, float) or None
        The stage's authored start and end time codes; None (no range authored:
        any time code is as good as another) never warns.
    """
    if spec is None or authored is None:
        return None
    start, end = authored
    if end < start:  # e.g. startTimeCode = 100, endTimeCode = 0: no frame is "outside" a range that holds none
        return (
            f"--frames {spec}: the stage's time range {start:g}..{end:g} is reversed (endTimeCode before "
            f"startTimeCode), so it holds no frame; the {len(times)} frame(s) asked for are read as given"
        )
    eps = 1e-9 * max(1.0, abs(start), abs(end))
    outside = [t for t in times if t < start - eps or t > end + eps]
    if not outside:
        return None
    lo, hi = min(outside), max(outside)
    which = f"{lo:g}" if lo == hi else f"{lo:g}..{hi:g}"
    return (
        f"--frames {spec}: {len(outside)} of {len(times)} frame(s) ({which}) lie outside the stage's time "
        f"range {start:g}..{end:g}; USD holds the end values there (a typo?)"
    )


def _fraction_digits(t: float) -> str:
    """Shortest decimal fraction of ``|t|`` (no leading '.'), '' for an integer."""
    text = f"{abs(t):.{_DECIMALS}f}".rstrip("0")
    return text.split(".", 1)[1] if "." in text else ""


def format_frame(t: float, width: int = 4, precision: int | None = None) -> str:
    """Format a time code for a file name.

    Parameters
    ----------
    t : float
        The time code.
    width : int
        Minimum width of the integer part including the sign (printf ``%0Nd``).
    precision : int or None
        Fixed number of decimals (USD's ``###.##`` form; the width then counts
        the whole field). None writes integral frames as integers and keeps the
        shortest fraction of fractional ones (``1.5`` -> ``0001.5``).

    Returns
    -------
    str
    """
    if not math.isfinite(t):
        raise ValueError(f"cannot format non-finite frame {t}")
    if precision is not None:
        return f"{t:0{width}.{precision}f}"
    frac = _fraction_digits(t)
    if not frac:
        return f"{round(t):0{width}d}"
    whole = int(math.floor(abs(t) + 0.0))
    sign = "-" if t < 0 else ""
    return f"{sign}{whole:0{max(width - len(sign), 0)}d}.{frac}"


_PLACEHOLDER = re.compile(r"(?P<hash>#+(?:\.#+)?)|%(?P<pad>0?)(?P<width>\d*)d")


def strip_placeholders(pattern: str) -> str:
    """``pattern`` with every frame placeholder removed (``t.####.exr`` -> ``t..exr``)."""
    return _PLACEHOLDER.sub("", pattern)


def frame_label(t: float) -> str:
    """A time code as frame specs and messages write it: ``12``, ``1.5``."""
    return str(int(t)) if float(t).is_integer() else f"{t:g}"


def has_frame_placeholder(pattern: str) -> bool:
    """True when ``pattern`` contains ``#``, ``###.##``, ``%d`` or ``%0Nd``."""
    return _PLACEHOLDER.search(pattern) is not None


def expand_pattern(pattern: str, frame: float) -> str:
    """Replace every frame placeholder in ``pattern`` with ``frame``.

    Parameters
    ----------
    pattern : str
        For example ``"out/beauty.####.exr"``, ``"mask.###.##.exr"`` or ``"f%04d.exr"``.
    frame : float
        Time code to write.

    Returns
    -------
    str
        The pattern with placeholders replaced (unchanged when it has none).
    """

    def repl(m: re.Match[str]) -> str:
        if m["hash"] is not None:
            run = m["hash"]
            if "." in run:
                return format_frame(frame, width=len(run), precision=len(run.split(".", 1)[1]))
            return format_frame(frame, width=len(run))
        width = int(m["width"]) if m["width"] else 1
        return format_frame(frame, width=width if m["pad"] else 1)

    return _PLACEHOLDER.sub(repl, pattern)
