"""The shading network the renderer evaluates per hit, and the images it samples, as plain data.

``semantics_cli.usd`` reads a material's network (``UsdUVTexture``,
``UsdPrimvarReader_*``, ``UsdTransform2d``, MaterialX image / place2d nodes)
into these records; ``semantics_cli.io.textures`` reads the images they name
into :class:`MipPyramid` s; ``semantics_cli.render.textures`` samples them at
the hits. Nothing here imports pxr, OpenImageIO or the renderer.

Conventions
-----------
* Texture coordinates ``st``: (0, 0) is the **lower-left** corner of the
  image, (1, 1) the upper right; image rows are stored top row first (as
  files and OpenImageIO keep them), so a lookup reads row ``(1 - t) * height``.
* A node's output is RGBA: single-channel images give ``r = g = b``, images
  without alpha give ``a = 1``. An input takes the components ``channels``
  of it (``rgb`` = (0, 1, 2), ``r`` = (0,), ``a`` = (3,), a float2 = (0, 1)).
* ``result = texel * scale + bias`` after the colour decoding (sRGB to linear
  happens when the image is read, see ``semantics_cli.io.textures``).
* Transforms are 2x3 affine matrices acting on ``(s, t, 1)`` column vectors
  (``UsdTransform2d``: scale, then rotate counter-clockwise, then translate;
  MaterialX ``place2d`` composes into the same form).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

#: Wrap modes a lookup applies outside [0, 1] (``useMetadata`` is resolved against the image's metadata).
WRAP_MODES = ("black", "clamp", "repeat", "mirror", "useMetadata")
#: What ``useMetadata`` becomes when the image has no wrap metadata (glTF's and Blender's default).
WRAP_WITHOUT_METADATA = "repeat"
#: ``sourceColorSpace`` tokens: ``auto`` decodes 8-bit colour images as sRGB, everything else as raw.
COLOR_SPACES = ("raw", "sRGB", "auto")
#: The Material fields a connection may drive, and how many components each takes.
INPUT_SIZES = {
    "diffuse_color": 3,
    "emissive_color": 3,
    "specular_color": 3,
    "metallic": 1,
    "roughness": 1,
    "clearcoat": 1,
    "clearcoat_roughness": 1,
    "opacity": 1,
    "ior": 1,
    "normal": 3,
}

IDENTITY_2D = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))


def transform2d(scale=(1.0, 1.0), rotation: float = 0.0, translation=(0.0, 0.0)) -> tuple:
    """``UsdTransform2d`` as a 2x3 matrix: ``in * scale``, rotated ``rotation`` degrees counter-clockwise, ``+ translation``."""
    c, s = math.cos(math.radians(rotation)), math.sin(math.radians(rotation))
    sx, sy = float(scale[0]), float(scale[1])
    return ((c * sx, -s * sy, float(translation[0])), (s * sx, c * sy, float(translation[1])))


def compose2d(outer: tuple, inner: tuple) -> tuple:
    """The 2x3 matrix of ``outer(inner(st))``."""
    a = np.vstack([np.asarray(outer, dtype=np.float64), [0.0, 0.0, 1.0]])
    b = np.vstack([np.asarray(inner, dtype=np.float64), [0.0, 0.0, 1.0]])
    m = a @ b
    return tuple(tuple(float(x) for x in row) for row in m[:2])


@dataclass(frozen=True)
class ImageRef:
    """An image file as USD resolved it.

    Attributes
    ----------
    key : str
        What ``semantics_cli.io.textures`` reads: a file path, or ``package.usdz[member]``
        for a file inside a USDZ package; ``""`` when the asset did not resolve.
    authored : str
        The asset path as authored (named in warnings).
    tiles : tuple of (int, str)
        For a ``<UDIM>`` path: ``(tile, key)`` per tile found (tile 1001 covers st in [0, 1)^2,
        1002 [1, 2) x [0, 1), 1011 [0, 1) x [1, 2), ...); empty otherwise.
    """

    key: str
    authored: str
    tiles: tuple[tuple[int, str], ...] = ()

    @property
    def is_udim(self) -> bool:
        return bool(self.tiles)

    @property
    def keys(self) -> tuple[str, ...]:
        """Every file this reference reads (the tiles of a UDIM set, else the one file)."""
        return tuple(k for _, k in self.tiles) if self.tiles else ((self.key,) if self.key else ())


@dataclass(frozen=True)
class PrimvarNode:
    """A primvar read at the hit (``UsdPrimvarReader_float/2/3/4``, MaterialX ``texcoord`` / ``geompropvalue``).

    Attributes
    ----------
    name : str
        Primvar name without ``primvars:`` (``st``, ``st0``, ``UVMap``, ``displayColor``, ...).
    fallback : tuple of 4 float
        Used where the hit's object does not author the primvar.
    """

    name: str
    fallback: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ConstantNode:
    """A value that is the same at every hit, where a per-hit input needs one (MaterialX's constant opacity)."""

    value: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TextureNode:
    """An image lookup (``UsdUVTexture``, MaterialX ``image`` / ``tiledimage``).

    Attributes
    ----------
    image : ImageRef
    st : PrimvarNode or None
        Where the texture coordinates come from (None: the constant ``st_value``).
    st_value : tuple of 2 float
        Texture coordinates when ``st`` is None (UsdUVTexture's default is (0, 0)).
    transform : 2x3 tuple
        Applied to st before the lookup (see :func:`transform2d`).
    wrap_s, wrap_t : str
        One of :data:`WRAP_MODES`.
    color_space : str
        One of :data:`COLOR_SPACES`.
    scale, bias : tuple of 4 float
        ``texel * scale + bias``.
    fallback : tuple of 4 float
        The output where the image cannot be read (a warning names the file).
    """

    image: ImageRef
    st: PrimvarNode | None = None
    st_value: tuple[float, float] = (0.0, 0.0)
    transform: tuple = IDENTITY_2D
    wrap_s: str = "useMetadata"
    wrap_t: str = "useMetadata"
    color_space: str = "auto"
    scale: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    bias: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    fallback: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Connection:
    """A material input evaluated per hit.

    Attributes
    ----------
    input : str
        The Material field it drives (a key of :data:`INPUT_SIZES`).
    node : TextureNode or PrimvarNode
    channels : tuple of int
        Components of the node's RGBA output the input takes (a single one is broadcast to a colour).
    factor : tuple of float
        Multiplied component-wise into the value (MaterialX ``base * base_color``; 1 otherwise).
    """

    input: str
    node: TextureNode | PrimvarNode | ConstantNode
    channels: tuple[int, ...] = (0, 1, 2)
    factor: tuple[float, ...] = (1.0, 1.0, 1.0)


# ------------------------------------------------------------------ primvars
@dataclass(frozen=True)
class Primvar:
    """One named primvar of a frame, per triangle corner.

    Storage is per source prim (a prototype's table is shared by all its
    instances): ``values`` holds every source's value table one after the
    other; ``corners[i, c]`` is the row of triangle ``i``'s corner ``c``
    (-1: the triangle's object does not author this primvar). Interpolation is
    resolved when the primvar is read: constant, uniform, vertex, varying and
    faceVarying primvars, indexed or not, all become corner rows.

    Attributes
    ----------
    values : (m, d) float32
        d = 1 (float), 2 (texCoord2f), 3 (color3f, float3) or 4.
    corners : (t, 3) int32
        Aligned with ``FrameScene.triangles`` (and their winding: a flipped triangle's corners are flipped too).
    """

    values: np.ndarray
    corners: np.ndarray

    @property
    def size(self) -> int:
        return int(self.values.shape[1])


# ------------------------------------------------------------------ images
@dataclass(frozen=True)
class MipPyramid:
    """An image and its mip levels, decoded to linear values, as one flat texel table.

    Attributes
    ----------
    texels : (n, c) uint16 or float32
        Every level's texels, level after level, each row-major, top row first; a texel's value is
        ``texels * unit`` (uint16 for integer images: linear values in [0, 1] to 1/65535).
    widths, heights : (L,) int64
        Size of each level (level 0 is the finest kept).
    offsets : (L,) int64
        First row of each level in ``texels``.
    first_level : int
        The level of the full-size image that level 0 is (> 0 when the texture cache had to drop
        the finest levels to stay inside its bound).
    wrap : tuple of (str, str) or None
        The file's own wrap modes (``useMetadata``), None when it has none.
    """

    texels: np.ndarray
    widths: np.ndarray
    heights: np.ndarray
    offsets: np.ndarray
    first_level: int = 0
    wrap: tuple[str, str] | None = None
    unit: float = 1.0

    @property
    def channels(self) -> int:
        return int(self.texels.shape[1])

    @property
    def levels(self) -> int:
        return int(self.widths.shape[0])

    @property
    def nbytes(self) -> int:
        return int(self.texels.nbytes)

    @property
    def full_size(self) -> tuple[int, int]:
        """(width, height) of the full-size image (level 0 scaled back by ``first_level``)."""
        return int(self.widths[0]) << self.first_level, int(self.heights[0]) << self.first_level


@dataclass(frozen=True)
class ImageRequest:
    """One image a frame samples: the file and how its colour channels are decoded."""

    key: str
    color_space: str = "auto"


class ImageSource(Protocol):
    """What the renderer asks for a frame's images (``semantics_cli.io.textures.ProcessTextures``).

    ``acquire`` returns one pyramid per request (None: unreadable) and warning
    lines naming the files it could not read or had to reduce; it may keep
    them in a bounded per-process cache. Implementations are picklable (worker
    processes get their own cache).
    """

    def acquire(self, requests: tuple[ImageRequest, ...]) -> tuple[list[MipPyramid | None], list[str]]: ...
