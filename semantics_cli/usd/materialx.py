"""MaterialX surface shaders authored as USD prims (``ND_*`` ids), mapped onto scenesem's BSDF."""

from __future__ import annotations

#: MaterialX surface shader ids this module maps.
SURFACES: frozenset[str] = frozenset()


def read_surface(shader, path, tc, notes, reader):
    """A MaterialX surface shader into a Material."""
    raise ValueError(f"{shader.GetPath()}: MaterialX surfaces are not mapped yet")
