"""What a run leaves beside its frames: the sequence index and the manifest ``run.json``.

:func:`write_index` writes ``semantics/index.jsonl`` (one line per frame: status,
files, verified, error); :func:`write_manifest` writes ``run.json``: the inputs
with their hashes, every option, the installed versions, the cluster, the
timings (with subdivision and skinning time), each frame's record, the notes,
the warnings shown and every distinct warning, the memory estimates and the exit
code.
"""

from __future__ import annotations

import json
import platform
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from semantics_cli import __version__
from semantics_cli.io.atomic import write_text
from semantics_cli.io.digest import file_sha256

if TYPE_CHECKING:
    from semantics_cli.pipeline.run import RunConfig, RunReport
    from semantics_cli.pipeline.run_outdir import RunPaths
    from semantics_cli.pipeline.run_tasks import RunFrameResult

__all__ = ["versions", "write_index", "write_manifest"]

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
    lines = [json.dumps({"frame": f.frame, "status": f.status, "exr": f.exr, "json": f.json,
                         "verified": f.verified, "error": f.error}, sort_keys=True) for f in report.frames]
    write_text(path, "\n".join(lines) + "\n")


def _plain(value):
    """Dataclass fields -> JSON values (paths as strings, tuples as lists)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return str(value) if isinstance(value, Path) else value


def _mean_skinning(frames: list[RunFrameResult]) -> float:
    """Mean UsdSkel skinning seconds of the frames rendered in this run (0 without skinned prims)."""
    done = [f.skinning_seconds for f in frames if f.status == "done"]
    return float(sum(done) / len(done)) if done else 0.0


def write_manifest(cfg: RunConfig, report: RunReport, paths: RunPaths) -> None:
    scene = Path(cfg.scene)
    options = _plain(asdict(cfg))
    manifest = {
        "schema": "scenesem.run/1",
        "inputs": {"scene": {"path": str(scene.resolve()), "sha256": file_sha256(scene)}},
        "encoded": {"path": str(paths.encoded), "sha256": file_sha256(paths.encoded)},
        "options": options,
        "versions": versions(),
        "workers": report.workers,
        "cluster": {"scheduler": report.scheduler, "dashboard": report.dashboard, "tls": report.tls},
        "timings": {"encode_seconds": report.encode_seconds, "cluster_seconds": report.cluster_seconds,
                    "frames_seconds": report.frames_seconds, "wall_seconds": report.wall_seconds,
                    "subdivision_seconds": sum(f.subdivision_seconds for f in report.frames),
                    "skinning_seconds_per_frame": _mean_skinning(report.frames)},
        "frames": [{k: v for k, v in asdict(f).items() if k != "warnings"} for f in report.frames],
        "notes": report.notes,
        "warnings": report.warnings,
        "memory": report.memory,
        "warning_details": report.warning_details,
        "exit_code": report.exit_code,
    }
    write_text(paths.manifest, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
