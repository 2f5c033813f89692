"""Shading networks read with UsdShade into the per-hit connections of :mod:`semantics_cli.model.textures`.

Owns what a connected surface input becomes. :func:`read_connection`
follows an input to the shader output that produces it
(``GetValueProducingAttributes``: node graphs and material interface inputs
are passed through) and reads the node behind it:

* ``UsdUVTexture``: ``file`` (USD's asset resolution: relative to the layer
  that authors it, inside ``.usdz`` packages, ``<UDIM>`` tiles through
  ``UsdShade.UdimUtils``), ``st`` (constant, or a ``UsdPrimvarReader_float2``,
  possibly behind ``UsdTransform2d`` nodes, which compose), ``wrapS`` /
  ``wrapT``, ``sourceColorSpace``, ``scale``, ``bias``, ``fallback``; the output
  named by the connection picks the channels (rgb, r, g, b, a).
* ``UsdPrimvarReader_float/float2/float3/float4`` (and ``_int``, ``_normal``,
  ``_point``, ``_vector``): ``varname`` (token or string) and ``fallback``.
* MaterialX nodes authored as USD prims (``ND_*`` ids) are read by
  :mod:`semantics_cli.usd.materialx`, which registers its readers here.

Unauthored node inputs take the UsdPreviewSurface specification's defaults
(``fallback`` (0, 0, 0, 1), ``scale`` 1, ``bias`` 0, wrap ``useMetadata``,
colour space ``auto``, ``st`` (0, 0)). A node this module cannot read makes
:func:`read_connection` return None with a reason; the caller falls back to a
constant. An image that does not resolve or cannot be opened is kept as a
node with an empty key (the renderer uses the node's ``fallback``) and named
in a warning. Nothing here raises on odd networks.
"""

from __future__ import annotations

from collections.abc import Callable

from pxr import Sdf, Usd, UsdShade  # the package __init__ registered our plugin first

from semantics_cli.io import textures as iotex
from semantics_cli.model import textures as tx

__all__ = ["NODE_READERS", "NetworkReader", "shader_id"]

#: Output name -> RGBA components (UsdUVTexture's outputs; ``result`` of the primvar readers is set per type).
OUTPUT_CHANNELS = {"rgb": (0, 1, 2), "r": (0,), "g": (1,), "b": (2,), "a": (3,), "rgba": (0, 1, 2, 3)}
#: Components of each UsdPrimvarReader's ``result``.
PRIMVAR_READERS = {
    "UsdPrimvarReader_float": 1,
    "UsdPrimvarReader_int": 1,
    "UsdPrimvarReader_float2": 2,
    "UsdPrimvarReader_float3": 3,
    "UsdPrimvarReader_normal": 3,
    "UsdPrimvarReader_point": 3,
    "UsdPrimvarReader_vector": 3,
    "UsdPrimvarReader_float4": 4,
}
#: Readers of node types by shader id: ``fn(reader, shader, output_name, time) -> (node, channels) or str``.
NODE_READERS: dict[str, Callable] = {}


def shader_id(shader: UsdShade.Shader) -> str:
    """The shader's ``info:id`` ('' when unauthored)."""
    sid = shader.GetIdAttr().Get() if shader.GetIdAttr() else None
    return str(sid) if sid else ""


class _Once:
    """Appends to a list only the lines it does not hold yet (one warning per texture, not per input)."""

    def __init__(self, target: list[str]):
        self.target = target

    def append(self, line: str) -> None:
        if line not in self.target:
            self.target.append(line)


def _vec(value, n: int, default: tuple) -> tuple:
    """A USD value as ``n`` floats (scalars broadcast; short vectors padded from ``default``)."""
    if value is None:
        return tuple(float(x) for x in default)
    if isinstance(value, (int, float)):
        return (float(value),) * n
    comps = [float(x) for x in list(value)]
    return tuple((comps + list(default[len(comps):]))[:n])


