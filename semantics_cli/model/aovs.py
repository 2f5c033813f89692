"""The layout of scenesem's per-frame EXR: part names, channel names, header keys.

One multi-part OpenEXR per frame, one homogeneous part per pixel type (OpenImageIO
cannot write mixed uint/float parts exactly from Python):

``beauty`` (HALF, or FLOAT with ``--beauty-float``)
    ``R, G, B, A`` - the filtered path-traced image; A is the pixel's coverage.
``aux`` (FLOAT)
    ``Z`` - camera-space depth (distance along the view axis) of the pixel-centre
    primary hit, +inf for background; ``N.X, N.Y, N.Z`` - its world shading
    normal; ``albedo.R, .G, .B`` - the first-hit albedo averaged over the beauty's samples
    (filtered like the beauty: the denoiser's guide, also useful alone); ``mask_preview.R, .G, .B`` - the paper's shader colour
    ``code / (2**n - 1)`` (Appendix A) for viewing only, exact for n <= 24 (AOV kind
    ``preview``: written with the mask when asked for, as by default); with AOV kind ``motion``:
    ``flow_fwd.X, .Y`` and ``flow_bwd.X, .Y`` - where the pixel-centre hit's surface point is at
    t + step (forward) and t - step (backward), projected with that frame's camera, minus where it
    is at t, in pixels, x right, y down (:data:`FLOW_CONVENTION`, also in the part's header);
    ``flow_fwd.occluded``, ``flow_bwd.occluded`` - 1 where that point is hidden, off screen or
    behind the camera at t +/- step (see :mod:`semantics_cli.model.motion`).
``beauty_denoised`` (same pixel type as ``beauty``, only with ``--denoise``)
    ``R, G, B, A`` - the beauty denoised by Intel Open Image Denoise (guided by
    the first-hit albedo and normal of the beauty's samples); A is the beauty's.
``mask`` (UINT)
    ``mask.R, mask.G, mask.B`` - the exact r, g, b code of the object hit by the
    pixel-centre primary ray (one deterministic sample, never filtered). For
    n > 32 every channel is split into 32-bit words, low word first:
    ``mask.R0, mask.R1`` ...; ``id.object`` - object index + 1 (0 = background),
    named by the ``scenesem/idManifest`` header (JSON ``{"index": "prim path"}``).
``CryptoObject`` (FLOAT)
    Cryptomatte 1.2 ranks ``CryptoObject00.R/G/B/A`` ... (:data:`CRYPTO_RANKS` ranks), with the
    ``cryptomatte/<key>/...`` header attributes and a JSON manifest.

Every part carries the ``scenesem/*`` header keys below. This module is the one
definition of these names, of the AOV kinds a render may request
(:data:`AOV_KINDS`, by default :data:`DEFAULT_AOV_KINDS`) and of the Cryptomatte rank count (:data:`CRYPTO_RANKS`).
"""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np

PART_BEAUTY = "beauty"
PART_BEAUTY_DENOISED = "beauty_denoised"
PART_AUX = "aux"
PART_MASK = "mask"
PART_CRYPTO = "CryptoObject"
CRYPTO_LAYER = "CryptoObject"
CRYPTO_RANKS = 6

BEAUTY_CHANNELS = ("R", "G", "B", "A")
DEPTH_CHANNEL = "Z"
NORMAL_CHANNELS = ("N.X", "N.Y", "N.Z")
ALBEDO_CHANNELS = ("albedo.R", "albedo.G", "albedo.B")
PREVIEW_CHANNELS = ("mask_preview.R", "mask_preview.G", "mask_preview.B")
ID_CHANNEL = "id.object"
#: the motion AOV's channels in the ``aux`` part: forward then backward, each X, Y, occluded
FLOW_FWD_CHANNELS = ("flow_fwd.X", "flow_fwd.Y", "flow_fwd.occluded")
FLOW_BWD_CHANNELS = ("flow_bwd.X", "flow_bwd.Y", "flow_bwd.occluded")
MOTION_CHANNELS = FLOW_FWD_CHANNELS + FLOW_BWD_CHANNELS
#: The sign and axis convention of the flow channels (the ``scenesem/flowConvention`` header of the aux part).
FLOW_CONVENTION = (
    "pixels, x right, y down; flow_fwd = position at t+step minus position at t (forward: where the surface "
    "point seen through the pixel centre at t goes), flow_bwd = position at t-step minus position at t; "
    "occluded = 1 where the point is hidden, off screen or behind the camera at that time (flow 0 where it "
    "cannot be carried); Cycles Vector = (flow_bwd.X, -flow_bwd.Y, -flow_fwd.X, flow_fwd.Y) with y up; "
    "FSR/DLSS current-to-previous motion = flow_bwd (step 1)"
)

