"""Section ``decode``: decode time of one frame split into read, scene, verification, semantics and write.

One frame is encoded and rendered as ``scenesem encode`` / ``render`` do, then
decoded with :func:`~semantics_cli.pipeline.decode.decode_sequence`; the
baselines are reading the EXR alone and reading the mask alone.
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np

from semantics_cli.errors import ScenesemError
from semantics_cli.io import exr
from semantics_cli.io.exr_chunks import plain_attribute
from semantics_cli.model import aovs
from semantics_cli.model.frames import frame_label
from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence, read_mask
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, RenderSession
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.exr_write import writer_table
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, met, size_text

TITLE = "Decode time per frame (issue 4 §6)"


def _render_exr(encoded: Path, pattern: str, t: float, spp: int, workers: int) -> Path:
    """Render frame ``t`` of an encoded stage to one EXR as ``scenesem render`` does; returns its path."""
    jcfg = RenderJobConfig(scene=encoded, output=pattern, frames=frame_label(t), spp=spp, workers=workers)
    return RenderSession(jcfg).render(t).path


def _visible_erased_check(ctx: Context, work: Path, stem: str, t: float, w: int, h: int) -> float | None:
    """Seconds of the erased-blocks check when the frame is encoded with ``--method visible`` (one decode)."""
    p = ctx.plan
    encoded = work / f"{stem}.visible.usda"
    encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=encoded, bits=p.decode_bits, method="visible",
                              frames=frame_label(t), resolution=(w, h)))
    pattern = str(work / "renders-visible" / f"{stem}.####.exr")
    _render_exr(encoded, pattern, t, 1, p.workers)
    rep = decode_sequence(DecodeConfig(encoded=encoded, renders=pattern,
                                       output=str(work / "semantics-visible" / f"{stem}.####.json")))
    fo = rep.frames[0]
    return None if fo.error else float(fo.seconds.get("check_erased", 0.0))


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the decode time into ``sec`` (see the module docstring)."""
    p = ctx.plan
    w, h = p.resolution
    t = ctx.render_time()
    work = ctx.dir("decode")
    stem = Path(ctx.cfg.scene).stem
    encoded = work / f"{stem}.encoded.usda"
    encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=encoded, bits=p.decode_bits, method="exact",
                              frames=frame_label(t), resolution=(w, h)))
    pattern = str(work / "renders" / f"{stem}.####.exr")
    exr_path = _render_exr(encoded, pattern, t, 1, p.workers)
    out_pattern = str(work / "semantics" / f"{stem}.####.json")
    keys = ("read", "scene", "verify", "semantics", "write")
    checks = ("check_provenance", "check_erased", "check_recast")  # inside "verify"
    per = {k: [] for k in keys + checks}
    calls, reads, masks, statuses = [], [], [], []
    for _ in range(p.decode_repeats):  # loop over repeats
        t0 = _time.perf_counter()
        exr.read_exr(exr_path)
        reads.append(_time.perf_counter() - t0)
        t0 = _time.perf_counter()
        read_mask(exr_path, p.decode_bits)
        masks.append(_time.perf_counter() - t0)
        t0 = _time.perf_counter()
        rep = decode_sequence(DecodeConfig(encoded=encoded, renders=pattern, output=out_pattern))
        calls.append(_time.perf_counter() - t0)
        fo = rep.frames[0]
        if fo.error:
            raise ScenesemError(f"decode of frame {frame_label(t)} failed: {fo.error}")
        statuses.append(fo.status)
        for k in keys + checks:
            per[k].append(float(fo.seconds.get(k, 0.0)))
    erased = _visible_erased_check(ctx, work, stem, t, w, h)
    med = {k: float(np.median(v)) for k, v in per.items()}
    frame_total = sum(med[k] for k in keys)
    table = Table(
        f"Decode of one {w}×{h} frame at N = {p.decode_bits} ({p.decode_repeats} run(s), medians; "
        f"baseline: reading the EXR alone)",
        ["step", "seconds", "share"],
    )
    labels = {"read": "read (EXR mask part + header checks)", "scene": "scene (stage frame + camera)",
              "verify": "verification (attribution, block checks)", "semantics": "semantics (per-object statistics)",
              "write": "JSON write (text + atomic rename)"}
    for k in keys:
        table.rows.append([labels[k], fmt(med[k]), f"{100 * med[k] / frame_total:.0f}%" if frame_total else "—"])
        ctx.record("decode", "frame", f"{k}_seconds", med[k], "s")
    check_labels = {"check_provenance": "… of which: provenance (layer, source and codes digests)",
                    "check_erased": "… of which: erased blocks (visible encodings only: 0 here)",
                    "check_recast": "… of which: re-cast of 4096 pixel centres (Embree)"}
    for k in checks:
        table.rows.append([check_labels[k], fmt(med[k]), f"{100 * med[k] / frame_total:.0f}%" if frame_total else "—"])
        ctx.record("decode", "frame", f"{k}_seconds", med[k], "s")
    if erased is not None:
        table.rows.append(["… erased-blocks check of a --method visible encoding of the frame", fmt(erased), ""])
        ctx.record("decode", "visible", "check_erased_seconds", erased, "s")
    ok = frame_total < 0.5
    table.rows.append(["**per frame (sum)**", fmt(frame_total), met(ok) + " (< 0.5 s)"])
    table.rows.append(["baseline: exr.read_exr of every part", fmt(float(np.median(reads))), ""])
    table.rows.append(["baseline: decode.read_mask alone", fmt(float(np.median(masks))), ""])
    table.rows.append(["decode_sequence call (stage open, encoding read, index)", fmt(float(np.median(calls))), ""])
    ctx.record("decode", "frame", "frame_seconds", frame_total, "s")
    ctx.record("decode", "frame", "target_lt_0.5s", ok, "")
    ctx.record("decode", "read_exr", "seconds", float(np.median(reads)), "s")
    ctx.record("decode", "read_mask", "seconds", float(np.median(masks)), "s")
    ctx.record("decode", "decode_sequence", "seconds", float(np.median(calls)), "s")
    ctx.record("decode", "frame", "status", statuses[-1], "")
    ctx.record("decode", "frame", "exr_bytes", exr_path.stat().st_size, "B")
    table.notes.append(f"Render: frame {frame_label(t)}, 1 spp, every AOV ({size_text(exr_path.stat().st_size)} EXR); "
                       f"decode status: {statuses[-1]}.")
    sec.tables.append(table)
    sec.tables.append(_semantics_frame(ctx, encoded, work, stem, t))
    sec.tables.append(writer_table(ctx, work, stem, t))


