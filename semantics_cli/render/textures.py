"""Texture lookups at hits: trilinear mip-mapped filtering of the frame's images, vectorised over a batch.

:class:`FrameTextures` gathers the images a frame's materials name (through
``FrameScene.images``, the bounded per-process cache of
``semantics_cli.io.textures``) once per frame and worker, and answers
:meth:`FrameTextures.lookup` for a :class:`~semantics_cli.model.textures.TextureNode`
at any number of texture coordinates in a few numpy passes (OpenImageIO's
``TextureSystem`` looks up one point per Python call: 5.1 us per lookup
against 0.4 us for this module's bilinear gathers, measured on a 1024^2 float
image, 2-core EPYC).

A lookup (per texture coordinate ``st``, (0, 0) = lower-left):

1. ``st`` goes through the node's 2x3 transform (``UsdTransform2d``);
2. ``<UDIM>`` sets pick the tile ``1001 + floor(s) + 10 * floor(t)`` and look up
   ``frac(st)`` in it (a missing tile gives the fallback);
3. the mip level is ``log2(footprint * size)`` for the footprint (the st-space
   width the lookup covers, from the ray cone: see ``render/shading.py``) and
   the image's larger side, clamped to the levels the cache kept; a lookup
   between two levels reads one of them, the coarser with probability the
   fraction (stochastic trilinear: the same mean as blending the two, half the
   reads; the choice is a hash of the coordinates, so it is deterministic),
   a footprint of 0 reads level 0;
4. each level is read bilinearly (texel centres at ``(i + 0.5) / width``; row
   ``(1 - t) * height`` from the top), the four texels' integer coordinates
   wrapped per axis: ``repeat`` (modulo), ``clamp`` (to the edge), ``mirror``
   (period 2), ``black`` (texels outside read 0), ``useMetadata`` (the file's
   ``wrapmodes``, else repeat);
5. the channels become RGBA (grey -> r = g = b; no alpha -> a = 1), then
   ``* scale + bias``. An image that cannot be read gives the node's
   ``fallback`` (no scale or bias), as UsdUVTexture says.
"""

from __future__ import annotations

import weakref

import numpy as np

from semantics_cli.model.scene import FrameScene
from semantics_cli.model.textures import (
    WRAP_WITHOUT_METADATA,
    ImageRequest,
    MipPyramid,
    TextureNode,
)
from semantics_cli.render import kernels
from semantics_cli.render.sampling import mix32

_F32 = np.float32


def texture_nodes(frame: FrameScene) -> list[TextureNode]:
    """Every distinct texture node of the frame's materials (in material order)."""
    out: dict[TextureNode, None] = {}
    for material in frame.materials:  # loop over materials
        for c in material.connections:  # their connected inputs
            if isinstance(c.node, TextureNode):
                out.setdefault(c.node, None)
    return list(out)


