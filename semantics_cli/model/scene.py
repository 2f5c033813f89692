"""Backend-free scene model: the numpy view of one USD time code.

Nothing here imports pxr (nor anything of the project). ``semantics_cli.usd``
fills these dataclasses (:class:`~semantics_cli.usd.stage.StageScene`); the
codec, the coverage methods, the renderer and the decoder read them.

Conventions
-----------
* Matrices are 4x4 float64 acting on **column** vectors: ``p_world = world_from_cam @ p_cam``.
  (USD's row-vector matrices are transposed once, in ``usd/geometry.py``'s ``gf_to_np``.)
* Camera space is USD's: the camera looks down -Z, +Y is up, +X right.
* Pixel space: x to the right, y **down** from the top-left corner of the image.
  Pixel (x, y) covers the square [x, x+1) x [y, y+1); its centre is (x+0.5, y+0.5).
* Apertures, offsets and focal length are in USD camera units (tenths of a scene
  unit, ``Gf.Camera.APERTURE_UNIT``); only ratios matter for perspective cameras,
  orthographic windows are ``aperture * 0.1`` scene units wide.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from semantics_cli.model.environment import EnvironmentImage
from semantics_cli.model.textures import Connection, ImageSource, Primvar


# ---------------------------------------------------------------------- shading
@dataclass(frozen=True)
class Material:
    """The UsdPreviewSurface inputs the renderer uses: constants, and the inputs driven per hit.

    The constant fields hold each input's value where it is not connected
    (and, for a connected input, the value a constant-only consumer sees: the
    node's fallback). ``connections`` lists the inputs evaluated per hit
    (textures, primvar readers; :mod:`semantics_cli.model.textures`).
    ``opacity_threshold > 0`` makes opacity a cut-out: the surface exists
    where opacity >= the threshold and is opaque there. A connected opacity
    without a threshold is coverage (alpha blending): the surface is there
    with that probability.
    """

    path: str = ""
    diffuse_color: tuple[float, float, float] = (0.18, 0.18, 0.18)
    emissive_color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    specular_color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    use_specular_workflow: bool = False
    roughness: float = 0.5
    metallic: float = 0.0
    opacity: float = 1.0
    ior: float = 1.5
    clearcoat: float = 0.0
    opacity_threshold: float = 0.0
    clearcoat_roughness: float = 0.01
    connections: tuple[Connection, ...] = ()

    def connected(self, name: str) -> bool:
        """Whether the Material field ``name`` is evaluated per hit."""
        return any(c.input == name for c in self.connections)

    @property
    def is_dielectric(self) -> bool:
        """Transparent materials (a constant opacity < 1, no cut-out threshold) are treated as smooth glass."""
        return self.opacity < 1.0 and self.opacity_threshold <= 0.0 and not self.connected("opacity")

    @property
    def presence(self) -> str:
        """How opacity decides where the surface is: ``""`` (everywhere), ``"cutout"`` or ``"blend"``."""
        if self.opacity_threshold > 0.0:
            return "cutout" if (self.connected("opacity") or self.opacity < self.opacity_threshold) else ""
        return "blend" if self.connected("opacity") else ""


@dataclass(frozen=True)
class Light:
    """A UsdLux light at one time code, reduced to what the integrator needs.

    ``radiance`` is intensity * 2**exposure * color (* temperature tint), before
    ``normalize`` is applied (the integrator divides by the area when set).
    """

    path: str
    kind: str  # "distant", "sphere", "rect", "disk" or "dome"
    world_from_light: np.ndarray  # (4, 4) float64
    radiance: tuple[float, float, float]
    normalize: bool = False
    angle: float = 0.53  # distant: degrees
    radius: float = 0.5  # sphere, disk
    width: float = 1.0  # rect
    height: float = 1.0  # rect
    treat_as_point: bool = False
    #: dome: the latitude-longitude texture (``inputs:texture:file``), multiplied by ``radiance``; its
    #: orientation is ``world_from_light`` (the pole offset of a ``DomeLight_1`` included)
    texture: EnvironmentImage | None = None


# ------------------------------------------------------------------- curves
@dataclass(frozen=True)
class CurveSet:
    """UsdGeom.BasisCurves of one frame in world space, as USD describes them (one set per type/basis/wrap).

    Readers also put a triangle tessellation of every curve into the frame's
    triangle soup (so every consumer of triangles sees them), marked by
    ``FrameScene.curve_tris``; an accelerator with native curve primitives may
    drop those triangles and trace the sets instead.

    Attributes
    ----------
    type : str
        ``"linear"`` or ``"cubic"``.
    basis : str
        ``"bezier"``, ``"bspline"`` or ``"catmullRom"`` for cubic curves; ``""`` for linear ones.
    wrap : str
        ``"nonperiodic"``, ``"periodic"`` or ``"pinned"``.
    points : (n, 3) float64
        World-space control points of every curve, concatenated.
    widths : (n,) float64
        World-space width (diameter) at each control point (constant and uniform widths expanded).
    vertex_counts : (c,) int64
        Control points per curve.
    curve_object : (c,) int32
        Object index of each curve.
    normals : (n, 3) float64 or None
        Ribbon orientation per control point (USD: curves with normals are oriented ribbons); None for
        round tubes.
    """

    type: str
    basis: str
    wrap: str
    points: np.ndarray
    widths: np.ndarray
    vertex_counts: np.ndarray
    curve_object: np.ndarray
    normals: np.ndarray | None = None


# ------------------------------------------------------------------ instances
@dataclass(frozen=True)
class InstancedMesh:
    """One prototype mesh in its own (local) space, drawn by many objects: the instanced representation.

    Every copy is an object of the frame (``copy_object``) whose world transform
    is ``FrameScene.world_from_object[copy_object]``; the copies' triangles are
    not in the frame's triangle soup. :func:`flatten_instances` puts them there
    (the reference every consumer that needs world triangles may use), in the
    order a reader that never instanced would have produced, at the recorded
    positions of the soup.

    Attributes
    ----------
    vertices : (v, 3) float64
        Local-space vertices (only those the triangles use).
    triangles : (t, 3) int64
        Counter-clockwise in local space.
    normals : (v, 3) float64
        Local unit shading normals.
    copy_object : (c,) int32
        Object index of each copy (present copies only).
    edge_mask : (t, 3) bool or None
        Authored polygon edges of each triangle (None: every triangle edge).
    vertex_position, triangle_position, edge_position : int
        Where the flattened copies go in the soup's vertices, triangles and edges (before the element at
        that index of the soup without instances).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    copy_object: np.ndarray
    edge_mask: np.ndarray | None = None
    vertex_position: int = 0
    triangle_position: int = 0
    edge_position: int = 0

    @property
    def num_copies(self) -> int:
        return int(self.copy_object.shape[0])

    @property
    def num_triangles(self) -> int:
        """Triangles of all copies (what flattening would add)."""
        return int(self.triangles.shape[0]) * self.num_copies


