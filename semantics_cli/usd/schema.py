"""Read and write scenesem's ``FrameBlockAPI`` encodings.

An encoding is a USD layer that sublayers the source scene (the user's file is
never modified) and applies ``FrameBlockAPI:<name>`` to the anchor prim of every
renderable object, with one time sample per encoded frame. Grid, camera and
method are recorded in the layer's ``customLayerData["frameblock:<name>"]``.

Layers are written with the Sdf API (fast for many time samples) into a temporary
file next to the target, then renamed into place.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, Vt  # the package __init__ registered our plugin first

from semantics_cli.errors import SceneError, SchemaError
from semantics_cli.model.encoding import BlockLists, EncodingMeta
from semantics_cli.usd import SCHEMA_DIR
from semantics_cli.usd.diagnostics import usd_errors
from semantics_cli.usd.time_range import layer_time_range

API_NAME = "FrameBlockAPI"
NAMESPACE = "frameblock"
#: customLayerData key prefix of an encoding's description.
META_PREFIX = "frameblock:"

ATTR_R, ATTR_G, ATTR_B, ATTR_N, ATTR_BLOCKS = "r", "g", "b", "n", "blocks"
ATTR_MEMBER_PATHS = "memberPaths"
ATTR_MEMBER_R, ATTR_MEMBER_G, ATTR_MEMBER_B = "memberR", "memberG", "memberB"
ATTR_MEMBER_BLOCKS, ATTR_MEMBER_COUNTS = "memberBlocks", "memberBlockCounts"


def attr_name(name: str, field_name: str) -> str:
    """Full attribute name ``frameblock:<name>:<field>``."""
    return f"{NAMESPACE}:{name}:{field_name}"


def schema_registered() -> bool:
    """True when the FrameBlockAPI schema is known to the USD schema registry."""
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(API_NAME) is not None


def require_schema() -> None:
    if not schema_registered():
        raise SchemaError(
            f"the {API_NAME} schema is not registered: pxr was loaded before scenesem could add "
            f"its plugin ({SCHEMA_DIR}); set PXR_PLUGINPATH_NAME={SCHEMA_DIR}"
        )


def valid_encoding_name(name: str) -> bool:
    return bool(name) and Tf.IsValidIdentifier(name)


@dataclass
class Encoding:
    """One encoding of a stage, as stored (or to be stored) in a layer.

    Attributes
    ----------
    name : str
        Instance name of the applied schema.
    meta : EncodingMeta
        The customLayerData description (camera, resolution, bits, layout, ...).
    frames : list of float
        Encoded time codes.
    objects : tuple of str
        Object paths (a stable table for the whole sequence).
    anchors : tuple of str
        Editable prim each object is authored on.
    codes : (f, k, 3) uint64
        r, g, b per frame and object.
    blocks : list (per frame) of list (per object) of (m,) uint32
        Exact covered block indices.
    """

    name: str
    meta: EncodingMeta
    frames: list[float]
    objects: tuple[str, ...]
    anchors: tuple[str, ...]
    codes: np.ndarray
    blocks: list[list[np.ndarray]] = field(default_factory=list)

    @property
    def bits(self) -> int:
        return self.meta.bits

    def frame_index(self, time: float) -> int:
        for idx, t in enumerate(self.frames):
            if abs(t - time) <= 1e-9 * max(1.0, abs(t)):
                return idx
        raise KeyError(time)


# ------------------------------------------------------------------- writing
def _typed(value):
    """Python metadata -> values Sdf can store in a dictionary (typed arrays)."""
    if isinstance(value, dict):
        return {k: _typed(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        if all(isinstance(v, bool) for v in value):
            return Vt.BoolArray(list(value))
        if all(isinstance(v, int | np.integer) for v in value):
            return Vt.IntArray([int(v) for v in value])
        if all(isinstance(v, int | float | np.number) for v in value):
            return Vt.DoubleArray([float(v) for v in value])
        return Vt.StringArray([str(v) for v in value])
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    return value


def _relative_sublayer(source: Path, out: Path) -> str:
    rel = os.path.relpath(source.resolve(), out.resolve().parent)
    return Path(rel).as_posix()


def _set_samples(layer: Sdf.Layer, prim: Sdf.PrimSpec, name: str, type_name, frames, values) -> None:
    spec = Sdf.AttributeSpec(prim, name, type_name)
    for t, v in zip(frames, values, strict=True):
        layer.SetTimeSample(spec.path, float(t), v)


def _define_camera(layer: Sdf.Layer, path: str, cam) -> None:
    """Author a UsdGeom.Camera prim (``--camera auto``) into ``layer``."""
    spec = Sdf.CreatePrimInLayer(layer, Sdf.Path(path))
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = "Camera"

    def attr(name, type_name, value, uniform=False):
        a = Sdf.AttributeSpec(spec, name, type_name, variability=Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying)
        a.default = value

    from pxr import Gf

    attr("xformOp:transform", Sdf.ValueTypeNames.Matrix4d, Gf.Matrix4d(np.asarray(cam.world_from_cam).T.tolist()))
    attr("xformOpOrder", Sdf.ValueTypeNames.TokenArray, Vt.TokenArray(["xformOp:transform"]), uniform=True)
    attr("focalLength", Sdf.ValueTypeNames.Float, float(cam.focal_length))
    attr("horizontalAperture", Sdf.ValueTypeNames.Float, float(cam.horizontal_aperture))
    attr("verticalAperture", Sdf.ValueTypeNames.Float, float(cam.vertical_aperture))
    attr("clippingRange", Sdf.ValueTypeNames.Float2, Gf.Vec2f(float(cam.near), float(cam.far)))
    attr("projection", Sdf.ValueTypeNames.Token, "perspective")


def _copy_time_metadata(source: Path, layer: Sdf.Layer) -> None:
    """Give the new layer the source's authored timeCodesPerSecond / framesPerSecond and time range.

    USD scales a sublayer's time samples by (root rate / sublayer rate): without
    this, a 48 tcps scene sublayered by a layer at the default 24 would be
    evaluated at half its time codes by render and decode. A stage's time range
    is its root layer's alone, so the range is copied too: the encoded stage
    then has the scene's range (``render --frames`` is checked against it).
    """
    src = Sdf.Layer.FindOrOpen(str(source))
    if src is None:
        raise SceneError(f"cannot read the source layer {source}")
    if src.HasTimeCodesPerSecond():
        layer.timeCodesPerSecond = src.timeCodesPerSecond
    if src.HasFramesPerSecond():
        layer.framesPerSecond = src.framesPerSecond
    authored = layer_time_range(src)  # startTimeCode/endTimeCode, else the legacy startFrame/endFrame
    if authored is not None:
        layer.startTimeCode, layer.endTimeCode = authored


def _copy_stage_metadata(source: Path, layer: Sdf.Layer) -> None:
    """Give the new layer the source's defaultPrim, metersPerUnit and upAxis (OpenUSD's validators need them).

    Values the source does not author are written as USD's fallbacks (0.01 m, Y up;
    the first root prim as defaultPrim), so the encoded layer means the same thing
    and still passes ``UsdValidation``.
    """
    src = Sdf.Layer.FindOrOpen(str(source))
    if src is None:
        raise SceneError(f"cannot read the source layer {source}")
    root = src.pseudoRoot
    layer.pseudoRoot.SetInfo("metersPerUnit", float(root.GetInfo("metersPerUnit")) if root.HasInfo("metersPerUnit")
                             else 0.01)
    layer.pseudoRoot.SetInfo("upAxis", str(root.GetInfo("upAxis")) if root.HasInfo("upAxis") else "Y")
    if src.defaultPrim:
        layer.defaultPrim = src.defaultPrim
    elif len(src.rootPrims):
        layer.defaultPrim = src.rootPrims[0].name


def _members_by_anchor(anchors) -> dict[str, np.ndarray]:
    """Anchor -> the indices (sorted) of the objects authored on it, in order of first appearance.

    Objects of one anchor come in runs (a prim's instances are consecutive), so the runs are found with one
    comparison per neighbour pair and only the runs' anchors are grouped in Python.
    """
    k = len(anchors)
    if k == 0:
        return {}
    arr = np.array(anchors, dtype=object)
    starts = np.flatnonzero(np.concatenate([[True], arr[1:] != arr[:-1]]))
    ends = np.concatenate([starts[1:], [k]])
    runs: dict[str, list[np.ndarray]] = {}
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):  # loop over runs of one anchor
        runs.setdefault(anchors[a], []).append(np.arange(a, b, dtype=np.int64))
    return {anchor: np.concatenate(parts) for anchor, parts in runs.items()}


def _relative_paths(paths: np.ndarray, anchor: str) -> list[str]:
    """The paths relative to ``anchor`` (``Sdf.Path.MakeRelativePath``): descendants by slicing off its prefix."""
    prefix = anchor.rstrip("/") + "/"
    paths = paths.tolist()
    joined = "\n".join(paths)  # prim paths hold no newline: string operations over all of them at once
    if paths and joined.startswith(prefix) and joined.count("\n" + prefix) == len(paths) - 1:
        return joined.replace("\n" + prefix, "\n")[len(prefix):].split("\n")
    cut = len(prefix)  # some path is the anchor itself or outside it (rare): those by Sdf
    return [p[cut:] if p.startswith(prefix) else Sdf.Path(p).MakeRelativePath(Sdf.Path(anchor)).pathString
            for p in paths]


@usd_errors
def write_encoding(source: str | Path, out: str | Path, enc: Encoding, camera_prim: tuple[str, object] | None = None) -> None:
    """Write ``enc`` to a new layer at ``out`` that sublayers ``source``.

    ``camera_prim`` = (path, AutoCamera) also defines that camera in the layer.
    Written to a temporary file beside ``out`` and renamed, so a failure never
    leaves a partial file.
    """
    require_schema()
    source, out = Path(source), Path(out)
    if out.suffix not in (".usda", ".usdc", ".usd"):
        raise SceneError(f"output must end in .usda, .usdc or .usd: {out}")
    layer = Sdf.Layer.CreateAnonymous(out.suffix)
    layer.subLayerPaths.append(_relative_sublayer(source, out))
    _copy_time_metadata(source, layer)
    _copy_stage_metadata(source, layer)
    data = dict(layer.customLayerData)
    meta = {k: _typed(v) for k, v in enc.meta.with_frames(enc.frames).to_layer_dict().items()}
    meta["frames"] = Vt.DoubleArray([float(t) for t in enc.frames])  # typed even when empty
    data[META_PREFIX + enc.name] = meta
    layer.customLayerData = data
    layer.documentation = f"scenesem frameblock encoding '{enc.name}' of {source.name}"

    n = enc.bits
    frames = enc.frames
    by_anchor = _members_by_anchor(enc.anchors)
    blocks = [BlockLists.from_lists(b) for b in enc.blocks]
    objects = np.array(enc.objects, dtype=object)
    if camera_prim is not None:
        _define_camera(layer, camera_prim[0], camera_prim[1])
    schema_token = f"{API_NAME}:{enc.name}"
    u64, u32arr = Sdf.ValueTypeNames.UInt64, Sdf.ValueTypeNames.UIntArray
    with Sdf.ChangeBlock():
        for anchor, members in by_anchor.items():
            prim = Sdf.CreatePrimInLayer(layer, Sdf.Path(anchor))
            prim.specifier = Sdf.SpecifierOver
            prim.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=[schema_token]))
            nspec = Sdf.AttributeSpec(prim, attr_name(enc.name, ATTR_N), Sdf.ValueTypeNames.Int, variability=Sdf.VariabilityUniform)
            nspec.default = n
            is_own = objects[members] == anchor
            own, others = members[is_own], members[~is_own]
            if own.size:
                k = int(own[0])
                for c, fname in enumerate((ATTR_R, ATTR_G, ATTR_B)):
                    _set_samples(layer, prim, attr_name(enc.name, fname), u64, frames,
                                 [int(enc.codes[f, k, c]) for f in range(len(frames))])
                _set_samples(layer, prim, attr_name(enc.name, ATTR_BLOCKS), u32arr, frames,
                             [Vt.UIntArray.FromNumpy(np.ascontiguousarray(blocks[f][k], dtype=np.uint32))
                              for f in range(len(frames))])
            if others.size:
                paths_spec = Sdf.AttributeSpec(prim, attr_name(enc.name, ATTR_MEMBER_PATHS), Sdf.ValueTypeNames.StringArray,
                                               variability=Sdf.VariabilityUniform)
                paths_spec.default = Vt.StringArray(_relative_paths(objects[others], anchor))
                for c, fname in enumerate((ATTR_MEMBER_R, ATTR_MEMBER_G, ATTR_MEMBER_B)):
                    _set_samples(layer, prim, attr_name(enc.name, fname), Sdf.ValueTypeNames.UInt64Array, frames,
                                 [Vt.UInt64Array.FromNumpy(np.ascontiguousarray(enc.codes[f, others, c]))
                                  for f in range(len(frames))])
                cat, cnt = [], []
                for f in range(len(frames)):  # loop over frames
                    data, sizes = blocks[f].gather(others)
                    cat.append(Vt.UIntArray.FromNumpy(np.ascontiguousarray(data, dtype=np.uint32)))
                    cnt.append(Vt.IntArray.FromNumpy(sizes.astype(np.int32)))
                _set_samples(layer, prim, attr_name(enc.name, ATTR_MEMBER_BLOCKS), u32arr, frames, cat)
                _set_samples(layer, prim, attr_name(enc.name, ATTR_MEMBER_COUNTS), Sdf.ValueTypeNames.IntArray, frames, cnt)

    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=out.suffix, dir=out.parent)
    os.close(fd)
    try:
        if not layer.Export(tmp):
            raise SceneError(f"could not write {out}")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        # the sublayer path was computed for `out`, which lives in the same folder
        os.replace(tmp, out)
    except Exception:
        Path(tmp).unlink(missing_ok=True)
        raise


# ------------------------------------------------------------------- reading
@usd_errors
def list_encodings(stage: Usd.Stage) -> dict[str, EncodingMeta]:
    """Encodings described in the stage's layer stack: name -> description."""
    found: dict[str, EncodingMeta] = {}
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        for name, meta in _layer_encodings(layer).items():
            found.setdefault(name, meta)  # the strongest layer wins
    return found


def _layer_encodings(layer: Sdf.Layer) -> dict[str, EncodingMeta]:
    """Encodings described in one layer's customLayerData: name -> description."""
    found = {}
    for key, value in dict(layer.customLayerData).items():
        if not key.startswith(META_PREFIX):
            continue
        name = key[len(META_PREFIX):]
        try:
            found[name] = EncodingMeta.from_layer_dict(name, _plain(value))
        except (KeyError, TypeError, ValueError) as exc:
            raise SchemaError(
                f"{layer.identifier}: the description of encoding {name!r} is damaged ({type(exc).__name__}: {exc})"
            ) from None
    return found


def _pick_encoding(encs: dict[str, EncodingMeta], name: str | None, where: str) -> str:
    """The named encoding, or the only one; one-line SchemaErrors otherwise."""
    if not encs:
        raise SchemaError(f"{where} holds no frameblock encoding: run `scenesem encode` first")
    if name is None:
        if len(encs) > 1:
            raise SchemaError(f"{where} holds several encodings, choose one with --name: {', '.join(sorted(encs))}")
        return next(iter(encs))
    if name not in encs:
        raise SchemaError(f"{where} has no encoding named {name!r}; it has: {', '.join(sorted(encs))}")
    return name


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, str | bool | int | float) or value is None:
        return value
    try:
        return [_plain(v) for v in value]
    except TypeError:
        return value


