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
   the image's larger side, clamped to the levels the cache kept; lookups
   between two levels blend them (trilinear), a footprint of 0 reads level 0;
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

import numpy as np

from semantics_cli.model.scene import FrameScene
from semantics_cli.model.textures import (
    WRAP_WITHOUT_METADATA,
    ImageRequest,
    MipPyramid,
    TextureNode,
)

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


def _wrap(i: np.ndarray, size: np.ndarray, mode: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Texel indices wrapped into [0, size); and for ``black`` the mask of those inside (None otherwise)."""
    if mode == "repeat":
        return np.mod(i, size), None
    if mode == "mirror":
        p = np.mod(i, 2 * size)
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
    x = s * w.astype(_F32) - _F32(0.5)
    y = (_F32(1.0) - t) * h.astype(_F32) - _F32(0.5)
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
    row_a = base + ya * w
    row_b = base + yb * w
    c00 = texels[row_a + xa].astype(_F32)
    c10 = texels[row_a + xb].astype(_F32)
    c01 = texels[row_b + xa].astype(_F32)
    c11 = texels[row_b + xb].astype(_F32)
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
    """RGBA (4, n) of one pyramid: trilinear at the footprint's level, wrapped, scaled and biased."""
    n = s.shape[0]
    wrap_own = pyr.wrap or (None, None)
    wrap_s = _resolve(node.wrap_s, wrap_own[0])
    wrap_t = _resolve(node.wrap_t, wrap_own[1])
    top = pyr.levels - 1
    if footprint is None or top == 0:
        values = _bilinear(pyr, np.zeros(n, dtype=np.int64), s, t, wrap_s, wrap_t)
    else:
        full = float(max(pyr.full_size))
        lod = np.log2(np.maximum(footprint * _F32(full), _F32(1e-30))) - _F32(pyr.first_level)
        lod = np.clip(lod, _F32(0.0), _F32(top))
        lo = np.floor(lod).astype(np.int64)
        frac = (lod - lo)[:, None].astype(_F32)
        values = _bilinear(pyr, lo, s, t, wrap_s, wrap_t)
        blend = np.flatnonzero(frac[:, 0] > 0)
        if blend.size:
            hi = _bilinear(pyr, np.minimum(lo[blend] + 1, top), s[blend], t[blend], wrap_s, wrap_t)
            values[blend] += (hi - values[blend]) * frac[blend]
    rgba = _rgba(values)
    rgba *= np.asarray(node.scale, dtype=_F32)[:, None]
    rgba += np.asarray(node.bias, dtype=_F32)[:, None]
    return rgba
