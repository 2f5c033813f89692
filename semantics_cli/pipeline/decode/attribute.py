"""Attribution: which object each pixel of a render shows, and the pixel-level checks.

Owns turning a :class:`~semantics_cli.pipeline.decode.read.MaskImage` into an
object index per pixel: from mask codes (the id AOV deciding between objects that
share a code, and catching pixels that carry another object's code), or from a
Cryptomatte layer (the ID with the largest coverage summed over ranks). Foreign
codes, code mismatches, foreign objects and shared codes are recorded in the
frame's :class:`~semantics_cli.pipeline.semantics.model.Verification`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.pipeline.decode.codes import lookup_codes
from semantics_cli.pipeline.decode.pairs import pair_reduce
from semantics_cli.pipeline.decode.read import MaskImage
from semantics_cli.pipeline.semantics.model import LIST_CAP, Verification, capped
from semantics_cli.pipeline.semantics.raster import value_runs


@dataclass
class Attribution:
    """Per-pixel object of a render and the pixel-level checks.

    ``object_of_pixel`` is the table index, -1 for background, -2 for pixels of
    no known object (foreign codes / IDs).
    """

    object_of_pixel: np.ndarray
    verification: Verification
    shares: list = field(default_factory=list)
    crypto_keys: np.ndarray | None = None
    crypto_sums: np.ndarray | None = None
    #: (start, length, object) of the runs of one object (>= 0) along the rows, as
    #: :func:`~semantics_cli.pipeline.semantics.raster.pixel_runs` finds them (None: not known)
    runs: tuple | None = None


def _hex_code(code, bits: int) -> dict:
    digits = max(1, bits // 4)
    return {"r": f"{int(code[0]):0{digits}x}", "g": f"{int(code[1]):0{digits}x}", "b": f"{int(code[2]):0{digits}x}"}


def shared_code_list(groups: list[list[int]], codes: np.ndarray, paths: tuple, bits: int, resolved_by_id: bool) -> dict:
    """JSON ``verification.shared_codes``: each group's paths and code, capped at ``LIST_CAP``."""
    items = [{"paths": [paths[i] for i in g], **_hex_code(codes[g[0]], bits), "resolved_by_id": resolved_by_id}
             for g in groups]  # loop over shared codes (few)
    return capped(items, len(items))


