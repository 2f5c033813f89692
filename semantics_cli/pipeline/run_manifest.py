"""What a run returns and leaves beside its frames: :class:`RunReport`, the sequence index and ``run.json``.

:class:`RunReport` is what :func:`~semantics_cli.pipeline.run.run_pipeline`
returns: every frame's :class:`~semantics_cli.pipeline.run_tasks.RunFrameResult`,
the timings, the cluster, the notes and warnings, the memory estimates.
:func:`write_index` writes ``semantics/index.jsonl`` (one line per frame: status,
files, verified, error); :func:`write_manifest` writes ``run.json``: the inputs
with their hashes, every option, the installed versions, the cluster, the
timings (with subdivision and skinning time), each frame's record, the notes,
the warnings shown and every distinct warning, the memory estimates and the exit
code. Both name the run's files relative to their own folder (``run.json``: to OUT_DIR;
the index: to ``semantics/``, so ``table.0001.json`` and ``../renders/table.0001.exr``),
files outside OUT_DIR (the scene) absolute: a moved or copied run folder reads its own
files (:func:`~semantics_cli.pipeline.run_outdir.recorded_path`).
"""

from __future__ import annotations

import json
import platform
from dataclasses import asdict, dataclass, field
from pathlib import Path

from semantics_cli import __version__
from semantics_cli.io.atomic import write_text
from semantics_cli.io.digest import file_sha256
from semantics_cli.pipeline.run_outdir import RunPaths, recorded_path
from semantics_cli.pipeline.run_tasks import RunFrameResult

__all__ = ["RunReport", "versions", "write_index", "write_manifest"]


@dataclass
class RunReport:
    """What :func:`~semantics_cli.pipeline.run.run_pipeline` returns; ``exit_code`` 0 when every frame verified."""

    out_dir: Path
    frames: list[RunFrameResult] = field(default_factory=list)
    encode_seconds: float = 0.0
    cluster_seconds: float = 0.0  # starting (or connecting to) the cluster
    frames_seconds: float = 0.0  # first submit to last result
    wall_seconds: float = 0.0
    workers: int = 0
    scheduler: str | None = None  # the scheduler's address
    dashboard: str | None = None  # the local cluster's dashboard link, when asked for
    tls: bool = False
    notes: list[str] = field(default_factory=list)
    #: the warning lines shown on the console, in order (lines many prims share folded: ``model.warning_lines``)
    warnings: list[str] = field(default_factory=list)
    #: the memory estimates and limits: ``encode`` (this process) and ``task`` (per worker)
    memory: dict | None = None
    #: every distinct warning raised, unfolded (encode, the workers' renders, the cluster)
    warning_details: list[str] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        ok = all(f.status in ("done", "kept") and f.verified for f in self.frames)
        return 0 if ok and self.frames else 1


def versions() -> dict:
    """Installed versions of scenesem's dependencies (package metadata, nothing imported)."""
    from importlib import metadata

    out = {"scenesem": __version__, "python": platform.python_version()}
    for dist in ("numpy", "usd-core", "OpenImageIO", "embreex", "click", "dask", "distributed"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def write_index(report: RunReport, path: Path) -> None:
    """``semantics/index.jsonl``: a line per frame, its files relative to the index's folder."""
    base, root = Path(path).parent, report.out_dir
    lines = [json.dumps({"frame": f.frame, "status": f.status, "exr": recorded_path(f.exr, base, root),
                         "json": recorded_path(f.json, base, root), "verified": f.verified, "error": f.error},
                        sort_keys=True) for f in report.frames]
    write_text(path, "\n".join(lines) + "\n")


def _plain(value):
    """Dataclass fields -> JSON values (paths as strings, tuples as lists)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return str(value) if isinstance(value, Path) else value


#: The options that name files (the run's scene, layer, render and semantics patterns, index).
_PATH_OPTIONS = frozenset({"scene", "output", "encoded", "renders", "index", "out_dir"})


def _recorded_options(options, root: Path):
    """The options with the files they name as :func:`recorded_path` names them from OUT_DIR."""
    if isinstance(options, dict):
        return {k: (recorded_path(v, root, root) if k in _PATH_OPTIONS and isinstance(v, str)
                    else _recorded_options(v, root)) for k, v in options.items()}
    return options


def _mean_skinning(frames: list[RunFrameResult]) -> float:
    """Mean UsdSkel skinning seconds of the frames rendered in this run (0 without skinned prims)."""
    done = [f.skinning_seconds for f in frames if f.status == "done"]
    return float(sum(done) / len(done)) if done else 0.0


def write_manifest(scene: Path, options: dict, report: RunReport, paths: RunPaths) -> None:
    """``run.json`` of a run of ``scene`` with ``options`` (the RunConfig as a dict: ``dataclasses.asdict``)."""
    scene = Path(scene)
    root = base = report.out_dir
    options = _recorded_options(_plain(options), root)

    def frame_record(f: RunFrameResult) -> dict:
        rec = {k: v for k, v in asdict(f).items() if k != "warnings"}
        rec["exr"], rec["json"] = recorded_path(f.exr, base, root), recorded_path(f.json, base, root)
        return rec

    manifest = {
        "schema": "scenesem.run/1",
        "inputs": {"scene": {"path": recorded_path(scene, base, root), "sha256": file_sha256(scene)}},
        "encoded": {"path": recorded_path(paths.encoded, base, root), "sha256": file_sha256(paths.encoded)},
        "options": options,
        "versions": versions(),
        "workers": report.workers,
        "cluster": {"scheduler": report.scheduler, "dashboard": report.dashboard, "tls": report.tls},
        "timings": {"encode_seconds": report.encode_seconds, "cluster_seconds": report.cluster_seconds,
                    "frames_seconds": report.frames_seconds, "wall_seconds": report.wall_seconds,
                    "subdivision_seconds": sum(f.subdivision_seconds for f in report.frames),
                    "skinning_seconds_per_frame": _mean_skinning(report.frames)},
        "frames": [frame_record(f) for f in report.frames],
        "notes": report.notes,
        "warnings": report.warnings,
        "memory": report.memory,
        "warning_details": report.warning_details,
        "exit_code": report.exit_code,
    }
    write_text(paths.manifest, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
