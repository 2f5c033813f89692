"""What a :class:`~semantics_cli.usd.stage.StageScene` answers about its stage: cameras, render settings, bounds, info.

:class:`StageQueries` is a part of the stage facade (a mixin: it uses the
facade's stage, object table and frames): the cameras
(:mod:`semantics_cli.usd.camera` reads them), the render settings, the stage's
world bounds and what ``scenesem info`` reports.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdLux, UsdShade

from semantics_cli.errors import SceneError
from semantics_cli.model import camera as camera_model
from semantics_cli.model.info import LightInfo, ObjectInfo, RenderSettings, StageInfo
from semantics_cli.usd import camera as usdcam
from semantics_cli.usd.diagnostics import trap, usd_errors
from semantics_cli.usd.traversal import WORLD_PREDICATE

__all__ = ["StageQueries"]


class StageQueries:
    """Cameras, render settings, bounds and info of a :class:`~semantics_cli.usd.stage.StageScene`."""

    # ------------------------------------------------------------ cameras
    @usd_errors
    def cameras(self) -> list[str]:
        """Paths of every UsdGeom.Camera (instance proxies included), in traversal order."""
        if self._cameras is None:
            self._cameras = usdcam.camera_paths(self._stage)
        return list(self._cameras)

    @usd_errors
    def camera(
        self, path: str, time: float, width: int, height: int, conform: str = "expand"
    ) -> camera_model.Camera:
        """A camera at a time code, its aperture conformed to ``width / height``.

        Parameters
        ----------
        path : str
            Camera prim path.
        time : float
        width, height : int
            Image resolution in pixels.
        conform : str
            One of :data:`semantics_cli.model.camera.CONFORM_POLICIES`.

        Returns
        -------
        semantics_cli.model.camera.Camera
            ``world_from_cam`` is rigid: like ``Gf.Frustum`` (USD's own frustum,
            ``SetPositionAndRotationFromMatrix``), the scale and shear of the
            camera's transform are dropped, so clipping range and orthographic
            window stay in world units under a scaled ancestor.

        Raises
        ------
        SceneError
            Unknown path (the message lists the stage's cameras), bad resolution,
            bad policy or a degenerate camera.
        """
        prim = usdcam.camera_prim(self._stage, path)
        if prim is None:
            available = ", ".join(self.cameras()) or "none"
            raise SceneError(f"no camera {path!r} in {self.root_layer_path} (cameras: {available})")
        return usdcam.camera_at(prim, path, time, width, height, conform)

    @usd_errors
    def render_settings(self) -> RenderSettings | None:
        """The stage's UsdRender.Settings (the nominated one, else the first found); None when it has none."""
        return usdcam.read_render_settings(self._stage)

    # ------------------------------------------------------- info, bounds
    @usd_errors
    def bounds_world(self, time: float) -> np.ndarray:
        """Stage world bounds at a time code (default and render purposes).

        From ``UsdGeom.BBoxCache``; when that is empty or not finite (e.g. a
        mesh with infinite points) the union of this reader's object bounds at
        that frame is used instead.

        Returns
        -------
        (2, 3) float64
            Min and max corners; all NaN when nothing has bounds.
        """
        cache = UsdGeom.BBoxCache(Usd.TimeCode(float(time)), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
        with trap() as caught:
            rng = cache.ComputeWorldBound(self._stage.GetPseudoRoot()).ComputeAlignedRange()
            caught.Clear()
        if not rng.IsEmpty():
            box = np.array([rng.GetMin(), rng.GetMax()], dtype=np.float64)
            if np.isfinite(box).all():
                return box
        fs = self.frame(time)
        b = fs.bounds[fs.present]
        if b.shape[0] == 0:
            return np.full((2, 3), np.nan)
        return np.stack([b[:, 0].min(axis=0), b[:, 1].max(axis=0)])

    @usd_errors
    def info(self) -> StageInfo:
        """What ``scenesem info`` reports: metadata, cameras and objects at the start time, materials, lights."""
        t0 = self.start_time
        fs = self.frame(t0)
        tri_counts = np.bincount(fs.tri_object, minlength=fs.num_objects)
        for mesh in fs.instances:  # loop over instanced prototypes
            tri_counts[mesh.copy_object] += mesh.triangles.shape[0]
        objects = [
            ObjectInfo(
                path=fs.paths[k],
                anchor=fs.anchors[k],
                type=str(self._table.groups[self._table.object_group[k]].source.kind),
                triangles=int(tri_counts[k]),
                present=bool(fs.present[k]),
                dynamic=bool(fs.dynamic[k]),
            )
            for k in range(fs.num_objects)
        ]
        cameras = [usdcam.camera_summary(self._stage, path, t0) for path in self.cameras()]
        materials, lights = [], []
        for prim in self._stage.Traverse(WORLD_PREDICATE):
            if prim.IsA(UsdShade.Material):
                materials.append(str(prim.GetPath()))
            if prim.HasAPI(UsdLux.LightAPI):
                lights.append(LightInfo(path=str(prim.GetPath()), type=str(prim.GetTypeName())))
        box = self.bounds_world(t0)
        return StageInfo(
            path=self.root_layer_path,
            start_time=self.start_time,
            end_time=self.end_time,
            has_authored_range=self.has_authored_range,
            time_codes_per_second=self.time_codes_per_second,
            frames_per_second=self.frames_per_second,
            up_axis=self.up_axis,
            meters_per_unit=self.meters_per_unit,
            cameras=cameras,
            render_settings=self.render_settings(),
            objects=objects,
            materials=materials,
            lights=lights,
            bounds=box.tolist() if np.isfinite(box).all() else None,
            stats=dict(self.stats),
            warnings=list(self.warnings),
        )
