"""Object positions from geometry on the bundled scene, checked against USD's own bounds.

Expected values come from ``UsdGeom.BBoxCache`` (the world bound's aligned range) and,
for rotated parts whose aligned range of the transformed local box is looser than
the box of their world vertices, from the mesh points transformed by
``ComputeLocalToWorldTransform`` in the test.
"""

from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom  # noqa: E402, I001

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.pipeline.decode.sequence import DecodeConfig, decode_sequence
from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from tests.conftest import TABLE, validate_semantics

FRAMES = (1.0, 31.0)


@pytest.fixture(scope="module")
def table_docs(tmp_path_factory):
    import json

    d = tmp_path_factory.mktemp("positions")
    encode_scene(EncodeConfig(scene=TABLE, output=d / "enc.usda", frames="1,31", resolution=(96, 54), bits=8))
    render_sequence(RenderJobConfig(scene=d / "enc.usda", output=str(d / "r.####.exr"), spp=1, max_depth=1,
                                    aovs=("mask", "id", "depth")))
    rep = decode_sequence(DecodeConfig(encoded=d / "enc.usda", renders=str(d / "r.####.exr"),
                                       output=str(d / "s.####.json"), cutoff=200.0))
    assert rep.exit_code == 0, [f.line for f in rep.frames]
    return {f.time: validate_semantics(json.loads(Path(f.output).read_text())) for f in rep.frames}


def usd_boxes(t: float) -> dict:
    """Per mesh: (BBoxCache aligned range centre, world-vertex box, is the world matrix axis-aligned)."""
    stage = Usd.Stage.Open(str(TABLE))
    cache = UsdGeom.BBoxCache(Usd.TimeCode(t), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
    out = {}
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        rng = cache.ComputeWorldBound(prim).ComputeAlignedRange()
        centre = 0.5 * (np.array(rng.GetMin()) + np.array(rng.GetMax()))
        m = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode(t)))  # row vectors
        pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(Usd.TimeCode(t)), dtype=np.float64)
        world = pts @ m[:3, :3] + m[3, :3]
        axis_aligned = bool(np.all(np.isclose(np.abs(m[:3, :3]), 0) | np.isclose(np.abs(m[:3, :3]), 1)))
        out[str(prim.GetPath())] = (centre, np.stack([world.min(0), world.max(0)]), axis_aligned)
    return out


@pytest.mark.parametrize("t", FRAMES)
def test_centres_are_the_centres_of_usd_world_bounds(table_docs, t):
    doc = table_docs[t]
    boxes = usd_boxes(t)
    objs = {o["path"]: o for o in doc["objects"]}
    assert set(objs) == set(boxes)
    aligned = 0
    for path, (bbox_centre, vbox, axis_aligned) in boxes.items():  # loop over 23 objects
        o = objs[path]
        assert np.allclose(o["world_bounds"], vbox, atol=1e-6)
        assert o["centre"] == pytest.approx((0.5 * (vbox[0] + vbox[1])).tolist(), abs=1e-6)
        if axis_aligned:  # the aligned range of the transformed extent is the vertex box itself
            assert o["centre"] == pytest.approx(bbox_centre.tolist(), abs=1e-6)
            aligned += 1
    assert aligned >= 16  # floor, outer ring, 12 legs, 2 hinges have identity transforms
    # the world-space parts are not at the origin although their translate is
    floor, leg = objs["/Table/Floor"], objs["/Table/OuterTable/Legs/Leg_00"]
    assert floor["translate"] == [0.0, 0.0, 0.0] and leg["translate"] == [0.0, 0.0, 0.0]
    assert np.linalg.norm(np.array(leg["centre"]) - np.array(floor["centre"])) > 1.0


def test_d_and_ray_distance_are_measured_from_the_centre(table_docs):
    doc = table_docs[1.0]
    bo, blocks = doc["block_objects"], doc["blocks"]
    centre = np.array([doc["objects"][o]["centre"] for o in bo["object"]])
    origin = np.array(blocks["centre_near_plane"])[bo["block"]]
    direction = np.array(blocks["centre_direction"])[bo["block"]]
    v = centre - origin
    assert np.allclose(bo["d"], np.linalg.norm(v, axis=1), rtol=1e-9)
    along = np.maximum((v * direction).sum(1), 0)
    assert np.allclose(bo["ray_distance"], np.linalg.norm(v - along[:, None] * direction, axis=1), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("t", FRAMES)
def test_neighbours_distance_and_gap_against_brute_force(table_docs, t):
    doc = table_docs[t]
    cutoff = doc["neighbour_cutoff"]
    boxes = usd_boxes(t)
    paths = [o["path"] for o in doc["objects"]]
    vb = np.array([boxes[p][1] for p in paths])
    c = 0.5 * (vb[:, 0] + vb[:, 1])
    dist = np.linalg.norm(c[:, None] - c[None], axis=2)
    for i, o in enumerate(doc["objects"]):  # 23 objects
        want = sorted((dist[i, j], j) for j in range(len(paths)) if j != i and dist[i, j] <= cutoff)
        got = [(n["distance"], n["index"]) for n in o["neighbours"]]
        assert o["neighbours_cut"] == (len(want) > doc["neighbour_limit"])
        want = want[: doc["neighbour_limit"]]  # the nearest
        assert [j for _, j in got] == [j for _, j in want]
        assert np.allclose([d for d, _ in got], [d for d, _ in want], atol=1e-6)
        for n in o["neighbours"]:
            j = n["index"]
            # gap between two boxes, written per axis as the test's own formula
            sep = [max(0.0, vb[j, 0, a] - vb[i, 1, a], vb[i, 0, a] - vb[j, 1, a]) for a in range(3)]
            assert n["gap"] == pytest.approx(float(np.sqrt(sum(s * s for s in sep))), abs=1e-6)
            assert 0.0 <= n["gap"] <= n["distance"] + 1e-9
    # the floor is no longer every part's neighbour at distance 0
    floor = next(o for o in doc["objects"] if o["path"] == "/Table/Floor")
    assert all(n["distance"] > 0 for n in floor["neighbours"])
    legs = [o for o in doc["objects"] if "/Legs/" in o["path"]]
    # each leg touches the outer ring it holds up: gap 0 although their centres are apart
    ring = paths.index("/Table/OuterTable/OuterRing")
    assert all(any(n["index"] == ring and n["gap"] == 0.0 and n["distance"] > 0 for n in leg["neighbours"])
               for leg in legs)