class FrameTextures:
    """The pyramids of a frame's textures, ready for lookups (built once per frame and worker).

    Attributes
    ----------
    warnings : list of str
        The image source's warnings (unreadable files, textures reduced to fit the cache).
    """

    def __init__(self, frame: FrameScene):
        self.warnings: list[str] = []
        self._pyramids: dict[tuple[str, str], MipPyramid | None] = {}
        nodes = texture_nodes(frame)
        requests = list(dict.fromkeys(ImageRequest(key, n.color_space) for n in nodes for key in n.image.keys))
        if requests and frame.images is not None:
            got, warnings = frame.images.acquire(tuple(requests))
            self.warnings = list(warnings)
            for r, p in zip(requests, got, strict=True):  # loop over the frame's images
                self._pyramids[(r.key, r.color_space)] = p

    @property
    def nbytes(self) -> int:
        return sum(p.nbytes for p in self._pyramids.values() if p is not None)

    def pyramid(self, key: str, color_space: str) -> MipPyramid | None:
        return self._pyramids.get((key, color_space))

    def lookup(self, node: TextureNode, st: np.ndarray, footprint: np.ndarray | None = None) -> np.ndarray:
        """RGBA (4, n) float32 of ``node`` at texture coordinates ``st`` (2, n).

        ``footprint`` (n,) float32: the st-space width each lookup covers (None or 0: the finest level).
        """
        st = np.asarray(st, dtype=_F32)
        n = st.shape[1]
        m = np.asarray(node.transform, dtype=_F32)
        s = m[0, 0] * st[0] + m[0, 1] * st[1] + m[0, 2]
        t = m[1, 0] * st[0] + m[1, 1] * st[1] + m[1, 2]
        if footprint is not None:  # the transform scales the footprint too
            footprint = footprint * _F32(np.sqrt(abs(float(m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]))))
        fallback = np.broadcast_to(np.asarray(node.fallback, dtype=_F32)[:, None], (4, n))
        if node.image.is_udim:
            out = np.array(fallback)
            tile = 1001 + np.floor(s).astype(np.int64) + 10 * np.floor(t).astype(np.int64)
            for number, key in node.image.tiles:  # loop over the UDIM tiles (a handful)
                sel = np.flatnonzero(tile == number)
                pyr = self.pyramid(key, node.color_space)
                if sel.size and pyr is not None:
                    ss, tt = s[sel], t[sel]
                    got = _sample(pyr, node, ss - np.floor(ss), tt - np.floor(tt),
                                  None if footprint is None else footprint[sel])
                    out[:, sel] = got
            return out
        pyr = self.pyramid(node.image.key, node.color_space) if node.image.key else None
        if pyr is None:
            return np.array(fallback)
        return _sample(pyr, node, s, t, footprint)


    def lookup_hits(self, node: TextureNode, tables, prim: np.ndarray, u: np.ndarray, v: np.ndarray,
                    width: np.ndarray | None, sel: np.ndarray) -> np.ndarray | None:
        """RGBA (4, k) of ``node`` at the hits ``sel`` of a batch in one compiled pass (``texture_kernels.lookup_at``'s
        values, computed by ``lookup_group`` with one map: the same numbers, faster), its st read through
        ``tables`` (``shading.StTables``); None where that path does not apply (numpy kernels, UDIM sets,
        unreadable images: the caller uses :meth:`lookup`)."""
        if not kernels.ACTIVE or node.image.is_udim or not node.image.key:
            return None
        pyr = self.pyramid(node.image.key, node.color_space)
        if pyr is None:
            return None
        from semantics_cli.render import texture_kernels as tk

        wrap_own = pyr.wrap or (None, None)
        has = width is not None
        m = np.asarray(node.transform, dtype=_F32).reshape(6)
        return tk.lookup_group(pyr.texels, _F32(pyr.unit), pyr.widths, pyr.heights, pyr.offsets,
                               int(pyr.first_level), _F32(max(pyr.full_size)), tables.tri_st, tables.has, tables.ratio,
                               np.asarray(node.st.fallback[:2], dtype=_F32), m, prim,
                               np.ascontiguousarray(u, dtype=_F32), np.ascontiguousarray(v, dtype=_F32),
                               np.ascontiguousarray(width, dtype=_F32) if has else _NO_FOOTPRINT, has, sel,
                               tk.WRAP_CODES[_resolve(node.wrap_s, wrap_own[0])],
                               tk.WRAP_CODES[_resolve(node.wrap_t, wrap_own[1])], _ONE_MAP,
                               np.array([pyr.channels], dtype=np.int64),
                               np.asarray(node.scale, dtype=_F32).reshape(1, 4),
                               np.asarray(node.bias, dtype=_F32).reshape(1, 4))[0]


    def lookup_group_hits(self, nodes: list[TextureNode], tables, prim: np.ndarray, u: np.ndarray, v: np.ndarray,
                          width: np.ndarray | None, sel: np.ndarray) -> list[np.ndarray] | None:
        """RGBA (4, k) of each of ``nodes`` at the hits ``sel`` in one compiled pass (``texture_kernels.lookup_group``):
        the same values as :meth:`lookup_hits` of each, for textures read through the same coordinates, transform
        and wrap modes whose images have the same size, mip levels and texel type (:func:`interleaved`). None
        where that does not hold (the caller looks each up alone)."""
        if not kernels.ACTIVE or len(nodes) < 2:
            return None
        first = nodes[0]
        pyramids, wraps = [], set()
        for node in nodes:  # the group's textures (a handful)
            if node.image.is_udim or not node.image.key or node.st != first.st or node.transform != first.transform:
                return None
            pyr = self.pyramid(node.image.key, node.color_space)
            if pyr is None:
                return None
            own = pyr.wrap or (None, None)
            wraps.add((_resolve(node.wrap_s, own[0]), _resolve(node.wrap_t, own[1])))
            pyramids.append(pyr)
        if len(wraps) != 1 or not _same_layout(pyramids):
            return None
        texels, chan_off, chan_cnt = interleaved(tuple(pyramids))
        from semantics_cli.render import texture_kernels as tk

        pyr = pyramids[0]
        (wrap_s, wrap_t), = wraps
        has = width is not None
        m = np.asarray(first.transform, dtype=_F32).reshape(6)
        scale = np.array([n.scale for n in nodes], dtype=_F32).reshape(len(nodes), 4)
        bias = np.array([n.bias for n in nodes], dtype=_F32).reshape(len(nodes), 4)
        out = tk.lookup_group(texels, _F32(pyr.unit), pyr.widths, pyr.heights, pyr.offsets, int(pyr.first_level),
                              _F32(max(pyr.full_size)), tables.tri_st, tables.has, tables.ratio,
                              np.asarray(first.st.fallback[:2], dtype=_F32), m, prim,
                              np.ascontiguousarray(u, dtype=_F32), np.ascontiguousarray(v, dtype=_F32),
                              np.ascontiguousarray(width, dtype=_F32) if has else _NO_FOOTPRINT, has, sel,
                              tk.WRAP_CODES[wrap_s], tk.WRAP_CODES[wrap_t], chan_off, chan_cnt, scale, bias)
        return list(out)


