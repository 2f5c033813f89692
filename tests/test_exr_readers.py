"""Other programs read the EXRs scenesem writes itself as they read OpenImageIO's: Mitsuba 3 and Blender.

Mitsuba is a dev dependency (``make`` installs it: its scalar variant reads EXRs with no LLVM library), so its
test always runs. Blender's ``bpy`` stays opt-in: a wheel for CPython 3.11 only, pinning numpy < 2, so it lives in
a venv of its own (``make bench-peers`` makes ``.venv-bpy``; ``SCENESEM_BPY_PYTHON`` names another Python with
bpy), and its test is skipped without one. The OpenEXR package's reading is tested in ``test_exr_chunks.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from semantics_cli.io import exr

ROOT = Path(__file__).resolve().parents[1]


def frame_files(tmp_path: Path) -> dict[str, Path]:
    """A beauty + mask file and a mask-only file, each written by OpenImageIO and by scenesem's writer."""
    rng = np.random.default_rng(5)
    h, w = 40, 56
    beauty = exr.ExrPart("beauty", ("R", "G", "B", "A"), rng.random((h, w, 4)).astype(np.float16), "half",
                         {"scenesem/frame": "3.0"})
    ids = np.zeros((h, w, 2), np.uint32)
    ids[10:30, 5:40] = [3, 12345]
    mask = exr.ExrPart("mask", ("id.object", "mask.R"), ids, "uint", {"scenesem/bits": 8})
    out = {}
    for writer in ("openimageio", "scenesem"):
        out[f"both-{writer}"] = tmp_path / f"both-{writer}.exr"
        exr.write_exr(out[f"both-{writer}"], [beauty, mask], writer=writer)
        out[f"mask-{writer}"] = tmp_path / f"mask-{writer}.exr"
        exr.write_exr(out[f"mask-{writer}"], [mask], writer=writer)
    return out


def test_mitsuba_reads_the_same_arrays(tmp_path):
    import mitsuba as mi  # a dev dependency: not skipped

    mi.set_variant("scalar_rgb")  # the CPU variant every wheel has, without LLVM
    files = frame_files(tmp_path)
    for kind in ("both", "mask"):
        ref = np.array(mi.Bitmap(str(files[f"{kind}-openimageio"])))
        ours = np.array(mi.Bitmap(str(files[f"{kind}-scenesem"])))
        assert ref.dtype == ours.dtype and np.array_equal(ref, ours), kind


BPY_SCRIPT = r"""
import json, sys, bpy, numpy as np
paths = json.loads(sys.argv[-1])
scene = bpy.context.scene
tree = bpy.data.node_groups.new("read", "CompositorNodeTree")
tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
scene.compositing_node_group = tree
scene.render.engine, scene.cycles.samples = "CYCLES", 1
scene.render.image_settings.file_format, scene.render.image_settings.color_depth = "OPEN_EXR", "32"
scene.view_settings.view_transform = "Standard"
result = {}
for name, (path, out, size) in paths.items():
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = size[0], size[1], 100
    for node in list(tree.nodes):
        tree.nodes.remove(node)
    image = bpy.data.images.load(path, check_existing=False)
    node = tree.nodes.new("CompositorNodeImage")
    node.image = image
    passes = [o.name for o in node.outputs]
    tree.links.new(node.outputs["beauty" if "beauty" in passes else "id"], tree.nodes.new("NodeGroupOutput").inputs[0])
    scene.render.filepath = out
    bpy.ops.render.render(write_still=True)
    result[name] = passes
print("PASSES " + json.dumps(result))
"""


def bpy_python() -> str | None:
    found = os.environ.get("SCENESEM_BPY_PYTHON") or str(ROOT / ".venv-bpy" / "bin" / "python")
    return found if Path(found).is_file() else None


@pytest.mark.skipif(bpy_python() is None, reason="no Python with Blender's bpy (make bench-peers installs one)")
def test_blender_composites_the_same_passes(tmp_path):
    files = frame_files(tmp_path)
    jobs = {name: (str(path), str(tmp_path / f"blender-{name}.exr"), [56, 40]) for name, path in files.items()}
    script = tmp_path / "read.py"
    script.write_text(BPY_SCRIPT)
    run = subprocess.run([bpy_python(), str(script), json.dumps(jobs)], capture_output=True, text=True,
                         timeout=600, check=False)  # fmt: skip
    line = next((x for x in run.stdout.splitlines() if x.startswith("PASSES ")), None)
    assert line is not None, run.stdout[-2000:] + run.stderr[-2000:]
    passes = json.loads(line[len("PASSES "):])
    for kind in ("both", "mask"):
        assert passes[f"{kind}-scenesem"] == passes[f"{kind}-openimageio"]
        ref = exr.read_exr(jobs[f"{kind}-openimageio"][1])
        ours = exr.read_exr(jobs[f"{kind}-scenesem"][1])
        for part in ref:
            assert np.array_equal(ref[part].pixels, ours[part].pixels), kind
    written = exr.read_exr(files["both-scenesem"])["beauty"].pixels.astype(np.float32)
    composited = exr.read_exr(jobs["both-scenesem"][1])
    rgb = next(iter(composited.values())).select(("R", "G", "B"))
    assert np.array_equal(rgb, written[..., :3])  # Blender read our beauty's every value
