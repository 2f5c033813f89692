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
:mod:`semantics_cli.usd.materialx`. Nothing here raises on odd
shading networks.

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
from pxr import Gf, Sdr, Usd, UsdGeom, UsdLux, UsdShade  # the package __init__ registered our plugin first

from semantics_cli.model.scene import Light, Material
from semantics_cli.model.warning_lines import several
from semantics_cli.usd.dome import dome_texture, pole_offset
from semantics_cli.usd.network import NetworkReader, shader_id

#: UsdPreviewSurface inputs the renderer reads -> Material field.
_INPUTS = {
    "diffuseColor": "diffuse_color",
    "emissiveColor": "emissive_color",
    "specularColor": "specular_color",
    "useSpecularWorkflow": "use_specular_workflow",
    "roughness": "roughness",
    "metallic": "metallic",
    "opacity": "opacity",
    "ior": "ior",
    "clearcoat": "clearcoat",
    "opacityThreshold": "opacity_threshold",
    "clearcoatRoughness": "clearcoat_roughness",
}
#: Inputs whose connection the renderer evaluates per hit -> Material field (``normal`` has no constant field).
_CONNECTABLE = {
    "diffuseColor": "diffuse_color",
    "emissiveColor": "emissive_color",
    "specularColor": "specular_color",
    "roughness": "roughness",
    "metallic": "metallic",
    "opacity": "opacity",
    "ior": "ior",
    "clearcoat": "clearcoat",
    "clearcoatRoughness": "clearcoat_roughness",
    "normal": "normal",
}
#: Inputs that are not rendered (named in one warning when authored).
_NOT_RENDERED = ("occlusion", "displacement")
#: Used when the Sdr registry has no UsdPreviewSurface definition.
_SPEC_DEFAULTS = {
    "diffuseColor": (0.18, 0.18, 0.18),
    "emissiveColor": (0.0, 0.0, 0.0),
    "specularColor": (0.0, 0.0, 0.0),
    "useSpecularWorkflow": 0,
    "roughness": 0.5,
    "metallic": 0.0,
    "opacity": 1.0,
    "ior": 1.5,
    "clearcoat": 0.0,
    "opacityThreshold": 0.0,
    "clearcoatRoughness": 0.01,
}
_CHANNELS = {"r": 0, "g": 1, "b": 2, "a": 3}


def preview_surface_defaults() -> dict:
    """UsdPreviewSurface input defaults from the Sdr registry (spec values if it is unavailable)."""
    out = dict(_SPEC_DEFAULTS)
    node = Sdr.Registry().GetShaderNodeByIdentifier("UsdPreviewSurface")
    if node is None:
        return out
    for name in _INPUTS:
        prop = node.GetShaderInput(name)
        value = prop.GetDefaultValue() if prop is not None else None
        if value is not None:
            out[name] = value
    return out


def _convert(name: str, value):
    """A USD value -> the Material field's Python type."""
    if name in ("diffuseColor", "emissiveColor", "specularColor"):
        if isinstance(value, (int, float)):
            return (float(value),) * 3
        v = list(value)
        return (float(v[0]), float(v[1]), float(v[2]))
    if name == "useSpecularWorkflow":
        return bool(int(value))
    if isinstance(value, (Gf.Vec2f, Gf.Vec3f, Gf.Vec4f, Gf.Vec3d, Gf.Vec4d, tuple, list)):
        return float(list(value)[0])
    return float(value)


_shader_id = shader_id


def _fallback_from_source(name: str, attr, time: Usd.TimeCode):
    """The value a connected (non-evaluable) shader output stands for, or None."""
    source = UsdShade.Shader(attr.GetPrim())
    fallback = source.GetInput("fallback") if source else None
    if not fallback or not fallback.GetAttr().HasAuthoredValue():
        return None
    value = fallback.Get(time)
    if value is None:
        return None
    comps = list(value) if not isinstance(value, (int, float)) else [float(value)]
    output = attr.GetBaseName()  # "rgb", "r", "a", "result", ...
    if name in ("diffuseColor", "emissiveColor", "specularColor"):
        if len(comps) >= 3:
            return tuple(float(c) for c in comps[:3])
        return (float(comps[0]),) * 3
    index = _CHANNELS.get(output, 0)
    return float(comps[index] if index < len(comps) else comps[0])


def _resolve_input(shader: UsdShade.Shader, name: str, default, time: Usd.TimeCode, where: str, warnings: list[str],
                   reader: NetworkReader | None = None):
    """``(constant value, Connection or None)`` of one surface input."""
    inp = shader.GetInput(name)
    if not inp:
        return _convert(name, default), None
    producers = inp.GetValueProducingAttributes()
    if not producers:
        if reader is not None:
            reader.attributes.append(inp.GetAttr())
        value = inp.Get(time)
        return _convert(name, value if value is not None else default), None
    attr = producers[0]
    if UsdShade.Utils.GetType(attr.GetName()) == UsdShade.AttributeType.Output:
        connection = reader.connection(inp, _CONNECTABLE[name]) if reader is not None and name in _CONNECTABLE else None
        value = _fallback_from_source(name, attr, time)
        used = "its inputs:fallback"
        if value is None:
            own = inp.GetAttr().Get(time) if inp.GetAttr().HasAuthoredValue() else None
            value, used = (own, "the surface's constant") if own is not None else (default, "the default")
        if connection is None or isinstance(connection, str):
            source = UsdShade.Shader(attr.GetPrim())
            sid = _shader_id(source) if source else ""
            why = f" ({connection})" if isinstance(connection, str) else ""
            warnings.append(
                f"{where}: inputs:{name} is driven by {attr.GetPrim().GetPath()} ({sid or 'unknown shader'}), "
                f"which the renderer does not evaluate{why}; using {used}"
            )
            connection = None
        return _convert(name, value), connection
    if reader is not None:
        reader.attributes.append(attr)
    value = attr.Get(time)
    return _convert(name, value if value is not None else default), None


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


def read_material(shader: UsdShade.Shader, path: str, tc: Usd.TimeCode, defaults: dict, notes: list[str],
                  reader: NetworkReader) -> Material:
    """One UsdPreviewSurface (or UsdPreviewSurface-like) surface shader into a Material."""
    values, connections = {}, []
    for name, field in _INPUTS.items():  # the inputs the renderer models (a dozen)
        value, connection = _resolve_input(shader, name, defaults[name], tc, str(shader.GetPath()), notes, reader)
        values[field] = value
        if connection is not None:
            connections.append(connection)
    normal = shader.GetInput("normal")
    if normal:
        got = reader.connection(normal, "normal")
        if isinstance(got, str):
            notes.append(f"{shader.GetPath()}: inputs:normal is driven by a node the renderer does not evaluate "
                         f"({got}); the geometry's normals are used")
        elif got is not None:
            connections.append(got)
    return Material(path=path, connections=tuple(connections), **values)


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
    from semantics_cli.usd import materialx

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
        sid = _shader_id(shader)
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
