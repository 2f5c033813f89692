"""The sequence driver of ``scenesem decode``: options, the shared stage, one frame, all frames.

Owns :class:`DecodeConfig`, opening the encoded stage and its encoding once per
run, decoding one frame (read, header check, attribution, verification,
semantics, the atomic JSON write), :func:`decode_sequence` with its JSON Lines
index, and :func:`decode_frame_files`, the per-frame task of ``scenesem run``.
A frame that cannot be decoded is recorded with one line and the run goes on.
"""

from __future__ import annotations

import math
import os
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semantics_cli.errors import DecodeError, ImageError
from semantics_cli.frameblock.codec import LAYOUTS, BlockGrid, check_bits
from semantics_cli.io import cryptomatte
from semantics_cli.io.atomic import write_text
from semantics_cli.io.digest import file_sha256
from semantics_cli.model import aovs
from semantics_cli.model.camera import same_camera
from semantics_cli.model.frames import (
    expand_pattern,
    frame_label,
    has_frame_placeholder,
    parse_frames,
)
from semantics_cli.model.progress import Progress
from semantics_cli.model.subdiv.levels import SubdivisionOptions, levels_digest, options_for_level
from semantics_cli.pipeline.decode import checks
from semantics_cli.pipeline.decode.attribute import (
    attribute_codes,
    attribute_crypto,
    shared_code_list,
    shared_groups,
)
from semantics_cli.pipeline.decode.files import default_index_path, read_semantics, write_semantics
from semantics_cli.pipeline.decode.header import check_header
from semantics_cli.pipeline.decode.read import MaskImage, mask_of_parts, read_mask
from semantics_cli.pipeline.decode.report import DecodeFrameResult, DecodeReport
from semantics_cli.pipeline.decode.verify import build_pairs
from semantics_cli.pipeline.run_outdir import recorded_path
from semantics_cli.pipeline.semantics.model import (
    SCHEMA_VERSION,
    BlockText,
    FrameSemantics,
    ObjectTable,
    PixelStats,
    dumps,
)
from semantics_cli.pipeline.semantics.raster import SpanCache, loose_bboxes, pixel_bboxes, unoccluded_pixels


@dataclass(frozen=True)
class DecodeConfig:
    """Options of one decode run (see ``scenesem decode --help``).

    Attributes
    ----------
    encoded : Path or None
        The encoded stage (a layer written by ``scenesem encode``). None decodes
        Cryptomatte renders without a stage (image-space fields only).
    renders : str
        Render file pattern (``####`` etc., see :func:`semantics_cli.model.frames.expand_pattern`).
    output : str
        Semantics JSON pattern.
    name : str or None
        Encoding name (default: the only one).
    frames : str or None
        Frame spec (default: every encoded frame).
    cutoff : float
        Neighbour distance cutoff, scene units.
    strict : bool
        Ghost blocks fail a frame.
    cryptomatte : str, True or None
        Decode this Cryptomatte layer (True: the file's only layer) instead of the mask AOV.
    bits, layout, resolution
        Grid of a stage-less decode (resolution defaults to the image's); with a
        stage they must agree with the encoding when given.
    index : Path or None
        The sequence index (default: ``<output stem>.index.jsonl`` beside the outputs).
    subdivision_level : int or None
        Must agree with the encoding's subdivision choice when given (the stage
        is always re-cast with the levels the encoding recorded).
    """

    encoded: Path | None
    renders: str
    output: str
    name: str | None = None
    frames: str | None = None
    cutoff: float = 100.0
    strict: bool = False
    cryptomatte: str | bool | None = None
    bits: int | None = None
    layout: str | None = None
    resolution: tuple[int, int] | None = None
    index: Path | None = None
    #: bytes; None: the default limit (see :mod:`semantics_cli.pipeline.limits`)
    max_memory: int | None = None
    subdivision_level: int | None = None


