"""Textured test stages: quads under an orthographic camera, textures written by the test, and the spec's lookup.

The reference lookup (:func:`expected_lookup`) is written from the UsdPreviewSurface
specification alone (st (0, 0) at the lower left, UsdTransform2d = scale, rotate
counter-clockwise, translate; wrap per axis; bilinear between texel centres;
sRGB decoding of the colour channels; ``* scale + bias``): it shares no code
with the renderer.
"""

from __future__ import annotations

import math

import numpy as np

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.io.images import write_png
from semantics_cli.render import RenderConfig, render_frame
from semantics_cli.usd.stage import StageScene

# pxr must load after semantics_cli.usd (it registers the schema plugin): this statement keeps the sorter off
PLUGIN_DIR = semantics_cli.usd.SCHEMA_DIR

from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade  # noqa: E402

WIDTH = HEIGHT = 48


def srgb_decode(v):
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def write_texture(path, texels_u8: np.ndarray) -> None:
    """An 8-bit PNG of (h, w, c) uint8 texels, row 0 at the top."""
    write_png(path, np.ascontiguousarray(texels_u8))


def ortho_stage(tmp_path, name="tex.usda", size=1.0):
    """A stage with an orthographic camera /Cam looking down -Z at the square [0, size]^2 of the z = 0 plane."""
    path = tmp_path / name
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    cam.CreateHorizontalApertureAttr(size * 10.0)
    cam.CreateVerticalApertureAttr(size * 10.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100.0))
    cam.AddTranslateOp().Set(Gf.Vec3d(size / 2, size / 2, 5.0))
    return stage, path


def add_quad(stage, path, x0, y0, x1, y1, st=None, name="st", interpolation="vertex", z=0.0, indexed=False):
    """A quad (two triangles) on z = ``z``; ``st`` (4, 2) per corner (lower-left, lower-right, upper-right, upper-left)."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateSubdivisionSchemeAttr("none")
    if st is not None:
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(name, Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
        values = [tuple(map(float, p)) for p in st]
        if indexed:  # the four values stored in reverse, indexed back into place
            pv.Set(values[::-1])
            pv.SetIndices([3, 2, 1, 0])
        else:
            pv.Set(values)
    return mesh


def textured_material(stage, path, file, varname="st", transform=None, wrap=("repeat", "repeat"), space="sRGB",
                      scale=None, bias=None, fallback=None, output="rgb", target="diffuseColor", ior=1.0, **surface):
    """A UsdPreviewSurface whose ``target`` input reads a UsdUVTexture (st from a primvar reader, optionally transformed)."""
    mat = UsdShade.Material.Define(stage, path)
    surf = UsdShade.Shader.Define(stage, f"{path}/Surface")
    surf.CreateIdAttr("UsdPreviewSurface")
    surf.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(ior)  # ior 1: F0 = 0, the albedo is the diffuse colour
    for k, v in surface.items():
        surf.CreateInput(k, Sdf.ValueTypeNames.Float).Set(v)
    tex = UsdShade.Shader.Define(stage, f"{path}/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    if file is not None:
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(file))
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap[0])
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap[1])
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(space)
    if scale is not None:
        tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*scale))
    if bias is not None:
        tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*bias))
    if fallback is not None:
        tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*fallback))
    reader = UsdShade.Shader.Define(stage, f"{path}/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set(varname)
    st_source = reader.ConnectableAPI()
    st_output = "result"
    reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    if transform is not None:
        xf = UsdShade.Shader.Define(stage, f"{path}/Transform")
        xf.CreateIdAttr("UsdTransform2d")
        xf.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(st_source, "result")
        sc, rot, tr = transform
        xf.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*sc))
        xf.CreateInput("rotation", Sdf.ValueTypeNames.Float).Set(rot)
        xf.CreateInput("translation", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*tr))
        st_source = xf.ConnectableAPI()
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_source, st_output)
    kind = Sdf.ValueTypeNames.Color3f if target in ("diffuseColor", "emissiveColor", "specularColor") else Sdf.ValueTypeNames.Float
    if target == "normal":
        kind = Sdf.ValueTypeNames.Normal3f
    surf.CreateInput(target, kind).ConnectToSource(tex.ConnectableAPI(), output)
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    return mat


def bind(prim, material):
    UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(material)


def render_albedo(path, spp=16, width=WIDTH, height=HEIGHT, filter="box", aovs=("beauty", "albedo")):
    """Render the stage's /Cam (albedo AOV); returns (albedo (h, w, 3), result, stage scene)."""
    st = StageScene.open(path)
    t = st.start_time
    frame = st.frame(t)
    camera = st.camera("/Cam", t, width, height)
    result = render_frame(frame, camera, RenderConfig(aovs=frozenset(aovs), spp=spp, max_depth=1, filter=filter,
                                                      workers=1))
    return result.albedo, result, st


