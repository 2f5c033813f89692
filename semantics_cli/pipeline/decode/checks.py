"""Checks that catch a broken render: wrong provenance, erased objects, swapped frames.

The block-level checks of :mod:`~semantics_cli.pipeline.decode.verify` prove that every
object pixel lies in a block its code claims; they cannot see pixels that are *not*
there. These checks do, each adding one failure line and its prims / blocks to the
JSON ``verification``:

* provenance (``verification.provenance``): the render's header names the SHA-256 of
  the encoded layer it was rendered from and the digest of the frame's codes; a render
  of another encoding, or of another version of the scene (re-encoded, so another
  layer), fails.
* erased (``verification.erased``, ``--method visible`` encodings cast with one ray per
  pixel): every block of an object's exact ``:blocks`` holds at least one pixel
  centre whose primary ray hits the object; such a block without any of the object's
  pixels fails.
* re-cast (``verification.recast``, every stage decode with a mask AOV): a fixed
  sample of :data:`RECAST_SAMPLES` pixel centres is traced again through the stage
  (the renderer's camera and primary-hit pass, Embree) and the object hit is compared
  with the pixel's code. More than :func:`recast_tolerance` mismatches fail (an
  erased or painted-over object, a frame swapped with another of a moving scene).
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numpy as np

from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model import aovs
from semantics_cli.model.camera import Camera
from semantics_cli.model.encoding import BlockLists
from semantics_cli.model.scene import FrameScene
from semantics_cli.pipeline.semantics.model import LIST_CAP, BlockPairs, Verification, capped

#: Pixel centres re-cast per frame (deterministic sample, the same for every frame of a size).
RECAST_SAMPLES = 4096


def recast_tolerance(n: int) -> int:
    """Mismatching re-cast samples a frame may have and still verify: 0.1 % of them, at least 2.

    Honest renders measure 0 (the same rays through the same accelerator); the slack is for a
    silhouette pixel whose hit flips between float32 BVH builds.
    """
    return max(2, n // 1000)


def provenance_of(attrs: dict) -> dict | None:
    """The semantics JSON ``provenance`` of a render from its ``scenesem/*`` header (None: foreign file)."""
    if not attrs or aovs.H_LAYER_DIGEST not in attrs:
        return None
    out = {}
    for key, field in aovs.PROVENANCE_KEYS.items():  # a dozen keys
        v = attrs.get(key)
        if v is not None:
            try:
                if field in ("spp", "max_depth", "seed"):
                    v = int(v)
                elif field == "clamp":
                    v = float(v)
                    v = v if math.isfinite(v) else None
                elif field == "aovs":
                    v = [a for a in str(v).split(",") if a]
                else:
                    v = str(v)
            except (TypeError, ValueError):  # a foreign or damaged header value: not known
                v = None
        out[field] = v
    return out


def check_provenance(ver: Verification, attrs: dict, layer_digest: str | None, source_digest: str | None,
                     codes_match: bool | None) -> None:
    """Fail a render made from another version of the scene, another encoding, or with other codes.

    * the header's source-scene digest differs from the encoding's: another version of the scene;
    * the frame's codes digest differs: another encoding (or frame);
    * the encoded-layer digest differs while both of those match: the layer was re-encoded
      since (e.g. frames added by a batch run), this frame's codes are unchanged: a note.
      Without a source digest in the header, a layer mismatch fails.
    """
    got = attrs.get(aovs.H_LAYER_DIGEST)
    src = attrs.get(aovs.H_SOURCE_DIGEST) or None
    rec = {"render_layer_sha256": got, "layer_sha256": layer_digest,
           "layer_match": None if got is None or layer_digest is None else got == layer_digest,
           "source_match": None if src is None or not source_digest else src == source_digest,
           "codes_match": codes_match}
    ver.provenance = rec
    if rec["source_match"] is False:
        ver.failures.append(
            f"the render was made from another version of the scene (source sha256 {src[:12]}..., the "
            f"encoding's is {source_digest[:12]}...): render it again"
        )
    if codes_match is False:
        ver.failures.append("the render's codes digest differs from the encoding's at this frame: "
                            "it was rendered from another encoding or frame")
    if rec["layer_match"] is False and not ver.failures:
        if rec["source_match"] and codes_match:
            ver.notes.append("the encoded layer was re-encoded after this render (same scene, same codes at "
                             "this frame)")
        else:
            ver.failures.append(
                f"the render was made from another encoded layer (sha256 {got[:12]}..., this one is "
                f"{layer_digest[:12]}...): another encoding or version of the scene; render it again"
            )


def check_erased(ver: Verification, pairs: BlockPairs, exact: list[np.ndarray] | None, k: int, paths: tuple,
                 unsure=()) -> None:
    """``--method visible`` (one ray per pixel): a block of ``:blocks`` without any of the object's pixels fails.

    ``unsure``: objects whose pixels cannot be attributed to them alone (they share their code with
    another object and the render has no id AOV); they are not checked.
    """
    if exact is None:
        return
    lists = BlockLists.from_lists(exact)  # the encoding's own flat lists, or per-object arrays
    owner, blocks = lists.owners(), lists.data.astype(np.int64)
    if len(unsure):
        keep = ~np.isin(owner, np.asarray(list(unsure), dtype=np.int64))
        owner, blocks = owner[keep], blocks[keep]
    if k == 0 or owner.size == 0:
        ver.erased = {"blocks": 0, **capped([], 0)}
        return
    ekeys = owner + blocks * k
    vis = pairs.block[pairs.pixels > 0] * k + pairs.obj[pairs.pixels > 0]
    empty = ekeys[~np.isin(ekeys, vis)]
    obj = empty % k
    counts = np.bincount(obj, minlength=k)
    bad = np.flatnonzero(counts)
    items = [{"index": int(i), "path": paths[i], "block_count": int(counts[i]),
              "blocks": (empty[obj == i] // k)[:LIST_CAP].tolist()} for i in bad[:LIST_CAP].tolist()]  # capped
    ver.erased = {"blocks": int(empty.size), **capped(items, int(bad.size))}
    if empty.size:
        names = ", ".join(str(paths[i]) for i in bad[:3].tolist())
        ver.failures.append(
            f"{int(empty.size)} blocks of {int(bad.size)} objects' exact :blocks show none of their pixels "
            f"(erased from the render?): {names}{' ...' if bad.size > 3 else ''}"
        )


def cast_pixel_centres(frame: FrameScene, camera: Camera, accel, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Object hit by the primary ray through each continuous pixel coordinate (-1: none), (n,) int32.

    :func:`semantics_cli.render.integrator.primary_hits`, with the accelerator's
    object-only query when it has one (the same hits as its ``intersect``, which
    the mask pass relies on too, without the barycentrics and normals).
    """
    from semantics_cli.render.camera import rays_through
    from semantics_cli.render.integrator import primary_hits

    if not hasattr(accel, "closest_objects"):
        return primary_hits(frame, camera, accel, px, py)
    if accel.frame is not frame:
        accel.update(frame)
    px = np.asarray(px, dtype=np.float64).ravel()
    py = np.asarray(py, dtype=np.float64).ravel()
    rays = rays_through(camera, px, py, np.zeros(px.shape[0], dtype=np.int64))
    return np.asarray(accel.closest_objects(rays.origins, rays.directions, rays.tmax), dtype=np.int32)


@dataclass
class Recaster:
    """Re-casts a fixed sample of pixel centres through the stage, one accelerator for the sequence."""

    samples: int = RECAST_SAMPLES
    accel: object | None = None

    def sample(self, width: int, height: int) -> np.ndarray:
        """Flat pixel indices of the sample (sorted, without repeats; every pixel when the image is small)."""
        n = width * height
        if n <= self.samples:
            return np.arange(n, dtype=np.int64)
        rng = np.random.default_rng(0x5CE5E)
        return np.sort(rng.choice(n, size=self.samples, replace=False)).astype(np.int64)

    def check(self, ver: Verification, frame: FrameScene, camera: Camera, grid: BlockGrid,
              pixel_codes: np.ndarray, codes: np.ndarray, table_of_frame: np.ndarray, paths: tuple,
              own: bool = True, traced: tuple | None = None) -> float:
        """Compare the re-cast hits with the render's codes; returns the seconds taken.

        ``traced``: ``(frame, camera, accelerator)`` as the renderer traced this frame in this
        process (``recentre(frame, camera, trace_origin(frame))`` and an accelerator updated to it),
        reused instead of building another accelerator for the frame (the same hits).

        ``own``: the pixels are scenesem's exact mask AOV (its pixel-centre primary rays), so
        mismatches beyond :func:`recast_tolerance` fail. Another renderer's mask image samples
        and filters pixels its own way: its mismatches are a note.
        """
        from semantics_cli.render import make_accelerator
        from semantics_cli.render.recentre import recentre, trace_origin

        t0 = _time.perf_counter()
        pix = self.sample(grid.width, grid.height)
        y, x = np.divmod(pix, grid.width)
        if traced is not None:  # the render's own (recentred frame, camera, accelerator) of this frame
            frame_t, cam, accel = traced
        else:
            frame_t, cam = recentre(frame, camera, trace_origin(frame))
            if self.accel is None:
                self.accel = make_accelerator()
            accel = self.accel
        hit = cast_pixel_centres(frame_t, cam, accel, x + 0.5, y + 0.5).astype(np.int64)
        table = np.where(hit >= 0, table_of_frame[np.maximum(hit, 0)], -1)
        want = np.zeros((pix.size, 3), dtype=np.uint64)
        ok = table >= 0
        want[ok] = codes[table[ok]]
        got = pixel_codes.reshape(-1, 3)[pix]
        bad = np.flatnonzero(np.any(want != got, axis=1))
        tol = recast_tolerance(pix.size)
        lost = table[bad]
        lost = lost[lost >= 0]
        objs, counts = np.unique(lost, return_counts=True)
        order = np.argsort(-counts, kind="stable")
        items = [{"index": int(i), "path": paths[i], "samples": int(c)}
                 for i, c in zip(objs[order][:LIST_CAP].tolist(), counts[order][:LIST_CAP].tolist(), strict=True)]
        ver.recast = {"samples": int(pix.size), "mismatches": int(bad.size), "tolerance": int(tol),
                      "pixels": [[int(v) for v in p] for p in np.stack([x[bad], y[bad]], 1)[:LIST_CAP].tolist()],
                      **capped(items, int(objs.size))}
        if bad.size > tol and not own:
            ver.notes.append(f"{int(bad.size)} of {int(pix.size)} re-cast pixel centres show another object than "
                             "this image (another renderer's sampling: not checked)")
        elif bad.size > tol:
            names = ", ".join(str(it["path"]) for it in items[:3])
            ver.failures.append(
                f"{int(bad.size)} of {int(pix.size)} re-cast pixel centres show another object than the stage "
                f"puts there (tolerance {tol}; a swapped frame or an erased object?)"
                + (f": {names}" if names else "")
            )
        return _time.perf_counter() - t0
