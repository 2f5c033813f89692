"""MaterialX surface shaders and nodes authored as USD prims (``info:id`` ``ND_*``), mapped onto scenesem's BSDF.

The usd-core wheel has no usdMtlx plugin, so ``.mtlx`` files referenced from a
layer do not compose (the stage reports the failed reference); what this
module reads is MaterialX as USD prims, as usdMtlx, Houdini, Omniverse and
other exporters write it: a Material whose ``outputs:mtlx:surface`` is a
Shader with a MaterialX node id, fed by node graphs of MaterialX nodes. The
MaterialX Python package is not used: UsdShade already walks the network,
and the package's value would be reading ``.mtlx`` documents, which
do not compose here.

Surfaces (:data:`SURFACES`):

* ``ND_standard_surface_surfaceshader``: diffuse colour ``base * base_color``,
  ``metalness``, roughness ``specular_roughness``, index ``specular_IOR``
  (the metallic workflow's F0), ``coat`` / ``coat_roughness`` (the clearcoat
  layer), emission ``emission * emission_color``, ``opacity`` (its mean, as
  coverage: MaterialX opacity is alpha), ``transmission`` > 0 as a smooth
  clear dielectric of index ``specular_IOR`` (a transmission below 1, or a
  rough one, is named in the warning), ``normal`` from an
  ``ND_normalmap`` of an image. The MaterialX defaults apply where unauthored
  (base 0.8, base_color 1, specular_roughness 0.2, specular_IOR 1.5, coat_roughness 0.1,
  emission_color 1, opacity 1). Inputs the BSDF has no counterpart for (specular weight or colour other than 1,
  subsurface, sheen, thin film, anisotropy, coloured transmission or coat, ...)
  are named in one warning per material when authored away from their default.
* ``ND_UsdPreviewSurface_surfaceshader``: the UsdPreviewSurface inputs, read as
  :mod:`semantics_cli.usd.shading` reads UsdPreviewSurface.

Nodes (registered with :mod:`semantics_cli.usd.network`): ``ND_image_*`` and
``ND_tiledimage_*`` (``file`` with its ``colorSpace`` metadata,
``srgb_texture`` decoding as sRGB, else raw; ``default`` as the fallback;
``uaddressmode`` / ``vaddressmode`` periodic, clamp, mirror, constant (as
black); ``uvtiling`` / ``uvoffset``), ``ND_texcoord_vector2`` (primvar ``st``,
``st<index>`` above 0), ``ND_geompropvalue_*`` (the primvar ``geomprop``),
``ND_place2d_vector2`` (-pivot, divide by scale, rotate counter-clockwise,
-offset, +pivot), ``ND_normalmap`` over an image, and the MaterialX versions of
the UsdPreviewSurface nodes (``ND_UsdUVTexture``, ``ND_UsdPrimvarReader_*``,
``ND_UsdTransform2d``). Other nodes (math, noise, mixes) are not evaluated:
the input they feed takes its constant, and the warning names them.
"""

from __future__ import annotations

from pxr import Usd, UsdShade  # the package __init__ registered our plugin first

from semantics_cli.model import textures as tx
from semantics_cli.model.scene import Material
from semantics_cli.usd import network
from semantics_cli.usd.network import NetworkReader, _vec, shader_id
from semantics_cli.usd.preview_surface import preview_surface_defaults, read_material

__all__ = ["SURFACES", "read_surface"]

STANDARD_SURFACE = "ND_standard_surface_surfaceshader"
PREVIEW_SURFACE = "ND_UsdPreviewSurface_surfaceshader"
#: MaterialX surface shader ids this module maps.
SURFACES: frozenset[str] = frozenset({STANDARD_SURFACE, PREVIEW_SURFACE})

