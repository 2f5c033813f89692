"""scenesem's own Embree 4 binding: instances, curves and compiled ray streams over embreex's ``libembree4``.

* ``library`` - the C API through ctypes: the library, the device (and what :func:`library.probe`
  found out about it: instance levels, native packet widths), scenes and geometries;
* ``kernels`` - the ray streams: numba loops calling ``rtcIntersect1`` / ``rtcOccluded1`` (and packets);
* ``sources`` - what a part is made of (soup triangles, instance sets, curves) and the static / moving split;
* ``engine`` - what both Embree accelerators share (static, moving and whole-frame parts, kept static hits);
* ``accelerator`` - the binding's :class:`~semantics_cli.render.embree.accelerator.Accelerator`;
* ``curves`` - UsdGeom.BasisCurves as Embree curve geometries.

The binding needs numba (``pip install 'scenesem[jit]'``); without it scenesem
traces through embreex's triangle meshes (``render/accel_embree.py``, the tested
reference) with instanced copies flattened, and says so once
(:data:`FALLBACK_NOTE`). ``SCENESEM_EMBREE=embreex`` forces the reference.
"""

from __future__ import annotations

import os

from semantics_cli.errors import RenderError

#: Environment variable: ``auto`` (default: the binding when numba imports), ``binding`` (required) or ``embreex``.
ENV = "SCENESEM_EMBREE"
CHOICES = ("auto", "binding", "embreex")

#: Said once when the binding cannot be used.
FALLBACK_NOTE = ("numba is not installed: Embree traced through embreex's triangle meshes, instanced copies "
                 "flattened into one soup and curves as their tessellation (pip install 'scenesem[jit]' for the "
                 "own binding)")


def choice() -> str:
    """The binding choice of :data:`ENV`."""
    value = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if value not in CHOICES:
        raise RenderError(f"{ENV}={value!r}: expected one of {', '.join(CHOICES)}")
    return value


def binding_problem() -> str | None:
    """Why the binding cannot trace here (None: it can)."""
    from semantics_cli.render.embree import kernels

    if not kernels.AVAILABLE:
        return "numba is not installed"
    try:
        from semantics_cli.render.embree import library

        library.library()
    except RenderError as exc:
        return str(exc)
    return None
