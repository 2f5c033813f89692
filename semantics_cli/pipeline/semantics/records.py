"""The ``objects`` records of the semantics JSON: their columns, their text, and the dict records as the reference.

A frame of a million instances is a million objects, each record about 6 KB of
JSON (its 32 nearest neighbours are most of it). :func:`object_columns` gathers
what the records hold as per-object arrays (block counts from the pair table,
occlusion, the neighbour table, the shared-code groups, the decomposed
transforms); :func:`records_text` writes the records of a range of objects as
JSON text **column by column**: each field's values become their JSON text in one
call of json's C encoder over the chunk's array (``json.dumps(a.tolist())``, split
at the commas: the same ``float.__repr__`` and ``int`` text :func:`~.jsontext.dumps`
writes), and the records are put together by ``str.format`` mapped over the
columns; neighbour entries and shared-code lists are joined per object by one
``str.join`` over the chunk, split at separators no JSON text holds. No Python
code runs per object or per neighbour entry.

:func:`object_dicts` builds the same records as Python dicts, one at a time
(what :meth:`FrameSemantics.to_dict` returns): the reference the text is tested
against byte for byte (``dumps`` of the dicts, ``tests/test_semantics_records.py``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from json.encoder import encode_basestring

import numpy as np

from semantics_cli.errors import DecodeError
from semantics_cli.pipeline.semantics.geometry import (
    MAX_NEIGHBOURS,
    NeighbourTable,
    Transforms,
    box_gaps,
    neighbour_table,
)
from semantics_cli.pipeline.semantics.jsontext import fragment

#: Ghost kinds of a (block, object) pair, as stored in ``BlockPairs.ghost``.
GHOST_NONE, GHOST_OCCLUDED, GHOST_AMBIGUITY = 0, 1, 2

#: Object records serialised at once (the writer's pieces).
OBJECT_CHUNK = 4096

#: Most paths one object's ``shares_code_with`` lists (``shares_code_count`` says how many share its code): an
#: encoding with far more objects than codes (a million instances in 16-bit masks) makes groups of thousands,
#: whose lists would grow with the square of the group.
MAX_SHARED_PATHS = 32

#: Separates the groups of a joined column (json escapes every control character, so no JSON text holds it).
_GROUP_END = "\x00"

_BLOCK_COUNTS = ("claimed", "visible", "missed", "ghost_occluded", "ghost_ambiguity")


@dataclass
class ObjectColumns:
    """What the ``objects`` records hold, as per-object arrays (k objects; None: the field is null throughout).

    ``objects``, ``stats`` and ``motion`` are the frame's :class:`ObjectTable`, :class:`PixelStats` and
    :class:`ObjectMotion`; the rest is derived from them and the pair table.
    """

    objects: object
    stats: object
    motion: object | None
    counts: dict  # block count name -> (k,) int64 or None
    occlusion: np.ndarray | None  # (k,) float64, NaN: null
    bounds: np.ndarray | None  # (k, 2, 3) float64
    has_bounds: np.ndarray | None  # (k,) bool
    centres: np.ndarray | None  # (k, 3) float64
    placed: np.ndarray | None  # (k,) bool: finite transform
    transforms: Transforms | None
    neighbours: NeighbourTable | None
    share_group: np.ndarray  # (k,) int64 group of the object's code (-1: none)
    share_rank: np.ndarray  # (k,) int64 the object's place in its group, by index
    share_head: np.ndarray  # (groups, MAX_SHARED_PATHS + 1) int64 each group's first members (-1: fewer)
    share_size: np.ndarray  # (groups,) int64

    @property
    def size(self) -> int:
        return self.objects.size


def object_columns(objects, stats, pairs, shares, motion, cutoff: float, tf, centres,
                   limit: int = MAX_NEIGHBOURS) -> ObjectColumns:
    """Gather the columns of a frame's records (``tf``: (Transforms, finite) or None; ``centres``: (k, 3) or None;
    ``limit``: most neighbours an object lists)."""
    k = objects.size
    claimed = pairs.claimed
    counts = {
        "claimed": np.bincount(pairs.obj[claimed], minlength=k) if claimed is not None else None,
        "visible": np.bincount(pairs.obj[pairs.visible], minlength=k),
        "missed": (np.bincount(pairs.obj[(pairs.pixels > 0) & ~claimed], minlength=k)
                   if claimed is not None else None),
        "ghost_occluded": np.bincount(pairs.obj[pairs.ghost == GHOST_OCCLUDED], minlength=k),
        "ghost_ambiguity": np.bincount(pairs.obj[pairs.ghost == GHOST_AMBIGUITY], minlength=k),
    }
    occlusion = None
    if stats.unoccluded is not None:
        occlusion = np.where(stats.unoccluded > 0, 1.0 - stats.visible / np.maximum(stats.unoccluded, 1), np.nan)
    bounds = np.asarray(objects.bounds, dtype=np.float64) if objects.bounds is not None else None
    has_bounds = np.all(np.isfinite(bounds.reshape(k, -1)), axis=1) if bounds is not None else None
    neighbours = None
    if tf is not None and centres is not None:
        neighbours = neighbour_table(centres, objects.present & tf[1], cutoff, limit)
    group, rank, head, size = _share_groups(shares, k)
    return ObjectColumns(objects, stats, motion, counts, occlusion, bounds, has_bounds,
                         centres if bounds is not None else None, tf[1] if tf is not None else None,
                         tf[0] if tf is not None else None, neighbours, group, rank, head, size)


def _share_groups(shares, k: int):
    """Per object its group of one code and its rank there (by index), per group its first members and size."""
    group = np.full(k, -1, dtype=np.int64)
    rank = np.zeros(k, dtype=np.int64)
    sizes = np.fromiter(map(len, shares), dtype=np.int64, count=len(shares))
    if not sizes.sum():
        return group, rank, np.zeros((len(shares), MAX_SHARED_PATHS + 1), np.int64) - 1, sizes
    members = np.fromiter(itertools.chain.from_iterable(shares), dtype=np.int64, count=int(sizes.sum()))
    of = np.repeat(np.arange(sizes.size), sizes)
    order = np.lexsort((members, of))  # by group, then by index
    members, of = members[order], of[order]
    first = np.cumsum(sizes) - sizes
    r = np.arange(members.size) - first[of]
    group[members] = of
    rank[members] = r
    head = np.full((sizes.size, MAX_SHARED_PATHS + 1), -1, dtype=np.int64)
    top = r <= MAX_SHARED_PATHS
    head[of[top], r[top]] = members[top]
    return group, rank, head, sizes


def _shared_indices(cols: ObjectColumns, sl: slice) -> np.ndarray:
    """(n, MAX_SHARED_PATHS) the objects ``shares_code_with`` lists for the objects ``sl`` (-1: none)."""
    g = cols.share_group[sl]
    r = cols.share_rank[sl]
    n = g.size
    pick = np.broadcast_to(np.arange(MAX_SHARED_PATHS), (n, MAX_SHARED_PATHS))
    pick = pick + (pick >= r[:, None])  # the first members but the object itself
    out = np.full((n, MAX_SHARED_PATHS), -1, dtype=np.int64)
    inside = g >= 0
    out[inside] = cols.share_head[g[inside][:, None], pick[inside]]
    return out


# ---------------------------------------------------------------------- the text
def _texts(values: np.ndarray, nulls: bool = True) -> list[str]:
    """The JSON text of each value of a flat numeric or bool array (non-finite floats: ``null``, or with
    ``nulls`` False a :class:`DecodeError`, as :func:`~.jsontext.dumps` raises)."""
    if values.size == 0:
        return []
    if values.dtype.kind == "f" and nulls:
        fin = np.isfinite(values)
        if not fin.all():
            obj = values.astype(object)
            obj[~fin] = None
            values = obj
    try:
        return fragment(values.tolist())[1:-1].split(",")
    except ValueError as exc:
        raise DecodeError(f"semantics JSON holds a non-finite number ({exc})") from exc


def _list_template(shape: tuple) -> str:
    """A ``str.format`` template of a nested JSON list of that shape (``(2, 3)``: ``[[{},{},{}],[{},{},{}]]``)."""
    if not shape:
        return "{}"
    inner = _list_template(shape[1:])
    return "[" + ",".join([inner] * shape[0]) + "]"


def _rows(a: np.ndarray, nulls: bool = True) -> list[str]:
    """The JSON text of each row of ``a`` (n, ...) as a nested list."""
    n = a.shape[0]
    if n == 0:
        return []
    m = int(np.prod(a.shape[1:]))
    flat = _texts(np.ascontiguousarray(a).reshape(-1), nulls)
    return list(map(_list_template(a.shape[1:]).format, *(flat[j::m] for j in range(m))))


def _where(ok: np.ndarray | None, texts, n: int) -> np.ndarray:
    """``texts`` where ``ok``, else ``null`` (``ok`` None: all null), as an object array."""
    out = np.full(n, "null", dtype=object)
    if ok is None:
        return out
    if texts is not None and len(texts):
        chosen = np.full(n, None, dtype=object)
        chosen[:] = texts
        out[ok] = chosen[ok]
    return out


def _strings(values, n: int) -> list[str]:
    """JSON strings (None: ``null``) of a sequence of str or None."""
    vals = list(values)
    try:
        return list(map(encode_basestring, vals))
    except TypeError:  # some are None
        obj = np.full(n, None, dtype=object)
        obj[:] = vals
        none = np.equal(obj, None)
        out = np.full(n, "null", dtype=object)
        out[~none] = list(map(encode_basestring, obj[~none]))
        return out.tolist()


def _interned(values, make) -> list[str]:
    """``make(v)`` for each value, computed once per distinct value."""
    try:
        seen = {v: make(v) for v in set(values)}
    except TypeError:  # unhashable values: each on its own
        return list(map(make, values))
    return list(map(seen.__getitem__, values))


def _joined(texts: list[str], counts: np.ndarray) -> np.ndarray:
    """Per group the ``,``-join of its ``counts[g]`` consecutive texts (an object array of k strings)."""
    k = counts.size
    out = np.full(k, "", dtype=object)
    if not texts:
        return out
    ends = np.cumsum(counts)[counts > 0] - 1
    seps = np.full(len(texts), ",", dtype=object)
    seps[ends] = _GROUP_END
    pieces = "".join(map(str.__add__, texts, seps.tolist())).split(_GROUP_END)
    out[counts > 0] = pieces[:-1]
    return out


def _dict_template(keys) -> str:
    """A ``str.format`` template of a JSON object of these keys in sorted order (values in that order)."""
    return "{{" + ",".join(fragment(key).replace("{", "{{").replace("}", "}}") + ":{}" for key in keys) + "}}"


def records_text(cols: ObjectColumns, c0: int, c1: int, paths_json: np.ndarray) -> str:
    """The JSON text of objects ``c0:c1``'s records, joined by commas: ``dumps`` of :func:`object_dicts`'s records
    in a list, without the brackets. ``paths_json``: (k,) object array of every object's path as JSON text."""
    objs, st = cols.objects, cols.stats
    sl = slice(c0, c1)
    n = c1 - c0
    f: dict[str, object] = {}
    f["index"] = list(map(str, range(c0, c1)))
    f["path"] = paths_json[sl]
    f["anchor"] = _strings(objs.anchors[c0:c1], n)
    labels = tuple(objs.labels[c0:c1]) + ((),) * max(0, n - max(0, len(objs.labels) - c0))
    f["labels"] = _interned(labels[:n], lambda v: fragment(list(v)))
    tax = tuple(objs.taxonomies[c0:c1]) + ((),) * max(0, n - max(0, len(objs.taxonomies) - c0))
    f["taxonomies"] = _interned(tax[:n], lambda v: fragment({t: list(x) for t, x in v}))
    f["present"] = _texts(np.asarray(objs.present[sl], dtype=bool))
    f["visible_pixels"] = _texts(np.asarray(st.visible[sl]))
    f["bbox_tight"] = _where(np.asarray(st.has_tight[sl], dtype=bool), _rows(np.asarray(st.tight[sl], np.int64)), n)
    f["bbox_loose"] = (_where(np.asarray(st.has_loose[sl], dtype=bool),
                              _rows(np.asarray(st.loose[sl], np.float64)), n) if st.loose is not None
                       else _where(None, None, n))
    f["unoccluded_pixels"] = (_texts(np.asarray(st.unoccluded[sl])) if st.unoccluded is not None
                              else _where(None, None, n))
    f["occlusion"] = _texts(cols.occlusion[sl]) if cols.occlusion is not None else _where(None, None, n)
    counts = [(_texts(np.asarray(c[sl])) if c is not None else ["null"] * n)
              for c in (cols.counts[name] for name in sorted(_BLOCK_COUNTS))]
    f["blocks"] = list(map(_dict_template(sorted(_BLOCK_COUNTS)).format, *counts))
    shared = _shared_indices(cols, sl)
    some = shared >= 0
    f["shares_code_with"] = list(map("[{}]".format, _joined(paths_json[shared[some]].tolist(),
                                                            some.sum(axis=1)).tolist()))
    g = cols.share_group[sl]
    size = np.append(cols.share_size, 1)  # group -1: the object alone
    f["shares_code_count"] = _texts(size[g] - 1)
    if objs.codes is not None:
        codes = np.asarray(objs.codes[sl])
        spec = f"0{max(1, objs.bits // 4)}x"
        ints = [_texts(codes[:, c]) for c in range(3)]
        hexes = [list(map('"{}"'.format, map(format, codes[:, c].tolist(), itertools.repeat(spec))))
                 for c in range(3)]
        f["mask"] = list(map(_dict_template(["b", "b_hex", "g", "g_hex", "r", "r_hex"]).format,
                             ints[2], hexes[2], ints[1], hexes[1], ints[0], hexes[0]))
    else:
        f["mask"] = _where(None, None, n)
    if objs.crypto_ids is not None:
        f["cryptomatte_id"] = list(map('"{}"'.format, map(format, np.asarray(objs.crypto_ids[sl]).tolist(),
                                                          itertools.repeat("08x"))))
    else:
        f["cryptomatte_id"] = _where(None, None, n)
    ok = cols.has_bounds[sl] if cols.has_bounds is not None else None
    f["world_bounds"] = _where(ok, _rows(cols.bounds[sl]) if ok is not None else None, n)
    f["centre"] = _where(ok if cols.centres is not None else None,
                         _rows(cols.centres[sl]) if ok is not None and cols.centres is not None else None, n)
    placed = np.asarray(cols.placed[sl], dtype=bool) if cols.placed is not None else None
    tfm = cols.transforms
    for name in ("translate", "rotate_xyz", "orientation", "scale"):
        f[name] = _where(placed, _rows(getattr(tfm, name)[sl]) if tfm is not None else None, n)
    f["world_from_object"] = _where(placed, _rows(np.asarray(objs.world_from_object[sl], np.float64))
                                    if tfm is not None else None, n)
    f["neighbours"], f["neighbours_cut"] = _neighbour_texts(cols, c0, c1, placed, paths_json)
    if cols.motion is not None:
        f["motion"] = _motion_texts(cols.motion, sl, n)
    keys = sorted(f)
    return ",".join(map(_dict_template(keys).format, *(f[key] for key in keys)))