def _semantics_frame(ctx: Context, encoded: Path, work: Path, stem: str, t: float) -> Table:
    """Decode of a ``--aovs mask,id`` render (the semantics job's frames), as a ``scenesem run`` task does it."""
    from semantics_cli.pipeline.decode import decode_frame_files

    p = ctx.plan
    w, h = p.resolution
    pattern = str(work / "sem_renders" / f"{stem}.####.exr")
    jcfg = RenderJobConfig(scene=encoded, output=pattern, frames=frame_label(t), spp=1, aovs=("mask", "id"))
    session = RenderSession(jcfg)
    exr_path = session.render(t).path
    out = str(work / "sem_semantics" / f"{stem}.####.json")
    times, tasks, masks = [], [], []
    json_path = None
    ok = ok_task = False
    for _ in range(max(3, p.decode_repeats)):  # loop over repeats, the two ways interleaved
        t0 = _time.perf_counter()
        read_mask(exr_path, p.decode_bits)
        masks.append(_time.perf_counter() - t0)
        t0 = _time.perf_counter()
        ok, json_path = decode_frame_files(encoded=encoded, exr=exr_path, output=out, time=t)
        times.append(_time.perf_counter() - t0)
        res = session.render(t, keep_parts=True)  # what a task holds after rendering: the parts and the scene
        t0 = _time.perf_counter()
        ok_task, _ = decode_frame_files(encoded=encoded, exr=res.path, output=out, time=t, parts=res.parts,
                                        scene=res.scene)
        tasks.append(_time.perf_counter() - t0)
    dec, task, base = float(np.median(times)), float(np.median(tasks)), float(np.median(masks))
    size = Path(json_path).stat().st_size
    ctx.record("decode", "semantics_frame", "seconds", dec, "s")
    ctx.record("decode", "semantics_frame", "task_seconds", task, "s")
    ctx.record("decode", "semantics_frame", "json_bytes", size, "B")
    ctx.record("decode", "semantics_frame", "target_le_0.1s", task <= 0.1, "")
    table = Table(
        f"Decode of one {w}×{h} `--aovs mask,id` frame at N = {p.decode_bits}, verified, as a `run` task does "
        "and from the file (decode_frame_files, stage warm; medians); baseline: reading the mask alone",
        ["step", "seconds", "note"],
    )
    table.rows.append(["as a `run` task: the parts and the scene just rendered (verify, semantics, JSON)", fmt(task),
                       met(task <= 0.1) + " (≤ 0.1 s); " + ("verified" if ok_task else "NOT verified")])
    table.rows.append(["from the file: decode_frame_files (read, verify, semantics, JSON)", fmt(dec),
                       "verified" if ok else "NOT verified"])
    table.rows.append(["baseline: decode.read_mask alone", fmt(base), f"{100 * base / dec:.0f}% of the file's decode"])
    table.rows.append(["semantics JSON", size_text(size), "the same bytes as before the speed-ups"])
    table.notes.append(_mask_codecs(ctx, exr_path, work))
    return table


