"""The fused bounce's connected material inputs: the tables ``fused_shading_kernels.shade_hit`` reads.

A frame with connected inputs (``render/shading.py``: textures, primvar readers,
normal maps) runs the fused bounce like any other: at every hit of a connected
material ``fused_kernels.trace_paths`` calls ``shade_hit``, which evaluates the
material's inputs at the hit (the same compiled lookups as
``SurfaceShading.evaluate``: ``texture_kernels._st_at_hit`` / ``_map_taps`` /
``_map_rgba``, the ray-cone footprint ``_footprint``), derives the BSDF
(``bsdf_kernels._derive_one``), writes it into the **scratch column** ``M``
of the material tables (after the frame's ``M`` rows: one call's own copy of
the tables, :func:`scratch_materials`, so threads never share it) and bends the
shading normal (``texture_kernels._bend``); the hit then reads column ``M``
as its material. Each path carries its ray cone (width, spread) from bounce to
bounce as ``path.widen_cones`` does (``texture_kernels._widen``). The caustic
light paths (``light_path_kernels``) call it too, where ``CausticPaths.trace``
evaluates (glass, and hits after glass; no cone: the finest level).

:func:`shading_tables` builds, once per frame, what that needs: per material
row its connections (node, input, channels, factor), its constant inputs
(float32, as ``SurfaceShading.inputs32``), per node what it reads (a
constant, a primvar's corner rows, a texture's pyramid through an st
primvar's rows, the group of textures that share a lookup's texel rows) and
every texture's pyramid in one texel table (:func:`combined`), packed into
four arrays: the per-hit code binds as few as it can, every array bound costing
numba's reference counting per hit. :func:`unsupported` says what it cannot
take (the frame then falls back to the wavefront).
"""

from __future__ import annotations

import weakref

import numpy as np

from semantics_cli.model.textures import ConstantNode, PrimvarNode, TextureNode
from semantics_cli.render.bsdf import SurfaceInputs
from semantics_cli.render.shading import _BSDF_INPUTS, _SCALARS, NORMAL_FLOOR

_F32 = np.float32
#: Input codes of the connection table (``fused_shading_kernels``): the fields of the constant input rows.
INPUT_CODES = {"diffuse_color": 0, "specular_color": 1, "emissive_color": 2, "metallic": 3, "roughness": 4,
               "ior": 5, "clearcoat": 6, "clearcoat_roughness": 7, "normal": 8}
#: Node kinds of the node table.
NODE_CONSTANT, NODE_PRIMVAR, NODE_TEXTURE = 0, 1, 2
#: Rows of the constant input table (``inputs``): base 0-2, specular 3-5, emissive 6-8, then the scalars.
_ROW = {"base": 0, "specular": 3, "emissive": 6, "metallic": 9, "roughness": 10, "ior": 11, "clearcoat": 12,
        "clearcoat_roughness": 13}


#: The most texel bytes a frame's textures may hold for the fused bounce (its own copy of them, :func:`combined`):
#: a frame with more runs the wavefront stages (which read the texture cache's pyramids in place).
COMBINED_BYTES = 512 << 20


def unsupported(shading) -> str | None:
    """What of ``shading``'s connected inputs the fused bounce does not evaluate (None: all of them)."""
    if shading.textures is not None and shading.textures.nbytes > COMBINED_BYTES:
        return f"textures over {COMBINED_BYTES >> 20} MiB (the fused bounce's copy of their texels)"
    for connections in shading.rows.values():  # loop over connected materials
        for c in connections:  # their connections
            if c.input in ("clearcoat", "clearcoat_roughness"):
                return "clearcoat lobes"
            node = c.node
            if isinstance(node, TextureNode) and node.image.is_udim and shading.textures is not None:
                return "UDIM texture sets"
            if not isinstance(node, (TextureNode, PrimvarNode, ConstantNode)):
                return f"a {type(node).__name__} input"
    return None


