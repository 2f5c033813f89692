"""The ``scenesem`` command line: thin click wrappers over the library.

Exit codes: 0 success; 1 a pipeline failure or bad input (one line on stderr,
never a traceback; ``SCENESEM_DEBUG=1`` shows it); 2 a usage error (click).
``decode`` also exits 1 when a frame fails verification.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from pathlib import Path

import click

from semantics_cli import __version__
from semantics_cli.errors import ScenesemError


# ------------------------------------------------------------------ helpers
def _fail(msg: str) -> None:
    raise click.ClickException(msg)


def guarded(fn):
    """Turn library errors into one-line messages with exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise
        except ScenesemError as exc:
            raise click.ClickException(str(exc)) from exc
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)
        except BrokenPipeError:  # e.g. `scenesem info ... | head`
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            sys.exit(0)
        except Exception as exc:  # noqa: BLE001 - the user must never see a traceback
            if os.environ.get("SCENESEM_DEBUG"):
                raise
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise click.ClickException(
                f"internal error ({type(exc).__name__}: {first}); rerun with SCENESEM_DEBUG=1 for details"
            ) from exc

    return wrapper


def _resolution(ctx, param, value):
    if value is None:
        return None
    try:
        w, h = value.lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise click.BadParameter("expected WIDTHxHEIGHT, e.g. 1920x1080") from None
    if w < 1 or h < 1 or w * h > 1 << 28:
        raise click.BadParameter("width and height must be positive (and at most 2^28 pixels)")
    return (w, h)


def _frames(ctx, param, value):
    if value is None:
        return None
    from semantics_cli.model.frames import parse_frames

    try:
        parse_frames(value, 0.0, 0.0)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
    return value


class _Progress:
    """A click progress bar on stderr, usable as a ``progress(n)`` callback."""

    def __init__(self, length: int, label: str):
        self.bar = click.progressbar(length=length, label=label, file=sys.stderr, show_pos=True)

    def __enter__(self):
        self.bar.__enter__()
        return self

    def __exit__(self, *exc):
        return self.bar.__exit__(*exc)

    def __call__(self, n: int = 1, info: str | None = None) -> None:
        if info:
            self.bar.label = info
        self.bar.update(n)


# ------------------------------------------------------------------ commands
@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="scenesem")
def cli():
    """Frameblock semantics for rendered USD scenes.

    \b
    Typical run on the bundled scene:
      scenesem info data/table.usda
      scenesem encode data/table.usda -o out/table.encoded.usda --bits 16
      scenesem render out/table.encoded.usda -o 'out/renders/table.####.exr' --spp 16
      scenesem decode out/table.encoded.usda 'out/renders/table.####.exr' -o 'out/semantics/table.####.json'
    """


@cli.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print machine-readable JSON.")
@guarded
def info(scene, as_json):
    """Describe a USD stage: cameras, time range, units, objects, materials, lights.

    \b
    Examples:
      scenesem info data/table.usda
      scenesem info data/table.usda --json | jq .objects
    """
    from semantics_cli.usd.stage import StageScene

    data = StageScene.open(scene).info()
    if as_json:
        click.echo(json.dumps(data.to_json(), indent=2, sort_keys=True, default=str))
        return
    click.echo(f"stage      {scene}")
    click.echo(
        f"time       {data.start_time} .. {data.end_time} "
        f"@ {data.time_codes_per_second} codes/s ({data.frames_per_second} fps)"
    )
    click.echo(f"up axis    {data.up_axis}   metersPerUnit {data.meters_per_unit}")
    click.echo(f"cameras    {len(data.cameras)}")
    for c in data.cameras:
        click.echo(
            f"  {c.path}  {c.projection}  focal {c.focal_length}  "
            f"aperture {c.horizontal_aperture}x{c.vertical_aperture}  clip {list(c.clipping_range)}"
        )
    click.echo(f"objects    {len(data.objects)} renderable, {data.triangles} triangles")
    for o in data.objects:
        click.echo(f"  {o.path}  {o.type}  {o.triangles} tris")
    click.echo(f"materials  {len(data.materials)}")
    for m in data.materials:
        click.echo(f"  {m}")
    click.echo(f"lights     {len(data.lights)}")
    for li in data.lights:
        click.echo(f"  {li.path}  {li.type}")
    for w in data.warnings:
        click.echo(f"warning: {w}", err=True)