# -------------------------------------------------------------------- the frame
@dataclass
class FrameScene:
    """World-space triangles of every renderable object at one time code.

    The object table (``paths``) is the same for every frame of one stage so an
    object's index is stable; objects absent at this time (invisible, zero
    instances) simply own no triangles and have ``present[k] == False``.

    Attributes
    ----------
    time : float
        The USD time code.
    paths : tuple of str
        Object paths. A plain prim's path, an instance proxy's path, or for a
        PointInstancer instance ``<instancer>/instance_<id>/<relative proto path>``.
    anchors : tuple of str
        Per object, the editable prim its encoding is authored on (itself for a
        plain prim; the instance prim or the PointInstancer otherwise).
    vertices : (v, 3) float64
        World-space vertex positions.
    triangles : (t, 3) int64
        Vertex indices, counter-clockwise seen from the front (right-handed).
    tri_object : (t,) int32
        Object index of each triangle.
    normals : (v, 3) float64 or None
        World-space unit shading normals per vertex (authored normals where
        present, else face normals splatted), or None.
    world_from_object : (k, 4, 4) float64
        Each object's local-to-world transform.
    bounds : (k, 2, 3) float64
        World-space axis-aligned bounds of each object's triangles (NaN if none).
    present : (k,) bool
        Object has at least one triangle at this time.
    material_index : (k,) int32
        Index into ``materials`` (-1: default material).
    materials : tuple of Material
    labels : tuple of tuple of str
        UsdSemantics labels per object, every taxonomy (empty when unlabelled).
    taxonomies : tuple of tuple of (str, tuple of str)
        Per object, ``(taxonomy, labels nearest first)`` pairs in taxonomy order
        (the prim's own labels, then its ancestors'); empty when unlabelled.
    lights : tuple of Light
    dynamic : (k,) bool
        The object's geometry or transform varies over time.
    edges : (e, 2) int64 or None
        The authored polygon edges (vertex index pairs, before triangulation), as
        Maya's edge iterator sees them; None means "use the triangle edges".
    edge_object : (e,) int32 or None
        Object index of each edge.
    curves : tuple of CurveSet
        The frame's BasisCurves as authored (their tessellation is in the triangle soup too).
    curve_tris : (t,) bool or None
        Triangles that tessellate a curve of ``curves`` (None: none do).
    primvars : dict of str to Primvar
        The primvars the materials read (texture coordinates, displayColor, ...), per triangle
        corner, stored per source prim (see :class:`~semantics_cli.model.textures.Primvar`).
    tri_material : (t,) int32 or None
        Per-triangle index into ``materials`` (-1: default) where a mesh binds materials to
        GeomSubsets; None: every triangle takes its object's ``material_index``.
    images : ImageSource or None
        Reads the images the materials' textures name (None: the frame has no textures).
    subdivision_levels : dict of str to int
        The level every subdivision mesh was refined to in this frame (0: its
        control cage), keyed by the mesh's name (its first object's path). Pass
        it as ``StageScene.frame(t, levels=...)`` to read another time with the
        same refined topology (same triangles, in the same order).
    instances : tuple of InstancedMesh
        Objects drawn as copies of a local-space prototype (their triangles are not in the soup;
        :func:`flatten_instances` puts them there). Empty for a frame read without instancing.
        A prototype has no primvars and no GeomSubset materials (readers flatten such sources): its
        triangles take their copy's ``material_index``.
    """

    time: float
    paths: tuple[str, ...]
    anchors: tuple[str, ...]
    vertices: np.ndarray
    triangles: np.ndarray
    tri_object: np.ndarray
    world_from_object: np.ndarray
    bounds: np.ndarray
    present: np.ndarray
    material_index: np.ndarray
    normals: np.ndarray | None = None
    materials: tuple[Material, ...] = ()
    labels: tuple[tuple[str, ...], ...] = ()
    lights: tuple[Light, ...] = ()
    taxonomies: tuple[tuple[tuple[str, tuple[str, ...]], ...], ...] = ()
    dynamic: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)
    edges: np.ndarray | None = None
    edge_object: np.ndarray | None = None
    curves: tuple[CurveSet, ...] = ()
    curve_tris: np.ndarray | None = None
    primvars: dict[str, Primvar] = field(default_factory=dict)
    tri_material: np.ndarray | None = None
    images: ImageSource | None = None
    subdivision_levels: dict[str, int] = field(default_factory=dict)
    instances: tuple[InstancedMesh, ...] = ()

    @property
    def num_objects(self) -> int:
        return len(self.paths)

    @property
    def num_instanced_triangles(self) -> int:
        """Triangles the instanced copies hold (not in the soup)."""
        return sum(m.num_triangles for m in self.instances)  # loop over prototypes