def _components(c) -> tuple[list[int], list[float]]:
    """Which RGBA channel and factor each component of connection ``c``'s value takes (``shading._components``)."""
    size = 1 if c.input in _SCALARS else 3
    channels = list(c.channels)
    chan = [channels[k] if len(channels) >= size else channels[0] for k in range(size)]
    factor = np.asarray(c.factor, dtype=_F32)
    fac = [float(factor[k] if factor.shape[0] >= size else factor[0]) for k in range(size)]
    return chan + [0] * (3 - size), fac + [1.0] * (3 - size)


def shading_tables(ctx) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The frame's connected inputs as ``fused_shading_kernels.shade_hit`` reads them: four arrays (a few, as
    every array a compiled helper takes per hit costs its reference counting), ``ints`` (int64) and ``flts``
    (float32) whose sections start where ``ints``' header says (``fused_shading_kernels.H_*``), per-triangle
    rows ``tri`` (T rows per st primvar, then T per primvar read as an input: :data:`TRI_COLUMNS`) and the
    texels (:func:`combined`). For a frame without connected inputs, tables of the same types no hit reads."""
    from semantics_cli.render import fused_shading_kernels as sk
    from semantics_cli.render.bsdf import ALPHA_MIN
    from semantics_cli.render.path import DIFFUSE_CONE_SPREAD
    from semantics_cli.render.texture_kernels import WRAP_CODES
    from semantics_cli.render.textures import _resolve

    shading = ctx.shading
    m_rows = ctx.materials.kind.shape[0]
    t = ctx.table.num_triangles if shading is not None else 1
    nodes: dict = {}  # node -> index
    st_names: dict[str, int] = {}
    pv_names: dict[str, int] = {}
    pyramids: list = []
    pyr_index: dict[int, int] = {}

    def st_of(name: str) -> int:
        return st_names.setdefault(name, len(st_names))

    node_rows = []  # (kind, ref, st, value(4), transform(6), det, wrap(2), scale(4), bias(4), st fallback(2))
    connected = shading.rows if shading is not None else {}
    for connections in connected.values():  # loop over connected materials
        for c in connections:  # their connections
            node = c.node
            if node in nodes:
                continue
            nodes[node] = len(nodes)
            row = [NODE_CONSTANT, 0, 0, (0.0,) * 4, (1.0, 0.0, 0.0, 0.0, 1.0, 0.0), 1.0, (0, 0), (1.0,) * 4,
                   (0.0,) * 4, (0.0, 0.0)]
            if isinstance(node, PrimvarNode):
                row[0], row[1], row[3] = NODE_PRIMVAR, pv_names.setdefault(node.name, len(pv_names)), node.fallback
            elif isinstance(node, ConstantNode):
                row[3] = node.value
            else:
                pyr = None
                if shading.textures is not None and node.image.key and not node.image.is_udim and node.st is not None:
                    pyr = shading.textures.pyramid(node.image.key, node.color_space)
                if pyr is None:  # a constant: the fallback, or the texture at its constant st (no footprint)
                    zero = np.zeros(1, dtype=np.int64)
                    value = shading.node_values(node, zero, np.zeros(1, _F32), np.zeros(1, _F32), None)[:, 0]
                    row[3] = tuple(float(x) for x in value)
                else:
                    if id(pyr) not in pyr_index:
                        pyr_index[id(pyr)] = len(pyramids)
                        pyramids.append(pyr)
                    own = pyr.wrap or (None, None)
                    m = np.asarray(node.transform, dtype=_F32).reshape(6)
                    det = _F32(np.sqrt(abs(np.float64(m[0]) * np.float64(m[4]) - np.float64(m[1]) * np.float64(m[3]))))
                    row[0], row[1], row[2] = NODE_TEXTURE, pyr_index[id(pyr)], st_of(node.st.name)
                    row[4], row[5] = tuple(float(x) for x in m), float(det)
                    row[6] = (WRAP_CODES[_resolve(node.wrap_s, own[0])], WRAP_CODES[_resolve(node.wrap_t, own[1])])
                    row[7], row[8], row[9] = node.scale, node.bias, tuple(node.st.fallback[:2])
            node_rows.append(row)
    # textures read through the same coordinates, transform and wrap modes from pyramids of one layout share a
    # lookup's coordinates, mip level and texel rows (``texture_kernels.lookup_group``'s grouping)
    group_of: dict = {}
    node_group = []
    for r in node_rows:  # loop over nodes
        if r[0] != NODE_TEXTURE:
            node_group.append(-1)
            continue
        key = (r[2], r[4], r[5], r[6], layout_key(pyramids[r[1]]))
        node_group.append(group_of.setdefault(key, len(group_of)))
    # per material row: its connections, normal maps last (they bend the normal after the BSDF's inputs)
    starts = np.zeros(m_rows + 1, dtype=np.int64)
    conn_node, conn_input, conn_chan, conn_factor, conn_st = [], [], [], [], []
    for row in range(m_rows):  # loop over material rows (a handful)
        mine = [c for c in connected.get(row, ()) if c.input in _BSDF_INPUTS or c.input == "normal"]
        mine.sort(key=lambda c: (c.input == "normal", node_group[nodes[c.node]], nodes[c.node]))
        for c in mine:  # its connections
            chan, fac = _components(c)
            conn_node.append(nodes[c.node])
            conn_input.append(INPUT_CODES[c.input])
            conn_chan.append(chan)
            conn_factor.append(fac)
            node = c.node
            bends = c.input == "normal" and isinstance(node, TextureNode) and node.st is not None
            conn_st.append(st_of(node.st.name) if bends else -1)
        starts[row + 1] = len(conn_node)
    inputs, spec = _input_rows(shading, m_rows) if shading is not None else (np.zeros((14, m_rows), dtype=_F32),
                                                                             np.zeros(m_rows, dtype=np.bool_))
    st_tabs = [shading.st_tables(name) for name in st_names]
    tri = np.zeros(((len(st_tabs) + len(pv_names)) * t or 1, TRI_COLUMNS), dtype=_F32)
    for j, tab in enumerate(st_tabs):  # loop over st primvars (one or two)
        rows = tri[j * t:(j + 1) * t]
        rows[:, 0:6], rows[:, 6], rows[:, 7] = tab.tri_st, tab.has, tab.ratio
        rows[:, 8:11], rows[:, 11:14], rows[:, 14] = tab.tangent.T, tab.bitangent.T, tab.tangent_ok
    pv_dim = _primvar_rows(ctx.frame, list(pv_names), t, tri[len(st_tabs) * t:])
    texels, tex = combined(tuple(pyramids))
    unit, chan, c0, lvl, ends, first, full, lw, lh, lo = tex
    rows = list(zip(*node_rows, strict=True)) if node_rows else [[]] * 10

    def col(i, dtype):
        return np.asarray(rows[i], dtype=dtype).ravel()

    int_sections = {
        sk.H_STARTS: starts, sk.H_CNODE: conn_node, sk.H_CINPUT: conn_input, sk.H_CCHAN: conn_chan,
        sk.H_CST: conn_st, sk.H_SPEC: spec, sk.H_NKIND: col(0, np.int64), sk.H_NREF: col(1, np.int64),
        sk.H_NST: col(2, np.int64), sk.H_NWRAP: col(6, np.int64), sk.H_TCHAN: chan, sk.H_TLVL: lvl,
        sk.H_TFIRST: first, sk.H_LW: lw, sk.H_LH: lh, sk.H_LO: lo, sk.H_PVDIM: pv_dim, sk.H_NGRP: node_group,
        sk.H_TC0: c0, sk.H_TEND: ends,
    }
    flt_sections = {
        sk.H_FACTOR: conn_factor, sk.H_INPUTS: inputs, sk.H_NVAL: col(3, _F32), sk.H_NXF: col(4, _F32),
        sk.H_NDET: col(5, _F32), sk.H_NSCALE: col(7, _F32), sk.H_NBIAS: col(8, _F32), sk.H_NSTFB: col(9, _F32),
        sk.H_TUNIT: unit, sk.H_TFULL: full,
        sk.H_SCALARS: [NORMAL_FLOOR, DIFFUSE_CONE_SPREAD, ALPHA_MIN],
    }
    header = np.zeros(sk.HEADER, dtype=np.int64)
    header[sk.H_T], header[sk.H_STROWS], header[sk.H_M] = t, len(st_tabs) * t, m_rows
    header[sk.H_CONES] = int(shading is not None and bool(ctx.cones))
    ints, flts = [header], []
    at_i, at_f = sk.HEADER, 0
    for key, values in int_sections.items():  # the int64 sections
        a = np.asarray(values, dtype=np.int64).ravel()
        header[key], at_i = at_i, at_i + a.shape[0]
        ints.append(a)
    for key, values in flt_sections.items():  # the float32 sections
        a = np.asarray(values, dtype=_F32).ravel()
        header[key], at_f = at_f, at_f + a.shape[0]
        flts.append(a)
    return (np.ascontiguousarray(np.concatenate(ints)), np.ascontiguousarray(np.concatenate(flts)), tri, texels)


#: Columns of the per-triangle rows: an st primvar's corners 0-5, authored 6, st per world length 7, dp/ds
#: 8-10, dp/dt 11-13, st derivatives defined 14; a primvar read as an input: its corners' four components
#: 0-11, authored 12.
TRI_COLUMNS = 16


def _input_rows(shading, m_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """The materials' constant inputs in float32 (``SurfaceShading.inputs32``): (14, M) rows of :data:`_ROW` and
    the specular workflow flags (M,)."""
    got = shading.inputs32
    out = np.zeros((14, m_rows), dtype=_F32)
    for name in SurfaceInputs.__dataclass_fields__:  # nine fields
        if name == "specular_workflow":
            continue
        a = np.asarray(getattr(got, name), dtype=_F32)
        r = _ROW[name]
        out[r:r + (3 if a.ndim == 2 else 1)] = a.reshape(-1, m_rows)
    return out, np.asarray(got.specular_workflow, dtype=np.int64)


def _primvar_rows(frame, names: list[str], t: int, rows: np.ndarray) -> np.ndarray:
    """The primvars read as inputs into ``rows`` (their T rows each, :data:`TRI_COLUMNS`: corner values and the
    authored flag, ``shading.interpolate_primvar``); their components (P,)."""
    dim = np.zeros(max(len(names), 1), dtype=np.int64)
    for j, name in enumerate(names):  # loop over primvars read as inputs (a handful)
        pv = frame.primvars.get(name)
        if pv is None:
            continue
        corners = np.asarray(pv.corners)
        values = np.asarray(pv.values, dtype=_F32)
        d = values.shape[1]
        dim[j] = d
        mine = rows[j * t:(j + 1) * t]
        mine[:, 12] = corners[:, 0] >= 0
        r = np.maximum(corners, 0)
        for k in range(3):  # three corners
            mine[:, 4 * k:4 * k + d] = values[r[:, k]]
    return dim


#: Texel tables of :func:`combined`, per process: at most this many kept (weak references to their pyramids).
COMBINED_KEPT = 2
_COMBINED: dict[tuple[int, ...], tuple] = {}


def layout_key(p) -> tuple:
    """What pyramids read through one table's rows must share (``textures._same_layout``)."""
    return (p.texels.dtype.str, float(p.unit), int(p.first_level), int(p.texels.shape[0]), p.widths.tobytes(),
            p.heights.tobytes(), p.offsets.tobytes())


