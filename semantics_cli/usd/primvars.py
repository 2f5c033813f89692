"""A gprim's primvars per triangle corner, and its materialBind GeomSubsets per triangle.

Owns the primvar half of what :mod:`semantics_cli.usd.geometry` reads for a
source prim: :func:`read_primvars` turns each named primvar into a value
table and one row index per triangle corner (the
:class:`~semantics_cli.model.textures.Primvar` layout), whatever its
interpolation and whether it is indexed; :func:`place_primvars` gives the
copies of a source (instances) the same table; :func:`material_subsets` says
which ``materialBind`` face subset holds each triangle.

Interpolation (the mesh's fan triangulation keeps each corner's face-vertex):

* ``constant``: one value for every corner (a primvar inherited from an
  ancestor counts only when it is constant, as USD says);
* ``uniform``: the value of the corner's face;
* ``vertex`` / ``varying``: the value of the corner's point;
* ``faceVarying``: the value of the corner's face-vertex.

Indexed primvars keep their value table and index it (``GetIndices``). A
primvar whose array is shorter than its interpolation needs, or whose
indices point outside it, or with ``elementSize`` > 1, or of a type that is
not 1 to 4 floats, is skipped with a warning naming the prim.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import UsdGeom  # the package __init__ registered our plugin first

__all__ = ["Topology", "material_subsets", "place_primvars", "read_primvars"]


@dataclass(frozen=True)
class Topology:
    """What per-corner primvars need of a triangulated mesh.

    Attributes
    ----------
    counts : (f,) int64
        Authored faceVertexCounts.
    indices : (c,) int64
        Authored faceVertexIndices (point of each face-vertex).
    corner_tris : (t, 3) int64
        Face-vertex of each triangle corner (after the triangulation and any leftHanded flip).
    face_of_tri : (t,) int64
        Authored face of each triangle.
    points : int
        Number of points.
    """

    counts: np.ndarray
    indices: np.ndarray
    corner_tris: np.ndarray
    face_of_tri: np.ndarray
    points: int


def _elements(interp: str, topology: Topology | None, t_fallback: int) -> tuple[np.ndarray, int] | None:
    """(element index of each corner (t, 3), elements the interpolation needs) or None when it does not apply."""
    if interp == UsdGeom.Tokens.constant:
        t = topology.corner_tris.shape[0] if topology is not None else t_fallback
        return np.zeros((t, 3), dtype=np.int64), 1
    if topology is None:
        return None
    if interp == UsdGeom.Tokens.uniform:
        return np.repeat(topology.face_of_tri[:, None], 3, axis=1), int(topology.counts.size)
    if interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        return topology.indices[topology.corner_tris], int(topology.points)
    if interp == UsdGeom.Tokens.faceVarying:
        return topology.corner_tris, int(topology.indices.size)
    return None


def read_primvars(prim, names, tc, topology: Topology | None, shown: str, triangles: int = 0):
    """The primvars ``names`` of ``prim`` at time code ``tc``, per triangle corner.

    Parameters
    ----------
    prim : Usd.Prim
    names : sequence of str
        Primvar names without the ``primvars:`` prefix; those the prim does not author are left out.
    tc : Usd.TimeCode
    topology : Topology or None
        The mesh's; None for an implicit gprim (constant primvars only).
    shown : str
        The path named in warnings.
    triangles : int
        Triangle count when ``topology`` is None.

    Returns
    -------
    primvars : dict of str to (values (m, d) float32, corners (t, 3) int32)
    warnings : list of str
    """
    api = UsdGeom.PrimvarsAPI(prim)
    out: dict = {}
    warnings: list[str] = []
    for name in names:  # loop over the primvars the materials read (a handful)
        pv = api.GetPrimvar(name)
        inherited = False
        if not (pv and pv.HasValue()):
            pv = api.FindPrimvarWithInheritance(name)
            inherited = True
            if not (pv and pv.HasValue()):
                continue
        interp = pv.GetInterpolation()
        if inherited and interp != UsdGeom.Tokens.constant:
            continue
        if pv.GetElementSize() > 1:
            warnings.append(f"{shown}: primvars:{name} has elementSize {pv.GetElementSize()}: not read")
            continue
        raw = pv.Get(tc)
        if raw is None:
            continue
        try:
            values = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            warnings.append(f"{shown}: primvars:{name} is not numeric: not read")
            continue
        if values.ndim == 0:
            values = values.reshape(1, 1)
        elif values.ndim == 1:
            values = values[:, None]
        if values.ndim != 2 or not 1 <= values.shape[1] <= 4 or values.shape[0] == 0:
            if values.size:
                warnings.append(f"{shown}: primvars:{name} of shape {values.shape} is not 1 to 4 floats: not read")
            continue
        got = _elements(interp, topology, triangles)
        if got is None:
            warnings.append(f"{shown}: primvars:{name} with {interp} interpolation: not read")
            continue
        element, needed = got
        index = pv.GetIndices(tc) if pv.IsIndexed() else None
        if index is not None and len(index):
            index = np.asarray(index, dtype=np.int64)
            if index.shape[0] < needed or index.min() < 0 or index.max() >= values.shape[0]:
                warnings.append(f"{shown}: primvars:{name} ({interp}) has {index.shape[0]} indices into "
                                f"{values.shape[0]} values, {needed} needed: not read")
                continue
            rows = index[element]
        else:
            if values.shape[0] < needed:
                warnings.append(f"{shown}: primvars:{name} has {values.shape[0]} {interp} values, {needed} needed: "
                                "not read")
                continue
            rows = element
        out[name] = (values.astype(np.float32), rows.astype(np.int32))
    return out, warnings


def place_primvars(primvars: dict, copies: int, flip: np.ndarray | None) -> dict:
    """The primvars of ``copies`` placed copies of one source: the same values, corner rows per copy.

    ``flip`` (copies,) bool marks copies whose triangles were flipped (negative determinant): their corners
    are flipped the same way ((0, 2, 1)).
    """
    out = {}
    for name, (values, corners) in primvars.items():  # loop over primvars
        rows = np.broadcast_to(corners, (copies, *corners.shape)).copy()
        if flip is not None and flip.any():
            rows[flip] = rows[flip][:, :, [0, 2, 1]]
        out[name] = (values, rows.reshape(-1, 3))
    return out


def material_subsets(prim, faces: int, face_of_tri: np.ndarray, tc) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """Per triangle, the index of the ``materialBind`` face GeomSubset that holds it (-1: none), and their names.

    (None, ()) when the gprim has no such subset.
    """
    subsets = UsdGeom.Subset.GetGeomSubsets(UsdGeom.Imageable(prim), UsdGeom.Tokens.face, "materialBind")
    if not subsets:
        return None, ()
    lut = np.full(faces, -1, dtype=np.int32)
    names = []
    for i, subset in enumerate(subsets):  # loop over the gprim's subsets (a handful)
        idx = subset.GetIndicesAttr().Get(tc)
        names.append(subset.GetPrim().GetName())
        if idx is None:
            continue
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        idx = idx[(idx >= 0) & (idx < faces)]
        lut[idx] = i
    return lut[face_of_tri], tuple(names)