class NetworkReader:
    """Reads connected inputs at one time code; collects warnings and every attribute it read.

    Parameters
    ----------
    time : Usd.TimeCode
    warnings : list of str
        Receives one line per missing file or unreadable node.

    Attributes
    ----------
    attributes : list of Usd.Attribute
        Every attribute read (whether the network might vary over time).
    primvars : set of str
        The primvar names the nodes read.
    """

    def __init__(self, time: Usd.TimeCode, warnings: list[str]):
        self.time = time
        self.warnings = _Once(warnings)
        self.attributes: list = []
        self.primvars: set[str] = set()
        self._probed: dict[str, str | None] = {}

    # ---------------------------------------------------------------- values
    def value(self, shader: UsdShade.Shader, name: str, default=None):
        """A node input's value, following connections to interface inputs; ``default`` when unauthored."""
        inp = shader.GetInput(name)
        if not inp:
            return default
        producers = inp.GetValueProducingAttributes()
        attr = producers[0] if producers else inp.GetAttr()
        if UsdShade.Utils.GetType(attr.GetName()) == UsdShade.AttributeType.Output:
            return default  # a node-to-node connection where a constant is expected: not evaluated
        self.attributes.append(attr)
        value = attr.Get(self.time)
        return default if value is None else value

    def source(self, shader: UsdShade.Shader, name: str):
        """``(shader, output name)`` producing a node input, or None when it is a constant."""
        inp = shader.GetInput(name)
        if not inp:
            return None
        producers = inp.GetValueProducingAttributes()
        if not producers:
            return None
        attr = producers[0]
        if UsdShade.Utils.GetType(attr.GetName()) != UsdShade.AttributeType.Output:
            return None
        src = UsdShade.Shader(attr.GetPrim())
        return (src, attr.GetBaseName()) if src else None

    # ---------------------------------------------------------------- nodes
    def node(self, shader: UsdShade.Shader, output: str):
        """``(node, channels)`` of a shader output, or a string saying why it cannot be evaluated."""
        sid = shader_id(shader)
        reader = NODE_READERS.get(sid)
        if reader is None:
            return f"{sid or 'an untyped shader'} is not evaluated"
        return reader(self, shader, output)

    def connection(self, inp: UsdShade.Input, field: str) -> tx.Connection | str | None:
        """The per-hit :class:`~semantics_cli.model.textures.Connection` of a surface input.

        None when the input is a constant (or unconnected); a string saying why
        when it is connected to something this module cannot evaluate.
        """
        producers = inp.GetValueProducingAttributes()
        if not producers:
            return None
        attr = producers[0]
        if UsdShade.Utils.GetType(attr.GetName()) != UsdShade.AttributeType.Output:
            return None
        src = UsdShade.Shader(attr.GetPrim())
        if not src:
            return f"{attr.GetPrim().GetPath()} is not a shader"
        got = self.node(src, attr.GetBaseName())
        if isinstance(got, str):
            return f"{src.GetPath()}: {got}"
        node, channels = got
        return tx.Connection(field, node, channels)

    # ---------------------------------------------------------------- coordinates
    def coordinates(self, shader: UsdShade.Shader, name: str, default=(0.0, 0.0), depth: int = 0):
        """Texture coordinates of a node input: ``(PrimvarNode or None, constant st, 2x3 transform)`` or a reason."""
        src = self.source(shader, name)
        if src is None:
            return None, _vec(self.value(shader, name), 2, default), tx.IDENTITY_2D
        node_shader, output = src
        sid = shader_id(node_shader)
        if sid == "UsdTransform2d" and depth < 8:
            inner = self.coordinates(node_shader, "in", (0.0, 0.0), depth + 1)
            if isinstance(inner, str):
                return inner
            pv, const, m = inner
            outer = tx.transform2d(_vec(self.value(node_shader, "scale"), 2, (1.0, 1.0)),
                                   float(self.value(node_shader, "rotation", 0.0)),
                                   _vec(self.value(node_shader, "translation"), 2, (0.0, 0.0)))
            return pv, const, tx.compose2d(outer, m)
        got = self.node(node_shader, output)
        if isinstance(got, str):
            return f"st from {node_shader.GetPath()}: {got}"
        node, channels = got
        if not isinstance(node, tx.PrimvarNode):
            return f"st from {node_shader.GetPath()} ({sid}) is not a primvar"
        if channels[:2] != (0, 1):  # another component order: make it explicit in the matrix
            return f"st from {node_shader.GetPath()} reads components {channels}"
        return node, (0.0, 0.0), tx.IDENTITY_2D

    # ---------------------------------------------------------------- images
    def image(self, shader: UsdShade.Shader, name: str = "file") -> tx.ImageRef:
        """The image a node input names, resolved by USD; an empty key (and a warning) when it cannot be read."""
        inp = shader.GetInput(name)
        attr = None
        if inp:
            producers = inp.GetValueProducingAttributes()
            attr = producers[0] if producers else inp.GetAttr()
        value = attr.Get(self.time) if attr else None
        if attr:
            self.attributes.append(attr)
        if value is None:
            return tx.ImageRef("", "")
        authored = value.path if isinstance(value, Sdf.AssetPath) else str(value)
        if not authored:
            return tx.ImageRef("", "")
        if UsdShade.UdimUtils.IsUdimIdentifier(authored):
            stack = attr.GetPropertyStack(self.time)
            layer = stack[0].layer if stack else None
            found = UsdShade.UdimUtils.ResolveUdimTilePaths(authored, layer) if layer is not None else []
            tiles = tuple(sorted((int(tile), path) for path, tile in found))  # loop: the tiles on disk
            readable = tuple((t, k) for t, k in tiles if self._readable(k, shader, authored))
            if not readable:
                self.warnings.append(f"{shader.GetPath()}: texture {authored!r}: no <UDIM> tile found; "
                                     "using its inputs:fallback")
                return tx.ImageRef("", authored)
            return tx.ImageRef(readable[0][1], authored, readable)
        resolved = value.resolvedPath if isinstance(value, Sdf.AssetPath) else ""
        if not resolved:
            self.warnings.append(f"{shader.GetPath()}: texture {authored!r} not found; using its inputs:fallback")
            return tx.ImageRef("", authored)
        if not self._readable(resolved, shader, authored):
            return tx.ImageRef("", authored)
        return tx.ImageRef(resolved, authored)

    def _readable(self, key: str, shader, authored: str) -> bool:
        if key not in self._probed:
            self._probed[key] = iotex.probe(key)
        problem = self._probed[key]
        if problem is not None:
            self.warnings.append(f"{shader.GetPath()}: texture {authored!r} cannot be read ({problem}); "
                                 "using its inputs:fallback")
        return problem is None


