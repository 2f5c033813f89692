"""The bundled "dome" example: a few objects on a floor, lit only by an HDRI dome with a sun in it.

``scenesem example dome -o data/dome.usda`` writes the stage and, beside it,
its environment ``dome_sky.exr`` (a 512 x 256 latitude-longitude HALF EXR that
:func:`sun_sky` computes: a blue sky brightening towards the horizon, a dark
ground, and a sun of 1 degree angular radius at 35 degrees elevation whose
irradiance is about eight times the sky's). The sun covers some 0.01 % of the
sphere and brings most of the light: a dome that only uniform sampling found
would render it as fireflies, the scene that :mod:`semantics_cli.render.environment`'s
luminance sampling is for (``scenesem bench --section dome`` measures both).

Stage: Y up, metres, one frame (1). ``/World/Sky`` is a ``DomeLight`` with
``inputs:texture:file = @dome_sky.exr@`` (``latlong``), turned 20 degrees about
+Y; ``/World/Floor`` a 20 m quad, ``/World/Ball`` a red diffuse sphere,
``/World/Gold`` a rough gold metal sphere, ``/World/Glass`` a glass sphere,
``/World/Box`` a white cube; each object a ``SemanticsLabelsAPI:class`` label
and a bound ``UsdPreviewSurface``; ``/World/Camera`` frames them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdSemantics, UsdShade

from semantics_cli.io.environment import write_environment
from semantics_cli.usd.example_writer import check_destination, write_example

#: The environment file written beside the stage.
SKY_NAME = "dome_sky.exr"
#: Its size (width x height).
SKY_SIZE = (512, 256)
#: The sun: elevation and longitude (degrees, in the dome's frame), angular radius (degrees).
SUN_ELEVATION, SUN_LONGITUDE, SUN_RADIUS = 35.0, 40.0, 1.0
#: Sun irradiance at normal incidence over the sky's irradiance on a horizontal surface (about).
SUN_OVER_SKY = 8.0
_SUPERSAMPLE = 4  # per texel side, for the sun's disk coverage


def texel_directions(height: int, width: int, sub: int = 1) -> np.ndarray:
    """(3, height * sub, width * sub) unit directions (dome frame) of sub-texel centres, OpenEXR latlong order."""
    u = (np.arange(width * sub) + 0.5) / (width * sub)
    v = (np.arange(height * sub) + 0.5) / (height * sub)
    theta = np.pi * v[:, None]
    lon = np.pi - 2.0 * np.pi * u[None, :]
    return np.stack(np.broadcast_arrays(np.sin(theta) * np.sin(lon), np.cos(theta), np.sin(theta) * np.cos(lon)))


def direction(elevation_deg: float, longitude_deg: float) -> np.ndarray:
    """(3,) unit direction in the dome's frame (latitude = elevation, longitude 0 = +Z, 90 = +X)."""
    e, lon = np.radians(elevation_deg), np.radians(longitude_deg)
    return np.array([np.cos(e) * np.sin(lon), np.sin(e), np.cos(e) * np.cos(lon)])


def sun_sky(width: int = SKY_SIZE[0], height: int = SKY_SIZE[1], elevation: float = SUN_ELEVATION,
            longitude: float = SUN_LONGITUDE, radius: float = SUN_RADIUS, sun_over_sky: float = SUN_OVER_SKY) -> np.ndarray:
    """(height, width, 3) float32 linear radiance of a clear sky with a sun (see the module docstring)."""
    d = texel_directions(height, width)
    y = d[1]
    t = np.sqrt(np.clip(y, 0.0, 1.0))[..., None]
    zenith, horizon = np.array([0.07, 0.13, 0.32]), np.array([0.32, 0.34, 0.38])  # a floor of albedo 0.45 comes
    ground = np.array([0.06, 0.055, 0.05])  # out near 0.5 under the sun: no exposure needed
    sky = horizon * (1.0 - t) + zenith * t
    blend = np.clip(0.5 + y / 0.04, 0.0, 1.0)[..., None]  # a soft horizon line (about 2 degrees)
    rgb = ground * (1.0 - blend) + sky * blend
    s = direction(elevation, longitude)
    # the sun's disk, covered per texel by sub-texel samples; radiance so that its irradiance is
    # sun_over_sky times the sky's on a horizontal plane (pi times the mean sky radiance above, roughly)
    dense = texel_directions(height, width, _SUPERSAMPLE)
    inside = np.tensordot(s, dense, axes=1) >= np.cos(np.radians(radius))
    cover = inside.reshape(height, _SUPERSAMPLE, width, _SUPERSAMPLE).mean(axis=(1, 3))
    e_sky = np.pi * float(np.mean(sky[..., 1][y > 0]))
    l_sun = sun_over_sky * e_sky / (np.pi * np.sin(np.radians(radius)) ** 2)
    angle = np.degrees(np.arccos(np.clip(np.tensordot(s, d, axes=1), -1.0, 1.0)))
    glow = 0.6 * np.exp(-angle / 4.0)[..., None] * np.array([1.0, 0.9, 0.75]) * blend
    rgb = rgb + glow + cover[..., None] * l_sun * np.array([1.0, 0.95, 0.88])
    return rgb.astype(np.float32)


