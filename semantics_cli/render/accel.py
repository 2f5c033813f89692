"""Choosing an accelerator backend: the own Embree binding, embreex's reference, or numpy's brute force.

Every backend exposes one class, ``Accelerator``, with the same methods
(``update(frame)``, ``intersect(origins, directions, tmax) -> HitBatch``,
``occluded(origins, directions, tmax) -> bool``, vectors as ``(3, n)``
structure-of-arrays; ``robust=False`` lets Embree use its fast traversal, the
exact numpy reference ignores it) and attributes (``frame``,
``surfaces``, ``static_builds``, ``dynamic_builds``, ``backend``).
``make_accelerator`` wraps either in :class:`~semantics_cli.render.cutout.CutoutAccelerator`,
so cut-out and coverage opacity applies to every query. Embree is imported softly: without ``embreex`` the package still imports
(``decode`` needs no renderer) and ``make_accelerator`` raises a RenderError
only when Embree is actually requested.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import accel_numpy
from semantics_cli.render.cutout import CutoutAccelerator
from semantics_cli.render.rays import HitBatch
from semantics_cli.render.surface import SurfaceTable

try:
    from semantics_cli.render import accel_embree
except ImportError as _exc:  # pragma: no cover - depends on the environment
    accel_embree = None
    _EMBREE_ERROR: str = str(_exc)
else:
    _EMBREE_ERROR = ""

#: True when embreex imported.
has_embree: bool = accel_embree is not None

#: ``embree``: the own Embree 4 binding (``render/embree/``, instances and curves) when numba imports, else the
#: embreex reference; ``embreex``: the reference (triangles only, instanced copies flattened); ``numpy``: brute force.
BACKENDS = ("embree", "embreex", "numpy")


class AcceleratorLike(Protocol):
    """The interface both ``Accelerator`` classes implement."""

    backend: str
    frame: FrameScene | None
    surfaces: SurfaceTable | None
    static_builds: int
    dynamic_builds: int
    #: a hint from the caller: the pixel-centre rays stay the same from frame to frame (a still camera)
    expect_still_rays: bool

    def update(self, frame: FrameScene) -> None: ...

    def intersect(
        self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float, robust: bool = True
    ) -> HitBatch: ...

    def occluded(
        self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray | float, robust: bool = True
    ) -> np.ndarray: ...


def make_accelerator(frame: FrameScene | None = None, backend: str = "embree") -> AcceleratorLike:
    """An accelerator of the named backend, built for ``frame`` if given.

    Parameters
    ----------
    frame : FrameScene, optional
    backend : {"embree", "embreex", "numpy"}
        ``embree``: the own binding (or, without numba or with ``SCENESEM_EMBREE=embreex``, the embreex
        reference, which then says why in its ``notes``); ``numpy`` is the slow float64 reference.

    Raises
    ------
    RenderError
        Unknown backend, or Embree requested but ``embreex`` is missing.
    """
    notes: list[str] = []
    if backend in ("embree", "embreex"):
        if accel_embree is None:
            raise RenderError(f"the embree backend needs embreex, which failed to import: {_EMBREE_ERROR}")
        cls = accel_embree.Accelerator
        if backend == "embree":
            from semantics_cli.render import embree

            wanted = embree.choice()
            problem = None if wanted == "embreex" else embree.binding_problem()
            if wanted == "binding" and problem is not None:
                raise RenderError(f"{embree.ENV}=binding but the Embree binding cannot be used: {problem}")
            if wanted != "embreex" and problem is None:
                from semantics_cli.render.embree.accelerator import Accelerator

                cls = Accelerator
            elif problem is not None:
                notes.append(embree.FALLBACK_NOTE if problem == "numba is not installed" else
                             f"the Embree binding cannot be used ({problem}): traced through embreex, "
                             "instanced copies flattened")
    elif backend == "numpy":
        cls = accel_numpy.Accelerator
    else:
        raise RenderError(f"unknown accelerator backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    # cut-outs and coverage (opacity) apply to every query, whichever backend traces (render/cutout.py)
    accel = CutoutAccelerator(cls(), cls)
    accel.notes.extend(notes)
    if frame is not None:
        accel.update(frame)
    return accel