def combined(pyramids: tuple) -> tuple[np.ndarray, tuple]:
    """Every pyramid's texels in one table: pyramids of one layout (:func:`layout_key`) interleaved in the same
    rows, channels side by side (a lookup of several fetches one row per texel, like ``textures.interleaved``),
    the layouts one after the other; the pyramids' own texel type when they share one, else float32 (which
    holds every texel type exactly). Per pyramid: its unit, channels, first column, levels (``lvl``: its first
    level's index into the level tables, (X + 1,)), first level and full size; the level tables (widths,
    heights, first rows in the combined table).

    Made once per process and set of pyramids (the texture cache's, kept across frames): a copy of their
    texels beside the cache's, outside its budget."""
    key = tuple(id(p) for p in pyramids)
    got = _COMBINED.get(key)
    if got is not None and all(r() is p for r, p in zip(got[0], pyramids, strict=True)):
        return got[1], got[2]
    groups: dict = {}
    for j, p in enumerate(pyramids):  # loop over the frame's textures (a handful)
        groups.setdefault(layout_key(p), []).append(j)
    if not pyramids:
        table = np.zeros((1, 1), dtype=np.uint16)
    else:
        dtypes = {p.texels.dtype for p in pyramids}
        dtype = dtypes.pop() if len(dtypes) == 1 else np.dtype(np.float32)
        width = max(sum(pyramids[j].channels for j in g) for g in groups.values())
        table = np.zeros((sum(pyramids[g[0]].texels.shape[0] for g in groups.values()), width), dtype=dtype)
    lvl = np.zeros(len(pyramids) + 1, dtype=np.int64)
    c0 = np.zeros(len(pyramids), dtype=np.int64)
    widths, heights, offsets = [], [], []
    row = 0
    for g in groups.values():  # loop over layouts
        column = 0
        for j in g:  # their pyramids, side by side
            p = pyramids[j]
            table[row:row + p.texels.shape[0], column:column + p.channels] = p.texels
            c0[j] = column
            column += p.channels
        for j in g:
            p = pyramids[j]
            widths.append(p.widths)
            heights.append(p.heights)
            offsets.append(np.asarray(p.offsets, dtype=np.int64) + row)
        row += pyramids[g[0]].texels.shape[0]
    order = [j for g in groups.values() for j in g]
    for rank, j in enumerate(order):  # each pyramid's levels (in the order appended)
        lvl[j] = sum(pyramids[i].levels for i in order[:rank])
    lvl[-1] = sum(p.levels for p in pyramids)

    def cat(parts):
        return np.ascontiguousarray(np.concatenate(parts), dtype=np.int64) if parts else np.zeros(1, dtype=np.int64)

    ends = lvl[:-1] + np.array([p.levels for p in pyramids], dtype=np.int64)
    tex = (np.array([p.unit for p in pyramids], dtype=_F32), np.array([p.channels for p in pyramids], dtype=np.int64),
           c0, lvl, ends, np.array([p.first_level for p in pyramids], dtype=np.int64),
           np.array([max(p.full_size) for p in pyramids], dtype=_F32), cat(widths), cat(heights), cat(offsets))
    while len(_COMBINED) >= COMBINED_KEPT:
        _COMBINED.pop(next(iter(_COMBINED)))
    _COMBINED[key] = (tuple(weakref.ref(p) for p in pyramids), table, tex)
    return table, tex


