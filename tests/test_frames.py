"""Frame specs and output-path patterns."""

import pytest

from semantics_cli.model.frames import (
    MAX_FRAMES,
    expand_pattern,
    format_frame,
    has_frame_placeholder,
    outside_range_warning,
    parse_frames,
)


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("1-5", [1, 2, 3, 4, 5]),
        ("1-10x3", [1, 4, 7, 10]),
        ("1-10:4", [1, 5, 9]),
        ("12", [12]),
        ("1,5,9", [1, 5, 9]),
        ("1-3,20-30x5", [1, 2, 3, 20, 25, 30]),
        ("-5--1", [-5, -4, -3, -2, -1]),
        ("-2-1", [-2, -1, 0, 1]),
        ("1.5", [1.5]),
        ("1-2x0.25", [1, 1.25, 1.5, 1.75, 2]),
        ("0-0.3x0.1", [0, 0.1, 0.2, 0.3]),
        (" 3 , 1 - 2 ", [3, 1, 2]),
        ("1-3,2,3,4", [1, 2, 3, 4]),
        ("-0", [0]),
    ],
)
def test_parse_frames(spec, expected):
    assert parse_frames(spec, 0, 100) == expected


def test_none_uses_the_stage_range():
    assert parse_frames(None, 1, 4) == [1, 2, 3, 4]
    assert parse_frames(None, 7, 7) == [7]
    assert parse_frames(None, 0.5, 2.5) == [0.5, 1.5, 2.5]


@pytest.mark.parametrize(
    "spec",
    [
        "",
        "  ",
        "a",
        "1-",
        "-",
        "1--",
        "1-5x0",
        "1-5x-1",
        "5-1",
        "1,,2",
        "1-5x2x3",
        "inf",
        "nan",
        "1e400",
        "1..2",
    ],
)
def test_malformed_specs_raise_one_line_value_errors(spec):
    with pytest.raises(ValueError) as info:
        parse_frames(spec, 0, 10)
    assert "\n" not in str(info.value)


def test_empty_stage_range_raises():
    with pytest.raises(ValueError, match="empty"):
        parse_frames(None, 10, 1)


def test_huge_ranges_are_refused_before_expanding():
    with pytest.raises(ValueError, match=str(MAX_FRAMES)):
        parse_frames(None, -1e7, 1e7)
    with pytest.raises(ValueError, match="20000001 frames"):
        parse_frames("-10000000-10000000", 0, 0)
    assert len(parse_frames(f"1-{MAX_FRAMES}", 0, 0)) == MAX_FRAMES


@pytest.mark.parametrize(
    ("t", "width", "expected"),
    [
        (12, 4, "0012"),
        (-5, 4, "-005"),
        (1.5, 4, "0001.5"),
        (-1.25, 4, "-001.25"),
        (123456, 4, "123456"),
        (0, 1, "0"),
    ],
)
def test_format_frame(t, width, expected):
    assert format_frame(t, width) == expected


@pytest.mark.parametrize(
    ("pattern", "frame", "expected"),
    [
        ("beauty.####.exr", 7, "beauty.0007.exr"),
        ("beauty.#.exr", 7, "beauty.7.exr"),
        ("f%04d.exr", 7, "f0007.exr"),
        ("f%d.exr", -3, "f-3.exr"),
        ("f%04d.exr", -3, "f-003.exr"),
        ("m.###.##.exr", 1.5, "m.001.50.exr"),
        ("a/####/b.####.exr", 2, "a/0002/b.0002.exr"),
        ("s.####.exr", 2.5, "s.0002.5.exr"),
        ("static.exr", 3, "static.exr"),
    ],
)
def test_expand_pattern(pattern, frame, expected):
    assert expand_pattern(pattern, frame) == expected
    assert has_frame_placeholder(pattern) == (pattern != "static.exr")


def test_pattern_is_consistent_with_printf_for_integers():
    for f in (-120, -1, 0, 3, 99999):
        assert expand_pattern("####", f) == "%04d" % f  # noqa: UP031 (printf is the reference)


# --------------------------------------------------------- outside the range
@pytest.mark.parametrize(
    "spec, authored, outside",
    [
        ("500-600", (1.0, 120.0), "101 of 101 frame(s) (500..600)"),
        ("118-122", (1.0, 120.0), "2 of 5 frame(s) (121..122)"),
        ("0", (1.0, 120.0), "1 of 1 frame(s) (0)"),
        ("1-120", (1.0, 120.0), None),  # both ends are inside
        ("1-2x0.25,120", (1.0, 120.0), None),
        ("119.5-120.5x0.5", (1.0, 120.0), "1 of 3 frame(s) (120.5)"),
        ("-5--1", (-10.0, -1.0), None),
        ("500-600", None, None),  # no authored range: every time code is as good as another
    ],
)
def test_frames_outside_the_authored_range_get_one_warning(spec, authored, outside):
    times = parse_frames(spec, 0.0, 0.0)
    w = outside_range_warning(spec, times, authored)
    if outside is None:
        assert w is None
        return
    assert outside in w and f"--frames {spec}:" in w and "\n" not in w
    assert f"time range {authored[0]:g}..{authored[1]:g}" in w


def test_the_stage_range_itself_never_warns():
    assert outside_range_warning(None, parse_frames(None, 1.0, 120.0), (1.0, 120.0)) is None
