"""Materials evaluated at hits: per-hit BSDF columns where inputs are connected, normal maps, primvar reads.

A frame whose materials are all constants never comes here past
:attr:`SurfaceShading.active` (False): the stages index the frame's
``MaterialTable`` by material row, as before. Otherwise
:meth:`SurfaceShading.evaluate` turns a batch of hits into a ``MaterialTable``
with **one column per hit of a connected material** (after the frame's rows,
which the other hits keep indexing; the stages index the table with the
columns ``evaluate`` returns): the hit's material row, with every connected
input replaced by its value at the hit, then the same derivation as the
constant rows (:func:`semantics_cli.render.bsdf.derive`: metallic / specular
workflow, F0, alpha, coat).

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
from functools import cached_property

import numpy as np

from semantics_cli.model.scene import FrameScene
from semantics_cli.model.textures import Connection, ConstantNode, PrimvarNode, TextureNode
from semantics_cli.render import kernels, vec
from semantics_cli.render.bsdf import MaterialTable, SurfaceInputs, derive, derive_hits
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
        self._st_tables: dict[str, StTables] = {}
        m = materials.kind.shape[0]
        self.row_mask = np.zeros(m, dtype=bool)
        #: the materials' inputs in float32, what the hits' columns start from (``evaluate``)
        self.inputs32 = materials.inputs.take(np.arange(m, dtype=np.int64)) if self.active else None
        # each distinct node once, with the rows that read it (materials sharing a texture share its lookups),
        # its uses grouped by what they take of it (input, channels, factor): one write per group
        self.nodes: dict = {}
        for row, connections in self.rows.items():  # loop over connected materials
            self.row_mask[row] = True
            for c in connections:  # their connected inputs
                mask, uses = self.nodes.setdefault(c.node, (np.zeros(m, dtype=bool), {}))
                mask[row] = True
                key = (c.input, c.channels, c.factor)
                rows_of, _ = uses.setdefault(key, (np.zeros(m, dtype=bool), c))
                rows_of[row] = True
        #: textures read by the same materials through the same coordinates, transform and wrap modes: looked up
        #: in one pass (``_grouped_lookups``) when their images share a layout
        by_key: dict = {}
        for node, (mask, _) in self.nodes.items():  # loop over distinct nodes
            if isinstance(node, TextureNode) and node.st is not None:
                by_key.setdefault((node.st, node.transform, node.wrap_s, node.wrap_t, mask.tobytes()), []).append(node)
        self.lookup_groups = [tuple(g) for g in by_key.values() if len(g) > 1]
        #: the material rows with a normal map (what :meth:`bent_normals` reads)
        self.normal_rows = np.zeros(m, dtype=bool)
        for row, connections in self.rows.items():  # loop over connected materials
            self.normal_rows[row] = any(c.input == "normal" for c in connections)

    @property
    def warnings(self) -> list[str]:
        return self.textures.warnings if self.textures is not None else []

    def st_tables(self, name: str) -> StTables:
        """The per-triangle tables of texture coordinate primvar ``name`` (made on first use)."""
        got = self._st_tables.get(name)
        if got is None:
            got = self._st_tables[name] = StTables(self.frame, self.table, name)
        return got

    # ---------------------------------------------------------------- nodes
    def node_values(self, node, prim: np.ndarray, u: np.ndarray, v: np.ndarray,
                    width: np.ndarray | None, coords: dict | None = None, sel: np.ndarray | None = None) -> np.ndarray:
        """(4, n) float32 output of a node at hits; ``width`` (n,): the world-space footprint (ray cone).

        ``coords`` caches each texture coordinate primvar (and its footprint) over a whole batch, of which
        ``sel`` are the hits asked for here.
        """
        if isinstance(node, PrimvarNode):
            return interpolate_primvar(self.frame, node, prim, u, v)
        if isinstance(node, ConstantNode):
            return np.broadcast_to(np.asarray(node.value, dtype=_F32)[:, None], (4, prim.shape[0])).copy()
        if isinstance(node, TextureNode):
            if node.st is None:
                st = np.broadcast_to(np.asarray(node.st_value, dtype=_F32)[:, None], (2, prim.shape[0]))
                footprint = None
            elif coords is not None and sel is not None:
                st, footprint = coords[node.st]
                st, footprint = st[:, sel], None if footprint is None else footprint[sel]
            else:
                st, footprint = self.st_tables(node.st.name).at(prim, u, v, width, node.st.fallback)
            if self.textures is None:
                return np.broadcast_to(np.asarray(node.fallback, dtype=_F32)[:, None], (4, prim.shape[0])).copy()
            return self.textures.lookup(node, st, footprint)
        raise TypeError(f"not a shading node: {node!r}")

    def connection_value(self, c: Connection, prim, u, v, width) -> np.ndarray:
        """(k, n) float32 value of a connection at hits (k = 3 for colours and normals, 1 for scalars)."""
        return _components(c, self.node_values(c.node, prim, u, v, width))

    # ---------------------------------------------------------------- hits
    def evaluate(self, mat: np.ndarray, prim: np.ndarray, u: np.ndarray, v: np.ndarray, si: Interaction,
                 width: np.ndarray | None = None,
                 read: np.ndarray | None = None) -> tuple[MaterialTable, np.ndarray, Interaction]:
        """A BSDF table, the column of it each hit reads, and the (normal-mapped) interaction.

        When none of the hits has a connected material, the frame's own table, ``mat`` and ``si``. Otherwise
        the table holds one column per hit of a connected material (derived at the hit), after the frame's
        rows when some hits have none (they keep indexing their row).

        ``read`` (n,) bool: the hits whose BSDF and normal the caller reads (None: all). The others are not
        evaluated: they index their material's row and keep their normal (their kind is right, their values
        are the untextured material's); the hits read get exactly what they get without ``read``.
        """
        mat = np.asarray(mat, dtype=np.int64)
        connected = self.row_mask[mat]
        if read is not None:
            connected = connected & np.asarray(read, dtype=bool)
        if not self.active or not connected.any():
            return self.materials, mat, si
        n = mat.shape[0]
        base = self.materials
        every = bool(connected.all())
        tex = None if every else np.flatnonzero(connected)  # the hits of connected materials
        m_t = mat if every else mat[tex]
        hits = _Connected(tex, prim, u, v, width)
        writes: dict[str, list] = {}  # SurfaceInputs field -> [(columns, values)], applied after the lookups
        coords = _Coordinates(self, hits)
        normal_values = None
        k = m_t.shape[0]
        # the compiled lookups read the batch's arrays at the hits' own positions (no gathered copies)
        grouped = self._grouped_lookups(m_t, prim, u, v, width, tex)
        for node, (mask, uses) in self.nodes.items():  # loop over distinct nodes (textures, primvars)
            got = grouped.get(node)
            sel = np.flatnonzero(mask[m_t]) if got is None else got[0]
            if sel.size == 0:
                continue
            rgba = None if got is None else got[1]
            if rgba is None and isinstance(node, TextureNode) and node.st is not None and self.textures is not None:
                rgba = self.textures.lookup_hits(node, self.st_tables(node.st.name), prim, u, v, width,
                                                 sel if tex is None else tex[sel])
            if rgba is None:
                rgba = self.node_values(node, hits.prim[sel], hits.u[sel], hits.v[sel], None, coords, sel)
            single = len(uses) == 1
            for rows_of, c in uses.values():  # the inputs this node drives (grouped)
                if single:
                    # every hit reads this node (one material, or all of them): whole columns, no fancy writes
                    pick, part = (slice(None) if sel.size == k else sel), rgba
                else:
                    mine = np.flatnonzero(rows_of[m_t[sel]])
                    if mine.size == 0:
                        continue
                    pick, part = sel[mine], rgba[:, mine]
                value = _components(c, part)
                if c.input == "normal":
                    if normal_values is None:
                        normal_values = (np.zeros((3, k), dtype=_F32), np.zeros(k, dtype=bool), {})
                    normal_values[0][:, pick] = value
                    normal_values[1][pick] = True
                    for row in np.flatnonzero(rows_of).tolist():  # the materials this normal map serves
                        normal_values[2][row] = c
                elif c.input in _COLOURS:
                    writes.setdefault(_COLOURS[c.input], []).append((pick, value))
                else:
                    writes.setdefault(_SCALARS[c.input], []).append((pick, value[0]))
        kind_t = base.kind[m_t]
        if kernels.ACTIVE:  # the inputs no connection drives are read per material by the derivation itself
            inputs, per_hit = self._hit_inputs(m_t, writes, gather=False)
        else:
            inputs, per_hit = self._hit_inputs(m_t, writes), None
        if every:
            derived = derive_hits(inputs, kind_t, None, m_t, per_hit) if per_hit is not None else None
            if derived is None:
                derived = derive(inputs, kind_t, np.float32, ())
            table = replace(derived, kind=np.ascontiguousarray(base.kind[mat]))
            columns = np.arange(n, dtype=np.int64)
        else:
            # the frame's rows, then one column per connected hit: the other hits keep indexing their row
            table = derive_hits(inputs, kind_t, base, m_t, per_hit) if per_hit is not None else None
            if table is None:
                table = _appended(base, derive(inputs, kind_t, np.float32, ()), kind_t)
            else:
                table = replace(table, kind=np.concatenate([base.kind, kind_t]).astype(np.int8))
            columns = mat.copy()
            columns[tex] = base.kind.shape[0] + np.arange(tex.shape[0], dtype=np.int64)
        if normal_values is not None:
            si = self._normal_mapped(si, prim, m_t, tex, normal_values)
        return table, columns, si

    def bent_normals(self, mat: np.ndarray, prim: np.ndarray, u: np.ndarray, v: np.ndarray, si: Interaction,
                     width: np.ndarray | None = None) -> Interaction:
        """The interaction :meth:`evaluate` returns, alone: the normal maps looked up and applied, nothing else read
        and no BSDF derived (what a normal AOV needs). Each normal map is read by itself (``lookup_hits``: the
        numbers of its group's lookup), so the normals are :meth:`evaluate`'s, bit for bit."""
        mat = np.asarray(mat, dtype=np.int64)
        if not self.active:
            return si
        mapped_hits = self.normal_rows[mat]
        if not mapped_hits.any():
            return si
        every = bool(mapped_hits.all())
        tex = None if every else np.flatnonzero(mapped_hits)  # the hits of normal-mapped materials
        m_t = mat if every else mat[tex]
        k = m_t.shape[0]
        hits = _Connected(tex, prim, u, v, width)
        coords = _Coordinates(self, hits)
        values, mapped, connection_of = np.zeros((3, k), dtype=_F32), np.zeros(k, dtype=bool), {}
        for node, (_, uses) in self.nodes.items():  # loop over distinct nodes (the normal maps among them)
            for rows_of, c in uses.values():  # their uses (grouped): the normal ones
                if c.input != "normal":
                    continue
                sel = np.flatnonzero(rows_of[m_t])
                if sel.size == 0:
                    continue
                rgba = None
                if isinstance(node, TextureNode) and node.st is not None and self.textures is not None:
                    rgba = self.textures.lookup_hits(node, self.st_tables(node.st.name), prim, u, v, width,
                                                     sel if tex is None else tex[sel])
                if rgba is None:
                    rgba = self.node_values(node, hits.prim[sel], hits.u[sel], hits.v[sel], None, coords, sel)
                values[:, sel] = _components(c, rgba)
                mapped[sel] = True
                for row in np.flatnonzero(rows_of).tolist():  # the materials this normal map serves
                    connection_of[row] = c
        return self._normal_mapped(si, prim, m_t, tex, (values, mapped, connection_of))

    def _hit_inputs(self, m_t: np.ndarray, writes: dict[str, list], gather: bool = True):
        """The hits' inputs: their materials' constants (float32) with the connected values written over them; a
        field that one value covers whole is that value (its materials' column is never gathered).

        ``gather`` False: a field no connection writes stays the materials' column (one per material row),
        and the fields that are per hit are returned too: (inputs, {field: per hit}) for ``bsdf.derive_hits``.
        """
        out, per_hit = {}, {}
        for name in SurfaceInputs.__dataclass_fields__:  # nine fields
            got = writes.get(name, ())
            per_hit[name] = gather or bool(got)
            if len(got) == 1 and isinstance(got[0][0], slice):
                out[name] = np.asarray(got[0][1], dtype=_F32)
                continue
            if not per_hit[name]:
                out[name] = getattr(self.inputs32, name)
                continue
            a = np.take(getattr(self.inputs32, name), m_t, axis=-1)
            for pick, value in got:  # the connections writing this field
                a[..., pick] = value
            out[name] = a
        return SurfaceInputs(**out) if gather else (SurfaceInputs(**out), per_hit)

    def _grouped_lookups(self, m_t, prim, u, v, width, tex) -> dict:
        """node -> (hits, RGBA (4, k)) of the textures looked up together (``FrameTextures.lookup_group_hits``):
        those read by the same materials through the same coordinates, transform and wrap modes (a material's
        colour, roughness and normal maps, say). Empty without the compiled kernels or such a group.

        ``m_t`` the connected hits' materials, at the positions ``tex`` of the batch (None: all of it), whose
        ``prim``, ``u``, ``v``, ``width`` are given whole; the hits returned are positions in ``m_t``."""
        out: dict = {}
        if not kernels.ACTIVE or self.textures is None:
            return out
        for nodes in self.lookup_groups:  # loop over groups of textures read together
            mask = self.nodes[nodes[0]][0]
            sel = np.flatnonzero(mask[m_t])
            if sel.size == 0:
                continue
            got = self.textures.lookup_group_hits(list(nodes), self.st_tables(nodes[0].st.name), prim, u, v, width,
                                                  sel if tex is None else tex[sel])
            if got is not None:
                out.update((node, (sel, rgba)) for node, rgba in zip(nodes, got, strict=True))
        return out

    def _normal_mapped(self, si: Interaction, prim, m_t, tex, normal_values) -> Interaction:
        """``si`` with the normal maps applied: ``values`` (3, k) and ``mapped`` (k,) of the connected hits ``tex``
        (None: every hit of the batch), whose material rows are ``m_t`` (k,)."""
        values, mapped, connection_of = normal_values
        ns = si.ns.copy()
        by_name: dict[str, list[int]] = {}
        for row, c in connection_of.items():  # loop over normal-mapped materials
            node = c.node
            if isinstance(node, TextureNode) and node.st is not None:
                by_name.setdefault(node.st.name, []).append(row)
        for name, rows in by_name.items():  # loop over the st primvars the normal maps read
            served = np.zeros(self.row_mask.shape[0], dtype=bool)
            served[rows] = True
            part = np.flatnonzero(mapped & served[m_t])  # columns of ``values``
            if part.size == 0:
                continue
            sel = part if tex is None else tex[part]  # hits of the batch
            tabs = self.st_tables(name)
            if kernels.ACTIVE:
                from semantics_cli.render import texture_kernels as tk

                tk.bend_normals(values, part, ns, si.ng, si.front, tabs.tangent, tabs.bitangent, tabs.tangent_ok,
                                prim, sel, _F32(NORMAL_FLOOR))
                continue
            ps = prim[sel]
            ok = tabs.tangent_ok[ps]
            sel, ps, part = sel[ok], ps[ok], part[ok]
            tangent, bitangent = np.take(tabs.tangent, ps, axis=1), np.take(tabs.bitangent, ps, axis=1)
            if sel.size == 0:
                continue
            side = np.where(si.front[sel], _F32(1.0), _F32(-1.0))
            n_front = vec.take(si.ns, sel) * side  # the shading normal on the triangle's front
            bent = apply_normal_map(vec.take(values, part), n_front, tangent, bitangent) * side
            bent = keep_above(bent, vec.take(si.ng, sel), NORMAL_FLOOR)
            for comp in range(3):  # three components
                ns[comp, sel] = bent[comp]
        return replace(si, ns=ns)


class StTables:
    """What texture lookups and normal maps need of one texture coordinate primvar, per triangle (once a frame).

    Attributes
    ----------
    tri_st : (t, 6) float32
        The three corners' (s, t) of each triangle.
    has : (t,) bool
        The triangle's object authors the primvar.
    ratio : (t,) float32
        ``sqrt(st area / world area)``: st length per world length (0 without the primvar or area).
    tangent, bitangent : (3, t) float32
        dp/ds and dp/dt; ``tangent_ok`` (t,) bool where the st triangle is not degenerate.
    """

    def __init__(self, frame: FrameScene, table: SurfaceTable, name: str):
        pv = frame.primvars.get(name)
        t = table.num_triangles
        if pv is None:
            self.tri_st = np.zeros((t, 6), dtype=_F32)
            self.has = np.zeros(t, dtype=bool)
        else:
            rows = pv.corners
            self.has = rows[:, 0] >= 0
            corners = pv.values[np.maximum(rows, 0), :2]  # (t, 3, 2)
            self.tri_st = np.ascontiguousarray(corners.reshape(t, 6), dtype=_F32)
        st = self.tri_st.reshape(t, 3, 2)
        d1 = (st[:, 1] - st[:, 0]).T
        d2 = (st[:, 2] - st[:, 0]).T
        det = d1[0] * d2[1] - d2[0] * d1[1]
        world = vec.norm(vec.cross(table.e1, table.e2))
        st_area = np.abs(det)
        self.ratio = np.where(self.has & (world > 0), np.sqrt(st_area / np.where(world > 0, world, _F32(1.0))),
                              _F32(0.0)).astype(_F32)
        self.tangent_ok = self.has & (np.abs(det) > _F32(1e-12))
        inv = np.where(self.tangent_ok, _F32(1.0) / np.where(self.tangent_ok, det, _F32(1.0)), _F32(0.0))
        self.tangent = np.ascontiguousarray((table.e1 * d2[1] - table.e2 * d1[1]) * inv, dtype=_F32)
        self.bitangent = np.ascontiguousarray((table.e2 * d1[0] - table.e1 * d2[0]) * inv, dtype=_F32)

    def at(self, prim: np.ndarray, u: np.ndarray, v: np.ndarray, width: np.ndarray | None, fallback=(0.0, 0.0)):
        """Texture coordinates (2, n) and footprints (n,) or None at hits (``texture_kernels.st_at``)."""
        fallback = np.asarray(fallback[:2], dtype=_F32)
        if kernels.ACTIVE:
            from semantics_cli.render import texture_kernels as tk

            has_width = width is not None
            st, fp = tk.st_at(self.tri_st, self.has, self.ratio, fallback, prim, np.ascontiguousarray(u, dtype=_F32),
                              np.ascontiguousarray(v, dtype=_F32),
                              np.ascontiguousarray(width, dtype=_F32) if has_width else _NO_VALUES, has_width)
            return st, (fp if has_width else None)
        c = self.tri_st[prim]
        w0 = _F32(1.0) - u - v
        s = c[:, 0] * w0 + c[:, 2] * u + c[:, 4] * v
        t = c[:, 1] * w0 + c[:, 3] * u + c[:, 5] * v
        has = self.has[prim]
        st = np.stack([np.where(has, s, fallback[0]), np.where(has, t, fallback[1])]).astype(_F32)
        return st, (None if width is None else (width * self.ratio[prim]).astype(_F32))


_NO_VALUES = np.zeros(0, dtype=_F32)


def _appended(base: MaterialTable, derived: MaterialTable, kind: np.ndarray) -> MaterialTable:
    """The frame's material rows followed by the columns of ``derived`` (connected hits), as one table."""
    def cat(name, axis):
        return np.ascontiguousarray(np.concatenate([getattr(base, name), getattr(derived, name)], axis=axis))

    return MaterialTable(
        np.concatenate([base.kind, kind]).astype(np.int8), cat("diffuse", 1), cat("f0", 1), cat("alpha", 0),
        cat("ior", 0), cat("emission", 1), (), None, cat("coat", 0), cat("coat_alpha", 0))


class _Connected:
    """The triangles, barycentrics and footprints of a batch's hits at positions ``tex`` (None: all), gathered on
    first use (the compiled lookups read the batch's arrays in place)."""

    def __init__(self, tex, prim, u, v, width):
        self._tex, self._all = tex, (prim, u, v, width)

    def _take(self, i: int):
        a = self._all[i]
        return a if (self._tex is None or a is None) else a[self._tex]

    @cached_property
    def prim(self):
        return self._take(0)

    @cached_property
    def u(self):
        return self._take(1)

    @cached_property
    def v(self):
        return self._take(2)

    @cached_property
    def width(self):
        return self._take(3)


class _Coordinates(dict):
    """Texture coordinates (2, n) and footprints (n,) of a batch's hits (:class:`_Connected`), interpolated once
    per st primvar node."""

    def __init__(self, shading: SurfaceShading, hits: _Connected):
        super().__init__()
        self.shading, self.hits = shading, hits

    def __missing__(self, node: PrimvarNode):
        h = self.hits
        got = self.shading.st_tables(node.name).at(h.prim, h.u, h.v, h.width, node.fallback)
        self[node] = got
        return got


_PREFIX = {1: (0,), 3: (0, 1, 2)}


def _components(c: Connection, rgba: np.ndarray) -> np.ndarray:
    """(k, n) float32 input value from a node's RGBA: the connection's channels, broadcast, times its factor (the
    first rows of ``rgba`` themselves, not a copy, when those are the channels and the factor is 1)."""
    size = 1 if c.input in _SCALARS else 3
    if c.channels[:size] == _PREFIX[size] and all(f == 1 for f in c.factor):  # the first rows as they are
        return rgba[:size]
    comps = rgba[list(c.channels)]
    if comps.shape[0] < size:
        comps = np.broadcast_to(comps[:1], (size, comps.shape[1]))
    comps = np.array(comps[:size], dtype=_F32)
    factor = np.asarray(c.factor, dtype=_F32)
    if np.any(factor != 1):
        comps *= factor[:size, None] if factor.shape[0] >= size else factor[0]
    return comps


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


#: Smallest cosine a mapped normal keeps with the face-forward geometric normal.
NORMAL_FLOOR = 0.01


def keep_above(n: np.ndarray, ng: np.ndarray, floor: float = NORMAL_FLOOR) -> np.ndarray:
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
