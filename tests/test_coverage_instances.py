"""Coverage of instanced copies (frameblock.instance_coverage) against the flattened soup's.

The reference is the same frame flattened (``flatten_instances``: the soup a
reader that never instanced gives), through the same methods: the blocks must be
the same, bit for bit, with copies inside one block, straddling block edges, the
image border and the near plane, mirrored and off screen.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from semantics_cli.frameblock import coverage, instance_coverage
from semantics_cli.frameblock.codec import BlockGrid
from semantics_cli.model.scene import flatten_instances
from semantics_cli.usd.example_instances import build_instances
from semantics_cli.usd.stage import StageScene


@pytest.fixture(scope="module")
def balls(tmp_path_factory):
    path = tmp_path_factory.mktemp("cov") / "balls.usda"
    build_instances(path, 600, seed=4)
    stage = StageScene.open(path, instancing="always")
    frame = stage.frame(1)
    assert len(frame.instances) == 1 and frame.instances[0].num_copies == 600
    return stage, frame, flatten_instances(frame)


@pytest.mark.parametrize("bits,size,near", [(8, (160, 90), None), (16, (96, 54), None), (8, (64, 36), 13.0)],
                         ids=["8-bits", "16-bits", "near-plane-through-the-balls"])
@pytest.mark.parametrize("method", ["exact", "edges", "bbox"])
def test_instanced_coverage_is_the_flattened_soups(balls, bits, size, near, method):
    stage, frame, flat = balls
    camera = stage.camera("/Camera", 1, *size)
    shifted = camera.world_from_cam.copy()
    shifted[:3, 3] += [20.0, 0.0, 0.0]  # a part of the balls off the left edge
    camera = dataclasses.replace(camera, world_from_cam=shifted, near=camera.near if near is None else near)
    grid = BlockGrid(bits, "seed", *size)
    got = coverage.cover(frame, camera, grid, method)
    want = coverage.cover(flat, camera, grid, method)
    assert np.array_equal(got, want)
    block, refine = instance_coverage.classify_copies(frame.bounds[frame.instances[0].copy_object], camera, grid)
    # the cases the test is about all occur: copies in one block, straddling ones, and ones covering nothing
    assert (block >= 0).sum() > 20 and refine.sum() > 50 and ((block < 0) & ~refine).sum() > 20


def test_mirrored_and_partly_hidden_copies(tmp_path):
    """The mixed stage of the instancing tests: mirrored, rotated and scaled copies of an implicit sphere."""
    from tests.test_instanced_frames import _mixed_stage

    path = _mixed_stage(tmp_path)
    frame = StageScene.open(path, instancing="always").frame(0)
    flat = flatten_instances(frame)
    from semantics_cli.model.camera import Camera

    m = np.eye(4)
    m[:3, 3] = [1.0, 0.5, 9.0]
    camera = Camera("", m, "perspective", 30.0, 36.0, 20.25, 0.0, 0.0, 4.0, 30.0, 128, 72)
    for bits in (8, 16):
        grid = BlockGrid(bits, "seed", 128, 72)
        for method in ("exact", "edges"):
            assert np.array_equal(coverage.cover(frame, camera, grid, method), coverage.cover(flat, camera, grid, method))
