"""Smoke test of ``scenesem bench`` in quick mode (tiny sizes, a few seconds; no timing assertions)."""

from __future__ import annotations

import csv
import importlib.util
import json

import numpy as np
import pytest

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.cli.app import cli
from semantics_cli.errors import ScenesemError
from semantics_cli.tools.bench.config import BenchConfig
from semantics_cli.tools.bench.report import pareto_mask
from semantics_cli.tools.bench.run import run_bench
from semantics_cli.tools.bench.sections import REGISTRY, SECTIONS
from tests.conftest import TABLE

QUICK_SECTIONS = ("encode", "coverage", "bits", "render", "denoise", "dome", "variance", "storage", "decode", "export",
                  "motion", "manifold", "sequence", "peers")
HAVE_MPL = importlib.util.find_spec("matplotlib") is not None


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    calls = []
    report = run_bench(BenchConfig(scene=TABLE, out=out, quick=True, sections=QUICK_SECTIONS),
                       progress=lambda n, total=None, info=None: calls.append((n, total, info)))
    return report, out, calls


def test_every_quick_section_ran(quick):
    report, _, calls = quick
    status = {s.name: (s.status, s.error) for s in report.sections}
    assert list(status) == [s for s in SECTIONS if s in QUICK_SECTIONS]
    for name in QUICK_SECTIONS:
        expected = "skipped" if name == "peers" else "ok"
        assert status[name][0] == expected, f"{name}: {status[name]}\n{report.section(name).traceback}"
    # progress: total once first, then one step per section with an info line
    assert calls[0] == (0, len(QUICK_SECTIONS), None)
    assert [c[0] for c in calls[1:]] == [1] * len(QUICK_SECTIONS)
    assert all(c[2] and c[2].split(":")[0] in QUICK_SECTIONS for c in calls[1:])
    lines = report.summary_lines()
    assert len(lines) == len(QUICK_SECTIONS) + 1 and "0 section(s) failed" in lines[-1]


