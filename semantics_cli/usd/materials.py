"""Which material every object and face of a stage shows, read once per stage (or per frame when animated).

Owns the material side of :meth:`StageScene.frame <semantics_cli.usd.stage.StageScene.frame>`:

* **Bindings** (:class:`MaterialLibrary`, made when the stage is opened): per
  object group, the all-purpose material bound to its prim
  (``UsdShade.MaterialBindingAPI.ComputeBoundMaterial``) and to each of its
  ``materialBind`` GeomSubsets (face subsets: a subset's material wins over
  the gprim's on its faces). Bindings are relationships, which cannot be
  animated: they are read once.
* **Materials** (:meth:`MaterialLibrary.read`): every bound material through
  :func:`semantics_cli.usd.shading.read_materials`, once when none of the
  attributes its network reads can vary over time, else at every frame.
* **displayColor**: an object (or face) without a usable material that
  authors ``primvars:displayColor`` (or ``displayOpacity``) shows it: a
  material whose diffuse colour (and opacity, as coverage) are read from
  those primvars per hit (:func:`display_material`). Without either it gets
  the default material (UsdPreviewSurface's defaults), as before.
* **Primvar names**: what the geometry reader must read per corner
  (:attr:`MaterialLibrary.primvar_names`): the primvars the networks read,
  ``displayColor`` and ``displayOpacity``.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdShade  # the package __init__ registered our plugin first

from semantics_cli.io.textures import ProcessTextures
from semantics_cli.model.scene import FrameScene, Material
from semantics_cli.model.textures import Connection, PrimvarNode, TextureNode
from semantics_cli.usd.network import NetworkReader
from semantics_cli.usd.shading import read_materials

__all__ = ["DISPLAY_PRIMVARS", "MaterialLibrary", "attach_materials", "display_material"]

#: The primvars an unbound gprim shows.
DISPLAY_PRIMVARS = ("displayColor", "displayOpacity")
DISPLAY_MATERIAL_PATH = "primvars:displayColor"


def display_material(opacity: bool) -> Material:
    """The material of a gprim shown by its displayColor (and, when ``opacity``, displayOpacity as coverage)."""
    connections = [Connection("diffuse_color", PrimvarNode("displayColor", (0.18, 0.18, 0.18, 1.0)), (0, 1, 2))]
    if opacity:
        connections.append(Connection("opacity", PrimvarNode("displayOpacity", (1.0, 1.0, 1.0, 1.0)), (0,)))
    return Material(path=DISPLAY_MATERIAL_PATH, roughness=0.5, connections=tuple(connections))


class MaterialLibrary:
    """The bindings of a stage's object groups and the materials they name.

    Parameters
    ----------
    stage : Usd.Stage
    groups : sequence of traversal.Group
        The object table's groups (objects ``first .. first + count`` each).
    objects : int
        Number of objects.

    Attributes
    ----------
    paths : list of str
        Binding table: the material path of each binding id (id 0 is ``""``: none).
    object_binding : (k,) int32
        Binding id of each object's own material.
    primvar_names : tuple of str
        Primvars to read per corner (set by the first :meth:`read`).
    """

    def __init__(self, stage: Usd.Stage, groups, objects: int):
        self._stage = stage
        self.paths: list[str] = [""]
        self._ids: dict[str, int] = {"": 0}
        self.object_binding = np.zeros(objects, dtype=np.int32)
        self._subset_ids: dict[int, dict[str, int]] = {}  # group first -> subset name -> binding id
        for g in groups:  # loop over object groups
            material, _ = UsdShade.MaterialBindingAPI(g.rep_prim).ComputeBoundMaterial()
            self.object_binding[g.first:g.first + g.count] = self._id(str(material.GetPath()) if material else "")
            subsets = UsdShade.MaterialBindingAPI(g.rep_prim).GetMaterialBindSubsets()
            if subsets:
                ids = {}
                for subset in subsets:  # loop over the gprim's subsets (a handful)
                    bound, _ = UsdShade.MaterialBindingAPI(subset.GetPrim()).ComputeBoundMaterial()
                    if bound:
                        ids[subset.GetPrim().GetName()] = self._id(str(bound.GetPath()))
                self._subset_ids[g.first] = ids
        self.primvar_names: tuple[str, ...] = DISPLAY_PRIMVARS
        self._cached: tuple | None = None

    def _id(self, path: str) -> int:
        if path not in self._ids:
            self._ids[path] = len(self.paths)
            self.paths.append(path)
        return self._ids[path]

    @property
    def has_subsets(self) -> bool:
        return any(self._subset_ids.values())

    def subset_bindings(self, first: int, names: tuple[str, ...]) -> np.ndarray | None:
        """Binding id of each of a group's subsets ``names`` (-1 where unbound), or None without any bound."""
        ids = self._subset_ids.get(first)
        if not ids or not names:
            return None
        return np.array([ids.get(n, -1) for n in names], dtype=np.int32)

    def read(self, time: float) -> tuple[tuple[Material, ...], np.ndarray, list[str]]:
        """The materials at ``time`` and each binding id's row in them (-1: none or unusable); warnings.

        Read once when nothing in the networks can vary over time.
        """
        if self._cached is not None:
            return self._cached
        warnings: list[str] = []
        tc = Usd.TimeCode(time)
        reader = NetworkReader(tc, warnings)
        materials, rows = read_materials(self._stage, self.paths, time, warnings, reader)
        self.primvar_names = tuple(dict.fromkeys([*sorted(reader.primvars), *DISPLAY_PRIMVARS]))
        result = (materials, rows.astype(np.int32), warnings)
        if not any(attr.ValueMightBeTimeVarying() for attr in reader.attributes):  # the networks' attributes
            self._cached = result
        return result


