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

__all__ = ["diagnostic_lines", "tf_error_message", "trap", "usd_errors"]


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


def diagnostic_lines(caught) -> list[str]:
    """Messages of the warnings and errors a Tf.DiagnosticTrap caught, then clear it."""
    lines = [" ".join(d.commentary.split()) for d in list(caught.GetErrors()) + list(caught.GetWarnings())]
    caught.Clear()
    return [f"usd: {line}" for line in lines if line]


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
