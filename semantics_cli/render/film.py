"""Pixel filters, per-tile accumulation and Cryptomatte coverage ranks.

Pixel filter. Samples are placed by **filter importance sampling** (pbrt-v4):
the offset of a sample inside its pixel is drawn from the filter itself and
every sample carries weight 1 into its own pixel, so no sample is splatted
into neighbours and the same per-sample weight can weight Cryptomatte
coverage. ``box``: uniform over the pixel square. ``gaussian``: separable,
sigma 0.5 px, truncated at radius 1.5 px around the centre (so samples may fall
in neighbouring pixel squares), drawn through a tabulated inverse CDF (the
effective filter is the Gaussian whose CDF is linearly interpolated on 1025
uniformly spaced knots in u, looked up directly). ``PixelFilter.sample`` returns both offsets and weights; a future
non-importance-sampled filter would return non-unit weights and everything
downstream (beauty, alpha, coverage) already divides by the weight sum.

Accumulation is per tile of consecutive pixels with ``np.bincount`` (repeated
pixel indices add up; ``a[idx] += v`` would drop them), or with the compiled
kernels one pass of ``film_kernels.pass_sums`` making the same sums. Per-pixel
sums are float64. Coverage: each sample's primary-hit object (``-1`` background)
is counted with the sample's weight; per pixel the objects are sorted by
coverage (descending, ties by object index) and the first ``ranks`` kept.
Background never takes a rank; a pixel's coverages add up to its non-background
share (<= 1); empty ranks hold id -1 and coverage 0.

:class:`FrameFilm` copies finished tiles into the frame's images as they
arrive (tiles cover disjoint pixels, so arrival order cannot change a value)
and divides by the weight sums at the end.

Splatting filter ``gaussian-splat`` (Mitsuba 3's default ``gaussian``
reconstruction filter): samples are uniform in the pixel square and each
sample's value is added with weight ``w(dx) w(dy)`` to every pixel whose centre
is within the filter radius, ``w(d) = max(0, exp(-d^2 / (2 s^2)) - exp(-r^2 / (2 s^2)))``
with ``s = 0.5`` px and ``r = 4 s = 2`` px (``d``: from the sample to the pixel
centre); the image is ``sum(w L) / sum(w)`` per pixel, so image-border pixels,
which get fewer samples, are not darkened. The weights are tabulated (float32)
at 4096 sub-pixel positions per axis, the bin centres: within 1/8192 px of the
sample (Mitsuba's scalar variant looks the filter up in 31 steps of distance,
its JIT variants evaluate it). Per sample pass, each pixel's samples are summed
into its 5x5 footprint by one small matrix product, then the 25 shifted
footprints are added to the tile's sums.
A sample in pixel ``x`` reaches pixels ``x - 2 .. x + 2`` (the outer two get
weight 0 unless the sample is on their side of the pixel centre). The beauty
(RGB and alpha) and the albedo/normal guides are splatted; Cryptomatte coverage
keeps the pixel's own samples (uniform in the pixel square: a box filter, so
each pixel's coverages still add up to the share of its own samples that hit an
object), and the ``object_id``/``mask``/``depth``/``normal`` AOVs stay one
unfiltered ray per pixel centre. A tile's splat sums cover its pixels plus two
image rows and two pixels on either side (:func:`splat_range`);
:class:`FrameFilm` adds these overlapping ranges in tile order whatever order
the tiles arrive in, so the image is byte-identical for any worker count.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.render import kernels

FILTERS = ("box", "gaussian", "gaussian-splat")
#: Stand-ins for the absent components of a compiled film pass (never read).
_NONE3 = np.zeros((3, 0), dtype=np.float32)
_NONE_HIT = np.zeros(0, dtype=np.bool_)
#: Filters that splat each sample into its neighbours (the others: one pixel per sample).
SPLAT_FILTERS = ("gaussian-splat",)
GAUSSIAN_SIGMA = 0.5
GAUSSIAN_RADIUS = 1.5
SPLAT_STDDEV = 0.5
SPLAT_RADIUS = 4 * SPLAT_STDDEV
#: Pixel offsets (columns, rows) a sample can reach from its own pixel.
SPLAT_TAPS = np.arange(-2, 3)
#: Names of the tile arrays that hold splat sums (overlapping ranges: ``FrameFilm`` adds them in tile order).
SPLAT_ARRAYS = ("weight", "rgb", "alpha", "albedo", "guide_normal")


_KNOTS = 1024


class PixelFilter:
    """Sample offsets inside a pixel (importance-sampled filter).

    Parameters
    ----------
    name : {"box", "gaussian", "gaussian-splat"}
    """

    def __init__(self, name: str) -> None:
        if name not in FILTERS:
            raise RenderError(f"unknown pixel filter {name!r}; expected one of {', '.join(FILTERS)}")
        self.name = name
        #: Samples are uniform in the pixel and splatted by the film (``gaussian-splat``).
        self.splats = name in SPLAT_FILTERS
        if name == "gaussian":
            x = np.linspace(-GAUSSIAN_RADIUS, GAUSSIAN_RADIUS, 4097)
            pdf = np.exp(-0.5 * (x / GAUSSIAN_SIGMA) ** 2)
            cdf = np.concatenate([[0.0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]) * np.diff(x))])
            cdf /= cdf[-1]
            self._x = np.interp(np.linspace(0.0, 1.0, _KNOTS + 1), cdf, x)
            self._dx = np.diff(self._x)

    def sample(self, u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Offsets from the pixel's top-left corner and weights.

        Parameters
        ----------
        u0, u1 : (n,) float32
            Uniforms in [0, 1).

        Returns
        -------
        offsets : (n, 2) float64
            ``px = x + offsets[:, 0]``, ``py = y + offsets[:, 1]``; the pixel centre is (0.5, 0.5).
        weights : (n,) float32
        """
        n = u0.shape[0]
        out = np.zeros((n, 2))
        if self.name != "gaussian":  # box, and the splatting filters: uniform in the pixel square
            out[:, 0] = u0
            out[:, 1] = u1
        else:
            out[:, 0] = 0.5 + self._inverse_cdf(u0)
            out[:, 1] = 0.5 + self._inverse_cdf(u1)
        return out, np.ones(n, dtype=np.float32)

    def kernel_table(self) -> tuple[bool, int, np.ndarray, np.ndarray]:
        """The filter for ``kernels.camera_paths``: gaussian or box, and the inverse CDF's knots and steps."""
        if self.name == "gaussian":
            return True, _KNOTS, self._x, self._dx
        return False, _KNOTS, np.zeros(1), np.zeros(1)

    def _inverse_cdf(self, u: np.ndarray) -> np.ndarray:
        """The tabulated inverse CDF at ``u`` (n,) in [0, 1): linear between uniformly spaced knots.

        The same piecewise-linear function as ``np.interp`` on the knots, without its binary search.
        """
        s = np.asarray(u, dtype=np.float64) * _KNOTS
        k = np.minimum(s.astype(np.int64), _KNOTS - 1)
        s -= k
        return np.take(self._x, k) + np.take(self._dx, k) * s


