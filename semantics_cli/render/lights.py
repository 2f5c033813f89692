"""UsdLux lights prepared for next-event estimation and for being hit.

Units follow the UsdLux ``LightAPI`` spec: ``Light.radiance`` (intensity x
2^exposure x color x temperature tint) is the emitted radiance L of the light.
``normalize`` divides it by the light's size factor:

* rect, disk, sphere: the world-space surface area (transform scale included;
  a sphere's world radius is ``radius * cbrt(|det|)`` of its transform);
* distant: ``pi sin^2(theta_max)`` for ``theta_max = angle / 2 <= pi/2``,
  ``(2 - sin^2(theta_max)) pi`` beyond, 1 for ``angle = 0``; so a
  ``normalize = False`` distant light gives irradiance ``L * pi sin^2(theta_max)``
  on a surface facing it, and a normalized one gives irradiance ``intensity``
  (lux) whatever its angle. An angle of 0 is a delta light of irradiance L;
* dome: ignored.

Geometry: lights emit along their local -Z (rect and disk are one-sided, in
the local XY plane, centred); a sphere emits outward from every point. A
``treatAsPoint`` sphere becomes an isotropic point of intensity
``L pi r^2`` (the far field of the sphere; ``L / 4`` when normalized), which
is a delta light. A dome light is constant radiance from every direction, or
its radiance times a latitude-longitude texture (``environment.py``).

Sampling (each returns ``wi``, ``dist``, ``Le / pdf`` and the solid-angle
``pdf``; a pdf of 0 means "no MIS, weight 1"):

* distant: uniform in its cone (exact for the cone, so it needs no MIS and
  escaped rays never see it: distant lights are NEE only);
* sphere: uniform in the cone the sphere subtends (pbrt's solid-angle
  sampling; invisible from inside);
* rect, disk: uniform by area, converted to solid angle;
* dome: cosine-weighted about the shading normal; a textured dome by the
  texture's luminance (a piecewise-constant distribution over its texels with
  the sin(theta) Jacobian, ``environment.py``), whatever the normal.

Area lights are also intersected by BSDF-sampled and camera rays (analytic
ray-sphere / ray-plane tests) and combined with light sampling by the power
heuristic; so is the dome for escaped rays. Lights are transparent emitters:
they do not block shadow rays and a ray crossing one carries on to the
geometry behind it.

Light selection for NEE picks one light per shading point with probability
``0.9 * E_i / sum(E) + 0.1 / n`` where ``E_i`` is a rough irradiance estimate at
the scene's bounding sphere (each light's ``irradiance`` method).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from semantics_cli.model.scene import Light
from semantics_cli.render import kernels, vec
from semantics_cli.render.environment import EnvironmentMap
from semantics_cli.render.sampling import (
    concentric_disk,
    cosine_hemisphere,
    orthonormal_basis,
    to_world,
    uniform_cone,
)

_LUMA = np.array([0.2126, 0.7152, 0.0722])
_F32 = np.float32
_TWO_PI = 2.0 * np.pi


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([0.0, 0.0, 1.0])


def _one_minus_cos_from_sin2(sin2: np.ndarray | float) -> np.ndarray | float:
    """``1 - sqrt(1 - sin2)`` without cancellation."""
    return sin2 / (1.0 + np.sqrt(np.maximum(0.0, 1.0 - sin2)))


def _full(column: np.ndarray, n: int) -> np.ndarray:
    return np.broadcast_to(column, (3, n))


class _Light(ABC):
    """Common interface; subclasses fill the attributes.

    ``radiance`` is the emitted radiance (after ``normalize``) as (3,) float64;
    ``radiance32`` the same as a (3, 1) float32 column.
    """

    kind = ""
    is_delta = False
    hittable = False
    is_infinite = False

    def __init__(self, light: Light) -> None:
        self.path = light.path
        self.matrix = np.asarray(light.world_from_light, dtype=np.float64)
        self.radiance = np.maximum(np.asarray(light.radiance, dtype=np.float64), 0.0)
        self.select_prob = 1.0

    @property
    def radiance32(self) -> np.ndarray:
        return vec.column(self.radiance, np.float32)

    @abstractmethod
    def sample(
        self, p: np.ndarray, ns: np.ndarray, u0: np.ndarray, u1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sample incident light at points ``p`` (3, n) (float32 or float64) with shading normals ``ns`` (3, n).

        Returns
        -------
        wi : (3, n) float32
            Unit direction towards the light.
        dist : (n,) float64
            Distance to the sampled light point (``inf`` for infinite lights).
        le_over_pdf : (3, n) float32
            Emitted radiance divided by the solid-angle pdf (0 where the light cannot contribute).
        pdf : (n,) float32
            Solid-angle pdf of this light's sampling; 0 for delta / NEE-only lights.
        """

    @abstractmethod
    def irradiance(self, centre: np.ndarray, radius: float) -> float:
        """Rough luminance of the irradiance it casts on the scene (for light selection)."""

    def kernel_params(self) -> tuple[int, np.ndarray, np.ndarray]:
        """This light for ``kernels.nee_lights``: its kind and its float64 and float32 parameter rows."""
        f64 = np.zeros(kernels.LIGHT_F64)
        f32 = np.zeros(kernels.LIGHT_F32, dtype=np.float32)
        f32[14:17] = self._emission32().ravel()
        return self._kernel_fill(f64, f32), f64, f32

    def _emission32(self) -> np.ndarray:
        return self.radiance32

    @abstractmethod
    def _kernel_fill(self, f64: np.ndarray, f32: np.ndarray) -> int:
        """Write this light's parameters into its kernel rows; returns its ``kernels.LIGHT_*`` kind."""