class _Sequence:
    """What every frame of one run shares: the stage, the encoding, the grid."""

    def __init__(self, cfg: DecodeConfig):
        self.cfg = cfg
        self.stage = None
        self.enc = None
        self.grid: BlockGrid | None = None
        if cfg.layout is not None and cfg.layout not in LAYOUTS:
            raise DecodeError(f"--layout must be one of {', '.join(LAYOUTS)}, got {cfg.layout!r}")
        if cfg.bits is not None:
            check_bits(cfg.bits)
        if not (isinstance(cfg.cutoff, int | float) and math.isfinite(cfg.cutoff) and cfg.cutoff >= 0):
            raise DecodeError(f"--cutoff must be a finite distance >= 0, got {cfg.cutoff!r}")
        if cfg.encoded is not None:
            self._open_stage()
        else:
            if not cfg.cryptomatte:
                raise DecodeError(
                    "without an encoded stage, decode reads Cryptomatte renders only (pass --cryptomatte): "
                    "the mask AOV is verified against the stage's codes"
                )
            if cfg.bits is None:
                raise DecodeError("without an encoded stage, give the grid's --bits (and --layout)")
            try:
                if cfg.frames is not None:
                    self.times = parse_frames(cfg.frames, 0.0, 0.0)
                elif has_frame_placeholder(cfg.renders):
                    raise DecodeError("without an encoded stage, give --frames for a render pattern with ####")
                else:
                    self.times = [0.0]
            except ValueError as exc:
                raise DecodeError(str(exc)) from exc
        if len(self.times) > 1:
            for what, pattern in (("render", cfg.renders), ("output", cfg.output)):
                if not has_frame_placeholder(pattern):
                    raise DecodeError(f"the {what} pattern {pattern!r} needs a frame placeholder (####) "
                                      f"for {len(self.times)} frames")
        self._grids: dict[tuple[int, int], BlockGrid] = {}
        self.block_text = BlockText()  # the block table's fixed fields as JSON, for the next frame

    def _open_stage(self) -> None:
        from semantics_cli.usd import schema as usd_schema
        from semantics_cli.usd.stage import StageScene

        cfg = self.cfg
        self.stage = StageScene.open(cfg.encoded)
        self.layer_digest = file_sha256(cfg.encoded)
        self.recaster = checks.Recaster()
        self.spans = SpanCache()  # static objects' raster spans, computed once per sequence
        self.enc = usd_schema.read_encoding(self.stage.stage, cfg.name)
        meta = self.enc.meta
        encoded = SubdivisionOptions.of_record(meta.subdivision)
        try:
            asked = options_for_level(cfg.subdivision_level)
        except ValueError as exc:
            raise DecodeError(str(exc)) from None
        if asked is not None and asked != encoded:
            raise DecodeError(f"--subdivision-level {'auto' if asked.automatic else asked.level} disagrees with "
                              f"encoding {self.enc.name!r} ({encoded.describe()})")
        self.stage.set_subdivision(encoded)  # the surface encode refined, at the levels it recorded
        self.grid = BlockGrid(meta.bits, meta.layout, meta.width, meta.height)
        self.camera_path = meta.camera
        self.conform = meta.conform
        g = self.grid
        for opt, given, have in (("--bits", cfg.bits, g.bits), ("--layout", cfg.layout, g.layout),
                                 ("--resolution", tuple(cfg.resolution) if cfg.resolution else None, (g.width, g.height))):
            if given is not None and given != have:
                raise DecodeError(f"{opt} {given} disagrees with encoding {self.enc.name!r} ({have})")
        if not self.enc.frames:
            raise DecodeError(f"encoding {self.enc.name!r} holds no frames")
        try:
            if cfg.frames is None:
                self.times = list(self.enc.frames)
            else:
                self.times = parse_frames(cfg.frames, self.enc.frames[0], self.enc.frames[-1])
        except ValueError as exc:
            raise DecodeError(str(exc)) from exc

    def grid_for(self, width: int, height: int) -> BlockGrid:
        if self.grid is not None:
            return self.grid
        cfg = self.cfg
        if cfg.resolution is not None and tuple(cfg.resolution) != (width, height):
            raise DecodeError(f"render is {width}x{height}, --resolution says {cfg.resolution[0]}x{cfg.resolution[1]}")
        key = (width, height)
        if key not in self._grids:
            self._grids[key] = BlockGrid(int(cfg.bits), cfg.layout or "seed", width, height)
        return self._grids[key]

    # --------------------------------------------------------------- frames
    def decode_frame(self, t: float, parts: list | None = None, scene=None) -> DecodeFrameResult:
        """Decode frame ``t``; ``parts``: the EXR parts just written to its render (not read back).

        ``scene``: the :class:`~semantics_cli.pipeline.render.RenderedScene` the render was made
        from in this process, reused for the stage's frame and the re-cast when it is this stage's
        frame ``t`` seen by this encoding's camera (else the stage is read as without it).
        """
        cfg = self.cfg
        render = expand_pattern(cfg.renders, t)
        out_path = expand_pattern(cfg.output, t)
        seconds: dict[str, float] = {}
        outcome = DecodeFrameResult(t, render, None, "failed", seconds=seconds)
        t0 = _time.perf_counter()
        f_index = None
        if self.enc is not None:
            try:
                f_index = self.enc.frame_index(t)
            except KeyError:
                outcome.error = (f"frame {frame_label(t)} was not encoded (encoding {self.enc.name!r} holds "
                                 f"{len(self.enc.frames)} frames, {frame_label(self.enc.frames[0])}.."
                                 f"{frame_label(self.enc.frames[-1])})")
                return outcome
        if not Path(render).exists():
            outcome.error = f"render {render} is missing"
            return outcome
        bits = self.grid.bits if self.grid is not None else int(cfg.bits)
        try:
            img = mask_of_parts(render, parts, bits) if parts is not None and not cfg.cryptomatte else None
            img = img or read_mask(render, bits, cfg.cryptomatte)
            grid = self.grid_for(img.width, img.height)
            levels = self.enc.meta.subdivision.levels_at(f_index) if self.enc is not None else {}
            header = check_header(Path(render), img, self.enc.name if self.enc else None, grid,
                                  t if self.enc is not None else None,
                                  subdivision_levels=levels_digest(levels) if self.enc is not None else None)
        except (ImageError, DecodeError) as exc:
            outcome.error = str(exc)
            return outcome
        seconds["read"] = _time.perf_counter() - t0
        # the JSON names its image relative to itself, so moved or re-run outputs stay identical
        render_ref = Path(os.path.relpath(Path(render).resolve(), Path(out_path).resolve().parent)).as_posix()
        try:
            doc_sem = self._semantics(t, f_index, render_ref, img, grid, header, seconds, scene)
            _add_motion(doc_sem, render, parts if not cfg.cryptomatte else None, img, seconds)
        except (ImageError, DecodeError) as exc:
            outcome.error = str(exc)
            return outcome
        ver = doc_sem.verification
        t3 = _time.perf_counter()
        made = [0.0, None]  # seconds spent making the pieces, the error that stopped them

        def pieces():  # the JSON made piece by piece while it is written (a million objects' text never at once)
            it = doc_sem.iter_json(self.block_text)
            while True:
                t = _time.perf_counter()
                try:
                    piece = next(it)
                except StopIteration:
                    return
                except DecodeError as exc:  # e.g. a non-finite number: the frame fails, nothing is written
                    made[1] = exc
                    raise
                finally:
                    made[0] += _time.perf_counter() - t
                yield piece

        try:
            write_semantics(out_path, pieces())
        except DecodeError:
            if made[1] is None:
                raise
            outcome.error = str(made[1])
            return outcome
        seconds["semantics"] = seconds.get("semantics", 0.0) + made[0]
        seconds["write"] = _time.perf_counter() - t3 - made[0]
        outcome.output = out_path
        outcome.status = ver.status
        outcome.failures = list(ver.failures)
        outcome.summary = ver.summary()
        return outcome

    def _semantics(self, t, f_index, render, img: MaskImage, grid: BlockGrid, header: dict, seconds,
                   scene=None) -> FrameSemantics:
        cfg = self.cfg
        frame = camera = None
        t1 = _time.perf_counter()
        if self.enc is not None:
            enc = self.enc
            paths = enc.objects
            k = len(paths)
            codes = enc.codes[f_index]
            exact = enc.blocks[f_index] if enc.blocks else None
            camera = self.stage.camera(self.camera_path, t, grid.width, grid.height, self.conform)
            if scene is not None and not (Path(scene.stage_path).resolve() == Path(self.cfg.encoded).resolve()
                                          and scene.frame.time == t and same_camera(scene.camera, camera)):
                scene = None
            levels = enc.meta.subdivision.levels_at(f_index)
            frame = scene.frame if scene is not None else self.stage.frame(t, camera=camera, levels=levels)
            where = {p: i for i, p in enumerate(frame.paths)}
            frame_of_table = np.array([where.get(p, -1) for p in paths], dtype=np.int64)  # loop over objects
            table_of_frame = np.full(frame.num_objects, -1, dtype=np.int64)
            table_of_frame[frame_of_table[frame_of_table >= 0]] = np.flatnonzero(frame_of_table >= 0)
            exists = frame_of_table >= 0
            wfo = np.full((k, 4, 4), np.nan)
            wfo[exists] = frame.world_from_object[frame_of_table[exists]]
            present = np.zeros(k, dtype=bool)
            present[exists] = frame.present[frame_of_table[exists]]
            labels = tuple(tuple(frame.labels[j]) if j >= 0 and j < len(frame.labels) else () for j in frame_of_table)
            taxonomies = tuple(frame.taxonomies[j] if 0 <= j < len(frame.taxonomies) else () for j in frame_of_table)
            bounds = np.full((k, 2, 3), np.nan)
            bounds[exists] = frame.bounds[frame_of_table[exists]]
            table = ObjectTable(paths, tuple(enc.anchors), labels, present, wfo, codes, grid.bits, bounds=bounds,
                                taxonomies=taxonomies)
            missing = [p for p, e in zip(paths, exists, strict=True) if not e]
        else:
            codes = exact = None
            table = self._crypto_table(img)
            k = table.size
            paths = table.paths
            missing = []
        seconds["scene"] = _time.perf_counter() - t1
        t2 = _time.perf_counter()
        if img.crypto is not None:
            if table.crypto_ids is None:
                table.crypto_ids = img.crypto.id_of(list(paths)).view(np.uint32)
            att = attribute_crypto(img, table.crypto_ids, paths, grid)
            if codes is not None:  # Cryptomatte names are unique per object
                _, _, groups = shared_groups(codes) if k else (None, None, [])
                att.shares = groups
                att.verification.shared_codes = shared_code_list(groups, codes, paths, grid.bits, True)
        else:
            att = attribute_codes(img, codes, paths, grid.bits)
        ver = att.verification
        ver.header = header
        if missing:
            ver.notes.append(f"{len(missing)} encoded objects are no longer on the stage (e.g. {missing[0]})")
        header_digest = img.attributes.get(aovs.H_CODES_DIGEST)
        if header_digest is not None and codes is not None:
            # the renderer may list objects in the stage's order or the encoding's
            stage_order = np.zeros((frame.num_objects, 3), dtype=np.uint64)
            ok_rows = table_of_frame >= 0
            stage_order[ok_rows] = codes[table_of_frame[ok_rows]]
            match = header_digest in (aovs.codes_digest(codes), aovs.codes_digest(stage_order))
            header["codes_digest_match"] = bool(match)
        else:
            match = None
        pairs, block_pixels = build_pairs(grid, att, k, img.depth, codes, exact, paths, cfg.strict)
        if codes is not None:
            traced = (scene.traced, scene.traced_camera, scene.accel) if scene is not None else None
            self._checks(ver, img, frame, camera, grid, pairs, codes, exact, table_of_frame, paths, match, seconds,
                         att.shares, traced)
        if codes is None:
            ver.status = "unverified"
            ver.failures.clear()
        obj_px = att.object_of_pixel
        tight, has_tight = pixel_bboxes(obj_px, k, grid.width, grid.height, att.runs)
        visible = np.bincount(pairs.obj, weights=pairs.pixels, minlength=k).astype(np.int64)
        stats = PixelStats(visible, tight, has_tight)
        stats.object_of_pixel = obj_px
        seconds["verify"] = _time.perf_counter() - t2
        t3 = _time.perf_counter()
        if frame is not None:
            stats.loose, stats.has_loose = loose_bboxes(frame, camera, table_of_frame, k)
            stats.unoccluded = unoccluded_pixels(frame, camera, table_of_frame, k, obj_px, att.runs, self.spans)
        seconds["semantics"] = _time.perf_counter() - t3
        return FrameSemantics(
            time=t, render=render, grid=grid, encoding=self.enc.name if self.enc else None, source=img.source,
            camera=camera, objects=table, stats=stats, pairs=pairs, verification=ver, cutoff=float(cfg.cutoff),
            block_pixels=block_pixels, shares=att.shares, provenance=checks.provenance_of(img.attributes),
        )

    def _checks(self, ver, img, frame, camera, grid, pairs, codes, exact, table_of_frame, paths, match, seconds,
                shares, traced=None):
        """The checks of :mod:`~semantics_cli.pipeline.decode.checks` (provenance, erased, re-cast), then the verdict."""
        t0 = _time.perf_counter()
        checks.check_provenance(ver, img.attributes, self.layer_digest, self.enc.meta.source_sha256, match)
        seconds["check_provenance"] = _time.perf_counter() - t0
        t1 = _time.perf_counter()
        meta = self.enc.meta
        if meta.method == "visible" and int(meta.samples) == 1:
            # without the id AOV, objects sharing one code cannot be told apart: their pixels go to one of them
            unsure = [m for group in shares for m in group] if img.ids is None else []
            checks.check_erased(ver, pairs, exact, len(paths), paths, unsure)
        seconds["check_erased"] = _time.perf_counter() - t1
        if img.codes is not None:
            own = img.source.kind == "mask" and aovs.H_LAYER_DIGEST in img.attributes
            seconds["check_recast"] = self.recaster.check(ver, frame, camera, grid, img.codes, codes,
                                                          table_of_frame, paths, own, traced)
        if ver.failures:
            ver.status = "failed"

    def _crypto_table(self, img: MaskImage) -> ObjectTable:
        """Stage-less objects: every manifest name, then IDs the image holds that no name explains."""
        layer = img.crypto
        names = sorted(layer.manifest)
        ids = cryptomatte.hex_to_float([layer.manifest[n] for n in names]).view(np.uint32) if names \
            else np.zeros(0, np.uint32)
        cov = layer.coverage.reshape(-1)
        seen = np.unique(layer.ids.reshape(-1).view(np.uint32)[(cov > 0) & np.isfinite(cov)])
        seen = seen[seen != 0]
        extra = seen[~np.isin(seen, ids)]
        paths = tuple(names) + (None,) * extra.size
        all_ids = np.concatenate([ids, extra]).astype(np.uint32)
        k = len(paths)
        return ObjectTable(paths, (None,) * k, ((),) * k, np.ones(k, dtype=bool), None, None,
                           int(self.cfg.bits), all_ids)