def splat_weight(d: np.ndarray) -> np.ndarray:
    """The splatting Gaussian at signed distances ``d`` (pixels, any shape): float64, 0 from the radius on."""
    alpha = -0.5 / SPLAT_STDDEV**2
    d = np.asarray(d, dtype=np.float64)
    return np.maximum(0.0, np.exp(alpha * d * d) - np.exp(alpha * SPLAT_RADIUS**2))


def splat_range(start: int, count: int, width: int, num: int) -> tuple[int, int]:
    """Row-major pixel range ``lo .. hi - 1`` the samples of pixels ``start .. start + count - 1`` can reach."""
    pad = int(SPLAT_TAPS[-1]) * (width + 1)
    return max(0, start - pad), min(num, start + count + pad)


#: Sub-pixel positions per axis at which the splat weights are tabulated (bin centres).
SPLAT_TABLE_SIZE = 4096
#: (5, SPLAT_TABLE_SIZE) float32: the weights of a sample in bin ``i`` (at ``(i + 0.5) / SPLAT_TABLE_SIZE``
#: inside its pixel) for the pixels at ``SPLAT_TAPS`` from its own.
_SPLAT_TABLE = splat_weight(
    (SPLAT_TAPS + 0.5)[:, None] - (np.arange(SPLAT_TABLE_SIZE)[None, :] + 0.5) / SPLAT_TABLE_SIZE
).astype(np.float32)


def splat_taps(u: np.ndarray) -> np.ndarray:
    """Weights (5, n) float32 of samples at ``u`` (n,) in [0, 1) inside their pixel, for the pixels at ``SPLAT_TAPS``."""
    index = np.minimum((np.asarray(u) * SPLAT_TABLE_SIZE).astype(np.int64), SPLAT_TABLE_SIZE - 1)
    return np.take(_SPLAT_TABLE, index, axis=1)