def _authoring(frame: FrameScene, name: str) -> np.ndarray:
    """(t,) bool: triangles whose object authors primvar ``name``."""
    pv = frame.primvars.get(name)
    if pv is None:
        return np.zeros(frame.triangles.shape[0], dtype=bool)
    return pv.corners[:, 0] >= 0


def attach_materials(frame: FrameScene, materials, rows: np.ndarray, object_binding: np.ndarray,
                     tri_binding: np.ndarray, has_subsets: bool) -> None:
    """Set ``frame``'s materials, ``material_index``, ``tri_material`` (GeomSubsets) and ``images`` (textures).

    Objects (and faces) without a usable material that author displayColor / displayOpacity get the
    :func:`display_material`.
    """
    k = frame.num_objects
    material_index = rows[object_binding] if k else np.zeros(0, dtype=np.int32)
    tri_material = rows[tri_binding] if has_subsets else None
    materials = list(materials)
    colour = _authoring(frame, "displayColor")
    opacity = _authoring(frame, "displayOpacity")
    shown = colour | opacity
    if shown.any():
        unbound = (material_index[frame.tri_object] < 0) if tri_material is None else (tri_material < 0)
        wanted = shown & unbound
        if wanted.any():
            pv = frame.primvars.get("displayOpacity")
            blends = bool(opacity[wanted].any()) and bool((pv.values[:, 0] < 1.0).any())
            row = len(materials)
            materials.append(display_material(blends))
            if tri_material is None:
                objects = np.unique(frame.tri_object[wanted])
                material_index = material_index.copy()
                material_index[objects] = row
            else:
                tri_material = np.where(wanted, row, tri_material).astype(np.int32)
    frame.materials = tuple(materials)
    frame.material_index = np.asarray(material_index, dtype=np.int32)
    frame.tri_material = None if tri_material is None else np.asarray(tri_material, dtype=np.int32)
    textured = any(isinstance(c.node, TextureNode) for m in materials for c in m.connections)
    frame.images = ProcessTextures() if textured else None
