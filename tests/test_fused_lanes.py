"""Lanes of paths (``render/fused_lanes``): a group's rays traced in 16-wide packets against ray by ray.

The per-ray side is ``fused_hits._closest`` and ``rtcOccluded1`` per shadow
ray (what the fused bounce did before it traced in groups, and still does with
``packets="off"``); the packet side calls Embree's ``rtcIntersect16`` /
``rtcOccluded16``. Checked on the real Embree scenes of real frames: the glass
table (one part; and its static + moving parts, two scenes traced in turn) and
a USD stage with PointInstancer copies, native and nested instances (the
copies' ``instID`` / ``instPrimID`` decoded) and native curves. Embree's packet
kernels find the same primitives at the same distances; their barycentrics
and ``Ng`` may round differently in the last bits (measured on random rays of
the glass table: 13 % of hits differ, by an ulp or so), hence the tolerance on
those alone, and a curve hit's distance too (Embree's iterative curve
intersection: within 2e-5 relative). The renders: ``packets`` on and off give
the same image but for paths that such a last bit sends elsewhere (measured on
this machine kind, AVX-512: the three triangle frames bit for bit, the curves
stage 9 of 1,728 pixels by 1e-8).
"""

from __future__ import annotations

import numpy as np
import pytest

from semantics_cli.errors import RenderError
from semantics_cli.render import RenderConfig, fused, kernels, make_accelerator, render_frame
from semantics_cli.render import testscenes as ts
from semantics_cli.render.embree import binding_problem

pytestmark = pytest.mark.skipif(not kernels.COMPILED or binding_problem() is not None,
                                reason="needs numba and the own Embree binding")

if kernels.COMPILED:
    from semantics_cli.render.embree.kernels import _record
    from semantics_cli.render.embree.library import RAYHIT_FLOATS
    from semantics_cli.render.fused_lanes import (
        GROUP,
        closest_group,
        occluded_group,
        octant_order,
        packet_record,
    )
    from semantics_cli.render.jit import _jit

    @_jit
    def _closest_all(width, fn1, fn16, scenes, parts, o, d, t, rows0, rows1, geo_off, geo_kind, geo_base,
                     copy_base, copy_index, last, hi_all, hf_all):
        raw, off = _record(16)
        f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
        w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
        ptr = raw.ctypes.data + off
        pk, pk_off = packet_record()
        n = o.shape[1]
        live = np.arange(n)[::-1].copy()  # lanes are the live paths' indices, in any order
        hi = np.zeros((4, GROUP), dtype=np.int64)
        hf = np.zeros((6, GROUP), dtype=np.float32)
        order = np.zeros(2 * GROUP + 8, dtype=np.int64)
        for g0 in range(0, n, GROUP):
            gn = min(GROUP, n - g0)
            closest_group(width, fn1, fn16, 1, scenes, parts, f, w, ptr, pk, pk_off, live, g0, gn, o, d, t, rows0,
                          rows1, geo_off, geo_kind, geo_base, copy_base, copy_index, last, hi, hf, order)
            for j in range(gn):
                hi_all[:, live[g0 + j]] = hi[:, j]
                hf_all[:, live[g0 + j]] = hf[:, j]

    @_jit
    def _octant_order(octants):
        order = np.zeros(2 * GROUP + 8, dtype=np.int64)
        order[:octants.shape[0]] = octants
        octant_order(order, octants.shape[0])
        return order[:octants.shape[0]].copy()

    @_jit
    def _occluded_all(width, fn1, fn16, scenes, parts, so_all, st_all, out):
        raw, off = _record(16)
        f = raw[off:off + RAYHIT_FLOATS * 4].view(np.float32)
        w = raw[off:off + RAYHIT_FLOATS * 4].view(np.uint32)
        ptr = raw.ctypes.data + off
        pk, pk_off = packet_record()
        so = np.zeros((6, GROUP), dtype=np.float32)
        st = np.zeros(GROUP, dtype=np.float32)
        blocked = np.zeros(GROUP, dtype=np.bool_)
        order = np.zeros(2 * GROUP + 8, dtype=np.int64)
        n = st_all.shape[0]
        for g0 in range(0, n, GROUP):
            ns = min(GROUP, n - g0)
            so[:, :ns] = so_all[:, g0:g0 + ns]
            st[:ns] = st_all[g0:g0 + ns]
            occluded_group(width, fn1, fn16, 2, scenes, parts, f, w, ptr, pk, pk_off, so, st, ns, blocked, order)
            out[g0:g0 + ns] = blocked[:ns]


