"""Section ``bits``: N x layout, block size, ghosts, bytes and codec time.

Per N and layout (``seed``, ``square``): block size, ghost ratio of the r, g,
b decode against the exact sets (the baseline), bytes per prim per frame,
encode and decode time.
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np

from semantics_cli.errors import ScenesemError
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table, fmt, pareto_mask, size_text
from semantics_cli.usd import schema as usd_schema
from semantics_cli.usd.stage import StageScene

TITLE = "Bits and layout: block size, ghosts, bytes, encode/decode time (issue 5 §1)"


def _exact_matrix(blocks: list[np.ndarray], k: int, nb: int) -> np.ndarray:
    """(k, nb) bool from per-object block index arrays."""
    lengths = np.array([b.size for b in blocks], dtype=np.int64)
    out = np.zeros((k, nb), dtype=bool)
    if lengths.sum():
        obj = np.repeat(np.arange(k, dtype=np.int64), lengths)
        out[obj, np.concatenate(blocks).astype(np.int64)] = True
    return out


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the bits trade into ``sec`` (see the module docstring)."""
    p = ctx.plan
    w, h = p.resolution
    frames_spec = ctx.frame_spec(p.bits_frames)
    work = ctx.dir("bits")
    table = Table(
        f"Bits × layout at {w}×{h}, exact coverage; ghosts measured against the exact :blocks sets "
        "(baseline: seed N = 8, the paper's)",
        ["N", "layout", "blocks", "block px (w×h)", "ghost ratio mean", "ghost ratio worst", "ghosts/claimed",
         ".usdc", "bytes/prim/frame", "encode ms/frame", "decode ms/frame", "Pareto"],
    )
    points = []
    labels = []
    for n in p.bits_list:  # loop over bit counts
        for layout in ("seed", "square"):
            variant = f"{layout} N={n}"
            try:
                grid = BlockGrid(n, layout, w, h)
            except ScenesemError as exc:
                table.rows.append([str(n), layout, "refused", str(exc), *([""] * 8)])
                ctx.record("bits", variant, "refused", str(exc), "")
                continue
            out = work / f"bits.{layout}.n{n}.usdc"
            rep = encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=out, bits=n, layout=layout,
                                            method="exact", frames=frames_spec, resolution=(w, h)))
            size = out.stat().st_size
            enc = usd_schema.read_encoding(StageScene.open(out).stage, None, with_blocks=True)
            k = len(enc.objects)
            grid.decode(enc.codes[0])  # warm the cached bit tables
            ratios, ghosts_total, claimed_total, not_claimed, dec_secs = [], 0, 0, 0, []
            worst = (-1.0, "", 0.0)
            for f, t in enumerate(enc.frames):  # loop over frames
                t0 = _time.perf_counter()
                claimed = grid.decode(enc.codes[f])
                dec_secs.append(_time.perf_counter() - t0)
                exact = _exact_matrix(enc.blocks[f], k, grid.num_blocks)
                ghosts = (claimed & ~exact).sum(axis=1)
                ncl = claimed.sum(axis=1)
                not_claimed += int((exact & ~claimed).sum())
                ghosts_total += int(ghosts.sum())
                claimed_total += int(ncl.sum())
                has = ncl > 0
                r = ghosts[has] / ncl[has]
                ratios.append(r)
                if r.size and r.max() > worst[0]:
                    j = int(np.flatnonzero(has)[np.argmax(r)])
                    worst = (float(r.max()), enc.objects[j], float(t))
            allr = np.concatenate(ratios) if ratios else np.zeros(0)
            mean_r = float(allr.mean()) if allr.size else float("nan")
            bpf = size / (k * len(enc.frames))
            dec_ms = 1e3 * float(np.mean(dec_secs))
            bw, bh = w / grid.cols, h / grid.rows
            for metric, value, unit in (
                ("cols", grid.cols, ""), ("rows", grid.rows, ""), ("block_width_px", bw, "px"),
                ("block_height_px", bh, "px"), ("ghost_ratio_mean", mean_r, ""), ("ghost_ratio_worst", worst[0], ""),
                ("ghost_ratio_worst_object", worst[1], ""), ("ghosts_per_claimed", ghosts_total / max(claimed_total, 1), ""),
                ("exact_blocks_not_claimed", not_claimed, ""), ("layer_bytes_usdc", size, "B"),
                ("bytes_per_prim_per_frame", bpf, "B"), ("encode_ms_per_frame", rep.mean_frame_ms, "ms"),
                ("decode_ms_per_frame", dec_ms, "ms"), ("frames", len(enc.frames), ""), ("objects", k, ""),
            ):  # fmt: skip
                ctx.record("bits", variant, metric, value, unit)
            if not_claimed:
                sec.notes.append(f"{variant}: {not_claimed} exact blocks are not claimed by their codes (a codec bug)")
            points.append((bw * bh, mean_r, bpf))
            labels.append((n, layout))
            table.rows.append([
                str(n) + (" (paper)" if (n, layout) == (8, "seed") else ""), layout, f"{grid.cols}×{grid.rows}",
                f"{bw:.1f}×{bh:.1f}", f"{mean_r:.3f}", f"{worst[0]:.3f}", f"{ghosts_total / max(claimed_total, 1):.3f}",
                size_text(size), fmt(bpf), fmt(rep.mean_frame_ms), fmt(dec_ms), "",
            ])  # fmt: skip
    if points:
        front = pareto_mask(np.array(points), (True, True, True))
        rows = [r for r in table.rows if r[2] != "refused"]
        for row, opt in zip(rows, front, strict=True):
            row[-1] = "★" if opt else ""
        sec.plot = {
            "file": "bits.png", "title": f"Bits and layout at {w}×{h}: block area vs ghosts",
            "xlabel": "block area (px²)", "ylabel": "mean ghost ratio (ghosts / claimed)", "xlog": True, "ylog": False,
            "series": [
                {"label": lay,
                 "x": [pt[0] for pt, lb in zip(points, labels, strict=True) if lb[1] == lay],
                 "y": [pt[1] for pt, lb in zip(points, labels, strict=True) if lb[1] == lay],
                 "names": [f"N={lb[0]}" for lb in labels if lb[1] == lay],
                 "pareto": [bool(o) for o, lb in zip(front, labels, strict=True) if lb[1] == lay]}
                for lay in ("seed", "square")
            ],
        }  # fmt: skip
    table.notes += [
        "ghost ratio = ghost blocks / claimed blocks of one object in one frame (claimed = every block whose r, g "
        "and b bits are set); mean and worst over (object, frame) pairs with a claim; ghosts/claimed is the total.",
        "bytes/prim/frame = the .usdc layer's size / (objects × frames); decode = BlockGrid.decode of every "
        "object's codes in one frame; encode = encode_scene's ms/frame (exact, static reuse).",
        "★ = Pareto-optimal in (block area ↓, mean ghost ratio ↓, bytes/prim/frame ↓).",
    ]
    sec.tables.append(table)

