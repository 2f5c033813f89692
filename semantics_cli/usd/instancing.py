"""Placements: where the copies of a gprim are at one time code.

Owns the per-frame half of instancing. A :class:`Placement` gives, for the
``count`` copies of something, their column-vector local-to-world transforms
and whether each is present; the table of objects that uses them is built by
:mod:`semantics_cli.usd.traversal`.

* :class:`WorldPlacement`: a prim in the stage's namespace, or an instance
  proxy under a native instance (every instance of a prototype is its own
  world placement, all sharing one source prim). Animated visibility is
  evaluated per frame, inherited down the tree.
* :class:`InstancePlacement`: the instances ``ks`` of one prototype of a
  PointInstancer, for every copy of the instancer itself (instancers nest).
  Instance transforms come from ``ComputeInstanceTransformsAtTime``
  (prototype xform included, velocities honoured) and presence from
  ``ComputeMaskAtTime`` (inactiveIds, invisibleIds) and ``protoIndices``:
  an instance that uses another prototype at this frame, is masked or does
  not exist is absent. When USD refuses the transforms (e.g. positions and
  protoIndices of different sizes) the instancer's instances are absent
  with a warning.
* :class:`PrototypePlacement`: a prim inside a PointInstancer prototype,
  placed by every instance of it (its transform relative to the prototype root).

A :class:`Frame` holds one ``UsdGeom.XformCache`` and the per-frame memos, so
each placement and each instancer is evaluated once per frame.
"""

from __future__ import annotations

import itertools

import numpy as np
from pxr import Tf, Usd, UsdGeom  # the package __init__ registered our plugin first

from semantics_cli.usd.diagnostics import tf_error_message
from semantics_cli.usd.geometry import IDENTITY, Local, gf_to_np, might_vary

__all__ = [
    "MAX_INSTANCING_DEPTH",
    "Frame",
    "InstancePlacement",
    "Placement",
    "PrototypePlacement",
    "WorldPlacement",
    "instance_indices",
    "instances_might_vary",
]

_PI_ATTRS = (
    "protoIndices",
    "ids",
    "positions",
    "orientations",
    "orientationsf",
    "scales",
    "velocities",
    "accelerations",
    "angularVelocities",
    "invisibleIds",
)

#: PointInstancers nested deeper than this (prototypes holding instancers) are skipped.
MAX_INSTANCING_DEPTH = 8


class Frame:
    """Per-frame evaluation state: one XformCache and the per-frame memos."""

    def __init__(self, time: float):
        self.time = time
        self.tc = Usd.TimeCode(time)
        self.xf = UsdGeom.XformCache(self.tc)
        self.placed: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.instancers: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.local: dict[str, tuple[Local | None, str | None]] = {}
        self.warnings: list[str] = []

    def place(self, node: Placement) -> tuple[np.ndarray, np.ndarray]:
        key = id(node)
        if key not in self.placed:
            self.placed[key] = node.evaluate(self)
        return self.placed[key]


def _visible(attrs: tuple, tc) -> bool:
    invisible = UsdGeom.Tokens.invisible
    return all(a.Get(tc) != invisible for a in attrs)


class Placement:
    """Where the ``count`` copies of something are, per frame.

    ``evaluate`` returns ``(mats (count, 4, 4) float64 column-vector
    local-to-world, present (count,) bool)``.
    """

    count: int
    paths: list[str]
    anchors: list[str]
    varying: bool

    def evaluate(self, fr: Frame) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - abstract
        raise TypeError("abstract placement")


class WorldPlacement(Placement):
    """A prim in the stage's namespace (possibly an instance proxy)."""

    def __init__(self, prim, anchor: str, vis_attrs: tuple, xform_varying: bool):
        self.prim = prim
        self.count = 1
        self.paths = [str(prim.GetPath())]
        self.anchors = [anchor]
        self.vis_attrs = vis_attrs
        self.varying = xform_varying or bool(vis_attrs)

    def evaluate(self, fr):
        mats = gf_to_np(fr.xf.GetLocalToWorldTransform(self.prim))[None]
        return mats, np.array([_visible(self.vis_attrs, fr.tc)])


class PrototypePlacement(Placement):
    """A prim inside a PointInstancer prototype, placed by every instance of it."""

    def __init__(self, parent: InstancePlacement, prim, root, vis_attrs: tuple, xform_varying: bool):
        self.parent = parent
        self.prim = prim
        self.root = root
        self.is_root = prim.GetPath() == root.GetPath()
        rel = prim.GetPath().MakeRelativePath(root.GetPath().GetParentPath())
        self.count = parent.count
        tail = f"/{rel}"
        self.paths = [p + tail for p in parent.paths]  # the object paths themselves: one string each
        self.anchors = parent.anchors
        self.vis_attrs = vis_attrs
        self.varying = parent.varying or xform_varying or bool(vis_attrs)

    def evaluate(self, fr):
        mats, present = fr.place(self.parent)
        if not self.is_root:  # the root's own transform is in the instance transforms
            rel, _ = fr.xf.ComputeRelativeTransform(self.prim, self.root)
            mats = mats @ gf_to_np(rel)
        if not _visible(self.vis_attrs, fr.tc):
            present = np.zeros_like(present)
        return mats, present