def _rays(frame, n, seed):
    """``n`` rays (3, n) float32 from points on the frame's triangles (just off them) in random directions,
    and camera-like ones from above the table: origins, directions."""
    rng = np.random.default_rng(seed)
    tri = frame.triangles[rng.integers(0, frame.triangles.shape[0], n)]
    p = frame.vertices[tri].mean(axis=1)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = p + d * 1e-3
    half = n // 2
    o[:half] = np.array([0.0, -4.0, 2.5]) + rng.normal(size=(half, 3)) * 0.05
    d[:half] = -o[:half] + rng.normal(size=(half, 3)) * 0.3
    d[:half] /= np.linalg.norm(d[:half], axis=1, keepdims=True)
    return np.ascontiguousarray(o.T, dtype=np.float32), np.ascontiguousarray(d.T, dtype=np.float32)


def _tables(accel, frame, parts_kind):
    """The fused bounce's Embree tables of ``frame``'s parts, as ``fused._build`` and ``fused.placed_tables``
    make them."""
    from semantics_cli.render.wavefront import FrameContext

    accel.update(frame)
    parts = [p for p in accel._query_parts() if p is not None]
    if parts_kind == "whole":
        parts = fused.beauty_parts(accel, 10**9)
    scenes = np.zeros((3, 2), dtype=np.int64)
    for q, part in enumerate(parts):
        scenes[:, q] = part.scene_for(True).handle
    rows = [np.ascontiguousarray(p.soup_rows, np.int64) for p in parts] + [np.zeros(1, dtype=np.int64)]
    ctx = FrameContext(frame, ts.table_camera(8, 8), RenderConfig(spp=1), accel)
    return parts, scenes, rows, fused.placed_tables(ctx, parts)[:5]


def _frames(tmp_path):
    from tests.test_render_fused_instances import _curves_stage, _instanced_stage

    moving = ts.table_frame(0.25, detail=2)
    return {"glass table": (ts.table_frame(0.0, detail=2), "whole"),
            "glass table, static and moving parts": (moving, "engine"),
            "instanced stage": (_instanced_stage(tmp_path, glass=False), "engine"),
            "curves stage": (_curves_stage(tmp_path, glass=False), "engine")}


@pytest.mark.parametrize("which", ["glass table", "glass table, static and moving parts", "instanced stage",
                                   "curves stage"])
def test_packets_find_the_hits_ray_by_ray_finds(tmp_path, which):
    frame, parts_kind = _frames(tmp_path)[which]
    accel = make_accelerator(None, "embree")
    parts, scenes, rows, placed = _tables(accel, frame, parts_kind)
    if which == "glass table, static and moving parts":
        assert len(parts) == 2  # two scenes in turn, the second clipped to the first's hits
    geo_off, geo_kind, geo_base, copy_base, copy_index = placed
    n = 3000
    o, d = _rays(frame, n, seed=len(which))
    t = np.full(n, 1e30, dtype=np.float32)
    last = np.int64(rows[0].size)
    got = {}
    for width in (1, 16):
        hi, hf = np.zeros((4, n), np.int64), np.zeros((6, n), np.float32)
        _closest_all(np.int64(width), accel.fn_intersect, accel.fn_intersect16, scenes, np.int64(len(parts)), o, d,
                     t, rows[0], rows[1], geo_off, geo_kind, geo_base, copy_base, copy_index, last, hi, hf)
        got[width] = hi, hf
    (hi1, hf1), (hi16, hf16) = got[1], got[16]
    hit = hi1[0] == 1
    assert 0.3 * n < hit.sum() < n  # hits and misses both
    np.testing.assert_array_equal(hi16, hi1)  # hit, surface row, copy, curve
    tri, curve = hit & (hi1[3] == 0), hi1[3] == 1
    np.testing.assert_array_equal(hf16[0, ~curve], hf1[0, ~curve])  # a triangle's distance: the same float
    np.testing.assert_allclose(hf16[1:3, tri], hf1[1:3, tri], rtol=0, atol=1e-5)  # barycentrics
    ng = np.abs(hf1[3:, tri]).max(axis=0)
    assert (np.abs(hf16[3:, tri] - hf1[3:, tri]).max(axis=0) <= 1e-5 * np.maximum(ng, 1.0)).all()
    # a curve hit is found by Embree's iterative root search, whose SIMD lanes round otherwise
    np.testing.assert_allclose(hf16[0, curve], hf1[0, curve], rtol=1e-4)
    np.testing.assert_allclose(hf16[1:3, curve], hf1[1:3, curve], rtol=0, atol=1e-3)
    if which == "instanced stage":
        assert (hi1[2] >= 0).sum() > 50  # copies hit, their global index decoded from instID / instPrimID
    if which == "curves stage":
        assert hi1[3].sum() > 20  # native curve hits
    # the shadow rays: the same rays, to 1.5 times their hit's distance (blocked by that hit) or half of it
    # (blocked by nothing closer), 2 units for the misses
    so = np.ascontiguousarray(np.concatenate([o, d]))
    even = np.arange(n) % 2 == 0
    st = np.where(hit, hf1[0] * np.where(even, 1.5, 0.5), 2.0).astype(np.float32)
    blocked = {}
    for width in (1, 16):
        out = np.zeros(n, dtype=np.bool_)
        _occluded_all(np.int64(width), accel.fn_occluded, accel.fn_occluded16, scenes, np.int64(len(parts)), so, st,
                      out)
        blocked[width] = out
    np.testing.assert_array_equal(blocked[16], blocked[1])
    assert blocked[1][hit & even].all() and not blocked[1][hit & ~even].any() and not blocked[1][~hit].any()
    # and what the accelerator's own occlusion query says of the same rays
    ref = accel.occluded(o.astype(np.float64), d.copy(), st.astype(np.float64))
    assert (ref != blocked[1]).mean() <= 0.002  # (its rows are prepared in float64: a grazing ray may differ)


