"""The one way scenesem writes a file: to a temporary name beside it, then ``os.replace``.

A reader never sees a half-written output, and a failure (or an exception of any
kind, Ctrl-C included) leaves neither a partial file nor a temporary one behind.
Every output goes through :func:`atomic_output` (writers that need a path: EXR,
USD layers, plots) or its two shorthands :func:`write_bytes` / :func:`write_text`.

Temporary names
---------------
``.<name>.<pid>.<8 hex>.scenesem-tmp<suffix>`` beside the target: hidden, on the
same file system (so the rename is atomic), keeping the target's suffix because
OpenImageIO and USD choose the file format by extension, and naming the writing
process so that :func:`remove_stale_temps` can tell the temp of a killed writer
(its pid is gone) from one still being written.

Permissions
-----------
A replaced file keeps its mode; a new one gets ``0o666`` minus the umask, as a
plain ``open`` would give it.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
from collections.abc import Iterator
from pathlib import Path

from semantics_cli.errors import OutputError, ScenesemError

TEMP_TAG = "scenesem-tmp"
_TEMP_RE = re.compile(rf"^\.(?P<target>.+)\.(?P<pid>\d+)\.[0-9a-f]{{8}}\.{TEMP_TAG}(?:\.[^.]*)?$")


def temp_path_for(path: Path) -> Path:
    """A fresh temporary name beside ``path`` (see the module docstring)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.{TEMP_TAG}{path.suffix}")


def parse_temp_name(name: str) -> tuple[str, int] | None:
    """``(target file name, writer pid)`` of a temporary name, or None for any other name."""
    m = _TEMP_RE.match(name)
    return (m.group("target"), int(m.group("pid"))) if m else None


def new_file_mode(path: Path) -> int:
    """Permissions for ``path``: the replaced file's, else 0o666 minus the umask."""
    with contextlib.suppress(OSError):
        return path.stat().st_mode & 0o7777
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _message(path: Path, exc: OSError) -> str:
    return f"cannot write {path}: {exc.strerror or exc}"


@contextlib.contextmanager
def atomic_output(
    path: str | os.PathLike[str],
    *,
    error: type[ScenesemError] = OutputError,
    create_parents: bool = True,
) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path``.

    Parameters
    ----------
    path : path-like
        The final file.
    error : ScenesemError subclass
        Raised (one line naming ``path``) when the folder or file cannot be
        written; the caller's own error type, so messages stay per stage.
    create_parents : bool
        Create missing parent folders (else a missing folder is an error).

    The body must create the file at the yielded path; a body that raises, or
    writes nothing, leaves no file behind.
    """
    path = Path(path)
    parent = path.parent
    if create_parents:
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise error(_message(path, exc)) from exc
    elif not parent.is_dir():
        raise error(f"cannot write {path}: directory {parent} does not exist")
    tmp = temp_path_for(path)
    try:
        yield tmp
        if not tmp.exists():
            raise error(f"could not write {path}")
        os.chmod(tmp, new_file_mode(path))
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise error(_message(path, exc)) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike[str], data: bytes, **kwargs) -> None:
    """Write ``data`` to ``path`` atomically (keyword arguments as :func:`atomic_output`)."""
    with atomic_output(path, **kwargs) as tmp, open(tmp, "xb") as fh:
        fh.write(data)


def write_text(path: str | os.PathLike[str], text: str, **kwargs) -> None:
    """Write UTF-8 ``text`` with ``\\n`` line ends to ``path`` atomically."""
    with atomic_output(path, **kwargs) as tmp, open(tmp, "x", encoding="utf-8", newline="\n") as fh:
        fh.write(text)


def pid_alive(pid: int) -> bool:
    """True when a process with this id exists on this host (or cannot be signalled by us)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temps(folder: str | os.PathLike[str]) -> int:
    """Delete the temporary files of writers that died in ``folder``; return how many.

    Only names of :func:`temp_path_for`'s form whose pid no longer exists are
    removed: another process's temp that is still being written is kept.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return 0
    removed = 0
    for p in folder.glob(f".*.{TEMP_TAG}*"):
        parsed = parse_temp_name(p.name)
        if parsed is None or pid_alive(parsed[1]):
            continue
        p.unlink(missing_ok=True)
        removed += 1
    return removed
