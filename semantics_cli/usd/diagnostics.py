"""pxr diagnostics turned into scenesem warnings and errors.

Owns the one way this package hears from USD: warnings and errors are trapped
(``Tf.DiagnosticTrap``), never printed, and reported as warnings prefixed
``usd:`` (:func:`trap`, :func:`diagnostic_lines`); a raised ``Tf.ErrorException``
becomes a one-line message (:func:`tf_error_message`) and, through the
:func:`usd_errors` decorator, a :class:`~semantics_cli.errors.SceneError`.
"""

from __future__ import annotations

import functools
import re

from pxr import Tf  # the package __init__ registered our plugin first

from semantics_cli.errors import SceneError

__all__ = ["diagnostic_lines", "tf_error_message", "trap", "unreadable_arc_line", "usd_errors"]


class _NoTrap:
    """Stand-in for Tf.DiagnosticTrap on usd-core builds without it."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> bool:
        return False

    def GetErrors(self) -> list:  # noqa: N802 (pxr's spelling)
        return []

    def GetWarnings(self) -> list:  # noqa: N802
        return []

    def Clear(self) -> None:  # noqa: N802
        return None


def trap():
    """Collect pxr warnings and errors instead of letting them print to stderr."""
    return Tf.DiagnosticTrap() if hasattr(Tf, "DiagnosticTrap") else _NoTrap()


# composition errors end in the stage being opened and its address: the same error differs in every open
_STAGE_CONTEXT = re.compile(r"\s*\(instantiating stage on stage @[^@]*@ <0x[0-9a-fA-F]+>\)")
_UNREADABLE_ARC = re.compile(
    r"^In <(?P<prim>[^>]+)>: Could not open asset @(?P<asset>[^@]+)@ for (?P<arc>reference|payload) introduced by "
    r"@[^@]*@<[^>]*>(?P<format> -- Cannot determine file format for @[^@]*@)?\.?$"
)


def diagnostic_lines(caught) -> list[str]:
    """Messages of the warnings and errors a Tf.DiagnosticTrap caught, then clear it.

    Each is one line prefixed ``usd:``, without the address of the stage being
    opened (so one error seen by every open of a stage is one warning). A
    reference or payload that cannot be opened becomes scenesem's own line naming
    the prim, the asset and what is missing (:func:`unreadable_arc_line`).
    """
    lines = [" ".join(d.commentary.split()) for d in list(caught.GetErrors()) + list(caught.GetWarnings())]
    caught.Clear()
    out = []
    for line in lines:  # a few diagnostics per stage
        line = _STAGE_CONTEXT.sub("", line).strip()
        if line:
            out.append(unreadable_arc_line(line) or f"usd: {line}")
    return out


def unreadable_arc_line(commentary: str) -> str | None:
    """``/Prim: its reference X ...`` for USD's "Could not open asset" composition error, else None.

    The usd-core wheel has no usdMtlx plugin, so a reference to a ``.mtlx``
    document (how MaterialX libraries are often brought in) does not compose:
    the materials it defines are missing and the gprims bound to them show their
    displayColor. The line names that, and likewise an asset in another format
    no plugin reads, or one that cannot be opened at all.
    """
    m = _UNREADABLE_ARC.match(commentary)
    if m is None:
        return None
    prim, asset, arc = m["prim"], m["asset"], m["arc"]
    suffix = asset.rsplit(".", 1)[-1].lower() if "." in asset.rsplit("/", 1)[-1] else ""
    if m["format"] and suffix == "mtlx":
        return (f"{prim}: its {arc} {asset} is a MaterialX document, which usd-core cannot read (its wheel has no "
                "usdMtlx plugin): the materials defined there are missing, gprims bound to them show their displayColor")
    if m["format"]:
        return f"{prim}: its {arc} {asset} is in a file format no USD plugin here reads (.{suffix}): what it defines is missing"
    return f"{prim}: its {arc} {asset} cannot be opened (missing or unreadable): what it defines is missing"


def tf_error_message(exc: Exception) -> str:
    """The first Tf error's commentary, on one line."""
    text = str(exc)
    blocks = re.split(r"\n\s*Error in ", text)
    for block in blocks:
        i = block.find(" : '")
        if i >= 0:
            return " ".join(block[i + 4 :].rstrip().rstrip("'").split())
    return " ".join(text.split()) or type(exc).__name__


def usd_errors(fn):
    """Methods: a pxr error (a malformed stage) becomes a one-line SceneError."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Tf.ErrorException as exc:
            raise SceneError(f"USD error: {tf_error_message(exc)}") from exc

    return wrapper
