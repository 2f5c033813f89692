"""The frameblock codec against the paper's numbers and its algebraic properties."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semantics_cli.errors import CodecError
from semantics_cli.frameblock.codec import BlockGrid, check_bits, preview_value, square_sections


def test_paper_grid_8_bits():
    g = BlockGrid(8, "seed", 1920, 1080)
    assert (g.cols, g.rows) == (16, 8)
    assert g.block_pixel_bounds([0]).tolist() == [[0, 0, 120, 135]]


def test_paper_grid_16_bits():
    g = BlockGrid(16, "seed", 1920, 1080)
    assert (g.cols, g.rows) == (32, 32)
    x0, y0, x1, y1 = g.block_pixel_bounds([0])[0]
    assert x1 - x0 == 60 and y1 - y0 in (33, 34)


def test_seed_bit_indices_match_paper_formula():
    n = 8
    g = BlockGrid(n, "seed", 1920, 1080)
    i, j = np.meshgrid(np.arange(g.rows), np.arange(g.cols), indexing="ij")
    r, gg, b = g.bit_indices(i, j)
    assert np.array_equal(r, j % n)
    assert np.array_equal(b, i % n)
    assert np.array_equal(gg, (i // (n // 2)) * 4 + j // (n // 2))
    assert gg.max() == n - 1


def test_figure8_disjunction():
    # an object straddling four sections at 8 bits: blocks rows 3..4, cols 3..4
    g = BlockGrid(8, "seed", 1920, 1080)
    blocks = [i * g.cols + j for i in (3, 4) for j in (3, 4)]
    r, gg, b = (int(v) for v in g.encode_blocks(blocks))
    assert r == (1 << 3) | (1 << 4)
    assert b == (1 << 3) | (1 << 4)
    assert gg == (1 << 0) | (1 << 1) | (1 << 4) | (1 << 5)
    assert g.decode_blocks(np.array([r, gg, b], dtype=np.uint64)).tolist() == sorted(blocks)


def test_ghosts_are_reported():
    # two far apart blocks in different rows and columns of one section pair
    g = BlockGrid(8, "seed", 1920, 1080)
    blocks = [0 * g.cols + 0, 1 * g.cols + 1]
    claimed = g.decode_blocks(g.encode_blocks(blocks))
    assert set(blocks) < set(claimed.tolist())
    covered = np.zeros((1, g.num_blocks), bool)
    covered[0, blocks] = True
    assert g.ghosts(covered)[0] == len(claimed) - 2


@pytest.mark.parametrize("bits", range(4, 65, 4))
@pytest.mark.parametrize("layout", ["seed", "square"])
def test_every_bit_count(bits, layout):
    g = BlockGrid(bits, layout, 1920, 1080)
    assert g.section_shape[0] * g.section_shape[1] == bits
    r, gg, b = g.block_bits
    assert int(r.max()) < bits and int(gg.max()) < bits and int(b.max()) < bits
    # every block has a distinct (r, g, b) triple: the code of one block decodes to itself
    triples = r * np.uint64(4096) + gg * np.uint64(64) + b
    assert np.unique(triples).size == g.num_blocks
    picks = np.arange(0, g.num_blocks, max(1, g.num_blocks // 97))
    singles = np.zeros((picks.size, g.num_blocks), dtype=bool)
    singles[np.arange(picks.size), picks] = True
    assert np.array_equal(g.decode(g.encode(singles)), singles)
    # the pixel rule covers the image without gaps, block sizes differ by at most 1
    assert g.col_edges[0] == 0 and g.col_edges[-1] == 1920
    assert np.ptp(np.diff(g.col_edges)) <= 1 and np.ptp(np.diff(g.row_edges)) <= 1
    if bits == 64:
        codes = g.encode(np.ones((1, g.num_blocks), bool))
        assert int(codes[0, 0]) == 2**64 - 1


def test_pixel_rule_matches_bounds():
    g = BlockGrid(12, "seed", 1000, 777)
    img = g.pixel_block_image
    bounds = g.block_pixel_bounds(np.arange(g.num_blocks))
    area = (bounds[:, 2] - bounds[:, 0]) * (bounds[:, 3] - bounds[:, 1])
    assert np.array_equal(np.bincount(img.ravel(), minlength=g.num_blocks), area)
    ys, xs = np.divmod(np.arange(1000 * 777), 1000)
    assert np.array_equal(g.pixel_block(xs, ys), img.ravel())


def test_square_layout_is_squarer():
    for bits in (12, 24, 48):
        seed = BlockGrid(bits, "seed", 1920, 1080)
        sq = BlockGrid(bits, "square", 1920, 1080)

        def skew(g):
            return abs(np.log((1920 / g.cols) / (1080 / g.rows)))

        assert skew(sq) <= skew(seed) + 1e-12
    assert square_sections(16, 1000, 1000) == (4, 4)
    assert square_sections(8, 4000, 1000) == (1, 8) or square_sections(8, 4000, 1000) == (2, 4)


@pytest.mark.parametrize("bits", [0, 3, 6, 68, 128, -4])
def test_refuses_bad_bits(bits):
    with pytest.raises(CodecError, match="multiple of 4"):
        check_bits(bits)


def test_refuses_grid_larger_than_image():
    with pytest.raises(CodecError, match="more than the"):
        BlockGrid(64, "seed", 100, 100)
    g = BlockGrid(8, "seed", 16, 8)  # one pixel per block is fine
    assert g.block_pixel_bounds([g.num_blocks - 1]).tolist() == [[15, 7, 16, 8]]


def test_preview_value():
    assert preview_value(np.uint64(255), 8) == 1.0
    assert preview_value(np.uint64(0), 16) == 0.0


@st.composite
def grids_and_sets(draw):
    bits = draw(st.sampled_from([4, 8, 12, 16, 32, 64]))
    layout = draw(st.sampled_from(["seed", "square"]))
    g = BlockGrid(bits, layout, 1920, 1080)
    blocks = draw(st.lists(st.integers(0, g.num_blocks - 1), min_size=0, max_size=40))
    return g, blocks


@settings(max_examples=150, deadline=None)
@given(grids_and_sets())
def test_decode_is_superset(gs):
    g, blocks = gs
    claimed = set(g.decode_blocks(g.encode_blocks(blocks)).tolist())
    assert set(blocks) <= claimed


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_rectangle_inside_one_section_is_exact(data):
    bits = data.draw(st.sampled_from([4, 8, 16, 24, 64]))
    layout = data.draw(st.sampled_from(["seed", "square"]))
    g = BlockGrid(bits, layout, 1920, 1080)
    h = g.section_size
    si = data.draw(st.integers(0, g.section_shape[0] - 1))
    sj = data.draw(st.integers(0, g.section_shape[1] - 1))
    i0 = data.draw(st.integers(0, h - 1))
    i1 = data.draw(st.integers(i0, h - 1))
    j0 = data.draw(st.integers(0, h - 1))
    j1 = data.draw(st.integers(j0, h - 1))
    blocks = [(si * h + i) * g.cols + sj * h + j for i in range(i0, i1 + 1) for j in range(j0, j1 + 1)]
    assert g.decode_blocks(g.encode_blocks(blocks)).tolist() == sorted(blocks)