def shared_groups(codes: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[list[int]]]:
    """Distinct codes, the first object of each, and the groups of objects sharing a non-zero code."""
    uniq, first, inv = np.unique(codes, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    sizes = np.bincount(inv, minlength=uniq.shape[0])
    nonzero = np.any(uniq != 0, axis=1)
    groups = []
    for u in np.flatnonzero((sizes > 1) & nonzero):  # loop over shared codes (few)
        groups.append(np.flatnonzero(inv == u).tolist())
    return uniq, first, groups


def attribute_codes(img: MaskImage, codes: np.ndarray, paths: tuple, bits: int) -> Attribution:
    """Object per pixel from the mask (and the id AOV), with the code checks.

    Every check is made once per run of identical pixels (:func:`value_runs`)
    and weighted by the run's length: the same counts as pixel by pixel.

    Parameters
    ----------
    img : MaskImage
    codes : (k, 3) uint64
        The encoding's codes at this frame, table order.
    paths : tuple of str, length k
    bits : int

    Returns
    -------
    Attribution
    """
    k = codes.shape[0]
    pix_all = img.codes.reshape(-1, 3)
    n = pix_all.shape[0]
    ver = Verification()
    if img.words is not None and img.words.shape[-1] % 2 == 0 and img.words.flags.c_contiguous:
        # every stored channel (codes and ids): two 32-bit words compared at once
        pairs = img.words.view(np.uint64).reshape(n, -1)
        columns = [pairs[:, c] for c in range(pairs.shape[1])]
    else:
        columns = [pix_all[:, c] for c in range(3)]
        if img.words is not None:
            words = img.words.reshape(n, -1)
            columns = [words[:, c] for c in range(words.shape[1])]
        if img.invalid is not None:
            columns.append(img.invalid.reshape(-1))
        if img.ids is not None:
            columns.append(img.ids.reshape(-1))
    start, length = value_runs(columns, img.width) if n else (np.zeros(0, np.int64), np.zeros(0, np.int64))
    pix = pix_all[start].astype(np.uint64)  # (r, 3): one code per run
    invalid = img.invalid.reshape(-1)[start] if img.invalid is not None else np.zeros(start.size, dtype=bool)
    uniq, first, groups = shared_groups(codes) if k else (np.zeros((0, 3), np.uint64), np.zeros(0, np.int64), [])
    if img.ids is not None:
        raw = img.ids.reshape(-1)[start].astype(np.int64)  # one id per run
        index = {p: i for i, p in enumerate(paths)}
        top = max(int(raw.max(initial=0)), max(img.id_paths, default=-1) + 1)
        table_of_id = np.full(top + 1, -2, dtype=np.int64)  # id value -> table index
        table_of_id[0] = -1
        for rid, path in img.id_paths.items():  # loop over the render's objects
            if 0 <= rid < top:
                table_of_id[rid + 1] = index.get(path, -2)
        raw = raw.astype(np.intp, copy=False)
        obj = np.take(table_of_id, raw)
        # the code each run must carry: its object's, zero on background (row k)
        row_of_id = np.where(table_of_id >= 0, table_of_id, k)
        expected = np.concatenate([codes, np.zeros((1, 3), np.uint64)])[row_of_id]
        bad = invalid | np.any(pix != np.take(expected, raw, axis=0), axis=1)
        differs = np.flatnonzero(bad)
        sub = pix[differs]
        found = lookup_codes(sub, uniq)
        sub_foreign = invalid[differs] | ((found < 0) & np.any(sub != 0, axis=1))
        foreign = np.zeros(start.size, dtype=bool)
        foreign[differs] = sub_foreign
        mm = differs[~sub_foreign & (obj[differs] != -2)]
        # foreign objects: id values the encoding does not know
        fo = np.flatnonzero(obj == -2) if (table_of_id == -2).any() else np.zeros(0, np.int64)
        if fo.size:
            vals, inv = np.unique(raw[fo], return_inverse=True)
            cnt = np.bincount(inv.reshape(-1), weights=length[fo], minlength=vals.size).astype(np.int64)
            items = [{"name": img.id_paths.get(int(v) - 1), "id": int(v), "pixels": int(c)}
                     for v, c in zip(vals.tolist(), cnt.tolist(), strict=True)]  # distinct foreign ids (few)
            ver.foreign_objects = {"pixels": int(length[fo].sum()), **capped(items, len(items))}
        if mm.size:
            who = np.where(obj[mm] >= 0, obj[mm], k)  # k: background
            cnt = np.bincount(who, weights=length[mm], minlength=k + 1).astype(np.int64)
            items = [{"index": int(i) if i < k else None, "path": paths[i] if i < k else None, "pixels": int(cnt[i])}
                     for i in np.flatnonzero(cnt).tolist()]  # objects with mismatches
            ver.code_mismatches = {"pixels": int(length[mm].sum()), **capped(items, len(items))}
        resolved = True
    else:
        nonzero = np.any(pix != 0, axis=1)
        found = lookup_codes(pix, uniq)
        foreign = invalid | ((found < 0) & nonzero)
        obj = np.where(nonzero & (found >= 0), first[np.maximum(found, 0)] if k else -1, -1)
        obj = np.where(foreign, -2, obj).astype(np.int64)
        resolved = False
        if groups:
            ver.notes.append(
                f"{len(groups)} groups of objects share one code and there is no id AOV: their pixels are "
                "attributed to the first object of each group"
            )
    fp = np.flatnonzero(foreign)
    if fp.size:
        fcodes, inv = np.unique(pix[fp], axis=0, return_inverse=True)
        cnt = np.bincount(inv.reshape(-1), weights=length[fp], minlength=fcodes.shape[0]).astype(np.int64)
        order = np.argsort(-cnt, kind="stable")[: LIST_CAP]
        items = [{**_hex_code(fcodes[i], bits), "pixels": int(cnt[i])} for i in order.tolist()]  # capped list
        ver.foreign_codes = {"pixels": int(length[fp].sum()), "count": int(fcodes.shape[0]), "items": items,
                             "more": int(fcodes.shape[0]) - len(items)}
    ver.shared_codes = shared_code_list(groups, codes, paths, bits, resolved)
    obj = obj.astype(np.int64, copy=False)
    object_of_pixel = np.repeat(obj, length) if n else np.zeros(0, np.int64)
    return Attribution(object_of_pixel, ver, groups, runs=_object_runs(start, obj, n, img.width))


def _object_runs(start: np.ndarray, obj: np.ndarray, n: int, width: int) -> tuple:
    """The runs of one object (>= 0) along the rows, merged from runs of identical pixels."""
    if start.size == 0:
        z = np.zeros(0, np.int64)
        return z, z.copy(), z.copy()
    new = np.ones(start.size, dtype=bool)
    new[1:] = (obj[1:] != obj[:-1]) | (start[1:] % width == 0)
    first = start[new]
    length = np.diff(np.append(first, n))
    run_obj = obj[new]
    keep = run_obj >= 0
    return first[keep], length[keep], run_obj[keep]


def attribute_crypto(img: MaskImage, table_ids: np.ndarray, paths: tuple, grid: BlockGrid) -> Attribution:
    """Object per pixel from a Cryptomatte layer: the ID with the largest summed coverage.

    Parameters
    ----------
    img : MaskImage
        With ``crypto`` set.
    table_ids : (k,) uint32
        Cryptomatte ID bits of each table object.
    paths : tuple of str or None, length k
    grid : BlockGrid

    Returns
    -------
    Attribution
        With the per-(block, object) summed mattes in ``crypto_keys`` / ``crypto_sums``.
    """
    layer = img.crypto
    h, w, r = layer.ids.shape
    n = h * w
    k = table_ids.size
    cov_px = layer.coverage.reshape(n, r)
    used = np.flatnonzero((cov_px > 0).any(axis=0))  # ranks holding any coverage (NaN compares False)
    r = max(int(used.size), 1)
    used = used if used.size else np.zeros(1, np.int64)
    ids = np.ascontiguousarray(layer.ids.reshape(n, -1).view(np.uint32)[:, used].T)  # (r, n): rank rows
    cov = np.ascontiguousarray(cov_px[:, used].T, dtype=np.float32)
    positive = cov > 0
    cov[~positive] = 0.0
    # an ID's coverage is summed over every rank holding it; producers rarely repeat an
    # ID in one pixel, so only pixels with several covered ranks are looked at
    total = cov
    multi = np.flatnonzero(positive.sum(axis=0) >= 2)
    if multi.size:
        sub, sub_pos = ids[:, multi], positive[:, multi]
        repeats = np.zeros(multi.size, dtype=bool)
        for i in range(r):  # loop over rank pairs
            for j in range(i + 1, r):
                repeats |= (sub[i] == sub[j]) & sub_pos[i] & sub_pos[j]
        rows = multi[repeats]
        if rows.size:
            same = (ids[:, None, rows] == ids[None, :, rows]).astype(np.float64)
            total = cov.astype(np.float64)
            total[:, rows] = np.einsum("ijn,jn->in", same, cov[:, rows].astype(np.float64))
    best = np.argmax(total, axis=0)
    cols = np.arange(n)
    win = ids[best, cols]
    attributed = (win != 0) & (total[best, cols] > 0)
    ver = Verification()
    # table objects of every covered (rank, pixel) entry; colliding IDs go to the first object
    uniq, first = np.unique(table_ids, return_index=True)
    entries = np.flatnonzero(positive.reshape(-1))
    entry_obj = np.full(entries.size, -1, dtype=np.int64)
    if k and entries.size:
        found = lookup_codes(ids.reshape(-1)[entries].astype(np.uint64)[:, None], uniq.astype(np.uint64)[:, None])
        entry_obj = np.where(found >= 0, first[np.maximum(found, 0)], -1)
    obj_of_rank = np.full(r * n, -1, dtype=np.int32)
    obj_of_rank[entries] = entry_obj
    win_obj = obj_of_rank[best * n + cols]
    obj = np.where(attributed, np.where(win_obj >= 0, win_obj, -2), -1).astype(np.int64)
    fo = np.flatnonzero(obj == -2)
    if fo.size:
        vals, cnt = np.unique(win[fo], return_counts=True)
        names = {v: n_ for n_, v in layer.manifest.items()}
        items = [{"name": names.get(f"{v:08x}"), "id": f"{v:08x}", "pixels": int(c)}
                 for v, c in zip(vals.tolist(), cnt.tolist(), strict=True)]  # distinct foreign IDs
        items.sort(key=lambda it: -it["pixels"])
        ver.foreign_objects = {"pixels": int(fo.size), **capped(items, len(items))}
    # hash collisions between table objects: they cannot be told apart
    _, inv = np.unique(table_ids, return_inverse=True)
    inv = inv.reshape(-1)
    sizes = np.bincount(inv, minlength=uniq.size)
    for u in np.flatnonzero(sizes > 1).tolist():  # colliding IDs (few)
        members = np.flatnonzero(inv == u).tolist()
        ver.notes.append(f"Cryptomatte IDs collide for {', '.join(str(paths[i]) for i in members)}: "
                         f"their pixels are attributed to {paths[members[0]]}")
    # per (block, object): the summed mattes
    keys = sums = None
    if k:
        known = entry_obj >= 0
        hit = entries[known]
        blocks = grid.pixel_block_image.reshape(-1)[hit % n]
        keys, _, sums, _ = pair_reduce(blocks, entry_obj[known], k, grid.num_blocks,
                                       weights=cov.reshape(-1)[hit].astype(np.float64))
    return Attribution(obj, ver, [], keys, sums)
