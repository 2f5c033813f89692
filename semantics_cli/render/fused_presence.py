"""The fused bounce's cut-outs and coverage: the tables ``fused_cutouts`` reads (``render/cutout.py`` compiled).

A frame whose materials have cut-outs (``opacityThreshold > 0``) or
alpha-blended coverage (``render/cutout.py``'s :class:`~semantics_cli.render.cutout.Presence`)
runs the fused bounce with the opacity looked up at each closest hit and the
continuation rounds inside the compiled closest-hit helper
(``fused_cutouts.closest_lanes``), and its shadow rays traced through the
cut-out wrapper's two scenes, the opaque objects' and then the cut-out
objects' with the same rounds (``fused_cutouts.occluded_lanes``). With packets
(``RenderConfig.packets``) the first closest hits and the opaque scene's
shadow tests go in packets, the rounds past absent surfaces and the cut-out
scene's shadow tests ray by ray.

:func:`cutout_tables` builds, once per frame, what that reads, from the
frame's :class:`Presence` (the very lookups ``Presence.opacity`` makes): per
surface row its presence material, per presence material its mode, threshold,
constant opacity and opacity connection (node, channel, factor), per node what
it reads (a constant, a primvar's corner rows, a texture's finest level through
an st primvar's rows: ``Presence`` looks opacity up without a footprint), the
opacity textures' texels (``fused_shading.combined``), and the Embree scenes
of the wrapper's occlusion accelerators. :func:`unsupported` says what it
cannot take (the frame then falls back to the wavefront).
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model.textures import ConstantNode, PrimvarNode, TextureNode

_F32 = np.float32
#: Node kinds of the node table (``fused_cutouts``).
NODE_CONSTANT, NODE_PRIMVAR, NODE_TEXTURE = 0, 1, 2
#: Columns of the node tables: ints kind 0, the pyramid (or the primvar's first row of ``tri``) 1, the st primvar's
#: first row (or the primvar's components) 2, wrap s 3, wrap t 4; floats value
#: (or fallback) 0-3, transform 4-9, scale 10-13, bias 14-17, st fallback 18-19.
NODE_INTS, NODE_FLOATS = 5, 20
#: Columns of the pyramid tables: ints channels 0, first column 1, widths' start 2, heights' start 3, first rows'
#: start 4 (into the level table), top level 5, first level 6; floats unit 0, the full size's larger side 1.
TEX_INTS, TEX_FLOATS = 7, 2


def presence_of(ctx):
    """The frame's :class:`~semantics_cli.render.cutout.Presence` (None: no cut-out or coverage surface)."""
    return getattr(ctx.accel, "presence", None)


def unsupported(ctx) -> str | None:
    """What of the frame's cut-outs the fused bounce does not trace (None: all of it)."""
    presence = presence_of(ctx)
    if presence is None:
        return None
    from semantics_cli.render.fused import _inner
    from semantics_cli.render.fused_shading import COMBINED_BYTES

    if _inner(ctx.accel).traces_curves():
        return "cut-out surfaces with native curves"
    textures = presence._shading.textures
    if textures is not None and textures.nbytes > COMBINED_BYTES:
        return f"cut-out textures over {COMBINED_BYTES >> 20} MiB (the fused bounce's copy of their texels)"
    for row, material in enumerate(presence.materials):  # loop over materials
        if presence.mode[row] == 0:
            continue
        for c in material.connections:  # their connections
            if c.input != "opacity":
                continue
            node = c.node
            if isinstance(node, TextureNode) and node.image.is_udim and textures is not None:
                return "UDIM opacity textures"
            if not isinstance(node, (TextureNode, PrimvarNode, ConstantNode)):
                return f"a {type(node).__name__} opacity"
    _, cut, _ = ctx.accel._occlusion_scenes()
    if any(p is not None and (p.kind.shape[0] != 1 or p.kind[0] != 0) for p in cut._query_parts()):
        return "cut-out objects with instances or curves"
    return None


