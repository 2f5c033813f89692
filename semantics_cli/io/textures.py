"""Texture images: read with OpenImageIO, decoded to linear, mip-mapped, kept in a bounded per-process cache.

Owns turning an image file into a :class:`~semantics_cli.model.textures.MipPyramid`
and keeping them. What a lookup does with it is in ``semantics_cli.render.textures``.

Reading
-------
* Keys (a file path, or ``package.usdz[member]``) and formats are
  :mod:`semantics_cli.io.source_images`' (the reader dome environments use too):
  every format OpenImageIO reads, stored values kept (alpha is never
  (un)premultiplied).
* Colour decoding (``sourceColorSpace``): ``sRGB`` decodes the colour
  channels (never alpha) with the sRGB transfer function; ``raw`` keeps the
  values; ``auto`` decodes 8-bit images with 3 or 4 channels as sRGB and
  keeps everything else (Hydra's rule). Decoding happens once, at load.
* Channels a lookup reads the same without are not kept (:func:`fewest_channels`):
  an alpha of 1 everywhere, and two of three equal colour channels (a grey map
  saved as RGB is held as grey, a third of the bytes). The cache's budget is
  planned from the headers' channel counts (an upper bound of what it holds).
* Mip levels are 2x2 box averages of the linear values (an odd row or column
  is repeated first), down to 1x1. Integer images are stored as uint16 of the
  linear value in [0, 1] (steps of 1/65535: an 8-bit sRGB texel's darkest
  step is 20 of them), float images as float32.
* ``wrapmodes`` metadata (``black``, ``clamp``, ``periodic``, ``mirror``) is kept
  for ``useMetadata``.

The cache
---------
:class:`TextureCache` holds at most ``budget`` bytes of texels per process
(default :data:`DEFAULT_BUDGET_MB` MiB, ``SCENESEM_TEXTURE_CACHE_MB``
overrides it), least recently used images evicted first. An image is read
once per process while it stays in the cache. When the images one frame
samples do not fit in the budget together, the finest mip levels of the
largest are dropped until they do (a lookup then reads the finest level kept,
which blurs close-ups of those textures), and a warning names them: a scene
with 2 GiB of textures needs at most the budget per render process, never the
2 GiB (plus, while one image is read, that image's full float32 size).
:class:`ProcessTextures` is the picklable handle a frame carries
(``FrameScene.images``): it forwards to the cache of the process it is used in,
so every render worker keeps its own.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from semantics_cli.io.source_images import SourceInfo, probe, read_info, read_source, srgb_to_linear
from semantics_cli.model.memory import format_size
from semantics_cli.model.textures import ImageRequest, MipPyramid
from semantics_cli.model.warning_lines import several

#: Per-process texel budget in MiB when ``SCENESEM_TEXTURE_CACHE_MB`` is not set.
DEFAULT_BUDGET_MB = 1024
ENV_BUDGET = "SCENESEM_TEXTURE_CACHE_MB"
__all__ = ["DEFAULT_BUDGET_MB", "ENV_BUDGET", "ImageInfo", "ProcessTextures", "TextureCache", "cache_footprint",
           "decodes_srgb", "default_budget", "fewest_channels", "level_count", "probe", "process_cache",
           "pyramid_bytes", "read_info", "read_pyramid", "srgb_to_linear"]


def default_budget() -> int:
    """The per-process texel budget in bytes (``SCENESEM_TEXTURE_CACHE_MB`` or :data:`DEFAULT_BUDGET_MB`)."""
    raw = os.environ.get(ENV_BUDGET, "").strip()
    try:
        mb = float(raw) if raw else float(DEFAULT_BUDGET_MB)
    except ValueError:
        mb = float(DEFAULT_BUDGET_MB)
    return max(int(mb * (1 << 20)), 1 << 16)


# ---------------------------------------------------------------------- reading
#: An image's header as the storage decisions read it (:class:`semantics_cli.io.source_images.SourceInfo`).
ImageInfo = SourceInfo


def decodes_srgb(info: ImageInfo, color_space: str) -> bool:
    """Whether ``sourceColorSpace`` (``raw``, ``sRGB``, ``auto``) decodes this image's colour channels as sRGB."""
    if color_space == "sRGB":
        return True
    if color_space == "raw":
        return False
    return info.integer_bits == 8 and info.channels in (3, 4)