def restrict_frame(frame: FrameScene, keep: np.ndarray) -> FrameScene:
    """A view of ``frame`` holding only the objects where ``keep`` is True.

    The object table (and so every object index) is unchanged; dropped objects
    own no triangles and are marked not present.
    """
    keep = np.asarray(keep, dtype=bool)
    tri_keep = keep[frame.tri_object]
    edge_keep = None if frame.edge_object is None else keep[frame.edge_object]
    edges = None if frame.edges is None else frame.edges[edge_keep]
    edge_object = None if frame.edge_object is None else frame.edge_object[edge_keep]
    curve_tris = None if frame.curve_tris is None else frame.curve_tris[tri_keep]
    curves = tuple(_restrict_curves(c, keep) for c in frame.curves)
    instances = _restrict_instances(frame.instances, keep, tri_keep, edge_keep)
    primvars = {name: replace(pv, corners=pv.corners[tri_keep]) for name, pv in frame.primvars.items()}
    tri_material = None if frame.tri_material is None else frame.tri_material[tri_keep]
    return replace(frame, triangles=frame.triangles[tri_keep], tri_object=frame.tri_object[tri_keep],
                   present=frame.present & keep, edges=edges, edge_object=edge_object, warnings=[],
                   curves=tuple(c for c in curves if c.vertex_counts.size), curve_tris=curve_tris,
                   primvars=primvars, tri_material=tri_material, instances=instances)