class DistantLight(_Light):
    kind = "distant"
    is_delta = True  # NEE only
    is_infinite = True

    def __init__(self, light: Light) -> None:
        super().__init__(light)
        self.towards = _unit(self.matrix[:3, :3] @ np.array([0.0, 0.0, 1.0]))
        theta = float(np.clip(np.radians(light.angle) / 2.0, 0.0, np.pi))
        self.one_minus_cos = 2.0 * np.sin(theta / 2.0) ** 2
        sin2 = np.sin(theta) ** 2
        if theta == 0.0:
            size = 1.0
        elif theta <= np.pi / 2.0:
            size = np.pi * sin2
        else:
            size = (2.0 - sin2) * np.pi
        if light.normalize:
            self.radiance = self.radiance / size
        self.cone = theta > 0.0
        self.solid_angle = _TWO_PI * self.one_minus_cos
        t, b = orthonormal_basis(self.towards.reshape(3, 1))
        self.frame = tuple(x.astype(np.float32) for x in (t, b, self.towards.reshape(3, 1)))
        self.perpendicular_irradiance = self.radiance * (size if theta > 0 else 1.0)
        self._le = vec.column(self.radiance * (self.solid_angle if self.cone else 1.0), np.float32)

    def sample(self, p, ns, u0, u1):
        n = p.shape[1]
        if self.cone:
            wi = to_world(uniform_cone(u0, u1, self.one_minus_cos), *self.frame)
        else:
            wi = _full(self.towards.reshape(3, 1).astype(np.float32), n)
        return wi, np.full(n, np.inf), _full(self._le, n), np.zeros(n, dtype=np.float32)

    def irradiance(self, centre, radius):
        return float(_LUMA @ self.perpendicular_irradiance)

    def _emission32(self):
        return self._le

    def _kernel_fill(self, f64, f32):
        f32[0] = 1.0 if self.cone else 0.0
        f32[1] = np.float32(self.one_minus_cos)
        f32[2:5], f32[5:8], f32[8:11] = (c.ravel() for c in self.frame)
        f32[11:14] = self.towards.astype(np.float32)
        return kernels.LIGHT_DISTANT


class PointLight(_Light):
    """A ``treatAsPoint`` sphere light: intensity ``L pi r^2`` (``L / 4`` when normalized)."""

    kind = "point"
    is_delta = True

    def __init__(self, light: Light) -> None:
        super().__init__(light)
        self.position = self.matrix[:3, 3].copy()
        r = light.radius * float(np.cbrt(abs(np.linalg.det(self.matrix[:3, :3]))))
        self.intensity = self.radiance / 4.0 if light.normalize else self.radiance * np.pi * r * r
        self._intensity = vec.column(self.intensity, np.float32)

    def sample(self, p, ns, u0, u1):
        v = vec.column(self.position) - p
        d2 = np.maximum(vec.dot(v, v), 1e-300)
        dist = np.sqrt(d2)
        wi = (v / dist).astype(np.float32)
        le = self._intensity * (1.0 / d2).astype(np.float32)
        return wi, dist, le, np.zeros(p.shape[1], dtype=np.float32)

    def irradiance(self, centre, radius):
        d2 = float(np.sum((self.position - centre) ** 2)) + radius * radius
        return float(_LUMA @ self.intensity) / d2

    def _emission32(self):
        return self._intensity

    def _kernel_fill(self, f64, f32):
        f64[0:3] = self.position
        return kernels.LIGHT_POINT