def _neighbour_texts(cols: ObjectColumns, c0: int, c1: int, placed, paths_json):
    """``neighbours`` and ``neighbours_cut`` of objects ``c0:c1`` (null where not placed)."""
    n = c1 - c0
    if placed is None:
        return _where(None, None, n), _where(None, None, n)
    nb = cols.neighbours
    if nb is None:
        lists = ["[]"] * n
        cut = ["false"] * n
    else:
        e0, e1 = int(nb.start[c0]), int(nb.start[c1])
        index = nb.index[e0:e1]
        owner = np.repeat(np.arange(c0, c1), np.diff(nb.start[c0:c1 + 1]))
        entries = list(map('{{"distance":{},"gap":{},"index":{},"path":{}}}'.format,
                           _texts(nb.distance[e0:e1], nulls=False),
                           _texts(box_gaps(cols.bounds, owner, index), nulls=False),
                           _texts(index), paths_json[index].tolist()))
        lists = list(map("[{}]".format, _joined(entries, np.diff(nb.start[c0:c1 + 1])).tolist()))
        cut = _texts(np.asarray(nb.cut[c0:c1], dtype=bool))
    return _where(placed, lists, n), _where(placed, cut, n)


def _motion_texts(motion, sl: slice, n: int) -> list[str]:
    """Each object's ``motion`` record (:meth:`ObjectMotion.object_dict`) as text."""
    def pair(a):
        a = np.asarray(a[sl], dtype=np.float64)
        return _where(np.isfinite(a).all(axis=1), _rows(np.nan_to_num(a)), n)

    values = {
        "flow_fwd": pair(motion.flow["fwd"]), "flow_bwd": pair(motion.flow["bwd"]),
        "flow_fwd_pixels": _texts(np.asarray(motion.pixels["fwd"][sl], np.int64)),
        "flow_bwd_pixels": _texts(np.asarray(motion.pixels["bwd"][sl], np.int64)),
        "bounds_flow_fwd": pair(motion.bounds["fwd"]), "bounds_flow_bwd": pair(motion.bounds["bwd"]),
    }  # fmt: skip
    keys = sorted(values)
    return list(map(_dict_template(keys).format, *(values[key] for key in keys)))