def _restrict_instances(instances, keep, tri_keep, edge_keep) -> tuple[InstancedMesh, ...]:
    """The copies whose objects ``keep`` holds, their soup positions moved past the dropped triangles and edges."""
    if not instances:
        return ()
    kept_tris = np.concatenate([[0], np.cumsum(tri_keep)])
    kept_edges = np.concatenate([[0], np.cumsum(edge_keep)]) if edge_keep is not None else None
    out = []
    for mesh in instances:  # loop over prototypes
        copies = mesh.copy_object[keep[mesh.copy_object]]
        if copies.size:
            out.append(replace(mesh, copy_object=copies, triangle_position=int(kept_tris[mesh.triangle_position]),
                               edge_position=int(kept_edges[mesh.edge_position]) if kept_edges is not None else 0))
    return tuple(out)


def flatten_instances(frame: FrameScene) -> FrameScene:
    """``frame`` with every instanced copy's world-space triangles in the soup: the reference representation.

    The copies are placed by the same arithmetic a reader flattening them
    would use (:func:`semantics_cli.model.instances.place`), at the positions
    the mesh recorded, so the arrays are those of a frame read without
    instancing, element for element. The same frame object when it has no instances.
    """
    if not frame.instances:
        return frame
    from semantics_cli.model.instances import linear_parts, place

    verts, normals = np.asarray(frame.vertices, dtype=np.float64), frame.normals
    tris = np.asarray(frame.triangles, dtype=np.int64).reshape(-1, 3)
    has_edges = frame.edges is not None and frame.edge_object is not None
    inserted_at = np.array([m.vertex_position for m in frame.instances], dtype=np.int64)
    sizes = []
    blocks = []
    for mesh in frame.instances:  # loop over prototypes
        mats = np.asarray(frame.world_from_object, dtype=np.float64)[mesh.copy_object]
        _, lin, det = linear_parts(mats)
        placed = place(mesh.vertices, mesh.normals, mesh.triangles, mesh.edge_mask, lin, mats[:, :3, 3], det)
        blocks.append(placed)
        sizes.append(placed.vertices.shape[0])
    sizes = np.asarray(sizes, dtype=np.int64)
    before = np.concatenate([[0], np.cumsum(sizes)])

    def shifted(index: np.ndarray) -> np.ndarray:  # soup vertex index -> index in the flattened vertices
        return index + before[np.searchsorted(inserted_at, index, side="right")]

    parts: dict[str, list] = {"v": [], "n": [], "t": [], "o": [], "c": [], "e": [], "eo": [], "m": []}
    pv_parts: dict[str, list] = {name: [] for name in frame.primvars}
    at = {"v": 0, "t": 0, "e": 0}
    for mesh, placed, start in zip(frame.instances, blocks, before[:-1], strict=True):  # loop over prototypes
        vpos, tpos, epos = mesh.vertex_position, mesh.triangle_position, mesh.edge_position
        parts["v"] += [verts[at["v"]:vpos], placed.vertices]
        if normals is not None:
            parts["n"] += [normals[at["v"]:vpos], placed.normals]
        new_start = vpos + start
        block_tris = placed.triangles + new_start
        parts["t"] += [shifted(tris[at["t"]:tpos]), block_tris]
        copies = np.repeat(mesh.copy_object.astype(np.int32), mesh.triangles.shape[0])
        parts["o"] += [frame.tri_object[at["t"]:tpos], copies]
        if frame.curve_tris is not None:
            parts["c"] += [frame.curve_tris[at["t"]:tpos], np.zeros(block_tris.shape[0], dtype=bool)]
        if frame.tri_material is not None:  # a prototype's triangles take their copy's material
            parts["m"] += [frame.tri_material[at["t"]:tpos],
                           np.asarray(frame.material_index, dtype=np.int32)[copies] if copies.size else copies]
        for name, pv in frame.primvars.items():  # a prototype authors none: its corners read nothing
            pv_parts[name] += [pv.corners[at["t"]:tpos], np.full((block_tris.shape[0], 3), -1, dtype=np.int32)]
        if has_edges:
            tri_idx, edge_idx = np.nonzero(placed.edge_mask)
            block_edges = np.stack([block_tris[tri_idx, edge_idx], block_tris[tri_idx, (edge_idx + 1) % 3]], axis=1)
            parts["e"] += [shifted(frame.edges[at["e"]:epos]), block_edges]
            parts["eo"] += [frame.edge_object[at["e"]:epos], copies[tri_idx]]
        at = {"v": vpos, "t": tpos, "e": epos}
    parts["v"].append(verts[at["v"]:])
    if normals is not None:
        parts["n"].append(normals[at["v"]:])
    parts["t"].append(shifted(tris[at["t"]:]))
    parts["o"].append(frame.tri_object[at["t"]:])
    if frame.curve_tris is not None:
        parts["c"].append(frame.curve_tris[at["t"]:])
    if frame.tri_material is not None:
        parts["m"].append(frame.tri_material[at["t"]:])
    for name, pv in frame.primvars.items():  # the primvars' names
        pv_parts[name].append(pv.corners[at["t"]:])
    if has_edges:
        parts["e"].append(shifted(frame.edges[at["e"]:]))
        parts["eo"].append(frame.edge_object[at["e"]:])
    return replace(
        frame, vertices=np.concatenate(parts["v"]), triangles=np.concatenate(parts["t"]),
        tri_object=np.concatenate(parts["o"]).astype(np.int32, copy=False),
        normals=np.concatenate(parts["n"]) if normals is not None else None,
        curve_tris=np.concatenate(parts["c"]) if frame.curve_tris is not None else None,
        edges=np.concatenate(parts["e"]) if has_edges else frame.edges,
        edge_object=np.concatenate(parts["eo"]).astype(np.int32, copy=False) if has_edges else frame.edge_object,
        tri_material=np.concatenate(parts["m"]).astype(np.int32, copy=False) if frame.tri_material is not None else None,
        primvars={name: replace(pv, corners=np.concatenate(pv_parts[name])) for name, pv in frame.primvars.items()},
        instances=(), warnings=list(frame.warnings),
    )  # fmt: skip


def _restrict_curves(curves: CurveSet, keep: np.ndarray) -> CurveSet:
    """The curves of ``curves`` whose object ``keep`` holds."""
    mine = keep[curves.curve_object]
    point_keep = np.repeat(mine, curves.vertex_counts)
    return replace(curves, points=curves.points[point_keep], widths=curves.widths[point_keep],
                   vertex_counts=curves.vertex_counts[mine], curve_object=curves.curve_object[mine],
                   normals=None if curves.normals is None else curves.normals[point_keep])
