"""The object table of a stage: which prims are drawn, under which paths, placed how.

Owns the namespace walk done once when a stage is opened
(:class:`ObjectTable`): every object's path, anchor, source prim (whose
geometry :mod:`semantics_cli.usd.geometry` reads) and placement
(:mod:`semantics_cli.usd.instancing`), grouped so that objects sharing one
source and one placement are evaluated together; and the per-frame
``UsdSemantics`` labels of those objects.

What is an object
-----------------
Every renderable gprim: ``UsdGeom.Mesh``, the implicit Sphere, Cube,
Cylinder, Cone, Capsule, Plane, Cylinder_1 and Capsule_1 (tessellated with
:mod:`semantics_cli.model.mesh` at the :class:`~semantics_cli.model.mesh.Tessellation`
given to :meth:`StageScene.open <semantics_cli.usd.stage.StageScene.open>`),
``BasisCurves`` (:mod:`semantics_cli.usd.curves`) and ``Points``
(:mod:`semantics_cli.usd.points`). NURBS and Hermite curves, NURBS patches,
tet meshes and volumes are not rendered (a warning counts them).
The table is built once, when the stage is opened, and is the same for every frame:

* Traversal uses the default predicate (active, defined, loaded, non-abstract)
  through instance proxies. Prims with purpose ``guide`` or ``proxy`` are
  pruned, ``default`` and ``render`` kept (a PointInstancer's purpose does not
  flow into its prototypes: purpose restarts at each prototype root). Subtrees
  whose visibility is ``invisible`` and not animated are pruned; animated
  visibility is evaluated per frame (inherited down the tree) and an invisible
  object is simply absent at that frame.
* Skinning: every ``SkelRoot`` met is handed to
  :class:`~semantics_cli.usd.skinning.SkinIndex`; a skinned prim is read
  through its deformation (:mod:`semantics_cli.usd.skinning`), and its source
  varies when the deformation may. A skinned prim inside a native instance is
  its own source (read through its instance proxy): instances may bind
  different animations.
* Native instances: every prototype prim is read once per frame (once per
  session when static) and placed per instance; object paths are the instance
  proxy paths (what ``Usd.TraverseInstanceProxies`` shows); the anchor is the
  outermost instance prim (the editable one).
* PointInstancers: instance ``k`` (its index in ``protoIndices``) of
  prototype root ``/PI/Protos/Tree`` placing gprim ``Tree/Trunk`` is the
  object ``/PI/instance_<k>/Tree/Trunk``; its anchor is the instancer, or,
  for an instancer that is itself inside a native instance or another
  instancer's prototype, that instancer's own anchor (the outermost editable
  prim). An instancer with purpose guide/proxy is pruned with its instances.
  The table holds every ``(k, prototype)``
  pair found in any authored sample of ``protoIndices``, so it is stable;
  at a frame where instance ``k`` uses another prototype, is masked
  (``ComputeMaskAtTime``: inactiveIds, invisibleIds) or does not exist, the
  object is absent. Prototype roots are walked from the root down (the
  ancestors between instancer and root do not count), a root must have a
  defining specifier itself (prototypes under an ``over`` are fine), and
  prototypes are never drawn where they sit in namespace. Instancers nest
  (a prototype may hold native instances or instancers, up to
  :data:`~semantics_cli.usd.instancing.MAX_INSTANCING_DEPTH`). Instance
  transforms come from ``ComputeInstanceTransformsAtTime`` (see
  :mod:`semantics_cli.usd.instancing`). Instances scaled to zero are absent.
* Labels: per object, the unique ``UsdSemantics`` labels of every taxonomy
  inherited by its prim (taxonomies sorted, each taxonomy's labels sorted, as
  ``LabelsQuery.ComputeUniqueInheritedLabels`` gives them); PointInstancer
  instances add the instancer's inherited labels. Per taxonomy
  (:meth:`ObjectTable.taxonomies`) the same labels nearest first: the prim's
  own (authored order), then its parent's, up to the root, then the
  instancer's chain, so the first is the object's most specific label. Materials and lights are left to other modules
  (:meth:`StageScene.material_binding_paths <semantics_cli.usd.stage.StageScene.material_binding_paths>`,
  :mod:`semantics_cli.usd.shading`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom  # the package __init__ registered our plugin first

try:  # UsdSemantics is recent (usd-core 24.11+): without it objects are unlabelled
    from pxr import UsdSemantics
except ImportError:  # pragma: no cover - depends on the installed usd-core
    UsdSemantics = None

from semantics_cli.errors import SceneError
from semantics_cli.usd.geometry import Local, gprim_kind, source_might_vary
from semantics_cli.usd.instancing import (
    MAX_INSTANCING_DEPTH,
    InstancePlacement,
    Placement,
    PrototypePlacement,
    WorldPlacement,
    instance_indices,
    instances_might_vary,
)
from semantics_cli.usd.skinning import SkinBinding, SkinIndex

__all__ = ["WORLD_PREDICATE", "Group", "ObjectTable", "Source"]

WORLD_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
# inside PointInstancer prototypes: the root may sit under an ``over``, so
# "defined" is checked per prim (HasDefiningSpecifier) instead of on ancestors
_PROTO_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimIsActive & Usd.PrimIsLoaded & ~Usd.PrimIsAbstract)
_ALL_PREDICATE = Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)


@dataclass
class Source:
    """A prim whose geometry is read (a prototype prim is shared by its instances)."""

    key: str
    prim: Usd.Prim
    kind: str
    varying: bool
    name: str  # path shown in warnings (first object using it)
    cached: tuple[Local | None, str | None] | None = None
    skin: SkinBinding | None = None  # UsdSkel skinning of the prim (usd.skinning)


@dataclass
class Group:
    """Objects sharing one source and one placement: indices ``first .. first+count``."""

    placement: Placement
    source: Source
    first: int
    rep_prim: Usd.Prim
    label_prims: tuple

    @property
    def count(self) -> int:
        return self.placement.count

    @property
    def static(self) -> bool:
        return not (self.placement.varying or self.source.varying)


@dataclass
class _Walk:
    """State handed down the namespace walk."""

    anchor: str | None = None
    purpose: object = None  # UsdGeom.Imageable.PurposeInfo
    vis_attrs: tuple = ()
    xform_varying: bool = False
    instances: InstancePlacement | None = None  # set inside a PointInstancer prototype
    root: Usd.Prim | None = None
    label_prims: tuple = ()
    depth: int = 0  # PointInstancers above


class ObjectTable:
    """The objects of one stage, found by one walk of its namespace.

    Attributes
    ----------
    paths, anchors : list of str
        Per object (index = object id), its path and the editable prim its
        encoding is authored on.
    groups : list of Group
        Objects ``first .. first + count`` sharing one source and placement, in object order.
    object_group : list of int
        Per object, its index in ``groups``.
    sources : dict of str to Source
        The prims whose geometry is read, by path.
    dynamic : (k,) bool
        Per object, whether its geometry or placement may vary over time.
    skinning : semantics_cli.usd.skinning.SkinIndex
        The skinned prims (every ``SkelRoot`` the walk met).
    warnings : list of str
        What the walk found unsupported or refused, in order found.
    """

    def __init__(self, stage, where: str):
        """Walk ``stage`` (``where``: its file, named in errors)."""
        self._stage = stage
        self.groups: list[Group] = []
        self.sources: dict[str, Source] = {}
        self.paths: list[str] = []
        self.anchors: list[str] = []
        self.object_group: list[int] = []
        self.warnings: list[str] = []
        self._targets: set[str] = set()
        self._has_labels = False
        self._labels_vary = False
        self._static_labels: tuple[tuple[str, ...], ...] | None = None
        self._static_taxonomies: tuple[tuple[tuple[str, tuple[str, ...]], ...], ...] | None = None
        self._ignored: dict[str, list[str]] = {}
        self.skinning = SkinIndex()
        self._build(where)

    def _build(self, where: str) -> None:
        self._prepass()
        try:
            self._visit_children(self._stage.GetPseudoRoot(), _Walk(purpose=UsdGeom.Imageable.PurposeInfo()))
        except RecursionError:
            raise SceneError(f"{where}: prim hierarchy too deep to traverse") from None
        self.warnings.extend(self.skinning.warnings)
        for type_name, paths in sorted(self._ignored.items()):
            self.warnings.append(
                f"{len(paths)} {type_name} prim(s) not rendered (unsupported gprim type), e.g. {paths[0]}"
            )
        self.dynamic = np.zeros(len(self.paths), bool)
        for g in self.groups:
            self.dynamic[g.first : g.first + g.count] = not g.static

    def _prepass(self) -> None:
        """Prototype targets of every PointInstancer; whether labels exist and vary."""
        for prim in self._stage.Traverse(_ALL_PREDICATE):
            if prim.IsActive() and prim.IsA(UsdGeom.PointInstancer):
                for target in UsdGeom.PointInstancer(prim).GetPrototypesRel().GetForwardedTargets():
                    self._targets.add(str(target))
            labelled = any(name.startswith("SemanticsLabelsAPI") for name in prim.GetAppliedSchemas())
            if labelled and UsdSemantics is None and not any("UsdSemantics" in w for w in self.warnings):
                self.warnings.append(f"{prim.GetPath()}: this usd-core has no UsdSemantics (it needs 24.11 or "
                                     "newer): SemanticsLabelsAPI labels cannot be read, objects come out unlabelled")
            if UsdSemantics is not None and labelled:
                self._has_labels = True
                for attr in prim.GetAttributes():
                    if attr.GetName().startswith("semantics:labels:") and attr.ValueMightBeTimeVarying():
                        self._labels_vary = True

    def _visit_children(self, prim, walk: _Walk) -> None:
        predicate = WORLD_PREDICATE if walk.root is None else _PROTO_PREDICATE
        for child in prim.GetFilteredChildren(predicate):
            self._visit(child, walk)

    def _visit(self, prim, walk: _Walk) -> None:
        path = str(prim.GetPath())
        is_root = walk.root is not None and prim.GetPath() == walk.root.GetPath()
        if path in self._targets and not is_root:
            return  # a PointInstancer prototype: drawn only through its instancer
        if walk.root is not None and not prim.HasDefiningSpecifier():
            return
        purpose = walk.purpose
        vis_attrs = walk.vis_attrs
        if prim.IsA(UsdGeom.Imageable):
            imageable = UsdGeom.Imageable(prim)
            purpose = imageable.ComputePurposeInfo(walk.purpose)
            if purpose.purpose in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy):
                return
            vis = imageable.GetVisibilityAttr()
            if vis.ValueMightBeTimeVarying():
                vis_attrs = vis_attrs + (vis,)
            elif vis.Get(Usd.TimeCode.EarliestTime()) == UsdGeom.Tokens.invisible:
                return
        xform_varying = walk.xform_varying
        if prim.IsA(UsdGeom.Xformable) and not is_root:
            xform_varying = xform_varying or UsdGeom.Xformable(prim).TransformMightBeTimeVarying()
        anchor = walk.anchor
        here = _Walk(
            anchor, purpose, vis_attrs, xform_varying, walk.instances, walk.root, walk.label_prims, walk.depth
        )

        if prim.IsA(UsdGeom.PointInstancer):
            self._add_instancer(prim, here)
            return  # nothing under an instancer is drawn in place
        kind = gprim_kind(prim)
        if kind is not None:
            self._add_object(prim, kind, here)
        elif prim.IsA(UsdGeom.Gprim):
            self._ignored.setdefault(prim.GetTypeName(), []).append(path)
        elif prim.GetTypeName() == "SkelRoot":
            self.skinning.add_root(prim, WORLD_PREDICATE if walk.root is None else _PROTO_PREDICATE)
        if anchor is None and prim.IsInstance():
            here.anchor = path
        self._visit_children(prim, here)

    def _placement(self, prim, walk: _Walk) -> Placement:
        if walk.instances is None:
            anchor = walk.anchor or str(prim.GetPath())
            return WorldPlacement(prim, anchor, walk.vis_attrs, walk.xform_varying)
        return PrototypePlacement(walk.instances, prim, walk.root, walk.vis_attrs, walk.xform_varying)

    def _add_object(self, prim, kind: str, walk: _Walk) -> None:
        placement = self._placement(prim, walk)
        source = self._source(prim, kind, placement.paths[0])
        group = Group(placement, source, len(self.paths), prim, (prim, *walk.label_prims))
        self.object_group.extend([len(self.groups)] * placement.count)
        self.groups.append(group)
        self.paths.extend(placement.paths)
        self.anchors.extend(placement.anchors)

    def _source(self, prim, kind: str, name: str) -> Source:
        skin = self.skinning.binding(prim)
        # a skinned instance proxy is read per instance: an instance may bind its own animation
        read = prim.GetPrimInPrototype() if prim.IsInstanceProxy() and skin is None else prim
        key = str(read.GetPath())
        if key not in self.sources:
            varying = source_might_vary(read, kind) or (skin is not None and skin.varying)
            self.sources[key] = Source(key, read, kind, varying, name, skin=skin)
        return self.sources[key]

    def _add_instancer(self, prim, walk: _Walk) -> None:
        instancer = UsdGeom.PointInstancer(prim)
        placement = self._placement(prim, walk)
        read = prim.GetPrimInPrototype() if prim.IsInstanceProxy() else prim
        key = str(read.GetPath())
        name = placement.paths[0]
        if walk.depth >= MAX_INSTANCING_DEPTH:
            self.warnings.append(
                f"{name}: PointInstancers nested more than {MAX_INSTANCING_DEPTH} deep: skipped"
            )
            return
        per_instance_varying = instances_might_vary(read)
        targets = instancer.GetPrototypesRel().GetForwardedTargets()
        ks_by_proto = instance_indices(instancer)
        for proto, target in enumerate(targets):
            ks = ks_by_proto.get(proto)
            if ks is None:
                continue
            root = self._stage.GetPrimAtPath(target)
            if not root or not root.IsActive() or not root.HasDefiningSpecifier():
                self.warnings.append(
                    f"{name}: prototype {target} is not a defined, active prim: its instances are skipped"
                )
                continue
            if prim.GetPath().HasPrefix(root.GetPath()):
                self.warnings.append(f"{name}: prototype {target} contains the instancer itself: skipped")
                continue
            root_varying = (
                root.IsA(UsdGeom.Xformable) and UsdGeom.Xformable(root).TransformMightBeTimeVarying()
            )
            instances = InstancePlacement(
                placement,
                instancer,
                key,
                proto,
                ks,
                placement.varying or per_instance_varying or root_varying,
            )
            inner = _Walk(
                anchor=walk.anchor,
                purpose=UsdGeom.Imageable.PurposeInfo(),
                instances=instances,
                root=root,
                label_prims=(prim, *walk.label_prims),
                depth=walk.depth + 1,
            )
            self._visit(root, inner)

    def labels(self, tc: Usd.TimeCode) -> tuple[tuple[str, ...], ...]:
        """UsdSemantics labels per object: every taxonomy's inherited labels, unique."""
        return self._labels(tc)[0]

    def taxonomies(self, tc: Usd.TimeCode) -> tuple[tuple[tuple[str, tuple[str, ...]], ...], ...]:
        """Per object, ``((taxonomy, labels nearest first), ...)`` in taxonomy order (see the module docstring)."""
        return self._labels(tc)[1]

    def _labels(self, tc: Usd.TimeCode):
        k = len(self.paths)
        if not self._has_labels:
            return ((),) * k, ((),) * k
        if not self._labels_vary and self._static_labels is not None:
            return self._static_labels, self._static_taxonomies
        queries: dict[str, object] = {}
        out: list[tuple[str, ...]] = []
        out_tax: list[tuple[tuple[str, tuple[str, ...]], ...]] = []
        for g in self.groups:
            labels: list[str] = []
            nearest: dict[str, dict[str, None]] = {}
            for prim in g.label_prims:
                for taxonomy in sorted(UsdSemantics.LabelsAPI.ComputeInheritedTaxonomies(prim)):
                    if taxonomy not in queries:
                        queries[taxonomy] = UsdSemantics.LabelsQuery(taxonomy, tc)
                    labels.extend(str(x) for x in queries[taxonomy].ComputeUniqueInheritedLabels(prim))
                    chain = nearest.setdefault(taxonomy, {})
                    up = prim
                    while up.IsValid() and not up.IsPseudoRoot():  # loop over the prim's ancestors
                        own = UsdSemantics.LabelsAPI(up, taxonomy).GetLabelsAttr()
                        own = own.Get(tc) if own else None  # authored order (the queries sort)
                        chain.update(dict.fromkeys(str(x) for x in own or ()))
                        up = up.GetParent()
            out.extend([tuple(dict.fromkeys(labels))] * g.count)
            out_tax.extend([tuple((t, tuple(nearest[t])) for t in sorted(nearest))] * g.count)
        result, result_tax = tuple(out), tuple(out_tax)
        if not self._labels_vary:
            self._static_labels, self._static_taxonomies = result, result_tax
        return result, result_tax
