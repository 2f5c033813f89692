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
from semantics_cli.model.frames import frame_label
from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence, read_mask
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, RenderSession
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, met, size_text

TITLE = "Decode time per frame (issue 4 §6)"


def _render_exr(encoded: Path, pattern: str, t: float, spp: int, workers: int) -> Path:
    """Render frame ``t`` of an encoded stage to one EXR as ``scenesem render`` does; returns its path."""
    jcfg = RenderJobConfig(scene=encoded, output=pattern, frames=frame_label(t), spp=spp, workers=workers)
    return RenderSession(jcfg).render(t).path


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
    per = {k: [] for k in keys}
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
        for k in keys:
            per[k].append(float(fo.seconds.get(k, 0.0)))
    med = {k: float(np.median(v)) for k, v in per.items()}
    frame_total = sum(med.values())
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