@cli.command()
@click.argument("name", type=click.Choice(["table"]))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Where to write the .usda.")
@guarded
def example(name, output):
    """Write a bundled example scene.

    \b
    Examples:
      scenesem example table -o data/table.usda
    """
    from semantics_cli.usd.example import EXAMPLES

    EXAMPLES[name](output)
    click.echo(f"wrote {output}")


@cli.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="New layer (.usda or .usdc) that sublayers SCENE.")
@click.option("--camera", default=None, help="Camera prim path (default: the render settings' camera or the only one).")
@click.option("--name", default=None, help="Encoding name, the schema's instance name (default: the camera prim's name).")
@click.option("--bits", default=8, show_default=True, type=int, help="Bits per channel N: a multiple of 4 in 4..64.")
@click.option("--layout", default="seed", show_default=True, type=click.Choice(["seed", "square"]), help="Block grid layout.")
@click.option("--method", default="exact", show_default=True, type=click.Choice(["bbox", "edges", "exact", "visible"]), help="Coverage method.")
@click.option("--samples", default=1, show_default=True, type=click.IntRange(1, 1024), help="Sub-pixel rays per pixel for --method visible.")
@click.option("--frames", default=None, callback=_frames, help="Frames: 1-120, 1-120x2, 12, 1,5,9 (default: the stage's range).")
@click.option("--resolution", default=None, callback=_resolution, help="WIDTHxHEIGHT (default: render settings, else 1920x1080).")
@guarded
def encode(scene, output, camera, name, bits, layout, method, samples, frames, resolution):
    """Compute frameblock masks per time sample and write them to a new layer.

    The source file is never modified: OUTPUT sublayers SCENE and applies
    FrameBlockAPI:<name> with r, g, b (uint64), n and the exact block lists.

    \b
    Examples:
      scenesem encode data/table.usda -o out/table.encoded.usda
      scenesem encode data/table.usda -o out/t16.usdc --bits 16 --layout square --frames 1-120x2
      scenesem encode data/table.usda -o out/vis.usda --method visible --samples 4
    """
    from semantics_cli.frameblock.codec import check_bits
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene

    try:
        check_bits(bits)
    except ScenesemError as exc:
        raise click.BadParameter(str(exc), param_hint="--bits") from None
    cfg = EncodeConfig(
        scene=Path(scene), output=Path(output), camera=camera, name=name, bits=bits, layout=layout,
        method=method, frames=frames, resolution=resolution, samples=samples,
    )  # fmt: skip
    report = _run_with_bar(lambda cb: encode_scene(cfg, cb), "encoding")
    for w in report.warnings:
        click.echo(f"warning: {w}", err=True)
    ghosts = [f.ghosts for f in report.frames]
    blocks = [f.blocks_set for f in report.frames]
    click.echo(
        f"encoded {report.objects} objects over {len(report.frames)} frames with {report.method} "
        f"({report.grid['cols']}x{report.grid['rows']} blocks, {report.grid['bits']} bits, {report.grid['layout']}) "
        f"-> {report.output}"
    )
    click.echo(
        f"  blocks set per frame: mean {sum(blocks) / len(blocks):.1f}, max {max(blocks)}; "
        f"ghost blocks per frame: mean {sum(ghosts) / len(ghosts):.1f}, max {max(ghosts)}; "
        f"{report.mean_frame_ms:.1f} ms/frame, {report.total_seconds:.2f} s total"
    )


