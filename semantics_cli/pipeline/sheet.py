"""The contact sheet of one rendered frame (cf. the paper's Figure 10): `scenesem show` and the end of `scenesem run`.

Four panels, left to right and top to bottom: the beauty (clamped, sRGB), the
mask preview (the paper's shader colour code / (2**n - 1)), the object ids in
hashed colours, and the block grid over a dimmed beauty with the number of
distinct objects visible in every block; a render with the motion AOV adds a
fifth, its forward flow in the Middlebury colour wheel (:func:`flow_colours`:
hue = direction, saturation = length over the panel's largest visible flow,
the wheel itself in the corner; pixels occluded at t + step at half brightness). A render without some of these AOVs
(``--aovs mask,id``: no beauty) shows only the panels it has, in one row, and
the grid over the dimmed ids (else the preview). With ``prim`` the prim's decoded blocks
are tinted: green where it shows pixels, red where its code claims a block it
shows no pixel in (a ghost: occluded, off-screen or codec ambiguity).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semantics_cli.errors import DecodeError
from semantics_cli.frameblock.codec import BlockGrid, preview_value
from semantics_cli.model import aovs

# 3x5 bitmap digits, rows top to bottom, 3 bits each (MSB = left column)
_DIGITS = np.array(
    [
        [7, 5, 5, 5, 7], [2, 6, 2, 2, 7], [7, 1, 7, 4, 7], [7, 1, 7, 1, 7], [5, 5, 7, 1, 1],
        [7, 4, 7, 1, 7], [7, 4, 7, 5, 7], [7, 1, 1, 1, 1], [7, 5, 7, 5, 7], [7, 5, 7, 1, 7],
    ],
    dtype=np.uint8,
)  # fmt: skip
_GLYPHS = ((_DIGITS[:, :, None] >> np.array([2, 1, 0])[None, None, :]) & 1).astype(bool)  # (10, 5, 3)


@dataclass(frozen=True)
class SheetInputs:
    beauty: np.ndarray | None  # (h, w, 3) float32
    preview: np.ndarray | None  # (h, w, 3) float32
    object_id: np.ndarray | None  # (h, w) int64, -1 background
    codes: np.ndarray | None  # (h, w, 3) uint64
    grid: BlockGrid | None
    manifest: dict[int, str]
    flow: np.ndarray | None = None  # (h, w, 2) float32 forward flow (motion AOV)
    occluded: np.ndarray | None = None  # (h, w) bool, occluded at t + step


def _colour_wheel() -> np.ndarray:
    """(55, 3) float64 in [0, 1]: the Middlebury flow colour wheel (Baker et al., 2011), red through yellow,
    green, cyan, blue and magenta, with the published segment lengths RY 15, YG 6, GC 4, CB 11, BM 13, MR 6."""
    segments = (15, 6, 4, 11, 13, 6)
    held = (0, 1, 1, 2, 2, 0)  # the channel at 255 in each segment (R, G, B)
    moving = (1, 0, 2, 1, 0, 2)  # the channel ramping up (RY, GC, BM) or down (YG, CB, MR)
    rows = []
    for k, n in enumerate(segments):  # the six segments
        ramp = np.floor(255 * np.arange(n) / n)
        c = np.zeros((n, 3))
        c[:, held[k]] = 255
        c[:, moving[k]] = ramp if k % 2 == 0 else 255 - ramp
        rows.append(c)
    return np.concatenate(rows) / 255.0


_WHEEL = _colour_wheel()


def flow_colours(flow: np.ndarray, max_length: float | None = None) -> np.ndarray:
    """(h, w, 2) flow (x right, y down) -> (h, w, 3) uint8 in the Middlebury colour wheel.

    Hue is the direction, as in Baker et al.'s ``flowToColor`` (the angle of (-u, -v)): right red, down
    yellow, left cyan, up blue-violet; saturation is the length over ``max_length`` (default: the largest
    length, at least 1e-9), white at 0; lengths beyond it keep the hue at 75 % brightness.
    """
    flow = np.nan_to_num(np.asarray(flow, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    u, v = flow[..., 0], flow[..., 1]
    length = np.hypot(u, v)
    top = float(length.max(initial=0.0)) if max_length is None else float(max_length)
    top = max(top, 1e-9)
    u, v, rad = u / top, v / top, length / top
    n = _WHEEL.shape[0]
    angle = np.arctan2(-v, -u) / np.pi
    fk = (angle + 1.0) / 2.0 * (n - 1)
    k0 = np.floor(fk).astype(np.int64) % n
    k1 = (k0 + 1) % n
    f = (fk - np.floor(fk))[..., None]
    col = (1.0 - f) * _WHEEL[k0] + f * _WHEEL[k1]
    inside = (rad <= 1.0)[..., None]
    col = np.where(inside, 1.0 - rad[..., None] * (1.0 - col), col * 0.75)
    return np.floor(255.0 * np.clip(col, 0.0, 1.0)).astype(np.uint8)


def flow_panel(flow: np.ndarray, occluded: np.ndarray | None) -> np.ndarray:
    """The sheet's flow panel: :func:`flow_colours` scaled to the largest non-occluded flow, occluded pixels at
    half brightness, and the colour wheel (radius = that largest flow) in the top-left corner."""
    visible = np.ones(flow.shape[:2], bool) if occluded is None else ~occluded
    length = np.hypot(flow[..., 0], flow[..., 1])
    top = float(length[visible].max(initial=0.0)) if visible.any() else 0.0
    img = flow_colours(flow, top if top > 0 else 1.0)
    if occluded is not None:
        img[occluded] //= 2
    h, w = img.shape[:2]
    r = max(4, min(h, w) // 8)
    ys, xs = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float64)
    key = flow_colours(np.stack([xs / r, ys / r], axis=-1), 1.0)
    disc = np.hypot(xs, ys) <= r
    patch = img[2:2 + 2 * r + 1, 2:2 + 2 * r + 1]
    patch[disc[: patch.shape[0], : patch.shape[1]]] = key[: patch.shape[0], : patch.shape[1]][
        disc[: patch.shape[0], : patch.shape[1]]]
    return img


def to_srgb8(rgb: np.ndarray) -> np.ndarray:
    """Linear float (h, w, 3) -> sRGB uint8, clamped."""
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64), nan=0.0, posinf=1.0), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def on_runs(fn, values: np.ndarray) -> np.ndarray:
    """``fn(values)`` for a ``fn`` acting on each pixel alone, evaluated once per run of identical pixels.

    Mask, preview and id images are flat over long spans of a row (thousands of
    runs in the two million pixels of a 1080p frame), so the per-pixel colour
    maps run over the runs' first pixels and are repeated back: the same values
    as on every pixel (pixels are compared by their bits).

    Parameters
    ----------
    fn : callable
        (n, ...) pixels -> (n, ...) results, pixel by pixel.
    values : (h, w) or (h, w, c) ndarray
    """
    from semantics_cli.pipeline.semantics.raster import value_runs

    values = np.ascontiguousarray(values)
    h, w = values.shape[:2]
    n = h * w
    if n == 0:
        return fn(values)
    flat = values.reshape((n,) + values.shape[2:])
    bits = flat.view(f"u{values.dtype.itemsize}").reshape(n, -1)
    start, length = value_runs([bits[:, c] for c in range(bits.shape[1])], w)
    out = np.asarray(fn(flat[start]))
    return np.repeat(out, length, axis=0).reshape((h, w) + out.shape[1:])


def id_colours(object_id: np.ndarray) -> np.ndarray:
    """(h, w) int ids -> (h, w, 3) uint8 hashed colours, black background."""
    x = (object_id.astype(np.int64) + 1).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    x ^= x >> np.uint64(29)
    rgb = np.stack([(x >> np.uint64(s)) & np.uint64(0xFF) for s in (8, 24, 40)], axis=-1).astype(np.uint8)
    rgb = (rgb // 2 + 96).astype(np.uint8)
    rgb[object_id < 0] = 0
    return rgb


def stamp_numbers(img: np.ndarray, x: np.ndarray, y: np.ndarray, values: np.ndarray, scale: int, colour) -> None:
    """Write non-negative integers at pixel positions (top-left), vectorised over all labels."""
    values = np.asarray(values, dtype=np.int64)
    ndig = np.maximum(1, np.floor(np.log10(np.maximum(values, 1))).astype(np.int64) + 1)
    maxd = int(ndig.max()) if values.size else 0
    h, w = img.shape[:2]
    for d in range(maxd):  # loop over digit positions (at most a few), not over labels
        has = ndig > d
        digit = (values // (10 ** np.maximum(ndig - 1 - d, 0))) % 10
        gy, gx = np.nonzero(np.ones((5 * scale, 3 * scale), dtype=bool))
        on = _GLYPHS[digit[has]][:, gy // scale, gx // scale]  # (n, pixels)
        px = x[has, None] + d * 4 * scale + gx[None, :]
        py = y[has, None] + gy[None, :]
        keep = on & (px < w) & (py < h) & (px >= 0) & (py >= 0)
        img[py[keep], px[keep]] = colour


def load_frame(exr_path: Path) -> SheetInputs:
    """Read what the sheet needs from one of scenesem's EXRs."""
    from semantics_cli.io.exr import read_exr

    parts = read_exr(exr_path)
    beauty = preview = object_id = codes = flow = occluded = None
    grid = None
    manifest: dict[int, str] = {}
    head: dict = {}
    if aovs.PART_BEAUTY in parts:
        p = parts[aovs.PART_BEAUTY]
        beauty = p.select(("R", "G", "B")).astype(np.float32)
        head = p.attributes
    if aovs.PART_AUX in parts:
        p = parts[aovs.PART_AUX]
        head = head or p.attributes
        if all(c in p.channels for c in aovs.PREVIEW_CHANNELS):
            preview = p.select(aovs.PREVIEW_CHANNELS).astype(np.float32)
        if all(c in p.channels for c in aovs.FLOW_FWD_CHANNELS):
            flow = p.select(aovs.FLOW_FWD_CHANNELS[:2]).astype(np.float32)
            occluded = p.channel(aovs.FLOW_FWD_CHANNELS[2]) != 0
    if aovs.PART_MASK in parts:
        p = parts[aovs.PART_MASK]
        head = head or p.attributes
        if aovs.ID_CHANNEL in p.channels:
            object_id = p.channel(aovs.ID_CHANNEL).astype(np.int64) - 1
        manifest = {int(k): v for k, v in json.loads(p.attributes.get(aovs.H_ID_MANIFEST, "{}")).items()}
        bits = int(p.attributes.get(aovs.H_BITS, 0) or 0)
        names = aovs.mask_channels(bits) if bits else ()
        if bits and all(c in p.channels for c in names):
            codes = aovs.join_words(p.select(names), bits)
    if preview is None and codes is not None:  # rendered without the preview AOV: the same colours from the codes
        preview = on_runs(lambda c: preview_value(c, bits).astype(np.float32), codes)
    if beauty is None and preview is None and object_id is None:
        raise DecodeError(f"{exr_path}: no beauty, mask or id AOV to show")
    shape = next(a for a in (beauty, preview, object_id) if a is not None).shape[:2]
    if head.get(aovs.H_BITS):
        grid = BlockGrid(int(head[aovs.H_BITS]), str(head.get(aovs.H_LAYOUT, "seed")), shape[1], shape[0])
    return SheetInputs(beauty, preview, object_id, codes, grid, manifest, flow, occluded)


