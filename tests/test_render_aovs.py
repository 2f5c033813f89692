"""AOVs, determinism, worker counts, scale invariance and memory bounds of render_frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from semantics_cli.errors import RenderError
from semantics_cli.model.camera import Camera
from semantics_cli.model.scene import FrameScene, Light, Material
from semantics_cli.render import (
    RenderConfig,
    RenderPool,
    has_embree,
    make_accelerator,
    plan_tiles,
    primary_hits,
    render_frame,
)
from semantics_cli.render.film import PixelFilter
from semantics_cli.render.sampling import PAIR_FILTER, PathSampler
from semantics_cli.render.testscenes import (
    GLASS_CLEAR,
    box,
    frame_from_meshes,
    look_at_camera,
    quad,
    translate,
    uv_sphere,
)

pytestmark = pytest.mark.skipif(not has_embree, reason="embreex not installed")


def _scene(scale: float = 1.0) -> tuple[FrameScene, Camera]:
    s = scale
    meshes = [
        quad(8.0, 8.0, 2),
        uv_sphere(0.6, 16, 32).transformed(translate(-0.7, 0.3, 0.6)),
        box((0.8, 0.8, 0.8)).transformed(translate(0.8, -0.2, 0.4)),
        uv_sphere(0.35, 12, 24).transformed(translate(0.2, -0.9, 0.35)),
    ]
    meshes = [m.transformed(np.diag([s, s, s, 1.0])) for m in meshes]
    materials = (
        Material(diffuse_color=(0.6, 0.6, 0.6), roughness=0.7),
        Material(diffuse_color=(0.8, 0.3, 0.2), metallic=1.0, roughness=0.3),
        GLASS_CLEAR,
    )
    lights = (
        Light("/sun", "distant", np.eye(4), (2.0, 2.0, 2.0), angle=1.0, normalize=True),
        Light("/bulb", "sphere", translate(1.5 * s, -1.5 * s, 2.5 * s), (20.0,) * 3, radius=0.3 * s),
    )
    frame = frame_from_meshes(meshes, materials=materials, material_index=[0, 1, 0, 2], lights=lights)
    cam = look_at_camera((3.5 * s, -3.0 * s, 2.2 * s), (0.0, 0.0, 0.4 * s), width=48, height=32,
                         near=0.01 * s, far=100.0 * s)
    return frame, cam


MASKS = np.array([[1, 0, 7], [2, 0, 0], [4, 2**63, 0], [8, 1, 2**64 - 1]], dtype=np.uint64)


def test_aovs_are_consistent():
    frame, cam = _scene()
    res = render_frame(frame, cam, RenderConfig(spp=16), object_masks=MASKS)
    h, w = cam.height, cam.width
    assert res.beauty.shape == (h, w, 4) and res.beauty.dtype == np.float32
    assert res.object_id.dtype == np.int32 and res.mask.dtype == np.uint64 and res.mask.shape == (h, w, 3)
    # mask = object_masks[object_id], zero on background, never filtered
    hit = res.object_id >= 0
    np.testing.assert_array_equal(res.mask[hit], MASKS[res.object_id[hit]])
    np.testing.assert_array_equal(res.mask[~hit], 0)
    assert set(np.unique(res.object_id)) == {-1, 0, 1, 2, 3}
    # primary_hits at pixel centres is exactly the object_id AOV
    ys, xs = np.divmod(np.arange(h * w), w)
    ids = primary_hits(frame, cam, None, xs + 0.5, ys + 0.5)
    np.testing.assert_array_equal(ids.reshape(h, w), res.object_id)
    # depth: camera-space z of the centre hit
    o, d, _ = cam.rays(xs + 0.5, ys + 0.5)
    floor_px = (res.object_id.ravel() == 0)
    t_floor = -o[floor_px, 2] / d[floor_px, 2]
    p = o[floor_px] + t_floor[:, None] * d[floor_px]
    np.testing.assert_allclose(res.depth.ravel()[floor_px], -cam.to_camera(p)[:, 2], rtol=1e-4)
    assert np.isinf(res.depth[~hit]).all()
    # normal: the floor faces +Z, every normal faces the camera
    np.testing.assert_allclose(res.normal.reshape(-1, 3)[floor_px], np.tile([0.0, 0.0, 1.0], (floor_px.sum(), 1)), atol=1e-6)
    np.testing.assert_array_equal(res.normal[~hit], 0.0)
    # coverage: descending, at most 1, background never ranked
    cov = res.crypto_coverage
    assert (np.diff(cov, axis=-1) <= 1e-7).all()
    assert (cov.sum(axis=-1) <= 1 + 1e-5).all()
    assert ((res.crypto_ids == -1) == (cov == 0)).all()
    np.testing.assert_allclose(cov.sum(axis=-1), res.beauty[..., 3], atol=1e-6)  # alpha = object coverage
    assert np.isfinite(res.beauty).all() and (res.beauty >= 0).all()


def test_top_coverage_rank_is_the_majority_object():
    frame, cam = _scene()
    cfg = RenderConfig(spp=16, filter="gaussian", aovs={"crypto"})
    res = render_frame(frame, cam, cfg)
    assert res.beauty is None and res.object_id is None
    # regenerate the same camera samples and trace them with primary_hits
    n = cam.width * cam.height
    pixel = np.repeat(np.arange(n), cfg.spp)
    sample = np.tile(np.arange(cfg.spp), n)
    keys = PathSampler(cfg.seed, cfg.frame_index).path_keys(pixel, sample)
    offsets, weights = PixelFilter(cfg.filter).sample(*PathSampler(cfg.seed, cfg.frame_index).get2d(PAIR_FILTER, keys))
    ys, xs = np.divmod(pixel, cam.width)
    obj = primary_hits(frame, cam, None, xs + offsets[:, 0], ys + offsets[:, 1])
    counts = np.zeros((n, frame.num_objects + 1))
    np.add.at(counts, (pixel, obj + 1), weights)
    best = np.max(counts[:, 1:], axis=1)
    unique_best = (counts[:, 1:] == best[:, None]).sum(axis=1) == 1
    covered = best > 0
    top = res.crypto_ids.reshape(n, -1)[:, 0]
    sel = covered & unique_best
    assert sel.sum() > 0.5 * n
    np.testing.assert_array_equal(top[sel], np.argmax(counts[:, 1:], axis=1)[sel])
    np.testing.assert_allclose(res.crypto_coverage.reshape(n, -1)[sel, 0], (best / counts.sum(axis=1))[sel], rtol=1e-6)
    np.testing.assert_array_equal(top[~covered], -1)


def test_deterministic_across_runs_workers_and_batches():
    frame, cam = _scene()
    cfg = RenderConfig(spp=8, batch_size=4096)
    a = render_frame(frame, cam, cfg, object_masks=MASKS)
    b = render_frame(frame, cam, cfg, object_masks=MASKS)
    assert a.beauty.tobytes() == b.beauty.tobytes()
    assert a.crypto_coverage.tobytes() == b.crypto_coverage.tobytes()
    for kind in ("process", "thread"):
        with RenderPool(2, kind) as pool:
            c = render_frame(frame, cam, dataclasses.replace(cfg, workers=2, parallel=kind), pool=pool, object_masks=MASKS)
        assert c.beauty.tobytes() == a.beauty.tobytes(), kind
        assert c.crypto_ids.tobytes() == a.crypto_ids.tobytes(), kind
        np.testing.assert_array_equal(c.mask, a.mask)
        assert c.stats.workers == 2
    # a different batch size changes the tiling, not the samples: same image up to float summation order
    d = render_frame(frame, cam, dataclasses.replace(cfg, batch_size=1 << 16))
    np.testing.assert_allclose(d.beauty, a.beauty, rtol=1e-5, atol=1e-6)
    e = render_frame(frame, cam, dataclasses.replace(cfg, seed=1))
    assert not np.array_equal(e.beauty, a.beauty)


def test_process_pool_reuses_static_scene_across_frames():
    frame, cam = _scene()
    frame.dynamic = np.array([False, True, False, False])
    cfg = RenderConfig(spp=2, workers=2, aovs={"object_id"})
    with RenderPool(2, "process") as pool:
        for shift in (0.0, 0.1, 0.2):  # loop over frames: the metal sphere moves
            moved = dataclasses.replace(frame, vertices=frame.vertices.copy())
            sel = np.unique(frame.triangles[frame.tri_object == 1])
            moved.vertices[sel, 0] += shift
            res = render_frame(moved, cam, cfg, pool=pool)
            ys, xs = np.divmod(np.arange(cam.width * cam.height), cam.width)
            np.testing.assert_array_equal(res.object_id.ravel(), primary_hits(moved, cam, None, xs + 0.5, ys + 0.5))
        assert pool.static_builds == [1, 1]


@pytest.mark.parametrize("scale", [1e-4, 1e5])
def test_scale_invariance(scale):
    cfg = RenderConfig(spp=8)
    ref = render_frame(*_scene(1.0), cfg)
    big = render_frame(*_scene(scale), cfg)
    np.testing.assert_array_equal(big.object_id, ref.object_id)
    diff = np.abs(big.beauty - ref.beauty)
    # measured: largest difference 1.9e-6 (1e5) and 2.2e-7 (1e-4), mean 1.8e-8 of the mean: float32 rounding
    assert diff.mean() < 1e-6 * ref.beauty[..., :3].mean()
    assert diff.max() < 1e-5  # every pixel identical up to rounding


def test_tiles_bound_memory_and_cover_the_image():
    cfg = RenderConfig(spp=256, batch_size=1 << 18)
    tiles = plan_tiles(1920, 1080, cfg)
    beauty = [t for t in tiles if t.kind == "beauty"]
    assert max(t.count for t in beauty) * cfg.spp <= cfg.batch_size
    assert sum(t.count for t in beauty) == 1920 * 1080
    starts = np.array([t.start for t in beauty])
    assert (np.diff(np.sort(starts)) > 0).all()


def test_invalid_inputs_raise_render_errors():
    frame, cam = _scene()
    with pytest.raises(RenderError, match="spp"):
        RenderConfig(spp=0)
    with pytest.raises(RenderError, match="unknown AOV"):
        RenderConfig(aovs={"beauty", "glow"})
    with pytest.raises(RenderError, match="pixel filter"):
        RenderConfig(filter="mitchell")
    for bad in (-0.5, float("nan")):  # a light-path rate below 0 (or none)
        with pytest.raises(RenderError, match="light_paths"):
            RenderConfig(light_paths=bad)
    with pytest.raises(RenderError, match="object_masks"):
        render_frame(frame, cam, RenderConfig(spp=1), object_masks=MASKS.astype(np.int64))
    acc = make_accelerator(frame)
    assert primary_hits(frame, cam, acc, np.array([24.0]), np.array([16.0])).dtype == np.int32


def test_caller_owned_pool_keeps_its_workers_between_frames():
    frame, cam = _scene()
    acc = make_accelerator(frame)
    cfg = RenderConfig(spp=2, workers=2, aovs={"object_id"})
    pool = RenderPool(2, "process", "embree")
    assert not pool.started  # the workers start on first use
    a = render_frame(frame, cam, cfg, accel=acc, pool=pool)
    pids = [p.pid for p in pool._procs]
    b = render_frame(frame, cam, cfg, accel=acc, pool=pool)
    assert pool.started and [p.pid for p in pool._procs] == pids
    assert not hasattr(acc, "_render_pool")  # the pool is the caller's, not stashed on the accelerator
    np.testing.assert_array_equal(a.object_id, b.object_id)
    pool.close()
    assert not pool.started
    with pytest.raises(RenderError, match="closed"):
        render_frame(frame, cam, cfg, pool=pool)


def test_fast_traversal_keeps_pixel_centre_aovs_and_determinism():
    """``traversal="fast"``: the beauty changes (other hits at shared edges are allowed, at most a few), the
    pixel-centre AOVs and the Cryptomatte coverage do not by one bit, and the beauty stays a pure function of
    the seed for any worker count."""
    frame, cam = _scene()
    cfg = RenderConfig(spp=4, batch_size=4096, aovs={"beauty", "object_id", "depth", "normal", "crypto"})
    robust = render_frame(frame, cam, cfg, object_masks=MASKS)
    fast_cfg = dataclasses.replace(cfg, traversal="fast")
    fast = render_frame(frame, cam, fast_cfg, object_masks=MASKS)
    for name in ("object_id", "mask", "depth", "normal", "crypto_ids", "crypto_coverage"):
        assert getattr(fast, name).tobytes() == getattr(robust, name).tobytes(), name
    # same estimator: the two beauties agree to Monte Carlo noise (the image means within 2 %)
    assert abs(fast.beauty[..., :3].mean() / robust.beauty[..., :3].mean() - 1.0) < 0.02
    with RenderPool(2) as pool:
        two = render_frame(frame, cam, dataclasses.replace(fast_cfg, workers=2), pool=pool, object_masks=MASKS)
    assert two.beauty.tobytes() == fast.beauty.tobytes()
    np.testing.assert_array_equal(two.mask, robust.mask)


def test_unknown_traversal_is_a_render_error():
    with pytest.raises(RenderError, match="traversal"):
        RenderConfig(traversal="exact")


def test_tail_tiles_are_smaller_and_change_no_pixel(monkeypatch):
    """The last two full tiles' pixels (and the partial one) are traced in quarter tiles; pixels do not depend on it."""
    from semantics_cli.render import tiles as tiles_module

    cfg = RenderConfig(spp=64, aovs={"beauty"})
    beauty = [t for t in plan_tiles(640, 360, cfg) if t.kind == "beauty"]
    step = cfg.batch_size // cfg.spp  # 4096 pixels
    # 230400 pixels = 56 full tiles + 1024: 54 full, then 2 * 4096 + 1024 pixels in 1024-pixel tiles
    assert [t.count for t in beauty] == [step] * 54 + [step // 4] * 9
    assert [t.start for t in beauty] == list(np.cumsum([0] + [t.count for t in beauty[:-1]]))
    frame, cam = _scene()
    small = RenderConfig(spp=8, batch_size=8 * 96, aovs={"beauty", "crypto"})  # 96-pixel tiles: 16 of them
    assert [t.count for t in plan_tiles(cam.width, cam.height, small)][-8:] == [24] * 8
    tapered = render_frame(frame, cam, small)
    monkeypatch.setattr(tiles_module, "_TAPER_SPLIT", 1)  # the tail in full tiles, as before the taper
    assert [t.count for t in plan_tiles(cam.width, cam.height, small)][-2:] == [96, 96]
    plain = render_frame(frame, cam, small)
    assert tapered.beauty.tobytes() == plain.beauty.tobytes()
    assert tapered.crypto_coverage.tobytes() == plain.crypto_coverage.tobytes()


def test_small_frames_are_shared_out_in_enough_tiles_and_change_no_pixel(monkeypatch):
    """A frame ``batch_size`` would give fewer than ``MIN_BEAUTY_TILES`` beauty tiles (a 320x180 frame at 4 spp was
    one tile: one worker's) gets that many, none of fewer than ``_MIN_TILE_PATHS`` paths; the pixels, the
    Cryptomatte coverage and the ids do not depend on the plan."""
    from semantics_cli.render import tiles as tiles_module

    least = tiles_module._MIN_TILE_PATHS
    for spp in (1, 4, 16, 64):
        beauty = [t for t in plan_tiles(320, 180, RenderConfig(spp=spp, aovs={"beauty"})) if t.kind == "beauty"]
        assert len(beauty) >= min(tiles_module.MIN_BEAUTY_TILES, 320 * 180 * spp // least)  # 3 at 1 spp, else 16
        assert min(t.count for t in beauty[:-1]) * spp >= least // tiles_module._TAPER_SPLIT  # (the taper's)
        assert sum(t.count for t in beauty) == 320 * 180
    # a frame that already has enough tiles keeps batch_size's
    assert plan_tiles(1920, 1080, RenderConfig(spp=16, aovs={"beauty"}))[0].count == (1 << 18) // 16
    frame, cam = _scene()
    cfg = RenderConfig(spp=64, aovs={"beauty", "crypto", "object_id"}, workers=1)
    assert [t.count for t in plan_tiles(cam.width, cam.height, cfg) if t.kind == "beauty"][:5] == [256] * 4 + [64]
    shared = render_frame(frame, cam, cfg)
    monkeypatch.setattr(tiles_module, "MIN_BEAUTY_TILES", 0)  # the plan before: batch_size's tiles only
    assert len([t for t in plan_tiles(cam.width, cam.height, cfg) if t.kind == "beauty"]) == 1
    whole = render_frame(frame, cam, cfg)
    assert shared.beauty.tobytes() == whole.beauty.tobytes()
    assert shared.crypto_coverage.tobytes() == whole.crypto_coverage.tobytes()
    assert np.array_equal(shared.object_id, whole.object_id)
