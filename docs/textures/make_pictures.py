"""Render the textured corpus assets beside their reference screenshots (the README's pictures).

    .venv/bin/python docs/textures/make_pictures.py [../shared/corpus/usd] [docs/textures]

Each picture is scenesem's render (left; the stage's camera, else a camera framing the stage's bounds from the
side the screenshot shows; the stage's lights, else a white dome of intensity 1; 64 spp, max depth 6,
gamma 2.2 on the clipped beauty) and, where the asset ships one, its reference screenshot (right) scaled to the
same height. Not part of the package; needs the shared corpus.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from semantics_cli.io.images import write_png
from semantics_cli.model.scene import Light
from semantics_cli.render import RenderConfig, render_frame
from semantics_cli.render.testscenes import look_at_camera
from semantics_cli.usd.shading import read_lights
from semantics_cli.usd.stage import StageScene

#: name -> (asset, screenshot or None, view direction from the target (None: the stage's camera), up, size[, distance])
ASSETS = {
    "texture_coordinates": ("usdwg_texture_tests/TextureCoordinateTest/TextureCoordinateTest.usda",
                            "usdwg_texture_tests/TextureCoordinateTest/screenshot/screenshot.png",
                            (0, 0, 1), (0, 1, 0), (240, 240)),
    "texture_transform": ("usdwg_texture_tests/TextureTransformTest/TextureTransformTest.usd",
                          "usdwg_texture_tests/TextureTransformTest/screenshots/20220603-usdview.png",
                          (0, 0, 1), (0, 1, 0), (320, 220)),
    "normal_maps": ("usdwg_texture_tests/NormalsTextureBiasAndScale/NormalsTextureBiasAndScale.usda",
                    "usdwg_texture_tests/NormalsTextureBiasAndScale/screenshots/crn_usdview.png",
                    None, (0, 1, 0), (320, 200)),
    "file_formats": ("usdwg_texture_tests/TextureFileFormatTests/all_files.usda",
                     "usdwg_texture_tests/TextureFileFormatTests/screenshots/all_files.png",
                     None, (0, 1, 0), (320, 234)),
    "roughness": ("usdwg_usdz/RoughnessTest/RoughnessTest.usdz", None, (0, -1, 0.6), (0, 0, 1), (360, 200), 1.1),
    "cesium_man": ("usdwg_usdz/USDZ/CesiumMan/CesiumMan.usdz", None, (0, 0.1, 1), (0, 1, 0), (160, 240), 3.2),
    "car_kit": ("usdwg_MiniCarKit/USD_Mini_Car_Kit/assets/vehicles/vehicleVariants.usda", None, (1, 0.6, 1),
                (0, 1, 0), (240, 200)),
}


def render(corpus: Path, asset: str, view, up, size, distance=2.4) -> tuple[np.ndarray, list[str]]:
    st = StageScene.open(corpus / asset)
    t = st.start_time
    frame = st.frame(t)
    lights = read_lights(st.stage, t)[0]
    frame.lights = lights or (Light("/dome", "dome", np.eye(4), (1.0, 1.0, 1.0)),)
    w, h = size
    if view is None and st.cameras():
        cam = st.camera(st.cameras()[0], t, w, h)
    else:
        b = st.bounds_world(t)
        centre = b.mean(axis=0)
        radius = float(np.linalg.norm(b[1] - b[0])) / 2
        d = np.asarray(view, dtype=float)
        d /= np.linalg.norm(d)
        cam = look_at_camera(centre + d * radius * distance, centre, up, width=w, height=h, vertical_fov_deg=45,
                             near=radius * 0.01)
    result = render_frame(frame, cam, RenderConfig(aovs=frozenset({"beauty"}), spp=64, max_depth=6, workers=2))
    rgb = np.clip(result.beauty[..., :3], 0.0, 1.0) ** (1 / 2.2)
    alpha = result.beauty[..., 3:4]
    rgb = rgb * alpha + (1 - alpha)  # background white, like the screenshots'
    return (rgb * 255 + 0.5).astype(np.uint8), list(st.warnings)


def beside(ours: np.ndarray, screenshot: Path | None) -> np.ndarray:
    if screenshot is None or not screenshot.exists():
        return ours
    buf = oiio.ImageBuf(str(screenshot))
    spec = buf.spec()
    h = ours.shape[0]
    w = max(1, round(spec.width * h / spec.height))
    small = oiio.ImageBufAlgo.resize(buf, roi=oiio.ROI(0, w, 0, h, 0, 1, 0, spec.nchannels))
    px = np.asarray(small.get_pixels(oiio.FLOAT))
    ref = px[..., :3] if px.shape[-1] >= 3 else np.repeat(px[..., :1], 3, axis=-1)
    if px.shape[-1] in (2, 4):  # a transparent screenshot background: over white, like ours
        a = px[..., -1:]
        ref = ref * a + (1 - a)
    ref = (np.clip(ref, 0, 1) * 255 + 0.5).astype(np.uint8)
    gap = np.full((h, 6, 3), 255, np.uint8)
    return np.concatenate([ours, gap, ref], axis=1)


def main() -> int:
    corpus = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/corpus/usd")
    out = Path(sys.argv[2] if len(sys.argv) > 2 else "docs/textures")
    out.mkdir(parents=True, exist_ok=True)
    only = set(sys.argv[3:])
    for name, (asset, shot, view, up, size, *distance) in ASSETS.items():  # loop over the assets
        if only and name not in only:
            continue
        image, warnings = render(corpus, asset, view, up, size, *distance)
        write_png(out / f"{name}.png", beside(image, corpus / shot if shot else None), compression=9)
        print(name, "warnings:", "; ".join(w[:120] for w in warnings) or "none")  # noqa: T201 - a script reporting to whoever runs it
    return 0


if __name__ == "__main__":
    sys.exit(main())
