"""The tool commands: ``show`` (contact sheet), ``corpus`` (every stage of a folder), ``bench`` (trade-offs),
``export coco`` (a COCO dataset), ``export flow`` (optical flow and occlusion)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import click

from semantics_cli.cli.options import guarded, parse_resolution, run_with_bar
from semantics_cli.tools.bench.names import SECTIONS as BENCH_SECTIONS


@click.command()
@click.argument("frame", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="PNG to write.")
@click.option("--prim", default=None, help="Highlight this prim's decoded blocks (ghosts in red).")
@guarded
def show(frame, output, prim):
    """Write a contact sheet of one rendered frame: beauty, mask preview, ids, block grid.

    \b
    Examples:
      scenesem show out/renders/table.0001.exr -o out/table.0001.png
      scenesem show out/renders/table.0001.exr -o sheet.png --prim /Table/OuterTable/OuterRing
    """
    from semantics_cli.pipeline.sheet import write_sheet

    w, h = write_sheet(frame, output, prim)
    click.echo(f"wrote {output} ({w}x{h})")


@click.command()
@click.argument("folder", type=click.Path(file_okay=False))
@click.option("--out", "out_dir", default="out/corpus", show_default=True, type=click.Path(file_okay=False))
@click.option("--spp", default=2, show_default=True, type=click.IntRange(1, 4096))
@click.option("--resolution", default="160x90", show_default=True, callback=parse_resolution)
@guarded
def corpus(folder, out_dir, spp, resolution):
    """Run info, encode (every method), render and decode over every stage in FOLDER.

    Stages without a camera use --camera auto. Writes report.md and results.json,
    both listing per stage what was approximated (its warnings, each once); exits
    1 if any step crashed (a clear refusal is an accepted outcome).

    \b
    Examples:
      scenesem corpus ../shared/corpus/usd --out out/corpus
    """
    from semantics_cli.tools.corpus import run_corpus

    results = run_with_bar(lambda cb: run_corpus(Path(folder), Path(out_dir), spp, resolution, cb), "stages")
    for r in results:
        click.echo(f"{r.verdict:8s} {r.path}")
        for s in r.steps:
            if s.status in ("refused", "crash"):
                click.echo(f"         {s.step}: {s.status}: {s.detail}")
        for w in r.approximated:
            click.echo(f"         approximated: {w}")
    click.echo(f"report: {Path(out_dir) / 'report.md'}")
    sys.exit(1 if any(r.verdict == "crash" for r in results) else 0)


def _parse_budgets(ctx, param, value):
    if value is None:
        return None
    try:
        budgets = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter("expected seconds separated by commas, e.g. 10,60") from None
    if not budgets or any(not b > 0 for b in budgets):
        raise click.BadParameter("budgets must be positive seconds")
    return budgets


_PEER_FRAMES = ("bundled", "glass")  # tools.bench.peers.PEER_FRAMES (not imported: the bench loads lazily)


def _parse_peer_frames(ctx, param, value):
    if value is None:
        return None
    names = tuple(v.strip() for v in value.split(",") if v.strip())
    bad = [n for n in names if n not in _PEER_FRAMES]
    if not names or bad:
        raise click.BadParameter(f"expected some of {', '.join(_PEER_FRAMES)} separated by commas")
    return names


@click.command()
@click.argument("scene", type=click.Path(dir_okay=False), required=False)
@click.option("--out", "out_dir", default="bench-out", show_default=True, type=click.Path(file_okay=False), help="Report folder.")
@click.option("--section", "sections", multiple=True,
              type=click.Choice(list(BENCH_SECTIONS)),
              help="Run only these sections (repeatable; default: all but peers and subdivision-peer).")
@click.option("--peers", is_flag=True,
              help="Also render with Mitsuba 3 and Blender Cycles when installed (SCENESEM_BPY_PYTHON: a Python with bpy).")
@click.option("--quick", is_flag=True, help="Tiny sizes: checks that every section runs, numbers are meaningless.")
@click.option("--workers", default=0, show_default=True, type=click.IntRange(0, 256), help="Render workers (0 = every core).")
@click.option("--beauty-resolution", default=None, callback=parse_resolution, help="WIDTHxHEIGHT of the render throughput and peers renders (default 640x360).")
@click.option("--reference-spp", default=None, type=click.IntRange(2, 1 << 16), help="Samples per pixel of the converged references (default 2048).")
@click.option("--peer-budgets", default=None, callback=_parse_budgets, help="Comma-separated render-time budgets in seconds of the peers section's equal-time comparison (default 10,60).")
@click.option("--reference-cache", default=None, type=click.Path(file_okay=False),
              help="Keep the peers section's converged references in this folder and reuse them on the next run with "
                   "the same renderer code, frame and settings (the longest part of a peers run; never timed).")
@click.option("--peer-frames", default=None, callback=_parse_peer_frames,
              help="Comma-separated frames the peers section compares: bundled (the stage's frame 30), glass (a "
                   "heavier 31k-triangle glass table); default both.")
@guarded
def bench(scene, out_dir, sections, peers, quick, workers, beauty_resolution, reference_spp, peer_budgets,
          reference_cache, peer_frames):
    """Measure every speed/accuracy trade and write report.md, results.json/csv and plots.

    Sections: encode speed and layer size; coverage methods (precision/recall
    against visible@16); bits and layout (block size, ghosts, bytes); render
    throughput and samples/depth vs RMSE; a constant vs an HDRI dome (samples/s,
    luminance vs uniform sampling); mask storage limits found by trying;
    decode time; Dask scaling; COCO export speed and memory; motion vectors
    (warp PSNR, round trip, cost beside the mask pass); textures (samples/s
    with and without texture maps on the same frame); manifold NEE through glass
    (samples/s and error at equal time with and without it); frames in sequence (what
    is kept from the frame before against a set-up from scratch); optional
    peers.
    Baselines are measured in the same run.

    \b
    Examples:
      scenesem bench --out bench-out
      scenesem bench data/table.usda --section coverage --section bits
      scenesem bench --quick --out bench-quick
      scenesem bench --section motion --out bench-motion
      scenesem bench --section scale --out bench-scale
      scenesem bench --section textures --out bench-textures
      scenesem bench --section manifold --out bench-manifold
      scenesem bench --section sequence --out bench-sequence
      scenesem bench --section peers --peers --beauty-resolution 320x180 --reference-spp 512 --peer-budgets 2,6
      scenesem bench --section peers --peers --reference-cache bench-out/peer-references
      scenesem bench --section peers --peers --peer-frames glass --beauty-resolution 320x180
    """
    from semantics_cli.tools.bench.config import DEFAULT_SCENE, BenchConfig
    from semantics_cli.tools.bench.run import run_bench
    from semantics_cli.tools.bench.sections import SECTIONS

    peer_sections = ("peers", "subdivision-peer")
    chosen = tuple(sections) if sections else tuple(s for s in SECTIONS if s not in peer_sections or peers)
    cfg = BenchConfig(scene=Path(scene) if scene else DEFAULT_SCENE, out=Path(out_dir), quick=quick, peers=peers,
                      sections=chosen, workers=workers, beauty_resolution=beauty_resolution,
                      reference_spp=reference_spp, peer_budgets=peer_budgets,
                      reference_cache=Path(reference_cache) if reference_cache else None, peer_frames=peer_frames)
    report = run_with_bar(lambda cb: run_bench(cfg, cb), "bench")
    for sec in report.sections:
        line = f"{sec.name:9s} {sec.status:8s} {sec.seconds:7.1f} s"
        if sec.error:
            line += f"  {sec.error}"
        click.echo(line)
    click.echo(f"report: {Path(out_dir) / 'report.md'}")


def _check_exposure(ctx, param, value):
    """``--exposure``: FloatRange lets NaN through (every comparison with it is false): all images came out white."""
    if math.isnan(value):
        raise click.BadParameter("nan is not a number of stops (e.g. -1, 0 or 2.5)")
    return value


@click.group()
def export():
    """Export rendered frames and their semantics to the formats trainers read.

    \b
    Examples:
      scenesem export coco out/ -o out/coco
      scenesem export coco 'out/semantics/table.####.json' -o coco --tonemap aces --blocks
      scenesem export flow out/ -o out/flow
    """


@export.command("coco")
@click.argument("semantics")
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False),
              help="Dataset folder: annotations.json and images/ (new, empty or an earlier export).")
@click.option("--tonemap", default="clamp", show_default=True, type=click.Choice(["clamp", "reinhard", "aces"]),
              help="Linear beauty -> 8-bit sRGB, per channel: clamp = min(x, 1); reinhard = x / (1 + x); "
                   "aces = Narkowicz's ACES filmic fit.")
@click.option("--exposure", default=0.0, show_default=True, type=click.FloatRange(-64, 64), callback=_check_exposure,
              help="Stops: the beauty is multiplied by 2**EXPOSURE before the tonemap.")
@click.option("--taxonomy", default="class", show_default=True,
              help="UsdSemantics taxonomy the categories come from.")
@click.option("--skip-unlabeled", is_flag=True,
              help="No annotation for objects without a label (default: category 'unlabeled').")
@click.option("--include-unverified", is_flag=True,
              help="Also export frames whose verification status is not 'verified'.")
@click.option("--blocks", is_flag=True,
              help="Add the frameblock grid to every image (block bounds, per-block annotation ids and pixels).")
@click.option("--workers", default=0, show_default=True, type=click.IntRange(0, 256),
              help="Processes (0 = one per core).")
@guarded
def export_coco_cmd(semantics, output, tonemap, exposure, taxonomy, skip_unlabeled, include_unverified, blocks,
                    workers):
    """Write a COCO instance-segmentation dataset from SEMANTICS.

    SEMANTICS is a `scenesem run` output folder (its semantics/index.jsonl), a
    decode index (*.index.jsonl), a JSON pattern such as
    'out/semantics/table.####.json' or one semantics JSON.

    Writes OUTPUT/annotations.json and OUTPUT/images/<name>.png: one image per
    verified frame (the beauty tonemapped to 8-bit sRGB; the linear EXR is
    referenced by exr_file), one annotation per object with pixels: COCO RLE
    segmentation, area and tight bbox [x, y, w, h] from the exact id AOV,
    iscrowd 0, the prim path in attributes. Categories are the objects' labels
    in --taxonomy (an object's own label first). Frames that did not verify are
    skipped and counted unless --include-unverified.

    The RLE is scenesem's own (numpy), checked byte for byte against
    pycocotools in the test suite: pycocotools (pip install 'scenesem[coco]')
    is only needed to load the dataset with the COCO API, not to write it.

    \b
    Examples:
      scenesem export coco out/ -o out/coco
      scenesem export coco 'out/semantics/table.####.json' -o coco --tonemap aces --exposure -1
      scenesem export coco out/ -o coco --blocks --skip-unlabeled --include-unverified
    """
    from semantics_cli.tools.export.coco import CocoConfig, export_coco

    cfg = CocoConfig(source=semantics, output=Path(output), tonemap=tonemap, exposure=exposure, taxonomy=taxonomy,
                     skip_unlabeled=skip_unlabeled, include_unverified=include_unverified, blocks=blocks,
                     workers=workers)
    report = run_with_bar(lambda cb: export_coco(cfg, cb), "frames")
    click.echo(report.summary())


@export.command("flow")
@click.argument("semantics")
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False),
              help="Dataset folder: flow.json, forward/, backward/ and images/ (new, empty or an earlier flow export).")
@click.option("--tonemap", default="clamp", show_default=True, type=click.Choice(["clamp", "reinhard", "aces"]),
              help="Linear beauty -> 8-bit sRGB for images/ (as export coco).")
@click.option("--exposure", default=0.0, show_default=True, type=click.FloatRange(-64, 64), callback=_check_exposure,
              help="Stops: the beauty is multiplied by 2**EXPOSURE before the tonemap.")
@click.option("--include-unverified", is_flag=True,
              help="Also export frames whose verification status is not 'verified'.")
@click.option("--no-images", is_flag=True, help="Write the flow and occlusion files only.")
@guarded
def export_flow_cmd(semantics, output, tonemap, exposure, include_unverified, no_images):
    """Write the motion AOV of SEMANTICS as Middlebury .flo files and occlusion PNGs, one per frame pair.

    SEMANTICS is a `scenesem run` output folder, a decode index, a JSON pattern
    or one semantics JSON, rendered with --aovs ...,motion. Per frame t and
    direction (unless held at the ends of the stage's range):
    OUTPUT/forward/<name>.flo (flow t -> t + step: u right, v down, pixels; the
    format RAFT, PWC-Net and OpenCV's readOpticalFlow read) and
    OUTPUT/forward/<name>.occ.png (255 where the point is occluded at t + step),
    the same under backward/ for t -> t - step, OUTPUT/images/<name>.png (the
    beauty, tonemapped) and OUTPUT/flow.json listing every pair with its files.

    \b
    Examples:
      scenesem run data/table.usda -o out/ --aovs beauty,mask,id,depth,motion --frames 1-24
      scenesem export flow out/ -o out/flow
      scenesem export flow 'out/semantics/table.####.json' -o flow --no-images
    """
    from semantics_cli.tools.export.flow import FlowConfig, export_flow

    cfg = FlowConfig(source=semantics, output=Path(output), tonemap=tonemap, exposure=exposure,
                     include_unverified=include_unverified, images=not no_images)
    report = run_with_bar(lambda cb: export_flow(cfg, cb), "frames")
    click.echo(report.summary())
