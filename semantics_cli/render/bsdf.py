"""Batched BSDFs for the UsdPreviewSurface subset the renderer models.

Kernels work on (3, n) arrays of hits in a local shading frame whose +Z is the
shading normal flipped to the side the ray came from; ``wo`` points back
along the incoming ray, ``wi`` towards the next vertex or the light, both
unit. ``f_cos`` is BSDF value times ``|cos(wi, n)|``; ``pdf`` is a
solid-angle density; ``weight = f_cos / pdf``.

Material model (``MaterialTable.from_materials``):

* **Lambert** diffuse, ``diffuseColor / pi``.
* **Glossy**: diffuse plus a GGX microfacet specular lobe (Smith
  height-correlated G2, visible-normal sampling, Heitz 2018) with Schlick
  Fresnel. Metallic workflow: ``F0 = lerp(((ior-1)/(ior+1))^2, diffuseColor,
  metallic)`` and the diffuse lobe is ``(1 - metallic) * diffuseColor``;
  specular workflow: ``F0 = specularColor``. The diffuse lobe is scaled by
  ``1 - F_schlick(F0, cos_o)`` so the sum stays below 1. ``alpha =
  max(roughness^2, ALPHA_MIN)``. A material whose F0 is 0 in every channel
  (specular workflow with black specular, or ior 1) is plain Lambert.
* **Glass** (``opacity < 1``): a smooth clear dielectric of index ``ior``;
  exact Fresnel reflectance chooses reflection or refraction, total internal
  reflection included; refraction scales radiance by ``1 / eta^2``. It is a
  delta BSDF: no next-event estimation happens at glass (shadow rays are
  blocked by it), light reaches through it only along sampled paths.
  ``diffuseColor`` does not tint it.
* ``emissiveColor`` adds emitted radiance on both sides of a surface.
* ``clearcoat`` is ignored.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from semantics_cli.model.scene import Material
from semantics_cli.render.sampling import cosine_hemisphere

KIND_LAMBERT, KIND_GLOSSY, KIND_GLASS = 0, 1, 2
#: Smallest GGX alpha (roughness^2) used: below it the lobe is a near-delta float32 cannot hold.
ALPHA_MIN = 2e-3
_INV_PI = np.float32(1.0 / np.pi)
_F32 = np.float32


@dataclass(frozen=True)
class MaterialTable:
    """Materials as arrays; the last row is the default ``Material()`` (index -1).

    Attributes
    ----------
    kind : (m + 1,) int8
        ``KIND_LAMBERT``, ``KIND_GLOSSY`` or ``KIND_GLASS``.
    diffuse : (3, m + 1) float32
        Diffuse-lobe reflectance.
    f0 : (3, m + 1) float32
        Specular reflectance at normal incidence.
    alpha : (m + 1,) float32
        GGX roughness parameter.
    ior : (m + 1,) float32
        Index of refraction (glass).
    emission : (3, m + 1) float32
        Emitted radiance.
    paths : tuple of str
    """

    kind: np.ndarray
    diffuse: np.ndarray
    f0: np.ndarray
    alpha: np.ndarray
    ior: np.ndarray
    emission: np.ndarray
    paths: tuple[str, ...]

    def first_hit_albedo(self) -> np.ndarray:
        """(3, m + 1) float32 albedo for the denoiser: diffuse + specular reflectance clipped to 1; glass 1."""
        albedo = np.minimum(self.diffuse + self.f0, np.float32(1.0))
        albedo[:, self.kind == KIND_GLASS] = 1.0
        return albedo.astype(np.float32)

    @classmethod
    def from_materials(cls, materials: Sequence[Material]) -> MaterialTable:
        mats = [*materials, Material()]
        m = len(mats)
        kind = np.zeros(m, dtype=np.int8)
        diffuse = np.zeros((m, 3), dtype=np.float32)
        f0 = np.zeros((m, 3), dtype=np.float32)
        alpha = np.zeros(m, dtype=np.float32)
        ior = np.zeros(m, dtype=np.float32)
        emission = np.zeros((m, 3), dtype=np.float32)
        for i, mat in enumerate(mats):  # loop over materials (a handful), not over hits
            base = np.clip(np.asarray(mat.diffuse_color, dtype=np.float64), 0.0, 1.0)
            eta = float(mat.ior) if mat.ior > 0 else 1.5
            ior[i] = eta
            alpha[i] = max(float(mat.roughness) ** 2, ALPHA_MIN)
            emission[i] = np.maximum(np.asarray(mat.emissive_color, dtype=np.float64), 0.0)
            if mat.is_dielectric:
                kind[i] = KIND_GLASS
                continue
            if mat.use_specular_workflow:
                f0[i] = np.clip(np.asarray(mat.specular_color, dtype=np.float64), 0.0, 1.0)
                diffuse[i] = base
            else:
                metal = float(np.clip(mat.metallic, 0.0, 1.0))
                f0_dielectric = ((eta - 1.0) / (eta + 1.0)) ** 2
                f0[i] = (1.0 - metal) * f0_dielectric + metal * base
                diffuse[i] = (1.0 - metal) * base
            kind[i] = KIND_GLOSSY if np.any(f0[i] > 0) else KIND_LAMBERT
        return cls(
            kind,
            np.ascontiguousarray(diffuse.T),
            np.ascontiguousarray(f0.T),
            alpha,
            ior,
            np.ascontiguousarray(emission.T),
            tuple(m_.path for m_ in mats),
        )

    @property
    def default_index(self) -> int:
        return int(self.kind.shape[0] - 1)

    def resolve(self, material_index: np.ndarray) -> np.ndarray:
        """Per-object material rows (k,) int64: -1 (or out of range) -> the default row."""
        idx = np.asarray(material_index, dtype=np.int64)
        return np.where((idx >= 0) & (idx < self.default_index), idx, self.default_index)


# ------------------------------------------------------------------ building blocks
def fresnel_schlick(f0: np.ndarray, cos: np.ndarray) -> np.ndarray:
    """Schlick's approximation: (3, n) from F0 (3, n) and cosines (n,)."""
    m = np.clip(_F32(1.0) - cos, _F32(0.0), _F32(1.0))
    m2 = m * m
    m5 = m2 * m2 * m
    return f0 + (_F32(1.0) - f0) * m5