@dataclass
class TileFilm:
    """Accumulators of one tile: pixels ``start .. start + count - 1`` (row-major indices).

    Attributes
    ----------
    weight : (count,) float64
        Sum of sample weights.
    rgb : (count, 3) float64
        Weighted radiance sums.
    alpha : (count,) float64
        Weighted count of samples whose primary ray hit an object.
    albedo, normal : (count, 3) float64 or None
        Weighted sums of the first-hit albedo and shading normal (``guides``: the albedo AOV).
    splat_size : (width, height) or None
        The image size when the filter splats (:meth:`splat`): then these sums cover the pixels
        ``splat_start .. splat_start + len(weight) - 1`` (:func:`splat_range`), not only the tile's.
    """

    start: int
    count: int
    num_objects: int
    guides: bool = False
    splat_size: tuple[int, int] | None = None
    weight: np.ndarray = field(init=False)
    rgb: np.ndarray = field(init=False)
    alpha: np.ndarray = field(init=False)
    albedo: np.ndarray | None = field(init=False)
    normal: np.ndarray | None = field(init=False)
    _crypto: list = field(init=False)

    def __post_init__(self) -> None:
        size = self.count
        self.splat_start = self.start
        if self.splat_size is not None:
            width, height = self.splat_size
            lo, hi = splat_range(self.start, self.count, width, width * height)
            self.splat_start, size = lo, hi - lo
            # (pixel, row tap, column tap): 1 where the column stays on the image (rows: clipped in ``splat``)
            col = (np.arange(self.start, self.start + self.count) % width)[:, None] + SPLAT_TAPS[None, :]
            on = ((col >= 0) & (col < width)).astype(np.float32)
            self._splat_on = np.broadcast_to(on[:, None, :], (self.count, SPLAT_TAPS.size, SPLAT_TAPS.size))
            self._splat_on = self._splat_on.reshape(self.count, -1, 1)
            self._splat_width = width
            # one array, a column per component (weight, rgb, alpha, albedo, normal): each tap adds one block
            self._splat_sums = np.zeros((size, 11 if self.guides else 5))
            self.weight = self._splat_sums[:, 0]
            self.rgb = self._splat_sums[:, 1:4]
            self.alpha = self._splat_sums[:, 4]
            self.albedo = self._splat_sums[:, 5:8] if self.guides else None
            self.normal = self._splat_sums[:, 8:11] if self.guides else None
        else:
            self.weight = np.zeros(size)
            self.rgb = np.zeros((size, 3))
            self.alpha = np.zeros(size)
            self.albedo = np.zeros((size, 3)) if self.guides else None
            self.normal = np.zeros((size, 3)) if self.guides else None
        self._crypto = []

    def add(self, pixel: np.ndarray, weight: np.ndarray, rgb: np.ndarray | None, hit: np.ndarray | None,
            albedo: np.ndarray | None = None, normal: np.ndarray | None = None) -> None:
        """Add samples.

        Parameters
        ----------
        pixel : (n,) int64
            Tile-local pixel index (``pixel_index - start``); repeats allowed.
        weight : (n,) float32
            Filter weight of each sample.
        rgb : (3, n) float32 or None
            Radiance estimate of each sample.
        hit : (n,) bool or None
            The sample's primary ray hit an object.
        albedo, normal : (3, n) float32 or None
            The samples' first-hit guides (:meth:`add_guides`), both or neither.
        """
        if kernels.ACTIVE:  # one compiled pass, the same sums as the bincounts below (``film_kernels``)
            self._add_compiled(pixel, weight, rgb, hit, albedo, normal)
            return
        c = self.count
        w = weight.astype(np.float64)
        self.weight += np.bincount(pixel, w, minlength=c)
        if rgb is not None:
            for ch in range(3):  # three colour channels
                self.rgb[:, ch] += np.bincount(pixel, w * rgb[ch], minlength=c)
        if hit is not None:
            self.alpha += np.bincount(pixel, w * hit, minlength=c)
        if albedo is not None:
            self.add_guides(pixel, weight, albedo, normal)

    def add_guides(self, pixel: np.ndarray, weight: np.ndarray, albedo: np.ndarray, normal: np.ndarray) -> None:
        """Add samples' first-hit albedo and normal (3, n) float32 at tile-local ``pixel`` (weighted like rgb)."""
        if kernels.ACTIVE:
            self._add_compiled(pixel, weight, None, None, albedo, normal, weights=False)
            return
        c = self.count
        w = weight.astype(np.float64)
        for ch in range(3):  # three components
            self.albedo[:, ch] += np.bincount(pixel, w * albedo[ch], minlength=c)
            self.normal[:, ch] += np.bincount(pixel, w * normal[ch], minlength=c)

    def _add_compiled(self, pixel, weight, rgb, hit, albedo, normal, weights: bool = True) -> None:
        """:meth:`add` through ``film_kernels.pass_sums``: the pass's sums in one loop, then added to the tile's."""
        from semantics_cli.render.film_kernels import pass_sums

        sums = np.zeros((11, self.count))
        flags = (1 if rgb is not None else 0) | (2 if hit is not None else 0) | (4 if albedo is not None else 0)
        pass_sums(np.ascontiguousarray(pixel, dtype=np.int64), np.ascontiguousarray(weight, dtype=np.float32),
                  _NONE3 if rgb is None else np.ascontiguousarray(rgb, dtype=np.float32),
                  _NONE_HIT if hit is None else np.ascontiguousarray(hit, dtype=np.bool_),
                  _NONE3 if albedo is None else np.ascontiguousarray(albedo, dtype=np.float32),
                  _NONE3 if normal is None else np.ascontiguousarray(normal, dtype=np.float32), np.int64(flags), sums)
        if weights:
            self.weight += sums[0]
        if rgb is not None:
            self.rgb += sums[1:4].T
        if hit is not None:
            self.alpha += sums[4]
        if albedo is not None:
            self.albedo += sums[5:8].T
            self.normal += sums[8:11].T

    def splat(
        self,
        pixel: np.ndarray,
        offset: np.ndarray,
        weight: np.ndarray,
        rgb: np.ndarray,
        hit: np.ndarray,
        albedo: np.ndarray | None = None,
        normal: np.ndarray | None = None,
    ) -> None:
        """Add samples with the splatting filter: each to every pixel within its radius (``splat_size`` set).

        Parameters
        ----------
        pixel : (n,) int64
            Tile-local pixel of each sample; pixel-major with the same count per pixel is the fast case.
        offset : (n, 2) float64
            Position inside the pixel, from its top-left corner, in [0, 1).
        weight : (n,) float32
            Sample weight (1 from the sampler).
        rgb : (3, n) float32
        hit : (n,) bool
        albedo, normal : (3, n) float32, with ``guides``
        """
        c, n = self.count, pixel.shape[0]
        w = weight.astype(np.float32, copy=False)
        rows = [w, *(w * rgb[ch] for ch in range(3)), w * hit]
        if self.guides:
            rows += [w * albedo[ch] for ch in range(3)] + [w * normal[ch] for ch in range(3)]
        # (k, n), the columns of ``_splat_sums``: summed per pass in float32, then added to the float64 sums
        values = np.stack(rows).astype(np.float32, copy=False)
        wx, wy = splat_taps(offset[:, 0]), splat_taps(offset[:, 1])
        k5 = SPLAT_TAPS.size
        taps = (wy[:, None, :] * wx[None, :, :]).reshape(k5 * k5, n)  # weight of each sample at (row tap, column tap)
        per_sample = n // c if c else 0
        if per_sample * c == n and np.array_equal(pixel, np.repeat(np.arange(c), per_sample)):
            # pixel-major, ``per_sample`` each (every sample pass): one small product per pixel, over its samples
            sums = np.matmul(taps.reshape(-1, c, per_sample).transpose(1, 0, 2),
                             values.reshape(-1, c, per_sample).transpose(1, 2, 0))  # fmt: skip
        else:
            key = (pixel[None, :] * taps.shape[0] + np.arange(taps.shape[0])[:, None]).ravel()
            sums = np.stack([np.bincount(key, (taps * v).ravel(), minlength=taps.shape[0] * c).reshape(c, -1)
                             for v in values], axis=2)  # fmt: skip
        # (pixel, tap, component), off-image columns zeroed
        sums *= self._splat_on
        # each tap's sums land on a shifted copy of the tile's pixel range (a fixed order of additions)
        acc = self._splat_sums
        size = acc.shape[0]
        for j, dy in enumerate(SPLAT_TAPS):  # five row taps
            for i, dx in enumerate(SPLAT_TAPS):  # five column taps
                first = self.start - self.splat_start + int(dy) * self._splat_width + int(dx)
                s0, s1 = max(0, -first), min(c, size - first)
                if s1 > s0:
                    acc[first + s0:first + s1] += sums[s0:s1, j * k5 + i]

    def add_coverage(self, pixel: np.ndarray, obj: np.ndarray, weight: np.ndarray) -> None:
        """Record each sample's primary object (n,) int32 (-1 background) at tile-local ``pixel``."""
        key = pixel.astype(np.int64) * (self.num_objects + 1) + (obj.astype(np.int64) + 1)
        if key.size == 0:
            return
        # samples of a pixel are mostly consecutive and mostly one object: reduce runs first (O(n))
        starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
        run_key = key[starts]
        run_w = np.add.reduceat(weight.astype(np.float64), starts)
        self._crypto.append((run_key, run_w))

    def coverage_ranks(self, ranks: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-``ranks`` objects per pixel by coverage.

        Returns
        -------
        ids : (count, ranks) int32
            Object indices, -1 where empty.
        coverage : (count, ranks) float32
            Weighted fraction of the pixel's samples, descending along the last axis.
        """
        ids = np.full((self.count, ranks), -1, dtype=np.int32)
        cov = np.zeros((self.count, ranks), dtype=np.float32)
        if not self._crypto:
            return ids, cov
        keys = np.concatenate([k for k, _ in self._crypto])
        ws = np.concatenate([w for _, w in self._crypto])
        uniq, inverse = np.unique(keys, return_inverse=True)
        wsum = np.bincount(inverse, ws, minlength=uniq.shape[0])
        pixel, obj = np.divmod(uniq, self.num_objects + 1)
        obj -= 1
        if self.splat_size is None:
            weight = self.weight
        else:  # the splatted weights reach other pixels: the pixel's own samples, background included
            weight = np.bincount(pixel, wsum, minlength=self.count)
        keep = obj >= 0
        pixel, obj, wsum = pixel[keep], obj[keep], wsum[keep]
        total = weight[pixel]
        frac = np.where(total > 0, wsum / np.where(total > 0, total, 1.0), 0.0)
        order = np.lexsort((obj, -frac, pixel))
        pixel, obj, frac = pixel[order], obj[order], frac[order]
        first = np.flatnonzero(np.concatenate([[True], pixel[1:] != pixel[:-1]]))
        group_start = np.repeat(first, np.diff(np.append(first, pixel.shape[0])))
        rank = np.arange(pixel.shape[0]) - group_start
        sel = rank < ranks
        ids[pixel[sel], rank[sel]] = obj[sel]
        cov[pixel[sel], rank[sel]] = frac[sel]
        return ids, cov


class FrameFilm:
    """The frame's AOV arrays, filled tile by tile (tiles cover disjoint pixel ranges).

    Parameters
    ----------
    width, height : int
    aovs : frozenset of str
        Requested AOVs (``config.AOV_NAMES``).
    ranks : int
        Coverage ranks.
    splat : bool
        The filter splats: beauty tiles' ``SPLAT_ARRAYS`` cover overlapping ranges
        (:func:`splat_range`) and are added in tile order (held until the tiles before them arrived).
    """

    def __init__(self, width: int, height: int, aovs: frozenset[str], ranks: int, splat: bool = False) -> None:
        self.width, self.height, self.aovs, self.ranks = width, height, aovs, ranks
        self.splat = splat
        self._next_splat = 0  # start of the next beauty tile to merge
        self._held: dict[int, tuple[int, dict]] = {}
        self._light: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # tile start -> light-path deposits
        num = width * height
        self.arrays: dict[str, np.ndarray] = {}
        if "beauty" in aovs:
            self.arrays["weight"] = np.zeros(num)
            self.arrays["rgb"] = np.zeros((num, 3))
            self.arrays["alpha"] = np.zeros(num)
        if "albedo" in aovs:
            self.arrays["albedo"] = np.zeros((num, 3))
            self.arrays["guide_normal"] = np.zeros((num, 3))
        if "crypto" in aovs:
            self.arrays["crypto_ids"] = np.full((num, ranks), -1, dtype=np.int32)
            self.arrays["crypto_coverage"] = np.zeros((num, ranks), dtype=np.float32)
        if aovs & {"object_id", "depth", "normal", "hits"}:
            self.arrays["object_id"] = np.full(num, -1, dtype=np.int32)
        if "hits" in aovs:
            self.arrays["prim"] = np.full(num, -1, dtype=np.int64)
            self.arrays["bary"] = np.zeros((num, 2), dtype=np.float32)
        if "depth" in aovs:
            self.arrays["depth"] = np.full(num, np.inf, dtype=np.float32)
        if "normal" in aovs:
            self.arrays["normal"] = np.zeros((num, 3), dtype=np.float32)

    def add(self, kind: str, start: int, count: int, tile_arrays: dict) -> None:
        """Copy one tile's arrays (pixels ``start .. start + count - 1``) into the frame."""
        sl = slice(start, start + count)
        splatted = {}
        if "light_pixel" in tile_arrays and "rgb" in self.arrays:  # caustic light paths' deposits, anywhere
            self._light[start] = (tile_arrays["light_pixel"], tile_arrays["light_rgb"])
        for name, values in tile_arrays.items():  # a handful of named arrays
            if self.splat and kind == "beauty" and name in SPLAT_ARRAYS:
                splatted[name] = values
            elif name in self.arrays:
                self.arrays[name][sl] = values
        if splatted:
            # a fixed order of additions where tiles' ranges overlap: the tile order, not the arrival order
            self._held[start] = (count, splatted)
            while self._next_splat in self._held:
                first = self._next_splat
                n, arrays = self._held.pop(first)
                lo, hi = splat_range(first, n, self.width, self.width * self.height)
                for name, values in arrays.items():  # a handful of named arrays
                    if name in self.arrays:
                        self.arrays[name][lo:hi] += values
                self._next_splat = first + n

    def result(self, object_masks: np.ndarray | None) -> dict:
        """Final images: beauty (h, w, 4) float32 (RGB and alpha), object_id, mask, depth, normal, coverage."""
        h, w = self.height, self.width
        a = self.arrays
        if self._held:
            raise RenderError(f"splatted beauty tiles from pixel {min(self._held)} on are missing tiles before them")
        out: dict = {}
        for start in sorted(self._light):  # the light paths' deposits, in tile order (any arrival order)
            pixel, rgb = self._light[start]
            for comp in range(3):  # three components
                a["rgb"][:, comp] += np.bincount(pixel, weights=rgb[:, comp], minlength=h * w)
        self._light.clear()
        if "beauty" in self.aovs:
            weight = a["weight"]
            inv = np.where(weight > 0, 1.0 / np.where(weight > 0, weight, 1.0), 0.0)
            beauty = np.zeros((h * w, 4), dtype=np.float32)
            beauty[:, :3] = a["rgb"] * inv[:, None]
            beauty[:, 3] = a["alpha"] * inv
            out["beauty"] = beauty.reshape(h, w, 4)
        if "albedo" in self.aovs:
            inv = np.where(a["weight"] > 0, 1.0 / np.where(a["weight"] > 0, a["weight"], 1.0), 0.0)
            out["albedo"] = (a["albedo"] * inv[:, None]).astype(np.float32).reshape(h, w, 3)
            normal = a["guide_normal"] * inv[:, None]
            length = np.linalg.norm(normal, axis=1, keepdims=True)
            normal = np.where(length > 0, normal / np.where(length > 0, length, 1.0), 0.0)
            out["guide_normal"] = normal.astype(np.float32).reshape(h, w, 3)
        if "crypto" in self.aovs:
            out["crypto_ids"] = a["crypto_ids"].reshape(h, w, self.ranks)
            out["crypto_coverage"] = a["crypto_coverage"].reshape(h, w, self.ranks)
        if "object_id" in self.aovs:
            oid = a["object_id"]
            out["object_id"] = oid.reshape(h, w)
            if object_masks is not None:
                masks = np.asarray(object_masks)
                if masks.dtype != np.uint64 or masks.ndim != 2:
                    raise RenderError(f"object_masks must be (k, m) uint64, got {masks.shape} {masks.dtype}")
                table = np.zeros((masks.shape[0] + 1, masks.shape[1]), dtype=np.uint64)
                table[:-1] = masks
                # never filtered: each pixel takes the words of its centre object; -1 -> the zero row
                out["mask"] = np.take(table, oid, axis=0).reshape(h, w, masks.shape[1])
        if "depth" in self.aovs:
            out["depth"] = a["depth"].reshape(h, w)
        if "normal" in self.aovs:
            out["normal"] = a["normal"].reshape(h, w, 3)
        if "hits" in self.aovs:
            out["prim"] = a["prim"].reshape(h, w)
            out["bary"] = a["bary"].reshape(h, w, 2)
        return out
