"""What every image file scenesem reads or writes needs from OpenImageIO.

Owns: opening a file for reading with stored values kept (alpha is never
(un)premultiplied), OpenImageIO's pending errors as one line, the guard that
turns what a corrupt file makes OpenImageIO raise into one-line
:class:`~semantics_cli.errors.ImageError` errors, and :func:`write_subimages`, the
one path by which an image (one PNG, or every part of a multi-part EXR) reaches
disk: through :func:`semantics_cli.io.atomic.atomic_output`, so a reader never
sees a half-written file and a failure leaves neither a partial nor a temporary
file behind.

The format modules build on it: :mod:`semantics_cli.io.exr` (EXR parts),
:mod:`semantics_cli.io.images` (PNG writer, any-format reader) and
:mod:`semantics_cli.io.cryptomatte_layers`.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from semantics_cli.errors import ImageError
from semantics_cli.io.atomic import atomic_output

UNASSOCIATED_ALPHA = "oiio:UnassociatedAlpha"  # keep RGB as stored, never (un)premultiply


def set_threads(threads: int) -> int:
    """Threads OpenImageIO (and OpenEXR's codecs) may use in this process (0 = one per core); returns the old count.

    A worker process that is one of several sharing the cores (``scenesem run``'s
    single-threaded Dask workers) sets 1, so compressing and decompressing EXR
    chunks does not oversubscribe the cores the other workers are using.
    """
    before = oiio.get_int_attribute("threads")
    oiio.attribute("threads", int(threads))
    oiio.attribute("exr_threads", int(threads))
    return before


def _one_line(message: str) -> str:
    return " ".join(message.split()) or "unknown OpenImageIO error"


def oiio_error(obj: object | None = None) -> str:
    """Pending OpenImageIO error of ``obj`` (or the global one) as one line."""
    message = ""
    try:
        if obj is not None and getattr(obj, "has_error", False):
            message = obj.geterror()
        if not message:
            message = oiio.geterror()
    except UnicodeDecodeError:  # a corrupt file can put undecodable bytes into the message
        message = "OpenImageIO reported an error with undecodable text (corrupt file?)"
    return _one_line(message)


def foreign_input_errors(fn):
    """Readers: turn what a corrupt file makes OpenImageIO raise into one-line ImageErrors."""

    @functools.wraps(fn)
    def wrapper(path, *args, **kwargs):
        try:
            return fn(path, *args, **kwargs)
        except ImageError:
            raise
        except (UnicodeDecodeError, ValueError, RuntimeError, OverflowError, TypeError, IndexError, KeyError) as exc:
            raise ImageError(f"{path}: unreadable or corrupt image ({type(exc).__name__})") from exc

    return wrapper


def open_input(path: str | os.PathLike[str]) -> tuple[Path, oiio.ImageInput]:
    """Open any image, keeping stored values as they are (no alpha association)."""
    path = Path(path)
    if not path.exists():
        raise ImageError(f"{path}: no such file")
    if not path.is_file():
        raise ImageError(f"{path}: not a file")
    config = oiio.ImageSpec()
    config.attribute(UNASSOCIATED_ALPHA, 1)
    image_input = oiio.ImageInput.open(str(path), config)
    if image_input is None:
        raise ImageError(f"{path}: cannot read image ({oiio_error()})")
    return path, image_input


def write_subimages(
    path: Path,
    specs: Sequence[oiio.ImageSpec],
    pixels: Sequence[np.ndarray],
    part_names: Sequence[str] | None = None,
) -> None:
    """Write one image, or the parts of a multi-part file, atomically to ``path``.

    Parameters
    ----------
    path : Path
        Destination; its folder must exist (a missing folder is an error, not
        created). OpenImageIO picks the format from the suffix, which the
        temporary name keeps.
    specs : sequence of ImageSpec, length p
        One per subimage (EXR part), in file order.
    pixels : sequence of ndarray, length p
        The pixels of each subimage, in the spec's type.
    part_names : sequence of str or None
        Part names, quoted in the message of a failure while writing that part.

    Raises
    ------
    ImageError
        ``cannot write <path>: <reason>``; nothing is left behind.
    """
    with atomic_output(path, error=ImageError, create_parents=False) as tmp:
        temp = str(tmp)
        # Claim the temporary name first (exclusively): an unwritable folder then fails
        # here with the OS's reason rather than with OpenImageIO's longer message.
        open(temp, "xb").close()
        image_output = oiio.ImageOutput.create(temp)
        if image_output is None:
            raise ImageError(f"cannot write {path}: {oiio_error()}")
        try:
            ok = image_output.open(temp, list(specs)) if len(specs) > 1 else image_output.open(temp, specs[0])
            if not ok:
                raise ImageError(f"cannot write {path}: {oiio_error(image_output)}")
            for index, (spec, values) in enumerate(zip(specs, pixels, strict=True)):  # loop over parts
                where = f"part {part_names[index]!r}: " if part_names is not None else ""
                if index > 0 and not image_output.open(temp, spec, "AppendSubimage"):
                    raise ImageError(f"cannot write {path}: {where}{oiio_error(image_output)}")
                if not image_output.write_image(values):
                    raise ImageError(f"cannot write {path}: {where}{oiio_error(image_output)}")
        finally:
            closed = image_output.close()
        if not closed or image_output.has_error:
            raise ImageError(f"cannot write {path}: {oiio_error(image_output)}")