#: Rows of :func:`scratch_materials`' float32 block: diffuse 0-2, f0 3-5, alpha 6, ior 7, emission 8-10, albedo 11-13.
BLOCK_ROWS = 14


def scratch_materials(materials: tuple, lanes: int = 1) -> tuple:
    """The fused bounce's material tables (``FusedFrame.materials``) with ``lanes`` scratch columns after the
    frame's rows: one call's own copy (``shade_hit`` writes a hit's derived BSDF into column ``M + lane``).

    (kind, diffuse, f0, alpha, ior, emission, albedo, block): the float32 tables are rows of ``block``
    (:data:`BLOCK_ROWS`, C-contiguous views), which ``shade_hit`` writes through (one array to bind per hit)."""
    kind, diffuse, f0, alpha, ior, emission, albedo = materials
    m = kind.shape[0]
    if albedo.shape[1] != m:  # no guides: a table of the right width, never read
        albedo = np.zeros((3, m), dtype=np.float32)
    block = np.zeros((BLOCK_ROWS, m + lanes), dtype=np.float32)
    for rows, a in ((slice(0, 3), diffuse), (slice(3, 6), f0), (6, alpha), (7, ior), (slice(8, 11), emission),
                    (slice(11, 14), albedo)):
        block[rows, :m] = a
    kinds = np.zeros(m + lanes, dtype=kind.dtype)
    kinds[:m] = kind
    return (kinds, block[0:3], block[3:6], block[6], block[7], block[8:11], block[11:14], block)
