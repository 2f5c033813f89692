"""Helpers for the StageScene tests: tiny USD stages built in temp dirs, and the USD corpus."""


import numpy as np
import pytest

import semantics_cli.usd
from tests.conftest import CORPUS as SHARED_CORPUS

# pxr must load after semantics_cli.usd (it registers the schema plugin); this
# statement keeps the import sorter from moving pxr above it
PLUGIN_DIR = semantics_cli.usd.SCHEMA_DIR

from pxr import Gf, Sdf, Usd, UsdGeom, Vt  # noqa: E402, F401  (Vt: for the tests that import it from here)

# the shared corpus (as tests/conftest.py finds it); tests using it skip when it is absent
CORPUS = SHARED_CORPUS / "usd"
needs_corpus = pytest.mark.skipif(not CORPUS.exists(), reason="USD corpus not available")

# a closed unit cube as quads, counter-clockwise from outside (right-handed)
CUBE_POINTS = [(x, y, z) for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)]
CUBE_COUNTS = [4] * 6
CUBE_INDICES = [0, 2, 3, 1, 4, 5, 7, 6, 0, 1, 5, 4, 2, 6, 7, 3, 0, 4, 6, 2, 1, 3, 7, 5]


def new_stage(tmp_path, name="scene.usda"):
    path = tmp_path / name
    stage = Usd.Stage.CreateNew(str(path))
    return stage, path


def add_cube_mesh(stage, path, translate=None, left_handed=False, points=None):
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(points if points is not None else CUBE_POINTS)
    m.CreateFaceVertexCountsAttr(CUBE_COUNTS)
    if left_handed:
        m.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
        m.CreateFaceVertexIndicesAttr(np.array(CUBE_INDICES).reshape(6, 4)[:, ::-1].reshape(-1).tolist())
    else:
        m.CreateFaceVertexIndicesAttr(CUBE_INDICES)
    m.CreateSubdivisionSchemeAttr("none")
    if translate is not None:
        m.AddTranslateOp().Set(Gf.Vec3d(*translate))
    return m


def object_triangles(fs, k):
    return fs.triangles[fs.tri_object == k]


def signed_volume(fs, k):
    p = fs.vertices[object_triangles(fs, k)]
    return np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0


def edge_use_counts(triangles, vertices):
    """Edges keyed by vertex positions (split shading vertices still share positions)."""
    _, pos_id = np.unique(np.round(vertices, 9), axis=0, return_inverse=True)
    t = pos_id.reshape(-1)[triangles]
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)[1]


def world_matrix(stage, path, t):
    return np.array(
        UsdGeom.Xformable(stage.GetPrimAtPath(path)).ComputeLocalToWorldTransform(Usd.TimeCode(t))
    ).T


def build_point_instancer(stage):
    """/World/PI: 4 instances of 2 prototypes with animated protoIndices, invisibleIds and a mask."""
    pi = UsdGeom.PointInstancer.Define(stage, "/World/PI")
    pi.AddTranslateOp().Set(Gf.Vec3d(0, 10, 0))
    protos = UsdGeom.Scope.Define(stage, "/World/PI/Protos")
    assert protos
    sphere = UsdGeom.Sphere.Define(stage, "/World/PI/Protos/Ball/Sphere")
    sphere.CreateRadiusAttr(0.5)
    add_cube_mesh(stage, "/World/PI/Protos/Box")
    # a prototype outside the instancer, visible where it sits: still never drawn in place
    UsdGeom.Cone.Define(stage, "/World/Elsewhere/Spike")
    pi.CreatePrototypesRel().SetTargets(
        [
            Sdf.Path("/World/PI/Protos/Ball"),
            Sdf.Path("/World/PI/Protos/Box"),
            Sdf.Path("/World/Elsewhere/Spike"),
        ]
    )
    pi.CreatePositionsAttr([(0, 0, 0), (2, 0, 0), (4, 0, 0), (6, 0, 0)])
    idx = pi.CreateProtoIndicesAttr()
    idx.Set([0, 0, 1, 1], 0)
    idx.Set([1, 0, 1, 2], 10)
    inv = pi.CreateInvisibleIdsAttr()
    inv.Set([], 0)
    inv.Set([1], 5)
    pi.DeactivateId(3)
    return pi


def add_perspective_camera(stage, path, z, vertical_aperture, horizontal_aperture=36.0, focal_length=35.0,
                           clipping=(0.1, 100.0)):
    """A perspective camera at (0, 0, z) looking down -Z."""
    cam = UsdGeom.Camera.Define(stage, path)
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, z))
    cam.CreateFocalLengthAttr(focal_length)
    cam.CreateHorizontalApertureAttr(horizontal_aperture)
    cam.CreateVerticalApertureAttr(vertical_aperture)
    cam.CreateClippingRangeAttr(Gf.Vec2f(*clipping))
    return cam
