"""The peers section's Embree-only bound: the render's own rays, recorded and traced again by Embree alone."""

import numpy as np
import pytest

from semantics_cli.render import RenderConfig, accel, fused, make_accelerator, render_frame, testscenes
from semantics_cli.tools.bench.bound import RecordingAccelerator, embree_bound

pytestmark = pytest.mark.skipif(not accel.has_embree, reason="needs Embree")


def test_recorded_rays_are_the_renders_and_embree_alone_answers_them_alike(monkeypatch):
    frame = testscenes.table_frame(0.0)
    camera = testscenes.table_camera(48, 27)
    rc = RenderConfig(spp=2, max_depth=4, aovs=frozenset({"beauty"}), filter="gaussian")
    inner = make_accelerator(frame)
    rec = RecordingAccelerator(inner)
    result = render_frame(frame, camera, rc, accel=rec)
    o, d, tfar = rec.joined(rec.closest)
    so, sd, stfar = rec.joined(rec.shadow)
    # every ray the render counted was recorded, and nothing else
    assert o.shape[0] == result.stats.closest_rays and so.shape[0] == result.stats.shadow_rays > 0
    # the raw hooks give the accelerator's own answers on those rays
    hits = inner.intersect(o.T.astype(np.float64), d.T.copy(), tfar.astype(np.float64))
    raw = inner.raw_closest_hits(o, d, tfar.copy())
    assert np.array_equal(np.where(raw >= 0, 1, 0), hits.hit.astype(int))
    assert np.array_equal(inner.raw_occluded(so, sd, stfar.copy()),
                          inner.occluded(so.T.astype(np.float64), sd.T.copy(), stfar.astype(np.float64)))
    # the same render through the recorder is the same image (the recorder's render runs the wavefront stages:
    # the fused bounce calls Embree itself, so its rays cannot be recorded; it traces the same paths)
    monkeypatch.setattr(fused, "ENABLED", False)
    plain = render_frame(frame, camera, rc, accel=make_accelerator(frame))
    assert np.array_equal(plain.beauty, result.beauty)


def test_embree_bound_reports_the_renders_rays_per_sample():
    frame = testscenes.table_frame(0.0)
    camera = testscenes.table_camera(32, 18)
    rc = RenderConfig(spp=2, max_depth=4, aovs=frozenset({"beauty"}), filter="gaussian", workers=2)
    b = embree_bound(frame, camera, rc, repeats=1)
    ref = render_frame(frame, camera, RenderConfig(**{**rc.__dict__, "workers": 1})).stats
    assert b["samples"] == 32 * 18 * 2
    assert b["closest_rays_per_sample"] == pytest.approx(ref.closest_rays / ref.samples)
    assert b["shadow_rays_per_sample"] == pytest.approx(ref.shadow_rays / ref.samples)
    assert b["bound_samples_per_second"] > 0
    # each kind of ray at the faster of the two ways (one per call, 16-wide packets)
    for kind in ("closest", "occlusion"):
        best = max(b[f"{kind}_rays_per_second_2_threads_width_{w}"] for w in (1, 16))
        assert b[f"{kind}_rays_per_second_2_threads"] == pytest.approx(best)
    assert b["closest_rays_per_second_2_threads"] != pytest.approx(b["occlusion_rays_per_second_2_threads"])


def test_the_bound_traces_the_part_the_fused_bounce_traces_and_deals_the_rays_evenly():
    """A frame with a moving part (the glass table's spinning rings): the fused bounce traces one part of the whole
    frame (``beauty_parts``), so the bound does too; and the two threads' shares are alternate chunks of the
    recorded rays, every ray exactly once, in order."""
    from semantics_cli.tools.bench.bound import CHUNK, dealt

    frame = testscenes.table_frame(0.0, detail=2)  # its static part is over twice the moving one: two parts
    assert frame.dynamic is not None and frame.dynamic.any()
    camera = testscenes.table_camera(256, 144)  # more camera samples than triangles: beauty_parts builds the whole
    rc = RenderConfig(spp=1, max_depth=2, aovs=frozenset({"beauty"}), filter="gaussian")
    b = embree_bound(frame, camera, rc, repeats=1)
    assert b["traced_parts"] == 1
    # once built for the frame, the whole part answers every query, with the static-then-moving answers
    acc = make_accelerator(frame)
    rec = RecordingAccelerator(acc)
    render_frame(frame, camera, rc, accel=rec)
    o, d, tfar = rec.joined(rec.closest)
    so, sd, stfar = rec.joined(rec.shadow)
    assert len([p for p in acc._query_parts() if p is not None]) == 2  # whole_pays() is False for this frame
    two = acc.intersect(o.T.astype(np.float64), d.T.copy(), tfar.astype(np.float64))
    blocked_two = acc.raw_occluded(so, sd, stfar.copy())
    parts = fused.beauty_parts(acc, 10**6)
    assert len(parts) == 1 and acc._query_parts() == (parts[0], None)
    one = acc.intersect(o.T.astype(np.float64), d.T.copy(), tfar.astype(np.float64))
    assert np.array_equal(one.prim, two.prim) and np.array_equal(one.t, two.t)
    assert np.array_equal(acc.raw_occluded(so, sd, stfar.copy()), blocked_two)
    # dealing: n rays over 2 threads in chunks of CHUNK
    n = 5 * CHUNK + 17
    idx = np.arange(n, dtype=np.float32)
    a, c = dealt((idx, idx * 2))
    assert a[0].size + c[0].size == n and abs(a[0].size - c[0].size) <= CHUNK
    assert np.array_equal(np.sort(np.concatenate([a[0], c[0]])), idx)
    assert np.all(np.diff(a[0]) > 0) and np.array_equal(a[1], a[0] * 2)
    assert a[0][CHUNK] == 2 * CHUNK  # the second chunk of the first share is the third of the rays
