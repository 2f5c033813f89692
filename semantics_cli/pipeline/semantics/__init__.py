"""The semantics of one decoded frame: what is where, how it is placed, what is near it.

* :mod:`~semantics_cli.pipeline.semantics.model`: the JSON document model
  (:data:`~semantics_cli.pipeline.semantics.model.SCHEMA_VERSION`, the object,
  block-pair and verification records, deterministic serialisation);
* :mod:`~semantics_cli.pipeline.semantics.geometry`: transform decomposition,
  block-centre rays and distances, neighbour search;
* :mod:`~semantics_cli.pipeline.semantics.raster`: pixel boxes and the scanline
  rasteriser behind ``unoccluded_pixels``.

:mod:`semantics_cli.pipeline.decode` fills the model; files are written through
:mod:`semantics_cli.io.atomic`.
"""