@cli.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, help="Output pattern with #### for the frame, e.g. 'renders/table.####.exr'.")
@click.option("--name", default=None, help="Encoding to write the mask AOV for (default: the only one).")
@click.option("--frames", default=None, callback=_frames, help="Frames (default: the encoded frames, else the stage's range).")
@click.option("--spp", default=64, show_default=True, type=click.IntRange(1, 1 << 16), help="Samples per pixel for the beauty.")
@click.option("--max-depth", default=8, show_default=True, type=click.IntRange(1, 64), help="Path length limit (bounces).")
@click.option("--resolution", default=None, callback=_resolution, help="WIDTHxHEIGHT (default: the encoding's).")
@click.option("--camera", default=None, help="Camera prim path (default: the encoding's).")
@click.option("--aovs", "aov_list", default=",".join(("beauty", "mask", "id", "depth", "normal", "crypto")), show_default=True,
              help="Comma-separated AOVs: beauty,mask,id,depth,normal,crypto.")
@click.option("--workers", default=0, show_default=True, type=click.IntRange(0, 256), help="Parallel workers (0 = one per core).")
@click.option("--seed", default=0, show_default=True, type=int, help="Sampling seed; the same seed gives identical pixels.")
@click.option("--filter", "pixel_filter", default="gaussian", show_default=True, type=click.Choice(["box", "gaussian"]), help="Beauty pixel filter.")
@click.option("--beauty-float", is_flag=True, help="Store the beauty as FLOAT instead of HALF.")
@click.option("--clamp", default=0.0, show_default=True, type=click.FloatRange(0.0), help="Clamp each sample's radiance to this (0 = unbiased); fewer fireflies, darker caustics.")
@click.option("--resume", is_flag=True, help="Skip frames whose output exists and reads back valid.")
@guarded
def render(scene, output, name, frames, spp, max_depth, resolution, camera, aov_list, workers, seed, pixel_filter,
           beauty_float, clamp, resume):
    """Path-trace frames into multi-part EXRs with beauty, mask, id, depth, normal and Cryptomatte.

    \b
    Examples:
      scenesem render out/table.encoded.usda -o 'out/renders/table.####.exr'
      scenesem render out/table.encoded.usda -o 'r/t.####.exr' --frames 1-24 --spp 16 --resume
      scenesem render data/table.usda -o 'r/plain.####.exr' --aovs beauty,id,crypto --resolution 640x360
    """
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    kinds = tuple(a.strip() for a in aov_list.split(",") if a.strip())
    cfg = RenderJobConfig(
        scene=Path(scene), output=output, name=name, frames=frames, spp=spp, max_depth=max_depth,
        resolution=resolution, camera=camera, aovs=kinds, workers=workers or (os.cpu_count() or 1), seed=seed,
        resume=resume, beauty_float=beauty_float, filter=pixel_filter, clamp=clamp,
    )  # fmt: skip
    report = _run_with_bar(lambda cb: render_sequence(cfg, cb), "rendering")
    for n in report.notes:
        click.echo(f"note: {n}", err=True)
    for w in report.warnings:
        click.echo(f"warning: {w}", err=True)
    done = [f for f in report.frames if not f.skipped]
    skipped = len(report.frames) - len(done)
    rate = sum(f.samples_per_second for f in done) / len(done) if done else 0.0
    click.echo(
        f"rendered {len(done)} frame(s)" + (f", kept {skipped} existing" if skipped else "")
        + (f", {rate / 1e6:.2f} M samples/s" if done else "")
    )