def _downscale(img: np.ndarray, step: int, average: bool) -> np.ndarray:
    if step == 1:
        return img
    h, w = (img.shape[0] // step) * step, (img.shape[1] // step) * step
    img = img[:h, :w]
    if not average:
        return img[::step, ::step]
    if img.dtype == np.uint8:  # the mean of step x step pixels: their exact integer sum over the count
        total = np.zeros((h // step, w // step) + img.shape[2:], dtype=np.uint32)
        for dy in range(step):  # the offsets within a step x step cell (a few)
            for dx in range(step):
                total += img[dy::step, dx::step]
        return total / float(step * step)
    shp = (h // step, step, w // step, step) + img.shape[2:]
    return img.reshape(shp).mean(axis=(1, 3))


def contact_sheet(inp: SheetInputs, prim: str | None = None, max_panel_width: int = 960) -> np.ndarray:
    """Compose the 2x2 sheet as (H, W, 3) uint8."""
    shape = next(a for a in (inp.beauty, inp.preview, inp.object_id) if a is not None).shape[:2]
    h, w = shape
    step = max(1, int(np.ceil(w / max_panel_width)))
    beauty8 = to_srgb8(inp.beauty) if inp.beauty is not None else None
    preview8 = on_runs(to_srgb8, inp.preview) if inp.preview is not None else None
    ids8 = on_runs(id_colours, inp.object_id) if inp.object_id is not None else None
    # the grid is drawn over the dimmed beauty, else over what exists (a semantics-only render)
    under = next(p for p in (beauty8, ids8, preview8) if p is not None)
    grid_img = (under.astype(np.float32) * 0.45).astype(np.uint8)
    if inp.grid is not None:
        g = inp.grid
        pix_block = g.pixel_block_image
        if inp.object_id is not None:
            # distinct visible objects per block
            from semantics_cli.pipeline.semantics.raster import value_runs

            obj = inp.object_id.ravel()
            first, _ = value_runs([pix_block.ravel(), obj], w)  # every pixel's key is its run's
            obj = obj[first]
            key = pix_block.ravel()[first] * (len(inp.manifest) + 2) + (obj + 1)
            uniq = np.unique(key[obj >= 0])
            counts = np.bincount(uniq // (len(inp.manifest) + 2), minlength=g.num_blocks)
        else:
            counts = np.zeros(g.num_blocks, dtype=np.int64)
        if prim is not None:
            _tint_prim(grid_img, inp, prim, pix_block)
        # grid lines
        grid_img[:, g.col_edges[:-1]] = (255, 255, 255)
        grid_img[g.row_edges[:-1], :] = (255, 255, 255)
        bounds = g.block_pixel_bounds(np.arange(g.num_blocks))
        scale = max(1, min(int((bounds[0, 3] - bounds[0, 1]) // 8), step * 2))
        show = counts > 0
        stamp_numbers(grid_img, bounds[show, 0] + 2, bounds[show, 1] + 2, counts[show], scale, (255, 230, 0))
    flow8 = flow_panel(inp.flow, inp.occluded) if inp.flow is not None else None
    panels = [_downscale(p, step, average=(p is beauty8 or p is preview8)).astype(np.uint8)
              for p in (beauty8, preview8, ids8, grid_img, flow8) if p is not None]
    ph, pw = panels[0].shape[:2]
    gap = 4
    # 2x2 with every AOV, 3 + 2 with the flow as well, else one row of what exists
    cols = {4: 2, 5: 3}.get(len(panels), len(panels))
    nrows = -(-len(panels) // cols)
    sheet = np.full((nrows * ph + (nrows - 1) * gap, cols * pw + (cols - 1) * gap, 3), 32, dtype=np.uint8)
    for k, p in enumerate(panels):
        r, c = divmod(k, cols)
        sheet[r * (ph + gap) : r * (ph + gap) + ph, c * (pw + gap) : c * (pw + gap) + pw] = p[:ph, :pw]
    return sheet


def _tint_prim(img: np.ndarray, inp: SheetInputs, prim: str, pix_block: np.ndarray) -> None:
    g = inp.grid
    inverse = {v: k for k, v in inp.manifest.items()}
    if prim not in inverse:
        raise DecodeError(f"prim {prim} is not in this frame's id manifest")
    idx = inverse[prim]
    if inp.object_id is None or inp.codes is None:
        raise DecodeError("--prim needs the mask and id AOVs in the EXR")
    mine = inp.object_id == idx
    if not mine.any():
        raise DecodeError(f"prim {prim} shows no pixel in this frame: nothing to derive its code from")
    code = inp.codes[mine][0]
    claimed = g.decode(code.reshape(1, 3))[0]
    seen = np.zeros(g.num_blocks, dtype=bool)
    seen[np.unique(pix_block[mine])] = True
    colour = np.zeros((g.num_blocks, 3), dtype=np.float32)
    colour[claimed & seen] = (0, 200, 0)
    colour[claimed & ~seen] = (220, 30, 30)
    tinted = claimed[pix_block]
    img[tinted] = (0.5 * img[tinted] + 0.5 * colour[pix_block[tinted]]).astype(np.uint8)
    img[mine] = (255, 255, 255) - (255 - img[mine]) // 2


def write_sheet(exr_path: str | Path, out_png: str | Path, prim: str | None = None) -> tuple[int, int]:
    """Write the contact sheet PNG of ``exr_path``; returns its (width, height)."""
    from semantics_cli.io.images import write_png

    sheet = contact_sheet(load_frame(Path(exr_path)), prim)
    write_png(out_png, sheet)
    return sheet.shape[1], sheet.shape[0]