#: standard_surface defaults (MaterialX 1.38 stdlib) of the inputs read or checked.
DEFAULTS = {
    "base": 0.8, "base_color": (1.0, 1.0, 1.0), "metalness": 0.0, "specular": 1.0, "specular_color": (1.0, 1.0, 1.0),
    "specular_roughness": 0.2, "specular_IOR": 1.5, "transmission": 0.0, "coat": 0.0, "coat_roughness": 0.1,
    "emission": 0.0, "emission_color": (1.0, 1.0, 1.0), "opacity": (1.0, 1.0, 1.0),
}
#: Inputs without a counterpart, and the value at which they do nothing.
UNSUPPORTED = {
    "specular": 1.0, "specular_color": (1.0, 1.0, 1.0), "diffuse_roughness": 0.0, "specular_anisotropy": 0.0,
    "transmission_color": (1.0, 1.0, 1.0), "transmission_depth": 0.0, "transmission_scatter": (0.0, 0.0, 0.0),
    "transmission_dispersion": 0.0, "transmission_extra_roughness": 0.0, "subsurface": 0.0, "sheen": 0.0,
    "coat_color": (1.0, 1.0, 1.0), "coat_anisotropy": 0.0, "coat_IOR": 1.5, "coat_affect_color": 0.0,
    "coat_affect_roughness": 0.0, "thin_film_thickness": 0.0, "thin_walled": False, "coat_normal": None,
    "tangent": None,
}
_ADDRESS = {"periodic": "repeat", "clamp": "clamp", "mirror": "mirror", "constant": "black"}
_SRGB_SPACES = {"srgb_texture", "srgb", "sRGB", "srgb_rec709", "g22_rec709"}


def _output_channels(shader: UsdShade.Shader, output: str) -> tuple[int, ...]:
    """RGBA components of a MaterialX node's ``out`` by its type (from the node id's suffix)."""
    sid = shader_id(shader)
    if sid.endswith(("_color4", "_vector4")):
        return (0, 1, 2, 3)
    if sid.endswith(("_color3", "_vector3")):
        return (0, 1, 2)
    if sid.endswith("_vector2"):
        return (0, 1)
    return (0,)


def _image(reader: NetworkReader, shader: UsdShade.Shader, output: str, tiled: bool = False):
    coords = _texcoord(reader, shader, "texcoord")
    if isinstance(coords, str):
        return coords
    st_node, matrix = coords
    if tiled:
        tiling = _vec(reader.value(shader, "uvtiling"), 2, (1.0, 1.0))
        offset = _vec(reader.value(shader, "uvoffset"), 2, (0.0, 0.0))
        matrix = tx.compose2d(((tiling[0], 0.0, -offset[0]), (0.0, tiling[1], -offset[1])), matrix)
    inp = shader.GetInput("file")
    space = inp.GetAttr().GetColorSpace() if inp else ""
    channels = _output_channels(shader, output)
    default = _vec(reader.value(shader, "default"), len(channels), (0.0, 0.0, 0.0, 0.0))
    fallback = tuple(default[i] if i < len(default) else 0.0 for i in range(3)) + (1.0,)
    if len(channels) == 4:
        fallback = tuple(default)
    elif len(channels) == 1:
        fallback = (default[0], default[0], default[0], 1.0)
    if st_node is not None:
        reader.primvars.add(st_node.name)
    node = tx.TextureNode(
        image=reader.image(shader),
        st=st_node,
        st_value=(0.0, 0.0),
        transform=matrix,
        wrap_s=_ADDRESS.get(str(reader.value(shader, "uaddressmode", "periodic")), "repeat"),
        wrap_t=_ADDRESS.get(str(reader.value(shader, "vaddressmode", "periodic")), "repeat"),
        color_space="sRGB" if str(space) in _SRGB_SPACES else "raw",
        fallback=fallback,
    )
    return node, channels if len(channels) > 1 else (0,)