def choose_encoding(stage: Usd.Stage, name: str | None) -> tuple[str, EncodingMeta]:
    """Pick the named encoding, or the only one; one-line errors otherwise."""
    encs = list_encodings(stage)
    name = _pick_encoding(encs, name, "the stage")
    require_schema()
    return name, encs[name]


def _encoding_layer(stage: Usd.Stage, name: str) -> Sdf.Layer:
    """The layer of the stage's layer stack that holds encoding ``name`` (the strongest that describes it)."""
    key = META_PREFIX + name
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        if key in layer.customLayerData:
            return layer
    raise SchemaError(f"the stage has no encoding named {name!r}")


def _anchor_paths(layer: Sdf.Layer, token: str) -> set[str]:
    """Paths of the prim specs of ``layer`` that apply ``token`` themselves (the encoding's anchors).

    The encoding is what ``encode`` wrote into its layer, at the anchors' own paths. On the
    composed stage the same opinions also reach every prim that references, inherits or
    specializes an anchor's namespace (an internal reference of a group holding anchors, e.g.
    a PointInstancer prototype that references the scene's own assets): those prims would
    carry the schema and the members' lists too, without being encoded objects.
    """
    found: set[str] = set()
    stack = list(layer.pseudoRoot.nameChildren)
    while stack:  # loop over the layer's prim specs: the anchors and the overs above them
        spec = stack.pop()
        api = spec.GetInfo("apiSchemas") if spec.HasInfo("apiSchemas") else None
        if api is not None and token in api.GetAddedOrExplicitItems():
            found.add(spec.path.pathString)
        stack.extend(spec.nameChildren)
    return found


