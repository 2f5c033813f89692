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
* ``clearcoat``: a white GGX layer (F0 = 0.04, alpha = ``clearcoatRoughness^2``)
  weighted by ``clearcoat`` over the diffuse + specular base, which it
  attenuates by ``1 - clearcoat * F_coat(cos_o)``; sampled as a third lobe.
  Coated vertices run the numpy stages (the compiled kernels have no coat).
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
    inputs: SurfaceInputs | None = None
    coat: np.ndarray | None = None
    coat_alpha: np.ndarray | None = None

    def first_hit_albedo(self) -> np.ndarray:
        """(3, m + 1) float32 albedo for the denoiser: diffuse + specular reflectance clipped to 1; glass 1."""
        albedo = np.minimum(self.diffuse + self.f0, np.float32(1.0))
        albedo[:, self.kind == KIND_GLASS] = 1.0
        return albedo.astype(np.float32)

    @property
    def any_coat(self) -> bool:
        """Some column has a clearcoat layer."""
        return self.coat is not None and bool(np.any(self.coat > 0))

    @classmethod
    def from_materials(cls, materials: Sequence[Material]) -> MaterialTable:
        mats = [*materials, Material()]
        inputs = SurfaceInputs.from_materials(mats)
        kind = np.array([KIND_GLASS if m_.is_dielectric else KIND_LAMBERT for m_ in mats], dtype=np.int8)
        table = derive(inputs, kind, np.float64, tuple(m_.path for m_ in mats))
        # connected inputs can make F0 positive where the constants do not: such a material is glossy
        glossy = np.array([any(m_.connected(n) for n in ("metallic", "specular_color", "ior", "clearcoat"))
                           and not m_.is_dielectric for m_ in mats], dtype=bool)
        table.kind[glossy] = KIND_GLOSSY
        return table

    @property
    def default_index(self) -> int:
        return int(self.kind.shape[0] - 1)

    def resolve(self, material_index: np.ndarray) -> np.ndarray:
        """Per-object material rows (k,) int64: -1 (or out of range) -> the default row."""
        idx = np.asarray(material_index, dtype=np.int64)
        return np.where((idx >= 0) & (idx < self.default_index), idx, self.default_index)


@dataclass(frozen=True)
class SurfaceInputs:
    """UsdPreviewSurface inputs as columns (materials, or hits where inputs vary per hit).

    Attributes
    ----------
    base : (3, m) float
        diffuseColor.
    specular : (3, m) float
        specularColor.
    emissive : (3, m) float
    specular_workflow : (m,) bool
    metallic, roughness, ior, clearcoat, clearcoat_roughness : (m,) float
    """

    base: np.ndarray
    specular: np.ndarray
    emissive: np.ndarray
    specular_workflow: np.ndarray
    metallic: np.ndarray
    roughness: np.ndarray
    ior: np.ndarray
    clearcoat: np.ndarray
    clearcoat_roughness: np.ndarray

    @classmethod
    def from_materials(cls, mats: Sequence[Material]) -> SurfaceInputs:
        def col(name):
            return np.array([getattr(m, name) for m in mats], dtype=np.float64)

        return cls(
            base=np.array([m.diffuse_color for m in mats], dtype=np.float64).reshape(-1, 3).T.copy(),
            specular=np.array([m.specular_color for m in mats], dtype=np.float64).reshape(-1, 3).T.copy(),
            emissive=np.array([m.emissive_color for m in mats], dtype=np.float64).reshape(-1, 3).T.copy(),
            specular_workflow=np.array([bool(m.use_specular_workflow) for m in mats], dtype=bool),
            metallic=col("metallic"),
            roughness=col("roughness"),
            ior=col("ior"),
            clearcoat=col("clearcoat"),
            clearcoat_roughness=col("clearcoat_roughness"),
        )

    def take(self, index: np.ndarray, dtype=np.float32) -> SurfaceInputs:
        """Columns ``index`` (a new, writable copy in ``dtype``; the workflow flags stay bool)."""
        out = {}
        for name in self.__dataclass_fields__:  # nine fields
            a = np.take(getattr(self, name), index, axis=-1)
            out[name] = a if a.dtype == bool else a.astype(dtype)
        return SurfaceInputs(**out)


