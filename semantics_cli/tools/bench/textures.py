"""Section ``textures``: what textures cost the path tracer, same scene and same run, with and without them.

The bench frame is rendered as authored, with a colour map only, and as a fully textured copy
(:func:`textured_frame`), each textured variant beside its **means** (:func:`mean_frame`: the
connected inputs as constants at their maps' means, the textured frame's light transport on
average without a texture read: the cost of the textures themselves, while "as authored"
also counts a darker, glossier floor): the same geometry, lights and camera, every opaque
material's diffuse colour, roughness and normal driven by three 1024x1024
textures written into the work folder (an sRGB colour map, a raw roughness
map, a raw tangent-space normal map with scale 2 / bias -1), read through
texture coordinates projected onto each object's two largest axes (a
faceVarying-like per-corner primvar). Both renders use the same spp, depth,
filter and worker pool, alternated over several rounds (A, B, A, B, ...):
the ratio of their medians is the cost of textures, less dependent on how loaded
the machine is at the time; the median of the rounds' own ratios (each map's render
against its means' render just before it) is reported beside it with its range,
what one run's figure is good to. The target is a textured frame keeping 85 % or
more of its means' rate. The texturing stage's own wall time
(``texturing`` in the render's stage clock) is reported beside it when the textured frame runs the wavefront
stages (in the fused bounce the texturing is part of ``fused_paths``).
"""

from __future__ import annotations

import statistics
from dataclasses import replace
from pathlib import Path

import numpy as np

from semantics_cli.io.images import write_png
from semantics_cli.io.textures import ProcessTextures, read_pyramid
from semantics_cli.model.frames import frame_label
from semantics_cli.model.scene import FrameScene
from semantics_cli.model.textures import Connection, ImageRef, Primvar, PrimvarNode, TextureNode
from semantics_cli.pipeline.render import shaded_frame
from semantics_cli.render import RenderConfig, RenderPool, render_frame
from semantics_cli.tools.bench.context import Context
from semantics_cli.tools.bench.report import SectionResult, Table

TITLE = "Textures: samples/s of the bench frame with and without textures, same run (issue 20 §4)"
#: Texels per side of the generated textures.
SIZE = 1024
#: Texture repeats across an object's largest side.
REPEATS = 4.0
ST_NAME = "bench_st"


