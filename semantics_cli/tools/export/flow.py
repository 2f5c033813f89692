"""``scenesem export flow``: a run's motion AOV as Middlebury ``.flo`` flow and occlusion PNGs per frame pair.

For every exported frame t of a source rendered with ``--aovs ...,motion``
(the sources of :func:`semantics_cli.dataset.semantics_files`), and each side
that is not held (the neighbour t +/- step exists):

* ``DIR/forward/<name>.flo`` - ``flow_fwd``: pixels, u right, v down, from the
  frame t to t + step (:mod:`.flo`); ``DIR/backward/<name>.flo`` - ``flow_bwd``;
* ``DIR/forward/<name>.occ.png``, ``DIR/backward/<name>.occ.png`` - 8-bit grey,
  255 where the pixel's point is occluded (hidden, off screen or behind the
  camera) at the other time, 0 where it is visible: what flow benchmarks evaluate on;
* ``DIR/images/<name>.png`` - the beauty tonemapped to 8-bit sRGB (when the
  render has one), so a pair's two images sit beside its flow;
* ``DIR/flow.json`` - the convention and one record per pair: ``frame``, ``to``
  (the other time), ``direction``, ``flow``, ``occlusion``, ``image`` and
  ``image_to`` (null when that frame is not exported), ``exr`` and ``semantics``,
  paths relative to ``DIR``.

``<name>`` is the semantics JSON's name without ``.json``. Frames that did not
verify are skipped unless ``include_unverified``, and so are frames rendered
without the motion AOV; the summary counts both. A source none of whose
frames has the motion AOV is refused in one line, and nothing is written.
Every file is written atomically and ``flow.json`` last; ``DIR`` must be
new, empty or an earlier flow export.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semantics_cli.dataset import Frame, semantics_files
from semantics_cli.errors import DatasetError, OutputError
from semantics_cli.io.atomic import atomic_output
from semantics_cli.io.images import write_png
from semantics_cli.model import aovs
from semantics_cli.tools.export.flo import write_flo
from semantics_cli.tools.export.tonemap import tonemap_srgb8

__all__ = ["FlowConfig", "FlowReport", "export_flow"]

MANIFEST = "flow.json"
_NO_MOTION = "frame(s) rendered without the motion AOV"
_DIRS = {"forward": "forward", "backward": "backward"}


@dataclass(frozen=True)
class FlowConfig:
    """Options of one flow export: ``source`` (run folder, index, JSON pattern or JSON), ``output`` folder."""

    source: str
    output: Path
    tonemap: str = "clamp"
    exposure: float = 0.0
    include_unverified: bool = False
    images: bool = True


@dataclass
class FlowReport:
    """What a flow export did."""

    output: Path
    frames: int = 0
    pairs: int = 0
    held: int = 0
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> frames
    failed_in_run: int = 0

    def summary(self) -> str:
        """One line: what was written and what was left out."""
        parts = [f"exported {self.pairs} flow pair(s) of {self.frames} frame(s) to {self.output}"]
        if self.held:
            parts.append(f"{self.held} side(s) held at the ends of the stage's range (no neighbour frame)")
        left = [f"{n} {why}" for why, n in sorted(self.skipped.items())]
        if left:
            parts.append(f"skipped {', '.join(left)}")
        if self.failed_in_run:
            parts.append(f"{self.failed_in_run} frame(s) failed in the run (no semantics)")
        return "; ".join(parts)


def _check_output(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST).is_file():
        raise OutputError(f"{out}: not empty and not an earlier flow export (no {MANIFEST}); pick a new folder")


def _name(frame: Frame) -> str:
    name = frame.json_path.name
    for suffix in (".json.gz", ".json"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return frame.json_path.stem


def _rel(path: Path, root: Path) -> str:
    return Path(os.path.relpath(Path(path).resolve(), root.resolve())).as_posix()


def _key(time: float) -> int:
    return int(round(float(time) * 1e6))


def export_flow(cfg: FlowConfig, progress=None) -> FlowReport:
    """Write the flow dataset (see the module docstring)."""
    out = Path(cfg.output)
    _check_output(out)
    refs, failed = semantics_files(cfg.source)
    report = FlowReport(out, failed_in_run=failed)
    made: list[Path] = []  # the dataset's folders, made when the first frame with flow is written

    def folder(sub: str) -> Path:
        if not made:
            for name in ("images", *_DIRS.values()):  # the dataset's folders
                try:
                    (out / name).mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise OutputError(f"{out / name}: cannot create ({exc.strerror})") from None
            made.append(out)
        return out / sub

    def skip(why: str) -> None:
        report.skipped[why] = report.skipped.get(why, 0) + 1

    if progress:
        progress(0, total=len(refs))
    records: list[dict] = []
    images: dict[int, str] = {}  # round(time code * 1e6) -> image
    for ref in refs:  # loop over frames
        frame = Frame(ref)
        if progress:
            progress(1)
        if frame.status != "verified" and not cfg.include_unverified:
            skip(f"{frame.status} frame(s) (pass --include-unverified)")
            continue
        if not frame.has_flow:
            skip(_NO_MOTION)
            continue
        name = _name(frame)
        fwd_time, bwd_time = frame.flow_times
        if cfg.images:
            try:
                rgb = frame.beauty[..., :3]
            except DatasetError:
                rgb = None
            if rgb is not None:
                image = folder("images") / f"{name}.png"
                write_png(image, tonemap_srgb8(rgb, cfg.tonemap, cfg.exposure))
                images[_key(frame.frame)] = _rel(image, out)
        for direction, flow, occluded, to in (("forward", frame.flow_fwd, frame.occluded_fwd, fwd_time),
                                              ("backward", frame.flow_bwd, frame.occluded_bwd, bwd_time)):
            if to is None:
                report.held += 1
                continue
            flo = folder(_DIRS[direction]) / f"{name}.flo"
            occ = folder(_DIRS[direction]) / f"{name}.occ.png"
            write_flo(flo, flow)
            write_png(occ, np.where(occluded, 255, 0).astype(np.uint8))
            records.append({
                "frame": frame.frame, "to": float(to), "direction": direction, "flow": _rel(flo, out),
                "occlusion": _rel(occ, out), "exr": _rel(frame.render_path, out),
                "semantics": _rel(frame.json_path, out), "width": frame.size[0], "height": frame.size[1],
            })  # fmt: skip
            report.pairs += 1
        report.frames += 1
        frame.release()
    if not made and report.skipped.get(_NO_MOTION):
        raise DatasetError(f"{cfg.source}: none of its {len(refs)} frame(s) was rendered with the motion AOV "
                           "(render or run with --aovs ...,motion); nothing written")
    folder("images")  # a source whose frames are all held or skipped still gets its (empty) dataset
    for rec in records:  # loop over pairs
        rec["image"] = images.get(_key(rec["frame"]))
        rec["image_to"] = images.get(_key(rec["to"]))
    manifest = {"convention": aovs.FLOW_CONVENTION, "format": "Middlebury .flo (float32 magic 202021.25, int32 "
                "width, int32 height, (u, v) float32 rows; u right, v down); occlusion PNGs 255 = occluded",
                "pairs": records}
    with atomic_output(out / MANIFEST) as tmp:
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return report