def derive(inputs: SurfaceInputs, kind: np.ndarray, dtype=np.float32, paths: tuple = ()) -> MaterialTable:
    """The BSDF parameters of each column (see the module docstring), vectorised; ``kind`` marks glass columns.

    Lambert vs glossy is decided here from F0 (a column with F0 = 0 everywhere is Lambert); callers may
    promote columns to glossy.
    """
    one = dtype(1.0)
    base = np.clip(inputs.base.astype(dtype, copy=False), 0.0, 1.0)
    eta = np.where(inputs.ior > 0, inputs.ior, dtype(1.5)).astype(dtype, copy=False)
    alpha = np.maximum(inputs.roughness.astype(dtype, copy=False) ** 2, dtype(ALPHA_MIN))
    emission = np.maximum(inputs.emissive.astype(dtype, copy=False), 0.0)
    metal = np.clip(inputs.metallic.astype(dtype, copy=False), 0.0, 1.0)
    f0_dielectric = ((eta - one) / (eta + one)) ** 2
    spec = inputs.specular_workflow
    f0 = np.where(spec, np.clip(inputs.specular.astype(dtype, copy=False), 0.0, 1.0),
                  (one - metal) * f0_dielectric + metal * base)
    diffuse = np.where(spec, base, (one - metal) * base)
    glass = kind == KIND_GLASS
    f0 = np.where(glass, dtype(0.0), f0)
    diffuse = np.where(glass, dtype(0.0), diffuse)
    out_kind = np.where(glass, KIND_GLASS, np.where(np.any(f0 > 0, axis=0), KIND_GLOSSY, KIND_LAMBERT)).astype(np.int8)
    coat = np.clip(inputs.clearcoat.astype(dtype, copy=False), 0.0, 1.0)
    coat = np.where(glass, dtype(0.0), coat)
    coat_alpha = np.maximum(inputs.clearcoat_roughness.astype(dtype, copy=False) ** 2, dtype(ALPHA_MIN))
    out_kind = np.where((coat > 0) & ~glass, KIND_GLOSSY, out_kind).astype(np.int8)
    f32 = np.float32
    return MaterialTable(
        out_kind,
        np.ascontiguousarray(diffuse, dtype=f32),
        np.ascontiguousarray(f0, dtype=f32),
        alpha.astype(f32),
        eta.astype(f32),
        np.ascontiguousarray(emission, dtype=f32),
        paths,
        inputs,
        coat.astype(f32),
        coat_alpha.astype(f32),
    )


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
    coat, coat_alpha : (n,) float32 or None
        Clearcoat weight and GGX alpha (None: no coat). The coat is a white GGX
        layer with F0 = 0.04 (index 1.5) over the base, which it attenuates by
        ``1 - coat * F_coat(cos_o)``.

    Attributes
    ----------
    p_spec : (n,) float32
        Probability of sampling the specular lobe: its share of the estimated
        albedo, clipped to [0.1, 0.9] when both lobes exist.
    p_coat : (n,) float32 or None
        Probability of sampling the coat (its share, clipped to [0.1, 0.9] where coat > 0); the base
        lobes share the rest.
    """

    def __init__(self, wo: np.ndarray, diffuse: np.ndarray, f0: np.ndarray, alpha: np.ndarray,
                 coat: np.ndarray | None = None, coat_alpha: np.ndarray | None = None) -> None:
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
        self.coat = coat
        self.p_coat = None
        if coat is not None:
            self.coat_alpha = coat_alpha
            fc = coat * _schlick_scalar(_F32(COAT_F0), cos_o)
            self.base_scale = _F32(1.0) - fc
            share = fc / np.maximum(fc + total * self.base_scale, _F32(1e-12))
            self.p_coat = np.where(coat > 0, np.clip(share, _F32(0.1), _F32(0.9)), _F32(0.0)).astype(np.float32)
            self.lam_o_coat = ggx_lambda(cos_o, coat_alpha)

    def eval(self, wi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``f_cos`` (3, n) and mixture ``pdf`` (n,) for local ``wi`` (3, n); zero below the hemisphere."""
        wo, alpha = self.wo, self.alpha
        up = wi[2] > 0
        cos_i = np.maximum(wi[2], _F32(1e-6))
        h = wo + wi
        h *= _F32(1.0) / np.maximum(np.sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]), _F32(1e-12))
        d = ggx_d(np.maximum(h[2], _F32(0.0)), alpha)
        g2 = _F32(1.0) / (_F32(1.0) + self.lam_o + ggx_lambda(cos_i, alpha))
        cos_h = wi[0] * h[0] + wi[1] * h[1] + wi[2] * h[2]
        f_cos = fresnel_schlick(self.f0, cos_h)
        f_cos *= d * g2 * self.inv_4cos_o
        f_cos += self.diffuse_over_pi * cos_i
        pdf = self.p_spec * self.pdf_spec_scale * d + self.p_diffuse_over_pi * cos_i
        if self.coat is not None:
            ca = self.coat_alpha
            dc = ggx_d(np.maximum(h[2], _F32(0.0)), ca)
            g2c = _F32(1.0) / (_F32(1.0) + self.lam_o_coat + ggx_lambda(cos_i, ca))
            coat_f = self.coat * _schlick_scalar(_F32(COAT_F0), cos_h) * dc * g2c * self.inv_4cos_o
            f_cos *= self.base_scale
            f_cos += coat_f
            pdf_coat = dc * self.inv_4cos_o / (_F32(1.0) + self.lam_o_coat)
            pdf = (_F32(1.0) - self.p_coat) * pdf + self.p_coat * pdf_coat
        f_cos *= up
        return f_cos, np.where(up, pdf, _F32(0.0))

    def sample(self, u_lobe: np.ndarray, u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Sample the mixture (coat when ``u_lobe < p_coat``, then specular by the rest of ``u_lobe``).

        Returns
        -------
        wi : (3, n) float32
            Local directions.
        f_cos : (3, n) float32
        pdf : (n,) float32
            Mixture pdf (0 where the sample fell below the hemisphere).
        """
        use_coat = None
        if self.p_coat is not None:
            use_coat = u_lobe < self.p_coat
            rest = np.maximum(_F32(1.0) - self.p_coat, _F32(1e-12))
            u_lobe = np.where(use_coat, _F32(0.0), (u_lobe - self.p_coat) / rest).astype(np.float32)
        use_spec = u_lobe < self.p_spec
        if use_coat is not None:
            use_spec &= ~use_coat
        wi = cosine_hemisphere(u0, u1)
        for chosen, alpha in ((use_spec, self.alpha), (use_coat, getattr(self, "coat_alpha", None))):
            if chosen is None or not np.any(chosen):
                continue
            s = np.flatnonzero(chosen)
            wo_s = np.take(self.wo, s, axis=1)
            h = _vndf_sample(wo_s, np.take(alpha, s), np.take(u0, s), np.take(u1, s))
            h *= _F32(2.0) * (wo_s[0] * h[0] + wo_s[1] * h[1] + wo_s[2] * h[2])
            h -= wo_s
            for c in range(3):  # three components
                wi[c, s] = h[c]
        f_cos, pdf = self.eval(wi)
        return wi, f_cos, pdf


#: F0 of the clearcoat layer (UsdPreviewSurface: index 1.5).
COAT_F0 = 0.04


def _schlick_scalar(f0: np.float32, cos: np.ndarray) -> np.ndarray:
    m = np.clip(_F32(1.0) - cos, _F32(0.0), _F32(1.0))
    m2 = m * m
    return f0 + (_F32(1.0) - f0) * (m2 * m2 * m)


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
