"""How to render a frame: the frozen ``RenderConfig`` and the names it accepts.

``RenderConfig`` is built once per frame by the caller (the ``render`` command,
the bench, tests) and passed down unchanged to the tile planner, the worker
pool and every worker; it is validated here, so nothing below re-checks it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semantics_cli.errors import RenderError
from semantics_cli.model.aovs import CRYPTO_RANKS
from semantics_cli.render.accel import BACKENDS
from semantics_cli.render.film import FILTERS

#: AOVs ``render_frame`` can produce (``mask`` comes with ``object_id``; ``hits``: the pixel-centre hit's
#: triangle and barycentrics, what the motion AOV carries, see :mod:`semantics_cli.model.motion`).
AOV_NAMES = ("beauty", "object_id", "depth", "normal", "albedo", "crypto", "hits")
#: How ``workers > 1`` run (``parallel.RenderPool``).
PARALLEL_KINDS = ("process", "thread")
#: Embree traversal of the beauty's closest-hit and shadow rays (``RenderConfig.traversal``).
TRAVERSALS = ("robust", "fast")
#: How the fused bounce traces its rays (``RenderConfig.packets``).
PACKETS = ("auto", "on", "off")
#: How a textured dome is sampled (``RenderConfig.dome_sampling``; ``environment.SAMPLINGS``).
DOME_SAMPLINGS = ("luminance", "uniform")


@dataclass(frozen=True)
class RenderConfig:
    """How to render one frame.

    Attributes
    ----------
    spp : int
        Camera samples per pixel.
    max_depth : int
        Maximum number of scattering events per path (1 = direct lighting).
    seed : int
        Noise seed.
    frame_index : int
        Frame number mixed into every sample (decorrelates frames).
    filter : {"box", "gaussian", "gaussian-splat"}
        Pixel filter of the beauty (``film.py``): ``box`` and ``gaussian`` importance sampled (each sample
        into its own pixel), ``gaussian-splat`` Mitsuba 3's Gaussian splatted into the neighbours.
    batch_size : int
        Maximum number of paths traced together (memory bound).
    workers : int
        Worker count (1 = in this process).
    parallel : {"process", "thread"}
        How ``workers > 1`` run: worker processes (default) or threads.
    aovs : frozenset of str
        Subset of ``AOV_NAMES``. ``albedo`` (needs ``beauty``): the first-hit
        albedo and shading normal averaged over the beauty's samples (the denoiser's guides).
    rr_depth : int
        Russian roulette starts at this path vertex (0 = first hit).
    crypto_ranks : int
        Coverage ranks kept per pixel.
    backend : {"embree", "numpy"}
        Accelerator used when ``render_frame`` builds one.
    clamp : float
        0 (default): unbiased. Otherwise every camera sample's radiance is scaled
        down so its largest RGB component is at most ``clamp``: trades a bias
        (darker highlights and caustics) for far fewer fireflies.
    traversal : {"robust", "fast"}
        Embree traversal of the beauty's rays (closest hits past the camera
        rays' and shadow rays; the camera rays too unless ``crypto`` is asked
        for): ``robust`` (``RTC_SCENE_FLAG_ROBUST``) or ``fast`` (Embree's
        default, some 15-20 % more rays per second, which can let a rare ray
        through an edge shared by two triangles; README "Render"). The
        pixel-centre pass (object id, mask, depth, normal) is always robust.
    packets : {"auto", "on", "off"}
        How the fused bounce traces its rays: ``on`` 16 neighbouring paths' rays per Embree call
        (``rtcIntersect16`` / ``rtcOccluded16``), ``off`` one ray per call, ``auto`` (default) ``on`` where
        Embree runs 16-wide packets natively (AVX-512) else ``off``. The same hits; a packet's barycentrics can
        differ from a single ray's in the last bit (README "Render").
    light_paths : float
        Caustic light paths traced per camera sample (``caustics.py``): from the sphere/rect/disk lights through
        glass to a diffuse or glossy point, connected to the camera and combined with the camera paths by
        MIS (unbiased). 0 turns them off; frames without glass or such a light trace none, nor do clamped
        renders (``clamp > 0``).
    manifold_nee : bool
        Manifold next-event estimation through smooth glass (``manifold_nee.py``): at diffuse and glossy vertices
        past the first hit, a sphere, rect or disk light's sample seen through glass is connected by a refraction
        chain solved with Newton's method, combined with BSDF sampling by MIS (unbiased). Off by default: those frames run the
        wavefront stages, not the fused bounce (README "Manifold NEE" has the trade).
    dome_sampling : {"luminance", "uniform"}
        How a textured dome light is sampled: by the texture's luminance (the
        default; ``environment.py``) or uniformly over the sphere (the baseline
        ``scenesem bench`` and the tests measure it against).
    """

    spp: int = 64
    max_depth: int = 8
    seed: int = 0
    frame_index: int = 0
    filter: str = "box"
    batch_size: int = 1 << 18
    workers: int = 1
    parallel: str = "process"
    aovs: frozenset[str] = frozenset(AOV_NAMES)
    rr_depth: int = 3
    crypto_ranks: int = CRYPTO_RANKS
    backend: str = "embree"
    clamp: float = 0.0
    traversal: str = "robust"
    packets: str = "auto"
    dome_sampling: str = "luminance"
    light_paths: float = 0.1
    manifold_nee: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "aovs", frozenset(self.aovs))
        for name in ("spp", "batch_size", "workers", "crypto_ranks"):
            if int(getattr(self, name)) < 1:
                raise RenderError(f"render option {name} must be >= 1, got {getattr(self, name)}")
        if not self.light_paths >= 0.0:  # (NaN too)
            raise RenderError(f"light_paths must be >= 0, got {self.light_paths}")
        if self.max_depth < 0 or self.rr_depth < 0:
            raise RenderError(f"max_depth and rr_depth must be >= 0, got {self.max_depth}, {self.rr_depth}")
        if self.filter not in FILTERS:
            raise RenderError(f"unknown pixel filter {self.filter!r}; expected one of {', '.join(FILTERS)}")
        if self.parallel not in PARALLEL_KINDS:
            raise RenderError(f"unknown parallel mode {self.parallel!r}; expected one of {', '.join(PARALLEL_KINDS)}")
        if self.traversal not in TRAVERSALS:
            raise RenderError(f"unknown traversal {self.traversal!r}; expected one of {', '.join(TRAVERSALS)}")
        if self.packets not in PACKETS:
            raise RenderError(f"unknown packets {self.packets!r}; expected one of {', '.join(PACKETS)}")
        if self.dome_sampling not in DOME_SAMPLINGS:
            raise RenderError(f"unknown dome sampling {self.dome_sampling!r}; expected one of {', '.join(DOME_SAMPLINGS)}")
        if self.backend not in BACKENDS:
            raise RenderError(f"unknown backend {self.backend!r}; expected one of {', '.join(BACKENDS)}")
        unknown = self.aovs - set(AOV_NAMES)
        if unknown:
            raise RenderError(f"unknown AOV(s) {', '.join(sorted(unknown))}; expected some of {', '.join(AOV_NAMES)}")
        if "albedo" in self.aovs and "beauty" not in self.aovs:
            raise RenderError("the albedo AOV comes from the beauty's samples: request beauty too")
        if not (self.light_paths >= 0.0 and np.isfinite(self.light_paths)):
            raise RenderError(f"light_paths must be a finite number >= 0, got {self.light_paths}")
        if not (self.clamp >= 0.0 and np.isfinite(self.clamp)):
            raise RenderError(f"clamp must be a finite number >= 0, got {self.clamp}")
        if not 0 <= self.seed < 2**64 or not 0 <= self.frame_index < 2**64:
            raise RenderError("seed and frame_index must be in [0, 2**64)")
