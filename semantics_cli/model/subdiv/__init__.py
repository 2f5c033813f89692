"""Subdivision surfaces to the limit, numpy only: Catmull–Clark and Loop with creases, corners and holes.

Pure geometry (no USD): :mod:`semantics_cli.usd.subdivision` reads a mesh's
tags and calls this package. The pieces, bottom up:

* :mod:`~semantics_cli.model.subdiv.sparse` — stencils (CSR sparse matrices);
* :mod:`~semantics_cli.model.subdiv.topology` — one level's edges, fans, sharpness;
* :mod:`~semantics_cli.model.subdiv.refine` — one level of Catmull–Clark or Loop;
* :mod:`~semantics_cli.model.subdiv.limit` — limit positions and normals;
* :mod:`~semantics_cli.model.subdiv.facevarying` — face-varying channels;
* :mod:`~semantics_cli.model.subdiv.surface` — a mesh's cage and tags analysed
  once (:class:`SubdivisionSurface`) and refined per level (:class:`Refinement`);
* :mod:`~semantics_cli.model.subdiv.levels` — which level a prim needs in a frame.
"""

from typing import TYPE_CHECKING

__all__ = ["Refinement", "SubdivTags", "SubdivisionSurface"]

if TYPE_CHECKING:
    from semantics_cli.model.subdiv.surface import Refinement, SubdivisionSurface, SubdivTags


def __getattr__(name: str):
    """The refinement classes, imported on first use (``levels`` alone, as every stage needs, stays light)."""
    if name in __all__:
        from semantics_cli.model.subdiv import surface

        return getattr(surface, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
