"""usd/camera through StageScene: cameras against Gf.Camera, conform policies, render settings.

Real USD stages built in temp dirs (and corpus scenes when present).
"""

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender

from semantics_cli.errors import SceneError
from semantics_cli.usd.stage import StageScene
from tests import usd_helpers as H


# ------------------------------------------------------------------ camera
def gf_pixels(gfcam, points, width, height):
    frustum = gfcam.frustum
    m = np.array(frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix())
    clip = np.c_[points, np.ones(len(points))] @ m
    ndc = clip[:, :2] / clip[:, 3:4]
    return np.stack([(ndc[:, 0] + 1) * 0.5 * width, (1 - ndc[:, 1]) * 0.5 * height], axis=1), clip[:, 3]


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_camera_projection_matches_gf(tmp_path, projection):
    stage, path = H.new_stage(tmp_path)
    cam = UsdGeom.Camera.Define(stage, "/Rig/Cam")
    UsdGeom.Xform.Define(stage, "/Rig").AddRotateYOp().Set(25.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(1, 2, 10))
    cam.AddRotateXYZOp().Set(Gf.Vec3f(-10, 15, 5))
    cam.CreateProjectionAttr(projection)
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(30.0)  # not the image aspect: gets conformed
    cam.CreateHorizontalApertureOffsetAttr(2.0)
    cam.CreateVerticalApertureOffsetAttr(-1.5)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.5, 500))
    stage.Save()
    s = StageScene.open(path)
    width, height = 320, 180
    c = s.camera("/Rig/Cam", 0, width, height)
    assert c.projection == projection and c.path == "/Rig/Cam"
    assert c.horizontal_aperture / c.vertical_aperture == pytest.approx(width / height)
    np.testing.assert_allclose(c.world_from_cam, H.world_matrix(stage, "/Rig/Cam", 0), atol=1e-12)
    gfcam = cam.GetCamera(Usd.TimeCode(0))
    gfcam.horizontalAperture = c.horizontal_aperture
    gfcam.verticalAperture = c.vertical_aperture
    rng = np.random.default_rng(7)
    pts = c.position + rng.normal(scale=8.0, size=(2000, 3))
    pix, depth, valid = c.project(pts)
    ref, w = gf_pixels(gfcam, pts, width, height)
    if projection == "perspective":
        np.testing.assert_array_equal(valid, w > 0)
        assert (~valid).sum() > 100  # plenty of points behind the camera
        assert (pix[~valid] == 0).all()
    else:
        assert valid.all()
    # Gf.Camera keeps apertures in float32: agree to a thousandth of a pixel
    np.testing.assert_allclose(pix[valid], ref[valid], rtol=1e-7, atol=1e-3)
    np.testing.assert_allclose(
        c.clip_from_cam.T, np.array(gfcam.frustum.ComputeProjectionMatrix()), rtol=1e-6, atol=1e-9
    )
    assert (c.near, c.far) == (0.5, 500.0)


def test_conform_policies_and_rays(tmp_path):
    stage, path = H.new_stage(tmp_path)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 1, 5))
    stage.Save()
    s = StageScene.open(path)
    e = s.camera("/Cam", 0, 1920, 1080, "expand")
    assert (e.horizontal_aperture, e.vertical_aperture) == pytest.approx((42.6667, 24.0), abs=1e-4)
    cr = s.camera("/Cam", 0, 1920, 1080, "crop")
    assert (cr.horizontal_aperture, cr.vertical_aperture) == pytest.approx((36.0, 20.25))
    assert s.camera("/Cam", 0, 1920, 1080, "none").vertical_aperture == 24.0
    # rays through pixel centres project back onto those pixels
    xs, ys = np.meshgrid(np.arange(0, 1920, 97) + 0.5, np.arange(0, 1080, 61) + 0.5)
    o, d, tmax = e.rays(xs.ravel(), ys.ravel())
    pts = o + d * (0.3 * tmax)[:, None]
    pix, _, valid = e.project(pts)
    assert valid.all()
    np.testing.assert_allclose(pix, np.stack([xs.ravel(), ys.ravel()], axis=1), atol=1e-6)
    with pytest.raises(SceneError, match="/Cam"):
        s.camera("/Nope", 0, 10, 10)
    with pytest.raises(SceneError, match="conform"):
        s.camera("/Cam", 0, 10, 10, "stretch")
    with pytest.raises(SceneError):
        s.camera("/Cam", 0, 0, 10)


def test_cameras_and_render_settings(tmp_path):
    stage, path = H.new_stage(tmp_path)
    UsdGeom.Camera.Define(stage, "/A/Cam")
    UsdGeom.Camera.Define(stage, "/Proto/InnerCam")
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    inst = UsdGeom.Xform.Define(stage, "/Inst").GetPrim()
    inst.GetReferences().AddInternalReference("/Proto")
    inst.SetInstanceable(True)
    rs = UsdRender.Settings.Define(stage, "/Render/Settings")
    rs.CreateResolutionAttr(Gf.Vec2i(640, 360))
    rs.CreateCameraRel().SetTargets([Sdf.Path("/A/Cam")])
    rs.CreateAspectRatioConformPolicyAttr(UsdRender.Tokens.cropAperture)
    stage.Save()
    s = StageScene.open(path)
    assert s.cameras() == ["/A/Cam", "/Inst/InnerCam"]
    assert s.camera("/Inst/InnerCam", 0, 64, 48).path == "/Inst/InnerCam"  # an instance proxy
    rset = s.render_settings()
    assert rset.resolution == (640, 360) and rset.camera == "/A/Cam" and rset.conform == "crop"
    assert rset.path == "/Render/Settings"
    info = s.info()
    assert [c.path for c in info.cameras] == ["/A/Cam", "/Inst/InnerCam"]
    assert info.cameras[0].focal_length == pytest.approx(50.0)
    assert info.render_settings == rset
