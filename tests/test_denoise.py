"""The albedo AOV, Intel Open Image Denoise on the beauty, and `--denoise` with and without the extra."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from semantics_cli.io.exr import read_exr
from semantics_cli.model import aovs
from semantics_cli.model.scene import Light, Material
from semantics_cli.render import RenderConfig, render_frame
from semantics_cli.render import testscenes as ts
from semantics_cli.render.denoise import EXTRA, denoise_beauty
from tests.conftest import ROOT, TABLE

SCENESEM = str(Path(sys.executable).with_name("scenesem"))


def _two_quads(glass: bool):
    """A red Lambert wall filling the left half of the view, a grey metal (or glass) wall the right half."""
    left = ts.quad(2.0, 2.0).transformed(ts.translate(-1.0, 0.0, 0.0))
    right = ts.quad(2.0, 2.0).transformed(ts.translate(1.0, 0.0, 0.0))
    red = Material(path="/m/red", diffuse_color=(0.7, 0.2, 0.1), roughness=1.0)
    other = ts.GLASS_CLEAR if glass else Material(path="/m/metal", diffuse_color=(0.5, 0.6, 0.7), metallic=1.0)
    sun = Light("/sun", "distant", np.eye(4), (1.0, 1.0, 1.0))
    frame = ts.frame_from_meshes([left, right], materials=[red, other], material_index=[0, 1], lights=[sun])
    # orthographic, looking down -Z at the walls: every sample of a pixel away from x = 0 hits one wall
    camera = ts.look_at_camera((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), width=32, height=16,
                               orthographic_height=1.0)
    return frame, camera


@pytest.mark.parametrize("glass", [False, True])
def test_albedo_and_guide_normal_are_the_first_hit_materials(glass):
    frame, camera = _two_quads(glass)
    res = render_frame(frame, camera, RenderConfig(spp=8, max_depth=2, aovs={"beauty", "albedo"}, filter="box"))
    assert res.albedo.shape == (16, 32, 3) and res.guide_normal.shape == (16, 32, 3)
    left, right = res.albedo[:, :14], res.albedo[:, 18:]
    # UsdPreviewSurface, metallic 0, ior 1.5: diffuse = base colour, specular f0 = ((1.5 - 1) / (1.5 + 1))^2 = 0.04
    np.testing.assert_allclose(left, np.broadcast_to([0.74, 0.24, 0.14], left.shape), atol=1e-6)
    # metal: diffuse 0 (metallic 1), specular reflectance = base colour; glass: white
    want = [1.0, 1.0, 1.0] if glass else [0.5, 0.6, 0.7]
    np.testing.assert_allclose(right, np.broadcast_to(want, right.shape), atol=1e-6)
    # the walls face +Z, the camera looks down -Z: the shading normal faces the camera
    np.testing.assert_allclose(res.guide_normal, np.broadcast_to([0.0, 0.0, 1.0], res.guide_normal.shape), atol=1e-6)
    # the beauty itself does not depend on whether the guides were kept
    plain = render_frame(frame, camera, RenderConfig(spp=8, max_depth=2, aovs={"beauty"}, filter="box"))
    assert np.array_equal(plain.beauty, res.beauty)


def test_albedo_is_zero_where_every_sample_misses():
    frame, camera = _two_quads(False)
    camera = ts.look_at_camera((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), width=32, height=16,
                               orthographic_height=4.0)  # the walls cover |x| <= 2, |y| <= 1: a wider view
    res = render_frame(frame, camera, RenderConfig(spp=4, max_depth=1, aovs={"beauty", "albedo"}, filter="box"))
    assert np.all(res.albedo[0] == 0.0) and np.all(res.guide_normal[0] == 0.0)  # top row: above the walls
    assert np.all(res.beauty[0, :, 3] == 0.0)


def _rel_rmse(img, ref, keep):
    return float(np.sqrt(np.mean(((img - ref) ** 2)[keep])) / ref[keep].mean())


def test_denoising_a_4spp_render_brings_it_closer_to_a_256spp_reference():
    frame, camera = ts.table_frame(0.0), ts.table_camera(80, 48)

    def render(spp, seed):
        return render_frame(frame, camera, RenderConfig(spp=spp, seed=seed, max_depth=3, aovs={"beauty", "albedo"}))

    ref = render(256, 7).beauty[..., :3]
    noisy = render(4, 1)
    # the visible bulb (radiance ~30, a few pixels) is left out: blurring it would dominate the error
    bright = ref.max(axis=2) > 2.0
    for _ in range(2):
        bright = bright | np.roll(bright, 1, 0) | np.roll(bright, -1, 0) | np.roll(bright, 1, 1) | np.roll(bright, -1, 1)
    keep = ~bright
    assert keep.mean() > 0.95
    raw = noisy.beauty[..., :3]
    out = denoise_beauty(raw, noisy.albedo, noisy.guide_normal)
    assert out.shape == raw.shape and out.dtype == np.float32 and np.isfinite(out).all()
    e_raw, e_out = _rel_rmse(raw, ref, keep), _rel_rmse(out, ref, keep)
    assert e_out < 0.85 * e_raw, (e_raw, e_out)
    # the denoiser keeps the brightness: mean within 5 % of the reference's
    assert abs(out[keep].mean() / ref[keep].mean() - 1.0) < 0.05


def _render_cmd(out: Path, *extra):
    return [SCENESEM, "render", str(TABLE), "-o", str(out / "t.####.exr"), "--frames", "30", "--spp", "2",
            "--max-depth", "2", "--resolution", "48x32", "--workers", "1", *extra]


def test_render_denoise_writes_its_own_part_and_keeps_the_raw_beauty(tmp_path):
    for name, extra in (("plain", ()), ("dn", ("--denoise",))):
        res = subprocess.run(_render_cmd(tmp_path / name, *extra), capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
    plain = read_exr(tmp_path / "plain" / "t.0030.exr")
    dn = read_exr(tmp_path / "dn" / "t.0030.exr")
    assert aovs.PART_BEAUTY_DENOISED not in plain
    assert list(dn) == [aovs.PART_BEAUTY, aovs.PART_BEAUTY_DENOISED] + [p for p in plain if p != aovs.PART_BEAUTY]
    assert np.array_equal(dn[aovs.PART_BEAUTY].pixels, plain[aovs.PART_BEAUTY].pixels)
    d = dn[aovs.PART_BEAUTY_DENOISED]
    assert d.channels == aovs.BEAUTY_CHANNELS and d.pixels.shape == (32, 48, 4)
    assert np.array_equal(d.pixels[..., 3], plain[aovs.PART_BEAUTY].pixels[..., 3])  # alpha: the beauty's
    assert not np.array_equal(d.pixels[..., :3], plain[aovs.PART_BEAUTY].pixels[..., :3])
    # albedo is opt-in (--aovs ...,albedo); --denoise writes the guide it used
    assert not any(c in plain[aovs.PART_AUX].channels for c in aovs.ALBEDO_CHANNELS)
    aux = dn[aovs.PART_AUX]
    assert all(c in aux.channels for c in aovs.ALBEDO_CHANNELS)
    albedo = aux.select(aovs.ALBEDO_CHANNELS)
    assert albedo.min() >= 0.0 and albedo.max() <= 1.0 and albedo.max() > 0.1
    # asked for alone, the albedo AOV is the same image
    res = subprocess.run(_render_cmd(tmp_path / "alb", "--aovs", "beauty,albedo"), capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    alone = read_exr(tmp_path / "alb" / "t.0030.exr")
    assert aovs.PART_BEAUTY_DENOISED not in alone
    assert np.array_equal(alone[aovs.PART_AUX].select(aovs.ALBEDO_CHANNELS), albedo)


def test_denoise_without_the_extra_fails_with_one_line_naming_it(tmp_path):
    # a real interpreter in which `import pyoidn` fails, as in an install without scenesem[denoise]
    block = tmp_path / "block"
    block.mkdir()
    (block / "sitecustomize.py").write_text(textwrap.dedent("""
        import sys
        class _NoOidn:
            def find_spec(self, name, path=None, target=None):
                if name == "pyoidn" or name.startswith("pyoidn."):
                    raise ModuleNotFoundError("No module named 'pyoidn'")
                return None
        sys.meta_path.insert(0, _NoOidn())
    """))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(block), str(ROOT)]))
    probe = subprocess.run([sys.executable, "-c", "import pyoidn"], env=env, capture_output=True, text=True)
    assert probe.returncode != 0  # the block works
    out = tmp_path / "r"
    for cmd in (_render_cmd(out, "--denoise"),
                [SCENESEM, "run", str(TABLE), "-o", str(tmp_path / "run"), "--frames", "30", "--denoise"]):
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
        assert res.returncode == 1, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and EXTRA in lines[0] and "Traceback" not in res.stderr, res.stderr
    assert not out.exists() or not list(out.glob("*.exr"))
    assert not (tmp_path / "run" / "renders").exists()
