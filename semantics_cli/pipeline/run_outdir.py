"""A run's OUT_DIR: the paths it writes, the lock that keeps two runs out of it, its stale temporaries.

:class:`RunPaths` names every output of a run (see :mod:`semantics_cli.pipeline.run`
for the layout), :func:`check_inside` refuses one that would resolve outside
OUT_DIR, :class:`OutDirLock` is the exclusive lock file (a stale lock of a dead
process on this host is taken over), and :func:`remove_stale_temps` deletes the
temporary files interrupted atomic writes left behind (called under the lock).
:func:`recorded_path` is how the run's index and ``run.json`` name a file: relative
to the folder of the file that names it when it lies inside OUT_DIR (so a moved or
copied run folder stays valid), else absolute.
"""

from __future__ import annotations

import json
import os
import socket
import time as _time
from dataclasses import dataclass, fields
from pathlib import Path

from semantics_cli.errors import ScenesemError
from semantics_cli.io.atomic import TEMP_TAG, parse_temp_name, pid_alive
from semantics_cli.model.frames import expand_pattern

__all__ = ["LOCK_NAME", "OutDirLock", "RunPaths", "check_inside", "recorded_path", "remove_stale_temps"]

LOCK_NAME = ".scenesem.lock"


@dataclass(frozen=True)
class RunPaths:
    """Where a run writes inside OUT_DIR (see the module docstring)."""

    encoded: Path
    renders: str
    semantics: str
    index: Path
    sheet: Path
    manifest: Path

    @classmethod
    def of(cls, scene: Path, out_dir: Path) -> RunPaths:
        stem = Path(scene).name.split(".")[0]
        out = Path(out_dir)
        return cls(
            encoded=out / f"{stem}.encoded.usda",
            renders=str(out / "renders" / f"{stem}.####.exr"),
            semantics=str(out / "semantics" / f"{stem}.####.json"),
            index=out / "semantics" / "index.jsonl",
            sheet=out / f"{stem}.sheet.png",
            manifest=out / "run.json",
        )

    def all(self) -> list[Path | str]:
        return [getattr(self, f.name) for f in fields(self)]


def check_inside(out_dir: Path, paths) -> None:
    """Refuse output paths that would resolve outside OUT_DIR."""
    root = Path(out_dir).resolve()
    for p in paths:
        q = Path(expand_pattern(str(p), 0.0)).resolve()
        if root != q and root not in q.parents:
            raise ScenesemError(f"output {p} would be written outside {out_dir}")


def recorded_path(path, base: Path, root: Path) -> str | None:
    """``path`` as a record in a file of folder ``base`` names it: relative to ``base`` (POSIX separators) when it
    lies inside ``root`` (OUT_DIR), else absolute; None stays None."""
    if path is None:
        return None
    full = Path(path).resolve()
    top = Path(root).resolve()
    if full != top and top not in full.parents:
        return str(full)
    try:
        return Path(os.path.relpath(full, Path(base).resolve())).as_posix()
    except ValueError:  # another drive (Windows): no relative path exists
        return str(full)


class OutDirLock:
    """An exclusive lock file in OUT_DIR; a stale lock (dead process on this host) is taken over."""

    def __init__(self, out_dir: Path):
        self.path = Path(out_dir) / LOCK_NAME
        self.held = False

    def __enter__(self):
        me = {"pid": os.getpid(), "host": socket.gethostname(), "started": _time.time()}
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                if self._stale():
                    self.path.unlink(missing_ok=True)
                    continue
                owner = self._owner()
                raise ScenesemError(
                    f"another scenesem run (pid {owner.get('pid')} on {owner.get('host')}) is writing into "
                    f"{self.path.parent}; wait for it, or delete {self.path} if it is dead"
                ) from None
            except PermissionError:
                raise ScenesemError(f"cannot write into {self.path.parent}: permission denied") from None
            except OSError as exc:
                raise ScenesemError(f"cannot write into {self.path.parent}: {exc.strerror}") from None
            with os.fdopen(fd, "w") as fh:
                json.dump(me, fh)
            self.held = True
            return self
        raise ScenesemError(f"could not take the lock {self.path}")

    def _owner(self) -> dict:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}

    def _stale(self) -> bool:
        owner = self._owner()
        if owner.get("host") != socket.gethostname() or not isinstance(owner.get("pid"), int):
            return False
        return not pid_alive(owner["pid"])

    def __exit__(self, *exc):
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False


def remove_stale_temps(out: Path) -> int:
    """Delete every temporary file of an interrupted atomic write under OUT_DIR.

    Called under the OUT_DIR lock, so no other run writes here: a temp of any
    pid (also of a worker on another host) belongs to a dead writer.
    """
    removed = 0
    for sub in (out, out / "renders", out / "semantics"):
        for p in sub.glob(f".*.{TEMP_TAG}*") if sub.is_dir() else ():
            if parse_temp_name(p.name) is not None:
                p.unlink(missing_ok=True)
                removed += 1
    return removed