MASK_CODECS = tuple(c for c in aovs.COMPRESSIONS if c != "zstd" or exr.openexr_version() >= (3, 5))


def _mask_codecs(ctx: Context, exr_path: Path, work: Path) -> str:
    """The lossless EXR codecs on the frame's UINT mask part: bytes, write and read-back seconds (1 thread).

    One image thread, as in a ``run`` worker (two single-threaded workers share the cores); codecs
    interleaved per repeat, minima; baseline: zip (what ``render`` writes).
    """
    from semantics_cli.io.imagefile import set_threads
    from semantics_cli.pipeline.render import EXR_COMPRESSION

    p = ctx.plan
    read = exr.read_exr_parts(exr_path, {aovs.PART_MASK: None})[aovs.PART_MASK]
    # the attributes a render writes (scenesem/*), not those OpenImageIO reports back (PixelAspectRatio, ...), so
    # that zip, zips and none go through scenesem's writer as in a render
    part = exr.ExrPart(read.name, read.channels, read.pixels, read.dtype,
                       {k: v for k, v in read.attributes.items() if plain_attribute(k)})
    writes = {c: [] for c in MASK_CODECS}
    reads = {c: [] for c in MASK_CODECS}
    sizes = {}
    before = set_threads(1)
    try:
        for _ in range(max(3, p.decode_repeats)):  # loop over repeats
            for codec in MASK_CODECS:  # interleaved
                path = work / f"codec_{codec}.exr"
                t0 = _time.perf_counter()
                exr.write_exr(path, [part], compression=codec)
                writes[codec].append(_time.perf_counter() - t0)
                t0 = _time.perf_counter()
                back = read_mask(path, p.decode_bits)
                reads[codec].append(_time.perf_counter() - t0)
                sizes[codec] = path.stat().st_size
                if back.codes is None or not np.array_equal(
                        back.ids, part.channel(aovs.ID_CHANNEL).astype(np.int64)):
                    raise ScenesemError(f"EXR codec {codec} did not round-trip the id channel")
    finally:
        set_threads(before)
    base = min(writes["zip"]) + min(reads["zip"])
    codec_used = EXR_COMPRESSION.get(aovs.PART_MASK, EXR_COMPRESSION["*"])
    cells = []
    for codec in MASK_CODECS:
        w_s, r_s = min(writes[codec]), min(reads[codec])
        for metric, value, unit in (("write_seconds", w_s, "s"), ("read_seconds", r_s, "s"),
                                    ("bytes", sizes[codec], "B"), ("write_read_vs_zip", base / (w_s + r_s), "×")):
            ctx.record("decode", f"mask codec {codec}", metric, value, unit)
        cells.append(f"{codec} {size_text(sizes[codec])}, write {w_s:.3f} s + read {r_s:.3f} s "
                     f"({base / (w_s + r_s):.2f}× zip)")
    return ("Mask part codecs (1 image thread as in a run worker, minima of interleaved repeats; write + read-back "
            f"vs zip; zip, zips and none by scenesem's writer, every chunk compressed, the others by OpenImageIO): "
            f"{'; '.join(cells)}. render writes it with {codec_used} unless told otherwise (--compression).")

