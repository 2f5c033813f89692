"""UsdGeom.Points read into triangles: a sphere of its width around every point.

Owns what a Points prim becomes. Every point is a sphere of diameter ``widths``
(``primvars:widths`` first; constant, or vertex/varying with one value per point;
missing or of the wrong size: width 1, Storm's fallback, with a warning),
tessellated like an implicit ``Sphere`` (the stage's
:class:`~semantics_cli.model.mesh.Tessellation` slices and stacks: a point costs
``2 * slices * (stacks - 1)`` triangles, 960 by default). Points come from
``ComputePointsAtTime`` (velocities and accelerations honoured) or from skinning.
A Points prim is one object (its id covers all its spheres); points of zero width
draw nothing.
"""

from __future__ import annotations

import numpy as np

from semantics_cli.model import mesh as meshlib
from semantics_cli.model.warning_lines import several
from semantics_cli.usd.curves import FALLBACK_WIDTH, points_array, primvar_values

__all__ = ["POINTS_ATTRS", "points_note", "read_points"]

#: attributes a Points prim's geometry is read from (whether it may vary)
POINTS_ATTRS = ("points", "widths", "primvars:widths", "velocities", "accelerations")


def points_note(kinds, names, tessellation: meshlib.Tessellation) -> list[str]:
    """The one line saying how the stage's Points are drawn (none without Points).

    Parameters
    ----------
    kinds, names : sequences of str
        Per source prim its gprim kind and the path shown for it.
    tessellation : semantics_cli.model.mesh.Tessellation
    """
    points = [n for k, n in zip(kinds, names, strict=True) if k == "Points"]  # loop over source prims
    if not points:
        return []
    per_point = 2 * tessellation.slices * (tessellation.stacks - 1)
    return [f"{several(points)}: Points are drawn as tessellated spheres of their widths ({per_point} triangles a "
            f"point: {tessellation.slices} slices x {tessellation.stacks} stacks, vertices on the sphere)"]


def read_points(prim, name: str, tc, tessellation: meshlib.Tessellation, points):
    """A Points prim at ``tc``: ``(vertices, triangles, normals)`` (local space) and a warning, or None.

    ``points``: its points at ``tc`` (``ComputePointsAtTime``, or skinned).

    Returns
    -------
    geometry : tuple of ((v, 3) float64, (t, 3) int64, (v, 3) float64) or None
    warning : str or None
    """
    centres = points_array(points)
    if centres is None or centres.shape[0] == 0:
        return None, f"{name}: Points without points: skipped"
    warning = None
    values, interp = primvar_values(prim, "widths", tc)
    n = centres.shape[0]
    if values is not None and interp == "constant" and values.size >= 1:
        widths = np.full(n, float(values.reshape(-1)[0]))
    elif values is not None and values.size == n:
        widths = values.reshape(-1)
    else:
        warning = (f"{name}: {'no widths' if values is None else f'{values.size} {interp} widths do not fit'}: "
                   f"width {FALLBACK_WIDTH:g} used (Storm's fallback)")
        widths = np.full(n, FALLBACK_WIDTH)
    keep = np.isfinite(centres).all(axis=1) & np.isfinite(widths) & (widths > 0.0)
    if not keep.any():
        return None, warning or f"{name}: no point with a finite, positive width: skipped"
    centres, radii = centres[keep], 0.5 * widths[keep]
    unit, tris = meshlib.tessellate_sphere(1.0, tessellation.slices, tessellation.stacks)
    normals = unit / np.linalg.norm(unit, axis=1, keepdims=True)
    vertices = (centres[:, None] + radii[:, None, None] * unit[None]).reshape(-1, 3)
    triangles = (tris[None] + (np.arange(centres.shape[0]) * unit.shape[0])[:, None, None]).reshape(-1, 3)
    return (vertices, triangles, np.tile(normals, (centres.shape[0], 1))), warning
