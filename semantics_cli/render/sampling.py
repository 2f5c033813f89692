"""Sample derivation and warps.

Every random number the renderer uses is a pure function of
``(seed, frame_index, pixel_index, sample_index, dimension)``, so a path gets
the same numbers whichever batch, tile, worker or compaction order it is
traced in (pbrt's ``StartPixelSample``). There is no RNG state at all.

Two generators, both counter based (integer mixing in numpy uint32/uint64):

* **Owen-scrambled Sobol (0,2)-sequence** for the dimension pairs that matter
  most for noise: the pixel-filter offset and, at the first hit, the light
  sample and the BSDF sample. This is
  Burley's "Practical hash-based Owen scrambling" (JCGT 2020): the sample
  index is shuffled with a per-pixel, per-pair nested uniform scramble (so
  each pair of dimensions is decorrelated from the others: "padding"), the
  first two Sobol dimensions are evaluated, and each coordinate is
  Owen-scrambled with its own hash-derived seed (Laine-Karras permutation).
  Any power-of-two prefix of a pixel's samples is stratified in every
  elementary interval.
* **Hashed uniforms** for all other pairs: ``splitmix64`` finaliser of
  ``(pixel << 32 | sample) ^ key(seed, frame, pair)``; one 64-bit hash gives
  two 24-bit uniforms.

Warps map uniforms in [0, 1)^2 to directions in a local frame where the
surface normal is +Z; ``orthonormal_basis`` builds that frame (Duff et al.
2017, branchless).
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render import kernels, vec

_U32 = np.uint32
_U64 = np.uint64
_INV_2_24 = np.float32(1.0 / (1 << 24))

#: Pair index of the pixel-filter offset (camera rays).
PAIR_FILTER = 0
#: Pairs drawn at each bounce: light position, BSDF direction, (light select, lobe select), (roulette, spare).
PAIRS_PER_BOUNCE = 4
PAIR_LIGHT, PAIR_BSDF, PAIR_SELECT, PAIR_ROULETTE = range(PAIRS_PER_BOUNCE)
#: Pairs that use Owen-scrambled Sobol (the rest are hashed): the filter offset and the first hit's
#: light and BSDF samples (direct lighting: the noise that stratification reduces most).
SOBOL_PAIRS = frozenset({PAIR_FILTER, 1 + PAIR_LIGHT, 1 + PAIR_BSDF})


def pair_index(bounce: int, which: int) -> int:
    """Index of dimension pair ``which`` (``PAIR_LIGHT`` ...) at path vertex ``bounce`` (0 = first hit)."""
    return 1 + bounce * PAIRS_PER_BOUNCE + which


# ------------------------------------------------------------------ integer mixing
def mix_python(*values: int) -> int:
    """Mix Python integers into one 64-bit key (splitmix64 chained); for per-batch constants."""
    h = 0x9E3779B97F4A7C15
    for v in values:
        h = (h ^ (int(v) & 0xFFFFFFFFFFFFFFFF)) & 0xFFFFFFFFFFFFFFFF
        h = (h + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF
        h = ((h ^ (h >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
        h = ((h ^ (h >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
        h ^= h >> 31
    return h


def mix64(x: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser, a bijection on uint64 (new array)."""
    x = x ^ (x >> _U64(30))
    x *= _U64(0xBF58476D1CE4E5B9)
    x ^= x >> _U64(27)
    x *= _U64(0x94D049BB133111EB)
    x ^= x >> _U64(31)
    return x


def mix32(x: np.ndarray) -> np.ndarray:
    """``lowbias32`` (C. Wellons), a bijection on uint32 (new array)."""
    x = x ^ (x >> _U32(16))
    x *= _U32(0x7FEB352D)
    x ^= x >> _U32(15)
    x *= _U32(0x846CA68B)
    x ^= x >> _U32(16)
    return x


def _reverse_bits32(x: np.ndarray) -> np.ndarray:
    x = ((x >> _U32(1)) & _U32(0x55555555)) | ((x & _U32(0x55555555)) << _U32(1))
    x = ((x >> _U32(2)) & _U32(0x33333333)) | ((x & _U32(0x33333333)) << _U32(2))
    x = ((x >> _U32(4)) & _U32(0x0F0F0F0F)) | ((x & _U32(0x0F0F0F0F)) << _U32(4))
    x = ((x >> _U32(8)) & _U32(0x00FF00FF)) | ((x & _U32(0x00FF00FF)) << _U32(8))
    return (x >> _U32(16)) | (x << _U32(16))