class _LayerAttrs:
    """One anchor's encoding attributes as its layer holds them (time samples held like USD's, ints unblended)."""

    def __init__(self, layer: Sdf.Layer, path: str, name: str):
        self.layer, self.path, self.name = layer, Sdf.Path(path), name

    def spec_path(self, field_name: str) -> Sdf.Path:
        return self.path.AppendProperty(attr_name(self.name, field_name))

    def has(self, field_name: str) -> bool:
        spec = self.layer.GetAttributeAtPath(self.spec_path(field_name))
        return spec is not None and (spec.HasDefaultValue() or self.layer.GetNumTimeSamplesForPath(spec.path) > 0)

    def default(self, field_name: str):
        spec = self.layer.GetAttributeAtPath(self.spec_path(field_name))
        return spec.default if spec is not None and spec.HasDefaultValue() else None

    def samples(self, field_name: str, frames: list[float]) -> list:
        path = self.spec_path(field_name)
        out = []
        for t in frames:  # loop over the encoded frames
            v = self.layer.QueryTimeSample(path, float(t))
            if v is None:  # not written at this frame: the value held from the sample before (or after)
                found, lower, _ = self.layer.GetBracketingTimeSamplesForPath(path, float(t))
                v = self.layer.QueryTimeSample(path, lower) if found else self.default(field_name)
            out.append(v)
        return out