def write_textures(folder: Path, size: int = SIZE) -> dict[str, Path]:
    """Three generated textures (colour, roughness, normal map) as 8-bit PNGs in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    y, x = np.mgrid[0:size, 0:size] / size
    colour = np.stack([0.5 + 0.5 * np.sin(2 * np.pi * 7 * x), 0.5 + 0.5 * np.sin(2 * np.pi * 5 * y),
                       0.5 + 0.5 * np.sin(2 * np.pi * 3 * (x + y))], axis=-1)
    rough = 0.3 + 0.4 * (0.5 + 0.5 * np.sin(2 * np.pi * 9 * x) * np.sin(2 * np.pi * 9 * y))
    height = np.sin(2 * np.pi * 6 * x) * np.sin(2 * np.pi * 6 * y)
    gy, gx = np.gradient(height * 0.05 * size / 6)
    normal = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    files = {"colour": folder / "colour.png", "roughness": folder / "roughness.png", "normal": folder / "normal.png"}
    write_png(files["colour"], np.round(colour * 255).astype(np.uint8))
    write_png(files["roughness"], np.round(np.repeat(rough[..., None], 3, axis=2) * 255).astype(np.uint8))
    write_png(files["normal"], np.round((normal * 0.5 + 0.5) * 255).astype(np.uint8))
    return files


def projected_st(frame: FrameScene) -> Primvar:
    """Per-vertex texture coordinates: each object's vertices projected on its bounds' two largest axes."""
    verts = np.asarray(frame.vertices, dtype=np.float64)
    tris = np.asarray(frame.triangles, dtype=np.int64)
    obj = np.asarray(frame.tri_object, dtype=np.int64)
    vert_obj = np.zeros(verts.shape[0], dtype=np.int64)
    vert_obj[tris.reshape(-1)] = np.repeat(obj, 3)
    lo, hi = frame.bounds[:, 0], frame.bounds[:, 1]
    extent = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    axes = np.argsort(-extent, axis=1)[:, :2]  # (k, 2) the two largest axes of each object
    size = np.maximum(np.take_along_axis(extent, axes[:, :1], axis=1)[:, 0], 1e-9)
    a = axes[vert_obj]
    rel = verts - np.where(np.isfinite(lo), lo, 0.0)[vert_obj]
    st = np.stack([np.take_along_axis(rel, a[:, :1], axis=1)[:, 0], np.take_along_axis(rel, a[:, 1:], axis=1)[:, 0]],
                  axis=1) * (REPEATS / size[vert_obj])[:, None]
    return Primvar(st.astype(np.float32), tris.astype(np.int32))


def textured_frame(frame: FrameScene, files: dict[str, Path], maps=("colour", "roughness", "normal")) -> FrameScene:
    """``frame`` with its opaque materials' diffuse colour, roughness and normal (those of ``maps``) read from
    ``files``."""
    st = PrimvarNode(ST_NAME)
    colour = TextureNode(ImageRef(str(files["colour"]), files["colour"].name), st, wrap_s="repeat", wrap_t="repeat",
                         color_space="sRGB")
    rough = TextureNode(ImageRef(str(files["roughness"]), files["roughness"].name), st, wrap_s="repeat",
                        wrap_t="repeat", color_space="raw")
    normal = TextureNode(ImageRef(str(files["normal"]), files["normal"].name), st, wrap_s="repeat", wrap_t="repeat",
                         color_space="raw", scale=(2.0, 2.0, 2.0, 1.0), bias=(-1.0, -1.0, -1.0, 0.0))
    every = {"colour": Connection("diffuse_color", colour), "roughness": Connection("roughness", rough, (0,)),
             "normal": Connection("normal", normal)}
    connections = tuple(every[m] for m in maps)
    materials = tuple(m if m.is_dielectric else replace(m, connections=connections) for m in frame.materials)
    return replace(frame, materials=materials, primvars={**frame.primvars, ST_NAME: projected_st(frame)},
                   images=ProcessTextures())


def mean_frame(frame: FrameScene, files: dict[str, Path], maps=("colour", "roughness", "normal")) -> FrameScene:
    """``frame`` with the inputs :func:`textured_frame` connects set to the means of their maps instead: the same
    light transport on average (a brighter or rougher floor changes what a path costs), no texture read.

    The means are those of the linear texels (each pyramid's 1x1 level: the box average of the whole image); the
    normal map's mean is the unbent normal to within its 8-bit steps, so that input stays unconnected."""
    def mean(name: str, space: str) -> np.ndarray:
        pyr = read_pyramid(str(files[name]), space)
        return pyr.texels[int(pyr.offsets[-1])].astype(np.float64) * pyr.unit

    changes = {}
    if "colour" in maps:
        rgb = mean("colour", "sRGB")
        changes["diffuse_color"] = tuple(float(c) for c in (rgb[:3] if rgb.shape[0] >= 3 else np.repeat(rgb[:1], 3)))
    if "roughness" in maps:
        changes["roughness"] = float(mean("roughness", "raw")[0])
    materials = tuple(m if m.is_dielectric else replace(m, **changes) for m in frame.materials)
    return replace(frame, materials=materials)


def run(ctx: Context, sec: SectionResult) -> None:
    """Measure the untextured and the textured frame's samples/s, alternated, into ``sec``."""
    p = ctx.plan
    st = ctx.stage()
    t = ctx.render_time()
    plain, _ = shaded_frame(st, t)
    files = write_textures(ctx.work / "textures", 64 if ctx.cfg.quick else SIZE)
    textured = textured_frame(plain, files)
    colour_only = textured_frame(plain, files, ("colour",))
    means = mean_frame(plain, files)
    colour_mean = mean_frame(plain, files, ("colour",))
    w, h = p.beauty_resolution
    cam = st.camera(ctx.camera_path(), t, w, h)
    spp = p.beauty_spp
    cfg = RenderConfig(spp=spp, max_depth=8, workers=p.workers, frame_index=int(round(t * 1000)), filter="gaussian")
    rounds = 1 if ctx.cfg.quick else 6
    variants = (("untextured", plain), ("colour mean", colour_mean), ("colour map", colour_only),
                ("three means", means), ("textured", textured))
    rates: dict[str, list[float]] = {name: [] for name, _ in variants}
    texturing: list[float] = []
    pool = RenderPool(p.workers) if p.workers > 1 else None
    try:
        for _, frame in variants:  # warm-up: kernels compiled, textures read into the workers' caches
            render_frame(frame, cam, replace(cfg, spp=1), pool=pool)
        for _ in range(rounds):  # alternated rounds: A, B, C, D, E, A, B, ...
            for name, frame in variants:
                stats = render_frame(frame, cam, cfg, pool=pool).stats
                rates[name].append(stats.samples_per_second)
                if name == "textured":
                    texturing.append(stats.stage_seconds.get("texturing", 0.0) / max(stats.seconds, 1e-9)
                                     / max(p.workers, 1))
    finally:
        if pool is not None:
            pool.close()
    med = {k: statistics.median(v) for k, v in rates.items()}
    def over(a: str, b: str) -> float:
        return med[a] / med[b] if med[b] > 0 else float("nan")

    ratio, colour_ratio = over("textured", "untextured"), over("colour map", "untextured")
    # the cost of the textures themselves: against the same inputs as constants at the maps' means
    own, colour_own = over("textured", "three means"), over("colour map", "colour mean")
    # ... and paired by round: each map's render against its means' render minutes before it (the machine's
    # drift between rounds cancels; the spread of these is what one run's share is good to)
    paired = {name: [a / b for a, b in zip(rates[name], rates[against], strict=True) if b > 0]
              for name, against in (("textured", "three means"), ("colour map", "colour mean"))}
    for name, value in med.items():
        ctx.record("textures", name, "samples_per_second", value, "samples/s")
    ctx.record("textures", "textured", "rate_ratio", ratio, "")
    ctx.record("textures", "colour map", "rate_ratio", colour_ratio, "")
    ctx.record("textures", "textured", "rate_ratio_vs_means", own, "")
    ctx.record("textures", "colour map", "rate_ratio_vs_means", colour_own, "")
    for name, values in paired.items():
        ctx.record("textures", name, "paired_rate_ratio_vs_means", statistics.median(values), "")
    ctx.record("textures", "textured", "texturing_share", statistics.median(texturing), "")
    table = Table(
        f"Frame {frame_label(t)} at {w}×{h}, {spp} spp, max depth 8, Gaussian filter, {p.workers} worker(s); "
        f"{rounds} alternated rounds, medians",
        ["variant", "M samples/s", "rounds (M samples/s)", "vs untextured", "vs its means"],
    )
    against = {"colour map": "colour mean", "textured": "three means"}
    for name, _ in variants:
        table.rows.append([name, f"{med[name] / 1e6:.3f}", ", ".join(f"{r / 1e6:.3f}" for r in rates[name]),
                           f"{med[name] / med['untextured']:.3f}",
                           f"{over(name, against[name]):.3f}" if name in against else ""])
    n_tex = sum(1 for m in textured.materials if m.connections)
    table.notes += [
        f"Textured: {n_tex} of {len(textured.materials)} materials (the opaque ones) read a {files['colour'].name} "
        f"colour map (sRGB), a roughness map and a normal map, {SIZE if not ctx.cfg.quick else 64}² texels each, "
        "through planar texture coordinates; mip-mapped lookups at every bounce (one bilinear read of a level "
        "picked between the two around the ray cone's footprint: trilinear on average).",
        "Means: the same inputs as constants at their maps' means (mean_frame: the light transport of the "
        "textured frame on average, no texture read; the normal map's mean is the unbent normal).",
        f"Textures cost {100 * (1 - own):.1f} % of the samples/s with all three maps, "
        f"{100 * (1 - colour_own):.1f} % with the colour map alone, against their means (target: under 15 %); "
        f"paired by round (each map's render against its means' render just before it) "
        f"{_share(paired['textured'])} and {_share(paired['colour map'])}; "
        f"against the frame as authored {100 * (1 - ratio):.1f} % and {100 * (1 - colour_ratio):.1f} %; "
        + (f"the texturing stage takes {100 * statistics.median(texturing):.1f} % of the three-map render's worker "
           "time." if statistics.median(texturing) > 0 else "the texturing runs inside the fused bounce (its "
           "time is part of the fused_paths stage, not clocked apart)."),
    ]
    sec.tables.append(table)


def _share(ratios: list[float]) -> str:
    """The cost of the paired rounds' rate ratios: median and range, in % of the means' rate."""
    if not ratios:
        return "n/a"
    cost = sorted(100 * (1 - r) for r in ratios)
    return f"{statistics.median(cost):.1f} % (rounds {cost[0]:.1f} to {cost[-1]:.1f} %)"
