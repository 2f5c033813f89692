"""`scenesem show`: the contact sheet from a real render."""

import numpy as np
import pytest

from semantics_cli.errors import DecodeError
from semantics_cli.io.images import read_image_any
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from semantics_cli.pipeline.sheet import _GLYPHS, contact_sheet, load_frame, stamp_numbers, write_sheet
from tests.conftest import TABLE


@pytest.fixture(scope="module")
def frame_exr(tmp_path_factory):
    d = tmp_path_factory.mktemp("show")
    enc = d / "t.usda"
    encode_scene(EncodeConfig(scene=TABLE, output=enc, bits=8, resolution=(160, 90), frames="1"))
    render_sequence(RenderJobConfig(scene=enc, output=str(d / "r.####.exr"), spp=1, max_depth=2, workers=1))
    return d / "r.0001.exr"


def test_sheet_panels(frame_exr, tmp_path):
    inp = load_frame(frame_exr)
    assert inp.grid is not None and (inp.grid.cols, inp.grid.rows) == (16, 8)
    sheet = contact_sheet(inp)
    assert sheet.shape == (2 * 90 + 4, 2 * 160 + 4, 3) and sheet.dtype == np.uint8
    ids = sheet[94:, :160]
    # the id panel shows one colour per visible object (plus black background)
    colours = np.unique(ids.reshape(-1, 3), axis=0)
    visible = np.unique(inp.object_id[inp.object_id >= 0])
    assert len(colours) >= min(len(visible), 3)
    out = tmp_path / "sheet.png"
    assert write_sheet(frame_exr, out) == (324, 184)
    px, info = read_image_any(out)
    assert px.shape[:2] == (184, 324)


def test_prim_highlight_and_errors(frame_exr, tmp_path):
    inp = load_frame(frame_exr)
    floor = next(k for k, p in inp.manifest.items() if p.endswith("Floor"))
    assert (inp.object_id == floor).any()
    plain = contact_sheet(inp)
    lit = contact_sheet(inp, prim=inp.manifest[floor])
    assert not np.array_equal(plain[94:, 164:], lit[94:, 164:])  # the grid panel is tinted
    assert np.array_equal(plain[:90, :160], lit[:90, :160])  # the beauty is not
    with pytest.raises(DecodeError, match="not in this frame"):
        contact_sheet(inp, prim="/No/Such")


def test_stamp_numbers_draws_digits():
    img = np.zeros((20, 40, 3), np.uint8)
    stamp_numbers(img, np.array([1, 20]), np.array([1, 1]), np.array([7, 10]), 1, (255, 0, 0))
    seven = (img[1:6, 1:4, 0] > 0)
    assert np.array_equal(seven, _GLYPHS[7])
    assert np.array_equal(img[1:6, 20:23, 0] > 0, _GLYPHS[1]) and np.array_equal(img[1:6, 24:27, 0] > 0, _GLYPHS[0])


def test_colour_maps_over_runs_equal_every_pixel():
    """on_runs gives what the per-pixel maps give, pixel for pixel (bits compared, -0.0 and NaN apart)."""
    from semantics_cli.frameblock.codec import preview_value
    from semantics_cli.pipeline.sheet import id_colours, on_runs, to_srgb8

    rng = np.random.default_rng(11)
    h, w = 23, 37
    runs = rng.integers(1, 9, size=h * w)
    ids = np.repeat(rng.integers(-1, 6, size=runs.size), runs)[: h * w].reshape(h, w)
    vals = np.array([0.0, -0.0, 0.002, 0.5, 1.0, 2.0, np.nan, np.inf], dtype=np.float32)
    prev = np.repeat(vals[rng.integers(0, vals.size, size=(runs.size, 3))], runs, axis=0)[: h * w].reshape(h, w, 3)
    codes = np.repeat(rng.integers(0, 2**16, size=(runs.size, 3)).astype(np.uint64), runs, axis=0)[: h * w]
    codes = codes.reshape(h, w, 3)
    assert np.array_equal(on_runs(id_colours, ids), id_colours(ids))
    assert np.array_equal(on_runs(to_srgb8, prev), to_srgb8(prev))
    p = on_runs(lambda c: preview_value(c, 16).astype(np.float32), codes)
    assert p.dtype == np.float32 and np.array_equal(p, preview_value(codes, 16).astype(np.float32))


@pytest.mark.parametrize("step", [1, 2, 3])
def test_averaged_downscale_is_the_mean(step):
    from semantics_cli.pipeline.sheet import _downscale

    img = np.random.default_rng(step).integers(0, 256, size=(17, 22, 3)).astype(np.uint8)
    h, w = (17 // step) * step, (22 // step) * step
    want = img[:h, :w].reshape(h // step, step, w // step, step, 3).mean(axis=(1, 3))
    got = _downscale(img, step, True)
    assert np.array_equal(got, want) and np.array_equal(got.astype(np.uint8), want.astype(np.uint8))