@usd_errors
def read_encoding(stage: Usd.Stage, name: str | None = None, with_blocks: bool = True) -> Encoding:
    """Read an encoding back from a stage.

    The objects are those of the anchors the encoding's own layer authors (see
    :func:`_anchor_paths`), in the stage's namespace order, with the values that layer
    holds: prims that compose an anchor's opinions through a reference, inherit or
    specialize are not objects of the encoding.

    Raises
    ------
    SchemaError
        No encoding, an ambiguous name, or the schema is not registered.
    """
    name, meta = choose_encoding(stage, name)
    frames = list(meta.frames)
    nf = len(frames)
    layer = _encoding_layer(stage, name)
    objects: list[str] = []
    anchors: list[str] = []
    code_parts: list[np.ndarray] = []  # (f, m, 3) per anchor
    block_parts: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in frames]  # per frame: (data, sizes)
    own = _anchor_paths(layer, f"{API_NAME}:{name}")
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimAllPrimsPredicate)):
        path = prim.GetPath().pathString
        if path not in own or prim.IsInstanceProxy():
            continue
        attrs = _LayerAttrs(layer, path, name)
        if attrs.has(ATTR_R):
            codes = np.zeros((nf, 1, 3), dtype=np.uint64)
            for c, fname in enumerate((ATTR_R, ATTR_G, ATTR_B)):
                codes[:, 0, c] = [int(v or 0) for v in attrs.samples(fname, frames)]
            objects.append(path)
            anchors.append(path)
            code_parts.append(codes)
            if with_blocks:
                for f, v in enumerate(attrs.samples(ATTR_BLOCKS, frames)):  # loop over frames
                    data = np.asarray(v if v is not None else [], dtype=np.uint32)
                    block_parts[f].append((data, np.array([data.size], dtype=np.int64)))
        rel = attrs.default(ATTR_MEMBER_PATHS)
        if rel is not None:
            rel = list(rel)
            m = len(rel)
            codes = np.zeros((nf, m, 3), dtype=np.uint64)
            for c, fname in enumerate((ATTR_MEMBER_R, ATTR_MEMBER_G, ATTR_MEMBER_B)):
                for f, v in enumerate(attrs.samples(fname, frames)):
                    codes[f, :, c] = np.asarray(v, dtype=np.uint64)
            objects.extend(_absolute_paths(rel, prim.GetPath()))
            anchors.extend([path] * m)
            code_parts.append(codes)
            if with_blocks:
                cats = attrs.samples(ATTR_MEMBER_BLOCKS, frames)
                cnts = attrs.samples(ATTR_MEMBER_COUNTS, frames)
                for f, (cat, cnt) in enumerate(zip(cats, cnts, strict=True)):  # loop over frames
                    block_parts[f].append((np.asarray(cat, dtype=np.uint32), np.asarray(cnt, dtype=np.int64)))
    codes = np.concatenate(code_parts, axis=1) if code_parts else np.zeros((nf, 0, 3), dtype=np.uint64)
    blocks = []
    if with_blocks:
        for parts in block_parts:  # loop over frames
            data = np.concatenate([d for d, _ in parts]) if parts else np.zeros(0, np.uint32)
            sizes = np.concatenate([c for _, c in parts]) if parts else np.zeros(0, np.int64)
            blocks.append(BlockLists(data, np.concatenate([[0], np.cumsum(sizes)])))
    return Encoding(name, meta, frames, tuple(objects), tuple(anchors), codes, blocks)


