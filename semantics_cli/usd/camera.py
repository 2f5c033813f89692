"""Cameras and render settings of a stage, read into :class:`~semantics_cli.model.camera.Camera`.

Owns how a ``UsdGeom.Camera`` becomes the numpy camera: its ``Gf.Camera`` at a
time code, validated (positive apertures and focal length, a valid clipping
range, a non-degenerate transform), its aperture conformed to the image
(:func:`semantics_cli.model.camera.conform_aperture`), and its transform made
rigid (:func:`rigid_camera_transform`); and how the stage's
``UsdRender.Settings`` are read (:func:`read_render_settings`). The facade
:class:`~semantics_cli.usd.stage.StageScene` exposes them as ``cameras``,
``camera`` and ``render_settings``.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender  # the package __init__ registered our plugin first

from semantics_cli.errors import SceneError
from semantics_cli.model import camera as camera_model
from semantics_cli.model.info import CameraInfo, RenderSettings
from semantics_cli.usd.diagnostics import trap
from semantics_cli.usd.geometry import gf_to_np
from semantics_cli.usd.traversal import WORLD_PREDICATE

__all__ = [
    "RENDER_CONFORM_POLICIES",
    "camera_at",
    "camera_paths",
    "camera_prim",
    "camera_summary",
    "lens_warnings",
    "read_render_settings",
    "rigid_camera_transform",
]

#: UsdRender ``aspectRatioConformPolicy`` -> :data:`semantics_cli.model.camera.CONFORM_POLICIES`.
RENDER_CONFORM_POLICIES = {
    "expandAperture": "expand",
    "cropAperture": "crop",
    "adjustApertureWidth": "width",
    "adjustApertureHeight": "height",
    "adjustPixelAspectRatio": "none",
}


def rigid_camera_transform(gf) -> np.ndarray | None:
    """(4, 4) float64 camera-to-world of a Gf.Camera without scale or shear.

    The rotation is Gf.Frustum's (scale and shear removed, always right-handed),
    the position the transform's own translation (exact, even far from the origin).
    None when the transform is not finite or its axes are zero or coplanar (a zero scale).
    """
    full = gf_to_np(gf.transform)
    if not np.isfinite(full).all():
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        axes = np.linalg.norm(full[:3, :3], axis=0)
        if not (np.isfinite(axes) & (axes > 0)).all() or not abs(np.linalg.det(full[:3, :3] / axes)) > 1e-9:
            return None  # zero, overflowing or coplanar axes
    with trap() as caught:  # Gf's orthonormalisation warns on nearly singular input
        m = gf_to_np(gf.frustum.ComputeViewInverse())
        caught.Clear()
    if not np.isfinite(m).all():
        return None
    m[:3, 3] = full[:3, 3]
    m[3] = (0.0, 0.0, 0.0, 1.0)
    return m


def camera_paths(stage) -> list[str]:
    """Paths of every UsdGeom.Camera (instance proxies included), in traversal order."""
    return [str(p.GetPath()) for p in stage.Traverse(WORLD_PREDICATE) if p.IsA(UsdGeom.Camera)]


def camera_prim(stage, path: str):
    """The camera prim at ``path``, or None when ``path`` is not a camera's (or not a path)."""
    valid = isinstance(path, str) and path.startswith("/") and Sdf.Path.IsValidPathString(path)
    prim = stage.GetPrimAtPath(path) if valid else None
    if not prim or not prim.IsA(UsdGeom.Camera):
        return None
    return prim


