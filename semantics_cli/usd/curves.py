"""UsdGeom.BasisCurves read into triangles (a tessellation) plus the curves as authored.

Owns what a BasisCurves prim becomes; the maths (segments, bases, widths, tubes
and ribbons) is :mod:`semantics_cli.model.curves`. A curves prim is an object
like any gprim (its id, mask code and coverage come from its triangles); its
curves also go, in world space, into ``FrameScene.curves``
(:class:`~semantics_cli.model.scene.CurveSet`, one set per type, basis, wrap
and tube/ribbon kind) with its triangles marked in ``FrameScene.curve_tris``,
so an accelerator with native curve primitives can trace the curves instead.

* Points come from ``ComputePointsAtTime`` (``velocities`` and
  ``accelerations`` honoured), or from skinning (:mod:`semantics_cli.usd.skinning`).
* ``type``, ``basis`` and ``wrap`` as the specification defines them;
  ``pinned`` matters for bspline and catmullRom only. Curves whose vertex count
  the specification does not allow are skipped (one warning per prim), as is
  a prim whose counts do not add up to its points.
* ``widths`` (``primvars:widths`` first): constant, uniform, varying
  (faceVarying read as varying) or vertex; missing or of the wrong size: width
  1, Storm's fallback, with a warning. Curves with ``normals`` are oriented
  ribbons facing them (USD's rule), round tubes otherwise.
* In ``CurveSet`` the widths are per control point: vertex widths as authored,
  constant and uniform ones expanded, varying ones put on the control points
  (exact for linear and pinned curves, and for bezier, bspline and catmullRom
  wherever the widths vary linearly along the curve; the triangles use the
  varying widths exactly). World widths are object widths times the cube root
  of the transform's determinant (its mean scale).
* Tessellation accuracy: ``Tessellation.curve_tolerance`` (each side of the
  silhouette within that fraction of the local width of the true one; see
  :mod:`semantics_cli.model.curves`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import UsdGeom  # the package __init__ registered our plugin first

from semantics_cli.model import curves as curvelib
from semantics_cli.model.scene import CurveSet
from semantics_cli.model.warning_lines import several

__all__ = [
    "CURVES_ATTRS",
    "CurveGeometry",
    "LocalCurves",
    "curves_note",
    "merge_curve_sets",
    "place_curves",
    "points_array",
    "primvar_values",
    "read_basis_curves",
]

#: attributes a BasisCurves prim's geometry is read from (whether it may vary)
CURVES_ATTRS = (
    "points",
    "curveVertexCounts",
    "type",
    "basis",
    "wrap",
    "widths",
    "primvars:widths",
    "normals",
    "primvars:normals",
    "velocities",
    "accelerations",
)

_TYPES = ("linear", "cubic")
_WRAPS = ("nonperiodic", "periodic", "pinned")
FALLBACK_WIDTH = 1.0


@dataclass(frozen=True)
class LocalCurves:
    """The valid curves of one prim in its own space (per control point data)."""

    type: str
    basis: str
    wrap: str
    points: np.ndarray  # (n, 3)
    widths: np.ndarray  # (n,)
    counts: np.ndarray  # (c,)
    normals: np.ndarray | None = None  # (n, 3)


@dataclass(frozen=True)
class CurveGeometry:
    """A curves prim read: its triangles (local space) and its curves as authored."""

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    edge_mask: np.ndarray
    curves: LocalCurves


def curves_note(kinds, names, tolerance: float) -> list[str]:
    """The one line saying how the stage's BasisCurves are drawn (none without curves).

    Parameters
    ----------
    kinds, names : sequences of str
        Per source prim its gprim kind and the path shown for it.
    tolerance : float
        ``Tessellation.curve_tolerance``.
    """
    curves = [n for k, n in zip(kinds, names, strict=True) if k == "BasisCurves"]  # loop over source prims
    if not curves:
        return []
    return [f"{several(curves)}: BasisCurves are tessellated into tubes ({curvelib.tube_sides(tolerance)} "
            f"sides; two-sided ribbons where normals are authored), each side of the silhouette within "
            f"{100 * tolerance:g} % of the curve's width of the true one (sub-pixel for curves narrower than "
            f"{1 / tolerance:g} pixels), wherever triangles stand for them (tracing through embreex or numpy, "
            f"decode's unoccluded pixels, the motion AOV's carried points); the own Embree binding traces them "
            f"as native curves"]


def primvar_values(prim, name: str, tc) -> tuple[np.ndarray | None, str]:
    """``primvars:<name>`` (flattened) if authored, else the ``<name>`` attribute, and its interpolation."""
    primvar = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
    if primvar and primvar.HasAuthoredValue():
        values, interp = primvar.ComputeFlattened(tc), str(primvar.GetInterpolation())
    else:
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            return None, ""
        values = attr.Get(tc)
        interp = str(attr.GetMetadata("interpolation") or ("vertex" if name in ("widths", "normals") else ""))
    if values is None:
        return None, ""
    try:
        return np.asarray(values, dtype=np.float64), interp
    except (TypeError, ValueError):
        return None, ""


def points_array(values) -> np.ndarray | None:
    """Vt points -> (n, 3) float64, or None when they are not 3-vectors."""
    if values is None:
        return None
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return arr if arr.ndim == 2 and arr.shape[1] == 3 else None


def _per_curve(values, interp, counts, nvar, valid, name, what):
    """The values of the valid curves, as ``(interpolation, array)`` or None when the size does not fit."""
    n = values.shape[0]
    if interp == "constant" and n >= 1:
        return "constant", values[:1]
    if interp == "uniform" and n == counts.size:
        return "uniform", values[valid]
    if interp in ("varying", "faceVarying") and n == int(nvar.sum()):
        keep = np.repeat(valid, nvar)
        return "varying", values[keep]
    if interp in ("vertex", "varying") and n == int(counts.sum()):
        return "vertex", values[np.repeat(valid, counts)]  # varying linear curves: one value per vertex
    return None


def read_basis_curves(prim, name: str, tc, tolerance: float, points, deformed=None
                      ) -> tuple[CurveGeometry | None, str | None]:
    """A BasisCurves prim at ``tc``: ``(geometry, warning)``; geometry None when the prim is skipped.

    Parameters
    ----------
    prim : Usd.Prim
    name : str
        The path shown in warnings.
    tc : Usd.TimeCode
    tolerance : float
        Tessellation error as a fraction of the width.
    points : Vt array or (n, 3) array or None
        Its points at ``tc`` (``ComputePointsAtTime``, or skinned).
    deformed : semantics_cli.usd.skinning.Deformed, optional
        Skinning: its normals replace the authored ones when it has any.
    """
    curves = UsdGeom.BasisCurves(prim)
    points = points_array(points)
    counts = curves.GetCurveVertexCountsAttr().Get(tc)
    if points is None or counts is None or len(points) == 0 or len(counts) == 0:
        return None, f"{name}: BasisCurves without points or curveVertexCounts: skipped"
    counts = np.asarray(counts, dtype=np.int64).reshape(-1)
    curve_type = str(curves.GetTypeAttr().Get(tc))
    basis = str(curves.GetBasisAttr().Get(tc))
    wrap = str(curves.GetWrapAttr().Get(tc))
    if curve_type not in _TYPES or wrap not in _WRAPS or (curve_type == "cubic" and basis not in curvelib.BASIS):
        return None, f"{name}: BasisCurves type {curve_type!r}, basis {basis!r}, wrap {wrap!r} not supported: skipped"
    if curve_type == "linear":
        basis = ""
    if (counts < 0).any() or int(counts.sum()) != points.shape[0]:
        return None, f"{name}: curveVertexCounts add up to {int(counts.sum())}, not its {points.shape[0]} points: skipped"
    if not np.isfinite(points).all():
        return None, f"{name}: non-finite curve points: skipped"
    valid = curvelib.valid_curves(counts, curve_type, basis, wrap)
    warnings = []
    if not valid.all():
        warnings.append(f"{name}: {int((~valid).sum())} of {counts.size} curves have a vertex count {curve_type} "
                        f"{basis} {wrap} curves cannot have: skipped")
    if not valid.any():
        return None, "; ".join(warnings)
    nseg = np.maximum(curvelib.segment_counts(counts, curve_type, basis, wrap), 0)
    nvar = nseg if wrap == "periodic" else nseg + 1
    widths = None
    values, interp = primvar_values(prim, "widths", tc)
    if values is not None:
        widths = _per_curve(values.reshape(-1), interp, counts, nvar, valid, name, "widths")
    if widths is None:
        warnings.append(f"{name}: {'no widths' if values is None else f'{values.size} {interp} widths do not fit'}: "
                        f"width {FALLBACK_WIDTH:g} used (Storm's fallback)")
        widths = ("constant", np.array([FALLBACK_WIDTH]))
    normals = None
    if deformed is not None and deformed.normals is not None:
        values, interp = deformed.normals, deformed.normals_interpolation
    else:
        values, interp = primvar_values(prim, "normals", tc)
    if values is not None and values.ndim == 2 and values.shape[1] == 3:
        normals = _per_curve(values, interp, counts, nvar, valid, name, "normals")
        if normals is None:
            warnings.append(f"{name}: {values.shape[0]} {interp} normals do not fit: drawn as round tubes")
    keep_points = np.repeat(valid, counts)
    points, counts = points[keep_points], counts[valid]
    topology = curvelib.CurveTopology.build(counts, curve_type, basis, wrap)
    tess = curvelib.tessellate(topology, points, widths, tolerance, normals)
    local = LocalCurves(curve_type, basis, wrap, points, _control_values(topology, widths, basis, wrap)[:, 0],
                        counts, None if normals is None else _control_values(topology, normals, basis, wrap))
    geometry = CurveGeometry(tess.vertices, tess.triangles, tess.normals, tess.edge_mask, local)
    return geometry, "; ".join(warnings) or None


def _control_values(topology: curvelib.CurveTopology, data, basis: str, wrap: str) -> np.ndarray:
    """Per control point values of ``(interpolation, values)`` data (see the module docstring for varying)."""
    interp, values = data
    values = np.asarray(values, dtype=np.float64)
    values = values.reshape(values.shape[0], -1)
    counts = topology.counts
    curve_of = np.repeat(np.arange(counts.size), counts)
    if interp == "vertex":
        return values
    if interp == "constant":
        return np.repeat(values[:1], int(counts.sum()), axis=0)
    if interp == "uniform":
        return values[curve_of]
    # varying: a curve's values sit at its segment ends
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    local = np.arange(int(counts.sum())) - first[curve_of]
    nseg = curvelib.segment_counts(counts, topology.curve_type, basis, wrap)
    nvar = nseg if wrap == "periodic" else nseg + 1
    var_first = np.concatenate([[0], np.cumsum(nvar)[:-1]])
    if topology.curve_type == "linear" or topology.expand_phantom.any():
        pos = local.astype(np.float64)  # one varying value per control point
    elif basis == "bezier":
        pos = local / 3.0  # segment ends are every third point, inner points in between
    else:
        pos = (local - 1).astype(np.float64)  # segment k starts near control point k + 1
    if wrap == "periodic":
        pos = pos % nvar[curve_of]
        lo = np.floor(pos).astype(np.int64)
        hi = (lo + 1) % nvar[curve_of]
    else:
        pos = np.clip(pos, 0.0, nvar[curve_of] - 1.0)
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(lo + 1, nvar[curve_of] - 1)
    frac = (pos - lo)[:, None]
    return values[var_first[curve_of] + lo] * (1.0 - frac) + values[var_first[curve_of] + hi] * frac


def place_curves(local: LocalCurves, mats: np.ndarray, objects: np.ndarray) -> list[CurveSet]:
    """World-space curve sets of the copies of one prim's curves.

    Parameters
    ----------
    local : LocalCurves
    mats : (r, 4, 4) float64
        Column-vector local-to-world transforms of the present copies.
    objects : (r,) int
        Object index of each copy.
    """
    r = mats.shape[0]
    if r == 0:
        return []
    lin = mats[:, :3, :3]
    points = local.points @ lin.transpose(0, 2, 1) + mats[:, None, :3, 3]
    scale = np.cbrt(np.abs(np.linalg.det(lin)))
    widths = local.widths[None] * scale[:, None]
    normals = None
    if local.normals is not None:
        normals = local.normals @ np.linalg.inv(lin)
        normals /= np.maximum(np.linalg.norm(normals, axis=2, keepdims=True), 1e-300)
        normals = normals.reshape(-1, 3)
    curve_object = np.repeat(np.asarray(objects, dtype=np.int32), local.counts.size)
    return [CurveSet(local.type, local.basis, local.wrap, points.reshape(-1, 3), widths.reshape(-1),
                     np.tile(local.counts, r), curve_object, normals)]


def merge_curve_sets(sets: list[CurveSet]) -> tuple[CurveSet, ...]:
    """One :class:`CurveSet` per (type, basis, wrap, tube or ribbon), in first-seen order."""
    groups: dict[tuple, list[CurveSet]] = {}
    for s in sets:  # a frame's curve sets (one per curves prim copy group)
        groups.setdefault((s.type, s.basis, s.wrap, s.normals is None), []).append(s)
    out = []
    for (curve_type, basis, wrap, tubes), parts in groups.items():  # a few kinds
        out.append(CurveSet(
            curve_type, basis, wrap,
            np.concatenate([p.points for p in parts]),
            np.concatenate([p.widths for p in parts]),
            np.concatenate([p.vertex_counts for p in parts]).astype(np.int64),
            np.concatenate([p.curve_object for p in parts]).astype(np.int32),
            None if tubes else np.concatenate([p.normals for p in parts]),
        ))
    return tuple(out)
