"""Materials evaluated at hits: per-hit BSDF columns where inputs are connected, normal maps, primvar reads.

A frame whose materials are all constants never comes here past
:attr:`SurfaceShading.active` (False): the stages index the frame's
``MaterialTable`` by material row, as before. Otherwise
:meth:`SurfaceShading.evaluate` turns a batch of hits into a ``MaterialTable``
with **one column per hit** (the stages then index it with ``arange(n)``):
the hit's material row, with every connected input replaced by its value at
the hit, then the same derivation as the constant rows
(:func:`semantics_cli.render.bsdf.derive`: metallic / specular workflow, F0,
alpha, coat), so a hit of an unconnected material gets exactly its row's
numbers (in float32).

* Primvars (``UsdPrimvarReader_*``, displayColor, texture coordinates) are
  interpolated with the hit's barycentrics from the three corner values
  (``FrameScene.primvars``); a triangle whose object does not author the
  primvar reads the node's fallback.
* Textures are looked up by :class:`~semantics_cli.render.textures.FrameTextures`
  with a footprint from the ray cone (:func:`texture_footprint`).
* ``normal`` (a tangent-space normal map: the value after the texture's
  scale and bias is ``(x, y, z)`` in (tangent, bitangent, normal)) bends the
  shading normal. Tangent and bitangent are the st derivatives of the hit
  triangle (dp/ds, dp/dt), made orthonormal against the interpolated normal
  (Gram-Schmidt, the bitangent's handedness kept); the map is applied on the
  triangle's front and the result mirrored for hits on its back, and a mapped
  normal that would face away from the ray is brought back to its side.
  Triangles with degenerate st keep their normal.
* ``opacity`` only decides where a surface is (cut-outs, coverage: see
  ``render/cutout.py``), not how it scatters.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from semantics_cli.model.scene import FrameScene
from semantics_cli.model.textures import Connection, PrimvarNode, TextureNode
from semantics_cli.render import vec
from semantics_cli.render.bsdf import MaterialTable, derive
from semantics_cli.render.surface import Interaction, SurfaceTable
from semantics_cli.render.textures import FrameTextures, texture_nodes

_F32 = np.float32
#: Inputs that change the BSDF (opacity is presence only).
_BSDF_INPUTS = ("diffuse_color", "emissive_color", "specular_color", "metallic", "roughness", "clearcoat",
                "clearcoat_roughness", "ior")
_COLOURS = {"diffuse_color": "base", "emissive_color": "emissive", "specular_color": "specular"}
_SCALARS = {"metallic": "metallic", "roughness": "roughness", "clearcoat": "clearcoat",
            "clearcoat_roughness": "clearcoat_roughness", "ior": "ior"}


def interpolate_primvar(frame: FrameScene, node: PrimvarNode, prim: np.ndarray, u: np.ndarray,
                        v: np.ndarray) -> np.ndarray:
    """RGBA-like (4, n) float32 of a primvar at hits (barycentric interpolation; the fallback where unauthored)."""
    n = prim.shape[0]
    out = np.broadcast_to(np.asarray(node.fallback, dtype=_F32)[:, None], (4, n)).copy()
    pv = frame.primvars.get(node.name)
    if pv is None or n == 0:
        return out
    rows = pv.corners[prim]  # (n, 3)
    has = rows[:, 0] >= 0
    if not has.any():
        return out
    sel = np.flatnonzero(has) if not has.all() else None
    r = rows if sel is None else rows[sel]
    uu = u if sel is None else u[sel]
    vv = v if sel is None else v[sel]
    w0 = (_F32(1.0) - uu - vv)[:, None]
    values = pv.values[r[:, 0]] * w0 + pv.values[r[:, 1]] * uu[:, None] + pv.values[r[:, 2]] * vv[:, None]
    d = values.shape[1]
    if sel is None:
        out[:d] = values.T
    else:
        out[:d, sel] = values.T
    return out


class SurfaceShading:
    """The frame's connected material inputs, evaluated per hit (see the module docstring).

    Parameters
    ----------
    frame : FrameScene
    materials : MaterialTable
        The frame's material rows.
    table : SurfaceTable
        The frame's triangles.

    Attributes
    ----------
    active : bool
        Some material has an input evaluated per hit (else :meth:`evaluate` is never needed).
    textures : FrameTextures or None
    """

    def __init__(self, frame: FrameScene, materials: MaterialTable, table: SurfaceTable,
                 textures: FrameTextures | None = None):
        self.frame = frame
        self.materials = materials
        self.table = table
        # per material row: its connections that change the BSDF or the normal
        self.rows: dict[int, tuple[Connection, ...]] = {}
        for row, material in enumerate(frame.materials):  # loop over materials
            mine = tuple(c for c in material.connections if c.input in _BSDF_INPUTS or c.input == "normal")
            if mine:
                self.rows[row] = mine
        self.active = bool(self.rows)
        if textures is None and self.active and texture_nodes(frame):
            textures = FrameTextures(frame)
        self.textures = textures
        self.row_mask = np.zeros(materials.kind.shape[0], dtype=bool)
        for row in self.rows:  # loop over connected materials
            self.row_mask[row] = True

    @property
    def warnings(self) -> list[str]:
        return self.textures.warnings if self.textures is not None else []

    # ---------------------------------------------------------------- nodes
    def node_values(self, node, prim: np.ndarray, u: np.ndarray, v: np.ndarray,
                    width: np.ndarray | None) -> np.ndarray:
        """(4, n) float32 output of a node at hits; ``width`` (n,): the world-space footprint (ray cone)."""
        if isinstance(node, PrimvarNode):
            return interpolate_primvar(self.frame, node, prim, u, v)
        if isinstance(node, TextureNode):
            if node.st is None:
                st = np.broadcast_to(np.asarray(node.st_value, dtype=_F32)[:, None], (2, prim.shape[0]))
                footprint = None
            else:
                st = interpolate_primvar(self.frame, node.st, prim, u, v)[:2]
                footprint = None if width is None else texture_footprint(self.table, self.frame, node.st.name,
                                                                         prim, width)
            if self.textures is None:
                return np.broadcast_to(np.asarray(node.fallback, dtype=_F32)[:, None], (4, prim.shape[0])).copy()
            return self.textures.lookup(node, st, footprint)
        raise TypeError(f"not a shading node: {node!r}")

    def connection_value(self, c: Connection, prim, u, v, width) -> np.ndarray:
        """(k, n) float32 value of a connection at hits (k = 3 for colours and normals, 1 for scalars)."""
        rgba = self.node_values(c.node, prim, u, v, width)
        comps = rgba[list(c.channels)]
        size = 1 if c.input in _SCALARS else 3
        if comps.shape[0] < size:
            comps = np.broadcast_to(comps[:1], (size, comps.shape[1]))
        comps = np.array(comps[:size], dtype=_F32)
        factor = np.asarray(c.factor, dtype=_F32)
        comps *= factor[:size, None] if factor.shape[0] >= size else factor[0]
        return comps

    # ---------------------------------------------------------------- hits
    def evaluate(self, mat: np.ndarray, prim: np.ndarray, u: np.ndarray, v: np.ndarray, si: Interaction,
                 width: np.ndarray | None = None) -> tuple[MaterialTable, np.ndarray, Interaction]:
        """The per-hit BSDF table, its column of each hit (``arange(n)``) and the (normal-mapped) interaction.

        When none of the hits has a connected material, the frame's own table, ``mat`` and ``si``.
        """
        mat = np.asarray(mat, dtype=np.int64)
        if not self.active or not self.row_mask[mat].any():
            return self.materials, mat, si
        n = mat.shape[0]
        base = self.materials
        inputs = base.inputs.take(mat)
        normal_values = None
        for row, connections in self.rows.items():  # loop over connected materials present
            sel = np.flatnonzero(mat == row)
            if sel.size == 0:
                continue
            p, uu, vv = prim[sel], u[sel], v[sel]
            w = None if width is None else width[sel]
            for c in connections:  # the material's connected inputs
                value = self.connection_value(c, p, uu, vv, w)
                if c.input == "normal":
                    if normal_values is None:
                        normal_values = (np.zeros((3, n), dtype=_F32), np.zeros(n, dtype=bool), {})
                    normal_values[0][:, sel] = value
                    normal_values[1][sel] = True
                    normal_values[2][row] = c
                elif c.input in _COLOURS:
                    getattr(inputs, _COLOURS[c.input])[:, sel] = value
                else:
                    getattr(inputs, _SCALARS[c.input])[sel] = value[0]
        table = derive(inputs, base.kind[mat], np.float32, ())
        table = replace(table, kind=np.ascontiguousarray(base.kind[mat]))
        if normal_values is not None:
            si = self._normal_mapped(si, prim, u, v, mat, normal_values)
        return table, np.arange(n, dtype=np.int64), si

    def _normal_mapped(self, si: Interaction, prim, u, v, mat, normal_values) -> Interaction:
        values, mapped, connection_of = normal_values
        ns = si.ns.copy()
        for row, c in connection_of.items():  # loop over normal-mapped materials
            node = c.node
            st_node = node.st if isinstance(node, TextureNode) else None
            if st_node is None:
                continue
            sel = np.flatnonzero(mapped & (mat == row))
            if sel.size == 0:
                continue
            tangent, bitangent, ok = st_tangents(self.table, self.frame, st_node.name, prim[sel], u[sel], v[sel])
            sel, tangent, bitangent = sel[ok], tangent[:, ok], bitangent[:, ok]
            if sel.size == 0:
                continue
            side = np.where(si.front[sel], _F32(1.0), _F32(-1.0))
            n_front = vec.take(si.ns, sel) * side  # the shading normal on the triangle's front
            bent = apply_normal_map(vec.take(values, sel), n_front, tangent, bitangent) * side
            ng = vec.take(si.ng, sel)
            bent = keep_above(bent, ng)
            for comp in range(3):  # three components
                ns[comp, sel] = bent[comp]
        return replace(si, ns=ns)


def st_tangents(table: SurfaceTable, frame: FrameScene, name: str, prim: np.ndarray, u, v):
    """dp/ds and dp/dt (3, n) float32 of the hit triangles from primvar ``name``; ``ok`` (n,) where defined."""
    n = prim.shape[0]
    pv = frame.primvars.get(name)
    zeros = np.zeros((3, n), dtype=_F32)
    if pv is None:
        return zeros, zeros, np.zeros(n, dtype=bool)
    rows = pv.corners[prim]
    has = rows[:, 0] >= 0
    r = np.maximum(rows, 0)
    st0, st1, st2 = pv.values[r[:, 0], :2], pv.values[r[:, 1], :2], pv.values[r[:, 2], :2]
    d1 = (st1 - st0).T.astype(_F32)
    d2 = (st2 - st0).T.astype(_F32)
    det = d1[0] * d2[1] - d2[0] * d1[1]
    ok = has & (np.abs(det) > _F32(1e-12))
    inv = np.where(ok, _F32(1.0) / np.where(ok, det, _F32(1.0)), _F32(0.0))
    e1 = np.take(table.e1, prim, axis=1)
    e2 = np.take(table.e2, prim, axis=1)
    tangent = (e1 * d2[1] - e2 * d1[1]) * inv
    bitangent = (e2 * d1[0] - e1 * d2[0]) * inv
    return tangent, bitangent, ok


def apply_normal_map(values: np.ndarray, normal: np.ndarray, tangent: np.ndarray, bitangent: np.ndarray) -> np.ndarray:
    """World normals (3, n) of tangent-space ``values`` (3, n) about unit ``normal`` and the st derivatives."""
    t = tangent - normal * vec.dot(tangent, normal)
    t = t / np.maximum(vec.norm(t), _F32(1e-20))
    handed = np.where(vec.dot(vec.cross(normal, t), bitangent) < 0, _F32(-1.0), _F32(1.0))
    b = vec.cross(normal, t) * handed
    out = t * values[0] + b * values[1] + normal * values[2]
    length = vec.norm(out)
    good = length > _F32(1e-12)
    return np.where(good, out / np.where(good, length, _F32(1.0)), normal).astype(_F32)


def keep_above(n: np.ndarray, ng: np.ndarray, floor: float = 0.01) -> np.ndarray:
    """Normals (3, n) bent back to at least ``floor`` above the face-forward geometric normal ``ng``."""
    c = vec.dot(n, ng)
    low = c < _F32(floor)
    if not low.any():
        return n
    fixed = n + ng * (_F32(floor) - c)
    fixed = fixed / np.maximum(vec.norm(fixed), _F32(1e-20))
    return np.where(low, fixed, n).astype(_F32)


def texture_footprint(table: SurfaceTable, frame: FrameScene, name: str, prim: np.ndarray,
                      width: np.ndarray) -> np.ndarray:
    """The st-space width (n,) float32 a world-space footprint ``width`` covers on the hit triangles.

    ``sqrt(st area / world area)`` of each triangle scales world lengths to st lengths (the triangle's
    mean texel density); a triangle without the primvar, or with no area, gives 0.
    """
    pv = frame.primvars.get(name)
    if pv is None:
        return np.zeros(prim.shape[0], dtype=_F32)
    rows = np.maximum(pv.corners[prim], 0)
    st0, st1, st2 = pv.values[rows[:, 0], :2], pv.values[rows[:, 1], :2], pv.values[rows[:, 2], :2]
    d1, d2 = st1 - st0, st2 - st0
    st_area = np.abs(d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1])
    e1 = np.take(table.e1, prim, axis=1)
    e2 = np.take(table.e2, prim, axis=1)
    world = vec.norm(vec.cross(e1, e2))
    ratio = np.where(world > 0, st_area / np.where(world > 0, world, _F32(1.0)), _F32(0.0))
    return (np.sqrt(ratio) * width).astype(_F32)
