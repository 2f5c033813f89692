"""A rendered frame as its EXR file's parts: the headers that say what made it, and the parts themselves.

Owns what ``scenesem render`` and ``run``'s tasks write per frame (see
:mod:`semantics_cli.model.aovs` for the layout):

* :func:`provenance` - the header attributes that say what made a render (the
  encoded layer's digest, encoding, camera, resolution, spp, max depth, seed,
  clamp, light paths, filter, traversal, AOVs, version, the motion step), which ``--resume``
  compares (:func:`stale_reason`);
* :func:`build_parts` - a ``RenderResult`` (and the frame's codes, the denoised
  beauty, the motion arrays) into the ``beauty``, ``beauty_denoised``, ``aux``,
  ``mask`` and ``CryptoObject`` parts;
* :func:`crypto_collisions` / :func:`collision_warning` - Cryptomatte ID
  collisions among the objects, named in the Cryptomatte part and a warning.

The render job itself (plan, session, sequence) is :mod:`semantics_cli.pipeline.render`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from semantics_cli.model import aovs
from semantics_cli.model.subdiv.levels import levels_digest

if TYPE_CHECKING:
    from semantics_cli.pipeline.render import RenderJobConfig, RenderPlan

__all__ = ["build_parts", "collision_warning", "crypto_collisions", "provenance", "stale_reason"]


def provenance(plan: RenderPlan, cfg: RenderJobConfig) -> dict:
    """The header attributes that say what made a render (all but the frame and its codes).

    A kept frame (``--resume``) must carry every one of them unchanged.
    """
    from semantics_cli import __version__

    return {
        aovs.H_VERSION: aovs.FORMAT_VERSION,
        aovs.H_CAMERA: plan.camera,
        aovs.H_SPP: int(cfg.spp),
        aovs.H_SEED: str(int(cfg.seed)),
        aovs.H_LAYER: Path(cfg.scene).name,
        aovs.H_LAYER_DIGEST: plan.layer_digest,
        aovs.H_RESOLUTION: f"{plan.width}x{plan.height}",
        aovs.H_CONFORM: plan.conform,
        aovs.H_MAX_DEPTH: int(cfg.max_depth),
        aovs.H_CLAMP: repr(float(cfg.clamp)),
        aovs.H_LIGHT_PATHS: repr(float(cfg.light_paths)),
        aovs.H_MANIFOLD_NEE: "1" if cfg.manifold_nee else "0",
        aovs.H_FILTER: str(cfg.filter),
        aovs.H_TRAVERSAL: str(cfg.traversal),
        aovs.H_AOVS: ",".join(cfg.aovs),
        aovs.H_SCENESEM_VERSION: __version__,
        aovs.H_SUBDIVISION: plan.subdivision.describe(),
        **({aovs.H_MOTION_STEP: repr(float(cfg.motion_step))} if "motion" in cfg.aovs else {}),
    }


def _headers(plan: RenderPlan, cfg: RenderJobConfig, t: float, objects, codes, levels=None) -> dict:
    h: dict = {
        **provenance(plan, cfg),
        aovs.H_FRAME: repr(float(t)),  # a string: EXR attributes from Python are float32 at best
        aovs.H_SUBDIVISION_LEVELS: levels_digest(levels or {}),
    }
    if plan.encoding is not None:
        m = plan.encoding.meta
        h.update({
            aovs.H_ENCODING: plan.encoding.name,
            aovs.H_SOURCE_DIGEST: str(m.source_sha256 or ""),
            aovs.H_BITS: m.bits,
            aovs.H_LAYOUT: m.layout,
            aovs.H_COLS: m.cols,
            aovs.H_ROWS: m.rows,
        })  # fmt: skip
    if codes is not None:
        h[aovs.H_CODES_DIGEST] = aovs.codes_digest(codes)
    return h


def crypto_collisions(objects) -> list[tuple[str, str]]:
    """Pairs of object paths whose Cryptomatte IDs are equal (MurmurHash3 collisions).

    Parameters
    ----------
    objects : sequence of str
        The render's object paths.

    Returns
    -------
    list of (str, str)
        Every colliding pair once; usually empty (about 1.2 % of 10,000-name tables hold one).
    """
    from semantics_cli.io import cryptomatte

    return cryptomatte.collisions(list(objects))


def collision_warning(a: str, b: str) -> str:
    """The one-line warning naming two colliding objects."""
    from semantics_cli.io import cryptomatte

    hex_id = cryptomatte.float_to_hex(cryptomatte.id_float([a]))[0]
    return (f"Cryptomatte IDs collide: {a} and {b} both hash to {hex_id}, so the {aovs.CRYPTO_LAYER} layer "
            f"cannot tell them apart (the mask and id.object AOVs can)")


def build_parts(result, plan: RenderPlan, cfg: RenderJobConfig, t: float, objects, codes, collisions=None,
                denoised=None, motion=None, levels=None):
    """Turn a RenderResult into the EXR parts of :mod:`semantics_cli.model.aovs`.

    ``denoised`` (h, w, 3) float32, when given, becomes the ``beauty_denoised`` part (alpha: the beauty's).
    ``motion`` (a :class:`semantics_cli.pipeline.motion.MotionArrays`), when given, adds the flow channels
    to the ``aux`` part, and its neighbour times and convention to the headers.
    ``levels``: the frame's ``FrameScene.subdivision_levels`` (their digest goes into the header).

    ``collisions`` are the Cryptomatte ID collisions among ``objects``
    (:func:`crypto_collisions`, computed when None); they are named in the
    Cryptomatte part's ``scenesem/cryptomatteCollisions`` header (JSON list of pairs).
    """
    from semantics_cli.io import cryptomatte
    from semantics_cli.io.cryptomatte_layers import cryptomatte_attributes, cryptomatte_part_channels
    from semantics_cli.io.exr import ExrPart

    want = set(cfg.aovs)
    head = _headers(plan, cfg, t, objects, codes, levels)
    if motion is not None:
        head[aovs.H_FLOW_FWD_TIME] = aovs.FLOW_HELD if motion.fwd_time is None else repr(float(motion.fwd_time))
        head[aovs.H_FLOW_BWD_TIME] = aovs.FLOW_HELD if motion.bwd_time is None else repr(float(motion.bwd_time))
    parts = []
    if "beauty" in want:
        beauty = np.ascontiguousarray(result.beauty, dtype=np.float32)
        parts.append(ExrPart(aovs.PART_BEAUTY, aovs.BEAUTY_CHANNELS, beauty if cfg.beauty_float else beauty.astype(np.float16),
                             "float" if cfg.beauty_float else "half", dict(head)))
    if denoised is not None:
        rgba = np.concatenate([denoised, result.beauty[..., 3:]], axis=-1).astype(np.float32)
        parts.append(ExrPart(aovs.PART_BEAUTY_DENOISED, aovs.BEAUTY_CHANNELS,
                             rgba if cfg.beauty_float else rgba.astype(np.float16),
                             "float" if cfg.beauty_float else "half", dict(head)))
    aux_channels: list[str] = []
    aux_planes: list[np.ndarray] = []
    if "depth" in want:
        aux_channels.append(aovs.DEPTH_CHANNEL)
        aux_planes.append(result.depth[..., None])
    if "normal" in want:
        aux_channels.extend(aovs.NORMAL_CHANNELS)
        aux_planes.append(result.normal)
    if ("albedo" in want or cfg.denoise) and result.albedo is not None:  # with --denoise: the guide it used
        aux_channels.extend(aovs.ALBEDO_CHANNELS)
        aux_planes.append(result.albedo)
    bits = plan.encoding.bits if plan.encoding is not None else 0
    with_mask = "mask" in want and codes is not None
    # Every mask/id pixel is a function of its centre object alone, so each part's per-object row is
    # computed once ((k + 1) rows, the last for the background) and the image is one gather of them.
    oid = np.asarray(result.object_id)
    rows = np.where(oid < 0, len(objects), oid).astype(np.intp) if oid.size else oid.astype(np.intp)
    if with_mask:
        table = np.zeros((len(objects) + 1, 3), dtype=np.uint64)
        table[:-1] = np.asarray(codes, dtype=np.uint64)
        if "preview" in want:
            aux_channels.extend(aovs.PREVIEW_CHANNELS)
            preview = (table.astype(np.float64) / float(2**bits - 1)).astype(np.float32)
            aux_planes.append(np.take(preview, rows, axis=0))
    aux_head = dict(head)
    if motion is not None:
        aux_channels.extend(aovs.MOTION_CHANNELS)
        aux_planes.append(motion.planes())
        aux_head[aovs.H_FLOW_CONVENTION] = aovs.FLOW_CONVENTION
        aux_head[aovs.H_BOUNDS_MOTION] = motion.bounds_json()
    if aux_channels:
        aux = aux_planes[0] if len(aux_planes) == 1 else np.concatenate(aux_planes, axis=-1)
        aux = np.ascontiguousarray(aux, dtype=np.float32)
        parts.append(ExrPart(aovs.PART_AUX, tuple(aux_channels), aux, "float", aux_head))
    uint_channels: list[str] = []
    uint_columns: list[np.ndarray] = []
    if with_mask:
        uint_channels.extend(aovs.mask_channels(bits))
        uint_columns.append(aovs.split_words(table, bits))
    if "id" in want or with_mask:
        uint_channels.append(aovs.ID_CHANNEL)
        ids = np.arange(1, len(objects) + 2, dtype=np.int64)
        ids[-1] = 0  # background
        uint_columns.append(ids.astype(np.uint32)[:, None])
    if uint_channels:
        mh = dict(head)
        mh[aovs.H_ID_MANIFEST] = aovs.id_manifest_json(objects)
        per_object = np.ascontiguousarray(np.concatenate(uint_columns, axis=-1), dtype=np.uint32)
        data = np.take(per_object, rows, axis=0)
        parts.append(ExrPart(aovs.PART_MASK, tuple(uint_channels), data, "uint", mh))
    if "crypto" in want and result.crypto_ids is not None:
        names = list(objects)
        id_floats = cryptomatte.id_float(names) if names else np.zeros(0, np.float32)
        obj = result.crypto_ids
        ids = np.where(obj >= 0, id_floats[np.clip(obj, 0, max(len(names) - 1, 0))] if names else 0.0, 0.0)
        ranks = obj.shape[-1]
        planes = np.zeros(obj.shape[:2] + (2 * ranks,), dtype=np.float32)
        planes[..., 0::2] = ids
        planes[..., 1::2] = result.crypto_coverage
        ch = cryptomatte_part_channels(aovs.CRYPTO_LAYER, ranks)
        # pad to whole RGBA layers
        if len(ch) > planes.shape[-1]:
            planes = np.concatenate([planes, np.zeros(planes.shape[:2] + (len(ch) - planes.shape[-1],), np.float32)], -1)
        attrs = dict(head)
        attrs.update(cryptomatte_attributes(aovs.CRYPTO_LAYER, names))
        pairs = crypto_collisions(names) if collisions is None else collisions
        if pairs:
            attrs[aovs.H_CRYPTO_COLLISIONS] = json.dumps([list(p) for p in pairs], separators=(",", ":"))
        parts.append(ExrPart(aovs.PART_CRYPTO, tuple(ch), np.ascontiguousarray(planes), "float", attrs))
    return parts


def stale_reason(head: dict, plan: RenderPlan, cfg: RenderJobConfig, t: float, codes) -> str | None:
    """Why an existing render's header does not match what this render would write (None: it matches).

    Compares the frame, every provenance attribute (:func:`provenance`: layer digest,
    encoding, camera, resolution, spp, max depth, seed, clamp, light paths, filter, traversal, AOVs, version)
    and the frame's codes digest.
    """
    try:
        frame = float(head.get(aovs.H_FRAME, "nan"))
    except (TypeError, ValueError):
        frame = float("nan")
    if not abs(frame - t) <= 1e-9:
        return "another frame"
    want = dict(provenance(plan, cfg))
    if plan.encoding is not None:
        want[aovs.H_ENCODING] = plan.encoding.name
        want[aovs.H_SOURCE_DIGEST] = str(plan.encoding.meta.source_sha256 or "")
    if codes is not None:
        want[aovs.H_CODES_DIGEST] = aovs.codes_digest(codes)
    for key, value in want.items():  # a dozen keys
        if str(head.get(key)) != str(value):
            return f"{key.split('/', 1)[-1]} {head.get(key)!r} != {value!r}"
    return None
