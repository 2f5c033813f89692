"""The tool commands: ``show`` (contact sheet), ``corpus`` (every stage of a folder), ``bench`` (trade-offs)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from semantics_cli.cli.options import guarded, parse_resolution, run_with_bar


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
      scenesem show out/renders/table.0001.exr -o sheet.png --prim /Table/Rings/Outer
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

    Stages without a camera use --camera auto. Writes report.md and results.json;
    exits 1 if any step crashed (a clear refusal is an accepted outcome).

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
    click.echo(f"report: {Path(out_dir) / 'report.md'}")
    sys.exit(1 if any(r.verdict == "crash" for r in results) else 0)


@click.command()
@click.argument("scene", type=click.Path(dir_okay=False), required=False)
@click.option("--out", "out_dir", default="bench-out", show_default=True, type=click.Path(file_okay=False), help="Report folder.")
@click.option("--section", "sections", multiple=True,
              type=click.Choice(["encode", "coverage", "bits", "render", "denoise", "stages", "storage", "decode", "scaling", "peers"]),
              help="Run only these sections (repeatable; default: all but peers).")
@click.option("--peers", is_flag=True, help="Also render with Blender (bpy) or Mitsuba 3 when installed.")
@click.option("--quick", is_flag=True, help="Tiny sizes: checks that every section runs, numbers are meaningless.")
@click.option("--workers", default=0, show_default=True, type=click.IntRange(0, 256), help="Render workers (0 = every core).")
@guarded
def bench(scene, out_dir, sections, peers, quick, workers):
    """Measure every speed/accuracy trade and write report.md, results.json/csv and plots.

    Sections: encode speed and layer size; coverage methods (precision/recall
    against visible@16); bits and layout (block size, ghosts, bytes); render
    throughput and samples/depth vs RMSE; mask storage limits found by trying;
    decode time; Dask scaling; optional peers. Baselines are measured in the same run.

    \b
    Examples:
      scenesem bench --out bench-out
      scenesem bench data/table.usda --section coverage --section bits
      scenesem bench --quick --out /tmp/b
    """
    from semantics_cli.tools.bench.config import DEFAULT_SCENE, BenchConfig
    from semantics_cli.tools.bench.run import run_bench
    from semantics_cli.tools.bench.sections import SECTIONS

    chosen = tuple(sections) if sections else tuple(s for s in SECTIONS if s != "peers" or peers)
    cfg = BenchConfig(scene=Path(scene) if scene else DEFAULT_SCENE, out=Path(out_dir), quick=quick, peers=peers,
                      sections=chosen, workers=workers)
    report = run_with_bar(lambda cb: run_bench(cfg, cb), "bench")
    for sec in report.sections:
        line = f"{sec.name:9s} {sec.status:8s} {sec.seconds:7.1f} s"
        if sec.error:
            line += f"  {sec.error}"
        click.echo(line)
    click.echo(f"report: {Path(out_dir) / 'report.md'}")