def camera_at(prim, path: str, time: float, width: int, height: int, conform: str) -> camera_model.Camera:
    """The camera ``prim`` (asked for as ``path``) at a time code, conformed to ``width / height``.

    See :meth:`semantics_cli.usd.stage.StageScene.camera`.
    """
    if int(width) <= 0 or int(height) <= 0:
        raise SceneError(f"image resolution must be positive, got {width}x{height}")
    if conform not in camera_model.CONFORM_POLICIES:
        raise SceneError(f"unknown conform policy {conform!r} (one of {', '.join(camera_model.CONFORM_POLICIES)})")
    gf = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode(float(time)))
    ha, va = float(gf.horizontalAperture), float(gf.verticalAperture)
    near, far = float(gf.clippingRange.min), float(gf.clippingRange.max)
    if not (ha > 0 and va > 0 and gf.focalLength > 0):
        raise SceneError(
            f"camera {path}: apertures and focal length must be positive (got {ha}, {va}, {gf.focalLength})"
        )
    if not 0 <= near < far:
        raise SceneError(f"camera {path}: clipping range ({near}, {far}) is invalid")
    world_from_cam = rigid_camera_transform(gf)
    if world_from_cam is None:
        raise SceneError(
            f"camera {path}: its transform at time {float(time):g} is degenerate "
            "(a zero scale or non-finite values)"
        )
    cha, cva = camera_model.conform_aperture(ha, va, int(width), int(height), conform)
    ortho = gf.projection == Gf.Camera.Orthographic
    return camera_model.Camera(
        path=str(prim.GetPath()),
        world_from_cam=world_from_cam,
        projection="orthographic" if ortho else "perspective",
        focal_length=float(gf.focalLength),
        horizontal_aperture=float(cha),
        vertical_aperture=float(cva),
        horizontal_offset=float(gf.horizontalApertureOffset),
        vertical_offset=float(gf.verticalApertureOffset),
        near=near,
        far=far,
        width=int(width),
        height=int(height),
    )


def lens_warnings(stage, path: str, times) -> list[str]:
    """What the renderer's pinhole camera with an instantaneous shutter leaves out of the camera at ``path``.

    One line for depth of field (``fStop`` > 0 at any of ``times``) and one for motion blur
    (``shutter:close`` after ``shutter:open``); none when the camera authors neither.
    """
    prim = camera_prim(stage, path)
    if prim is None:
        return []
    cam = UsdGeom.Camera(prim)
    lines = []
    stops = [float(cam.GetFStopAttr().Get(Usd.TimeCode(float(t))) or 0.0) for t in times]  # loop over frames
    if max(stops, default=0.0) > 0.0:
        lines.append(f"{path}: fStop {max(stops):g} (depth of field) is not rendered: the camera is a pinhole")
    opened = float(cam.GetShutterOpenAttr().Get() or 0.0)
    closed = float(cam.GetShutterCloseAttr().Get() or 0.0)
    if closed > opened:
        lines.append(f"{path}: shutter {opened:g}..{closed:g} (motion blur) is not rendered: every frame is an "
                     "instant at its time code")
    return lines


def camera_summary(stage, path: str, time: float) -> CameraInfo:
    """The authored lens of the camera at ``path`` at a time code (for ``info``)."""
    gf = UsdGeom.Camera(stage.GetPrimAtPath(path)).GetCamera(Usd.TimeCode(time))
    return CameraInfo(
        path=path,
        projection="orthographic" if gf.projection == Gf.Camera.Orthographic else "perspective",
        focal_length=float(gf.focalLength),
        horizontal_aperture=float(gf.horizontalAperture),
        vertical_aperture=float(gf.verticalAperture),
        horizontal_offset=float(gf.horizontalApertureOffset),
        vertical_offset=float(gf.verticalApertureOffset),
        clipping_range=(float(gf.clippingRange.min), float(gf.clippingRange.max)),
    )


def read_render_settings(stage) -> RenderSettings | None:
    """The stage's UsdRender.Settings; see :meth:`semantics_cli.usd.stage.StageScene.render_settings`."""
    settings = UsdRender.Settings.GetStageRenderSettings(stage)
    if not settings:
        for prim in stage.Traverse(WORLD_PREDICATE):
            if prim.IsA(UsdRender.Settings):
                settings = UsdRender.Settings(prim)
                break
    if not settings:
        return None
    res = settings.GetResolutionAttr().Get()
    targets = settings.GetCameraRel().GetForwardedTargets()
    policy = str(settings.GetAspectRatioConformPolicyAttr().Get())
    return RenderSettings(
        path=str(settings.GetPath()),
        resolution=(int(res[0]), int(res[1])),
        camera=str(targets[0]) if targets else "",
        conform=RENDER_CONFORM_POLICIES.get(policy, "expand"),
        pixel_aspect_ratio=float(settings.GetPixelAspectRatioAttr().Get()),
    )
