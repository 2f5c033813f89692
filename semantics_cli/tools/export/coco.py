"""``scenesem export coco``: rendered frames and their semantics as a COCO instance-segmentation dataset.

Writes ``OUT/annotations.json`` and ``OUT/images/<json stem>.png``:

* one image per exported frame: the beauty tonemapped to 8-bit sRGB RGB
  (:mod:`.tonemap`; the beauty's alpha is not written), with the COCO fields
  ``id``, ``file_name`` (relative to ``OUT/images``), ``width``, ``height`` and
  scenesem's ``frame``, ``time_code``, ``exr_file`` (the linear render) and
  ``semantics_file``, both relative to ``OUT``, and ``verification`` (the frame's
  status); with ``blocks`` also ``frameblocks`` (below);
* one annotation per object with pixels in a frame, from the exact ``id.object``
  AOV (never the filtered beauty or Cryptomatte): ``segmentation`` as compressed
  COCO RLE (:mod:`.rle`), ``area`` (its pixel count), ``bbox`` (``[x, y, w, h]``,
  tight on its pixels), ``iscrowd`` 0, ``category_id`` and ``attributes``
  (``prim_path``, ``object_index`` into the JSON's ``objects``, ``labels`` of the
  taxonomy, ``occlusion``);
* categories: one per UsdSemantics label of the chosen taxonomy (``class`` by
  default); an object's category is its first label in that taxonomy, its own
  before its ancestors' (``objects[].taxonomies``); objects without one go to
  the category :data:`UNLABELED` or, with ``skip_unlabeled``, get no
  annotation. Category ids follow the sorted labels of the first exported frame
  (every object it lists, visible or not); labels met later are appended.
  A JSON from before ``taxonomies`` existed has only the flat ``labels`` (every
  taxonomy): its first label is used whatever the taxonomy, and the summary
  says so.

Frames whose verification status is not ``verified`` are skipped unless
``include_unverified``; frames an index lists as failed have no semantics and
are never exported; the summary counts both.

``frameblocks`` (with ``blocks``): ``cols``, ``rows``, ``bits``, ``layout``;
``bounds`` per block (``[x0, y0, x1, y1]``, upper bounds exclusive, block
``b = i * cols + j``); and the objects visible in each block in the
compressed-row form of the JSON's ``block_objects``: the annotation ids of block
``b`` are ``annotation_ids[start[b]:start[b + 1]]`` and their pixels in the block
``pixels[start[b]:start[b + 1]]`` (objects without an annotation left out).

Frames are streamed (``workers`` processes, in frame order); only a name and a
few counters per frame stay in memory, and the image and annotation records go
to files in a staging folder that ``annotations.json`` is assembled from at the
end. Nothing is half-written: the PNGs go to a hidden staging folder inside OUT
that replaces ``OUT/images`` when every frame succeeded, and ``annotations.json``
is written atomically last; on any error OUT is left as it was.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import json
import multiprocessing
import os
import secrets
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semantics_cli.dataset import Frame, SemanticsRef, semantics_files
from semantics_cli.errors import DatasetError, OutputError
from semantics_cli.io.atomic import TEMP_TAG, atomic_output, parse_temp_name, pid_alive
from semantics_cli.io.images import write_png
from semantics_cli.tools.export.rle import encode_labels
from semantics_cli.tools.export.tonemap import OPERATORS, tonemap_srgb8

__all__ = ["UNLABELED", "CocoConfig", "CocoReport", "export_coco"]

#: The category of objects without a label in the chosen taxonomy.
UNLABELED = "unlabeled"
ANNOTATIONS = "annotations.json"
IMAGES = "images"
# zlib level 4 without row filters: on path-traced (noisy) 1080p frames about 4x faster to write than
# OpenImageIO's defaults (level 6, adaptive filters) and 15-30 % smaller (measured on the bundled scene)
PNG_COMPRESSION = 4
PNG_FILTER = "none"


@dataclass(frozen=True)
class CocoConfig:
    """Options of one export.

    Attributes
    ----------
    source : str
        A run folder, an index, a JSON pattern or a JSON (:func:`semantics_cli.dataset.semantics_files`).
    output : Path
        The dataset folder (created; may exist empty or hold an earlier export).
    tonemap : {"clamp", "reinhard", "aces"}
    exposure : float
        Stops applied before the tonemap.
    taxonomy : str
        UsdSemantics taxonomy of the categories.
    skip_unlabeled : bool
        No annotation for objects without a label (else category :data:`UNLABELED`).
    include_unverified : bool
        Also export frames whose verification status is not ``verified``.
    blocks : bool
        Add the frameblock grid to every image record.
    workers : int
        Processes (0: one per core, at most one per frame; 1: in this process).
    """

    source: str
    output: Path
    tonemap: str = "clamp"
    exposure: float = 0.0
    taxonomy: str = "class"
    skip_unlabeled: bool = False
    include_unverified: bool = False
    blocks: bool = False
    workers: int = 0


@dataclass
class CocoReport:
    """What an export did."""

    output: Path
    images: int = 0
    annotations: int = 0
    categories: list[str] = field(default_factory=list)
    skipped: dict[str, int] = field(default_factory=dict)  # verification status -> frames skipped
    failed_in_run: int = 0
    unlabeled_skipped: int = 0
    flat_label_frames: int = 0
    workers: int = 1
    seconds: float = 0.0

    def summary(self) -> str:
        """One line: what was written and what was left out, and why."""
        parts = [f"exported {self.images} images, {self.annotations} annotations in "
                 f"{len(self.categories)} categories to {self.output}"]
        left = [f"{n} {status}" for status, n in sorted(self.skipped.items())]
        if left:
            parts.append(f"skipped {', '.join(left)} frame(s) (pass --include-unverified to keep them)")
        if self.failed_in_run:
            parts.append(f"{self.failed_in_run} frame(s) failed in the run (no semantics)")
        if self.unlabeled_skipped:
            parts.append(f"{self.unlabeled_skipped} unlabeled object(s) skipped")
        if self.flat_label_frames:
            parts.append(f"{self.flat_label_frames} frame(s) without per-taxonomy labels used their flat labels")
        return "; ".join(parts) + f" ({self.seconds:.1f} s, {self.workers} worker(s))"


@dataclass
class _FrameResult:
    """A worker's answer for one frame: small records only (the PNG is already written)."""

    status: str
    exported: bool
    image: dict | None = None
    annotations: list[dict] | None = None
    categories: list[str] | None = None
    block_annotations: np.ndarray | None = None  # local annotation index per kept (block, object) pair
    unlabeled_skipped: int = 0
    flat_labels: bool = False


