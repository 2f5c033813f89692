"""The camera of one time code: pinhole or orthographic, its rays, and fitting the aperture to the image.

Backend-free like :mod:`semantics_cli.model.scene` (whose conventions it follows: column-vector 4x4
float64 matrices, USD's camera space looking down -Z, pixel y down from the top-left corner, apertures
in USD camera units). ``semantics_cli.usd`` fills it; every stage that projects or casts rays reads it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

#: Scene units per USD aperture unit (Gf.Camera.APERTURE_UNIT / FOCAL_LENGTH_UNIT).
APERTURE_UNIT = 0.1

#: Conform policies for fitting the camera aperture to the image aspect.
CONFORM_POLICIES = ("expand", "crop", "width", "height", "none")


@dataclass(frozen=True)
class Camera:
    """A pinhole (perspective) or orthographic camera at one time code.

    Attributes
    ----------
    path : str
        Prim path of the USD camera ("" for a synthetic camera).
    world_from_cam : (4, 4) float64
        Camera-to-world transform (column vectors).
    projection : str
        ``"perspective"`` or ``"orthographic"``.
    focal_length : float
        In aperture units (mm by convention).
    horizontal_aperture, vertical_aperture : float
        Film size in aperture units, **already conformed** to ``width / height``.
    horizontal_offset, vertical_offset : float
        Film offsets in aperture units.
    near, far : float
        Clipping range in scene units (distances along -Z in camera space).
    width, height : int
        Image resolution in pixels.
    """

    path: str
    world_from_cam: np.ndarray
    projection: str
    focal_length: float
    horizontal_aperture: float
    vertical_aperture: float
    horizontal_offset: float
    vertical_offset: float
    near: float
    far: float
    width: int
    height: int

    # ------------------------------------------------------------------ matrices
    @property
    def is_orthographic(self) -> bool:
        return self.projection == "orthographic"

    @property
    def cam_from_world(self) -> np.ndarray:
        """(4, 4) float64: world-to-camera transform."""
        return np.linalg.inv(self.world_from_cam)

    @property
    def position(self) -> np.ndarray:
        """(3,) float64: the camera origin in world space."""
        return self.world_from_cam[:3, 3].copy()

    @property
    def clip_from_cam(self) -> np.ndarray:
        """(4, 4) float64 OpenGL-style projection (column vectors).

        NDC x, y in [-1, 1] cover the (conformed) film; z in [-1, 1] spans
        [near, far]. Equal to the transpose of ``Gf.Frustum.ComputeProjectionMatrix``.
        """
        ha, va = self.horizontal_aperture, self.vertical_aperture
        ho, vo = self.horizontal_offset, self.vertical_offset
        n, f = self.near, self.far
        m = np.zeros((4, 4))
        if self.is_orthographic:
            m[0, 0] = 2.0 / (ha * APERTURE_UNIT)
            m[0, 3] = -2.0 * ho / ha
            m[1, 1] = 2.0 / (va * APERTURE_UNIT)
            m[1, 3] = -2.0 * vo / va
            m[2, 2] = -2.0 / (f - n)
            m[2, 3] = -(f + n) / (f - n)
            m[3, 3] = 1.0
        else:
            fl = self.focal_length
            m[0, 0] = 2.0 * fl / ha
            m[0, 2] = 2.0 * ho / ha
            m[1, 1] = 2.0 * fl / va
            m[1, 2] = 2.0 * vo / va
            m[2, 2] = -(f + n) / (f - n)
            m[2, 3] = -2.0 * f * n / (f - n)
            m[3, 2] = -1.0
        return m

    # --------------------------------------------------------------- projection
    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) float64 -> camera-space points (n, 3) float64."""
        m = self.cam_from_world
        return points @ m[:3, :3].T + m[:3, 3]

    def ndc_from_cam_points(self, p_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project camera-space points (n, 3) to NDC x, y (n, 2).

        Returns
        -------
        ndc : (n, 2) float64
            NDC coordinates; rows where ``valid`` is False are 0.
        valid : (n,) bool
            False where the point is not strictly in front of the camera
            (perspective: z >= 0, never divided by). Orthographic: always True.
        """
        p_cam = np.asarray(p_cam, dtype=np.float64)
        ha, va = self.horizontal_aperture, self.vertical_aperture
        ho, vo = self.horizontal_offset, self.vertical_offset
        if self.is_orthographic:
            x = (p_cam[:, 0] / APERTURE_UNIT - ho) * (2.0 / ha)
            y = (p_cam[:, 1] / APERTURE_UNIT - vo) * (2.0 / va)
            valid = np.isfinite(x) & np.isfinite(y)
        else:
            w = -p_cam[:, 2]
            valid = w > 0.0
            safe_w = np.where(valid, w, 1.0)
            x = (self.focal_length * p_cam[:, 0] / safe_w - ho) * (2.0 / ha)
            y = (self.focal_length * p_cam[:, 1] / safe_w - vo) * (2.0 / va)
            valid &= np.isfinite(x) & np.isfinite(y)
        ndc = np.stack([x, y], axis=1)
        ndc[~valid] = 0.0
        return ndc, valid

    def pixels_from_ndc(self, ndc: np.ndarray) -> np.ndarray:
        """NDC (n, 2) -> continuous pixel coordinates (n, 2), y down."""
        px = (ndc[:, 0] + 1.0) * (0.5 * self.width)
        py = (1.0 - ndc[:, 1]) * (0.5 * self.height)
        return np.stack([px, py], axis=1)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project world points to pixels without ever dividing by w <= 0.

        Parameters
        ----------
        points : (n, 3) float64
            World-space points.

        Returns
        -------
        pixels : (n, 2) float64
            Continuous pixel coordinates (x right, y down); 0 where invalid.
        depth : (n,) float64
            Distance along the view axis (-z in camera space).
        valid : (n,) bool
            In front of the camera (perspective) and finite.
        """
        p_cam = self.to_camera(np.asarray(points, dtype=np.float64))
        ndc, valid = self.ndc_from_cam_points(p_cam)
        pix = self.pixels_from_ndc(ndc)
        pix[~valid] = 0.0
        return pix, -p_cam[:, 2], valid

    # ------------------------------------------------------------- primary rays
    def rays_cam(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera-space rays through continuous pixel coordinates.

        Origins lie on the near plane (z = -near), so a hit at t >= 0 is never
        closer than the clipping range allows; directions are unit length.

        Parameters
        ----------
        px, py : (n,) float64
            Continuous pixel coordinates (pixel centres are ``x + 0.5``).

        Returns
        -------
        origins, directions : (n, 3) float64
        """
        px = np.asarray(px, dtype=np.float64)
        py = np.asarray(py, dtype=np.float64)
        x_ndc = px * (2.0 / self.width) - 1.0
        y_ndc = 1.0 - py * (2.0 / self.height)
        fx = x_ndc * (0.5 * self.horizontal_aperture) + self.horizontal_offset
        fy = y_ndc * (0.5 * self.vertical_aperture) + self.vertical_offset
        n = px.shape[0]
        if self.is_orthographic:
            origins = np.stack([fx * APERTURE_UNIT, fy * APERTURE_UNIT, np.full(n, -self.near)], axis=1)
            directions = np.zeros((n, 3))
            directions[:, 2] = -1.0
        else:
            d = np.stack([fx / self.focal_length, fy / self.focal_length, -np.ones(n)], axis=1)
            origins = d * self.near
            directions = d / np.linalg.norm(d, axis=1, keepdims=True)
        return origins, directions

    def rays(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-space primary rays through continuous pixel coordinates.

        Returns
        -------
        origins : (n, 3) float64
            On the near plane.
        directions : (n, 3) float64
            Unit length.
        tmax : (n,) float64
            Distance from the origin to the far plane along each ray.
        """
        o_cam, d_cam = self.rays_cam(px, py)
        # distance from near plane to far plane along the ray: (far - near) / |dz|
        tmax = (self.far - self.near) / np.abs(d_cam[:, 2])
        m = self.world_from_cam
        origins = o_cam @ m[:3, :3].T + m[:3, 3]
        directions = d_cam @ m[:3, :3].T
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        return origins, directions, tmax

    def pixel_centre_rays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One ray per pixel centre, row-major (index = y * width + x)."""
        ys, xs = np.divmod(np.arange(self.width * self.height, dtype=np.int64), self.width)
        return self.rays(xs + 0.5, ys + 0.5)


def same_camera(a: Camera, b: Camera) -> bool:
    """Two cameras with equal fields (arrays compared element for element)."""
    for f in fields(a):  # the camera's fields (a dozen)
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(x, y):
                return False
        elif x != y:
            return False
    return True


def conform_aperture(
    horizontal: float, vertical: float, width: int, height: int, policy: str = "expand"
) -> tuple[float, float]:
    """Fit a film aperture to the image aspect ``width / height``.

    ``expand`` (default; Hydra's Fit, UsdRender ``expandAperture``) grows one side so
    the authored film is fully inside the image; ``crop`` shrinks one side;
    ``width`` / ``height`` keep the vertical / horizontal aperture and adjust the
    other (UsdRender adjustApertureWidth / adjustApertureHeight); ``none`` leaves
    both (pixels are then not square).
    """
    if policy not in CONFORM_POLICIES:
        raise ValueError(f"unknown conform policy {policy!r}")
    image_aspect = width / height
    aperture_aspect = horizontal / vertical
    if policy == "none":
        return horizontal, vertical
    if policy == "width":
        return vertical * image_aspect, vertical
    if policy == "height":
        return horizontal, horizontal / image_aspect
    grow = policy == "expand"
    if (aperture_aspect > image_aspect) == grow:
        return horizontal, horizontal / image_aspect
    return vertical * image_aspect, vertical
