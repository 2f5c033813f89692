"""Warnings as a user reads them: every distinct line once, a line that many prims share folded into one.

The stage readers, the shading reader and the renderer say what they
approximate in one line per prim (``/World/Looks/M1/S: inputs:diffuseColor is
driven by ...``) or per stage. A stage with 300 textured materials would print
300 such lines; :func:`summarize` folds the lines that say the same thing into
one that counts the prims and names the first few::

    300 prims: inputs:diffuseColor is driven by /Looks/M1/Tex (UsdUVTexture), ... (shown for /Looks/M1/S;
    also /Looks/M2/S, /Looks/M3/S and 297 more)

Two lines say "the same thing" when they agree once prim paths, quoted
strings and numbers are blanked out (the shape of the message). A line's
subject is the prim path it starts with (``/World/A: ...``); lines without one
fold the same way and end in ``(and N more like it)``. Fewer than
:data:`FOLD_AT` lines of one shape are kept as they are. The order is that of
each shape's first line.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

#: Lines of one shape folded into one from this many on.
FOLD_AT = 3
#: Subjects named in a folded line.
NAMED = 3

_SUBJECT = re.compile(r"^(/[^\s:]*(?::[^\s:]+)*?)(?:: )(.*)$", re.DOTALL)
_PATH = re.compile(r"(?<![\w.])/[\w./{}=\[\]-]*\w")
_QUOTED = re.compile(r"'[^']*'|\"[^\"]*\"")
_NUMBER = re.compile(r"(?<![\w.])[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\w])")


def shape(line: str) -> str:
    """The line with prim paths, quoted strings and numbers blanked out (what lines of one kind share)."""
    text = _QUOTED.sub("'…'", line)
    text = _PATH.sub("/…", text)
    return _NUMBER.sub("#", text)


def several(names, named: int = NAMED) -> str:
    """``"A"``, ``"A, B and C"``, ``"A, B, C and 4 more"``: the names a per-stage line gives (the first ``named``).

    For the lines that name every prim one approximation concerns (the stage's BasisCurves, the materials
    rendered as glass, the textures a cache reduced), as :func:`summarize` names the prims of a folded line.
    """
    names = list(dict.fromkeys(str(n) for n in names))
    if not names:
        return ""
    if len(names) <= named:
        return names[0] if len(names) == 1 else ", ".join(names[:-1]) + f" and {names[-1]}"
    return ", ".join(names[:named]) + f" and {len(names) - named} more"


def split_subject(line: str) -> tuple[str | None, str]:
    """``("/World/A", "rest")`` for ``"/World/A: rest"``; ``(None, line)`` when the line does not start with a path."""
    m = _SUBJECT.match(line)
    if m is None or " " in m.group(1):
        return None, line
    return m.group(1), m.group(2)


def summarize(lines: Iterable[str], fold_at: int = FOLD_AT) -> list[str]:
    """Every distinct line once, lines of one shape folded into one from ``fold_at`` lines on.

    Parameters
    ----------
    lines : iterable of str
        Warnings in the order they were raised (repeats allowed).
    fold_at : int
        Fold a shape shared by at least this many distinct lines.

    Returns
    -------
    list of str
        In the order of each shape's first line.
    """
    groups: dict[str, list[str]] = {}
    for line in dict.fromkeys(lines):  # distinct, in order (a handful to a few thousand lines)
        subject, rest = split_subject(line)
        key = ("S" if subject is not None else "L") + shape(rest if subject is not None else line)
        groups.setdefault(key, []).append(line)
    out: list[str] = []
    for key, members in groups.items():  # loop over the distinct shapes
        if len(members) < fold_at:
            out.extend(members)
            continue
        if key.startswith("L"):
            out.append(f"{members[0]} (and {len(members) - 1} more like it)")
            continue
        out.append(_fold_subjects(members))
    return out


def _fold_subjects(members: list[str]) -> str:
    """One line for lines ``"/path: message"`` of one shape: the count of prims, the first's message, the names."""
    split = [split_subject(m) for m in members]
    subjects = list(dict.fromkeys(s for s, _ in split))
    rests = {r for _, r in split}
    first_subject, first_rest = split[0]
    n = len(subjects)
    if n == 1:  # one prim, several lines (e.g. one per time code)
        return f"{members[0]} (and {len(members) - 1} more like it)"
    others = subjects[1:NAMED]
    more = n - 1 - len(others)
    tail = ", ".join(others) + (f" and {more} more" if more else "")
    if len(rests) == 1:
        return f"{n} prims: {first_rest} ({first_subject}, {tail})"
    return f"{n} prims: {first_rest} (shown for {first_subject}; also {tail})"