def test_files_and_formats(quick):
    report, out, _ = quick
    for name in ("report.md", "results.json", "results.csv"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["schema"] == "scenesem.bench/1"
    assert doc["config"]["quick"] is True
    assert doc["machine"]["cores"] >= 1 and doc["machine"]["versions"]["numpy"] == np.__version__
    assert len(doc["results"]) == len(report.results) > 50
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["section", "variant", "metric", "value", "unit"]
    assert len(rows) - 1 == len(report.results)
    assert {r[0] for r in rows[1:]} >= {"encode", "coverage", "bits", "render", "storage", "decode"}
    md = (out / "report.md").read_text()
    assert "## Machine" in md and doc["machine"]["cpu"] in md
    for sec in report.sections:
        assert sec.title in md
    if HAVE_MPL:
        for png in ("coverage.png", "bits.png", "render.png", "storage.png"):
            assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
            assert f"]({png})" in md


QUAD_SCENE = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 1
    upAxis = "Y"
)
def Xform "World"
{
    def Camera "Cam"
    {
        token projection = "orthographic"
        float horizontalAperture = 320
        float verticalAperture = 180
        double3 xformOp:translate = (0, 0, 10)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def Mesh "Quad"
    {
        uniform token subdivisionScheme = "none"
        point3f[] points = [(X0, Y1, 0), (X1, Y1, 0), (X1, Y0, 0), (X0, Y0, 0)]
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = [0, 1, 2, 3]
    }
}
"""


def _blocks_overlapping(grid, x0, x1, y0, y1) -> set:
    """Blocks whose pixel box meets the open rectangle [x0, x1) x [y0, y1) (pixel units)."""
    out = set()
    for b in range(grid.num_blocks):  # a few hundred blocks, test side
        bx0, by0, bx1, by1 = grid.block_pixel_bounds(np.array([b]))[0].tolist()
        if bx0 < x1 and x0 < bx1 and by0 < y1 and y0 < by1:
            out.add(b)
    return out


def test_coverage_against_a_closed_form_ground_truth(tmp_path):
    # an orthographic camera 32 x 18 units over 320 x 180 px (0.1 unit per pixel) sees one quad covering the
    # pixel rectangle [40.3, 200.1) x [20.3, 100.1): the sub-pixel samples (x + (i + 0.5) / 4) that fall inside
    # are those of pixel columns 40..199 and rows 20..99, so visible@16 and visible@1 claim the blocks meeting
    # [40, 200) x [20, 100); exact and bbox the blocks meeting the quad's own rectangle
    from semantics_cli.frameblock.codec import BlockGrid

    px0, px1, py0, py1 = 40.3, 200.1, 20.3, 100.1
    world = {"X0": -16 + 0.1 * px0, "X1": -16 + 0.1 * px1, "Y1": 9 - 0.1 * py0, "Y0": 9 - 0.1 * py1}
    text = QUAD_SCENE
    for key, value in world.items():
        text = text.replace(key, repr(round(value, 6)))
    scene = tmp_path / "quad.usda"
    scene.write_text(text)
    report = run_bench(BenchConfig(scene=scene, out=tmp_path / "b", quick=True, sections=("coverage",)))
    assert report.section("coverage").status == "ok", report.section("coverage").traceback
    v = report.value
    grid = BlockGrid(16, "seed", 320, 180)
    seen = _blocks_overlapping(grid, 40, 200, 20, 100)
    geometric = _blocks_overlapping(grid, px0, px1, py0, py1)
    assert seen < geometric  # the quad's far edges reach into blocks no sample of it falls in
    assert v("coverage", "visible@16", "blocks") == len(seen)
    assert v("coverage", "visible@1", "blocks") == len(seen)
    for m in ("exact", "bbox"):
        assert v("coverage", m, "blocks") == len(geometric), m
        assert v("coverage", m, "precision") == pytest.approx(len(seen) / len(geometric)), m
        assert v("coverage", m, "recall") == 1.0, m
    assert v("coverage", "visible@1", "precision") == v("coverage", "visible@1", "recall") == 1.0


def test_coverage_values(quick):
    report, _, _ = quick
    v = report.value
    # geometric methods are conservative: every block where a sub-pixel ray sees an object is claimed
    for m in ("bbox", "edges", "exact"):
        assert v("coverage", m, "recall") == 1.0, m
    for m in ("bbox", "edges", "exact", "visible@1", "visible@4"):
        for metric in ("precision", "recall", "worst_object_precision", "worst_object_recall"):
            assert 0.0 <= v("coverage", m, metric) <= 1.0, (m, metric)
        assert v("coverage", m, "ms_per_frame") > 0
    # exact blocks lie inside the bounds rectangle: bbox claims at least as much and finds at least as many
    assert v("coverage", "bbox", "blocks") >= v("coverage", "exact", "blocks")
    assert v("coverage", "bbox", "recall") >= v("coverage", "exact", "recall")


def test_bits_and_encode_values(quick):
    report, _, _ = quick
    v = report.value
    for n in (4, 8, 16):
        for layout in ("seed", "square"):
            var = f"{layout} N={n}"
            assert 0.0 <= v("bits", var, "ghost_ratio_mean") <= v("bits", var, "ghost_ratio_worst") <= 1.0
            assert v("bits", var, "exact_blocks_not_claimed") == 0
            assert v("bits", var, "cols") * v("bits", var, "block_width_px") == pytest.approx(320)
            assert v("bits", var, "bytes_per_prim_per_frame") > 0
    assert v("bits", "seed N=8", "cols") == 16 and v("bits", "seed N=8", "rows") == 8
    for method in ("bbox", "edges", "exact"):
        for n in (8, 16):
            assert 0 < v("encode", f"{method} N={n}", "layer_bytes_usdc")
            assert v("encode", f"{method} N={n}", "frames") == 2


def test_storage_limits_found_by_trying(quick):
    report, _, _ = quick
    v = report.value
    expected = {"EXR UINT": 64, "EXR FLOAT": 24, "EXR HALF": 8, "PNG 8-bit": 8, "PNG 16-bit": 16}
    for kind, bits in expected.items():
        assert v("storage", kind, "largest_exact_bits") == bits, kind
        assert v("storage", kind, "decode_limit_agrees") is True, kind
    assert v("storage", "EXR HALF", "largest_exact_bits_any_n") == 11
    assert v("storage", "EXR FLOAT", "wrong_fraction_n28") > 0


def test_render_and_decode_values(quick):
    report, _, _ = quick
    v = report.value
    e1, e4 = v("render", "spp=1 depth=8", "rmse_tonemapped"), v("render", "spp=4 depth=8", "rmse_tonemapped")
    assert 0 < e4 < e1  # more samples, less error (deterministic seeds)
    assert v("render", "reference", "noise_floor_rmse") > 0
    assert v("decode", "frame", "status") == "verified"
    assert v("decode", "frame", "frame_seconds") > 0
    assert v("decode", "semantics_frame", "task_seconds") > 0 and v("decode", "semantics_frame", "seconds") > 0
    # every lossless codec was tried on the real mask part: none stores fewer bytes uncompressed
    sizes = {c: v("decode", f"mask codec {c}", "bytes") for c in ("zip", "piz", "zips", "rle", "none")}
    assert all(sizes[c] < sizes["none"] for c in ("zip", "piz"))
    # the writers' table: every writer's file read back the same mask (checked in the bench); a still camera's
    # next frame leaves some 16-line strips unchanged, and those are what the reused write did not compress
    assert 0 < v("exr_write", "changed chunks", "strips_fraction") < 1
    assert v("exr_write", "OpenImageIO, zip", "bytes") > 0
    assert v("exr_write", "scenesem's writer, zip, the next frame (unchanged chunks reused)", "bytes") == v(
        "exr_write", "scenesem's writer, zip, every chunk compressed", "bytes")


def test_dome_values(quick):
    report, _, _ = quick
    v = report.value
    for variant in ("constant dome", "hdri dome", "hdri dome, uniform"):
        assert v("dome", variant, "samples_per_second") > 0
    assert v("dome", "constant dome", "ratio_to_constant") == 1.0
    # at equal samples the sun in the sky is far noisier sampled uniformly (deterministic seeds)
    assert v("dome", "uniform spp=4", "rmse_tonemapped") > 2 * v("dome", "luminance spp=4", "rmse_tonemapped")


def test_export_values(quick):
    report, _, _ = quick
    v = report.value
    for variant in ("baseline", "export 1 worker"):
        assert v("export", variant, "seconds_per_frame") > 0 and v("export", variant, "peak_rss_bytes") > 0
    assert v("export", "memory", "peak_ratio_all_vs_quarter") > 0
    assert v("export", "target", "lt_30s_120_frames_1080p") is None  # a quick run measures no target


def test_failing_section_is_recorded_and_the_run_goes_on(tmp_path):
    # 8x8 pixels cannot hold the 32x32 blocks of N = 16: coverage fails, storage still runs
    report = run_bench(BenchConfig(scene=TABLE, out=tmp_path, quick=True, sections=("coverage", "storage"),
                                   resolution=(8, 8)))
    cov, sto = report.section("coverage"), report.section("storage")
    assert cov.status == "error" and cov.error.startswith("CodecError")
    assert sto.status == "ok"
    assert "Section failed" in (tmp_path / "report.md").read_text()


def test_bad_config_raises(tmp_path):
    with pytest.raises(ScenesemError, match="unknown bench section"):
        run_bench(BenchConfig(scene=TABLE, out=tmp_path, sections=("nope",)))
    with pytest.raises(ScenesemError, match="scene not found"):
        run_bench(BenchConfig(scene=tmp_path / "missing.usda", out=tmp_path))


def test_pareto_mask():
    pts = np.array([[1.0, 5.0], [2.0, 2.0], [3.0, 3.0], [4.0, 1.0], [np.nan, 0.0], [2.0, 2.0]])
    assert pareto_mask(pts, (True, True)).tolist() == [True, True, False, True, False, True]
    # maximise the second objective instead
    assert pareto_mask(pts, (True, False)).tolist() == [True, False, False, False, False, False]


def test_registry_is_what_the_cli_offers():
    # one registry line per section: every entry has a title and a runner, and `--section` offers exactly them
    assert SECTIONS == tuple(REGISTRY) and all(s.title and callable(s.run) for s in REGISTRY.values())
    option = next(p for p in cli.commands["bench"].params if p.name == "sections")
    assert tuple(option.type.choices) == SECTIONS


def test_time_to_error_and_error_at_time_follow_the_monte_carlo_rate():
    from semantics_cli.tools.bench.peers import error_at_time, time_to_error

    # error = 2 / sqrt(seconds): log-log interpolation is exact, so is the 1/sqrt extrapolation
    pts = [(s, 2.0 / np.sqrt(s)) for s in (1.0, 4.0, 16.0)]
    assert time_to_error(pts, 0.8) == (pytest.approx(6.25), False)
    assert time_to_error(pts, 0.25) == (pytest.approx(64.0), True)
    assert error_at_time(pts, 9.0) == (pytest.approx(2.0 / 3.0), False)
    assert error_at_time(pts, 100.0) == (pytest.approx(0.2), True)
    # a noisier renderer needs more time for the same error
    assert time_to_error([(s, 2 * e) for s, e in pts], 0.8)[0] == pytest.approx(25.0)


def test_motion_section_orders_the_warps(quick):
    """The flow's warp beats the zero-flow baseline and the negated flow on the first-hit albedo; the round trip
    of the rigid table is small."""
    report, _, _ = quick
    got = {(r.variant, r.metric): r.value for r in report.results if r.section == "motion"}
    assert got[("warp_albedo", "psnr_flow")] > got[("warp_albedo", "psnr_zero")]
    assert got[("warp_albedo", "psnr_flow")] > got[("warp_albedo", "psnr_negated")]
    assert got[("round_trip", "median")] < 0.01
    assert got[("cost", "mask_pass_ms")] > 0 and got[("cost", "motion_ms")] > 0


def test_warp_and_round_trip_helpers():
    """Backward warping with a known shift restores the image exactly; exact inverse flows round-trip to 0."""
    from semantics_cli.tools.bench.motion import round_trip, warp_scores

    h, w = 24, 32
    ys, xs = np.mgrid[0:h, 0:w]
    base = lambda x, y: np.stack([0.5 + 0.4 * np.sin(x / 3.0), 0.5 + 0.4 * np.cos(y / 4.0),  # noqa: E731
                                  0.5 + 0.2 * np.sin((x + y) / 5.0)], axis=-1)
    shift = np.array([2.0, -1.0])  # the content moves 2 px right and 1 px up from t to t + 1
    frame_t = base(xs + 0.5, ys + 0.5)
    frame_next = base(xs + 0.5 - shift[0], ys + 0.5 - shift[1])
    flow = np.broadcast_to(shift, (h, w, 2)).copy()
    s = warp_scores(frame_t, frame_next, flow, np.ones((h, w), bool))
    assert s["flow"] > 60 and s["zero"] < s["flow"] - 20 and s["negated"] < s["zero"]
    ones = np.ones((h, w), np.uint32)
    errors = round_trip(flow, np.zeros((h, w), bool), -flow, np.zeros((h, w), bool), ones, ones)
    assert errors.size > 0.7 * h * w and errors.max() < 1e-12


def test_scale_section_measures_fresh_processes(tmp_path):
    """The scale section on one tiny instancer: both commands in fresh processes, their peaks, the id agreement
    with the flattened ray cast, the raw ray rates, and the log-log plot's series."""
    import dataclasses

    from semantics_cli.tools.bench import scale
    from semantics_cli.tools.bench.config import make_plan
    from semantics_cli.tools.bench.context import Context
    from semantics_cli.tools.bench.report import SectionResult

    cfg = BenchConfig(scene=TABLE, out=tmp_path, quick=True, sections=("scale",))
    plan = dataclasses.replace(make_plan(cfg), scale_copies=(40,), scale_nested=(), scale_beauty=(),
                               scale_flatten=(), scale_agreement=(40,), scale_raw_copies=40)
    ctx = Context(cfg, plan)
    sec = SectionResult("scale", scale.TITLE)
    scale.run(ctx, sec)
    got = {(r.variant, r.metric): r.value for r in ctx.results}
    for step in ("encode", "render"):
        assert got[("instancer-40", f"{step}_seconds")] > 0
        assert 30 < got[("instancer-40", f"{step}_peak_mib")] < 4096  # a real process, not this one's memory
    assert got[("instancer-40", "id_agreement_with_flattened")] > 0.99
    rates = [v for (variant, metric), v in got.items() if metric == "rays_per_second"]
    assert len(rates) == 14 and all(r > 0 for r in rates)
    assert sec.plot["xlog"] and sec.plot["series"][0]["x"] == [40]
    assert (tmp_path / "work" / "scale" / "instancer-40" / "mask.0001.exr").exists()