def _category(obj: dict, taxonomy: str, flat: bool) -> tuple[str | None, list[str]]:
    """(category name or None when unlabelled, the labels of the taxonomy)."""
    labels = list(obj.get("labels") or []) if flat else list((obj.get("taxonomies") or {}).get(taxonomy) or [])
    return (labels[0] if labels else None), labels


def _frameblocks(doc: dict, local_of_object: np.ndarray) -> tuple[dict, np.ndarray]:
    """The image's ``frameblocks`` record (annotation ids still local) and the local ids of its pairs."""
    blocks, pairs = doc["blocks"], doc["block_objects"]
    nb = int(blocks["count"])
    block = np.asarray(pairs["block"], dtype=np.int64)
    obj = np.asarray(pairs["object"], dtype=np.int64)
    visible = np.asarray(pairs["visible"], dtype=bool)
    pixels = np.asarray(pairs["pixels"], dtype=np.int64)
    keep = visible & (local_of_object[obj] >= 0) if obj.size else np.zeros(0, bool)
    order = np.argsort(block[keep], kind="stable")
    kept_block = block[keep][order]
    record = {
        "cols": int(doc["cols"]), "rows": int(doc["rows"]), "bits": int(doc["bits"]), "layout": doc["layout"],
        "bounds": blocks["bounds"],
        "start": np.searchsorted(kept_block, np.arange(nb + 1)).tolist(),
        "pixels": pixels[keep][order].tolist(),
    }  # fmt: skip
    return record, local_of_object[obj[keep][order]]


