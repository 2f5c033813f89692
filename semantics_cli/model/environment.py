"""A dome light's environment image as the renderer receives it: linear RGB on a latitude-longitude grid.

``io.environment`` reads the file (OpenImageIO lives there), ``usd`` attaches
the image to the dome's :class:`~semantics_cli.model.scene.Light` and
``render.environment`` samples it. The grid is OpenEXR's latitude-longitude
map, which UsdLux's DomeLight adopts: pixel row 0 is the top of the image
(latitude +pi/2, the dome's +Y pole), column 0's left edge is longitude +pi and
the right edge of the last column -pi; in the dome's own frame latitude 0,
longitude 0 is +Z and longitude +pi/2 is +X (so +Z is the middle of the image
and +X a quarter of its width from the left).

One image is shared by every frame and worker of a process (the reader caches
it); derived data the renderer builds from it (its sampling tables) is cached
on the object (:attr:`EnvironmentImage.derived`) and never pickled. Worker
pools send the pixels once per worker and then only a stub
(:meth:`EnvironmentImage.stub`) that names them by :attr:`~EnvironmentImage.key`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(eq=False)
class EnvironmentImage:
    """Linear RGB radiance multipliers of a latitude-longitude environment.

    Attributes
    ----------
    key : str
        Identity of the pixels (the file's resolved path, size and modification time): two
        images with one key hold the same pixels.
    path : str
        The file read (for messages).
    pixels : (h, w, 3) float32 or None
        Row 0 is the top row (latitude +pi/2); None in a :meth:`stub`.
    layout : str
        The file's own word on its layout (an EXR's ``envmap``: ``"latlong"`` or ``"cube"``), '' when it says none.
    repaired : int
        Texels that were negative or not finite in the file, read as 0.
    derived : dict
        What the renderer computed from the pixels (sampling tables), by name; not pickled.
    """

    key: str
    path: str
    pixels: np.ndarray | None = field(repr=False)
    layout: str = ""
    repaired: int = 0
    derived: dict = field(default_factory=dict, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        """(h, w) of the pixels (0, 0 for a stub)."""
        return (0, 0) if self.pixels is None else (int(self.pixels.shape[0]), int(self.pixels.shape[1]))

    def stub(self) -> EnvironmentImage:
        """The same image without its pixels (what a worker pool sends once the worker has them)."""
        return EnvironmentImage(self.key, self.path, None, self.layout, self.repaired)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["derived"] = {}
        return state