class SphereLight(_Light):
    kind = "sphere"
    hittable = True

    def __init__(self, light: Light) -> None:
        super().__init__(light)
        self.centre = self.matrix[:3, 3].copy()
        self.r = float(light.radius * np.cbrt(abs(np.linalg.det(self.matrix[:3, :3]))))
        self.area = 4.0 * np.pi * self.r * self.r
        if light.normalize and self.area > 0:
            self.radiance = self.radiance / self.area

    def _pdf_from(self, d2: np.ndarray) -> np.ndarray:
        omc = _one_minus_cos_from_sin2(np.minimum(1.0, self.r * self.r / d2))
        return 1.0 / (_TWO_PI * np.maximum(omc, 1e-300))

    def sample(self, p, ns, u0, u1):
        # 3-vectors in float32 (like the hit points), the cone and the distance in float64
        v = vec.column(self.centre, np.float32) - p
        d2 = vec.dot(v, v).astype(np.float64)
        r2 = self.r * self.r
        outside = d2 > r2
        safe_d2 = np.where(outside, d2, 1.0)
        d = np.sqrt(safe_d2)
        w32 = v * (1.0 / d).astype(np.float32)
        omc = _one_minus_cos_from_sin2(np.minimum(1.0, r2 / safe_d2))
        local = uniform_cone(u0, u1, omc.astype(np.float32))
        t, b = orthonormal_basis(w32)
        wi = to_world(local, t, b, w32)
        # distance to the near side of the sphere along wi; sin^2 from 1 - cos without cancellation
        omc_t = u0 * omc
        cos_t = 1.0 - omc_t
        disc = r2 - safe_d2 * (omc_t * (2.0 - omc_t))
        dist = d * cos_t - np.sqrt(np.maximum(disc, 0.0))
        pdf = np.where(outside, 1.0 / (_TWO_PI * np.maximum(omc, 1e-300)), 0.0)
        le = self.radiance32 * ((_TWO_PI * omc) * outside).astype(np.float32)
        return wi, np.where(outside, dist, 0.0), le, pdf.astype(np.float32)

    def intersect(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rays (o (3, n) float64, d (3, n) float32, tmax (n,)) hitting the sphere's outside before ``tmax``.

        Returns
        -------
        hit : (n,) bool
        pdf : (n,) float64
            Solid-angle pdf of :meth:`sample` from ``o`` (valid where ``hit``).
        """
        r2 = self.r * self.r
        # float32 pre-test with a generous margin (it may only err towards candidates) ...
        if kernels.ACTIVE:
            c = self.centre.astype(np.float32)
            cand = kernels.sphere_candidates(o, d, c[0], c[1], c[2], _F32(r2))
            hit = np.zeros(o.shape[1], dtype=bool)
        else:
            oc = o - vec.column(self.centre, np.float32)
            b = vec.dot(oc, d)
            cc = vec.dot(oc, oc)
            hit = (b < _F32(1e-6) * np.sqrt(cc)) & (b * b - cc + _F32(r2) > _F32(-1e-5) * cc)
            cand = np.flatnonzero(hit)
        pdf = np.zeros(hit.shape[0])
        if cand.size:
            # ... then the exact float64 test: perpendicular distance, origin outside, t in (0, tmax)
            occ = np.take(o, cand, axis=1).astype(np.float64) - vec.column(self.centre)
            dc = np.take(d, cand, axis=1).astype(np.float64)
            bc = vec.dot(occ, dc)
            ccc = vec.dot(occ, occ)
            perp = occ - dc * bc
            disc = r2 - vec.dot(perp, perp)
            t = -bc - np.sqrt(np.maximum(disc, 0.0))
            ok = (disc >= 0) & (ccc > r2) & (t > 0) & (t < np.take(tmax, cand))
            hit[cand] = ok
            pdf[cand] = self._pdf_from(np.where(ok, ccc, 1.0))
        return hit, pdf

    def irradiance(self, centre, radius):
        d2 = float(np.sum((self.centre - centre) ** 2)) + radius * radius
        return float(_LUMA @ self.radiance) * np.pi * self.r * self.r / d2

    def _kernel_fill(self, f64, f32):
        f32[0:3] = self.centre.astype(np.float32)
        f64[0] = self.r
        return kernels.LIGHT_SPHERE


class _PlanarLight(_Light):
    """Rect and disk: one-sided emitters in the local XY plane, facing local -Z."""

    hittable = True

    def _setup(self, ex: np.ndarray, ey: np.ndarray, area_factor: float, normalize: bool) -> None:
        self.centre = self.matrix[:3, 3].copy()
        nz = np.cross(ex, ey)
        length = float(np.linalg.norm(nz))
        nz = nz / length if length > 0 else np.array([0.0, 0.0, 1.0])
        if nz @ self.matrix[:3, 2] < 0:
            nz = -nz
        self.nz = nz  # emission goes towards -nz
        self.area = area_factor * length
        self.ex, self.ey = vec.column(ex), vec.column(ey)
        self.ex_scaled = vec.column(ex / max(float(ex @ ex), 1e-300))
        self.ey_scaled = vec.column(ey / max(float(ey @ ey), 1e-300))
        self.plane = float(self.centre @ nz)
        if normalize and self.area > 0:
            self.radiance = self.radiance / self.area

    @abstractmethod
    def _point(self, u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
        """Points (3, n) float64 on the light, uniform by area."""

    @abstractmethod
    def _inside(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether local plane coordinates (in units of ex, ey) lie on the light."""

    def sample(self, p, ns, u0, u1):
        v = self._point(u0, u1)
        v -= p
        d2 = np.maximum(vec.dot(v, v), 1e-300)
        dist = np.sqrt(d2)
        wi = v / dist
        cos_l = vec.dot(wi, vec.column(self.nz))
        ok = cos_l > 0
        pdf = d2 / (self.area * np.where(ok, cos_l, 1.0))
        le = self.radiance32 * np.where(ok, 1.0 / pdf, 0.0).astype(np.float32)
        return wi.astype(np.float32), dist, le, np.where(ok, pdf, 0.0).astype(np.float32)

    def intersect(self, o, d, tmax):
        """Rays (3, n) hitting the emitting face before ``tmax``: ``hit`` (n,) bool and sampling ``pdf`` (n,)."""
        nz = vec.column(self.nz)
        denom = vec.dot(d, nz).astype(np.float64)
        front = denom > 0
        safe = np.where(front, denom, 1.0)
        t = (self.plane - vec.dot(o, nz)) / safe
        hit = front & (t > 0) & (t < tmax)
        cand = np.flatnonzero(hit)
        if cand.size:
            tc = np.take(t, cand)
            q = np.take(o, cand, axis=1) + np.take(d, cand, axis=1) * tc - vec.column(self.centre)
            hit[cand] = self._inside(vec.dot(q, self.ex_scaled), vec.dot(q, self.ey_scaled))
        pdf = t * t / (self.area * safe)
        return hit, pdf

    def irradiance(self, centre, radius):
        d2 = float(np.sum((self.centre - centre) ** 2)) + radius * radius
        return float(_LUMA @ self.radiance) * self.area / d2

    def _kernel_fill(self, f64, f32):
        f64[0:3] = self.centre
        f64[3:6] = self.ex.ravel()
        f64[6:9] = self.ey.ravel()
        f64[9:12] = self.nz
        f64[12] = self.area
        return kernels.LIGHT_RECT if self.kind == "rect" else kernels.LIGHT_DISK


class RectLight(_PlanarLight):
    kind = "rect"

    def __init__(self, light: Light) -> None:
        super().__init__(light)
        m = self.matrix[:3, :3]
        self._setup(m[:, 0] * light.width, m[:, 1] * light.height, 1.0, light.normalize)

    def _point(self, u0, u1):
        a = np.asarray(u0, dtype=np.float64) - 0.5
        b = np.asarray(u1, dtype=np.float64) - 0.5
        q = self.ex * a
        q += self.ey * b
        q += vec.column(self.centre)
        return q

    def _inside(self, a, b):
        return (np.abs(a) <= 0.5) & (np.abs(b) <= 0.5)


class DiskLight(_PlanarLight):
    kind = "disk"

    def __init__(self, light: Light) -> None:
        super().__init__(light)
        m = self.matrix[:3, :3]
        self._setup(m[:, 0] * light.radius, m[:, 1] * light.radius, np.pi, light.normalize)

    def _point(self, u0, u1):
        x, y = concentric_disk(u0, u1)
        q = self.ex * x
        q += self.ey * y
        q += vec.column(self.centre)
        return q

    def _inside(self, a, b):
        return a * a + b * b <= 1.0


class DomeLight(_Light):
    """Radiance from every direction: constant (sampled cosine-weighted about the shading normal), or with a
    texture ``radiance`` times the latitude-longitude image (``environment.EnvironmentMap``, sampled by luminance
    or, with ``sampling="uniform"``, uniformly over the sphere)."""

    kind = "dome"
    is_infinite = True

    def __init__(self, light: Light, sampling: str = "luminance") -> None:
        super().__init__(light)
        self.env = None
        if light.texture is not None:  # a stub without pixels raises (a worker pool lost track of its image)
            self.env = EnvironmentMap(light.texture, self.radiance, self.matrix, sampling)

    def emitted(self, wi: np.ndarray) -> np.ndarray:
        """Radiance (3, n) float32 arriving from world directions ``wi`` (3, n)."""
        if self.env is not None:
            return self.env.emitted(wi)
        return np.broadcast_to(self.radiance32, (3, wi.shape[1]))

    def sample(self, p, ns, u0, u1):
        n = p.shape[1]
        if self.env is not None:
            wi, le, pdf = self.env.sample(u0, u1)
            return wi, np.full(n, np.inf), le, pdf
        local = cosine_hemisphere(u0, u1)
        t, b = orthonormal_basis(ns)
        wi = to_world(local, t, b, ns)
        ok = local[2] > 0
        pdf = np.where(ok, local[2] * _F32(1.0 / np.pi), _F32(0.0))
        le = self.radiance32 * np.where(ok, _F32(1.0) / np.where(ok, pdf, _F32(1.0)), _F32(0.0))
        return wi, np.full(n, np.inf), le, pdf

    def pdf(self, ns: np.ndarray | None, wi: np.ndarray) -> np.ndarray:
        """Solid-angle pdf (n,) float32 of :meth:`sample` about normals ``ns`` (3, n) for directions ``wi``
        (a textured dome's does not depend on ``ns``)."""
        if self.env is not None:
            return self.env.pdf(wi)
        return np.maximum(vec.dot(ns, wi), _F32(0.0)) * _F32(1.0 / np.pi)

    def irradiance(self, centre, radius):
        if self.env is not None:
            return self.env.mean_luminance * np.pi
        return float(_LUMA @ self.radiance) * np.pi

    def _kernel_fill(self, f64, f32):
        if self.env is None:
            return kernels.LIGHT_DOME
        f64[0:9] = self.env.q.ravel()
        f32[0] = 1.0 if self.env.uniform else 0.0
        return kernels.LIGHT_ENV

    def env_kernel_tables(self) -> tuple:
        """The texture's arrays as the kernels read them (``light_kernels._env_sample``)."""
        env = self.env
        t = env.tables
        return (env.pixels.reshape(-1, 3), t.marginal, t.conditional, t.pdf_uv.reshape(-1),
                env.radiance.ravel().astype(np.float32), np.array([t.height, t.width], dtype=np.int64))


#: ``env`` of ``kernels.nee_lights`` without a textured dome.
NO_ENV = (np.zeros((1, 3), dtype=np.float32), np.zeros(2), np.zeros(2), np.zeros(1, dtype=np.float32),
          np.zeros(3, dtype=np.float32), np.array([1, 1], dtype=np.int64))


_KINDS = {"distant": DistantLight, "rect": RectLight, "disk": DiskLight, "dome": DomeLight}


def _prepare(light: Light, dome_sampling: str = "luminance") -> _Light | None:
    if light.kind == "sphere":
        return PointLight(light) if light.treat_as_point else SphereLight(light)
    if light.kind == "dome":
        return DomeLight(light, dome_sampling)
    cls = _KINDS.get(light.kind)
    return cls(light) if cls is not None else None


@dataclass(frozen=True)
class LightTable:
    """The frame's lights, ready for sampling.

    Attributes
    ----------
    lights : tuple
        Prepared lights (those with non-zero radiance).
    select_prob : (L,) float64
        Probability that NEE picks each light.
    cdf : (L,) float64
        Cumulative ``select_prob`` (last entry 1).
    dome_index : int
        Index of the (first) dome light in ``lights``, -1 if none.
    warnings : tuple of str
    """

    lights: tuple
    select_prob: np.ndarray
    cdf: np.ndarray
    dome_index: int
    warnings: tuple[str, ...]

    @classmethod
    def build(cls, lights: Sequence[Light], centre: np.ndarray, radius: float,
              dome_sampling: str = "luminance") -> LightTable:
        """Prepare ``lights``; with none usable, a constant dome of radiance 1 (and a warning).

        Parameters
        ----------
        lights : sequence of Light
        centre : (3,) float64
            Scene bounding-box centre (for the selection heuristic).
        radius : float
            Scene bounding radius.
        dome_sampling : {"luminance", "uniform"}
            How a textured dome is sampled (``environment.SAMPLINGS``).
        """
        warnings: list[str] = []
        prepared: list[_Light] = []
        for light in lights:  # loop over lights (a handful)
            p = _prepare(light, dome_sampling)
            if p is None:
                warnings.append(f"light {light.path or '?'}: unsupported kind {light.kind!r}, ignored")
                continue
            if not np.any(p.radiance > 0):
                continue
            if p.kind == "dome" and any(q.kind == "dome" for q in prepared):
                warnings.append(f"light {light.path or '?'}: only the first dome light is used")
                continue
            prepared.append(p)
        if not prepared:
            warnings.append("scene has no usable light: lighting it with a constant white dome of radiance 1")
            prepared.append(DomeLight(Light(path="", kind="dome", world_from_light=np.eye(4), radiance=(1.0, 1.0, 1.0))))
        energy = np.array([max(p.irradiance(centre, radius), 0.0) for p in prepared])
        total = energy.sum()
        share = energy / total if total > 0 else np.full(len(prepared), 1.0 / len(prepared))
        prob = 0.9 * share + 0.1 / len(prepared)
        prob /= prob.sum()
        for p, q in zip(prepared, prob, strict=True):
            p.select_prob = float(q)
        cdf = np.cumsum(prob)
        cdf[-1] = 1.0
        dome = next((i for i, p in enumerate(prepared) if p.kind == "dome"), -1)
        return cls(tuple(prepared), prob, cdf, dome, tuple(warnings))

    @property
    def dome(self) -> DomeLight | None:
        return self.lights[self.dome_index] if self.dome_index >= 0 else None

    @property
    def hittable(self) -> tuple:
        """Lights that rays can hit (sphere, rect, disk)."""
        return tuple(p for p in self.lights if p.hittable)

    def kernel_tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The lights for ``kernels.nee_lights``: kinds (L,) int64, float64 (L, k) and float32 (L, k) parameters,
        selection probabilities (L,) float32 and their inverses (L,) float32."""
        rows = [p.kernel_params() for p in self.lights]
        return (np.array([r[0] for r in rows], dtype=np.int64), np.stack([r[1] for r in rows]),
                np.stack([r[2] for r in rows]), self.select_prob.astype(np.float32),
                (1.0 / self.select_prob).astype(np.float32))

    def env_kernel_tables(self) -> tuple:
        """The textured dome's arrays for ``kernels.nee_lights`` / ``env_escaped`` (:data:`NO_ENV` without one)."""
        dome = self.dome
        return dome.env_kernel_tables() if dome is not None and dome.env is not None else NO_ENV

    def choose(self, u: np.ndarray) -> np.ndarray:
        """Light index (n,) int64 for uniforms ``u`` (n,)."""
        return np.minimum(np.searchsorted(self.cdf, u, side="right"), len(self.lights) - 1)