def _texcoord(reader: NetworkReader, shader: UsdShade.Shader, name: str, depth: int = 0):
    """(PrimvarNode, 2x3 matrix) of a MaterialX texcoord input (unconnected: the default texcoord, primvar st)."""
    src = reader.source(shader, name)
    if src is None:
        return tx.PrimvarNode("st"), tx.IDENTITY_2D
    node_shader, output = src
    sid = shader_id(node_shader)
    if sid == "ND_place2d_vector2" and depth < 8:
        inner = _texcoord(reader, node_shader, "texcoord", depth + 1)
        if isinstance(inner, str):
            return inner
        pv, m = inner
        pivot = _vec(reader.value(node_shader, "pivot"), 2, (0.0, 0.0))
        scale = _vec(reader.value(node_shader, "scale"), 2, (1.0, 1.0))
        rotate = float(reader.value(node_shader, "rotate", 0.0))
        offset = _vec(reader.value(node_shader, "offset"), 2, (0.0, 0.0))
        if int(reader.value(node_shader, "operationorder", 0)) != 0:
            return f"{node_shader.GetPath()}: place2d operationorder TRS is not evaluated"
        sx = 1.0 / scale[0] if scale[0] else 0.0
        sy = 1.0 / scale[1] if scale[1] else 0.0
        place = tx.compose2d(((1.0, 0.0, pivot[0] - offset[0]), (0.0, 1.0, pivot[1] - offset[1])),
                             tx.compose2d(tx.transform2d((sx, sy), rotate, (0.0, 0.0)),
                                          ((1.0, 0.0, -pivot[0]), (0.0, 1.0, -pivot[1]))))
        return pv, tx.compose2d(place, m)
    if sid == "ND_UsdTransform2d" and depth < 8:
        got = reader.coordinates(node_shader, "in", depth=depth + 1)
        if isinstance(got, str):
            return got
        pv, _, m = got
        outer = tx.transform2d(_vec(reader.value(node_shader, "scale"), 2, (1.0, 1.0)),
                               float(reader.value(node_shader, "rotation", 0.0)),
                               _vec(reader.value(node_shader, "translation"), 2, (0.0, 0.0)))
        return pv, tx.compose2d(outer, m)
    got = reader.node(node_shader, output)
    if isinstance(got, str):
        return f"texcoord from {node_shader.GetPath()}: {got}"
    node, _ = got
    if not isinstance(node, tx.PrimvarNode):
        return f"texcoord from {node_shader.GetPath()} ({sid}) is not a primvar"
    return node, tx.IDENTITY_2D


def _texcoord_node(reader: NetworkReader, shader: UsdShade.Shader, output: str):
    index = int(reader.value(shader, "index", 0))
    name = "st" if index == 0 else f"st{index}"
    reader.primvars.add(name)
    return tx.PrimvarNode(name), (0, 1)


def _geomprop(reader: NetworkReader, shader: UsdShade.Shader, output: str):
    name = str(reader.value(shader, "geomprop", ""))
    if not name:
        return "geompropvalue without inputs:geomprop"
    reader.primvars.add(name)
    channels = _output_channels(shader, output)
    default = _vec(reader.value(shader, "default"), 4, (0.0, 0.0, 0.0, 0.0))
    return tx.PrimvarNode(name, default), channels


def _normalmap(reader: NetworkReader, shader: UsdShade.Shader, output: str):
    """``ND_normalmap``: its ``in`` image decoded from [0, 1] to [-1, 1] (the same scale 2 / bias -1 as USD maps)."""
    src = reader.source(shader, "in")
    if src is None:
        return "normalmap without an image at inputs:in"
    got = reader.node(*src)
    if isinstance(got, str):
        return got
    node, channels = got
    if not isinstance(node, tx.TextureNode):
        return "normalmap of something other than an image"
    if str(reader.value(shader, "space", "tangent")) != "tangent":
        return "normalmap in object space is not evaluated"
    strength = float(reader.value(shader, "scale", 1.0))
    sc = tuple(2.0 * node.scale[i] * (strength if i < 2 else 1.0) for i in range(3)) + (node.scale[3],)
    bi = tuple((2.0 * node.bias[i] - 1.0) * (strength if i < 2 else 1.0) for i in range(3)) + (node.bias[3],)
    from dataclasses import replace

    return replace(node, scale=sc, bias=bi), (0, 1, 2)


