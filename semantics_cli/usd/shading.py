"""Materials and lights of a stage, read into ``scene.Material`` / ``scene.Light``.

Materials: for each bound material, its surface shader
(``UsdShade.Material.ComputeSurfaceSource``, the universal render context,
else MaterialX's ``mtlx``); every UsdPreviewSurface input the renderer models
is resolved through ``GetValueProducingAttributes`` (so connections to
material interface inputs and node graphs are followed). Unauthored inputs
take the UsdPreviewSurface defaults from the Sdr registry (diffuseColor 0.18,
opacity 1, opacityThreshold 0, ior 1.5, roughness 0.5, metallic 0, emissive 0,
clearcoat 0, clearcoatRoughness 0.01). An input driven by a node that
:mod:`semantics_cli.usd.network` reads (``UsdUVTexture``, the primvar
readers, ``UsdTransform2d``, MaterialX image nodes) becomes a per-hit
:class:`~semantics_cli.model.textures.Connection` of the Material (``normal``
included: a tangent-space normal map); its constant field then holds the
node's authored ``inputs:fallback`` (the channel its connected output names),
else the value authored on the surface input itself, else the default. An
input driven by anything else falls back to that constant, and a warning says
so. ``occlusion`` and ``displacement`` are not rendered: one warning names the
materials that author them; a constant ``opacity`` below 1 without
``opacityThreshold`` is rendered as smooth clear glass of the material's
``ior`` (``Material.is_dielectric``): one warning names those materials.
Surface shaders with a MaterialX id (``ND_*``) are mapped by
:mod:`semantics_cli.usd.materialx`, UsdPreviewSurfaces read by
:mod:`semantics_cli.usd.preview_surface` (both modules use it; this one
imports both). Nothing here raises on odd shading networks.

Lights: every active, visible (inherited visibility at the time) UsdLux
DistantLight, SphereLight, RectLight, DiskLight and DomeLight (also
``DomeLight_1``), with its local-to-world transform (lights emit along local
-Z) and ``radiance = intensity * 2^exposure * color * blackbody(colorTemperature)``
(``UsdLux.BlackbodyTemperatureAsRgb``, luminance-normalised) when
``enableColorTemperature`` is on. ``normalize`` is passed through; the
renderer divides by the size factor (see ``render/lights.py``). A dome's
latitude-longitude texture and its pole axis are read by ``usd/dome.py``.
Cylinder / geometry / portal lights, shaping, light and shadow linking, rect
light textures and the diffuse / specular multipliers are not supported and
are reported as warnings.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade  # the package __init__ registered our plugin first

from semantics_cli.model.scene import Light, Material
from semantics_cli.model.warning_lines import several
from semantics_cli.usd import materialx
from semantics_cli.usd.dome import dome_texture, pole_offset
from semantics_cli.usd.network import NetworkReader, shader_id
from semantics_cli.usd.preview_surface import preview_surface_defaults, read_material  # re-exported

#: UsdPreviewSurface inputs read but not rendered (one warning names the materials that author them).
_NOT_RENDERED = ("occlusion", "displacement")


def glass_warning(materials: Sequence[str]) -> str:
    """The one line naming the UsdPreviewSurface materials a constant opacity below 1 turns into glass.

    UsdPreviewSurface's opacity is translucency (Storm blends such surfaces with what lies behind them);
    scenesem renders it as a smooth clear dielectric of the material's ior (``Material.is_dielectric``).
    """
    return (f"{several(materials)}: a constant opacity below 1 (without opacityThreshold) is rendered as smooth "
            "clear glass of the material's ior: not as partial coverage, not tinted by diffuseColor, not blurred "
            "by roughness")


def _authors(shader: UsdShade.Shader, name: str) -> bool:
    """Whether a surface input is authored (a value or a connection)."""
    inp = shader.GetInput(name)
    return bool(inp) and (inp.HasConnectedSource() or inp.GetAttr().HasAuthoredValue())


def surface_shader(material: UsdShade.Material):
    """The surface shader of a material: the universal render context's, else MaterialX's (None when none)."""
    shader, _, _ = material.ComputeSurfaceSource()
    if not shader:
        shader, _, _ = material.ComputeSurfaceSource("mtlx")
    return shader if shader else None


def read_materials(
    stage: Usd.Stage, material_paths: Sequence[str], time: float, warnings: list[str] | None = None,
    reader: NetworkReader | None = None,
) -> tuple[tuple[Material, ...], np.ndarray]:
    """Read the materials bound to each object.

    Parameters
    ----------
    stage : Usd.Stage
    material_paths : sequence of str
        Per object (or per binding), the bound material's prim path ('' for none), e.g.
        ``StageScene.material_binding_paths()``.
    time : float
        Time code (shader inputs can be animated).
    warnings : list of str, optional
        Receives one line per fallback taken (missing textures, missing shaders, ...).
    reader : NetworkReader, optional
        Collects the attributes read and the primvars the networks use (a new one when None).

    Returns
    -------
    materials : tuple of Material
        One per distinct usable material path.
    index : (k,) int32
        Per object, the index into ``materials``; -1 for '' or an unusable material.
    """
    notes: list[str] = warnings if warnings is not None else []
    tc = Usd.TimeCode(time)
    reader = reader if reader is not None else NetworkReader(tc, notes)
    defaults = preview_surface_defaults()
    materials: list[Material] = []
    row_of: dict[str, int] = {}
    unrendered: list[str] = []
    glass: list[str] = []  # UsdPreviewSurfaces whose constant opacity below 1 makes them glass
    for path in dict.fromkeys(p for p in material_paths if p):  # loop over distinct materials
        prim = stage.GetPrimAtPath(path)
        if not prim or not prim.IsA(UsdShade.Material):
            notes.append(f"{path}: bound material is missing or not a Material; using the default material")
            row_of[path] = -1
            continue
        shader = surface_shader(UsdShade.Material(prim))
        if not shader:
            notes.append(f"{path}: material has no surface shader; using the default material")
            row_of[path] = -1
            continue
        sid = shader_id(shader)
        if sid in materialx.SURFACES:
            material = materialx.read_surface(shader, path, tc, notes, reader)
        else:
            if sid != "UsdPreviewSurface":
                notes.append(
                    f"{path}: surface shader {shader.GetPath()} is {sid or 'untyped'}, not UsdPreviewSurface; "
                    "reading its UsdPreviewSurface-named inputs"
                )
            material = read_material(shader, path, tc, defaults, notes, reader)
            if any(_authors(shader, name) for name in _NOT_RENDERED):
                unrendered.append(path)
            if material.is_dielectric:
                glass.append(path)
        row_of[path] = len(materials)
        materials.append(material)
    if unrendered:
        notes.append(f"{several(unrendered)}: inputs:occlusion and inputs:displacement are not rendered")
    if glass:
        notes.append(glass_warning(glass))
    row_of[""] = -1
    # one C-level lookup per object (a million instances are a million objects)
    index = np.fromiter(map(row_of.__getitem__, material_paths), dtype=np.int32, count=len(material_paths))
    return tuple(materials), index


# ---------------------------------------------------------------------- lights
_SUPPORTED = {
    "DistantLight": "distant",
    "SphereLight": "sphere",
    "RectLight": "rect",
    "DiskLight": "disk",
    "DomeLight": "dome",
    "DomeLight_1": "dome",
}


def _value(attr, time: Usd.TimeCode, default):
    if not attr:
        return default
    v = attr.Get(time)
    return default if v is None else v


def _linked(prim: Usd.Prim, name: str) -> bool:
    """Whether the light's ``collection:<name>`` restricts it (includes, excludes, an expression or
    ``includeRoot = false``): the default collection links the light to everything."""
    base = f"collection:{name}"
    for rel in ("includes", "excludes"):
        r = prim.GetRelationship(f"{base}:{rel}")
        if r and r.GetTargets():
            return True
    root = prim.GetAttribute(f"{base}:includeRoot")
    if root and root.HasAuthoredValue() and not bool(root.Get()):
        return True
    expr = prim.GetAttribute(f"{base}:membershipExpression")
    return bool(expr and expr.HasAuthoredValue() and str(expr.Get().GetText() if expr.Get() else "").strip())


def read_lights(stage: Usd.Stage, time: float) -> tuple[tuple[Light, ...], list[str]]:
    """Read the stage's lights at ``time``.

    Parameters
    ----------
    stage : Usd.Stage
    time : float

    Returns
    -------
    lights : tuple of Light
        In traversal order; ``world_from_light`` is (4, 4) float64 (column vectors).
    warnings : list of str
    """
    tc = Usd.TimeCode(time)
    xforms = UsdGeom.XformCache(tc)
    lights: list[Light] = []
    warnings: list[str] = []
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    for prim in stage.Traverse(predicate):  # loop over prims
        if not prim.HasAPI(UsdLux.LightAPI):
            continue
        type_name = str(prim.GetTypeName())
        path = str(prim.GetPath())
        kind = _SUPPORTED.get(type_name)
        if kind is None:
            warnings.append(f"{path}: {type_name or 'LightAPI'} lights are not supported; ignored")
            continue
        if UsdGeom.Imageable(prim).ComputeVisibility(tc) == UsdGeom.Tokens.invisible:
            continue
        api = UsdLux.LightAPI(prim)
        intensity = float(_value(api.GetIntensityAttr(), tc, 1.0))
        exposure = float(_value(api.GetExposureAttr(), tc, 0.0))
        color = np.array(list(_value(api.GetColorAttr(), tc, Gf.Vec3f(1, 1, 1))), dtype=np.float64)
        if bool(_value(api.GetEnableColorTemperatureAttr(), tc, False)):
            kelvin = float(_value(api.GetColorTemperatureAttr(), tc, 6500.0))
            color = color * np.array(list(UsdLux.BlackbodyTemperatureAsRgb(kelvin)), dtype=np.float64)
        radiance = intensity * 2.0**exposure * color
        for name in ("diffuse", "specular"):
            attr = prim.GetAttribute(f"inputs:{name}")
            if attr and attr.HasAuthoredValue() and float(attr.Get(tc)) != 1.0:
                warnings.append(f"{path}: inputs:{name} multiplier is not supported; ignored")
        if prim.HasAPI(UsdLux.ShapingAPI):
            warnings.append(f"{path}: light shaping (cone, focus, IES) is not supported; ignored")
        linked = [what for name, what in (("lightLink", "light"), ("shadowLink", "shadow")) if _linked(prim, name)]
        if linked:
            warnings.append(f"{path}: {' and '.join(linked)} linking is not supported; the light acts on every object")
        world_from_light = np.array(xforms.GetLocalToWorldTransform(prim), dtype=np.float64).T
        params: dict = {}
        if kind == "distant":
            params["angle"] = float(_value(UsdLux.DistantLight(prim).GetAngleAttr(), tc, 0.53))
        elif kind == "sphere":
            s = UsdLux.SphereLight(prim)
            params["radius"] = float(_value(s.GetRadiusAttr(), tc, 0.5))
            params["treat_as_point"] = bool(_value(s.GetTreatAsPointAttr(), tc, False))
        elif kind == "rect":
            r = UsdLux.RectLight(prim)
            params["width"] = float(_value(r.GetWidthAttr(), tc, 1.0))
            params["height"] = float(_value(r.GetHeightAttr(), tc, 1.0))
            if r.GetTextureFileAttr() and r.GetTextureFileAttr().Get(tc):
                warnings.append(f"{path}: rect light texture is not supported; using its constant color")
        elif kind == "disk":
            params["radius"] = float(_value(UsdLux.DiskLight(prim).GetRadiusAttr(), tc, 0.5))
        else:  # dome: its latitude-longitude texture, turned by its pole axis (usd/dome.py)
            params["texture"] = dome_texture(prim, tc, warnings)
            world_from_light = world_from_light @ pole_offset(prim)
        lights.append(
            Light(
                path=path,
                kind=kind,
                world_from_light=world_from_light,
                radiance=(float(radiance[0]), float(radiance[1]), float(radiance[2])),
                normalize=bool(_value(api.GetNormalizeAttr(), tc, False)),
                **params,
            )
        )
    return tuple(lights), warnings