#: header keys (string/int attributes on every part)
H_VERSION = "scenesem/version"
H_ENCODING = "scenesem/encoding"
H_LAYER = "scenesem/encodedLayer"
H_FRAME = "scenesem/frame"
H_BITS = "scenesem/bits"
H_LAYOUT = "scenesem/layout"
H_COLS = "scenesem/cols"
H_ROWS = "scenesem/rows"
H_CAMERA = "scenesem/camera"
H_SPP = "scenesem/spp"
H_SEED = "scenesem/seed"
H_ID_MANIFEST = "scenesem/idManifest"
H_CODES_DIGEST = "scenesem/codesDigest"
#: provenance: what made the render (``render --resume`` keeps a frame only when all of it matches)
H_LAYER_DIGEST = "scenesem/encodedLayerSha256"
H_SOURCE_DIGEST = "scenesem/sourceSha256"  # the encoding's source scene (EncodingMeta.source_sha256)
H_RESOLUTION = "scenesem/resolution"
H_CONFORM = "scenesem/conform"
H_MAX_DEPTH = "scenesem/maxDepth"
H_CLAMP = "scenesem/clamp"
H_LIGHT_PATHS = "scenesem/lightPaths"  # caustic light paths per camera sample; render --resume only
H_MANIFOLD_NEE = "scenesem/manifoldNee"  # "1" when manifold NEE lit the beauty; render --resume only
H_FILTER = "scenesem/filter"
H_TRAVERSAL = "scenesem/traversal"  # the beauty's Embree traversal (robust | fast); render --resume only
H_AOVS = "scenesem/aovs"
H_SUBDIVISION = "scenesem/subdivision"  # how subdivision surfaces were refined (SubdivisionOptions.describe)
H_SUBDIVISION_LEVELS = "scenesem/subdivisionLevels"  # digest of the frame's levels per prim ('' when none)
#: the motion AOV: its step (time codes), the neighbour times the flow goes to ("held" outside the authored
#: range: that side's flow and occlusion are 0), the convention (:data:`FLOW_CONVENTION`)
H_MOTION_STEP = "scenesem/motionStep"
H_FLOW_FWD_TIME = "scenesem/flowFwdTime"
H_FLOW_BWD_TIME = "scenesem/flowBwdTime"
H_FLOW_CONVENTION = "scenesem/flowConvention"
#: JSON ``{"fwd": [[dx, dy] | null, ...], "bwd": [...]}`` per object of the id manifest: its world bounds'
#: centre projected at t +/- step minus at t, pixels (aux part, motion AOV)
H_BOUNDS_MOTION = "scenesem/boundsMotion"
FLOW_HELD = "held"
H_SCENESEM_VERSION = "scenesem/scenesemVersion"
#: header key -> the semantics JSON ``provenance`` field it fills
PROVENANCE_KEYS = {
    H_LAYER_DIGEST: "encoded_layer_sha256",
    H_LAYER: "encoded_layer",
    H_SOURCE_DIGEST: "source_sha256",
    H_ENCODING: "encoding",
    H_CAMERA: "camera",
    H_RESOLUTION: "resolution",
    H_CONFORM: "conform",
    H_SPP: "spp",
    H_MAX_DEPTH: "max_depth",
    H_SEED: "seed",
    H_CLAMP: "clamp",
    H_FILTER: "filter",
    H_AOVS: "aovs",
    H_SCENESEM_VERSION: "scenesem_version",
    H_CODES_DIGEST: "codes_digest",
}
#: JSON list of [path, path] pairs whose Cryptomatte IDs collide (CryptoObject part, only when any do)
H_CRYPTO_COLLISIONS = "scenesem/cryptomatteCollisions"