def _export_frame(ref: SemanticsRef, cfg: CocoConfig, staging: Path, out: Path, name: str) -> _FrameResult:
    """Read one frame, write its PNG into ``staging`` and return its records (runs in a worker)."""
    frame = Frame(ref)
    doc = frame.semantics
    status = frame.status
    if status != "verified" and not cfg.include_unverified:
        return _FrameResult(status, False)
    objects = doc["objects"]
    flat = bool(objects) and not all("taxonomies" in o for o in objects)
    named = [_category(o, cfg.taxonomy, flat) for o in objects]  # loop over objects
    categories = sorted({c if c is not None else UNLABELED for c, _ in named
                         if c is not None or not cfg.skip_unlabeled})  # fmt: skip
    frame.load(beauty=True, ids=True, codes=False)
    beauty = frame.beauty_native
    write_png(staging / f"{name}.png", tonemap_srgb8(beauty[:, :, :3], cfg.tonemap, cfg.exposure),
              compression=PNG_COMPRESSION, png_filter=PNG_FILTER)
    k = len(objects)
    with_pixels = np.flatnonzero(frame.object_pixels > 0)
    labelled = np.array([named[i][0] is not None for i in with_pixels.tolist()], dtype=bool)
    annotated = with_pixels if not cfg.skip_unlabeled else with_pixels[labelled]
    # the id AOV as stored, each annotated object by its id value: no per-pixel remapping
    batch = encode_labels(frame.id_aov, frame.id_values(annotated))
    local_of_object = np.full(k, -1, np.int64)
    local_of_object[annotated] = np.arange(annotated.size)
    annotations = []
    for n, i in enumerate(annotated.tolist()):  # loop over the frame's annotations
        o = objects[i]
        category, labels = named[i]
        annotations.append({
            "category": category if category is not None else UNLABELED,
            "segmentation": batch.segmentation(n),
            "area": int(batch.areas[n]),
            "bbox": batch.bboxes[n].tolist(),
            "iscrowd": 0,
            "attributes": {"prim_path": o["path"], "object_index": i, "labels": labels,
                           "occlusion": o.get("occlusion")},
        })  # fmt: skip
    h, w = frame.id_aov.shape
    image = {
        "file_name": f"{name}.png", "width": int(w), "height": int(h),
        "frame": doc.get("frame"), "time_code": doc.get("time_code"),
        "exr_file": os.path.relpath(frame.render_path.resolve(), out.resolve()),
        "semantics_file": os.path.relpath(frame.json_path.resolve(), out.resolve()),
        "verification": status,
    }  # fmt: skip
    block_annotations = None
    if cfg.blocks:
        image["frameblocks"], block_annotations = _frameblocks(doc, local_of_object)
    return _FrameResult(status, True, image, annotations, categories, block_annotations,
                        int(with_pixels.size - annotated.size), flat)


def _remove_stale_staging(out: Path) -> None:
    """Staging folders of exports that were killed (their pid is gone)."""
    for p in out.glob(f".*.{TEMP_TAG}*"):
        parsed = parse_temp_name(p.name)
        if parsed is not None and not pid_alive(parsed[1]):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)


def _check_output(out: Path) -> bool:
    """Refuse a folder holding anything but an earlier export; True when it had to be created."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if not out.exists():
        try:
            out.mkdir(parents=True)
        except OSError as exc:
            raise OutputError(f"cannot create {out}: {exc.strerror or exc}") from None
        return True
    _remove_stale_staging(out)
    foreign = [p.name for p in out.iterdir() if p.name not in (ANNOTATIONS, IMAGES) and parse_temp_name(p.name) is None]
    if foreign:
        raise OutputError(
            f"{out}: holds {foreign[0]!r}, not an earlier export (only {ANNOTATIONS} and {IMAGES}/): "
            "choose an empty or new folder"
        )
    return False


class _Writer:
    """The streamed records: image and annotation JSON lines in the staging folder, ids given in order."""

    def __init__(self, staging: Path, cfg: CocoConfig):
        self.cfg = cfg
        self.images_part = open(staging / ".images.part", "w", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self.annotations_part = open(staging / ".annotations.part", "w", encoding="utf-8")  # noqa: SIM115
        self.categories: dict[str, int] = {}
        self.names: set[str] = set()
        self.images = 0
        self.annotations = 0

    def add(self, result: _FrameResult) -> None:
        for name in result.categories:  # sorted; new ones appended
            self.categories.setdefault(name, len(self.categories) + 1)
        self.images += 1
        image_id = self.images
        first = self.annotations + 1
        image = {"id": image_id, **result.image}
        if result.block_annotations is not None:
            image["frameblocks"]["annotation_ids"] = (result.block_annotations + first).tolist()
        sep = ",\n" if image_id > 1 else ""
        self.images_part.write(sep + json.dumps(image, separators=(",", ":")))
        for n, ann in enumerate(result.annotations):  # loop over the frame's annotations
            record = {"id": first + n, "image_id": image_id, "category_id": self.categories[ann.pop("category")], **ann}
            sep = ",\n" if self.annotations > 0 else ""
            self.annotations_part.write(sep + json.dumps(record, separators=(",", ":")))
            self.annotations += 1

    def close(self) -> None:
        self.images_part.close()
        self.annotations_part.close()

    def assemble(self, path: Path, info: dict) -> None:
        """Write the final JSON to ``path``: head, the streamed parts copied, tail."""
        categories = [{"id": i, "name": n, "supercategory": self.cfg.taxonomy} for n, i in self.categories.items()]
        with open(path, "x", encoding="utf-8") as fh:
            fh.write('{"info":' + json.dumps(info, sort_keys=True) + ',"licenses":[],"categories":')
            fh.write(json.dumps(categories) + ',\n"images":[\n')
            with open(self.images_part.name, encoding="utf-8") as part:
                shutil.copyfileobj(part, fh)
            fh.write('\n],\n"annotations":[\n')
            with open(self.annotations_part.name, encoding="utf-8") as part:
                shutil.copyfileobj(part, fh)
            fh.write("\n]}\n")


def _results(refs, cfg: CocoConfig, staging: Path, out: Path, names: list[str], workers: int):
    """Each frame's result in frame order, at most 2 * workers frames in flight."""
    if workers <= 1:
        for ref, name in zip(refs, names, strict=True):  # loop over frames
            yield _export_frame(ref, cfg, staging, out, name)
        return
    ctx = multiprocessing.get_context("spawn")  # no fork of a process holding OpenImageIO threads
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending: collections.deque = collections.deque()
        jobs = iter(zip(refs, names, strict=True))
        try:
            for ref, name in jobs:  # loop over frames
                pending.append(pool.submit(_export_frame, ref, cfg, staging, out, name))
                if len(pending) >= 2 * workers:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for fut in pending:
                fut.cancel()