#: One decoder kept per worker process for :func:`decode_frame_files` (stage, encoding, grid).
_FRAME_DECODERS: dict[tuple, _Sequence] = {}


def _add_motion(doc_sem, render, parts, img, seconds) -> None:
    """Per-object screen-space motion from the render's motion AOV, when it has one."""
    from semantics_cli.pipeline.semantics.motion import frame_motion, object_motion

    t0 = _time.perf_counter()
    flow = frame_motion(render, parts)
    if flow is not None and flow.planes.shape[0] == img.width * img.height:
        obj = doc_sem.stats.object_of_pixel
        if obj is not None:
            doc_sem.motion = object_motion(flow, obj, doc_sem.objects.paths, img.id_paths)
    seconds["motion"] = _time.perf_counter() - t0


def decode_frame_files(
    encoded: Path,
    exr: Path,
    output: str,
    time: float,
    name: str | None = None,
    cutoff: float = 100.0,
    strict: bool = False,
    resume: bool = False,
    cryptomatte: str | bool | None = None,
    parts: list | None = None,
    scene=None,
) -> tuple[bool, Path]:
    """Decode one rendered frame into its JSON (the per-frame task of ``scenesem run``).

    The opened stage and encoding are kept for the next call with the same
    arguments (one entry per process), so a worker opens the stage once.

    Parameters
    ----------
    encoded : Path
        The encoded stage.
    exr : Path
        The render of frame ``time``.
    output : str
        Semantics JSON path or pattern (``####`` is replaced by the frame).
    time : float
        Time code.
    name, cutoff, strict, cryptomatte
        As in :class:`DecodeConfig`.
    parts : list of ExrPart, optional
        The parts just written to ``exr`` (by the same task): decoded without
        reading the file back, with the same result (the header values as a
        reader gets them; tested byte for byte against decoding the file).
    scene : RenderedScene, optional
        The scene the same task rendered ``exr`` from
        (:class:`~semantics_cli.pipeline.render.RenderedScene`): its FrameScene and
        accelerator are reused instead of reading the stage's frame and building
        another accelerator (the same JSON).
    resume : bool
        Keep an existing JSON made from this render (same render path and time
        code, newer than the render, rendered from this encoded layer — by the
        render's provenance digest, or newer than the layer for a render without
        provenance) instead of decoding again.

    Returns
    -------
    verified : bool
        The frame passed verification.
    json_path : Path

    Raises
    ------
    ScenesemError
        The frame could not be decoded (missing, truncated or foreign render...),
        or the stage / encoding cannot be read.
    """
    out = Path(expand_pattern(str(output), time))
    exr = Path(exr)
    if resume and out.exists() and exr.exists() and out.stat().st_mtime_ns >= exr.stat().st_mtime_ns:
        try:
            doc = read_semantics(out)
            ref = Path(os.path.relpath(exr.resolve(), out.resolve().parent)).as_posix()
            prov = doc.get("provenance")
            if prov is None:  # a render without provenance: the JSON must be newer than the layer too
                same_layer = out.stat().st_mtime_ns >= Path(encoded).stat().st_mtime_ns
            else:
                same_layer = prov.get("encoded_layer_sha256") == file_sha256(encoded)
            if doc.get("schema") == SCHEMA_VERSION and doc.get("render") == ref \
                    and float(doc.get("time_code")) == float(time) and same_layer:
                return doc["verification"]["status"] == "verified", out
        except (OSError, ValueError, TypeError, KeyError, AttributeError):
            pass  # not a usable earlier result: decode again
    encoded = Path(encoded)
    key = (str(encoded.resolve()), encoded.stat().st_mtime_ns if encoded.exists() else 0, name, float(cutoff),
           bool(strict), cryptomatte)
    cfg = DecodeConfig(encoded=encoded, renders=str(exr), output=str(out), name=name, frames=repr(float(time)),
                       cutoff=cutoff, strict=strict, cryptomatte=cryptomatte)
    seq = _FRAME_DECODERS.get(key)
    if seq is None:
        _FRAME_DECODERS.clear()
        seq = _FRAME_DECODERS[key] = _Sequence(cfg)
    seq.cfg = cfg  # this frame's files; stage, encoding and grid are shared
    outcome = seq.decode_frame(float(time), parts, scene)
    if outcome.error:
        raise DecodeError(outcome.line)
    return outcome.status == "verified", out