# ---------------------------------------------------------------------- UsdPreviewSurface nodes
def _uv_texture(reader: NetworkReader, shader: UsdShade.Shader, output: str):
    channels = OUTPUT_CHANNELS.get(output)
    if channels is None:
        return f"output {output!r} of UsdUVTexture is not one of rgb, r, g, b, a"
    coords = reader.coordinates(shader, "st")
    if isinstance(coords, str):
        return coords
    st_node, st_value, transform = coords
    if st_node is not None:
        reader.primvars.add(st_node.name)
    wrap = [str(reader.value(shader, n, "useMetadata")) for n in ("wrapS", "wrapT")]
    wrap = [w if w in tx.WRAP_MODES else "useMetadata" for w in wrap]
    space = str(reader.value(shader, "sourceColorSpace", "auto"))
    node = tx.TextureNode(
        image=reader.image(shader),
        st=st_node,
        st_value=st_value,
        transform=transform,
        wrap_s=wrap[0],
        wrap_t=wrap[1],
        color_space=space if space in tx.COLOR_SPACES else "auto",
        scale=_vec(reader.value(shader, "scale"), 4, (1.0, 1.0, 1.0, 1.0)),
        bias=_vec(reader.value(shader, "bias"), 4, (0.0, 0.0, 0.0, 0.0)),
        fallback=_vec(reader.value(shader, "fallback"), 4, (0.0, 0.0, 0.0, 1.0)),
    )
    return node, channels


def _primvar_reader(reader: NetworkReader, shader: UsdShade.Shader, output: str):
    size = PRIMVAR_READERS[shader_id(shader)]
    name = reader.value(shader, "varname", "")
    name = str(name)
    if name.startswith("primvars:"):
        name = name[len("primvars:"):]
    if not name:
        return "UsdPrimvarReader without inputs:varname"
    reader.primvars.add(name)
    fallback = _vec(reader.value(shader, "fallback"), 4, (0.0, 0.0, 0.0, 0.0))
    return tx.PrimvarNode(name, fallback), tuple(range(size))


NODE_READERS["UsdUVTexture"] = _uv_texture
for _sid in PRIMVAR_READERS:  # the primvar reader types
    NODE_READERS[_sid] = _primvar_reader
