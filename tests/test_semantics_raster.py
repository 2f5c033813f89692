"""semantics/raster: pixel boxes, projected bounds boxes and the scanline rasteriser."""

from __future__ import annotations

import numpy as np
from conftest import look_camera, make_frame

from semantics_cli.pipeline.semantics import raster as sem


def test_pixel_bboxes_match_brute_force():
    rng = np.random.default_rng(5)
    w, h, k = 37, 23, 6
    obj = rng.integers(-1, k - 1, size=h * w)  # object k - 1 never appears
    boxes, has = sem.pixel_bboxes(obj, k, w, h)
    img = obj.reshape(h, w)
    for i in range(k):  # test-side reference per object
        ys, xs = np.nonzero(img == i)
        assert has[i] == bool(xs.size)
        if xs.size:
            assert boxes[i].tolist() == [xs.min(), ys.min(), xs.max() + 1, ys.max() + 1]
    assert not has[k - 1] and boxes[k - 1].tolist() == [0, 0, 0, 0]


def _quad(cx, cy, z, half):
    p = [[cx - half, cy - half, z], [cx + half, cy - half, z], [cx + half, cy + half, z], [cx - half, cy + half, z]]
    return np.array([[p[0], p[1], p[2]], [p[0], p[2], p[3]]])


def _inside_count(tris_pix, w, h):
    """Pixel centres inside any of the 2D triangles (test-side brute force over all pixels)."""
    ys, xs = np.mgrid[0:h, 0:w]
    p = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)
    inside = np.zeros(p.shape[0], bool)
    for a, b, c in tris_pix:  # a handful of triangles
        def e(u, v):
            return (v[0] - u[0]) * (p[:, 1] - u[1]) - (v[1] - u[1]) * (p[:, 0] - u[0])
        e0, e1, e2 = e(a, b), e(b, c), e(c, a)
        inside |= ((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))
    return inside


def test_unoccluded_pixels_count_own_triangles():
    w, h = 64, 48
    cam = look_camera(width=w, height=h)
    front = _quad(0.0, 0.0, -5.0, 0.6)  # hides the middle of "back"
    back = _quad(0.3, 0.2, -8.0, 1.5)
    rotated = np.array([[[1.2, -1.0, -6.0], [2.5, -0.4, -6.5], [1.6, 0.6, -6.2]]])
    behind = _quad(0.0, 0.0, 5.0, 1.0)  # behind the camera: nothing
    frame = make_frame([front, back, rotated, behind])
    k = 4
    expect = []
    for soup in (front, back, rotated):
        pix, _, _ = cam.project(soup.reshape(-1, 3))
        expect.append(int(_inside_count(pix.reshape(-1, 3, 2), w, h).sum()))
    visible = np.full(w * h, -1)  # no visible pixels: pure raster counts
    got = sem.unoccluded_pixels(frame, cam, np.arange(k), k, visible)
    assert got.tolist() == expect + [0]
    assert all(e > 20 for e in expect)
    # visible pixels outside the object's own triangles are added (a stale render)
    visible[0] = 3  # pixel (0, 0), far from the "behind" object
    visible[1] = 0  # pixel (1, 0): not inside "front"
    got2 = sem.unoccluded_pixels(frame, cam, np.arange(k), k, visible)
    assert got2.tolist() == [expect[0] + 1, expect[1], expect[2], 1]
    # a tiny budget splits the work into many batches, same answer
    old = sem.PAIR_BUDGET
    try:
        sem.PAIR_BUDGET = 37
        assert sem.unoccluded_pixels(frame, cam, np.arange(k), k, visible).tolist() == got2.tolist()
    finally:
        sem.PAIR_BUDGET = old
    # objects left out of the table are ignored
    table = np.array([0, -1, 1, -1])
    assert sem.unoccluded_pixels(frame, cam, table, 2, np.full(w * h, -1)).tolist() == [expect[0], expect[2]]