def _laine_karras(x: np.ndarray, seed: np.ndarray) -> np.ndarray:
    x = x + seed
    x ^= x * _U32(0x6C50B47C)
    x ^= x * _U32(0xB82F1E52)
    x ^= x * _U32(0xC7AFE638)
    x ^= x * _U32(0x8D22F6E6)
    return x


def _sobol1_tables() -> np.ndarray:
    """(4, 256) uint32: bit-reversed XOR of the 2nd Sobol dimension's direction numbers per index byte.

    Bit reversal is linear over XOR, so ``reverse_bits(sobol1(i))`` is the XOR of
    the reversed direction numbers; storing them reversed saves a reversal.
    """
    v = np.zeros(32, dtype=np.uint64)
    v[0] = 1 << 31
    for i in range(1, 32):
        v[i] = v[i - 1] ^ (v[i - 1] >> np.uint64(1))
    tables = np.zeros((4, 256), dtype=np.uint32)
    byte = np.arange(256)
    for k in range(4):
        acc = np.zeros(256, dtype=np.uint64)
        for bit in range(8):
            acc ^= np.where((byte >> bit) & 1, v[8 * k + bit], np.uint64(0))
        tables[k] = acc.astype(np.uint32)
    return _reverse_bits32(tables)


_SOBOL1_REVERSED = _sobol1_tables()
#: The same direction numbers one per index bit (the compiled kernels' form): bit ``b`` is table ``b // 8``'s
#: entry ``1 << (b % 8)``.
_SOBOL1_BITS = np.array([_SOBOL1_REVERSED[b // 8, 1 << (b % 8)] for b in range(32)], dtype=np.uint64)


def _sobol1_reversed(index: np.ndarray) -> np.ndarray:
    """``reverse_bits(sobol1(index))`` for uint32 indices."""
    t = _SOBOL1_REVERSED
    return (
        np.take(t[0], index & _U32(0xFF))
        ^ np.take(t[1], (index >> _U32(8)) & _U32(0xFF))
        ^ np.take(t[2], (index >> _U32(16)) & _U32(0xFF))
        ^ np.take(t[3], index >> _U32(24))
    )


def _to_unit(x32: np.ndarray) -> np.ndarray:
    """uint32 fixed point -> float32 in [0, 1) using the top 24 bits (exact)."""
    return (x32 >> _U32(8)).astype(np.float32) * _INV_2_24


# ------------------------------------------------------------------ the sampler
class PathSampler:
    """Deterministic 2-D samples for paths identified by (pixel, sample).

    Parameters
    ----------
    seed : int
        User seed.
    frame_index : int
        Frame number; different frames get decorrelated noise.
    """

    def __init__(self, seed: int, frame_index: int) -> None:
        self.seed = int(seed)
        self.frame_index = int(frame_index)

    def _pair_key(self, pair: int) -> int:
        return mix_python(self.seed, self.frame_index, pair)

    def sobol_key(self, pair: int) -> tuple[np.uint64, np.ndarray]:
        """What ``kernels`` need to draw Sobol pair ``pair``: its key's low 32 bits and the direction numbers."""
        return _U64(self._pair_key(pair) & 0xFFFFFFFF), _SOBOL1_BITS

    @staticmethod
    def path_keys(pixel_index: np.ndarray, sample_index: np.ndarray) -> np.ndarray:
        """(n,) uint64 ``pixel << 32 | sample``: the identity of each path (unique per frame)."""
        return (pixel_index.astype(np.uint64) << _U64(32)) | sample_index.astype(np.uint64)

    def get2d(self, pair: int, path_keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Two uniforms in [0, 1) for dimension pair ``pair`` of each path.

        Parameters
        ----------
        pair : int
            Dimension pair (``PAIR_FILTER`` or ``pair_index(bounce, which)``).
        path_keys : (n,) uint64
            From :meth:`path_keys`.

        Returns
        -------
        u0, u1 : (n,) float32
        """
        key = self._pair_key(pair)
        if kernels.ACTIVE:
            keys = np.ascontiguousarray(path_keys, dtype=np.uint64)
            if pair in SOBOL_PAIRS:
                return kernels.sobol2d(keys, _U64(key & 0xFFFFFFFF), _SOBOL1_BITS)
            return kernels.hashed2d(keys, _U64(key))
        if pair in SOBOL_PAIRS:
            pixel = (path_keys >> _U64(32)).astype(np.uint32)
            sample = (path_keys & _U64(0xFFFFFFFF)).astype(np.uint32)
            seed = mix32(pixel ^ _U32(key & 0xFFFFFFFF))
            # shuffled index: nested uniform scramble of the sample index
            index = _reverse_bits32(_laine_karras(_reverse_bits32(sample), seed))
            # Owen-scrambled Sobol dimensions 0 (= reversed index) and 1; each scramble is
            # reverse(LK(reverse(value))), and reverse(sobol0(index)) is the index itself
            seed_x = mix32(seed ^ _U32(0x68BC21EB))
            seed_y = mix32(seed_x ^ _U32(0x02E5BE93))
            x = _reverse_bits32(_laine_karras(index, seed_x))
            y = _reverse_bits32(_laine_karras(_sobol1_reversed(index), seed_y))
            return _to_unit(x), _to_unit(y)
        h = mix64(path_keys ^ _U64(key))
        u0 = (h >> _U64(40)).astype(np.float32) * _INV_2_24
        u1 = ((h >> _U64(8)) & _U64(0xFFFFFF)).astype(np.float32) * _INV_2_24
        return u0, u1


# ------------------------------------------------------------------ frames
def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent and bitangent completing unit normals ``n`` (3, m) to a right-handed frame.

    Duff et al., "Building an orthonormal basis, revisited" (JCGT 2017).

    Returns
    -------
    t, b : (3, m), same dtype as ``n``
        ``t x b = n``.
    """
    nx, ny, nz = n[0], n[1], n[2]
    one = n.dtype.type(1.0)
    sign = np.where(nz >= 0, one, -one)
    a = -one / (sign + nz)
    b_ = nx * ny * a
    t = np.stack([one + sign * nx * nx * a, sign * b_, -sign * nx])
    b = np.stack([b_, sign + ny * ny * a, -ny])
    return t, b


def to_local(v: np.ndarray, t: np.ndarray, b: np.ndarray, n: np.ndarray) -> np.ndarray:
    """World vectors (3, m) -> local frame coordinates (3, m) (the normal is +Z)."""
    return np.stack([vec.dot(v, t), vec.dot(v, b), vec.dot(v, n)])


def to_world(v: np.ndarray, t: np.ndarray, b: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Local frame vectors (3, m) -> world (3, m)."""
    out = t * v[0]
    out += b * v[1]
    out += n * v[2]
    return out


# ------------------------------------------------------------------ warps
def cosine_hemisphere(u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
    """Cosine-weighted directions (3, m) float32 about +Z (polar map); pdf = z / pi."""
    r = np.sqrt(u0)
    phi = np.float32(2.0 * np.pi) * u1
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(np.float32(0.0), np.float32(1.0) - u0))])


def uniform_cone(u0: np.ndarray, u1: np.ndarray, one_minus_cos_max: np.ndarray | float) -> np.ndarray:
    """Uniform directions (3, m) float32 in the cone about +Z given ``1 - cos(theta_max)``.

    ``1 - cos(theta)`` is carried instead of ``cos(theta)``, so tiny cones (the
    sun's 0.0046 rad) keep their shape in float32; pdf = 1 / (2 pi (1 - cos theta_max)).
    """
    omc = u0 * np.asarray(one_minus_cos_max, dtype=np.float32)  # 1 - cos(theta)
    sin_t = np.sqrt(np.maximum(np.float32(0.0), omc * (np.float32(2.0) - omc)))
    phi = np.float32(2.0 * np.pi) * u1
    return np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), np.float32(1.0) - omc])


def concentric_disk(u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shirley-Chiu concentric map of [0, 1)^2 onto the unit disk; returns x, y (m,) float64."""
    a = 2.0 * np.asarray(u0, dtype=np.float64) - 1.0
    b = 2.0 * np.asarray(u1, dtype=np.float64) - 1.0
    first = np.abs(a) > np.abs(b)
    r = np.where(first, a, b)
    safe_a = np.where(a == 0.0, 1.0, a)
    safe_b = np.where(b == 0.0, 1.0, b)
    phi = np.where(first, (np.pi / 4.0) * (b / safe_a), (np.pi / 2.0) - (np.pi / 4.0) * (a / safe_b))
    phi = np.where((a == 0.0) & (b == 0.0), 0.0, phi)
    return r * np.cos(phi), r * np.sin(phi)


def power_heuristic(pdf_a: np.ndarray, pdf_b: np.ndarray) -> np.ndarray:
    """Veach's power heuristic (beta = 2) weight of strategy a: a^2 / (a^2 + b^2); 0 where both are 0."""
    a2 = pdf_a * pdf_a
    den = a2 + pdf_b * pdf_b
    return np.where(den > 0, a2 / np.where(den > 0, den, 1.0), 0.0).astype(np.float32, copy=False)
