"""One UsdPreviewSurface shader into a ``scene.Material``: its inputs, their defaults, connections and fallbacks.

Every UsdPreviewSurface input the renderer models is resolved through
``GetValueProducingAttributes`` (connections to material interface inputs and
node graphs are followed); unauthored inputs take the defaults of the Sdr
registry (:func:`preview_surface_defaults`); an input driven by a node that
:mod:`semantics_cli.usd.network` reads becomes a per-hit
:class:`~semantics_cli.model.textures.Connection`, its constant the node's
``inputs:fallback``, else the surface's own value, else the default.
:mod:`semantics_cli.usd.shading` (every bound material) and
:mod:`semantics_cli.usd.materialx` (a UsdPreviewSurface under a MaterialX id)
read surfaces through :func:`read_material`.
"""

from __future__ import annotations

from pxr import Gf, Sdr, Usd, UsdShade  # the package __init__ registered our plugin first

from semantics_cli.model.scene import Material
from semantics_cli.usd.network import NetworkReader, shader_id

__all__ = ["preview_surface_defaults", "read_material"]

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
