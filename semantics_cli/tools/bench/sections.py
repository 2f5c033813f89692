"""The registry of bench sections: name -> (title, function), in run and report order.

A section is a module with ``TITLE`` (its report heading) and
``run(ctx, sec)``, which measures into ``sec``
(:class:`~semantics_cli.tools.bench.report.SectionResult`: tables, notes,
plot) and records numbers with ``ctx.record``; an exception marks the section
failed and the run goes on. Adding a section is that module plus one line in
:data:`REGISTRY` and its name in :data:`~semantics_cli.tools.bench.names.SECTIONS` (the ``--section``
choices of ``scenesem bench``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from semantics_cli.tools.bench import (
    bits,
    blender_subdiv,
    coverage,
    decode,
    denoise,
    dome,
    encode,
    export,
    manifold,
    motion,
    peers,
    render,
    scale,
    scaling,
    sequence,
    stages,
    storage,
    subdivision,
    textures,
    variance,
)
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.names import SECTIONS  # re-exported
from semantics_cli.tools.bench.report import SectionResult


class Section(NamedTuple):
    """One registered section: its report title and the function that measures it."""

    title: str
    run: Callable[[Context, SectionResult], None]


REGISTRY: dict[str, Section] = {
    "encode": Section(encode.TITLE, encode.run),
    "coverage": Section(coverage.TITLE, coverage.run),
    "bits": Section(bits.TITLE, bits.run),
    "render": Section(render.TITLE, render.run),
    "denoise": Section(denoise.TITLE, denoise.run),
    "dome": Section(dome.TITLE, dome.run),
    "stages": Section(stages.TITLE, stages.run),
    "variance": Section(variance.TITLE, variance.run),
    "storage": Section(storage.TITLE, storage.run),
    "decode": Section(decode.TITLE, decode.run),
    "scaling": Section(scaling.TITLE, scaling.run),
    "scale": Section(scale.TITLE, scale.run),
    "export": Section(export.TITLE, export.run),
    "motion": Section(motion.TITLE, motion.run),
    "textures": Section(textures.TITLE, textures.run),
    "manifold": Section(manifold.TITLE, manifold.run),
    "sequence": Section(sequence.TITLE, sequence.run),
    "subdivision": Section(subdivision.TITLE, subdivision.run),
    "peers": Section(peers.TITLE, peers.run),
    "subdivision-peer": Section(blender_subdiv.TITLE, blender_subdiv.run),
}

if tuple(REGISTRY) != SECTIONS:  # the names the config and the CLI offer (bench.names) are the registry's
    raise RuntimeError(f"bench sections registered {tuple(REGISTRY)} differ from tools.bench.names {SECTIONS}")