@cli.command()
@click.argument("encoded", type=click.Path(dir_okay=False), required=False)
@click.argument("renders", required=False)
@click.option("-o", "--output", required=True, help="JSON pattern with #### for the frame, e.g. 'semantics/table.####.json'.")
@click.option("--name", default=None, help="Encoding name (default: the only one).")
@click.option("--frames", default=None, callback=_frames, help="Frames (default: the encoded frames).")
@click.option("--cutoff", default=100.0, show_default=True, type=float, help="Neighbour distance cutoff in scene units.")
@click.option("--strict", is_flag=True, help="Also fail on ghost blocks.")
@click.option("--index", "index_path", default=None, help="JSON Lines index of the sequence (default: next to the JSON files).")
@click.option("--cryptomatte", "crypto", default=None, is_flag=False, flag_value="", help="Decode a Cryptomatte layer (names = prim paths) instead of the mask AOV; optional layer name.")
@click.option("--bits", default=None, type=int, help="Without a stage (--cryptomatte): bits of the block grid.")
@click.option("--layout", default=None, type=click.Choice(["seed", "square"]), help="Without a stage: grid layout.")
@guarded
def decode(encoded, renders, output, name, frames, cutoff, strict, index_path, crypto, bits, layout):
    """Verify rendered masks against the encoding and write per-frame semantics JSON.

    Exit 0 when every frame verifies; 1 (with a per-frame summary) when not.

    \b
    Examples:
      scenesem decode out/table.encoded.usda 'out/renders/table.####.exr' -o 'out/semantics/table.####.json'
      scenesem decode out/table.encoded.usda 'karma.####.exr' -o 's/k.####.json' --cryptomatte
      scenesem decode 'karma.####.exr' -o 's/k.####.json' --cryptomatte CryptoObject --bits 8
    """
    from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence

    if renders is None:  # one positional: the render pattern alone (stage-less Cryptomatte decode)
        encoded, renders = None, encoded
    if renders is None:
        raise click.UsageError("missing the RENDERS pattern")
    if encoded is None and crypto is None:
        raise click.UsageError("ENCODED is required unless --cryptomatte is given")
    cfg = DecodeConfig(
        encoded=Path(encoded) if encoded else None, renders=renders, output=output, name=name, frames=frames,
        cutoff=cutoff, strict=strict, cryptomatte=(True if crypto == "" else crypto), bits=bits, layout=layout,
        index=Path(index_path) if index_path else None,
    )  # fmt: skip
    report = _run_with_bar(lambda cb: decode_sequence(cfg, cb), "decoding")
    for line in report.summary_lines():
        click.echo(line)
    sys.exit(report.exit_code)


@cli.command()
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
    from semantics_cli.tools.show import write_sheet

    w, h = write_sheet(frame, output, prim)
    click.echo(f"wrote {output} ({w}x{h})")


@cli.command("run")
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@click.option("--frames", default=None, callback=_frames, help="Frames (default: the stage's range).")
@click.option("--camera", default=None, help="Camera prim path.")
@click.option("--name", default=None, help="Encoding name.")
@click.option("--bits", default=8, show_default=True, type=int, help="Bits per channel (multiple of 4, 4..64).")
@click.option("--layout", default="seed", show_default=True, type=click.Choice(["seed", "square"]))
@click.option("--method", default="exact", show_default=True, type=click.Choice(["bbox", "edges", "exact", "visible"]))
@click.option("--samples", default=1, show_default=True, type=click.IntRange(1, 1024), help="Rays per pixel for --method visible.")
@click.option("--resolution", default=None, callback=_resolution, help="WIDTHxHEIGHT.")
@click.option("--spp", default=16, show_default=True, type=click.IntRange(1, 1 << 16))
@click.option("--max-depth", default=8, show_default=True, type=click.IntRange(1, 64))
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--clamp", default=0.0, show_default=True, type=click.FloatRange(0.0), help="Per-sample radiance clamp (0 = unbiased).")
@click.option("--cutoff", default=100.0, show_default=True, type=float, help="Neighbour distance cutoff.")
@click.option("--strict", is_flag=True, help="Ghost blocks fail verification too.")
@click.option("--scheduler", default=None, help="Dask scheduler address, e.g. tcp://10.0.0.5:8786 (default: a local cluster).")
@click.option("--workers", default=0, show_default=True, type=click.IntRange(0, 1024), help="Local workers (0 = one per core).")
@click.option("--retries", default=2, show_default=True, type=click.IntRange(0, 100), help="Retries of a failing frame.")
@click.option("--resume", is_flag=True, help="Keep finished frames that read back valid; redo the rest.")
@guarded
def run_cmd(scene, out_dir, frames, camera, name, bits, layout, method, samples, resolution, spp, max_depth, seed,
            clamp, cutoff, strict, scheduler, workers, retries, resume):
    """Encode once, then render and decode every frame as Dask tasks.

    Writes the encoded layer, renders/, semantics/, the sequence index, a contact
    sheet and run.json into OUT_DIR. Exit 0 when every frame verifies, 1 otherwise.

    \b
    Examples:
      scenesem run data/table.usda -o out/ --frames 1-120x30 --spp 16
      scenesem run data/table.usda -o out/ --resume
      scenesem run scene.usda -o /shared/out --scheduler tcp://head:8786
    """
    from semantics_cli.frameblock.codec import check_bits
    from semantics_cli.pipeline.run import RunConfig, run_pipeline

    try:
        check_bits(bits)
    except ScenesemError as exc:
        raise click.BadParameter(str(exc), param_hint="--bits") from None
    cfg = RunConfig.of(
        Path(scene), Path(out_dir), frames=frames, name=name, resume=resume,
        encode=dict(camera=camera, bits=bits, layout=layout, method=method, samples=samples, resolution=resolution),
        render=dict(spp=spp, max_depth=max_depth, seed=seed, clamp=clamp),
        decode=dict(cutoff=cutoff, strict=strict),
        scheduler=scheduler, workers=workers, retries=retries,
    )  # fmt: skip
    report = _run_with_bar(lambda cb: run_pipeline(cfg, cb), "frames")
    for n in report.notes:
        click.echo(f"note: {n}", err=True)
    for f in report.frames:
        if f.status == "failed":
            click.echo(f"frame {f.frame:g}: failed: {f.error}", err=True)
        elif not f.verified:
            click.echo(f"frame {f.frame:g}: did not verify (see {f.json})", err=True)
    good = sum(1 for f in report.frames if f.status != "failed" and f.verified)
    click.echo(
        f"{good}/{len(report.frames)} frames verified on {report.workers} worker(s) in {report.wall_seconds:.1f} s "
        f"-> {report.out_dir}"
    )
    sys.exit(report.exit_code)


