"""The pipeline commands: ``info``, ``example``, ``encode``, ``render``, ``decode``, ``run``.

Each parses its options, builds the stage's frozen config, calls one library
function and prints its report; errors become exit codes in :mod:`.options`.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click

from semantics_cli.cli.options import (
    SUBDIVISION_HELP,
    check_bits,
    decode_options,
    encode_options,
    frames_option,
    guarded,
    memory_options,
    parse_resolution,
    render_options,
    run_with_bar,
    subdivision_option,
    tls_files,
    tls_options,
)
from semantics_cli.model.warning_lines import summarize
from semantics_cli.pipeline import limits


@click.command()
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
    for w in summarize(data.warnings):
        click.echo(f"warning: {w}", err=True)


def _announcer(verbose: bool):
    """``--verbose``: a line shown on stderr as soon as it is known (the memory estimate, before any work)."""
    return (lambda line: click.echo(line, err=True)) if verbose else None


@click.command()
@click.argument("name", type=click.Choice(["table", "table-orbit", "dome", "subdiv", "instances"]))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="Where to write the .usda.")
@click.option("--copies", default=10_000, show_default=True, type=click.IntRange(1, 100_000_000),
              help="instances: the PointInstancer's number of balls.")
@click.option("--nested", is_flag=True, help="instances: the balls as instancers of instancers (100 clusters).")
@guarded
def example(name, output, copies, nested):
    """Write a bundled example scene: table (the paper's animated glass table), table-orbit (the same, seen
    by a camera circling it once per loop, 3 degrees per frame), dome (objects lit by an HDRI dome with a
    sun; its dome_sky.exr is written beside the stage), subdiv (Catmull-Clark cages with creases, corners,
    a boundary and animated points: subdivision surfaces refined to the limit), or instances (a PointInstancer of
    --copies 1,560-triangle balls at 640x360, what `scenesem bench --section scale` measures; .usdc is smaller).

    \b
    Examples:
      scenesem example table -o data/table.usda
      scenesem example table-orbit -o orbit.usda
      scenesem example dome -o data/dome.usda
      scenesem example subdiv -o subdiv.usda
      scenesem example instances --copies 1000000 -o balls.usdc
      scenesem example instances --copies 10000 --nested -o nested.usdc
    """
    if name == "instances":
        from semantics_cli.usd.example_instances import build_instances

        build_instances(output, copies, nested=nested)
    else:
        from semantics_cli.usd.example import EXAMPLES

        EXAMPLES[name](output)
    click.echo(f"wrote {output}")


@click.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="New layer (.usda or .usdc) that sublayers SCENE.")
@encode_options
@frames_option(help="Frames: 1-120, 1-120x2, 12, 1,5,9 (default: the stage's range).")
@click.option("--resolution", default=None, callback=parse_resolution, help="WIDTHxHEIGHT (default: render settings, else 1920x1080).")
@subdivision_option(help=SUBDIVISION_HELP + " Default: auto; recorded in the layer, so render and decode use the "
                    "same refined surface.")
@memory_options
@guarded
def encode(scene, output, camera, name, bits, layout, method, samples, frames, resolution, subdivision_level,
           max_memory, verbose):
    """Compute frameblock masks per time sample and write them to a new layer.

    The source file is never modified: OUTPUT sublayers SCENE and applies
    FrameBlockAPI:<name> with r, g, b (uint64), n and the exact block lists.

    \b
    Examples:
      scenesem encode data/table.usda -o out/table.encoded.usda
      scenesem encode data/table.usda -o out/t16.usdc --bits 16 --layout square --frames 1-120x2
      scenesem encode data/table.usda -o out/vis.usda --method visible --samples 4
      scenesem encode big.usda -o out/big.usda --max-memory 3G --verbose
      scenesem encode creature.usda -o out/creature.encoded.usda --subdivision-level 3
    """
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene

    cfg = EncodeConfig(
        scene=Path(scene), output=Path(output), camera=camera, name=name, bits=bits, layout=layout,
        method=method, frames=frames, resolution=resolution, samples=samples, subdivision_level=subdivision_level,
        max_memory=max_memory,
    )  # fmt: skip
    report = run_with_bar(lambda cb: encode_scene(cfg, cb, _announcer(verbose)), "encoding")
    for w in summarize(report.warnings):  # each distinct warning once, those many prims share folded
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
        + (f" (UsdSkel skinning {report.skinning_ms_per_frame:.1f} ms/frame)" if report.skinning_ms_per_frame else "")
    )


@click.command()
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, help="Output pattern with #### for the frame, e.g. 'renders/table.####.exr'.")
@click.option("--name", default=None, help="Encoding to write the mask AOV for (default: the only one).")
@frames_option(help="Frames (default: the encoded frames, else the stage's range).")
@click.option("--spp", default=64, show_default=True, type=click.IntRange(1, 1 << 16), help="Samples per pixel for the beauty.")
@click.option("--resolution", default=None, callback=parse_resolution, help="WIDTHxHEIGHT (default: the encoding's).")
@click.option("--camera", default=None, help="Camera prim path (default: the encoding's).")
@click.option("--workers", default=0, show_default=True, type=click.IntRange(0, 256), help="Parallel workers (0 = one per core).")
@click.option("--filter", "pixel_filter", default="gaussian", show_default=True, type=click.Choice(["box", "gaussian", "gaussian-splat"]), help="Beauty pixel filter: box or gaussian (sigma 0.5 px, importance sampled: each sample in one pixel), or gaussian-splat (Mitsuba 3's default: each sample weighted into every pixel within 2 px, sigma 0.5 px; smoother, less noise per sample). The mask, id, depth and normal AOVs are never filtered; Cryptomatte coverage counts each pixel's own samples.")
@click.option("--beauty-float", is_flag=True, help="Store the beauty as FLOAT instead of HALF.")
@render_options
@subdivision_option(help=SUBDIVISION_HELP + " Default: the encoding's choice (another one leaves the mask AOV "
                    "out), else auto.")
@click.option("--resume", is_flag=True, help="Keep frames whose file reads back whole and whose header says they were made from this layer with these settings (spp, depth, seed, clamp, light paths, filter, traversal, AOVs, camera, resolution, subdivision); redo the rest.")
@memory_options
@guarded
def render(scene, output, name, frames, spp, resolution, camera, workers, pixel_filter, beauty_float, max_depth,
           seed, clamp, light_paths, manifold_nee, traversal, packets, compression, aov_kinds, motion_step, denoise, subdivision_level, resume,
           max_memory, verbose):
    """Path-trace frames into multi-part EXRs with beauty, mask, id, depth, normal and Cryptomatte.

    Materials are UsdPreviewSurface (textured through UsdUVTexture, primvar readers, UsdTransform2d;
    opacityThreshold cut-outs) and MaterialX standard_surface authored as USD prims; textures are read
    once per process into a cache of at most SCENESEM_TEXTURE_CACHE_MB MiB (default 1024).

    \b
    Examples:
      scenesem render out/table.encoded.usda -o 'out/renders/table.####.exr'
      scenesem render out/table.encoded.usda -o 'r/t.####.exr' --frames 1-24 --spp 16 --resume
      scenesem render data/table.usda -o 'r/plain.####.exr' --aovs beauty,id,crypto --resolution 640x360
      scenesem render out/table.encoded.usda -o 'r/t.####.exr' --spp 8 --denoise
      scenesem render out/table.encoded.usda -o 'r/t.####.exr' --spp 16 --manifold-nee   # lit through glass
      scenesem render out/table.encoded.usda -o 'r/t.####.exr' --aovs beauty,mask,id,depth,motion --spp 16
      scenesem render out/big.usda -o 'r/big.####.exr' --aovs mask,id --max-memory 3G --verbose
      scenesem render creature.usda -o 'r/cage.####.exr' --aovs beauty --subdivision-level 0
    """
    from semantics_cli.pipeline.render import RenderJobConfig, first_compile_note, render_sequence

    cfg = RenderJobConfig(
        scene=Path(scene), output=output, name=name, frames=frames, spp=spp, max_depth=max_depth,
        resolution=resolution, camera=camera, aovs=aov_kinds, workers=workers or (os.cpu_count() or 1), seed=seed,
        resume=resume, beauty_float=beauty_float, filter=pixel_filter, clamp=clamp, light_paths=light_paths,
        manifold_nee=manifold_nee,
        denoise=denoise, traversal=traversal, packets=packets, compression=compression, motion_step=motion_step,
        subdivision_level=subdivision_level, max_memory=max_memory,
    )  # fmt: skip
    first = first_compile_note(aov_kinds)
    if first:
        click.echo(f"note: {first}", err=True)
    report = run_with_bar(lambda cb: render_sequence(cfg, cb, _announcer(verbose)), "rendering")
    for n in report.notes:
        click.echo(f"note: {n}", err=True)
    for w in summarize(report.warnings):  # each distinct warning once, those many prims share folded
        click.echo(f"warning: {w}", err=True)
    done = [f for f in report.frames if not f.skipped]
    skipped = len(report.frames) - len(done)
    rate = sum(f.samples_per_second for f in done) / len(done) if done else 0.0
    click.echo(
        f"rendered {len(done)} frame(s)" + (f", kept {skipped} existing" if skipped else "")
        + (f", {rate / 1e6:.2f} M samples/s" if done else "")
    )


@click.command()
@click.argument("encoded", type=click.Path(dir_okay=False), required=False)
@click.argument("renders", required=False)
@click.option("-o", "--output", required=True, help="JSON pattern with #### for the frame, e.g. 'semantics/table.####.json' (.json.gz: gzip-compressed).")
@click.option("--name", default=None, help="Encoding name (default: the only one).")
@frames_option(help="Frames (default: the encoded frames).")
@decode_options
@click.option("--index", "index_path", default=None, help="JSON Lines index of the sequence (default: next to the JSON files).")
@click.option("--cryptomatte", "crypto", default=None, is_flag=False, flag_value="", help="Decode a Cryptomatte layer (names = prim paths) instead of the mask AOV; optional layer name.")
@click.option("--bits", default=None, type=int, callback=check_bits, help="Without a stage (--cryptomatte): bits of the block grid.")
@click.option("--layout", default=None, type=click.Choice(["seed", "square"]), help="Without a stage: grid layout.")
@subdivision_option(help=SUBDIVISION_HELP + " Default and only choice: the encoding's (the stage is re-cast at the "
                    "levels it recorded); a different value is an error.")
@memory_options
@guarded
def decode(encoded, renders, output, name, frames, cutoff, strict, index_path, crypto, bits, layout,
           subdivision_level, max_memory, verbose):
    """Verify rendered masks against the encoding and write per-frame semantics JSON.

    Exit 0 when every frame verifies; 1 (with a per-frame summary) when not.

    \b
    Examples:
      scenesem decode out/table.encoded.usda 'out/renders/table.####.exr' -o 'out/semantics/table.####.json'
      scenesem decode out/table.encoded.usda 'karma.####.exr' -o 's/k.####.json' --cryptomatte
      scenesem decode 'karma.####.exr' -o 's/k.####.json' --cryptomatte CryptoObject --bits 8
      scenesem decode out/table.encoded.usda 'out/renders/table.####.exr' -o 'small/table.####.json.gz'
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
        index=Path(index_path) if index_path else None, subdivision_level=subdivision_level, max_memory=max_memory,
    )  # fmt: skip
    report = run_with_bar(lambda cb: decode_sequence(cfg, cb, _announcer(verbose)), "decoding")
    for line in report.summary_lines():
        click.echo(line)
    sys.exit(report.exit_code)


