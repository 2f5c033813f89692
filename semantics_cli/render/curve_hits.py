"""The surface interaction at hits on native curves (``HitBatch.p`` set): the curve's own point and normal.

The accelerator with native curves (:mod:`semantics_cli.render.embree.accelerator`)
answers a curve hit like a triangle hit of the curve's tessellation (its
``prim``, ``u``, ``v`` are the tessellation triangle under the hit, so the
object, the material, primvar and texture lookups and the motion AOV read the
same tables as for any triangle), and adds what only the curve knows: the hit
point from the ray, ``HitBatch.p``, and Embree's unit geometric normal in
``HitBatch.ng`` (the round tube's surface normal, or the ribbon's). Once the
interactions of a batch are made (numpy or the compiled kernels, instanced
copies placed), :func:`curves_to_world` overwrites the curve columns in place:

* ``p`` - the ray's point (float32 ``o + t d``, like the triangles' interpolated point);
* ``ng`` and ``ns`` - Embree's normal, flipped to the side the ray came from
  (no smoothing: the tube's normal is already smooth; a ribbon's is its authored orientation);
* ``front`` - the ray met the side the normal points to;
* ``offset`` and ``object`` - the tessellation row's (scale-aware, as for triangles).

Texture coordinates and primvars are read at the tessellation's point under
the hit (the barycentrics the accelerator found), which is within the
tessellation's tolerance of the curve.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.render import vec
from semantics_cli.render.rays import HitBatch
from semantics_cli.render.surface import Interaction

_F32 = np.float32


def curve_columns(hits: HitBatch, order: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """(columns of the interactions, their hit points (3, m)) of the curve hits, or None.

    ``order``: the interactions are of the hits ``order`` of ``hits`` (a compaction), else of every hit.
    """
    if hits.p is None:
        return None
    p = hits.p if order is None else np.take(hits.p, order, axis=1)
    cols = np.flatnonzero(~np.isnan(p[0]))
    if cols.size == 0:
        return None
    return cols, p[:, cols]


def curves_to_world(si: Interaction, hits: HitBatch, order: np.ndarray | None, directions: np.ndarray) -> None:
    """Make the interactions ``si`` of the curve hits among ``hits`` the curves' own, in place.

    Parameters
    ----------
    si : Interaction
        Of the hits ``order`` of ``hits`` (every hit when ``order`` is None), as the triangles' code made them.
    hits : HitBatch
        The accelerator's hits (``p`` None: nothing to do).
    order : (m,) int64 or None
        Which hits ``si``'s columns are.
    directions : (3, n) float32
        The rays' directions, indexed like ``hits``.
    """
    got = curve_columns(hits, order)
    if got is None:
        return
    cols, p = got
    rows = cols if order is None else np.asarray(order)[cols]
    ng = np.take(hits.ng, rows, axis=1)
    d = np.take(directions, rows, axis=1)
    front = vec.dot(d, ng) < 0
    ng_ff = (ng * np.where(front, _F32(1.0), _F32(-1.0))).astype(_F32)
    si.p[:, cols] = p
    si.ng[:, cols] = ng_ff
    if si.ns is not si.ng:
        si.ns[:, cols] = ng_ff
    si.front[cols] = front
