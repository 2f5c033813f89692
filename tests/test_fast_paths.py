"""The mask/id pass's and decode's fast paths against the general code and brute force."""

import dataclasses

import numpy as np
import pytest

from semantics_cli.pipeline.decode.pairs import pair_reduce
from semantics_cli.pipeline.semantics.raster import pixel_bboxes, pixel_runs
from semantics_cli.render.accel_embree import Accelerator
from semantics_cli.render.camera import generate_camera_rays
from semantics_cli.usd.stage import StageScene
from tests.conftest import TABLE


def _blocky_image(rng, h=37, w=53, k=6):
    """Objects in rectangles and noise: long runs, short runs, background (-1) and a foreign value (-2)."""
    img = np.full((h, w), -1, dtype=np.int64)
    for i in range(k):
        y0, x0 = rng.integers(0, h - 5), rng.integers(0, w - 5)
        img[y0 : y0 + rng.integers(2, 20), x0 : x0 + rng.integers(2, 30)] = i
    noise = rng.random((h, w)) < 0.05
    img[noise] = rng.integers(-2, k, size=noise.sum())
    return img


def test_pixel_runs_cover_exactly_the_object_pixels():
    rng = np.random.default_rng(1)
    img = _blocky_image(rng)
    cuts = (np.arange(img.shape[1]) // 8)[None, :].repeat(img.shape[0], 0)
    start, length, obj = pixel_runs(img, img.shape[1], cuts=cuts)
    flat = img.reshape(-1)
    rebuilt = np.full(flat.size, -1)
    for s, n, o in zip(start, length, obj, strict=True):  # brute force over runs
        assert (s % img.shape[1]) + n <= img.shape[1]  # no run crosses a row end
        assert len(set(cuts.reshape(-1)[s : s + n])) == 1  # nor a cut
        assert (flat[s : s + n] == o).all()
        rebuilt[s : s + n] = o
    assert np.array_equal(rebuilt, np.where(flat >= 0, flat, -1))


def test_pixel_bboxes_match_brute_force():
    rng = np.random.default_rng(2)
    for _ in range(5):
        img = _blocky_image(rng)
        k = 7  # object 6 never appears
        boxes, has = pixel_bboxes(img.reshape(-1), k, img.shape[1], img.shape[0])
        for i in range(k):  # brute force per object
            ys, xs = np.nonzero(img == i)
            assert has[i] == bool(ys.size)
            want = [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1] if ys.size else [0, 0, 0, 0]
            assert boxes[i].tolist() == want


def test_run_weighted_pairs_equal_pixel_pairs():
    rng = np.random.default_rng(3)
    img = _blocky_image(rng)
    h, w = img.shape
    block = ((np.arange(h) // 9)[:, None] * 7 + (np.arange(w) // 8)[None, :]).reshape(-1)
    obj = img.reshape(-1)
    sel = np.flatnonzero(obj >= 0)
    keys, counts, _, _ = pair_reduce(block[sel], obj[sel], 6, int(block.max()) + 1)
    start, length, robj = pixel_runs(obj, w, cuts=block)
    rkeys, _, sums, _ = pair_reduce(block[start], robj, 6, int(block.max()) + 1, weights=length)
    assert np.array_equal(keys, rkeys) and np.array_equal(counts, np.rint(sums).astype(np.int64))


@pytest.mark.parametrize("share", [1e9, 0.0], ids=["one-scene", "static-then-dynamic"])
def test_closest_objects_are_the_intersect_objects(share, monkeypatch):
    """The mask/id pass's object-only query against the full closest-hit query, on the table's frames."""
    from semantics_cli.render import accel_embree

    monkeypatch.setattr(accel_embree, "WHOLE_SCENE_STATIC_SHARE", share)
    stage = StageScene.open(TABLE)
    cam_path = stage.cameras()[0]
    for t in (1.0, 60.0):
        frame = stage.frame(t)
        camera = stage.camera(cam_path, t, 160, 90, "expand")
        rays = generate_camera_rays(camera, np.arange(160 * 90), np.array([0.5, 0.5]))
        hits = rays.tmax * np.linspace(0.0, 1.2, rays.tmax.size)  # far planes from 0 to beyond the scene
        for f in (frame, dataclasses.replace(frame, dynamic=None)):  # static + dynamic, all static
            acc = Accelerator(f)
            assert acc.whole_pays() == (share > 0 or f.dynamic is None)
            for tmax in (rays.tmax, hits):
                want = acc.intersect(rays.origins, rays.directions, tmax).object
                got = acc.closest_objects(rays.origins, rays.directions, tmax)
                assert got.dtype == np.int32 and np.array_equal(got, want)
                assert (want >= 0).any() and (tmax is rays.tmax or (want < 0).any())


def test_centre_pass_reuses_a_still_cameras_rays_and_stays_exact():
    """Frames of a still camera trace the cached rays; the ids equal a fresh intersect of fresh rays."""
    from semantics_cli.render import path
    from semantics_cli.render.config import RenderConfig
    from semantics_cli.render.integrator import render_frame

    stage = StageScene.open(TABLE)
    cam_path = stage.cameras()[0]
    path._CENTRE_RAYS.clear()
    for t in (1.0, 30.0, 90.0):
        frame = stage.frame(t)
        camera = stage.camera(cam_path, t, 96, 54, "expand")
        acc = Accelerator(frame)
        got = render_frame(frame, camera, RenderConfig(aovs=frozenset({"object_id"})), accel=acc).object_id
        rays = generate_camera_rays(camera, np.arange(96 * 54), np.array([0.5, 0.5]))
        want = Accelerator(frame).intersect(rays.origins, rays.directions, rays.tmax).object.reshape(54, 96)
        assert np.array_equal(got, want)
    assert len({k[0] for k in path._CENTRE_RAYS}) == 1  # one camera's rays kept
    wide = stage.camera(cam_path, 1.0, 64, 36, "expand")
    render_frame(stage.frame(1.0), wide, RenderConfig(aovs=frozenset({"object_id"})))
    assert all(k[2] <= 64 * 36 for k in path._CENTRE_RAYS)  # a new camera replaced them


@pytest.mark.parametrize("hint", [False, True], ids=["noted-first", "still-camera-hint"])
def test_still_camera_keeps_static_hits_and_stays_exact(hint):
    """One accelerator across frames of a still camera: from the second frame on only the moving triangles are
    traced, clipped to the kept static hits; every frame's ids equal a fresh accelerator's full closest-hit query
    (one scene of every triangle) of fresh rays, also after a 'static' object moves and when the camera moves."""
    from semantics_cli.render import path
    from semantics_cli.render.config import RenderConfig
    from semantics_cli.render.integrator import render_frame

    stage = StageScene.open(TABLE)
    cam_path = stage.cameras()[0]
    w, h = 160, 90
    path._CENTRE_RAYS.clear()
    acc = Accelerator()
    acc.expect_still_rays = hint  # what a render session says of a camera that does not move
    reuses = []
    frames = [(t, stage.frame(t), stage.camera(cam_path, t, w, h, "expand")) for t in (1.0, 20.0, 45.0, 60.0, 75.0,
                                                                                     90.0)]
    t, f, cam = frames[2]
    static_object = int(np.flatnonzero(~np.asarray(f.dynamic))[0])
    moved = dataclasses.replace(f, vertices=f.vertices.copy())
    moved.vertices[np.unique(f.triangles[f.tri_object == static_object])] += 3.0  # flagged static, yet moved
    frames.insert(3, (t, moved, cam))
    turned = dataclasses.replace(cam, world_from_cam=cam.world_from_cam.copy())
    turned.world_from_cam[:3, 3] += np.array([5.0, 0.0, 0.0])
    frames.append((90.0, frames[-1][1], turned))
    for t, frame, camera in frames:  # loop over frames
        acc.update(frame)
        got = render_frame(frame, camera, RenderConfig(aovs=frozenset({"object_id"})), accel=acc).object_id
        rays = generate_camera_rays(camera, np.arange(w * h), np.array([0.5, 0.5]))
        fresh = Accelerator(frame)
        assert fresh.whole_pays()  # the reference traces one scene of every triangle
        want = fresh.intersect(rays.origins, rays.directions, rays.tmax).object.reshape(h, w)
        assert np.array_equal(got, want), t
        seen = np.unique(want)
        assert len(seen) >= 3 and np.asarray(frame.dynamic)[seen[seen >= 0]].any()  # moving objects in view
        reuses.append(acc.static_hit_reuses)
    # frame 1 notes the rays, 20 keeps their static hits, 45 reuses them; the moved 'static' object rebuilds the
    # static scene, and so does frame 60 (the object back in place): 60 notes, 75 keeps, 90 reuses; the moved
    # camera's new rays are traced in full
    assert acc.static_builds == 3
    if not hint:
        a, b = reuses[2], reuses[6]
        assert reuses == [0, 0, a, a, a, a, b, b] and b > a > 0
    else:  # kept from the first sight of the rays: frame 20 already reuses, and 75 after the rebuilds
        a, b, c = reuses[1], reuses[2], reuses[5]
        assert reuses == [0, a, b, b, b, c, reuses[6], reuses[6]] and 0 < a < b < c < reuses[6]


def test_a_moving_cameras_rays_leave_nothing_behind():
    """New ray arrays every frame (a moving camera) are never kept: what was noted for them goes with them."""
    import gc

    from semantics_cli.render import accel_embree
    from semantics_cli.render.testscenes import box, frame_from_meshes, translate, uv_sphere

    frame = frame_from_meshes([uv_sphere(1.0, 10, 20), box((1.0, 2.0, 0.5)).transformed(translate(2.5, 0.0, 0.0))],
                              dynamic=[False, True])
    acc = Accelerator(frame)
    rng = np.random.default_rng(4)
    n = accel_embree.FEW_RAYS
    for _ in range(20):  # loop over frames, each with its own rays
        origins = np.vstack([rng.uniform(-3, 4, n), rng.uniform(-2, 2, n), np.full(n, 6.0)])
        d = np.tile(np.array([[0.0], [0.0], [-1.0]], dtype=np.float32), (1, n))
        o, dr, tfar = acc.prepare_rays(origins, d, np.inf)
        want = acc.intersect(origins, d, np.inf).object
        assert np.array_equal(acc.closest_objects_prepared(o, dr, tfar.copy()), want)
        del o, dr, tfar
        gc.collect()
    kept = acc._static_hits
    assert len(kept._seen) <= 1 and not kept._hits and acc.static_hit_reuses == 0