def pixel_world(width=WIDTH, height=HEIGHT, size=1.0):
    """World (x, y) of every pixel centre under :func:`ortho_stage`'s camera: (h, w) arrays."""
    ys, xs = np.mgrid[0:height, 0:width]
    return (xs + 0.5) / width * size, (1.0 - (ys + 0.5) / height) * size


def transform_st(s, t, scale=(1.0, 1.0), rotation=0.0, translation=(0.0, 0.0)):
    """UsdTransform2d: in * scale, rotated counter-clockwise by ``rotation`` degrees, + translation."""
    s, t = s * scale[0], t * scale[1]
    c, n = math.cos(math.radians(rotation)), math.sin(math.radians(rotation))
    return c * s - n * t + translation[0], n * s + c * t + translation[1]


def _wrap(i, size, mode):
    if mode == "repeat":
        return i % size, np.ones_like(i, dtype=bool)
    if mode == "mirror":
        p = i % (2 * size)
        return np.where(p >= size, 2 * size - 1 - p, p), np.ones_like(i, dtype=bool)
    if mode == "clamp":
        return np.clip(i, 0, size - 1), np.ones_like(i, dtype=bool)
    return np.clip(i, 0, size - 1), (i >= 0) & (i < size)  # black


def expected_lookup(texels, s, t, wrap=("repeat", "repeat"), decode=True, scale=(1, 1, 1, 1), bias=(0, 0, 0, 0)):
    """RGBA of the spec's bilinear lookup of 8-bit ``texels`` (h, w, c) at st (same-shape arrays)."""
    texels = np.asarray(texels, dtype=np.float64) / 255.0
    h, w, c = texels.shape
    if decode:
        colour = 3 if c >= 3 else 1
        texels[..., :colour] = srgb_decode(texels[..., :colour])
    x = s * w - 0.5
    y = (1.0 - t) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    out = 0.0
    for dx, dy, weight in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, okx = _wrap(x0 + dx, w, wrap[0])
        yi, oky = _wrap(y0 + dy, h, wrap[1])
        out = out + texels[yi, xi] * (okx & oky)[..., None] * weight
    rgba = np.ones(out.shape[:-1] + (4,))
    if c >= 3:
        rgba[..., :3] = out[..., :3]
    else:
        rgba[..., :3] = out[..., :1]
    if c in (2, 4):
        rgba[..., 3] = out[..., c - 1]
    return rgba * np.asarray(scale) + np.asarray(bias)


def pixel_average(fn, sub=4, width=WIDTH, height=HEIGHT):
    """The mean of ``fn(x, y)`` (world coordinates of the unit view) over a sub x sub grid inside each pixel."""
    ys, xs = np.mgrid[0:height, 0:width]
    acc = 0.0
    for i in range(sub):  # sub-pixel rows
        for j in range(sub):  # sub-pixel columns
            x = (xs + (j + 0.5) / sub) / width
            y = 1.0 - (ys + (i + 0.5) / sub) / height
            acc = acc + fn(x, y)
    return acc / (sub * sub)