def _absolute_paths(rel: list[str], base) -> list[str]:
    """Member paths relative to the prim ``base`` (an Sdf.Path) as absolute paths: descendants by joining
    strings, ``.`` and paths with ``..`` (rare) by Sdf."""
    prefix = base.pathString.rstrip("/") + "/"
    joined = "\n".join(rel)  # member paths hold no newline: string operations over all of them at once
    if rel and not joined.startswith(".") and "\n." not in joined and "\n\n" not in joined and joined:
        return (prefix + joined.replace("\n", "\n" + prefix)).split("\n")
    return [prefix + rp if rp and not rp.startswith(".") else base.AppendPath(Sdf.Path(rp)).pathString
            if rp != "." else base.pathString for rp in rel]


def encoding_meta(layer_path: str | Path, name: str | None = None) -> EncodingMeta:
    """An encoding's description read from a layer file alone (no stage composition).

    Raises SchemaError when the layer holds no (or no such) encoding, SceneError
    when it cannot be read.
    """
    try:
        layer = Sdf.Layer.FindOrOpen(str(layer_path))
    except Tf.ErrorException:
        layer = None
    if layer is None:
        raise SceneError(f"cannot read the layer {layer_path}")
    encs = _layer_encodings(layer)
    return encs[_pick_encoding(encs, name, str(layer_path))]