AOV_KINDS = ("beauty", "mask", "id", "depth", "normal", "albedo", "crypto", "preview", "motion")
#: What a render writes when not told (``albedo`` and ``motion`` are opt-in; ``--denoise`` computes the
#: albedo and writes it too).
#: ``preview`` (the float ``mask_preview`` channels, for looking at the mask in any EXR viewer) is in the
#: default set but not implied by ``mask``: a semantics-only job (``--aovs mask,id``) does not pay for
#: writing a second, float copy of the codes (as costly as tracing the mask rays at 1080p).
DEFAULT_AOV_KINDS = tuple(k for k in AOV_KINDS if k not in ("albedo", "motion"))
#: The EXR codecs ``render`` and ``run`` write with (``--compression``), all lossless: the mask, id and
#: Cryptomatte parts must stay exact. zip, the default, is read by every OpenEXR reader; zstd needs 3.5.
COMPRESSIONS = ("zip", "zips", "piz", "rle", "none", "zstd")
FORMAT_VERSION = 1


def mask_words(bits: int) -> int:
    """32-bit words per mask channel for ``bits`` bits."""
    return max(1, math.ceil(bits / 32))


def mask_channels(bits: int) -> tuple[str, ...]:
    """Channel names of the exact mask in the ``mask`` part, in R, G, B order."""
    w = mask_words(bits)
    if w == 1:
        return ("mask.R", "mask.G", "mask.B")
    return tuple(f"mask.{c}{k}" for c in "RGB" for k in range(w))


def split_words(codes: np.ndarray, bits: int) -> np.ndarray:
    """(h, w, 3) uint64 codes -> (h, w, 3 * words) uint32, low word first per channel."""
    codes = np.asarray(codes, dtype=np.uint64)
    w = mask_words(bits)
    if w == 1:
        return codes.astype(np.uint32)
    lo = (codes & np.uint64(0xFFFFFFFF)).astype(np.uint32)
    hi = (codes >> np.uint64(32)).astype(np.uint32)
    return np.stack([lo, hi], axis=-1).reshape(codes.shape[:-1] + (3 * w,))


def join_words(words: np.ndarray, bits: int) -> np.ndarray:
    """Inverse of :func:`split_words`: (h, w, 3 * words) uint32 -> (h, w, 3) uint64."""
    words = np.asarray(words)
    w = mask_words(bits)
    if w == 1:
        return words.astype(np.uint64)
    pairs = words.astype(np.uint64).reshape(words.shape[:-1] + (3, w))
    return pairs[..., 0] | (pairs[..., 1] << np.uint64(32))


def id_manifest_json(paths) -> str:
    """The ``scenesem/idManifest`` header value: ``{"<index>": "<path>"}``.

    The bytes of ``json.dumps({str(i): p ...}, separators=(",", ":"))``, built with json's own C string
    encoder mapped over the paths (no Python dictionary or loop per object: a million instances are a
    million entries).
    """
    encode = json.encoder.encode_basestring_ascii
    return "{" + ",".join(map('"{}":{}'.format, range(len(paths)), map(encode, paths))) + "}"


def id_manifest_of(attributes: dict) -> dict[int, str]:
    """The ``scenesem/idManifest`` header of a part read back: ``id.object - 1`` -> prim path.

    Raises
    ------
    ValueError
        The header is missing, or not a JSON object of integer keys to paths (the
        message says which; callers prefix the file).
    """
    text = attributes.get(H_ID_MANIFEST)
    if text is None:
        raise ValueError(f"the id.object AOV has no {H_ID_MANIFEST} header naming its objects")
    try:
        return {int(k): str(v) for k, v in json.loads(text).items()}
    except (TypeError, ValueError, AttributeError):
        raise ValueError(f"the {H_ID_MANIFEST} header is not a JSON object of index to path") from None


def codes_digest(codes: np.ndarray) -> str:
    """A short fingerprint of one frame's (k, 3) uint64 codes, to detect stale renders."""
    return hashlib.sha1(np.ascontiguousarray(codes, dtype=np.uint64).tobytes()).hexdigest()[:16]


def flow_time(value) -> float | None:
    """A motion header's time (``scenesem/motionStep``, ``flowFwdTime``, ``flowBwdTime``) as a float; None when
    absent, :data:`FLOW_HELD` (the neighbour lies outside the stage's range) or not a number."""
    if value is None or value == FLOW_HELD:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None
