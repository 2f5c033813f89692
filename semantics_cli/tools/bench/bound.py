"""The Embree-only bound of a beauty render: scenesem's own rays, traced by Embree alone.

:func:`embree_bound` renders a frame once in this process through a
:class:`RecordingAccelerator` (the real Embree accelerator, every query it
answers kept as Embree reads its rays), then traces those same rays again with
nothing but Embree: the closest-hit rays through ``raw_closest_hits`` and the
shadow rays through ``raw_occluded`` of the frame's one scene, on one thread
and on two (two halves of each batch in two threads: Embree releases the GIL).
The bound is what a renderer with free shading and sampling would reach on
this frame with scenesem's paths::

    bound samples/s = samples / (closest rays / closest rays/s + shadow rays / occlusion rays/s)

with the rays/s of the two-thread runs, each kind at the faster of Embree's
two ways here: a call per ray, or 16-wide packets of consecutive rays (the
fused bounce's with ``RenderConfig.packets``). The rays are traced through the parts
the render's own fused bounce traces (``fused.beauty_parts``: one part of the
whole frame when the frame has a moving part, not the static and then the
moving one), and the two threads get alternate chunks of the rays: the
recorded order is bounce by bounce (camera rays first, the fast ones), so
halves would leave one thread idle. Rays per sample are the render's own
(its camera paths, bounces, roulette and light samples), so the bound moves
with the estimator: a path tracer that traces fewer rays per sample has a
higher bound. The render that records runs at a few spp (its rays fill
memory: ~30 bytes each); rays per sample do not depend on spp. It runs the
wavefront stages (the recorder is not the binding's accelerator, so
``render/fused.py`` falls back): the fused bounce calls Embree itself and
traces the same paths, so the same rays per sample.
"""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np

from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene
from semantics_cli.render import RenderConfig, accel, render_frame
from semantics_cli.render.fused import beauty_parts
from semantics_cli.tools.bench.throughput import best_seconds