def _index_line(frame: DecodeFrameResult, index: Path) -> dict:
    """A frame's index record, its render and JSON relative to the index's folder (as the JSON names its render),
    so a moved or copied folder of outputs keeps its index."""
    rec = frame.index_record()
    base = Path(index).parent
    anywhere = Path(base.resolve().anchor)
    rec["render"] = recorded_path(rec["render"], base, anywhere)
    rec["output"] = recorded_path(rec["output"], base, anywhere)
    return rec


def decode_sequence(cfg: DecodeConfig, progress: Progress | None = None, announce=None) -> DecodeReport:
    """Decode every selected frame, write its semantics JSON and the sequence index.

    Parameters
    ----------
    cfg : DecodeConfig
    progress : callable, optional
        Called ``progress(0, total=N)`` once, then ``progress(1)`` per frame.
    announce : callable, optional
        Shown the memory estimate and its limit (one line) before any frame is read (``--verbose``).

    Returns
    -------
    DecodeReport
        Per-frame outcomes; ``exit_code`` is 1 when any frame failed.

    Raises
    ------
    ScenesemError
        The stage or its encoding cannot be read, or the options are inconsistent
        (bad patterns, frames, grid). Per-frame problems never raise.
    """
    t_start = _time.perf_counter()
    seq = _Sequence(cfg)
    memory = None
    if seq.stage is not None:  # before any frame is read into triangles
        from semantics_cli.model.memory import estimate_decode
        from semantics_cli.pipeline.limits import check_memory

        counts = seq.stage.geometry_counts(seq.times[0] if seq.times else None)
        memory = check_memory("decoding", estimate_decode(counts, seq.grid.width, seq.grid.height), cfg.max_memory,
                              announce=announce)
    index_path = Path(cfg.index) if cfg.index is not None else default_index_path(cfg.output)
    report = DecodeReport(seq.enc.name if seq.enc else None, seq.grid.describe() if seq.grid else None,
                          index=index_path, strict=cfg.strict, memory=memory)
    if progress:
        progress(0, total=len(seq.times))
    for t in seq.times:  # loop over frames
        report.frames.append(seq.decode_frame(t))
        if progress:
            progress(1)
    if seq.stage is not None:
        report.warnings = list(dict.fromkeys(seq.stage.warnings))
    lines = "".join(dumps(_index_line(f, index_path)) for f in report.frames)
    write_text(index_path, lines, error=DecodeError)
    report.total_seconds = _time.perf_counter() - t_start
    return report
