"""scenesem's renderer: a wavefront path tracer over Embree with numpy shading.

Modules (imports flow downwards):

* ``integrator`` - ``render_frame`` (frame orchestration), ``primary_hits``.
* ``parallel`` - ``RenderPool``, the worker pool (processes or threads).
* ``path`` - the per-tile kernel: the wavefront stages and the loop calling them;
  ``scatter`` - scattering per material kind and light sampling (NEE + MIS);
  ``caustics`` - light paths through glass to the camera, MIS with the camera paths (``caustic_kernels``);
  ``wavefront`` - the frame's tables and the structure-of-arrays path state.
* ``tiles`` - tiles, sample passes, per-stage timing; ``config`` - ``RenderConfig``.
* ``camera`` - primary rays; ``film`` - filters, accumulation, coverage ranks.
* ``bsdf``, ``lights`` - batched materials and UsdLux lights.
* ``sampling`` - counter-based samples (Owen-scrambled Sobol + hashing), warps.
* ``embree/`` - the own Embree 4 binding (ctypes + numba ray streams): instances, curves, and the
  static/moving parts both Embree accelerators share; ``accel_embree`` (the only ``embreex`` importer: the
  tested reference), ``accel_numpy`` (brute force), ``accel`` (backend choice).
* ``surface`` - per-frame triangle tables, hit interactions, ray offsets.
* ``rays`` - ``RayBatch`` / ``HitBatch`` structure-of-arrays queues; ``vec`` - (3, n) helpers.
* ``recentre`` - float32 re-centring of far-from-origin frames.
* ``testscenes`` - numpy-built frames.
"""

from semantics_cli.render.accel import BACKENDS, has_embree, make_accelerator
from semantics_cli.render.config import AOV_NAMES, RenderConfig
from semantics_cli.render.integrator import RenderResult, RenderStats, primary_hits, render_frame
from semantics_cli.render.parallel import RenderPool
from semantics_cli.render.rays import HitBatch, RayBatch
from semantics_cli.render.tiles import plan_tiles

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
