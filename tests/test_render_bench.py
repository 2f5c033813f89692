"""run_render_bench on a tiny frame: every section present and sane."""

from __future__ import annotations

import pytest

from semantics_cli.render import fused, has_embree, kernels
from semantics_cli.render.testscenes import table_camera, table_frame
from semantics_cli.tools.bench.throughput import run_render_bench

pytestmark = pytest.mark.skipif(not has_embree, reason="embreex not installed")


def test_bench_reports_every_measurement():
    frame = table_frame(detail=1)
    out = run_render_bench(frame, table_camera(64, 36), quick=True, beauty_size=(48, 27), raw_size=(96, 54))
    assert out["triangles"] == frame.triangles.shape[0]
    raw = out["raw_embree"]
    assert raw["rays"] == 96 * 54 and raw["rays_per_second_1_thread"] > 0 and 0 < raw["hit_fraction"] <= 1
    assert out["mask_pass"]["rays_per_second_1_worker"] > 0 and out["mask_pass"]["fraction_of_raw_1_thread"] > 0
    beauty = out["beauty"]
    for key in ("1_worker", "2_processes", "2_processes_traversal_fast", "2_threads"):
        b = beauty[key]
        assert b["samples_per_second"] > 0
        assert b["closest_rays_per_sample"] >= 1.0  # at least the camera ray
        # the fused bounce's passes call Embree inside their compiled loop: their time is all shading's
        assert b["shading_seconds"] > 0 and (b["intersect_seconds"] > 0 or (kernels.ACTIVE and fused.ENABLED))
    assert "convergence" not in out  # quick mode skips (d)
    assert out["peak_rss_mib"]["main"] > 0
