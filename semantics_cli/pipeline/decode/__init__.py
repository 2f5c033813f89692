"""``scenesem decode``: read renders back, verify their masks, write per-frame semantics.

Per frame: read the object pixels of the render, check them against the
encoding, compute the frame's semantics (:mod:`semantics_cli.pipeline.semantics`) and
write them as JSON (atomically); at the end write a JSON Lines index of the whole
sequence. A frame that cannot be decoded (missing, truncated or foreign file, a
render made for another encoding or resolution, a mask format too narrow for the
encoding's bits) is recorded with one line and the run goes on.

Modules, in the order a frame passes them:

* :mod:`~semantics_cli.pipeline.decode.read`: image input (mask / id / Z AOVs,
  previews, PNG / TIFF, Cryptomatte);
* :mod:`~semantics_cli.pipeline.decode.codes`: storage limits, exact codes from
  samples, codes to objects;
* :mod:`~semantics_cli.pipeline.decode.header`: the render belongs to this encoding;
* :mod:`~semantics_cli.pipeline.decode.attribute`: the object of every pixel;
* :mod:`~semantics_cli.pipeline.decode.pairs`: (block, object) pair reductions;
* :mod:`~semantics_cli.pipeline.decode.verify`: the pair table and the verdict;
* :mod:`~semantics_cli.pipeline.decode.report`: per-frame outcomes and the run's report;
* :mod:`~semantics_cli.pipeline.decode.sequence`: options and the driver;
* :mod:`~semantics_cli.pipeline.decode.files`: the semantics JSON (plain or gzip) and the index's name.

The semantics a frame's JSON holds are :mod:`semantics_cli.pipeline.semantics`.
"""

from semantics_cli.pipeline.decode.codes import codes_from_samples
from semantics_cli.pipeline.decode.files import read_semantics, write_semantics
from semantics_cli.pipeline.decode.read import read_mask
from semantics_cli.pipeline.decode.sequence import DecodeConfig, decode_frame_files, decode_sequence

__all__ = ["DecodeConfig", "codes_from_samples", "decode_frame_files", "decode_sequence", "read_mask",
           "read_semantics", "write_semantics"]