def export_coco(cfg: CocoConfig, progress=None) -> CocoReport:
    """Export a sequence as a COCO instance-segmentation dataset (see the module docstring).

    Parameters
    ----------
    cfg : CocoConfig
    progress : callable or None
        ``progress(n, total=...)`` after every frame.

    With more than one worker, frames go to spawned processes (never forked: a
    fork would copy OpenImageIO's thread pools): a script calling this must do
    so under ``if __name__ == "__main__":``, as with any ``multiprocessing`` use.

    Returns
    -------
    CocoReport

    Raises
    ------
    DatasetError
        A foreign JSON, a missing render, a render that disagrees with its JSON,
        or nothing to export. OUT is left as it was.
    OutputError
        OUT cannot be written or holds other files.
    """
    t0 = time.perf_counter()
    if cfg.tonemap not in OPERATORS:
        raise DatasetError(f"unknown tonemap {cfg.tonemap!r} (use {', '.join(OPERATORS)})")
    if not np.isfinite(cfg.exposure) or abs(cfg.exposure) > 64:
        raise DatasetError(f"exposure must be a finite number of stops in [-64, 64], got {cfg.exposure}")
    refs, failed = semantics_files(cfg.source)
    names = [r.json.name.removesuffix(".json") for r in refs]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise DatasetError(f"{cfg.source}: two semantics files are named {dup}.json; the image names would clash")
    out = Path(cfg.output)
    created = _check_output(out)
    staging = out / f".{IMAGES}.{os.getpid()}.{secrets.token_hex(4)}.{TEMP_TAG}"
    workers = cfg.workers or (os.cpu_count() or 1)
    workers = max(1, min(workers, len(refs)))
    report = CocoReport(out, failed_in_run=failed, workers=workers)
    images = out / IMAGES
    old = out / f".{IMAGES}.old.{os.getpid()}.{secrets.token_hex(4)}.{TEMP_TAG}"
    writer = None
    try:
        staging.mkdir()
        writer = _Writer(staging, cfg)
        for result in _results(refs, cfg, staging, out, names, workers):  # loop over frames
            if progress is not None:
                progress(1, total=len(refs))
            if not result.exported:
                report.skipped[result.status] = report.skipped.get(result.status, 0) + 1
                continue
            writer.add(result)
            report.unlabeled_skipped += result.unlabeled_skipped
            report.flat_label_frames += int(result.flat_labels)
        writer.close()
        if writer.images == 0:
            skipped = ", ".join(f"{n} {s}" for s, n in sorted(report.skipped.items())) or "none"
            raise DatasetError(f"{cfg.source}: no frame to export (skipped: {skipped}; "
                               f"{failed} failed in the run); --include-unverified exports unverified frames")
        info = {"description": "scenesem COCO instance segmentation export", "version": "1.0",
                "tonemap": cfg.tonemap, "exposure": cfg.exposure, "taxonomy": cfg.taxonomy,
                "unlabeled_category": None if cfg.skip_unlabeled else UNLABELED,
                "include_unverified": cfg.include_unverified, "frameblocks": cfg.blocks}  # fmt: skip
        with atomic_output(out / ANNOTATIONS, error=OutputError) as tmp:
            writer.assemble(tmp, info)
            (staging / ".images.part").unlink()
            (staging / ".annotations.part").unlink()
            moved = images.exists()
            if moved:
                os.replace(images, old)
            try:
                os.replace(staging, images)
            except OSError:
                if moved:
                    os.replace(old, images)
                raise
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        if writer is not None:
            writer.close()
        shutil.rmtree(staging, ignore_errors=True)
        if created:
            with contextlib.suppress(OSError):
                shutil.rmtree(out)
        raise
    report.images, report.annotations = writer.images, writer.annotations
    report.categories = list(writer.categories)
    report.seconds = time.perf_counter() - t0
    return report