def fresnel_dielectric(cos_i: np.ndarray, eta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unpolarised Fresnel reflectance of a smooth dielectric.

    Parameters
    ----------
    cos_i : (n,) float32
        Cosine of the incident direction with the normal on its side (> 0).
    eta : (n,) float32
        Relative index ``n_transmitted / n_incident``.

    Returns
    -------
    reflectance : (n,) float32
        1 under total internal reflection.
    cos_t : (n,) float32
        Cosine of the refracted direction (0 under total internal reflection).
    """
    sin2_t = (_F32(1.0) - cos_i * cos_i) / (eta * eta)
    tir = sin2_t >= 1.0
    cos_t = np.sqrt(np.maximum(_F32(0.0), _F32(1.0) - sin2_t))
    r_par = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    f = _F32(0.5) * (r_par * r_par + r_perp * r_perp)
    return np.where(tir, _F32(1.0), f), cos_t


def ggx_d(cos_h: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """GGX normal distribution D(h) for ``cos_h = h.z`` (n,)."""
    a2 = alpha * alpha
    c2 = cos_h * cos_h
    den = c2 * (a2 - _F32(1.0)) + _F32(1.0)
    return a2 / (_F32(np.pi) * den * den)


def ggx_lambda(cos: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Smith Lambda for GGX; ``cos`` = w.z > 0."""
    c2 = np.maximum(cos * cos, _F32(1e-12))
    tan2 = (_F32(1.0) - c2) / c2
    return _F32(0.5) * (np.sqrt(_F32(1.0) + alpha * alpha * tan2) - _F32(1.0))


def _luminance(c: np.ndarray) -> np.ndarray:
    return _F32(0.2126) * c[0] + _F32(0.7152) * c[1] + _F32(0.0722) * c[2]


def _vndf_sample(wo: np.ndarray, alpha: np.ndarray, u0: np.ndarray, u1: np.ndarray) -> np.ndarray:
    """Microfacet normals (3, n) from GGX's distribution of normals visible from ``wo`` (Heitz 2018)."""
    vx = alpha * wo[0]
    vy = alpha * wo[1]
    vz = wo[2]
    inv_len = _F32(1.0) / np.sqrt(vx * vx + vy * vy + vz * vz)
    vx, vy, vz = vx * inv_len, vy * inv_len, vz * inv_len
    lensq = vx * vx + vy * vy
    pos = lensq > 0
    inv = np.where(pos, _F32(1.0) / np.sqrt(np.where(pos, lensq, _F32(1.0))), _F32(0.0))
    t1x = np.where(pos, -vy * inv, _F32(1.0))
    t1y = np.where(pos, vx * inv, _F32(0.0))
    # T2 = cross(V, T1) with T1.z = 0
    t2x = -vz * t1y
    t2y = vz * t1x
    t2z = vx * t1y - vy * t1x
    r = np.sqrt(u0)
    phi = _F32(2.0 * np.pi) * u1
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
    s = _F32(0.5) * (_F32(1.0) + vz)
    p2 = (_F32(1.0) - s) * np.sqrt(np.maximum(_F32(0.0), _F32(1.0) - p1 * p1)) + s * p2
    p3 = np.sqrt(np.maximum(_F32(0.0), _F32(1.0) - p1 * p1 - p2 * p2))
    hx = alpha * (p1 * t1x + p2 * t2x + p3 * vx)
    hy = alpha * (p1 * t1y + p2 * t2y + p3 * vy)
    hz = np.maximum(p2 * t2z + p3 * vz, _F32(1e-7))
    inv_h = _F32(1.0) / np.sqrt(hx * hx + hy * hy + hz * hz)
    return np.stack([hx * inv_h, hy * inv_h, hz * inv_h])


# ------------------------------------------------------------------ lobes
def lambert_eval(wi: np.ndarray, diffuse: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lambert ``f_cos`` (3, n) and ``pdf`` (n,) (cosine sampling) for local ``wi`` (3, n)."""
    pdf = np.maximum(wi[2], _F32(0.0)) * _INV_PI
    return diffuse * pdf, pdf


class GlossyLobes:
    """The diffuse + GGX mixture at a batch of vertices, with everything that does not depend on ``wi``.

    Parameters
    ----------
    wo : (3, n) float32
        Local direction towards the previous vertex.
    diffuse, f0 : (3, n) float32
        Diffuse-lobe reflectance and specular F0.
    alpha : (n,) float32
        GGX alpha.

    Attributes
    ----------
    p_spec : (n,) float32
        Probability of sampling the specular lobe: its share of the estimated
        albedo, clipped to [0.1, 0.9] when both lobes exist.
    """

    def __init__(self, wo: np.ndarray, diffuse: np.ndarray, f0: np.ndarray, alpha: np.ndarray) -> None:
        self.wo = wo
        self.f0 = f0
        self.alpha = alpha
        cos_o = np.maximum(wo[2], _F32(1e-6))
        fo = fresnel_schlick(f0, cos_o)
        diffuse_w = diffuse * (_F32(1.0) - fo)
        spec = _luminance(fo)
        diff = _luminance(diffuse_w)
        total = spec + diff
        p = np.where(total > 0, spec / np.where(total > 0, total, _F32(1.0)), _F32(0.0))
        both = (spec > 0) & (diff > 0)
        self.p_spec = np.where(both, np.clip(p, _F32(0.1), _F32(0.9)), p).astype(np.float32, copy=False)
        self.diffuse_over_pi = diffuse_w * _INV_PI
        self.lam_o = ggx_lambda(cos_o, alpha)
        self.inv_4cos_o = _F32(0.25) / cos_o
        self.pdf_spec_scale = self.inv_4cos_o / (_F32(1.0) + self.lam_o)  # times D(h)
        self.p_diffuse_over_pi = (_F32(1.0) - self.p_spec) * _INV_PI

    def eval(self, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``f_cos`` (3, n) and mixture ``pdf`` (n,) for local ``wi`` (3, n); zero below the hemisphere."""
        wo, alpha = self.wo, self.alpha
        up = wi[2] > 0
        cos_i = np.maximum(wi[2], _F32(1e-6))
        h = wo + wi
        h *= _F32(1.0) / np.maximum(np.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]), _F32(1e-12))
        d = ggx_d(np.maximum(h[2], _F32(0.0)), alpha)
        g2 = _F32(1.0) / (_F32(1.0) + self.lam_o + ggx_lambda(cos_i, alpha))
        f_cos = fresnel_schlick(self.f0, wi[0] * h[0] + wi[1] * h[1] + wi[2] * h[2])
        f_cos *= d * g2 * self.inv_4cos_o
        f_cos += self.diffuse_over_pi * cos_i
        f_cos *= up
        pdf = self.p_spec * self.pdf_spec_scale * d + self.p_diffuse_over_pi * cos_i
        return f_cos, np.where(up, pdf, _F32(0.0))

    def sample(self, u_lobe: np.ndarray, u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample the mixture (lobe chosen by ``u_lobe < p_spec``).

        Returns
        -------
        wi : (3, n) float32
            Local directions.
        f_cos : (3, n) float32
        pdf : (n,) float32
            Mixture pdf (0 where the sample fell below the hemisphere).
        """
        use_spec = u_lobe < self.p_spec
        wi = cosine_hemisphere(u0, u1)
        if np.any(use_spec):
            s = np.flatnonzero(use_spec)
            wo_s = np.take(self.wo, s, axis=1)
            h = _vndf_sample(wo_s, np.take(self.alpha, s), np.take(u0, s), np.take(u1, s))
            h *= _F32(2.0) * (wo_s[0] * h[0] + wo_s[1] * h[1] + wo_s[2] * h[2])
            h -= wo_s
            for c in range(3):  # three components
                wi[c, s] = h[c]
        f_cos, pdf = self.eval(wi)
        return wi, f_cos, pdf


def dielectric_sample(
    wo: np.ndarray, n: np.ndarray, eta: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample a smooth dielectric in world space.

    Parameters
    ----------
    wo : (3, n) float32
        Towards the previous vertex.
    n : (3, n) float32
        Unit normal on ``wo``'s side.
    eta : (n,) float32
        ``n_transmitted / n_incident`` (``ior`` entering, ``1 / ior`` leaving).
    u : (n,) float32
        Uniform choosing reflection (probability = Fresnel reflectance).

    Returns
    -------
    wi : (3, n) float32
    scale : (n,) float32
        Throughput factor: 1 for reflection, ``1 / eta^2`` for refraction.
    refracted : (n,) bool
    """
    cos_i = np.clip(wo[0] * n[0] + wo[1] * n[1] + wo[2] * n[2], _F32(1e-6), _F32(1.0))
    reflectance, cos_t = fresnel_dielectric(cos_i, eta)
    refracted = u >= reflectance
    inv_eta = _F32(1.0) / eta
    k = np.where(refracted, cos_i * inv_eta - cos_t, _F32(2.0) * cos_i)
    a = np.where(refracted, -inv_eta, _F32(-1.0))
    wi = wo * a
    wi += n * k
    wi *= _F32(1.0) / np.sqrt(wi[0] * wi[0] + wi[1] * wi[1] + wi[2] * wi[2])
    scale = np.where(refracted, inv_eta * inv_eta, _F32(1.0))
    return wi, scale, refracted
