"""COCO RLE in numpy (tools/export/rle.py) against pycocotools' own encoder, byte for byte."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pycocotools import mask as mask_utils

from semantics_cli.tools.export.rle import counts_to_string, encode_labels, encode_mask

pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation doesn't accept a copy keyword")


def reference(labels: np.ndarray, value: int) -> dict:
    """pycocotools' RLE of ``labels == value`` (its encoder wants Fortran-ordered uint8)."""
    return mask_utils.encode(np.asfortranarray((labels == value).astype(np.uint8)))


def check(labels: np.ndarray, values) -> None:
    batch = encode_labels(labels, values)
    h, w = labels.shape
    for i, v in enumerate(values):  # loop over the values of the test image
        ref = reference(labels, v)
        assert batch.counts[i] == ref["counts"].decode("ascii"), v
        assert batch.segmentation(i)["size"] == [h, w] == list(ref["size"])
        assert batch.areas[i] == int(mask_utils.area(ref)) == int((labels == v).sum())
        np.testing.assert_array_equal(batch.bboxes[i], mask_utils.toBbox(ref))
        np.testing.assert_array_equal(mask_utils.decode(batch.segmentation(i)), labels == v)


@settings(max_examples=120, deadline=None)
@given(arrays(np.int32, st.tuples(st.integers(1, 24), st.integers(1, 24)), elements=st.integers(-1, 4)))
def test_random_label_images_match_pycocotools(labels):
    check(labels, [-1, 0, 1, 2, 3, 4, 9])  # 9 never occurs: the empty mask


def test_large_runs_need_several_groups_and_negative_deltas():
    # 1920x1080: counts up to 2 million (5 groups of 5 bits) and large negative differences
    rng = np.random.default_rng(3)
    labels = np.zeros((1080, 1920), np.uint32)
    labels[100:900, 200:1700] = 1
    labels[:, 1900:] = 2  # touches the last pixel: no trailing zeros
    labels[0, 0] = 3  # the first pixel: an empty leading zero run
    labels[rng.integers(0, 1080, 500), rng.integers(0, 1920, 500)] = 4  # many short runs
    check(labels, [0, 1, 2, 3, 4, 5])


def test_full_single_and_column_spanning_masks():
    check(np.ones((5, 7), np.uint8), [1, 0])
    one = np.zeros((6, 4), np.int64)
    one[5, 2] = 1
    check(one, [1])
    # a run that wraps from the bottom of column 1 to the top of column 2: bbox spans every row
    wrap = np.zeros((6, 4), np.int16)
    wrap[4:, 1] = 1
    wrap[:2, 2] = 1
    check(wrap, [1])
    assert encode_labels(wrap, [1]).bboxes[0].tolist() == [1, 0, 2, 6]


def test_encode_mask_and_the_string_packer():
    m = np.zeros((3, 3), bool)
    m[1, 1] = True
    assert encode_mask(m)["counts"] == reference(m.astype(np.int8), 1)["counts"].decode()
    # rleToString by hand: the first three counts as they are, then differences to the count two before;
    # 5 bits per group + 48: 4 -> '4'; 1 - 3 = -2 -> 0b11110 (sign bit 0x10 set, rest -1: last group) -> 30 + 48 = 'N'
    text, ends = counts_to_string(np.array([4, 1, 4, 1, 4, 5, 3, 2, 1]), np.array([0, 5]))
    assert text == b"41400" + b"532N" and ends.tolist() == [5, 9]
    # 40 = 0b1_01000: low group 8 | 0x20 (more) -> 88 'X', then 1 -> '1'
    assert counts_to_string(np.array([40]))[0] == b"X1"
    with pytest.raises(ValueError, match="distinct"):
        encode_labels(np.zeros((2, 2), np.int32), [1, 1])
    with pytest.raises(ValueError, match="2-D integer"):
        encode_labels(np.zeros((2, 2), np.float32), [1])
