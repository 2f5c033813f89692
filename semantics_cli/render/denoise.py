"""Denoising the beauty with Intel Open Image Denoise (the optional ``scenesem[denoise]`` extra).

OIDN's ``RT`` filter (HDR colour) is guided by the first-hit albedo and shading
normal that the integrator averages over the beauty's own samples (the
``albedo`` AOV: ``RenderResult.albedo`` and ``guide_normal``), so edges and
textures the guides resolve stay sharp. The binding is ``pyoidn`` (wheels on
the package index bundle the OIDN library; CPU device). This module is the
only one that imports it (``tests/test_layers.py``).
"""

from __future__ import annotations

import importlib.util

import numpy as np

from semantics_cli.errors import RenderError

#: The optional dependency group that provides the denoiser.
EXTRA = "scenesem[denoise]"
MISSING = f"--denoise needs Intel Open Image Denoise: pip install '{EXTRA}'"


def denoiser_available() -> bool:
    """True when the ``pyoidn`` binding can be imported."""
    try:
        return importlib.util.find_spec("pyoidn") is not None
    except (ImportError, ValueError):
        return False


def require_denoiser() -> None:
    """Raise ``RenderError`` (one line naming the extra) unless the denoiser imports."""
    try:
        import pyoidn  # noqa: F401
    except ImportError as exc:
        raise RenderError(MISSING) from exc


def denoiser_version() -> str:
    """OIDN version of the binding ("" when absent)."""
    try:
        from pyoidn.version import oidn_version
    except ImportError:
        return ""
    return str(oidn_version)


def denoise_beauty(rgb: np.ndarray, albedo: np.ndarray | None = None, normal: np.ndarray | None = None) -> np.ndarray:
    """The denoised (h, w, 3) float32 linear HDR colour.

    Parameters
    ----------
    rgb : (h, w, 3) float
        Linear radiance (negative or non-finite values are set to 0 first).
    albedo : (h, w, 3) float, optional
        First-hit albedo in [0, 1]; required when ``normal`` is given (OIDN needs albedo with normals).
    normal : (h, w, 3) float, optional
        First-hit shading normals in [-1, 1].
    """
    require_denoiser()
    import pyoidn

    if normal is not None and albedo is None:
        raise RenderError("denoising with normals needs the albedo too")
    color = np.ascontiguousarray(np.nan_to_num(np.maximum(rgb, 0.0), nan=0.0, posinf=0.0), dtype=np.float32)
    guides = {}
    if albedo is not None:
        guides["albedo"] = np.ascontiguousarray(np.clip(albedo, 0.0, 1.0), dtype=np.float32)
    if normal is not None:
        guides["normal"] = np.ascontiguousarray(np.clip(normal, -1.0, 1.0), dtype=np.float32)
    try:
        out = pyoidn.denoise(color, hdr=True, **guides)
    except (RuntimeError, ValueError, TypeError) as exc:
        raise RenderError(f"denoising failed: {exc}") from exc
    return np.asarray(out, dtype=np.float32)