class RecordingAccelerator:
    """An Embree accelerator that keeps every closest-hit and occlusion query's rays (prepared rows).

    Everything else (``surfaces``, ``frame``, ``update``, ...) is the wrapped
    accelerator's. Benchmarks only: the rays of a frame take ~30 bytes each.
    """

    def __init__(self, inner) -> None:
        self._inner = inner
        self.closest: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.shadow: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def _keep(self, into: list, origins, directions, tmax) -> None:
        into.append(self._inner.prepare_rays(origins, directions, tmax))

    def intersect(self, origins, directions, tmax, robust: bool = True):
        self._keep(self.closest, origins, directions, tmax)
        return self._inner.intersect(origins, directions, tmax, robust)

    def occluded(self, origins, directions, tmax, robust: bool = True):
        self._keep(self.shadow, origins, directions, tmax)
        return self._inner.occluded(origins, directions, tmax, robust)

    @staticmethod
    def joined(batches: list) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kept batches as one (origins, directions, extents) triple of Embree rows."""
        if not batches:
            z = np.zeros((0, 3), dtype=np.float32)
            return z, z.copy(), np.zeros(0, dtype=np.float32)
        return tuple(np.concatenate([b[i] for b in batches]) for i in range(3))


#: How the bound traces the rays: one per Embree call, and 16 per call (``rtcIntersect16`` / ``rtcOccluded16`` on
#: consecutive rays, as the fused bounce's packets); each kind of ray counts at the faster of the two.
PACKET_WIDTHS = (1, 16)

#: Rays per chunk when the rays are dealt to two threads (alternate chunks: each thread gets every bounce's share).
CHUNK = 4096


def dealt(rays: tuple[np.ndarray, ...], ways: int = 2) -> list[tuple[np.ndarray, ...]]:
    """``rays`` dealt into ``ways`` arrays of alternate :data:`CHUNK`-ray chunks (each keeps the recorded order)."""
    n = rays[0].shape[0]
    chunk = np.arange(n) // CHUNK
    return [tuple(np.ascontiguousarray(a[chunk % ways == w]) for a in rays) for w in range(ways)]


def _timed(query, rays: tuple[np.ndarray, np.ndarray, np.ndarray], repeats: int) -> tuple[float, float]:
    """Seconds of ``query(o, d, tfar)`` over all ``rays`` on one thread and on two (alternate chunks)."""
    o, d, tfar = rays
    n = o.shape[0]
    if n == 0:
        return 0.0, 0.0
    one = best_seconds(lambda: query(o, d, tfar.copy()), repeats)
    shares = dealt(rays)

    def two_threads() -> None:
        parts = [(so, sd, st.copy()) for so, sd, st in shares]
        threads = [threading.Thread(target=query, args=p) for p in parts]
        for th in threads:
            th.start()
        for th in threads:
            th.join()

    return one, best_seconds(two_threads, repeats)


def embree_bound(frame: FrameScene, camera: Camera, config: RenderConfig, repeats: int = 2, also=None) -> dict:
    """Rays per sample of scenesem's paths on ``frame`` and the samples/s Embree alone would trace them at.

    ``config`` is rendered once with one worker in this process (its ``workers`` is ignored) through a
    :class:`RecordingAccelerator`; see the module docstring for the bound. ``also(closest, shadow)``, when
    given, is called with the recorded rays (each an (origins, directions, extents) triple of Embree rows) and
    its dict merged into the result: another tracer timed on the same rays (the peers bench: Mitsuba's).
    """
    if not accel.has_embree:
        return {}
    inner = accel.make_accelerator(frame, "embree")
    rec = RecordingAccelerator(inner)
    rc = replace(config, workers=1)
    render_frame(frame, camera, replace(rc, spp=1), accel=inner)  # warm-up: BVH, kernels
    result = render_frame(frame, camera, rc, accel=rec)
    samples = result.stats.samples
    closest, shadow = rec.joined(rec.closest), rec.joined(rec.shadow)
    rec.closest.clear()
    rec.shadow.clear()
    beauty_parts(inner, samples)  # the part(s) the fused bounce traces, built now
    inner.raw_closest_hits(closest[0][:1], closest[1][:1], closest[2][:1].copy())  # the frame's scene built
    rates = {}
    widths = PACKET_WIDTHS if hasattr(inner, "fn_intersect16") else (1,)  # (embreex: its own streams only)
    for width in widths:  # ray by ray, and in 16-wide packets of consecutive rays (the fused bounce's)
        rates[width] = (_timed(lambda o, d, t, w=width: inner.raw_closest_hits(o, d, t, w), closest, repeats),
                        _timed(lambda o, d, t, w=width: inner.raw_occluded(o, d, t, w), shadow, repeats))
    c1 = min(rates[w][0][0] for w in widths)  # closest hits, 1 thread and 2, each at the faster way
    c2 = min(rates[w][0][1] for w in widths)
    s1 = min(rates[w][1][0] for w in widths)  # shadow rays
    s2 = min(rates[w][1][1] for w in widths)
    nc, ns = closest[0].shape[0], shadow[0].shape[0]
    out = {
        "samples": samples,
        "closest_rays_per_sample": nc / samples,
        "shadow_rays_per_sample": ns / samples,
        "closest_rays_per_second_1_thread": nc / c1 if c1 > 0 else 0.0,
        "closest_rays_per_second_2_threads": nc / c2 if c2 > 0 else 0.0,
        "occlusion_rays_per_second_1_thread": ns / s1 if s1 > 0 else 0.0,
        "occlusion_rays_per_second_2_threads": ns / s2 if s2 > 0 else 0.0,
        "bound_samples_per_second_1_thread": samples / (c1 + s1) if c1 + s1 > 0 else 0.0,
        "bound_samples_per_second": samples / (c2 + s2) if c2 + s2 > 0 else 0.0,
        **{f"{kind}_rays_per_second_2_threads_width_{w}": n / rates[w][k][1] if rates[w][k][1] > 0 else 0.0
           for w in widths for k, (kind, n) in enumerate((("closest", nc), ("occlusion", ns)))},
        "render_seconds_1_worker": result.stats.seconds,
        "traced_parts": len(inner._query_parts()) - sum(p is None for p in inner._query_parts()),
    }
    if also is not None:
        out.update(also(closest, shadow))
    return out