@click.command("run")
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(file_okay=False), help="Output folder.")
@frames_option(help="Frames (default: the stage's range).")
@encode_options
@click.option("--resolution", default=None, callback=parse_resolution, help="WIDTHxHEIGHT.")
@click.option("--spp", default=16, show_default=True, type=click.IntRange(1, 1 << 16))
@render_options
@decode_options
@click.option("--scheduler", default=None, help="Dask scheduler address, e.g. tls://head:8786 (default: a local cluster on 127.0.0.1).")
@tls_options
@click.option("--workers", default=0, show_default=True, type=click.IntRange(0, 1024), help="Local workers (0 = one per core).")
@click.option("--dashboard", default=None, is_flag=False, flag_value="", metavar="[HOST:PORT]",
              help="Serve the local cluster's Dask dashboard (default 127.0.0.1 and a free port; off without this).")
@click.option("--retries", default=2, show_default=True, type=click.IntRange(0, 100), help="Retries of a failing frame.")
@click.option("--batch", default=0, show_default=True, type=click.IntRange(0, 10000),
              help="Frames per Dask task (0 = about four tasks per worker).")
@subdivision_option(help=SUBDIVISION_HELP + " Default: auto; encode records it and every frame is rendered and "
                    "decoded with the levels it chose.")
@click.option("--resume", is_flag=True, help="Keep finished frames that read back whole and were made from this encoding with these settings; redo the rest.")
@memory_options
@guarded
def run_cmd(scene, out_dir, frames, camera, name, bits, layout, method, samples, resolution, spp, max_depth, seed,
            clamp, light_paths, manifold_nee, traversal, packets, compression, aov_kinds, motion_step, denoise, cutoff, strict, scheduler, tls_ca_file, tls_cert, tls_key, workers, dashboard,
            retries, batch, subdivision_level, resume, max_memory, verbose):
    """Encode once, then render and decode every frame as Dask tasks.

    Writes the encoded layer, renders/, semantics/, the sequence index, a contact
    sheet and run.json into OUT_DIR. Exit 0 when every frame verifies, 1 otherwise.

    The local cluster listens on 127.0.0.1 only. An existing cluster is reached
    with Dask's TLS: the --tls-* files, else Dask's own configuration
    (distributed.comm.tls.*, DASK_DISTRIBUTED__COMM__TLS__* variables); with
    --tls-* and no --scheduler the local cluster uses TLS too.

    \b
    Examples:
      scenesem run data/table.usda -o out/ --frames 1-120x30 --spp 16
      scenesem run data/table.usda -o out/ --resume --dashboard
      scenesem run data/table.usda -o sem/ --aovs mask,id --bits 16 --resolution 1920x1080
      scenesem run data/table.usda -o out/ --spp 8 --denoise
      scenesem run data/table.usda -o out/ --aovs beauty,mask,id,depth,motion --frames 1-24
      scenesem run big.usda -o out/ --aovs mask,id --max-memory 3G --verbose
      scenesem run creature.usda -o out/ --subdivision-level 0      # the control cages, as authored
      scenesem run scene.usda -o /shared/out --scheduler tls://head:8786 \\
          --tls-ca-file ca.pem --tls-cert node.pem --tls-key node.key
    """
    from semantics_cli.pipeline.cluster import ClusterError
    from semantics_cli.pipeline.render import first_compile_note
    from semantics_cli.pipeline.run import RunConfig, run_pipeline

    try:
        cfg = RunConfig.of(
            Path(scene), Path(out_dir), frames=frames, name=name, resume=resume, retries=retries, batch=batch,
            encode=dict(camera=camera, bits=bits, layout=layout, method=method, samples=samples, resolution=resolution,
                        subdivision_level=subdivision_level),
            render=dict(spp=spp, max_depth=max_depth, seed=seed, clamp=clamp, light_paths=light_paths,
                        manifold_nee=manifold_nee, aovs=aov_kinds,
                        denoise=denoise,
                        traversal=traversal, packets=packets, compression=compression, motion_step=motion_step),
            decode=dict(cutoff=cutoff, strict=strict),
            scheduler=scheduler, workers=workers, dashboard=dashboard, tls=tls_files(tls_ca_file, tls_cert, tls_key),
            max_memory=max_memory,
        )  # fmt: skip
    except ClusterError as exc:
        raise click.UsageError(str(exc)) from None
    first = first_compile_note(aov_kinds) if scheduler is None else None  # (a cluster's machines: not known here)
    if first:
        click.echo(f"note: {first}", err=True)
    report = run_with_bar(lambda cb: run_pipeline(cfg, cb, announce=lambda line: click.echo(line, err=True)), "frames")
    if verbose and report.memory:
        click.echo(limits.describe(report.memory["encode"]).replace("memory:", "memory (encode):"), err=True)
        click.echo(limits.describe(report.memory["task"]).replace("memory:", "memory (each frame task):"), err=True)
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
