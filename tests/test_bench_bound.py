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
