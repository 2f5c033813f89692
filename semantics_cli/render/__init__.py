"""scenesem's renderer: a wavefront path tracer over Embree with numpy shading.

Modules (imports flow downwards):

* ``rays`` - ``RayBatch`` / ``HitBatch`` structure-of-arrays queues.
* ``surface`` - per-frame triangle tables, hit interactions, ray offsets.
* ``accel_embree`` (the only ``embreex`` importer), ``accel_numpy`` (reference),
  ``accel`` (backend choice).
* ``sampling`` - counter-based samples (Owen-scrambled Sobol + hashing), warps.
* ``bsdf``, ``lights`` - batched materials and UsdLux lights.
* ``camera`` - primary rays; ``film`` - filters, accumulation, coverage ranks.
* ``integrator`` - ``render_frame``, ``primary_hits``; ``parallel`` - worker pools.
* ``bench`` - ``run_render_bench``; ``testscenes`` - numpy-built frames.
"""

from semantics_cli.render.accel import BACKENDS, has_embree, make_accelerator
from semantics_cli.render.integrator import (
    AOV_NAMES,
    RenderConfig,
    RenderResult,
    RenderStats,
    plan_tiles,
    primary_hits,
    render_frame,
)
from semantics_cli.render.parallel import RenderPool
from semantics_cli.render.rays import HitBatch, RayBatch

__all__ = [
    "AOV_NAMES",
    "BACKENDS",
    "HitBatch",
    "RayBatch",
    "RenderConfig",
    "RenderPool",
    "RenderResult",
    "RenderStats",
    "has_embree",
    "make_accelerator",
    "plan_tiles",
    "primary_hits",
    "render_frame",
]
