"""What every command shares: error handling, option parsing, progress bars, option groups.

Exit codes (one place for all commands): 0 success; 1 a pipeline failure or bad
input (one line on stderr, never a traceback; ``SCENESEM_DEBUG=1`` shows it);
2 a usage error (click's own, and bad option values via ``click.BadParameter``);
130 interrupted. ``decode`` and ``run`` also exit 1 when a frame fails verification.
"""

from __future__ import annotations

import functools
import math
import os
import sys
from pathlib import Path

import click

from semantics_cli.errors import ScenesemError
from semantics_cli.model.aovs import AOV_KINDS, COMPRESSIONS, DEFAULT_AOV_KINDS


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
        except MemoryError:  # what the estimates did not foresee: still one line, not a traceback or a kill
            raise click.ClickException(
                "out of memory: the machine could not give this command the memory it needed; lower the resolution, "
                "the instances or the workers (--verbose shows the estimate, --max-memory refuses before starting)"
            ) from None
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


def parse_resolution(ctx, param, value):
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


def check_frames(ctx, param, value):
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


def check_bits(ctx, param, value):
    """``--bits``: a multiple of 4 in 4..64, else a usage error naming the rule."""
    from semantics_cli.frameblock.codec import check_bits as codec_check_bits

    if value is None:
        return None
    try:
        codec_check_bits(value)
    except ScenesemError as exc:
        raise click.BadParameter(str(exc)) from None
    return value


def parse_memory(ctx, param, value):
    """``--max-memory``: ``512M``, ``3G``, ``1.5GiB`` (binary units) -> bytes."""
    if value is None:
        return None
    from semantics_cli.model.memory import parse_size

    try:
        return parse_size(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
def parse_subdivision_level(ctx, param, value):
    """``--subdivision-level``: ``auto`` (-1) or a level 0..10, as an int; None when not given."""
    from semantics_cli.model.subdiv.levels import LEVEL_LIMIT

    if value is None:
        return None
    if str(value).strip().lower() == "auto":
        return -1
    try:
        level = int(value)
    except ValueError:
        raise click.BadParameter(f"expected 'auto' or a level 0..{LEVEL_LIMIT}, got {value!r}") from None
    if not 0 <= level <= LEVEL_LIMIT:
        raise click.BadParameter(f"expected 'auto' or a level 0..{LEVEL_LIMIT}, got {level}")
    return level


#: --subdivision-level, shared by encode, render, decode and run.
SUBDIVISION_HELP = (
    "Subdivision surfaces (catmullClark/loop meshes; USD's default scheme): 'auto' refines each prim per frame "
    "so its refined edges span about 1 px on screen (levels 1..6, at most 1048576 refined faces per prim), "
    "0 renders the control cage, N refines every one N times; the surface is always taken to the limit."
)
subdivision_option = functools.partial(click.option, "--subdivision-level", "subdivision_level", default=None,
                                       metavar="auto|N", callback=parse_subdivision_level)


def check_motion_step(ctx, param, value):
    """``--motion-step``: a finite number of time codes above 0."""
    if not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"{value} is not a positive, finite number of time codes (e.g. 1 or 0.5)")
    return value


def parse_aovs(ctx, param, value):
    """``--aovs``: a comma-separated list of AOV kinds, as a tuple; an unknown or empty list is a usage error."""
    kinds = tuple(a.strip() for a in value.split(",") if a.strip())
    unknown = [k for k in kinds if k not in AOV_KINDS]
    if unknown:  # a usage error before anything is opened, encoded or started (not one failure per frame)
        raise click.BadParameter(f"unknown AOV(s) {', '.join(dict.fromkeys(unknown))}; choose from {', '.join(AOV_KINDS)}")
    if not kinds:
        raise click.BadParameter(f"no AOV given; choose from {', '.join(AOV_KINDS)}")
    if "albedo" in kinds and "beauty" not in kinds:  # else every frame would be written without it, unsaid
        raise click.BadParameter("albedo is averaged over the beauty's samples: add beauty (e.g. beauty,albedo,mask,id)")
    return tuple(dict.fromkeys(kinds))


def _stack(*decorators):
    def apply(fn):
        for deco in reversed(decorators):
            fn = deco(fn)
        return fn

    return apply


#: ``--max-memory`` and ``--verbose``, shared by encode, render, decode and run.
memory_options = _stack(
    click.option("--max-memory", "max_memory", default=None, callback=parse_memory, metavar="SIZE",
                 help="Refuse to start (one line, exit 1) when the estimated peak memory exceeds SIZE, e.g. 512M or "
                      "3G (default: 80 % of the machine's physical memory; for run: per worker, the default "
                      "shared among the local workers)."),
    click.option("--verbose", "-v", is_flag=True, help="Also print the memory estimate and its limit."),
)  # fmt: skip

#: --frames, shared by encode, render, decode and run.
frames_option = functools.partial(click.option, "--frames", default=None, callback=check_frames)

