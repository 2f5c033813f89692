"""How a bundled example scene reaches disk: its destination checked, its stage exported atomically.

Shared by :mod:`semantics_cli.usd.example` (the table and its orbiting-camera
variant) and :mod:`semantics_cli.usd.example_dome`: ``.usda`` writes text,
``.usdc`` and ``.usd`` crate; the folder must exist; the stage is composed in
memory and exported through :func:`semantics_cli.io.atomic.atomic_output`, so a
reader never sees a half-written file and a failure leaves nothing behind.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pxr import Tf, Usd

from semantics_cli.errors import SceneError
from semantics_cli.io.atomic import atomic_output

#: Suffixes an example can be written as.
WRITABLE_SUFFIXES = (".usda", ".usdc", ".usd")


def check_destination(path: str | Path) -> Path:
    """``path`` as a Path, or a one-line SceneError: a suffix USD cannot write, or a folder that does not exist."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in WRITABLE_SUFFIXES:
        raise SceneError(f"{path}: cannot write an example scene as {suffix or 'no suffix'!r}; "
                         f"use one of {', '.join(WRITABLE_SUFFIXES)}")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise SceneError(f"{path}: folder {folder} does not exist")
    return path


def write_example(path: str | Path, name: str, compose: Callable[[Usd.Stage], None]) -> None:
    """Compose an in-memory stage called ``name`` with ``compose`` and export it to ``path``, atomically.

    Raises
    ------
    SceneError
        The destination is refused (:func:`check_destination`) or USD cannot write the scene.
    """
    path = check_destination(path)
    stage = Usd.Stage.CreateInMemory(f"{name}{path.suffix.lower()}")
    compose(stage)
    with atomic_output(path, error=SceneError, create_parents=False) as tmp:
        try:
            exported = stage.GetRootLayer().Export(str(tmp))
        except Tf.ErrorException as err:
            raise SceneError(f"{path}: USD could not write the scene: {str(err).splitlines()[-1]}") from err
        if not exported:
            raise SceneError(f"{path}: USD could not write the scene")
