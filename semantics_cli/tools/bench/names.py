"""The bench's section names in run and report order (what ``--section`` offers and ``BenchConfig`` runs by default).

Kept apart from the registry (:mod:`semantics_cli.tools.bench.sections`, which imports every section module, each
of which imports the bench's context and so its config): the config takes its default from here without importing
the sections. The registry checks, when it is imported, that it registers exactly these names in this order.
"""

from __future__ import annotations

__all__ = ["SECTIONS"]

#: Section names in run order (``BenchConfig.sections`` is a subset).
SECTIONS: tuple[str, ...] = ("encode", "coverage", "bits", "render", "denoise", "dome", "stages", "variance",
                             "storage", "decode", "scaling", "scale", "export", "motion", "textures", "manifold",
                             "sequence", "subdivision", "peers", "subdivision-peer")