class InstancePlacement(Placement):
    """The instances ``ks`` of one prototype of a PointInstancer, per copy of the instancer."""

    def __init__(self, parent: Placement, instancer, key: str, proto: int, ks: np.ndarray, varying: bool):
        self.parent = parent
        self.instancer = instancer
        self.key = key  # the prim read (prototype prim for an instance proxy): per-frame memo key
        self.name = parent.paths[0]  # shown in warnings
        self.proto = proto
        self.ks = ks
        self.count = parent.count * ks.size
        names = [f"/instance_{k}" for k in ks.tolist()]  # the object paths themselves: one string each
        self.paths = [p + name for p in parent.paths for name in names]
        self.anchors = list(itertools.chain.from_iterable([a] * ks.size for a in parent.anchors))  # per parent copy
        self.varying = varying

    def evaluate(self, fr):
        pmats, ppresent = fr.place(self.parent)
        xfs, ok, protos = _instancer_data(fr, self.instancer, self.key, self.name)
        n = ok.size
        exists = self.ks < n
        kk = np.where(exists, self.ks, 0)
        inst = np.where(exists[:, None, None], xfs[kk] if n else IDENTITY, IDENTITY)
        here = exists & (ok[kk] if n else False) & ((protos[kk] if n else -1) == self.proto)
        mats = (pmats[:, None] @ inst[None]).reshape(-1, 4, 4)
        present = (ppresent[:, None] & here[None]).reshape(-1)
        return mats, present


def _instancer_data(fr: Frame, instancer, key: str, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame ``(transforms (n, 4, 4), shown (n,) bool, protoIndices (n,))`` of an instancer."""
    if key in fr.instancers:
        return fr.instancers[key]
    empty = (np.zeros((0, 4, 4)), np.zeros(0, bool), np.zeros(0, np.int64))
    tc = fr.tc
    protos = np.asarray(instancer.GetProtoIndicesAttr().Get(tc) or [], dtype=np.int64).reshape(-1)
    try:
        xfs = instancer.ComputeInstanceTransformsAtTime(
            tc, tc, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask
        )
        mask = instancer.ComputeMaskAtTime(tc)
    except Tf.ErrorException as exc:
        fr.warnings.append(f"{name}: cannot compute instances at time {fr.time:g} ({tf_error_message(exc)})")
        fr.instancers[key] = empty
        return empty
    mats = np.asarray(xfs, dtype=np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
    if mats.shape[0] != protos.size:
        if protos.size:
            fr.warnings.append(
                f"{name}: {protos.size} protoIndices but {mats.shape[0]} instance transforms at time "
                f"{fr.time:g} (positions/orientations/scales sizes disagree): instances skipped"
            )
        fr.instancers[key] = empty
        return empty
    shown = np.ones(protos.size, bool) if len(mask) == 0 else np.asarray(mask, dtype=bool)
    fr.instancers[key] = (mats, shown, protos)
    return fr.instancers[key]


def instances_might_vary(prim) -> bool:
    """Whether a PointInstancer's per-instance attributes may vary over time.

    Also true for motion (velocities, accelerations) authored beside a
    time-sampled position or orientation: it extrapolates from a single sample.
    """
    if might_vary(prim, _PI_ATTRS):
        return True
    # velocities extrapolate from a single time sample
    motion = [prim.GetAttribute(n) for n in ("velocities", "angularVelocities", "accelerations")]
    sampled = [prim.GetAttribute(n) for n in ("positions", "orientations", "orientationsf")]
    return any(a and a.HasAuthoredValue() for a in motion) and any(
        a and a.GetNumTimeSamples() for a in sampled
    )


def instance_indices(instancer) -> dict[int, np.ndarray]:
    """Prototype index -> sorted instance indices using it in any authored sample."""
    attr = instancer.GetProtoIndicesAttr()
    times = attr.GetTimeSamples()
    values = [attr.Get(Usd.TimeCode(t)) for t in times] if times else [attr.Get(Usd.TimeCode.EarliestTime())]
    pairs = [
        np.stack([np.arange(len(v), dtype=np.int64), np.asarray(v, dtype=np.int64)], axis=1)
        for v in values
        if v is not None and len(v)
    ]
    if not pairs:
        return {}
    if len(pairs) == 1:  # one sample: its rows (k, proto) are unique and sorted by k already
        protos = pairs[0][:, 1]
        return {proto: np.flatnonzero(protos == proto) for proto in np.unique(protos).tolist() if proto >= 0}
    uniq = np.unique(np.concatenate(pairs), axis=0)  # rows (k, proto), sorted by k
    out: dict[int, np.ndarray] = {}
    for proto in np.unique(uniq[:, 1]).tolist():  # prototypes, a handful
        if proto >= 0:
            out[proto] = uniq[uniq[:, 1] == proto, 0]
    return out
