"""scenesem's file input/output: the one atomic writer and every image format (the only OpenImageIO user).

Modules (imports flow downwards):

* ``atomic`` - :func:`~semantics_cli.io.atomic.atomic_output`, the one way any output reaches disk
  (temp name beside the target, ``os.replace``), and the cleanup of temps left by killed writers.
* ``imagefile`` - what every image needs from OpenImageIO: open for reading with stored values,
  one-line errors, the corrupt-input guard, ``write_subimages`` (through ``atomic``).
* ``exr_chunks`` - scenesem's own scanline EXR writer (zip, zips, none): OpenImageIO's header, chunks
  deflated by libdeflate, the unchanged chunks of the previous write reused.
* ``exr`` - the EXR part model, multi-part read/write, exact UINT storage.
* ``images`` - the PNG writer and the any-format (PNG, TIFF, single-part EXR) reader.
* ``cryptomatte`` - Cryptomatte maths in pure numpy: name hashes, float IDs, manifests, mattes.
* ``cryptomatte_layers`` - Cryptomatte layers in EXR: channel names, header attributes, reading.
"""
