"""The frameblock codec: screen grid, bit indices, encode and decode.

The screen is cut into ``rows x cols`` blocks. With ``n`` bits per channel every
block (row i, column j) owns three bit indices:

* ``r = j mod n`` (column bit),
* ``b = i mod n`` (row bit),
* ``g`` = the index of its *section*, a tile of (n/2) x (n/2) blocks.

An object's code is the bitwise OR of ``(1 << r, 1 << g, 1 << b)`` over every block
it covers. Decoding claims every block whose three bits are all set in the code:
a superset of the covered blocks whenever the object spans more than one row or
column pattern ("ghost" blocks). Ghosts are counted and reported, never hidden.

Layouts
-------
``seed`` (the paper's, section IV.A): ``cols = 2n``, ``rows = n*n/8``; sections form a
grid of 4 columns x n/4 rows, ``g = floor(i / (n/2)) * 4 + floor(j / (n/2))``.
At 1920x1080, n = 8 gives 16 x 8 blocks of 120 x 135 px, n = 16 gives 32 x 32.

``square``: the same r/b rule inside sections of (n/2) x (n/2) blocks, but the n
sections are arranged as ``section_rows x section_cols`` (a factorisation of n)
whose shape is closest to the image aspect, so blocks are as square as the
factorisation allows; ``g = section_row * section_cols + section_col``.

Pixel -> block rule
-------------------
Every pixel belongs to exactly one block (no unassigned strip, unlike the paper):
column ``j = (x * cols) // width`` and row ``i = (y * rows) // height``. Block j therefore
spans the pixels ``ceil(j * width / cols) <= x < ceil((j + 1) * width / cols)``; the
leftover pixels are spread so that block sizes differ by at most one pixel.
A continuous pixel coordinate u (0 <= u < width) lies in the block of pixel floor(u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from semantics_cli.errors import CodecError

LAYOUTS = ("seed", "square")
#: Objects encoded or decoded at once (a million objects' words at once would take gigabytes).
_ROWS = 1 << 15
MIN_BITS = 4
MAX_BITS = 64


def check_bits(bits: int) -> None:
    """Raise CodecError unless ``bits`` is a multiple of 4 within 4..64."""
    if not isinstance(bits, int | np.integer) or bits % 4 != 0 or not MIN_BITS <= bits <= MAX_BITS:
        raise CodecError(f"--bits must be a multiple of 4 between {MIN_BITS} and {MAX_BITS}, got {bits}")


def square_sections(bits: int, width: int, height: int) -> tuple[int, int]:
    """Arrange ``bits`` sections as (rows, cols) with blocks closest to square.

    Sections hold (bits/2) x (bits/2) blocks, so a block's aspect is
    ``(width / section_cols) / (height / section_rows)``; the factorisation of
    ``bits`` minimising ``|log(block aspect)|`` wins (ties: more columns).
    """
    best: tuple[float, int, int] | None = None
    for srows in range(1, bits + 1):
        if bits % srows:
            continue
        scols = bits // srows
        score = abs(math.log((width / scols) / (height / srows)))
        key = (round(score, 12), -scols, srows)
        if best is None or key < best:
            best = key
    assert best is not None
    srows = best[2]
    return srows, bits // srows


@dataclass(frozen=True)
class BlockGrid:
    """The frameblock grid of one encoding.

    Attributes
    ----------
    bits : int
        Bits per channel n (multiple of 4, 4..64).
    layout : str
        ``"seed"`` or ``"square"``.
    width, height : int
        Image resolution in pixels.
    """

    bits: int
    layout: str
    width: int
    height: int

    def __post_init__(self) -> None:
        check_bits(self.bits)
        if self.layout not in LAYOUTS:
            raise CodecError(f"--layout must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        if self.width < 1 or self.height < 1:
            raise CodecError(f"resolution must be positive, got {self.width}x{self.height}")
        if self.cols > self.width or self.rows > self.height:
            raise CodecError(
                f"{self.bits} bits with layout {self.layout} need {self.cols}x{self.rows} blocks, "
                f"more than the {self.width}x{self.height} pixels: use fewer bits or a larger resolution"
            )

    # ------------------------------------------------------------------ shape
    @cached_property
    def section_shape(self) -> tuple[int, int]:
        """(section_rows, section_cols), their product is ``bits``."""
        if self.layout == "seed":
            return self.bits // 4, 4
        return square_sections(self.bits, self.width, self.height)

    @property
    def section_size(self) -> int:
        """Blocks along each side of a section (n/2)."""
        return self.bits // 2

    @property
    def rows(self) -> int:
        return self.section_shape[0] * self.section_size

    @property
    def cols(self) -> int:
        return self.section_shape[1] * self.section_size

    @property
    def num_blocks(self) -> int:
        return self.rows * self.cols

    # ------------------------------------------------------------ bit indices
    @cached_property
    def block_rows(self) -> np.ndarray:
        """(num_blocks,) int64: row i of each block index i * cols + j."""
        return np.arange(self.num_blocks, dtype=np.int64) // self.cols

    @cached_property
    def block_cols(self) -> np.ndarray:
        """(num_blocks,) int64: column j of each block."""
        return np.arange(self.num_blocks, dtype=np.int64) % self.cols

    def bit_indices(self, i: np.ndarray, j: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bit indices (r, g, b) of blocks (i, j); arrays of int64, same shape."""
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        half = self.section_size
        r = j % self.bits
        b = i % self.bits
        g = (i // half) * self.section_shape[1] + (j // half)
        return r, g, b

    @cached_property
    def block_bits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per block index: (r, g, b) bit indices, each (num_blocks,) uint64."""
        r, g, b = self.bit_indices(self.block_rows, self.block_cols)
        return r.astype(np.uint64), g.astype(np.uint64), b.astype(np.uint64)

    # ------------------------------------------------------------ pixel rule
    @cached_property
    def col_edges(self) -> np.ndarray:
        """(cols + 1,) int64: first pixel column of each block, then ``width``."""
        j = np.arange(self.cols + 1, dtype=np.int64)
        return (j * self.width + self.cols - 1) // self.cols

    @cached_property
    def row_edges(self) -> np.ndarray:
        """(rows + 1,) int64: first pixel row of each block, then ``height``."""
        i = np.arange(self.rows + 1, dtype=np.int64)
        return (i * self.height + self.rows - 1) // self.rows

    def pixel_block(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Block index of integer pixels (x, y); int64 array."""
        x = np.asarray(x, dtype=np.int64)
        y = np.asarray(y, dtype=np.int64)
        return ((y * self.rows) // self.height) * self.cols + (x * self.cols) // self.width

    @cached_property
    def pixel_block_image(self) -> np.ndarray:
        """(height, width) int64: block index of every pixel."""
        ci = (np.arange(self.width, dtype=np.int64) * self.cols) // self.width
        ri = (np.arange(self.height, dtype=np.int64) * self.rows) // self.height
        return ri[:, None] * self.cols + ci[None, :]

    @cached_property
    def block_pixel_counts(self) -> np.ndarray:
        """(num_blocks,) int64: pixels of every block (blocks are rectangles of the row and column edges)."""
        heights = np.diff(self.row_edges).astype(np.int64)
        widths = np.diff(self.col_edges).astype(np.int64)
        return (heights[:, None] * widths[None, :]).reshape(-1)

    def block_pixel_bounds(self, blocks: np.ndarray) -> np.ndarray:
        """(n, 4) int64 ``x0, y0, x1, y1`` (exclusive upper) of block indices."""
        blocks = np.asarray(blocks, dtype=np.int64)
        i, j = blocks // self.cols, blocks % self.cols
        return np.stack(
            [self.col_edges[j], self.row_edges[i], self.col_edges[j + 1], self.row_edges[i + 1]], axis=-1
        )

    def col_of(self, u: np.ndarray) -> np.ndarray:
        """Block column of continuous x coordinates (clamped to the grid)."""
        px = np.clip(np.floor(np.asarray(u, dtype=np.float64)), 0, self.width - 1).astype(np.int64)
        return (px * self.cols) // self.width

    def row_of(self, v: np.ndarray) -> np.ndarray:
        """Block row of continuous y coordinates (clamped to the grid)."""
        py = np.clip(np.floor(np.asarray(v, dtype=np.float64)), 0, self.height - 1).astype(np.int64)
        return (py * self.rows) // self.height

    # ------------------------------------------------------------ encode/decode
    def encode(self, covered: np.ndarray) -> np.ndarray:
        """OR the block bits of each object's covered blocks.

        Parameters
        ----------
        covered : (k, num_blocks) bool
            Block coverage per object.

        Returns
        -------
        codes : (k, 3) uint64
            ``r, g, b`` code of every object (0 for objects covering nothing).
        """
        covered = np.asarray(covered, dtype=bool)
        if covered.ndim == 1:
            covered = covered[None, :]
        one = np.uint64(1)
        out = np.zeros((covered.shape[0], 3), dtype=np.uint64)
        for start in range(0, covered.shape[0], _ROWS):  # chunks of objects: the words stay small
            rows = covered[start:start + _ROWS]
            for c, bit in enumerate(self.block_bits):
                # each block's single-bit word, zero where not covered, OR-reduced per object
                words = np.where(rows, one << bit[None, :], np.uint64(0))
                out[start:start + _ROWS, c] = np.bitwise_or.reduce(words, axis=1)
        return out

    def encode_blocks(self, blocks: np.ndarray) -> np.ndarray:
        """(3,) uint64 code of one list of block indices."""
        covered = np.zeros(self.num_blocks, dtype=bool)
        covered[np.asarray(blocks, dtype=np.int64)] = True
        return self.encode(covered)[0]

    def decode(self, codes: np.ndarray) -> np.ndarray:
        """Blocks claimed by codes: every block whose r, g and b bits are all set.

        Parameters
        ----------
        codes : (k, 3) uint64

        Returns
        -------
        claimed : (k, num_blocks) bool
        """
        codes = np.asarray(codes, dtype=np.uint64).reshape(-1, 3)
        one = np.uint64(1)
        claimed = np.ones((codes.shape[0], self.num_blocks), dtype=bool)
        for start in range(0, codes.shape[0], _ROWS):  # chunks of objects: the shifted words stay small
            rows = slice(start, start + _ROWS)
            for c, bit in enumerate(self.block_bits):
                claimed[rows] &= ((codes[rows, c : c + 1] >> bit[None, :]) & one).astype(bool)
        return claimed

    def decode_blocks(self, code: np.ndarray) -> np.ndarray:
        """Sorted block indices claimed by one (3,) code."""
        return np.flatnonzero(self.decode(np.asarray(code).reshape(1, 3))[0])

    def ghosts(self, covered: np.ndarray) -> np.ndarray:
        """(k,) int64: ghost blocks per object (claimed by its code, not covered)."""
        covered = np.asarray(covered, dtype=bool).reshape(-1, self.num_blocks)
        out = np.zeros(covered.shape[0], dtype=np.int64)
        for start in range(0, covered.shape[0], _ROWS):  # chunks of objects
            rows = covered[start:start + _ROWS]
            out[start:start + _ROWS] = (self.decode(self.encode(rows)) & ~rows).sum(axis=1)
        return out

    def describe(self) -> dict:
        """Plain-data description (for layer metadata and JSON)."""
        bw = self.width / self.cols
        bh = self.height / self.rows
        return {
            "bits": self.bits,
            "layout": self.layout,
            "width": self.width,
            "height": self.height,
            "cols": self.cols,
            "rows": self.rows,
            "section_rows": self.section_shape[0],
            "section_cols": self.section_shape[1],
            "block_width": bw,
            "block_height": bh,
        }


def preview_value(code: np.ndarray, bits: int) -> np.ndarray:
    """The paper's shader colour ``code / (2**bits - 1)`` (Appendix A) as float64."""
    return np.asarray(code, dtype=np.float64) / float(2**bits - 1)