def cutout_tables(ctx) -> tuple[tuple, tuple]:
    """(tables, kept): what ``fused_cutouts`` reads of the frame's cut-outs (the module docstring), in order: the
    frame has cut-outs, coverage surfaces (blend), the presence material per surface row (R + 1,) int64, per
    presence material (M + 1, the last none) ints (mode, node or -1, channel) and floats (threshold, constant
    opacity, factor), the node tables (:data:`NODE_INTS`, :data:`NODE_FLOATS`), the pyramid tables
    (:data:`TEX_INTS`, :data:`TEX_FLOATS`), the level table (widths, heights, first rows), the per-triangle rows
    (``fused_shading.TRI_COLUMNS``: T per st primvar, then T per primvar read), the texels; then the occlusion
    scenes: the opaque accelerator's scene handles (1, k), the cut-out accelerator's (1, q) with its parts' soup
    rows as the frame's rows and their one-geometry decode tables (``fused_hits._decode``); and the accelerators
    whose scenes those are (kept alive with the tables). A frame without cut-outs: tables of the same types, off."""
    from semantics_cli.render.fused_shading import TRI_COLUMNS, _primvar_rows, combined
    from semantics_cli.render.texture_kernels import WRAP_CODES
    from semantics_cli.render.textures import _resolve

    presence = presence_of(ctx)
    if presence is None:
        return _OFF, ()
    shading = presence._shading
    textures = shading.textures
    t = ctx.table.num_triangles
    m = len(presence.materials)
    pm_i = np.zeros((m + 1, 3), dtype=np.int64)
    pm_f = np.zeros((m + 1, 3), dtype=_F32)
    pm_i[:, 1] = -1
    pm_f[:, 1] = 1.0
    pm_f[:, 2] = 1.0
    nodes: dict = {}
    st_names: dict[str, int] = {}
    pv_names: dict[str, int] = {}
    pyramids: list = []
    pyr_index: dict[int, int] = {}
    n_rows = []
    for row, material in enumerate(presence.materials):  # loop over materials
        pm_i[row, 0] = presence.mode[row]
        pm_f[row, 0] = _F32(material.opacity_threshold)
        pm_f[row, 1] = _F32(material.opacity)
        c = next((c for c in material.connections if c.input == "opacity"), None)
        if presence.mode[row] == 0 or c is None:
            continue
        pm_i[row, 2] = int(c.channels[0])
        pm_f[row, 2] = np.asarray(c.factor, dtype=_F32)[0]
        node = c.node
        if node not in nodes:
            nodes[node] = len(nodes)
            ints = np.zeros(NODE_INTS, dtype=np.int64)
            flts = np.zeros(NODE_FLOATS, dtype=_F32)
            flts[4:10] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
            flts[10:14] = 1.0
            if isinstance(node, PrimvarNode):
                ints[0], ints[1] = NODE_PRIMVAR, pv_names.setdefault(node.name, len(pv_names))
                flts[0:4] = node.fallback
            elif isinstance(node, ConstantNode):
                flts[0:4] = node.value
            else:
                pyr = None
                if textures is not None and node.image.key and not node.image.is_udim and node.st is not None:
                    pyr = textures.pyramid(node.image.key, node.color_space)
                if pyr is None:  # a constant: the fallback, or the texture at its constant st (no footprint)
                    zero = np.zeros(1, dtype=np.int64)
                    flts[0:4] = shading.node_values(node, zero, np.zeros(1, _F32), np.zeros(1, _F32), None)[:, 0]
                else:
                    if id(pyr) not in pyr_index:
                        pyr_index[id(pyr)] = len(pyramids)
                        pyramids.append(pyr)
                    own = pyr.wrap or (None, None)
                    ints[0], ints[1] = NODE_TEXTURE, pyr_index[id(pyr)]
                    ints[2] = st_names.setdefault(node.st.name, len(st_names)) * t  # its first row
                    ints[3] = WRAP_CODES[_resolve(node.wrap_s, own[0])]
                    ints[4] = WRAP_CODES[_resolve(node.wrap_t, own[1])]
                    flts[4:10] = np.asarray(node.transform, dtype=_F32).reshape(6)
                    flts[10:14], flts[14:18], flts[18:20] = node.scale, node.bias, node.st.fallback[:2]
            n_rows.append((ints, flts))
        pm_i[row, 1] = nodes[node]
    n_i = np.stack([r[0] for r in n_rows]) if n_rows else np.zeros((1, NODE_INTS), dtype=np.int64)
    n_f = np.stack([r[1] for r in n_rows]) if n_rows else np.zeros((1, NODE_FLOATS), dtype=_F32)
    st_tabs = [shading.st_tables(name) for name in st_names]
    tri = np.zeros(((len(st_tabs) + len(pv_names)) * t or 1, TRI_COLUMNS), dtype=_F32)
    for j, tab in enumerate(st_tabs):  # loop over st primvars (one or two)
        rows = tri[j * t:(j + 1) * t]
        rows[:, 0:6], rows[:, 6] = tab.tri_st, tab.has
    dims = _primvar_rows(ctx.frame, list(pv_names), t, tri[len(st_tabs) * t:])
    primvar = n_i[:, 0] == NODE_PRIMVAR
    n_i[:, 2] = np.where(primvar, dims[np.where(primvar, n_i[:, 1], 0)], n_i[:, 2])  # a primvar's components
    n_i[:, 1] = np.where(primvar, n_i[:, 1] * t + len(st_tabs) * t, n_i[:, 1])  # and its first row
    texels, tex = combined(tuple(pyramids))
    unit, chan, c0, lvl, ends, first, full, lw, lh, lo = tex
    total = lw.shape[0] if pyramids else 0
    levels = np.ascontiguousarray(np.concatenate([lw[:total], lh[:total], lo[:total]]) if total else
                                  np.zeros(3, dtype=np.int64), dtype=np.int64)
    p = len(pyramids)
    tx_i = np.zeros((max(p, 1), TEX_INTS), dtype=np.int64)
    tx_f = np.zeros((max(p, 1), TEX_FLOATS), dtype=_F32)
    if p:
        tx_i[:p, 0], tx_i[:p, 1] = chan, c0
        tx_i[:p, 2], tx_i[:p, 3], tx_i[:p, 4] = lvl[:p], lvl[:p] + total, lvl[:p] + 2 * total
        tx_i[:p, 5], tx_i[:p, 6] = ends - lvl[:p] - 1, first
        tx_f[:p, 0], tx_f[:p, 1] = unit, full
    occlusion, kept = _occlusion_tables(ctx)
    return (True, bool(ctx.coverage), _c(presence.tri_rows, np.int64), pm_i, pm_f, n_i, n_f, tx_i, tx_f, levels,
            tri, texels, *occlusion), kept


