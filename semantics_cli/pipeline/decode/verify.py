"""Verification: the (block, object) table of a frame and the block-level checks.

Owns building the pair table the JSON writes (pixels, coverage, nearest depth,
claimed, ghost kind) from an :class:`~semantics_cli.pipeline.decode.attribute.Attribution`
and the encoding's codes, excusing Cryptomatte filter spill, the block-level checks
(misses, ghosts, the exact set) and the frame's verdict over every check.

The checks (counts plus capped lists of prims and blocks)
---------------------------------------------------------
The first three and the last are pixel-level, recorded by
:mod:`~semantics_cli.pipeline.decode.attribute`.

* foreign codes: non-zero pixel codes that are no object's code at the frame;
* code mismatches: with the id AOV, pixels whose code is another object's
  (or background pixels carrying a code);
* foreign objects: id AOV values or Cryptomatte IDs the encoding does not know;
* misses: pixels in a block their object's code does not claim;
* ghosts: claimed blocks where the object shows no pixel, split into
  ``occluded`` (in the exact ``:blocks`` set: hidden, or between pixel centres)
  and ``ambiguity`` (only the OR of bits claims them);
* exact set: blocks in ``:blocks`` the code does not claim (never, for an honest
  encoding), and visible blocks outside ``:blocks`` (a remark);
* shared codes: objects with one code, told apart by the id AOV when present.

A frame fails on foreign codes, code mismatches, foreign objects, misses or an
exact-set disagreement, and with ``strict`` on any ghost.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.pipeline.decode.attribute import Attribution
from semantics_cli.pipeline.decode.pairs import claimed_keys, exact_keys, member, pair_reduce
from semantics_cli.pipeline.semantics.model import (
    GHOST_AMBIGUITY,
    GHOST_NONE,
    GHOST_OCCLUDED,
    LIST_CAP,
    BlockPairs,
)
from semantics_cli.pipeline.semantics.raster import pixel_runs

#: Cryptomatte coverage is filtered: a renderer's pixel filter spreads an object's ID
#: up to its radius beyond the geometry (scenesem's Gaussian: 1.5 px; common production
#: filters up to 2 px). A Cryptomatte pixel in a block its object's code does not claim
#: is a *filter spill*, not a miss, when a claimed block of that object lies within this
#: many pixels (Chebyshev distance). Spills are counted in the notes.
CRYPTO_FILTER_REACH = 2


def filter_spill(grid: BlockGrid, object_of_pixel: np.ndarray, ckeys: np.ndarray, k: int,
                 reach: int = CRYPTO_FILTER_REACH) -> np.ndarray:
    """(h*w,) bool: attributed pixels outside their object's claimed blocks but within ``reach`` px of one.

    Parameters
    ----------
    grid : BlockGrid
    object_of_pixel : (h*w,) int
        Table index per pixel (< 0: none).
    ckeys : (m,) int64
        Sorted ``block * k + obj`` claimed keys.
    k : int
    reach : int
        Pixels.
    """
    flat = object_of_pixel.reshape(-1)
    spill = np.zeros(flat.size, dtype=bool)
    pix = np.flatnonzero(flat >= 0)
    if pix.size == 0 or ckeys.size == 0:
        return spill
    obj = flat[pix].astype(np.int64)
    own, _ = member(ckeys, grid.pixel_block_image.reshape(-1)[pix] * k + obj)
    cand, oc = pix[~own], obj[~own]
    y, x = np.divmod(cand, grid.width)
    near = np.zeros(cand.size, dtype=bool)
    for dy in range(-reach, reach + 1):  # loop over the (2 reach + 1)^2 offsets, not over pixels
        yy = np.clip(y + dy, 0, grid.height - 1)
        for dx in range(-reach, reach + 1):
            xx = np.clip(x + dx, 0, grid.width - 1)
            hit, _ = member(ckeys, grid.pixel_block(xx, yy) * k + oc)
            near |= hit
    spill[cand[near]] = True
    return spill


def block_runs(grid: BlockGrid, start: np.ndarray, length: np.ndarray, obj: np.ndarray):
    """Runs of one object along the rows cut where the block changes: (block, length, object) per piece.

    A run crosses a block edge only at the grid's column edges (blocks are the
    rectangles of the row and column edges), so each run splits into pieces at
    the edges it spans: the pieces :func:`pixel_runs` finds with the block image
    as ``cuts``, from the runs alone.
    """
    ys, xs = np.divmod(np.asarray(start, dtype=np.int64), grid.width)
    length = np.asarray(length, dtype=np.int64)
    inner = grid.col_edges[1:-1]  # first column of every block but the first of a row
    a = np.searchsorted(inner, xs, side="right")  # edges at or before the run's first pixel
    b = np.searchsorted(inner, xs + length - 1, side="right")  # ... before its last
    pieces = b - a + 1
    run = np.repeat(np.arange(xs.size), pieces)
    step = np.arange(run.size) - np.repeat(np.cumsum(pieces) - pieces, pieces)  # piece index within its run
    edge = a[run] + step  # the edge a piece starts at (its run's start for the first piece)
    x0 = np.where(step == 0, xs[run], inner[np.minimum(edge - 1, max(inner.size - 1, 0))] if inner.size else 0)
    last = step == pieces[run] - 1
    x1 = np.where(last, xs[run] + length[run], inner[np.minimum(edge, max(inner.size - 1, 0))] if inner.size else 0)
    row_block = (ys[run] * grid.rows) // grid.height
    col_block = (x0 * grid.cols) // grid.width
    return row_block * grid.cols + col_block, x1 - x0, np.asarray(obj)[run]


def build_pairs(
    grid: BlockGrid,
    att: Attribution,
    k: int,
    depth: np.ndarray | None,
    codes: np.ndarray | None,
    exact: list[np.ndarray] | None,
    paths: tuple,
    strict: bool,
) -> tuple[BlockPairs, np.ndarray]:
    """The (block, object) table and the block-level checks (filled into ``att.verification``).

    Parameters
    ----------
    grid : BlockGrid
    att : Attribution
    k : int
    depth : (h, w) float or None
    codes : (k, 3) uint64 or None
        None: nothing to verify against (stage-less).
    exact : list of k (m,) uint32 or None
    paths : tuple, length k
    strict : bool

    Returns
    -------
    pairs : semantics.model.BlockPairs
    block_pixels : (num_blocks,) int64
    """
    nb = grid.num_blocks
    pb = grid.pixel_block_image.reshape(-1)
    block_pixels = grid.block_pixel_counts
    obj = att.object_of_pixel
    if depth is None:  # counts only: over runs of one (block, object) along the rows, weighted by length
        if att.runs is not None:
            r_block, r_len, r_obj = block_runs(grid, *att.runs)
        else:
            r_start, r_len, r_obj = pixel_runs(obj, grid.width, cuts=pb)
            r_block = pb[r_start]
        vkeys, _, vsum, vzmin = pair_reduce(r_block, r_obj, k, nb, weights=r_len)
        vcount = np.rint(vsum).astype(np.int64) if vsum is not None else vsum
        object_pixels = int(r_len.sum())
    else:
        sel = np.flatnonzero(obj >= 0)
        zsel = depth.reshape(-1)[sel].astype(np.float64)
        zsel = np.where(np.isfinite(zsel), zsel, np.inf)
        vkeys, vcount, _, vzmin = pair_reduce(pb[sel], obj[sel], k, nb, mins=zsel)
        object_pixels = int(sel.size)
    ver = att.verification
    ver.object_pixels = object_pixels
    ver.background_pixels = int(np.count_nonzero(obj == -1))
    parts = [vkeys]
    ckeys = claimed = None
    if codes is not None:
        ckeys = claimed_keys(grid, codes)
        parts.append(ckeys)
    if att.crypto_keys is not None:
        parts.append(att.crypto_keys)
    keys = np.unique(np.concatenate(parts)) if len(parts) > 1 else vkeys
    blk, ob = keys // max(k, 1), keys % max(k, 1)
    is_vis, vpos = member(vkeys, keys)
    pixels = np.where(is_vis, vcount[vpos] if vkeys.size else 0, 0).astype(np.int64)
    zmin = np.where(is_vis, vzmin[vpos], np.nan) if vzmin is not None and vkeys.size else np.full(keys.size, np.nan)
    zmin = np.where(np.isfinite(zmin), zmin, np.nan)
    if att.crypto_keys is not None:
        has_c, cpos = member(att.crypto_keys, keys)
        csum = np.where(has_c, att.crypto_sums[cpos] if att.crypto_keys.size else 0.0, 0.0)
        coverage = csum / block_pixels[blk]
        visible = is_vis | (csum > 0)
    else:
        coverage = pixels / block_pixels[blk]
        visible = is_vis
    ghost = np.full(keys.size, GHOST_NONE, dtype=np.int8)
    if codes is not None:
        claimed, _ = member(ckeys, keys)
        ekeys = exact_keys(exact, k) if exact is not None else np.zeros(0, np.int64)
        in_exact, _ = member(ekeys, keys)
        g = claimed & ~visible
        ghost[g & in_exact] = GHOST_OCCLUDED
        ghost[g & ~in_exact] = GHOST_AMBIGUITY
        miss_vis, miss_pixels = is_vis, pixels
        if att.crypto_keys is not None:
            # filtered Cryptomatte IDs reach past the geometry: spills near a claimed block are no misses
            spill = filter_spill(grid, obj, ckeys, k)
            if spill.any():
                keep = np.flatnonzero((obj >= 0) & ~spill)
                k2, c2, _, _ = pair_reduce(pb[keep], obj[keep], k, nb)
                miss_vis, pos2 = member(k2, keys)
                miss_pixels = np.where(miss_vis, c2[pos2] if k2.size else 0, 0).astype(np.int64)
                ver.notes.append(
                    f"{int(spill.sum())} Cryptomatte pixels lie within {CRYPTO_FILTER_REACH} px of a block their "
                    "object claims (pixel-filter spill), not counted as misses"
                )
        _block_checks(ver, keys, blk, ob, miss_pixels, claimed, miss_vis, ghost, ekeys, ckeys, k, paths, strict)
    pairs = BlockPairs(blk, ob, pixels, coverage, zmin, claimed, ghost, visible)
    return pairs, block_pixels


def _block_checks(ver, keys, blk, ob, pixels, claimed, is_vis, ghost, ekeys, ckeys, k, paths, strict) -> None:
    """Misses, ghosts and exact-set disagreements of the pair table into ``ver``, then its verdict."""
    # misses: visible pairs the code does not claim
    missed = is_vis & ~claimed
    mp = np.bincount(ob[missed], weights=pixels[missed], minlength=k).astype(np.int64)
    mb = np.bincount(ob[missed], minlength=k)
    items = []
    for i in np.flatnonzero(mb)[: LIST_CAP].tolist():  # objects with misses (capped)
        bl = blk[missed & (ob == i)]
        items.append({"index": i, "path": paths[i], "pixels": int(mp[i]), "block_count": int(bl.size),
                      "blocks": bl[: LIST_CAP].tolist()})
    ver.misses = {"pixels": int(mp.sum()), "pairs": int(missed.sum()), "count": int(np.count_nonzero(mb)),
                  "items": items, "more": int(np.count_nonzero(mb)) - len(items)}
    # ghosts
    go = np.bincount(ob[ghost == GHOST_OCCLUDED], minlength=k)
    ga = np.bincount(ob[ghost == GHOST_AMBIGUITY], minlength=k)
    gobj = np.flatnonzero(go + ga)
    gitems = [{"index": i, "path": paths[i], "occluded": int(go[i]), "ambiguity": int(ga[i])}
              for i in gobj[: LIST_CAP].tolist()]  # capped
    ver.ghosts = {"occluded": int(go.sum()), "ambiguity": int(ga.sum()), "count": int(gobj.size),
                  "items": gitems, "more": int(gobj.size) - len(gitems)}
    # exact-set disagreements
    in_claim, _ = member(ckeys, ekeys)
    bad = ekeys[~in_claim]
    bobj = bad % max(k, 1)
    bcount = np.bincount(bobj, minlength=k)
    eitems = []
    for i in np.flatnonzero(bcount)[: LIST_CAP].tolist():  # capped
        bl = bad[bobj == i] // k
        eitems.append({"index": i, "path": paths[i], "block_count": int(bl.size), "blocks": bl[: LIST_CAP].tolist()})
    in_exact, _ = member(ekeys, keys[is_vis])
    ver.exact_set = {"not_claimed": int(bad.size), "visible_outside": int(np.count_nonzero(~in_exact)),
                     "count": int(np.count_nonzero(bcount)), "items": eitems,
                     "more": int(np.count_nonzero(bcount)) - len(eitems)}
    # the verdict
    fails = ver.failures
    if ver.foreign_codes["pixels"]:
        fails.append(f"{ver.foreign_codes['pixels']} pixels carry {ver.foreign_codes['count']} codes of no object "
                     "(a stale encoding or a tampered render)")
    if ver.code_mismatches["pixels"]:
        fails.append(f"{ver.code_mismatches['pixels']} pixels carry another object's code than their id AOV names")
    if ver.foreign_objects["pixels"]:
        fails.append(f"{ver.foreign_objects['pixels']} pixels show {ver.foreign_objects['count']} objects "
                     "the encoding does not know")
    if ver.misses["pixels"]:
        fails.append(f"{ver.misses['pixels']} pixels of {ver.misses['count']} objects lie in {ver.misses['pairs']} "
                     "blocks their codes do not claim (the scene changed after encoding?)")
    if ver.exact_set["not_claimed"]:
        fails.append(f"the encoding's :blocks list {ver.exact_set['not_claimed']} blocks its r, g, b do not claim "
                     "(a corrupt encoding)")
    if strict and ver.ghost_total:
        fails.append(f"{ver.ghost_total} ghost blocks ({ver.ghosts['occluded']} occluded, "
                     f"{ver.ghosts['ambiguity']} codec ambiguity) under --strict")
    if ver.exact_set["visible_outside"]:
        ver.notes.append(f"{ver.exact_set['visible_outside']} visible (block, object) pairs lie outside the "
                         "encoding's exact :blocks")
    ver.status = "failed" if fails else "verified"