#: The encoding options of ``encode`` and ``run``.
encode_options = _stack(
    click.option("--camera", default=None,
                 help="Camera prim path (default: the render settings' camera or the only one; 'auto' frames the stage)."),
    click.option("--name", default=None, help="Encoding name, the schema's instance name (default: the camera prim's name)."),
    click.option("--bits", default=8, show_default=True, type=int, callback=check_bits,
                 help="Bits per channel N: a multiple of 4 in 4..64."),
    click.option("--layout", default="seed", show_default=True, type=click.Choice(["seed", "square"]), help="Block grid layout."),
    click.option("--method", default="exact", show_default=True, type=click.Choice(["bbox", "edges", "exact", "visible"]),
                 help="Coverage method."),
    click.option("--samples", default=1, show_default=True, type=click.IntRange(1, 1024),
                 help="Sub-pixel rays per pixel for --method visible."),
)  # fmt: skip

#: The path-tracing options of ``render`` and ``run``.
render_options = _stack(
    click.option("--max-depth", default=8, show_default=True, type=click.IntRange(1, 64), help="Path length limit (bounces)."),
    click.option("--seed", default=0, show_default=True, type=int, help="Sampling seed; the same seed gives identical pixels."),
    click.option("--clamp", default=0.0, show_default=True, type=click.FloatRange(0.0),
                 help="Clamp each sample's radiance to this (0 = unbiased); fewer fireflies, darker caustics."),
    click.option("--light-paths", default=0.1, show_default=True, type=click.FloatRange(0.0, 16.0),
                 help="Caustic light paths per camera sample, traced where glass meets a sphere, rect or disk light "
                      "(from the light through the glass to a diffuse point, joined to the camera paths by MIS: "
                      "unbiased). More: less caustic noise per sample, more time; 0 = none (README: the measured "
                      "trade)."),
    click.option("--manifold-nee", is_flag=True,
                 help="Light a diffuse point seen through glass by a sphere, rect or disk light behind glass along refraction "
                      "chains solved by Newton's method (manifold next-event estimation, joined to BSDF sampling "
                      "by MIS: unbiased). Far less noise behind glass per sample, several times the time per "
                      "sample (README: the measured trade)."),
    click.option("--traversal", default="robust", show_default=True, type=click.Choice(["robust", "fast"]),
                 help="Embree traversal of the beauty's rays: robust, or fast (Embree's default: more rays per "
                      "second, but a rare ray can slip through an edge shared by two triangles). The mask, id, "
                      "depth, normal and Cryptomatte AOVs always trace robustly."),
    click.option("--packets", default="auto", show_default=True, type=click.Choice(["auto", "on", "off"]),
                 help="How the beauty's rays are traced: on, 16 neighbouring paths' rays per Embree call; off, one "
                      "per call; auto, on where Embree runs 16-wide packets natively (AVX-512). The same hits and "
                      "image; a packet's barycentrics can differ in the last bit, so use one setting on every "
                      "machine where renders must match bit for bit."),
    click.option("--compression", default="zip", show_default=True, type=click.Choice(COMPRESSIONS),
                 help="EXR codec of every part, all lossless. zip is read by every OpenEXR reader, and scenesem "
                      "writes it itself (zip, zips, none: libdeflate, the chunks a still camera leaves unchanged "
                      "reused from the previous frame), faster than zstd through OpenImageIO; zstd needs OpenEXR "
                      "3.5 or newer to read; piz, zips, rle and none trade size for speed (scenesem bench "
                      "--section decode measures them)."),
    click.option("--aovs", "aov_kinds", default=",".join(DEFAULT_AOV_KINDS), show_default=True, callback=parse_aovs,
                 help="Comma-separated AOVs: " + ",".join(AOV_KINDS) + " (motion: forward/backward flow and "
                      "occlusion in pixels, x right, y down, in the aux part)."),
    click.option("--motion-step", default=1.0, show_default=True, type=float, callback=check_motion_step,
                 help="Time codes from a frame to the neighbours its motion AOV goes to (t - S and t + S); a "
                      "neighbour outside the stage's authored range is held: that side's flow is 0."),
    click.option("--denoise", is_flag=True,
                 help="Also write the beauty denoised by Intel Open Image Denoise (EXR part beauty_denoised; "
                      "needs pip install 'scenesem[denoise]')."),
)  # fmt: skip

#: The verification options of ``decode`` and ``run``.
decode_options = _stack(
    click.option("--cutoff", default=100.0, show_default=True, type=float, help="Neighbour distance cutoff in scene units."),
    click.option("--strict", is_flag=True, help="Also fail on ghost blocks."),
)  # fmt: skip


def tls_files(ca_file, cert, key):
    """--tls-ca-file, --tls-cert, --tls-key -> a TLSFiles, or None when none is given; half a set is a usage error."""
    if ca_file is None and cert is None and key is None:
        return None
    if ca_file is None or cert is None:
        raise click.UsageError("--tls-ca-file and --tls-cert go together (with --tls-key unless the key is in --tls-cert)")
    from semantics_cli.pipeline.cluster import TLSFiles

    return TLSFiles(Path(ca_file), Path(cert), Path(key) if key else None)


_PEM = click.Path(exists=True, dir_okay=False)

#: The TLS files of ``run``, named as ``dask scheduler`` and ``dask worker`` name them.
tls_options = _stack(
    click.option("--tls-ca-file", type=_PEM, default=None, help="PEM of the CA that signed the cluster's certificates."),
    click.option("--tls-cert", type=_PEM, default=None, help="This client's certificate (PEM)."),
    click.option("--tls-key", type=_PEM, default=None, help="This client's private key (PEM), unless it is in --tls-cert."),
)  # fmt: skip


def run_with_bar(job, label: str):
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