def test_span_cache_reuses_unchanged_objects_only():
    """Frames through one SpanCache count what each frame counts alone, and what brute force counts."""
    w, h = 64, 48
    cam = look_camera(width=w, height=h)
    still = _quad(-0.8, 0.0, -6.0, 0.7)
    overlap = np.concatenate([_quad(0.9, 0.3, -6.0, 0.5), _quad(1.1, 0.1, -6.5, 0.5)])  # one object, two quads
    cache = sem.SpanCache()
    rng = np.random.default_rng(3)
    for step, dx in enumerate((0.0, 0.0, 0.35, 0.35, -0.2)):  # "moving" moves on some frames only
        moving = _quad(dx, -0.6, -5.0, 0.4)
        frame = make_frame([still, overlap, moving])
        visible = np.full(w * h, -1)
        visible[rng.choice(w * h, size=40, replace=False)] = rng.integers(0, 3, size=40)  # some off the triangles
        expect = []
        for i, soup in enumerate((still, overlap, moving)):
            pix, _, _ = cam.project(soup.reshape(-1, 3))
            expect.append(int((_inside_count(pix.reshape(-1, 3, 2), w, h) | (visible == i)).sum()))
        alone = sem.unoccluded_pixels(frame, cam, np.arange(3), 3, visible)
        cached = sem.unoccluded_pixels(frame, cam, np.arange(3), 3, visible, cache=cache)
        assert alone.tolist() == expect, step
        assert cached.tolist() == expect, step
    # a changed image size or object table starts over instead of reusing spans
    small = look_camera(width=32, height=24)
    frame = make_frame([still, overlap, moving])
    assert sem.unoccluded_pixels(frame, small, np.arange(3), 3, np.full(32 * 24, -1), cache=cache).tolist() == \
        sem.unoccluded_pixels(frame, small, np.arange(3), 3, np.full(32 * 24, -1)).tolist()


def test_loose_boxes_clamped_and_off_screen():
    cam = look_camera(width=64, height=48)
    frame = make_frame([_quad(0, 0, -5, 0.5), _quad(0, 0, -5, 50.0), _quad(100, 0, -5, 0.5)])
    rects, valid = sem.loose_bboxes(frame, cam, np.arange(3), 3)
    assert valid.tolist() == [True, True, False]
    assert rects[1].tolist() == [0.0, 0.0, 64.0, 48.0]
    assert 0 < rects[0, 0] < rects[0, 2] < 64 and 0 < rects[0, 1] < rects[0, 3] < 48



def test_instanced_copies_count_what_their_flattened_triangles_cover(tmp_path):
    """Copies small on screen are counted by casting at each copy alone (pipeline.semantics.instanced); the
    reference is the rasteriser over the same stage read flattened. Rotated, mirrored and scaled spheres, some
    straddling the image border, some through the near plane (those rasterised), and a visible-pixel image."""
    from pxr import Sdf, UsdGeom, Vt

    from semantics_cli.model.scene import flatten_instances
    from semantics_cli.pipeline.semantics.instanced import instanced_unoccluded
    from semantics_cli.render import accel
    from semantics_cli.usd.stage import StageScene
    from tests import usd_helpers as H

    stage, path = H.new_stage(tmp_path, "scatter.usda")
    rng = np.random.default_rng(3)
    pi = UsdGeom.PointInstancer.Define(stage, "/World/Scatter")
    UsdGeom.Sphere.Define(stage, "/World/Scatter/Protos/S").CreateRadiusAttr(0.3)
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/World/Scatter/Protos/S")])
    n = 300
    pos = np.c_[rng.uniform(-9, 9, (n, 2)), rng.uniform(-12, 9.5, n)]
    pi.CreateProtoIndicesAttr([0] * n)
    pi.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(pos.astype(np.float32)))
    scales = rng.uniform(0.3, 2, (n, 3))
    scales[::3, 0] *= -1
    pi.CreateScalesAttr(Vt.Vec3fArray.FromNumpy(scales.astype(np.float32)))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pi.CreateOrientationsAttr(Vt.QuathArray.FromNumpy(q.astype(np.float16)))
    stage.Save()
    a = StageScene.open(path, instancing="always").frame(0)
    b = StageScene.open(path, instancing="never").frame(0)
    assert a.instances and not b.instances
    xf = np.eye(4)
    xf[2, 3] = 10.0
    cam = look_camera(width=160, height=90, world_from_cam=xf)
    table = np.arange(n, dtype=np.int64)
    visible = np.full(160 * 90, -1, dtype=np.int64)
    if accel.has_embree:  # the objects the id pass sees, from a ray cast of the flattened frame
        o, d, tmax = cam.pixel_centre_rays()
        visible = accel.make_accelerator(b).closest_objects(o.T, d.T.astype(np.float32), tmax).astype(np.int64)
    got = sem.unoccluded_pixels(a, cam, table, n, visible)
    want = sem.unoccluded_pixels(b, cam, table, n, visible)
    inst = instanced_unoccluded(a, cam, table, n, visible)
    assert 50 < inst.handled.sum() < n  # most copies cast, the near and large ones rasterised
    assert inst.rays > 0 and (got > 0).sum() > 50
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(sem.unoccluded_pixels(flatten_instances(a), cam, table, n, visible), want)