@cli.command()
@click.argument("folder", type=click.Path(file_okay=False))
@click.option("--out", "out_dir", default="out/corpus", show_default=True, type=click.Path(file_okay=False))
@click.option("--spp", default=2, show_default=True, type=click.IntRange(1, 4096))
@click.option("--resolution", default="160x90", show_default=True, callback=_resolution)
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

    results = _run_with_bar(lambda cb: run_corpus(Path(folder), Path(out_dir), spp, resolution, cb), "stages")
    for r in results:
        click.echo(f"{r.verdict:8s} {r.path}")
        for s in r.steps:
            if s.status in ("refused", "crash"):
                click.echo(f"         {s.step}: {s.status}: {s.detail}")
    click.echo(f"report: {Path(out_dir) / 'report.md'}")
    sys.exit(1 if any(r.verdict == "crash" for r in results) else 0)


@cli.command()
@click.argument("scene", type=click.Path(dir_okay=False), required=False)
@click.option("--out", "out_dir", default="bench-out", show_default=True, type=click.Path(file_okay=False), help="Report folder.")
@click.option("--section", "sections", multiple=True,
              type=click.Choice(["encode", "coverage", "bits", "render", "storage", "decode", "scaling", "peers"]),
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
    report = _run_with_bar(lambda cb: run_bench(cfg, cb), "bench")
    for sec in report.sections:
        line = f"{sec.name:9s} {sec.status:8s} {sec.seconds:7.1f} s"
        if sec.error:
            line += f"  {sec.error}"
        click.echo(line)
    click.echo(f"report: {Path(out_dir) / 'report.md'}")


def _run_with_bar(job, label: str):
    """Run ``job(progress)``; the bar appears once the job reports its length."""
    state: dict = {"bar": None}

    def progress(n=1, total=None, info=None):
        if state["bar"] is None and total and sys.stderr.isatty():
            state["ctx"] = _Progress(total, label)
            state["bar"] = state["ctx"].__enter__()
        if state["bar"] is not None:
            state["bar"](n, info)

    try:
        return job(progress)
    finally:
        if state["bar"] is not None:
            state["ctx"].__exit__(None, None, None)


def main():
    cli(prog_name="scenesem")


if __name__ == "__main__":
    main()
