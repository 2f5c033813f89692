"""Peak memory of encode, render and decode, estimated from cheap counts before any work starts.

Numbers in, bytes out: this module knows nothing of USD or Embree. The counts
(:class:`GeometryCounts`) come from the stage's object table and its source prims
(:meth:`semantics_cli.usd.stage.StageScene.geometry_counts`), read before a frame's
triangles are flattened; the image size, AOVs, samples and workers from the
command's options. Each estimate is the sum of named terms (:class:`MemoryEstimate`):

``base``
    The interpreter with pxr, numpy, Embree, OpenImageIO and the compiled kernels
    imported, per process kind.
``objects``
    Per object: the object table (paths, anchors), its per-frame arrays
    (transforms, bounds, codes, exact block lists) and what is written per object.
``geometry``
    The frame's world-space triangles after instancing and refinement
    (:func:`frame_geometry`: a flattened source's every copy, an instanced source's
    prototype once), as the FrameScene and the reader's cache of static objects hold
    them, at the peak of building them.
``instances``
    Per instanced copy (``FrameScene.instances``): its transforms as the reader, the
    instance table, Embree's instance array and the coverage's bounds hold them.
``bvh``
    The accelerator: Embree's triangle soup, the per-triangle shading table and
    Embree's robust BVH, for the processes that trace rays.
``work``
    What a process builds per triangle while it works: the exact coverage's
    camera-space triangles and clipping (encode), the recentred copy and the
    shading table's temporaries (render), the unoccluded spans and the re-cast (decode).
``frame buffers``
    Per pixel: the mask/id pass, the film and the EXR parts (render), the block image
    and rays (encode ``visible``), the parts read back and the attribution (decode).
``motion``
    With the motion AOV: the neighbouring frames held beside the frame and the flow.
``textures``
    The decoded texels of the textures the materials sample: their mip pyramids as the
    per-process texture cache stores them, at most its budget (0 when every material
    is a constant).

Beside the estimates, the two reads of what the machine has (:func:`physical_memory`,
for ``--max-memory``'s default; :func:`available_memory`, for the last-resort guard
before a frame is flattened), plain ``os``/``/proc`` reads with no project import.

The coefficients were measured (``ru_maxrss`` of child processes) on PointInstancers
of balls and of cubes at 640x360 and 1920x1080 (README, *Memory*), and
``tests/test_memory.py`` checks the estimate against the measured peak of a small and a
large scene (within 30 %).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

MIB = 1 << 20
GIB = 1 << 30

#: Default ``--max-memory``: this share of the machine's physical memory (per worker in ``run``).
DEFAULT_LIMIT_SHARE = 0.8

# ---------------------------------------------------------------- coefficients (bytes)
#: Imports and interpreter, per process kind.
BASE = {"encode": 226 * MIB, "render": 265 * MIB, "decode": 310 * MIB, "worker": 230 * MIB}
#: The resident set of a process that has only imported the libraries (``scenesem --version``: pxr, numpy, numba,
#: Embree, OpenImageIO) on the machine ``BASE`` was measured on. Freshly installed libraries can show more resident
#: pages for the same imports (measured: 172 MiB against 103 in a venv made minutes before, the same wheels: the
#: kernel maps a freshly written file's page cache in larger pieces), which a count of the scene cannot know; the
#: tests measure that term where they run and compare the rest.
IMPORT_RSS = 103 * MIB
#: The path tracer's kernels and state beyond the mask pass (render with the beauty AOV).
BEAUTY_BASE = 90 * MIB
#: FrameScene + the static-object cache, per flattened vertex / triangle / authored polygon edge.
GEOMETRY_PER_VERTEX = 96
GEOMETRY_PER_TRIANGLE = 59
GEOMETRY_PER_EDGE = 20
#: Building a frame holds the groups' copies and their concatenation at once.
GEOMETRY_BUILD_PEAK = 1.7
#: Embree soup (float32), primitive tables, shading table and the robust BVH, per triangle.
BVH_PER_TRIANGLE = 300
#: The accelerator of a process that only hands frames to workers: soup and shading table, no BVH.
SOUP_PER_TRIANGLE = 160
#: Per-triangle working memory of each process kind (measured remainder).
WORK_PER_TRIANGLE = {"encode": 316, "encode-visible": 74, "render": 155, "decode": 336, "worker": 130}
#: Per instanced copy, per process kind: the reader's placement (float64 transform, bounds), the surface
#: table's instance rows, Embree's instance array (render, decode), the coverage's projected bounds and split
#: tree (encode), the unoccluded counts (decode), on top of :data:`PER_OBJECT`. Measured (``ru_maxrss``) on
#: PointInstancers of 2,000 .. 300,000 balls at 320x180 (the slope between them); decode's per-copy record is
#: :data:`DECODE_PER_COPY`, in place of :data:`PER_OBJECT`'s.
PER_INSTANCE = {"encode": 450, "render": 850, "decode": 0, "worker": 850}
#: Decode's record of an instanced copy: 5 kB (re-measured 2026-12-24: decode peaks of 348 / 454 / 596 MiB for
#: 2,000 / 20,000 / 60,000 instanced balls at 320x180, ``--cutoff 0.1``, slopes of 5.9 and 3.6 kB a copy), where a
#: separate prim's is :data:`PER_OBJECT`'s 11 kB (re-measured once ``shares_code_with`` stopped growing with the
#: square of a code's group; 11 kB a copy put the 20,000-copy decode 34 % above its peak, the 60,000 one 58 %).
DECODE_PER_COPY = 5000
#: A render that hands frames to pool workers pickles the frame for them, per triangle.
POOL_SEND_PER_TRIANGLE = 270
#: Per object (decode: the semantics document, its Python objects and JSON text, dominate).
PER_OBJECT = {"encode": 1200, "render": 600, "decode": 11000, "worker": 300}
#: Per pixel: encode ``visible`` (block image, rays), the mask/id pass and its EXR part, the beauty film
#: and its parts (on top of the mask pass), decode (parts read back, runs, attribution).
PER_PIXEL = {"encode": 0, "encode-visible": 42, "render": 66, "beauty": 161, "decode": 75, "worker": 24}
#: The motion AOV: the neighbours' frames it holds beside the frame (forward and backward, without the build
#: peak) and its per-pixel flow and the neighbours' pixel-centre hits. Derived from the arrays, not measured.
MOTION_NEIGHBOURS = 2
MOTION_PER_PIXEL = 64


@dataclass(frozen=True)
class GeometryCounts:
    """Cheap counts of one frame's geometry: per group of objects sharing a source and a placement.

    Attributes
    ----------
    triangles, vertices, edges : (g,) int64
        The source's own triangles, vertices and authored polygon edges (before any copy).
    copies : (g,) int64
        How many objects draw the source (instances of a PointInstancer or native instances).
    objects : int
        Entries of the object table.
    texture_bytes : int
        Decoded texels of the textures the materials sample.
    instanced : (g,) bool
        The group's copies stay instanced (``FrameScene.instances``: the source's triangles once, a
        transform per copy); False: flattened into the soup.
    """

    triangles: np.ndarray
    vertices: np.ndarray
    edges: np.ndarray
    copies: np.ndarray
    objects: int
    texture_bytes: int = 0
    instanced: np.ndarray | None = None

    @classmethod
    def of(cls, triangles, vertices, edges, copies, objects: int, texture_bytes: int = 0,
           instanced=None) -> GeometryCounts:
        def arr(a):
            return np.asarray(a, dtype=np.int64).reshape(-1)

        tris = arr(triangles)
        inst = (np.zeros(tris.shape[0], dtype=bool) if instanced is None
                else np.asarray(instanced, dtype=bool).reshape(-1))
        return cls(tris, arr(vertices), arr(edges), arr(copies), int(objects), int(texture_bytes), inst)

    @property
    def instanced_copies(self) -> int:
        """Copies drawn as instances (not flattened)."""
        if self.instanced is None:
            return 0
        return int(self.copies[self.instanced].sum())


def frame_geometry(counts: GeometryCounts) -> tuple[int, int, int]:
    """(triangles, vertices, edges) a frame holds: a flattened group's every copy in the soup, an instanced
    group's source once (its copies are counted by :func:`instance_bytes`).

    The one place that says how instancing is stored.
    """
    c = counts.copies
    if counts.instanced is not None:
        c = np.where(counts.instanced, np.minimum(c, 1), c)
    return int((counts.triangles * c).sum()), int((counts.vertices * c).sum()), int((counts.edges * c).sum())


def decode_object_bytes(counts: GeometryCounts) -> int:
    """Bytes of decode's per-object records: :data:`PER_OBJECT`'s for separate prims, :data:`DECODE_PER_COPY`
    for instanced copies (``decode``, and a ``run`` task's decode)."""
    return PER_OBJECT["decode"] * (counts.objects - counts.instanced_copies) + DECODE_PER_COPY * counts.instanced_copies


def instance_bytes(kind: str, counts: GeometryCounts) -> int:
    """Bytes a process of ``kind`` holds for the instanced copies (:data:`PER_INSTANCE`)."""
    return PER_INSTANCE[kind] * counts.instanced_copies


def geometry_bytes(counts: GeometryCounts) -> int:
    """Bytes of the flattened frame (FrameScene + static cache) at the peak of building it."""
    t, v, e = frame_geometry(counts)
    held = GEOMETRY_PER_VERTEX * v + GEOMETRY_PER_TRIANGLE * t + GEOMETRY_PER_EDGE * e
    return int(GEOMETRY_BUILD_PEAK * held)


@dataclass
class MemoryEstimate:
    """One process's estimated peak, as named terms (bytes)."""

    process: str
    terms: dict[str, int] = field(default_factory=dict)
    #: processes of this kind running at once (render's pool workers)
    count: int = 1

    @property
    def total(self) -> int:
        return int(sum(self.terms.values()))

    def describe(self) -> str:
        """``1.3 GiB (base 0.22, geometry 0.50, bvh 0.48, frame buffers 0.06)``, terms in GiB."""
        parts = ", ".join(f"{k} {v / GIB:.2f}" for k, v in self.terms.items() if v)
        times = f"{self.count} x " if self.count > 1 else ""
        return f"{self.process}: {times}{format_size(self.total)} ({parts})"

    def to_dict(self) -> dict:
        return {"process": self.process, "count": self.count, "bytes": self.total, "terms": dict(self.terms)}


@dataclass
class CommandEstimate:
    """A command's processes and their sum: what ``--max-memory`` is compared with."""

    processes: list[MemoryEstimate]

    @property
    def total(self) -> int:
        return int(sum(p.total * p.count for p in self.processes))

    def describe(self) -> str:
        """``2.1 GiB (base 0.22, geometry 0.92, ... GiB)``, or the processes' sum and each of them."""
        if len(self.processes) == 1 and self.processes[0].count == 1:
            terms = self.processes[0].terms
            return f"{format_size(self.total)} (" + ", ".join(f"{k} {v / GIB:.2f}" for k, v in terms.items() if v) + " GiB)"
        return f"{format_size(self.total)} in all (" + "; ".join(p.describe() for p in self.processes) + ")"

    def to_dict(self) -> dict:
        return {"bytes": self.total, "processes": [p.to_dict() for p in self.processes]}


def _common(kind: str, counts: GeometryCounts) -> dict[str, int]:
    t, _, _ = frame_geometry(counts)
    return {
        "base": BASE[kind],
        "objects": decode_object_bytes(counts) if kind == "decode" else PER_OBJECT[kind] * counts.objects,
        "geometry": geometry_bytes(counts),
        "work": WORK_PER_TRIANGLE[kind] * t,
        "instances": instance_bytes(kind, counts),
    }


def estimate_encode(counts: GeometryCounts, width: int, height: int, method: str, frames: int = 1,
                    samples: int = 1) -> CommandEstimate:
    """``encode``: one process; the accelerator and the rays only for ``visible``."""
    t, _, _ = frame_geometry(counts)
    terms = _common("encode", counts)
    # codes and exact block lists of every frame are kept until the layer is written
    terms["objects"] += max(0, frames - 1) * 120 * counts.objects
    if method == "visible":
        terms["work"] = WORK_PER_TRIANGLE["encode-visible"] * t
        terms["bvh"] = BVH_PER_TRIANGLE * t
        terms["frame buffers"] = PER_PIXEL["encode-visible"] * width * height * max(1, min(samples, 4))
    return CommandEstimate([MemoryEstimate("encode", terms)])


def estimate_render(counts: GeometryCounts, width: int, height: int, aovs, workers: int = 1,
                    decode: bool = False) -> CommandEstimate:
    """``render`` (its main process and each pool worker), or a ``run`` task (render + decode in one process)."""
    t, _, _ = frame_geometry(counts)
    px = width * height
    beauty = "beauty" in set(aovs)
    buffers = PER_PIXEL["render"] * px + (PER_PIXEL["beauty"] * px if beauty else 0)
    main = _common("render", counts)
    if beauty:
        main["base"] += BEAUTY_BASE
    if "motion" in set(aovs):  # the frames before and after, held beside this one, and their flow
        main["motion"] = int(MOTION_NEIGHBOURS * geometry_bytes(counts) / GEOMETRY_BUILD_PEAK) + MOTION_PER_PIXEL * px
    if workers <= 1:
        main["bvh"] = BVH_PER_TRIANGLE * t
        main["frame buffers"] = buffers
        main["textures"] = counts.texture_bytes
        if decode:  # a run task decodes the parts it has just rendered, with the same scene and accelerator
            main["work"] += WORK_PER_TRIANGLE["decode"] * t
            main["objects"] += decode_object_bytes(counts)
            main["instances"] += instance_bytes("decode", counts) - instance_bytes("render", counts)
            main["frame buffers"] += PER_PIXEL["decode"] * px
        return CommandEstimate([MemoryEstimate("run task" if decode else "render", main)])
    main["bvh"] = SOUP_PER_TRIANGLE * t
    main["work"] += POOL_SEND_PER_TRIANGLE * t
    main["frame buffers"] = buffers
    tv, vv, ev = frame_geometry(counts)
    worker = {
        "base": BASE["worker"] + (BEAUTY_BASE if beauty else 0),
        "objects": PER_OBJECT["worker"] * counts.objects,
        # the frame as the worker unpickles it (no static cache, no build peak)
        "geometry": GEOMETRY_PER_VERTEX // 2 * vv + GEOMETRY_PER_TRIANGLE * tv + GEOMETRY_PER_EDGE * ev,
        "bvh": BVH_PER_TRIANGLE * t,
        "work": WORK_PER_TRIANGLE["worker"] * t,
        "instances": instance_bytes("worker", counts),
        "frame buffers": PER_PIXEL["worker"] * px,
        "textures": counts.texture_bytes,
    }
    return CommandEstimate([MemoryEstimate("render", main), MemoryEstimate("render worker", worker, workers)])


def estimate_decode(counts: GeometryCounts, width: int, height: int) -> CommandEstimate:
    """``decode`` of scenesem's EXR against its stage: one process (the re-cast builds an accelerator)."""
    t, _, _ = frame_geometry(counts)
    terms = _common("decode", counts)
    terms["bvh"] = BVH_PER_TRIANGLE * t
    terms["frame buffers"] = PER_PIXEL["decode"] * width * height
    return CommandEstimate([MemoryEstimate("decode", terms)])


# ---------------------------------------------------------------- sizes and limits
_SIZE = re.compile(r"^\s*([0-9]+(?:\.[0-9]*)?)\s*([kmgt]?)(i?b?)\s*$", re.IGNORECASE)
_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def parse_size(text: str) -> int:
    """``512M``, ``3G``, ``1.5GiB``, ``800000000`` -> bytes (binary units: 1G = 2^30 bytes).

    Raises
    ------
    ValueError
        Not a size, or not positive.
    """
    m = _SIZE.match(str(text))
    if not m:
        raise ValueError(f"{text!r} is not a size: write e.g. 512M, 3G or 1.5GiB")
    value = float(m.group(1)) * _UNITS[m.group(2).lower()]
    if not (math.isfinite(value) and value >= 1):
        raise ValueError(f"{text!r} is not a positive size")
    return int(value)


def format_size(n: int | float) -> str:
    """Bytes as ``3.2 GiB`` / ``812 MiB`` / ``64 KiB`` / ``512 bytes``."""
    if n >= GIB:
        return f"{n / GIB:.1f} GiB"
    if n >= MIB:
        return f"{n / MIB:.0f} MiB"
    if n >= 1024:
        return f"{n / 1024:.0f} KiB"
    return f"{int(n)} bytes"


def default_limit(physical: int, share_of: int = 1) -> int:
    """The ``--max-memory`` default: :data:`DEFAULT_LIMIT_SHARE` of ``physical`` bytes, split ``share_of`` ways."""
    return int(DEFAULT_LIMIT_SHARE * physical / max(1, share_of))


def over_limit_message(what: str, estimate: CommandEstimate, limit: int, limit_source: str) -> str:
    """The one-line refusal: estimate, its largest terms, the limit and what to change."""
    return (f"{what} would need about {estimate.describe()}, more than the memory limit of {format_size(limit)} "
            f"({limit_source}): lower the resolution, the number of objects or instances, or the workers, "
            f"or raise --max-memory")


# ---------------------------------------------------------------- what the machine has
def physical_memory() -> int:
    """The machine's physical memory in bytes (0 when the system does not say)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return 0


def available_memory() -> int:
    """Memory the kernel could give this process now (``MemAvailable``), else the physical memory."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return physical_memory()


def peak_rss() -> int:
    """This process's peak resident set so far (``ru_maxrss``), bytes."""
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024
