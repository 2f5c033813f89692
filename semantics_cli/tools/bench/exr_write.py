"""The EXR writers on the semantics job's frames: OpenImageIO, the ``OpenEXR`` package, scenesem's chunk writer.

Two consecutive frames of a still camera are rendered ``--aovs mask,id`` as
``scenesem run`` renders them (1920×1080 by default: a 33 MB UINT part each);
the second frame's mask part is then written, interleaved per repeat, by
OpenImageIO (zip, what ``render`` wrote before), the ``OpenEXR`` Python package
(zip, when installed: it is the ``dev`` extra's), scenesem's own writer with
every chunk compressed (zip, and the writer's level 4), scenesem's writer after
the first frame with the unchanged chunks reused (what a ``run`` worker does),
and OpenImageIO's zstd for reference. One image thread, as in a ``run`` worker.
The table also counts how many chunks change between the two frames as 16-line
strips and as 64×64 tiles (the alternative layout), from the pixels.
"""

from __future__ import annotations

import time as _time
from pathlib import Path

import numpy as np

from semantics_cli.errors import ScenesemError
from semantics_cli.io import exr
from semantics_cli.io.exr_chunks import deflate_backend
from semantics_cli.io.imagefile import set_threads
from semantics_cli.model import aovs
from semantics_cli.model.frames import frame_label
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, RenderSession
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import Table, fmt, size_text


def _openexr_writer():
    """A function writing one part with the ``OpenEXR`` package's zip, or None when it is not installed."""
    try:
        import OpenEXR
    except ImportError:
        return None
    OpenEXR.set_global_thread_count(1)

    def write(path: Path, part: exr.ExrPart) -> None:
        channels = {name: np.ascontiguousarray(part.channel(name)) for name in part.channels}
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, "name": part.name,
                  **part.attributes}
        with OpenEXR.File(header, channels) as f:
            f.write(str(path))

    return write


def changed_fraction(a: np.ndarray, b: np.ndarray, rows: int, cols: int) -> tuple[int, int]:
    """(changed, all) blocks of ``rows`` × ``cols`` pixels between two (h, w, c) images."""
    h, w = a.shape[:2]
    diff = np.not_equal(a, b).any(axis=2)
    ny, nx = -(-h // rows), -(-w // cols)
    padded = np.zeros((ny * rows, nx * cols), dtype=bool)
    padded[:h, :w] = diff
    return int(padded.reshape(ny, rows, nx, cols).any(axis=(1, 3)).sum()), ny * nx


def writer_table(ctx: Context, work: Path, stem: str, t: float) -> Table:
    """Seconds and bytes of each writer on the mask part of frame ``t + 1`` (see the module docstring)."""
    p = ctx.plan
    w, h = p.resolution
    t2 = t + 1.0
    encoded = work / f"{stem}.writers.usda"
    encode_scene(EncodeConfig(scene=Path(ctx.cfg.scene), output=encoded, bits=p.decode_bits, method="exact",
                              frames=f"{frame_label(t)},{frame_label(t2)}", resolution=(w, h)))
    session = RenderSession(RenderJobConfig(scene=encoded, output=str(work / "writers" / f"{stem}.####.exr"),
                                            spp=1, aovs=("mask", "id")))
    first = session.render(t, keep_parts=True).parts[0]
    second = session.render(t2, keep_parts=True).parts[0]
    out = work / "writers"
    write_openexr = _openexr_writer()
    reuse_counts: list[tuple[int, int]] = []

    def plain(write):
        def timed(path: Path) -> float:
            t0 = _time.perf_counter()
            write(path)
            return _time.perf_counter() - t0

        return timed

    def next_frame(path: Path) -> float:  # the first frame written untimed, then the second one timed
        reuse = exr.ChunkReuse()
        exr.write_exr(out / "first.exr", [first], reuse=reuse)
        t0 = _time.perf_counter()
        exr.write_exr(path, [second], reuse=reuse)
        seconds = _time.perf_counter() - t0
        reuse_counts.append((reuse.compressed - reuse.parts[aovs.PART_MASK].layout.count, reuse.reused))
        return seconds

    ways = {
        "OpenImageIO, zip": plain(lambda path: exr.write_exr(path, [second], "zip", writer="openimageio")),
        "scenesem's writer, zip, every chunk compressed":
            plain(lambda path: exr.write_exr(path, [second], "zip", writer="scenesem")),
        "scenesem's writer, zip:4, every chunk compressed":
            plain(lambda path: exr.write_exr(path, [second], "zip:4", writer="scenesem")),
        "scenesem's writer, zip, the next frame (unchanged chunks reused)": next_frame,
    }  # fmt: skip
    if write_openexr is not None:
        ways["the OpenEXR package, zip"] = plain(lambda path: write_openexr(path, second))
    if exr.openexr_version() >= (3, 5):
        ways["OpenImageIO, zstd (OpenEXR 3.5 readers only)"] = plain(lambda path: exr.write_exr(path, [second], "zstd"))
    seconds = {name: [] for name in ways}
    sizes = {}
    before = set_threads(1)
    try:
        for _ in range(max(3, p.decode_repeats)):  # loop over repeats, the writers interleaved
            for i, (name, write) in enumerate(ways.items()):  # loop over the writers
                path = out / f"writer_{i}.exr"
                seconds[name].append(write(path))
                sizes[name] = path.stat().st_size
                back = exr.read_exr(path)[aovs.PART_MASK]
                if not np.array_equal(back.select(second.channels), second.pixels):
                    raise ScenesemError(f"EXR writer {name}: the mask part did not read back the same")
    finally:
        set_threads(before)
    base = min(seconds["OpenImageIO, zip"])
    table = Table(
        f"EXR writers on a {w}×{h} `--aovs mask,id` mask part ({second.pixels.nbytes / 2**20:.0f} MiB of uint32; "
        f"frame {frame_label(t2)} after {frame_label(t)}, still camera), 1 thread, minima of interleaved repeats; "
        "baseline: OpenImageIO's zip",
        ["writer", "seconds", "vs OpenImageIO zip", "file"],
    )
    for name in ways:
        s = min(seconds[name])
        ctx.record("exr_write", name, "seconds", s, "s")
        ctx.record("exr_write", name, "bytes", sizes[name], "B")
        table.rows.append([name, fmt(s), f"{s / base:.2f}×", size_text(sizes[name])])
    strips = changed_fraction(first.pixels, second.pixels, 16, w)
    tiles = changed_fraction(first.pixels, second.pixels, 64, 64)
    fresh, kept = reuse_counts[-1]
    table.notes += [
        f"scenesem's writer deflates with {deflate_backend()} (level 1 unless `zip:N`); the reused write compressed "
        f"{fresh} of {fresh + kept} chunks, the others kept their bytes from the previous frame (timed: the second "
        "write only).",
        f"Chunks whose pixels changed between the two frames: {strips[0]} of {strips[1]} 16-line strips "
        f"({100 * strips[0] / strips[1]:.0f} %), {tiles[0]} of {tiles[1]} 64×64 tiles "
        f"({100 * tiles[0] / tiles[1]:.0f} %).",
    ]
    ctx.record("exr_write", "changed chunks", "strips_fraction", strips[0] / strips[1], "")
    ctx.record("exr_write", "changed chunks", "tiles64_fraction", tiles[0] / tiles[1], "")
    return table