def _register() -> None:
    readers = network.NODE_READERS
    for kind in ("color3", "color4", "float", "vector2", "vector3", "vector4"):  # the image node types
        readers[f"ND_image_{kind}"] = _image
        readers[f"ND_tiledimage_{kind}"] = lambda r, s, o: _image(r, s, o, tiled=True)
        readers[f"ND_geompropvalue_{kind}"] = _geomprop
    readers["ND_texcoord_vector2"] = _texcoord_node
    readers["ND_normalmap"] = _normalmap
    readers["ND_normalmap_float"] = _normalmap
    readers["ND_normalmap_vector2"] = _normalmap
    readers["ND_UsdUVTexture"] = network.NODE_READERS["UsdUVTexture"]
    readers["ND_UsdUVTexture_23"] = network.NODE_READERS["UsdUVTexture"]
    for sid, size in (("ND_UsdPrimvarReader_float", 1), ("ND_UsdPrimvarReader_integer", 1),
                      ("ND_UsdPrimvarReader_vector2", 2), ("ND_UsdPrimvarReader_vector3", 3),
                      ("ND_UsdPrimvarReader_color3", 3), ("ND_UsdPrimvarReader_vector4", 4),
                      ("ND_UsdPrimvarReader_color4", 4)):  # MaterialX's primvar reader types
        readers[sid] = lambda r, s, o, n=size: _mx_primvar(r, s, n)


def _mx_primvar(reader: NetworkReader, shader: UsdShade.Shader, size: int):
    name = str(reader.value(shader, "varname", ""))
    if not name:
        return "UsdPrimvarReader without inputs:varname"
    reader.primvars.add(name)
    return tx.PrimvarNode(name, _vec(reader.value(shader, "fallback"), 4, (0.0, 0.0, 0.0, 0.0))), tuple(range(size))


_register()


# ---------------------------------------------------------------------- surfaces
def _authored_away(shader: UsdShade.Shader, name: str, neutral, tc: Usd.TimeCode) -> bool:
    """Whether an input is connected, or authored with a value other than ``neutral``."""
    inp = shader.GetInput(name)
    if not inp:
        return False
    if inp.HasConnectedSource():
        return True
    if not inp.GetAttr().HasAuthoredValue() or neutral is None:
        return inp.GetAttr().HasAuthoredValue() and neutral is None
    value = inp.Get(tc)
    if isinstance(neutral, tuple):
        return tuple(round(float(x), 6) for x in list(value)) != tuple(round(float(x), 6) for x in neutral)
    if isinstance(neutral, bool):
        return bool(value) != neutral
    return round(float(value), 6) != round(float(neutral), 6)


def _input(reader: NetworkReader, shader: UsdShade.Shader, name: str, field: str, size: int, unsupported: list):
    """(constant, Connection or None) of a standard_surface input (a node it cannot read is named in ``unsupported``)."""
    default = DEFAULTS[name]
    constant = _vec(reader.value(shader, name), size, default if isinstance(default, tuple) else (default,) * size)
    inp = shader.GetInput(name)
    if not inp:
        return constant, None
    got = reader.connection(inp, field)
    if isinstance(got, str):
        unsupported.append(f"{name} ({got})")
        return constant, None
    return constant, got