def _occlusion_tables(ctx) -> tuple[tuple, tuple]:
    """The cut-out wrapper's occlusion scenes (``CutoutAccelerator._occlusion_scenes``) as the kernels read them,
    and the two accelerators."""
    opaque, cut, cut_index = ctx.accel._occlusion_scenes()
    robust = ctx.robust
    op = [p.scene_for(robust).handle for p in (opaque._query_parts() if opaque is not None else ()) if p is not None]
    parts = [p for p in cut._query_parts() if p is not None]
    scenes = np.array([[p.scene_for(robust).handle for p in parts]], dtype=np.int64)
    rows = [_c(np.asarray(cut_index, dtype=np.int64)[p.soup_rows], np.int64) for p in parts]
    rows = (rows + [np.zeros(1, dtype=np.int64)])[:2]
    geo = (np.arange(3, dtype=np.int64), np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64),
           np.zeros(2, dtype=np.int64), np.zeros(1, dtype=np.int64))
    tables = (np.array(op, dtype=np.int64).reshape(1, -1), scenes, np.int64(len(parts)), rows[0], rows[1], *geo)
    return tables, (opaque, cut)


def _c(a, dtype):
    return np.ascontiguousarray(a, dtype=dtype)


def _off() -> tuple:
    z64 = np.zeros(1, dtype=np.int64)
    geo = (np.arange(3, dtype=np.int64), np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64),
           np.zeros(2, dtype=np.int64), z64)
    return (False, False, z64, np.zeros((1, 3), dtype=np.int64), np.zeros((1, 3), dtype=_F32),
            np.zeros((1, NODE_INTS), dtype=np.int64), np.zeros((1, NODE_FLOATS), dtype=_F32),
            np.zeros((1, TEX_INTS), dtype=np.int64), np.zeros((1, TEX_FLOATS), dtype=_F32), np.zeros(3, np.int64),
            np.zeros((1, 16), dtype=_F32), np.zeros((1, 1), dtype=np.uint16), np.zeros((1, 0), dtype=np.int64),
            np.zeros((1, 1), dtype=np.int64), np.int64(0), z64, z64, *geo)


#: The tables of a frame without cut-outs (never read).
_OFF = _off()