def _downsample(level: np.ndarray) -> np.ndarray:
    """The next mip level of (h, w, c) float32: 2x2 box average (an odd last row/column repeated first)."""
    h, w = level.shape[:2]
    if h > 1 and h % 2:
        level = np.concatenate([level, level[-1:]], axis=0)
    if w > 1 and w % 2:
        level = np.concatenate([level, level[:, -1:]], axis=1)
    h, w = level.shape[:2]
    if h > 1:
        level = 0.5 * (level[0::2] + level[1::2])
    if w > 1:
        level = 0.5 * (level[:, 0::2] + level[:, 1::2])
    return level


def level_count(width: int, height: int) -> int:
    """Mip levels of a ``width x height`` image, down to 1x1."""
    return int(max(width, height) - 1).bit_length() + 1 if max(width, height) > 1 else 1


def pyramid_bytes(info: ImageInfo, first_level: int = 0) -> int:
    """Bytes of the pyramid of an image from ``first_level`` on."""
    item = 4 if info.integer_bits == 0 else 2
    w, h, total = info.width, info.height, 0
    for level in range(level_count(info.width, info.height)):  # loop over mip levels (a dozen)
        if level >= first_level:
            total += w * h * info.channels * item
        w, h = max(1, (w + 1) // 2), max(1, (h + 1) // 2)
    return total


def cache_footprint(keys, budget: int | None = None) -> int:
    """Bytes the texture cache will hold for the images ``keys``: their pyramids, at most the budget.

    For the memory estimates: only the headers are read; an unreadable image counts nothing
    (it falls back to its constant when rendered).
    """
    total = 0
    for key in dict.fromkeys(keys):  # loop over distinct images
        try:
            total += pyramid_bytes(read_info(key))
        except OSError:
            continue
    return min(total, default_budget() if budget is None else budget)


def fewest_channels(level: np.ndarray) -> np.ndarray:
    """(h, w, c) linear texels with the channels a lookup reads the same from dropped: an alpha of 1 everywhere
    (no alpha reads 1), and of three equal colour channels all but one (grey reads r = g = b). A grey roughness
    map saved as RGB keeps a third of its bytes and is read once per texel instead of three times."""
    c = level.shape[2]
    if c in (2, 4) and bool(np.all(level[..., c - 1] == 1.0)):
        level, c = level[..., : c - 1], c - 1
    if c >= 3 and bool(np.all(level[..., 0] == level[..., 1])) and bool(np.all(level[..., 0] == level[..., 2])):
        level = level[..., [0, 3]] if c == 4 else level[..., :1]
    return np.ascontiguousarray(level)


def read_pyramid(key: str, color_space: str = "auto", first_level: int = 0) -> MipPyramid:
    """Read an image key into a linear :class:`MipPyramid` (levels below ``first_level`` dropped).

    Raises OSError with a one-line reason when the image cannot be read.
    """
    level, info = read_source(key)
    if decodes_srgb(info, color_space):
        colour = 3 if info.channels >= 3 else 1
        level[..., :colour] = srgb_to_linear(level[..., :colour])
    level = fewest_channels(level)
    integer = info.integer_bits != 0
    levels = []
    n_levels = level_count(info.width, info.height)
    first_level = min(max(int(first_level), 0), n_levels - 1)
    for index in range(n_levels):  # loop over mip levels (a dozen)
        if index >= first_level:
            levels.append(np.round(np.clip(level, 0.0, 1.0) * 65535.0).astype(np.uint16) if integer
                          else level.astype(np.float32))
        if index + 1 < n_levels:
            level = _downsample(level)
    widths = np.array([lv.shape[1] for lv in levels], dtype=np.int64)
    heights = np.array([lv.shape[0] for lv in levels], dtype=np.int64)
    sizes = widths * heights
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    texels = np.concatenate([lv.reshape(-1, level.shape[2]) for lv in levels])
    return MipPyramid(texels, widths, heights, offsets, first_level, info.wrap, 1.0 / 65535.0 if integer else 1.0)


# ---------------------------------------------------------------------- the cache
class TextureCache:
    """Pyramids of the images this process samples, at most ``budget`` bytes of texels (see the module docstring).

    Thread safe (render threads share one).

    Attributes
    ----------
    budget : int
        Bytes of texels kept at most.
    reads : int
        Images read from disk so far.
    """

    def __init__(self, budget: int):
        self.budget = int(budget)
        self.reads = 0
        self._entries: OrderedDict[tuple[str, str], MipPyramid] = OrderedDict()
        self._lock = threading.Lock()

    @property
    def nbytes(self) -> int:
        """Bytes of texels held now (never above ``budget``)."""
        return sum(p.nbytes for p in self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)

    def acquire(self, requests) -> tuple[list[MipPyramid | None], list[str]]:
        """The pyramids of ``requests`` (ImageRequest), read when not held; None for an unreadable image.

        Returns the pyramids (in request order) and warning lines (unreadable
        files; textures reduced to fit the budget).
        """
        with self._lock:
            return self._acquire(list(requests))

    def _acquire(self, requests: list[ImageRequest]) -> tuple[list[MipPyramid | None], list[str]]:
        warnings: list[str] = []
        wanted = list(dict.fromkeys((r.key, r.color_space) for r in requests))
        infos: dict[tuple[str, str], ImageInfo | None] = {}
        for cache_key in wanted:  # loop over the frame's images
            held = self._entries.get(cache_key)
            if held is not None:
                continue
            try:
                infos[cache_key] = read_info(cache_key[0])
            except OSError as exc:
                infos[cache_key] = None
                warnings.append(f"texture {cache_key[0]} cannot be read ({exc}); using its fallback")
        first = self._allocate(wanted, infos)
        # keep the wanted entries, evict the others (least recently used first) until the new ones fit
        need = sum(pyramid_bytes(infos[k], first[k]) for k in wanted
                   if k not in self._entries and infos.get(k) is not None)
        for key in list(self._entries):  # loop over cached images, oldest first
            if self.nbytes + need <= self.budget:
                break
            if key not in first:
                del self._entries[key]
        out: list[MipPyramid | None] = []
        got: dict[tuple[str, str], MipPyramid | None] = {}
        for cache_key in wanted:  # loop over the frame's images
            pyramid = self._entries.get(cache_key)
            if pyramid is None and infos.get(cache_key) is not None:
                try:
                    pyramid = read_pyramid(cache_key[0], cache_key[1], first[cache_key])
                    self.reads += 1
                    self._entries[cache_key] = pyramid
                except OSError as exc:
                    warnings.append(f"texture {cache_key[0]} cannot be read ({exc}); using its fallback")
                    pyramid = None
            if pyramid is not None:
                self._entries.move_to_end(cache_key)
            got[cache_key] = pyramid
        for r in requests:  # loop over the requests
            out.append(got[(r.key, r.color_space)])
        # said at every acquire that uses a reduced image (not only the one that reduced it): each frame's
        # renderer hands its warnings on, and the session keeps each line once
        reduced = sorted({k[0] for k, p in got.items() if p is not None and p.first_level > 0})
        if reduced:
            warnings.append(
                f"textures do not fit the texture cache ({format_size(self.budget)} per process, {ENV_BUDGET}): "
                f"the finest mip levels of {several(reduced)} are not used")
        return out, warnings

    def _allocate(self, wanted, infos) -> dict[tuple[str, str], int]:
        """First mip level to keep of each wanted image so that all of them fit in the budget together."""
        first = {k: 0 for k in wanted}
        sizes = {}
        for k in wanted:  # loop over the frame's images
            held = self._entries.get(k)
            if held is not None:
                first[k] = held.first_level
                sizes[k] = held.nbytes
            elif infos.get(k) is not None:
                sizes[k] = pyramid_bytes(infos[k])
        while sizes and sum(sizes.values()) > self.budget:  # drop the largest finest level, one level at a time
            k = max(sizes, key=lambda key: sizes[key])
            info = infos.get(k)
            if info is None:  # held already, its header not read: read it now
                try:
                    info = infos[k] = read_info(k[0])
                except OSError:
                    break
            if first[k] + 1 >= level_count(info.width, info.height):
                break
            first[k] += 1
            sizes[k] = pyramid_bytes(info, first[k])
            self._entries.pop(k, None)  # re-read at the reduced size
        return first


_CACHES: dict[int, TextureCache] = {}
_CACHES_LOCK = threading.Lock()


def process_cache(budget: int | None = None) -> TextureCache:
    """This process's cache for ``budget`` bytes (default :func:`default_budget`), made on first use."""
    budget = default_budget() if budget is None else int(budget)
    with _CACHES_LOCK:
        cache = _CACHES.get(budget)
        if cache is None:
            cache = _CACHES[budget] = TextureCache(budget)
        return cache


@dataclass(frozen=True)
class ProcessTextures:
    """The picklable image source of a frame (``FrameScene.images``): the cache of the process using it.

    Attributes
    ----------
    budget : int or None
        Bytes of texels per process (None: :func:`default_budget` where it is used).
    """

    budget: int | None = None

    def acquire(self, requests) -> tuple[list[MipPyramid | None], list[str]]:
        """See :meth:`TextureCache.acquire`."""
        return process_cache(self.budget).acquire(requests)
