"""`scenesem run` on a real Dask cluster on 127.0.0.1: faults survived, nothing lost or partial.

A scheduler and two workers are started as real `dask` processes. Frames are
tiny (96x54, 2 spp) so each test runs in seconds.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from semantics_cli.errors import ScenesemError
from semantics_cli.io.exr import read_exr
from semantics_cli.pipeline.run import LOCK_NAME, RunConfig, run_pipeline
from semantics_cli.render.embree import binding_problem
from tests.conftest import TABLE
from tests.dask_helpers import DASK, Cluster

FRAMES = "1-6"
OPTS = dict(frames=FRAMES, encode=dict(bits=8, resolution=(96, 54)), render=dict(spp=2, max_depth=3), retries=1)

pytestmark = pytest.mark.skipif(not DASK.exists(), reason="dask CLI not installed")


#: A texture cache of 64 KiB per process (the least it takes): the approximating stage's one texture does not fit
#: (the bundled table has none, so the other runs are not touched)
SMALL_TEXTURE_CACHE = {"SCENESEM_TEXTURE_CACHE_MB": "0.0625"}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    c.env.update(SMALL_TEXTURE_CACHE)  # the workers' environment
    c.add_worker("a")
    c.add_worker("b")
    c.wait_workers(2)
    yield c
    c.close()


@pytest.fixture(scope="module")
def reference(tmp_path_factory, cluster):
    out = tmp_path_factory.mktemp("ref") / "out"
    rep = run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, **OPTS))
    assert rep.exit_code == 0, [f.error for f in rep.frames]
    return out


def _outputs(out: Path) -> dict[str, bytes]:
    files = sorted((out / "renders").glob("*.exr")) + sorted((out / "semantics").glob("table.*.json"))
    return {f"{p.parent.name}/{p.name}": p.read_bytes() for p in files if p.is_file()}


def _no_partial(out: Path) -> None:
    for sub in ("renders", "semantics", "."):
        hidden = [p.name for p in (out / sub).iterdir() if p.name.startswith(".") and p.name != LOCK_NAME]
        assert not hidden, hidden
    for p in (out / "renders").glob("*.exr"):
        read_exr(p)  # reads back whole


def test_reference_layout(reference):
    names = sorted(p.name for p in reference.iterdir())
    assert names == ["renders", "run.json", "semantics", "table.encoded.usda", "table.sheet.png"]
    manifest = json.loads((reference / "run.json").read_text())
    assert manifest["schema"] == "scenesem.run/1" and manifest["exit_code"] == 0
    assert len(manifest["inputs"]["scene"]["sha256"]) == 64
    assert [f["status"] for f in manifest["frames"]] == ["done"] * 6
    # the table has no skinned prims: no skinning time, per frame or in the timings
    assert manifest["timings"]["skinning_seconds_per_frame"] == 0.0
    assert all(f["skinning_seconds"] == 0.0 for f in manifest["frames"])
    assert len(_outputs(reference)) == 12
    lines = (reference / "semantics" / "index.jsonl").read_text().splitlines()
    assert len(lines) == 6 and all(json.loads(ln)["verified"] for ln in lines)


def test_deterministic_rerun(reference, cluster, tmp_path):
    out = tmp_path / "again"
    assert run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, **OPTS)).exit_code == 0
    assert _outputs(out) == _outputs(reference)


def test_frame_that_fails_is_retried_then_reported(reference, cluster, tmp_path):
    out = tmp_path / "fail"
    (out / "renders" / "table.0003.exr").mkdir(parents=True)  # the EXR cannot be written there
    rep = run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, **OPTS))
    assert rep.exit_code == 1
    status = {f.frame: f.status for f in rep.frames}
    assert status[3.0] == "failed" and "table.0003.exr" in (rep.frames[2].error or "")
    assert all(s == "done" for t, s in status.items() if t != 3.0)
    got = _outputs(out)
    ref = _outputs(reference)
    assert all(got[k] == ref[k] for k in got)
    assert "renders/table.0003.exr" not in got
    attempts = {f["frame"]: f["attempts"] for f in json.loads((out / "run.json").read_text())["frames"]}
    assert attempts == {1.0: 1, 2.0: 1, 3.0: 2, 4.0: 1, 5.0: 1, 6.0: 1}  # retries=1: tried twice


def test_frame_that_fails_once_succeeds_on_its_retry(reference, cluster, tmp_path):
    out = tmp_path / "once"
    obstacle = out / "renders" / "table.0003.exr"
    obstacle.mkdir(parents=True)  # the first attempt cannot write its EXR
    seen = []

    def progress(n=1, total=None, info=None):
        if info and "frame 3 failed on attempt 1" in info:
            seen.append(info)
            obstacle.rmdir()  # cleared before the retry is submitted: a transient fault

    rep = run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, **OPTS), progress=progress)
    assert rep.exit_code == 0, [f.error for f in rep.frames]
    assert len(seen) == 1 and "cannot write" in seen[0]
    manifest = json.loads((out / "run.json").read_text())
    assert {f["frame"]: f["attempts"] for f in manifest["frames"]} == {1.0: 1, 2.0: 1, 3.0: 2, 4.0: 1, 5.0: 1, 6.0: 1}
    assert all(f["status"] == "done" for f in manifest["frames"])
    assert _outputs(out) == _outputs(reference)


def test_run_resume_redoes_frames_rendered_with_other_settings(reference, cluster, tmp_path):
    out = tmp_path / "settings"
    shutil.copytree(reference, out)
    again = run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, resume=True, **OPTS))
    assert [f.status for f in again.frames] == ["kept"] * 6  # same settings: every frame kept
    opts = dict(OPTS, render=dict(spp=4, max_depth=3))
    rep = run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, resume=True, **opts))
    assert rep.exit_code == 0 and [f.status for f in rep.frames] == ["done"] * 6
    for p in sorted((out / "renders").glob("*.exr")):
        assert read_exr(p)["mask"].attributes["scenesem/spp"] == 4
    for p in sorted((out / "semantics").glob("table.*.json")):
        assert json.loads(p.read_text())["provenance"]["spp"] == 4


def test_lock_keeps_two_runs_apart(cluster, tmp_path):
    out = tmp_path / "locked"
    out.mkdir()
    (out / LOCK_NAME).write_text(json.dumps({"pid": os.getpid(), "host": os.uname().nodename}))
    with pytest.raises(ScenesemError, match="another scenesem run"):
        run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, **OPTS))
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]


def test_outputs_outside_out_dir_are_refused(cluster, tmp_path):
    out = tmp_path / "sym"
    out.mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (out / "renders").symlink_to(elsewhere)
    with pytest.raises(ScenesemError, match="outside"):
        run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, **OPTS))
    assert not any(elsewhere.iterdir())


def test_unwritable_out_dir_is_a_clear_error(cluster, tmp_path):
    # a folder beneath a regular file cannot be made, by root or anyone
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(ScenesemError, match="cannot create .*file/out: Not a directory"):
        run_pipeline(RunConfig.of(TABLE, blocker / "out", scheduler=cluster.address, **OPTS))
    assert blocker.read_text() == "not a folder"


def _limit_file_size(limit: int):
    """preexec_fn: files larger than ``limit`` bytes cannot be written (EFBIG, as on a full disk)."""
    import resource

    def apply():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


def test_full_disk_fails_frames_cleanly(tmp_path):
    # a child process whose files may not grow past 60 kB: the encoded layer fits, EXRs of 96x54 do not
    out = tmp_path / "full"
    cmd = [str(Path(sys.executable).with_name("scenesem")), "run", str(TABLE), "-o", str(out), "--frames", "1-2",
           "--bits", "8", "--resolution", "96x54", "--spp", "2", "--max-depth", "3", "--workers", "1",
           "--retries", "0"]
    # the numpy stages: a cold numba cache would be written into the same 60 kB limit (a test of the EXR writes)
    env = {**os.environ, "SCENESEM_KERNELS": "numpy"}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, preexec_fn=_limit_file_size(60_000),
                         env=env)
    assert res.returncode == 1, res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    manifest = json.loads((out / "run.json").read_text())
    failed = [f for f in manifest["frames"] if f["status"] == "failed"]
    assert failed and all("File too large" in f["error"] and "cannot write" in f["error"] for f in failed), failed
    _no_partial(out)


def test_killed_client_then_resume(reference, cluster, tmp_path):
    out = tmp_path / "killed"
    cmd = [str(Path(sys.executable).with_name("scenesem")), "run", str(TABLE), "-o", str(out), "--frames", FRAMES,
           "--bits", "8", "--resolution", "96x54", "--spp", "2", "--max-depth", "3", "--scheduler", cluster.address]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if (out / "renders").exists() and list((out / "renders").glob("*.exr")):
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (out / LOCK_NAME).exists()  # the dead client's lock is still there
    done_before = len(list((out / "renders").glob("*.exr")))
    res = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "6/6 frames verified" in res.stdout
    assert _outputs(out) == _outputs(reference)
    manifest = json.loads((out / "run.json").read_text())
    kept = sum(f["status"] == "kept" for f in manifest["frames"])
    assert done_before >= 1 and kept >= 1  # finished frames were kept, not redone
    _no_partial(out)


def test_worker_killed_mid_run(reference, cluster, tmp_path):
    # last: it leaves the cluster with one worker
    out = tmp_path / "lost"
    result = {}
    th = threading.Thread(target=lambda: result.setdefault(
        "rep", run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, **OPTS))))
    th.start()
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "renders").exists():
        time.sleep(0.02)
    while time.time() < deadline and not list((out / "renders").glob("*.exr")):
        time.sleep(0.02)
    victim = cluster.workers[0]
    victim.send_signal(signal.SIGKILL)
    assert len(list((out / "renders").glob("*.exr"))) < 6  # killed mid-run, not after it
    victim.wait()
    th.join(timeout=300)
    rep = result["rep"]
    assert rep.exit_code == 0, [f.error for f in rep.frames]
    assert _outputs(out) == _outputs(reference)
    _no_partial(out)


def test_local_cluster_default(tmp_path):
    out = tmp_path / "local"
    rep = run_pipeline(RunConfig.of(TABLE, out, workers=2, **dict(OPTS, frames="1-2")))
    assert rep.exit_code == 0 and rep.workers == 2


def test_batch_chunks_share_one_out_dir(reference, tmp_path):
    out = tmp_path / "batch"
    one = run_pipeline(RunConfig.of(TABLE, out, workers=1, resume=True, **dict(OPTS, frames="1-3")))
    two = run_pipeline(RunConfig.of(TABLE, out, workers=1, resume=True, **dict(OPTS, frames="4-6")))
    assert one.exit_code == 0 and two.exit_code == 0
    assert [f.frame for f in two.frames] == [4.0, 5.0, 6.0]
    assert any("re-encoded" in n for n in two.notes)
    # chunks 1-3 then 4-6 equal one 1-6 run, but for the layer digests their provenance names
    assert _without_layer_digests(out) == _without_layer_digests(reference)


def _without_layer_digests(out: Path) -> dict:
    got = {}
    for p in sorted((out / "renders").glob("*.exr")):
        got[p.name] = {n: part.pixels.tobytes() for n, part in read_exr(p).items()}
    for p in sorted((out / "semantics").glob("table.*.json")):
        doc = json.loads(p.read_text())
        doc["provenance"].pop("encoded_layer_sha256")
        for key in ("render_layer_sha256", "layer_sha256"):
            doc["verification"]["provenance"].pop(key)
        got[p.name] = doc
    return got


def test_batched_tasks_give_the_same_outputs_and_retry_a_failed_frame_alone(reference, cluster, tmp_path):
    ok = run_pipeline(RunConfig.of(TABLE, tmp_path / "b3", scheduler=cluster.address, batch=3, **OPTS))
    assert ok.exit_code == 0 and [f.status for f in ok.frames] == ["done"] * 6
    assert len({f.worker for f in ok.frames[:3]}) == 1  # frames 1-3 ran in one task
    assert _outputs(tmp_path / "b3") == _outputs(reference)
    out = tmp_path / "b3fail"
    (out / "renders" / "table.0002.exr").mkdir(parents=True)  # frame 2 fails inside its batch, then alone
    rep = run_pipeline(RunConfig.of(TABLE, out, scheduler=cluster.address, batch=3, **OPTS))
    status = {f.frame: f.status for f in rep.frames}
    assert rep.exit_code == 1 and status[2.0] == "failed" and "table.0002.exr" in (rep.frames[1].error or "")
    assert all(s == "done" for t, s in status.items() if t != 2.0)


def test_batch_size_rule():
    from semantics_cli.pipeline.run import batch_size

    assert batch_size(120, 2) == 15  # about four tasks per worker
    assert batch_size(6, 2) == 1
    assert batch_size(10_000, 2) == 32  # bounded: a lost worker takes at most 32 frames with it
    assert batch_size(120, 2, requested=7) == 7


def test_semantics_only_run_then_resume(tmp_path):
    """`run --aovs mask,id`: no beauty part, every frame verified from the mask/id AOVs, a 3-panel sheet."""
    from semantics_cli.io.images import read_image_any

    out = tmp_path / "sem"
    opts = dict(OPTS, frames="1-4", render=dict(spp=2, aovs=("mask", "id")), batch=2)
    rep = run_pipeline(RunConfig.of(TABLE, out, workers=1, **opts))
    assert rep.exit_code == 0 and [f.status for f in rep.frames] == ["done"] * 4
    parts = read_exr(out / "renders" / "table.0001.exr")
    assert sorted(parts) == ["mask"]  # the UINT mask + id alone: no beauty, no float preview
    sem = json.loads((out / "semantics" / "table.0001.json").read_text())
    assert sem["verification"]["status"] == "verified"
    sheet, _ = read_image_any(out / "table.sheet.png")
    assert sheet.shape[1] == 3 * 96 + 2 * 4 and sheet.shape[0] == 54  # preview (from the codes), ids, grid
    before = _outputs(out)
    again = run_pipeline(RunConfig.of(TABLE, out, workers=1, resume=True, **opts))
    assert again.exit_code == 0 and [f.status for f in again.frames] == ["kept"] * 4
    assert _outputs(out) == before
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["options"]["render"]["aovs"] == ["mask", "id"] and manifest["options"]["batch"] == 2


def test_run_without_the_mask_aov_is_refused_before_any_work(tmp_path):
    with pytest.raises(ScenesemError, match="decodes the mask AOV"):
        run_pipeline(RunConfig.of(TABLE, tmp_path / "x", workers=1, **dict(OPTS, render=dict(aovs=("id",)))))
    assert not (tmp_path / "x").exists()


def test_a_run_that_stops_before_writing_anything_leaves_no_folder(tmp_path):
    """A stage that does not open, or a memory refusal, used to leave an empty OUT_DIR behind."""
    bad = tmp_path / "bad.usda"
    bad.write_text("garbage")
    with pytest.raises(ScenesemError, match="cannot open USD stage"):
        run_pipeline(RunConfig.of(bad, tmp_path / "new" / "out", workers=1, **OPTS))
    with pytest.raises(ScenesemError, match="more than the memory limit"):
        run_pipeline(RunConfig.of(TABLE, tmp_path / "small", workers=1, max_memory=1 << 20, **OPTS))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.usda"]
    kept = tmp_path / "kept"
    kept.mkdir()  # a folder the user made stays, empty or not
    with pytest.raises(ScenesemError, match="cannot open USD stage"):
        run_pipeline(RunConfig.of(bad, kept, workers=1, **OPTS))
    assert kept.is_dir() and not any(kept.iterdir())


def test_warm_up_imports_the_task_code_on_local_workers_only():
    from semantics_cli.pipeline import run_tasks

    class Remote:  # an existing cluster: its workers import on their first frame
        cluster = None
        client = None

    assert run_tasks.warm_up_workers(Remote()) == []
    code = ("import sys; from semantics_cli.pipeline.run import warm_up; "
            "before = 'semantics_cli.usd.stage' in sys.modules; warm_up(); "
            "print(before, all(m in sys.modules for m in ('semantics_cli.usd.stage', 'semantics_cli.render.accel_embree',"
            " 'semantics_cli.io.exr', 'semantics_cli.usd.shading')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}).stdout.split()
    assert out == ["False", "True"]


# ------------------------------------------------------------------ warnings reach the user
def _approximating_stage(path: Path) -> Path:
    """A stage (built with the USD API) whose reading and rendering approximate several things.

    Stage reading (the encode, in the main process): three meshes whose normals do not fit them, BasisCurves
    and Points (tessellated), a UsdPreviewSurface of constant opacity 0.5 (glass), a MaterialX standard_surface with sheen
    (not rendered), a mesh whose skinning UsdSkel would refuse (rest pose).
    Rendering (the workers): the camera's depth of field, four lights with shaping, a light-linked light,
    a textured rect light, an unsupported cylinder light, a dome whose texture is an angular map, a texture
    that does not fit a 64 KiB texture cache (:data:`SMALL_TEXTURE_CACHE`) and 34 stacked cut-out layers
    (more than the 32 a ray crosses). Time range 1..2.
    """
    import numpy as np
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, UsdSkel  # our plugin is registered: see imports

    from semantics_cli.io.images import write_png

    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 8))
    cam.CreateFStopAttr(2.8)
    for i in range(3):  # three quads with a wrong number of vertex normals
        m = UsdGeom.Mesh.Define(stage, f"/World/Quad{i}")
        m.CreatePointsAttr([(-0.5, -0.5, 0), (0.5, -0.5, 0), (0.5, 0.5, 0), (-0.5, 0.5, 0)])
        m.CreateFaceVertexCountsAttr([4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        m.CreateSubdivisionSchemeAttr("none")
        m.CreateNormalsAttr([(0, 0, 1)] * 2)
        m.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        m.AddTranslateOp().Set(Gf.Vec3d(1.2 * i - 1.2, 0, 0))
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(2.0)
    for i in range(4):
        spot = UsdLux.SphereLight.Define(stage, f"/World/Spot{i}")
        spot.AddTranslateOp().Set(Gf.Vec3d(i - 1.5, 2, 2))
        UsdLux.ShapingAPI.Apply(spot.GetPrim()).CreateShapingConeAngleAttr(30.0)
    linked = UsdLux.SphereLight.Define(stage, "/World/Linked")
    linked.AddTranslateOp().Set(Gf.Vec3d(0, 3, 3))
    UsdLux.LightAPI(linked).GetLightLinkCollectionAPI().CreateExcludesRel().AddTarget("/World/Quad0")
    rect = UsdLux.RectLight.Define(stage, "/World/Panel")
    rect.CreateTextureFileAttr("panel.png")
    UsdLux.CylinderLight.Define(stage, "/World/Tube")
    sky = UsdLux.DomeLight.Define(stage, "/World/Sky")
    sky.CreateTextureFileAttr("probe.exr")
    sky.CreateTextureFormatAttr(UsdLux.Tokens.angular)

    def quad(name, x0, y0, x1, y1, z=0.0):
        m = UsdGeom.Mesh.Define(stage, f"/World/{name}")
        m.CreatePointsAttr([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)])
        m.CreateFaceVertexCountsAttr([4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        m.CreateSubdivisionSchemeAttr("none")
        return m

    def preview(name, **inputs):
        mat = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
        surf = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/Surface")
        surf.CreateIdAttr("UsdPreviewSurface")
        for key, value in inputs.items():
            surf.CreateInput(key, Sdf.ValueTypeNames.Float).Set(value)
        mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
        return mat, surf

    def bind(prim, mat):
        UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(mat)

    curves = UsdGeom.BasisCurves.Define(stage, "/World/Hair")  # tessellated
    curves.CreatePointsAttr([(-1.5, -1.2, 0), (-0.5, -1.0, 0), (0.5, -1.2, 0), (1.5, -1.0, 0)])
    curves.CreateCurveVertexCountsAttr([4])
    curves.CreateTypeAttr(UsdGeom.Tokens.cubic)
    curves.CreateBasisAttr(UsdGeom.Tokens.bspline)
    curves.CreateWidthsAttr([0.05])
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    dust = UsdGeom.Points.Define(stage, "/World/Dust")  # tessellated spheres
    dust.CreatePointsAttr([(1.5, 0.2, 0.5), (1.6, 0.3, 0.5)])
    dust.CreateWidthsAttr([0.05])
    dust.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    glass, _ = preview("Frosted", opacity=0.5)  # a constant opacity below 1: rendered as glass
    bind(quad("Pane", -1.6, 0.6, -1.0, 1.2), glass)
    mtlx = UsdShade.Material.Define(stage, "/World/Looks/Velvet")  # MaterialX with a sheen it cannot render
    surf = UsdShade.Shader.Define(stage, "/World/Looks/Velvet/Surface")
    surf.CreateIdAttr("ND_standard_surface_surfaceshader")
    surf.CreateInput("sheen", Sdf.ValueTypeNames.Float).Set(0.7)
    surf.CreateOutput("out", Sdf.ValueTypeNames.Token)
    mtlx.CreateSurfaceOutput("mtlx").ConnectToSource(surf.ConnectableAPI(), "out")
    bind(quad("Cushion", -0.3, 0.6, 0.3, 1.2), mtlx)
    UsdSkel.Root.Define(stage, "/World/Rig")  # a binding UsdSkel refuses: three influences for four points
    skel = UsdSkel.Skeleton.Define(stage, "/World/Rig/Skel")
    skel.CreateJointsAttr(["root"])
    skel.CreateBindTransformsAttr([Gf.Matrix4d(1)])
    skel.CreateRestTransformsAttr([Gf.Matrix4d(1)])
    flag = quad("Rig/Flag", 1.0, -0.9, 1.4, -0.5)
    binding = UsdSkel.BindingAPI.Apply(flag.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, 1).Set([0, 0, 0])
    binding.CreateJointWeightsPrimvar(False, 1).Set([1.0, 1.0, 1.0])
    texels = np.random.default_rng(7).integers(0, 256, (256, 256, 3), dtype=np.uint8)  # 0.5 MiB as a pyramid
    write_png(path.parent / "wood.png", texels)
    wood, wsurf = preview("Wood")
    tex = UsdShade.Shader.Define(stage, "/World/Looks/Wood/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("wood.png")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    wsurf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    board = quad("Board", 0.6, 0.6, 1.2, 1.2)
    UsdGeom.PrimvarsAPI(board).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex).Set(
        [(0, 0), (1, 0), (1, 1), (0, 1)])
    bind(board, wood)
    leaf, _ = preview("Leaf", opacity=0.0, opacityThreshold=0.5)  # absent everywhere: every ray goes on
    for i in range(34):  # more layers than a ray crosses
        bind(quad(f"Layers/Leaf{i:02d}", -1.7, -1.3, -1.2, -0.8, z=0.05 * i), leaf)
    stage.GetRootLayer().Save()
    return path


#: (what each expected warning line contains, when it is said: 0 before any work, 1 the stage read by the encode,
#: 2 the workers' renders), in the order they are shown
_EXPECTED = [
    ("lie outside the stage's time range 1..2", 0),  # --frames 1-3 on a 1..2 stage
    ("3 prims: 2 vertex normals do not fit the mesh: normals computed instead "
     "(/World/Quad0, /World/Quad1, /World/Quad2)", 1),  # folded
    ("/World/Hair: BasisCurves are tessellated into tubes", 1),
    ("/World/Dust: Points are drawn as tessellated spheres of their widths (960 triangles a point", 1),
    ("/World/Looks/Frosted: a constant opacity below 1 (without opacityThreshold) is rendered as smooth clear "
     "glass", 1),
    ("/World/Looks/Velvet: MaterialX ND_standard_surface_surfaceshader inputs not rendered: sheen", 1),
    ("/World/Rig/Flag: 3 joint influences for 4 points: skinning not applied (rest pose)", 1),
    ("/World/Cam: fStop 2.8 (depth of field) is not rendered", 2),
    ("4 prims: light shaping (cone, focus, IES) is not supported; ignored (/World/Spot0, /World/Spot1, "
     "/World/Spot2 and 1 more)", 2),  # folded
    ("/World/Linked: light linking is not supported", 2),
    ("/World/Panel: rect light texture is not supported", 2),
    ("/World/Tube: CylinderLight lights are not supported; ignored", 2),
    ("/World/Sky: dome texture 'probe.exr' has inputs:texture:format 'angular', which is not supported", 2),
    ("textures do not fit the texture cache (64 KiB per process, SCENESEM_TEXTURE_CACHE_MB): the finest mip "
     "levels of ", 2),
    ("some rays crossed more than 32 cut-out or coverage layers: each kept its hit on the last of them", 2),
]
if binding_problem() is None:  # the own Embree binding traces the curves natively, and says so once
    _EXPECTED.append(("BasisCurves traced as Embree's native curves", 2))


def _check_lines(lines: list[str], ordered: bool) -> None:
    """Each expected warning exactly once among ``lines`` (phase by phase when ``ordered``)."""
    at = {}
    for text, phase in _EXPECTED:
        hits = [i for i, line in enumerate(lines) if text in line]
        assert len(hits) == 1, (text, lines)
        at.setdefault(phase, []).append(hits[0])
    if ordered:  # what the plan says, then what reading the stage approximated, then what rendering did
        assert max(at[0]) < min(at[1]) and max(at[1]) < min(at[2]), lines


def test_run_says_every_approximation_once_on_the_console_and_in_run_json(cluster, tmp_path):
    from click.testing import CliRunner

    from semantics_cli.cli.app import cli

    scene = _approximating_stage(tmp_path / "approx.usda")
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["run", str(scene), "-o", str(out), "--frames", "1-3", "--bits", "8",
                                   "--resolution", "32x24", "--spp", "1", "--max-depth", "2", "--batch", "1",
                                   "--scheduler", cluster.address])  # fmt: skip
    assert res.exit_code == 0, res.output
    console = [ln[len("warning: "):] for ln in res.stderr.splitlines() if ln.startswith("warning: ")]
    _check_lines(console, ordered=True)
    assert len(console) == len(_EXPECTED)  # nothing else, nothing twice (three frames, one worker or two)
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["warnings"] == console  # run.json holds the lines the console showed
    details = manifest["warning_details"]  # ... and every distinct line unfolded, once
    assert len(details) == len(set(details))
    for name in ("/World/Quad0", "/World/Quad2", "/World/Spot3", "/World/Linked"):
        assert sum(d.startswith(f"{name}: ") for d in details) == 1, (name, details)
    assert all("warnings" not in f for f in manifest["frames"])


def test_render_says_the_same_approximations_once(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from semantics_cli.cli.app import cli

    for key, value in SMALL_TEXTURE_CACHE.items():
        monkeypatch.setenv(key, value)
    scene = _approximating_stage(tmp_path / "approx.usda")
    res = CliRunner().invoke(cli, ["render", str(scene), "-o", str(tmp_path / "r.####.exr"), "--frames", "1-3",
                                   "--resolution", "32x24", "--spp", "1", "--max-depth", "2", "--workers", "1"])
    assert res.exit_code == 0, res.output
    console = [ln[len("warning: "):] for ln in res.stderr.splitlines() if ln.startswith("warning: ")]
    _check_lines(console, ordered=False)
    assert len(console) == len(_EXPECTED)


def test_a_copied_or_moved_run_folder_reads_its_own_files(reference, tmp_path):
    """The index and run.json name the run's files relative to their folders (the scene, outside, absolute): a
    copy of the folder (at the reference's depth, so the encoded layer's relative sublayer still finds the scene),
    its original gone, is read whole by the dataset API, `export coco` and `decode`; an older index of absolute
    paths still reads."""
    from click.testing import CliRunner

    import semantics_cli.dataset as scenesem_dataset
    from semantics_cli.cli.app import cli

    staged = tmp_path / "staged"
    shutil.copytree(reference, staged)
    moved = tmp_path / "out"
    staged.rename(moved)  # moved: the folder it was written in (staged) no longer exists
    manifest = json.loads((moved / "run.json").read_text())
    index = [json.loads(line) for line in (moved / "semantics" / "index.jsonl").read_text().splitlines()]
    assert [(r["json"], r["exr"]) for r in index] == [
        (f"table.{t:04d}.json", f"../renders/table.{t:04d}.exr") for t in range(1, 7)]
    assert manifest["encoded"]["path"] == "table.encoded.usda"
    assert [f["json"] for f in manifest["frames"]] == [f"semantics/table.{t:04d}.json" for t in range(1, 7)]
    assert manifest["options"]["decode"]["renders"] == "renders/table.####.exr"
    assert Path(manifest["inputs"]["scene"]["path"]) == TABLE.resolve()  # outside the folder: absolute
    text = (moved / "run.json").read_text() + (moved / "semantics" / "index.jsonl").read_text()
    assert str(reference) not in text and str(moved) not in text
    frames = scenesem_dataset.open(moved)
    assert len(frames) == 6 and all(moved in f.json_path.parents and moved in f.render_path.parents for f in frames)
    assert frames[2].ids.shape == (54, 96)  # the render, found through the JSON
    coco = CliRunner().invoke(cli, ["export", "coco", str(moved), "-o", str(tmp_path / "coco")])
    assert coco.exit_code == 0, coco.output
    assert len(json.loads((tmp_path / "coco" / "annotations.json").read_text())["images"]) == 6
    dec = CliRunner().invoke(cli, ["decode", str(moved / "table.encoded.usda"), str(moved / "renders/table.####.exr"),
                                   "-o", str(tmp_path / "again" / "s.####.json"), "--frames", "2-3"])
    assert dec.exit_code == 0, dec.output
    lines = [json.loads(x) for x in (tmp_path / "again" / "s.index.jsonl").read_text().splitlines()]
    assert [(r["output"], r["render"]) for r in lines] == [
        (f"s.{t:04d}.json", f"../out/renders/table.{t:04d}.exr") for t in (2, 3)]
    # an older index: absolute paths (here of the folder as it is now) are read as before
    old = moved / "semantics" / "index.jsonl"
    old.write_text("".join(json.dumps({**r, "json": str(moved / "semantics" / r["json"])}) + "\n" for r in index))
    assert [f.json_path for f in scenesem_dataset.open(moved)] == [f.json_path for f in frames]