def _look(stage: Usd.Stage, name: str, diffuse, roughness: float, metallic: float = 0.0, opacity: float = 1.0,
          ior: float = 1.5) -> UsdShade.Material:
    material = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
    shader = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(roughness)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(metallic)
    shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(opacity)
    shader.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(ior)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def _object(stage: Usd.Stage, prim, label: str, material: UsdShade.Material, translate) -> None:
    UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(*translate))
    UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(material)
    UsdSemantics.LabelsAPI.Apply(prim.GetPrim(), "class").CreateLabelsAttr([label])


def _compose(stage: Usd.Stage) -> None:
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(1)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    floor_mat = _look(stage, "Floor", (0.45, 0.45, 0.45), 0.9)
    red = _look(stage, "Red", (0.7, 0.08, 0.05), 0.6)
    gold = _look(stage, "Gold", (1.0, 0.78, 0.34), 0.25, metallic=1.0)
    glass = _look(stage, "Glass", (1.0, 1.0, 1.0), 0.0, opacity=0.0, ior=1.5)
    white = _look(stage, "White", (0.8, 0.8, 0.8), 0.7)
    floor = UsdGeom.Mesh.Define(stage, "/World/Floor")
    floor.CreatePointsAttr([(-10, 0, -10), (-10, 0, 10), (10, 0, 10), (10, 0, -10)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    floor.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    floor.CreateExtentAttr([(-10, 0, -10), (10, 0, 10)])
    _object(stage, floor, "floor", floor_mat, (0, 0, 0))
    for name, label, mat, x, r in (("Ball", "ball", red, -1.3, 0.5), ("Gold", "ball", gold, 0.0, 0.55),
                                   ("Glass", "ball", glass, 1.3, 0.5)):
        sphere = UsdGeom.Sphere.Define(stage, f"/World/{name}")
        sphere.CreateRadiusAttr(r)
        sphere.CreateExtentAttr([(-r, -r, -r), (r, r, r)])
        _object(stage, sphere, label, mat, (x, r, 0.2 * abs(x)))
    box = UsdGeom.Cube.Define(stage, "/World/Box")
    box.CreateSizeAttr(0.8)
    box.CreateExtentAttr([(-0.4, -0.4, -0.4), (0.4, 0.4, 0.4)])
    _object(stage, box, "box", white, (0.6, 0.4, -1.4))
    UsdGeom.Xformable(box).AddRotateYOp().Set(30.0)
    sky = UsdLux.DomeLight.Define(stage, "/World/Sky")
    sky.CreateTextureFileAttr(Sdf.AssetPath(SKY_NAME))
    sky.CreateTextureFormatAttr(UsdLux.Tokens.latlong)
    sky.CreateIntensityAttr(1.0)
    sky.AddRotateYOp().Set(20.0)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(0.0, 1.3, 5.2))
    cam.AddRotateXOp().Set(-11.0)
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(20.25)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.05, 200.0))


def build_dome(path: str | Path) -> None:
    """Write the "dome" example stage to ``path`` and its environment ``dome_sky.exr`` beside it, atomically.

    Raises
    ------
    SceneError
        If the suffix is not a writable USD format or the folder does not exist.
    """
    path = check_destination(path)
    write_environment(path.parent / SKY_NAME, sun_sky())
    write_example(path, "dome", _compose)