def _render(frame, camera, packets, **kw):
    cfg = RenderConfig(spp=4, max_depth=6, rr_depth=2, packets=packets, aovs=frozenset({"beauty", "albedo"}), **kw)
    return render_frame(frame, camera, cfg, accel=make_accelerator(None, "embree"))


@pytest.mark.parametrize("which", ["glass table", "glass table, static and moving parts", "instanced stage",
                                   "curves stage"])
def test_a_render_in_packets_is_the_render_ray_by_ray(tmp_path, which, monkeypatch):
    monkeypatch.setattr(kernels, "ACTIVE", True)
    monkeypatch.setattr(fused, "ENABLED", True)
    frame, _ = _frames(tmp_path)[which]
    if which.startswith("glass"):
        camera = ts.table_camera(64, 36)
    else:
        from tests.test_render_fused_instances import AREA, _camera

        frame.lights = list(AREA)
        camera = _camera()
    off, on = _render(frame, camera, "off"), _render(frame, camera, "on")
    assert off.stats.beauty_path == on.stats.beauty_path == "fused"
    np.testing.assert_array_equal(on.beauty[..., 3], off.beauty[..., 3])
    a, b = off.beauty[..., :3].astype(np.float64), on.beauty[..., :3].astype(np.float64)
    differ = np.abs(a - b).max(axis=-1) > 1e-5 * max(a.max(), 1.0)
    assert differ.mean() <= 0.005  # a path a last bit sends elsewhere
    assert abs(a.mean() - b.mean()) <= 1e-3 * a.mean()
    assert a.mean() > 0.005
    for name in ("closest_rays", "shadow_rays"):
        assert abs(getattr(on.stats, name) - getattr(off.stats, name)) <= 1e-3 * getattr(off.stats, name)


def test_packets_take_the_lanes_by_octant_stably():
    rng = np.random.default_rng(5)
    for n in (0, 1, 7, 16, 63, GROUP):
        octants = rng.integers(0, 8, n)
        np.testing.assert_array_equal(_octant_order(octants.astype(np.int64)), np.argsort(octants, kind="stable"))


def test_packets_auto_follows_the_native_width_and_bad_values_are_refused():
    accel = make_accelerator(None, "embree")
    native = 16 in accel.native_packets
    assert fused.packet_width(RenderConfig(packets="auto"), accel) == (16 if native else 1)
    assert fused.packet_width(RenderConfig(packets="on"), accel) == 16
    assert fused.packet_width(RenderConfig(packets="off"), accel) == 1
    with pytest.raises(RenderError, match="packets"):
        RenderConfig(packets="32")