def paths_text(paths) -> np.ndarray:
    """(k,) object array: every object's path as JSON text (``null`` for None)."""
    out = np.full(len(paths), None, dtype=object)
    out[:] = _strings(paths, len(paths))
    return out


# ---------------------------------------------------------------------- the reference
def _lists(a) -> list:
    """A float array as nested lists (values as they are, None where not finite)."""
    a = np.asarray(a, dtype=np.float64)
    fin = np.isfinite(a)
    if fin.all():
        return a.tolist()
    obj = a.astype(object)
    obj[~fin] = None
    return obj.tolist()


def object_dicts(cols: ObjectColumns):
    """The ``objects`` records as dicts, in order (a generator; the reference of :func:`records_text`)."""
    objs, st = cols.objects, cols.stats
    k = objs.size
    nb = cols.neighbours
    paths = objs.paths
    for i in range(k):  # loop over objects (the reference)
        rec: dict = {
            "index": i,
            "path": paths[i],
            "anchor": objs.anchors[i],
            "labels": list(objs.labels[i]) if i < len(objs.labels) else [],
            "taxonomies": {t: list(v) for t, v in objs.taxonomies[i]} if i < len(objs.taxonomies) else {},
            "present": bool(objs.present[i]),
            "visible_pixels": np.asarray(st.visible)[i].item(),
            "bbox_tight": [int(v) for v in st.tight[i]] if st.has_tight[i] else None,
            "bbox_loose": _lists(st.loose[i]) if st.loose is not None and st.has_loose[i] else None,
            "unoccluded_pixels": np.asarray(st.unoccluded)[i].item() if st.unoccluded is not None else None,
            "occlusion": _lists(cols.occlusion[i]) if cols.occlusion is not None else None,
            "blocks": {name: (int(c[i]) if c is not None else None) for name, c in cols.counts.items()},
        }
        g = int(cols.share_group[i])
        if g >= 0:
            members = [int(j) for j in cols.share_head[g] if j >= 0 and j != i][:MAX_SHARED_PATHS]
            rec["shares_code_with"] = [paths[j] for j in members]
            rec["shares_code_count"] = int(cols.share_size[g]) - 1
        else:
            rec["shares_code_with"], rec["shares_code_count"] = [], 0
        if objs.codes is not None:
            code = [int(c) for c in objs.codes[i]]
            digits = max(1, objs.bits // 4)
            rec["mask"] = {"r": code[0], "g": code[1], "b": code[2], "r_hex": f"{code[0]:0{digits}x}",
                           "g_hex": f"{code[1]:0{digits}x}", "b_hex": f"{code[2]:0{digits}x}"}
        else:
            rec["mask"] = None
        rec["cryptomatte_id"] = f"{int(objs.crypto_ids[i]):08x}" if objs.crypto_ids is not None else None
        ok = cols.has_bounds is not None and bool(cols.has_bounds[i])
        rec["world_bounds"] = _lists(cols.bounds[i]) if ok else None
        rec["centre"] = _lists(cols.centres[i]) if ok and cols.centres is not None else None
        if cols.placed is not None and cols.placed[i]:
            tfm = cols.transforms
            rec["translate"], rec["rotate_xyz"], rec["orientation"], rec["scale"] = (
                _lists(getattr(tfm, name)[i]) for name in ("translate", "rotate_xyz", "orientation", "scale"))
            rec["world_from_object"] = _lists(objs.world_from_object[i])
            if nb is None:
                rec["neighbours"], rec["neighbours_cut"] = [], False
            else:
                a, z = int(nb.start[i]), int(nb.start[i + 1])
                idx = nb.index[a:z]
                gaps = box_gaps(cols.bounds, np.full(z - a, i), idx)
                rec["neighbours"] = [{"index": int(j), "path": paths[int(j)], "distance": float(d), "gap": float(gp)}
                                     for j, d, gp in zip(idx, nb.distance[a:z], gaps, strict=True)]
                rec["neighbours_cut"] = bool(nb.cut[i])
        else:
            rec["translate"] = rec["rotate_xyz"] = rec["orientation"] = rec["scale"] = None
            rec["world_from_object"] = None
            rec["neighbours"] = None
            rec["neighbours_cut"] = None
        if cols.motion is not None:
            rec["motion"] = cols.motion.object_dict(i)
        yield rec


def dicts_text(records: list[dict]) -> str:
    """The JSON text of dict records without the enclosing brackets, as :func:`~.jsontext.dumps` writes them."""
    try:
        return fragment(records)[1:-1]
    except ValueError as exc:
        raise DecodeError(f"semantics JSON holds a non-finite number ({exc})") from exc


__all__ = ["GHOST_AMBIGUITY", "GHOST_NONE", "GHOST_OCCLUDED", "MAX_SHARED_PATHS", "OBJECT_CHUNK", "ObjectColumns",
           "dicts_text", "object_columns", "object_dicts", "paths_text", "records_text"]