def _same_layout(pyramids: list[MipPyramid]) -> bool:
    """The pyramids have the same levels (sizes, rows), texel type, unit and full size: one table can hold them."""
    a = pyramids[0]
    return all(p.texels.dtype == a.texels.dtype and p.unit == a.unit and p.first_level == a.first_level
               and p.texels.shape[0] == a.texels.shape[0] and np.array_equal(p.widths, a.widths)
               and np.array_equal(p.heights, a.heights) and np.array_equal(p.offsets, a.offsets)
               for p in pyramids[1:])


#: Interleaved texel tables of texture groups (:func:`interleaved`), per process: at most this many kept.
INTERLEAVED_KEPT = 4
#: id()s of a group's pyramids -> (weak references to them, texels, channel offsets, channel counts); weak, so an
#: image the texture cache evicts is not kept alive here (its group's table is made again if it comes back)
_INTERLEAVED: dict[tuple[int, ...], tuple[tuple, np.ndarray, np.ndarray, np.ndarray]] = {}


def interleaved(pyramids: tuple[MipPyramid, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One texel table (n, C) holding the channels of same-layout pyramids side by side, with each one's first
    column and channel count ((T,) int64 each): a lookup that reads them all fetches one row per texel.

    Made once per process and group (the pyramids are the texture cache's, kept across frames; at most
    :data:`INTERLEAVED_KEPT` groups are kept, the oldest dropped): a copy of the group's texels beside the
    cache's, outside its budget (the same bytes again, e.g. 25 MB for three 1024^2 RGB maps with their mips).
    """
    key = tuple(id(p) for p in pyramids)
    got = _INTERLEAVED.get(key)
    if got is not None and all(r() is p for r, p in zip(got[0], pyramids, strict=True)):
        return got[1], got[2], got[3]
    counts = np.array([p.channels for p in pyramids], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    texels = np.ascontiguousarray(np.concatenate([p.texels for p in pyramids], axis=1))
    while len(_INTERLEAVED) >= INTERLEAVED_KEPT:
        _INTERLEAVED.pop(next(iter(_INTERLEAVED)))
    _INTERLEAVED.pop(key, None)
    _INTERLEAVED[key] = (tuple(weakref.ref(p) for p in pyramids), texels, offsets, counts)
    return texels, offsets, counts


def level_choice(s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(n,) float32 uniforms in [0, 1) hashed from the coordinates (to 2^-20): which of the two mip levels
    around a footprint a lookup reads (probability = the fraction: trilinear filtering in expectation)."""
    scale = _F32(1 << 20)
    a = (np.floor(np.asarray(s, dtype=_F32) * scale).astype(np.int64) & 0xFFFFFFFF).astype(np.uint32)
    b = (np.floor(np.asarray(t, dtype=_F32) * scale).astype(np.int64) & 0xFFFFFFFF).astype(np.uint32)
    h = mix32(a ^ mix32(b ^ np.uint32(0x9E3779B9)))
    return (h >> np.uint32(8)).astype(_F32) * _F32(1.0 / (1 << 24))


def _reduce(s: np.ndarray, mode: str) -> np.ndarray:
    """Coordinates brought into one period first (repeat: [0, 1), mirror: [0, 2))."""
    if mode == "repeat":
        return s - np.floor(s)
    if mode == "mirror":
        return s - _F32(2.0) * np.floor(s * _F32(0.5))
    return s


def _wrap(i: np.ndarray, size: np.ndarray, mode: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Texel indices (of reduced coordinates) wrapped into [0, size); for ``black`` the mask of those inside."""
    if mode == "repeat":  # i in [-1, size]
        return np.where(i < 0, size - 1, np.where(i >= size, 0, i)), None
    if mode == "mirror":  # i in [-1, 2 size]
        p = np.where(i < 0, i + 2 * size, np.where(i >= 2 * size, i - 2 * size, i))
        return np.where(p >= size, 2 * size - 1 - p, p), None
    if mode == "black":
        inside = (i >= 0) & (i < size)
        return np.clip(i, 0, size - 1), inside
    return np.clip(i, 0, size - 1), None  # clamp


def _resolve(mode: str, own: str | None) -> str:
    if mode == "useMetadata":
        return own if own else WRAP_WITHOUT_METADATA
    return mode


def _bilinear(pyr: MipPyramid, level: np.ndarray, s: np.ndarray, t: np.ndarray, wrap_s: str, wrap_t: str) -> np.ndarray:
    """(n, c) float32 bilinear lookups at per-lookup mip ``level`` (n,) int64."""
    w = np.take(pyr.widths, level)
    h = np.take(pyr.heights, level)
    base = np.take(pyr.offsets, level)
    x = _reduce(s, wrap_s) * w.astype(_F32) - _F32(0.5)
    y = (_F32(1.0) - _reduce(t, wrap_t)) * h.astype(_F32) - _F32(0.5)
    x0f = np.floor(x)
    y0f = np.floor(y)
    fx = (x - x0f)[:, None]
    fy = (y - y0f)[:, None]
    x0 = x0f.astype(np.int64)
    y0 = y0f.astype(np.int64)
    xa, ma = _wrap(x0, w, wrap_s)
    xb, mb = _wrap(x0 + 1, w, wrap_s)
    ya, na = _wrap(y0, h, wrap_t)
    yb, nb = _wrap(y0 + 1, h, wrap_t)
    texels = pyr.texels
    unit = _F32(pyr.unit)
    row_a = base + ya * w
    row_b = base + yb * w
    c00 = texels[row_a + xa].astype(_F32) * unit
    c10 = texels[row_a + xb].astype(_F32) * unit
    c01 = texels[row_b + xa].astype(_F32) * unit
    c11 = texels[row_b + xb].astype(_F32) * unit
    if ma is not None or na is not None:  # black outside: the outer texels read 0
        ones = np.ones(x0.shape[0], dtype=bool)
        ma = ones if ma is None else ma
        mb = ones if mb is None else mb
        na = ones if na is None else na
        nb = ones if nb is None else nb
        c00 *= (ma & na)[:, None]
        c10 *= (mb & na)[:, None]
        c01 *= (ma & nb)[:, None]
        c11 *= (mb & nb)[:, None]
    top = c00 + (c10 - c00) * fx
    bottom = c01 + (c11 - c01) * fx
    return top + (bottom - top) * fy


def _rgba(values: np.ndarray) -> np.ndarray:
    """(n, c) texels -> (4, n) RGBA (grey to r = g = b, a = 1 where the image has no alpha)."""
    n, c = values.shape
    out = np.ones((4, n), dtype=_F32)
    if c >= 3:
        out[:3] = values[:, :3].T
    else:
        out[:3] = values[:, 0]
    if c in (2, 4):
        out[3] = values[:, c - 1]
    return out


def _sample(pyr: MipPyramid, node: TextureNode, s: np.ndarray, t: np.ndarray, footprint: np.ndarray | None):
    """RGBA (4, n) of one pyramid: trilinear at the footprint's level, wrapped, scaled and biased.

    With the compiled kernels, ``texture_kernels.lookup`` (the same computation in one loop).
    """
    wrap_own = pyr.wrap or (None, None)
    wrap_s = _resolve(node.wrap_s, wrap_own[0])
    wrap_t = _resolve(node.wrap_t, wrap_own[1])
    if kernels.ACTIVE:
        from semantics_cli.render import texture_kernels as tk

        has = footprint is not None
        return tk.lookup(pyr.texels, _F32(pyr.unit), pyr.widths, pyr.heights, pyr.offsets, int(pyr.first_level),
                         _F32(max(pyr.full_size)), np.ascontiguousarray(s, dtype=_F32),
                         np.ascontiguousarray(t, dtype=_F32),
                         np.ascontiguousarray(footprint, dtype=_F32) if has else _NO_FOOTPRINT, has,
                         tk.WRAP_CODES[wrap_s], tk.WRAP_CODES[wrap_t], np.asarray(node.scale, dtype=_F32),
                         np.asarray(node.bias, dtype=_F32))
    return sample_numpy(pyr, s, t, footprint, wrap_s, wrap_t, node.scale, node.bias)


_NO_FOOTPRINT = np.zeros(0, dtype=_F32)
#: The first column of a lone map's texels (``lookup_group`` of one map).
_ONE_MAP = np.zeros(1, dtype=np.int64)


def sample_numpy(pyr: MipPyramid, s: np.ndarray, t: np.ndarray, footprint: np.ndarray | None, wrap_s: str,
                 wrap_t: str, scale, bias) -> np.ndarray:
    """The numpy reference of a pyramid lookup (resolved wrap modes): RGBA (4, n) float32."""
    n = s.shape[0]
    top = pyr.levels - 1
    if footprint is None or top == 0:
        values = _bilinear(pyr, np.zeros(n, dtype=np.int64), s, t, wrap_s, wrap_t)
    else:
        full = float(max(pyr.full_size))
        lod = np.log2(np.maximum(footprint * _F32(full), _F32(1e-30))) - _F32(pyr.first_level)
        lod = np.clip(lod, _F32(0.0), _F32(top))
        level = np.floor(lod).astype(np.int64)
        frac = (lod - level).astype(_F32)
        level += (frac > 0) & (level_choice(s, t) < frac)  # stochastic trilinear: one level per lookup
        values = _bilinear(pyr, level, s, t, wrap_s, wrap_t)
    rgba = _rgba(values)
    rgba *= np.asarray(scale, dtype=_F32)[:, None]
    rgba += np.asarray(bias, dtype=_F32)[:, None]
    return rgba
