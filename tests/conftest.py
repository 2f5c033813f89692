"""Shared test helpers: small numpy scenes and paths to optional corpora."""

from pathlib import Path

import numpy as np
import pytest

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.model.scene import Camera, FrameScene

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
CORPUS = Path(__import__("os").environ.get("SCENESEM_CORPUS", SHARED / "corpus"))
TABLE = ROOT / "data" / "table.usda"

needs_corpus = pytest.mark.skipif(not (CORPUS / "usd").exists(), reason="shared corpus not present")


def make_frame(objects, time=0.0, dynamic=None, edges=None):
    """A FrameScene from a list of (t, 3, 3) triangle soups, one per object."""
    k = len(objects)
    verts = [np.asarray(o, dtype=np.float64).reshape(-1, 3) for o in objects]
    vertices = np.concatenate(verts) if verts else np.zeros((0, 3))
    triangles = np.arange(vertices.shape[0], dtype=np.int64).reshape(-1, 3)
    tri_object = np.repeat(np.arange(k, dtype=np.int32), [v.shape[0] // 3 for v in verts])
    bounds = np.full((k, 2, 3), np.nan)
    for i, v in enumerate(verts):
        if v.size:
            bounds[i] = [v.min(0), v.max(0)]
    paths = tuple(f"/World/obj{i}" for i in range(k))
    return FrameScene(
        time=time,
        paths=paths,
        anchors=paths,
        vertices=vertices,
        triangles=triangles,
        tri_object=tri_object,
        world_from_object=np.tile(np.eye(4), (k, 1, 1)),
        bounds=bounds,
        present=np.array([v.size > 0 for v in verts]),
        material_index=np.full(k, -1, np.int32),
        dynamic=np.ones(k, bool) if dynamic is None else np.asarray(dynamic),
        edges=edges[0] if edges else None,
        edge_object=edges[1] if edges else None,
    )


def look_camera(width=192, height=108, focal=35.0, near=0.1, far=1000.0, world_from_cam=None, ortho=False):
    """A camera at the origin looking down -Z with a 36 mm wide film."""
    ha = 36.0
    return Camera(
        path="",
        world_from_cam=np.eye(4) if world_from_cam is None else world_from_cam,
        projection="orthographic" if ortho else "perspective",
        focal_length=focal,
        horizontal_aperture=ha,
        vertical_aperture=ha * height / width,
        horizontal_offset=0.0,
        vertical_offset=0.0,
        near=near,
        far=far,
        width=width,
        height=height,
    )
