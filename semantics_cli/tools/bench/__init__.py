"""``scenesem bench``: the speed/accuracy trades, measured in one run.

Every section measures one trade on the bundled scene (or any scene) and
prints its baseline, measured in the same run, side by side:

``encode``   per coverage method: encode ms/frame at N = 8 and 16, the whole
             run including stage open, the layer's size (.usda and .usdc);
             baseline ``bbox`` and the targets of issue 2.
``coverage`` ``bbox``, ``edges``, ``exact``, ``visible`` at 1 and 4 rays per
             pixel: time per frame and the precision/recall of every object's
             block set against ``visible`` at 16 sub-pixel rays (the baseline).
``bits``     N x layout: block size, ghost ratio of the r, g, b decode against
             the exact sets (the baseline), bytes per prim per frame, encode
             and decode time.
``render``   raw Embree ceiling vs the mask+id pass vs path tracing, peers'
             numbers measured earlier on this machine, and render time against
             RMSE to a converged reference over samples per pixel and maximum depth.
``storage``  the largest N each mask storage round-trips exactly, by writing
             and reading real files (baseline: the UINT mask part).
``decode``   decode time of one frame split into read, verification and
             JSON write (baseline: reading the EXR alone).
``scaling``  ``scenesem run`` on 1 vs 2 workers and the per-task overhead
             (baseline: the same frame rendered and decoded alone).
``subdivision`` the bench scene's frame read with automatic subdivision vs the cage
             (a scene without subdivision meshes reads at the same speed), and the
             subdivision example's refinement time per frame, levels and triangles
             (automatic, fixed levels 1..5, cage).
``peers``    optional (``peers=True``): Mitsuba 3 on the same frame at the same
             spp when ``mitsuba`` is importable (the frame exported to PLY,
             materials and lights mapped, a Lambert units check), and Blender
             Cycles when a Python with ``bpy`` is found (``SCENESEM_BPY_PYTHON``;
             the frame built through bpy's data API, rendered in a child process).

A section that fails records its error and the run goes on. Results go to
``report.md``, ``results.json``, ``results.csv`` (long format: section,
variant, metric, value, unit) and one PNG per trade with its Pareto front
(when matplotlib is importable).

Modules (imports flow downwards; this file only documents the package):

* ``run`` - :func:`~.run.run_bench`, the driver, and :func:`~.run.machine_info`.
* ``output`` - report.md, results.json, results.csv; ``plots`` - the PNGs (matplotlib).
* ``config`` - :class:`~.config.BenchConfig` and the :class:`~.config.Plan` it resolves to.
* ``sections`` - the registry: name -> (title, function); ``SECTIONS``.
* one module per section: ``encode``, ``coverage``, ``bits``, ``render`` (with
  ``throughput``: ``run_render_bench``), ``storage``, ``decode``, ``scaling``,
  ``peers`` (with ``mitsuba_export``, the Mitsuba 3 exporter, and ``cycles_export``,
  the Blender Cycles one); ``subdivision``; ``blender_subdiv`` (the ``subdivision-peer``
  section: Blender's OpenSubdiv limit meshes in a child process with ``bpy``).
* ``context`` - :class:`~.context.Context`, the state every section shares.
* ``report`` - the report model (results, tables, section results), cell
  formatting and the Pareto mask.
"""