def read_surface(shader: UsdShade.Shader, path: str, tc: Usd.TimeCode, notes: list[str],
                 reader: NetworkReader) -> Material:
    """A MaterialX surface shader (one of :data:`SURFACES`) into a Material; one warning names what is not mapped."""
    if shader_id(shader) == PREVIEW_SURFACE:
        return read_material(shader, path, tc, preview_surface_defaults(), notes, reader)
    unsupported: list[str] = []
    connections: list[tx.Connection] = []
    base, base_c = _input(reader, shader, "base", "diffuse_color", 1, unsupported)
    colour, colour_c = _input(reader, shader, "base_color", "diffuse_color", 3, unsupported)
    diffuse = tuple(base[0] * c for c in colour)
    if colour_c is not None:
        if base_c is not None:
            unsupported.append("base and base_color both connected (base taken as its constant)")
        connections.append(tx.Connection("diffuse_color", colour_c.node, colour_c.channels, (base[0],) * 3))
    elif base_c is not None:
        connections.append(tx.Connection("diffuse_color", base_c.node, base_c.channels[:1], colour))
    emission, emission_c = _input(reader, shader, "emission", "emissive_color", 1, unsupported)
    ecolour, ecolour_c = _input(reader, shader, "emission_color", "emissive_color", 3, unsupported)
    emissive = tuple(emission[0] * c for c in ecolour)
    if ecolour_c is not None:
        connections.append(tx.Connection("emissive_color", ecolour_c.node, ecolour_c.channels, (emission[0],) * 3))
    elif emission_c is not None:
        connections.append(tx.Connection("emissive_color", emission_c.node, emission_c.channels[:1], ecolour))
    scalars = {}
    for name, field in (("metalness", "metallic"), ("specular_roughness", "roughness"), ("specular_IOR", "ior"),
                        ("coat", "clearcoat"), ("coat_roughness", "clearcoat_roughness")):  # one-to-one inputs
        value, conn = _input(reader, shader, name, field, 1, unsupported)
        scalars[field] = value[0]
        if conn is not None:
            connections.append(tx.Connection(field, conn.node, conn.channels[:1]))
    opacity_value, opacity_c = _input(reader, shader, "opacity", "opacity", 3, unsupported)
    opacity = sum(opacity_value) / 3.0
    if opacity_c is not None:
        connections.append(tx.Connection("opacity", opacity_c.node, opacity_c.channels[:1]))
    elif opacity < 1.0:  # MaterialX opacity is coverage: a constant one still is, not glass
        connections.append(tx.Connection("opacity", tx.ConstantNode((opacity,) * 4), (0,)))
    transmission, transmission_c = _input(reader, shader, "transmission", "opacity", 1, unsupported)
    if transmission_c is not None:
        unsupported.append("a connected transmission (taken as its constant)")
    glass = transmission[0] > 0.0
    if 0.0 < transmission[0] < 1.0:
        unsupported.append(f"transmission {transmission[0]:g} (rendered as 1: clear glass)")
    if glass and scalars["roughness"] > 0.0:
        unsupported.append(f"specular_roughness {scalars['roughness']:g} of the transmission (the glass is smooth)")
    normal = shader.GetInput("normal")
    if normal:
        got = reader.connection(normal, "normal")
        if isinstance(got, str):
            unsupported.append(f"normal ({got})")
        elif got is not None:
            connections.append(got)
    for name, neutral in UNSUPPORTED.items():  # inputs without a counterpart
        if _authored_away(shader, name, neutral, tc):
            unsupported.append(name)
    if unsupported:
        notes.append(f"{path}: MaterialX {STANDARD_SURFACE} inputs not rendered: {', '.join(unsupported)}")
    return Material(
        path=path,
        diffuse_color=diffuse,
        emissive_color=emissive,
        roughness=scalars["roughness"],
        metallic=scalars["metallic"],
        opacity=0.0 if glass else 1.0,
        ior=scalars["ior"],
        clearcoat=scalars["clearcoat"],
        clearcoat_roughness=scalars["clearcoat_roughness"],
        connections=tuple(c for c in connections if not (glass and c.input == "opacity")),
    )
