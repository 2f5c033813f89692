"""Memory known in advance: the estimates against measured peaks, the limit's one-line refusal, the flatten guard.

Peaks are measured for real: each command runs in a child process of its own and its
``ru_maxrss`` is read with ``os.wait4`` (that child alone); the estimate is computed here
from the stage's counts, as the command computes it before it starts.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from pxr import Gf, Usd, UsdGeom, Vt  # noqa: I001

import semantics_cli.usd  # noqa: F401  (registers the schema plugin before pxr loads)
from semantics_cli.cli.app import cli
from semantics_cli.errors import MemoryLimitError, SceneError
from semantics_cli.model import memory as mm
from semantics_cli.usd.stage import StageScene


def balls(path: Path, n: int, radius: float = 0.45) -> Path:
    """A PointInstancer of ``n`` implicit spheres on a square grid, a camera looking at all of them."""
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(1)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    side = int(np.ceil(np.sqrt(n)))
    UsdGeom.Camera.Define(stage, "/World/Cam").AddTranslateOp().Set(Gf.Vec3d(0, 0, 2.2 * side))
    pi = UsdGeom.PointInstancer.Define(stage, "/World/Balls")
    ball = UsdGeom.Sphere.Define(stage, "/World/Balls/Protos/Ball")
    ball.CreateRadiusAttr(radius)
    pi.CreatePrototypesRel().SetTargets([ball.GetPath()])
    i = np.arange(n)
    pos = np.stack([i % side - side / 2, i // side - side / 2, np.zeros(n)], 1).astype(np.float32)
    pi.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(pos))
    pi.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(n, np.int32)))
    stage.GetRootLayer().Save()
    return path


#: A small Python that starts the command and reports its ru_maxrss. The test process cannot measure the command
#: itself: the child of a vfork (CPython's subprocess) inherits the forking process's high-water mark at exec
#: (Linux's exec_mmap keeps the old mm's in signal->maxrss), so a pytest worker that once held 650 MiB made a
#: 260 MiB encode read 650 MiB. Started from this small launcher, the command inherits the launcher's mark only.
_LAUNCHER = (
    "import os, subprocess, sys\n"
    "p = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)\n"
    "_, status, usage = os.wait4(p.pid, 0)\n"
    "print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)\n"
)


def peak_of(*args: str, runs: int = 1, instancing: str | None = None) -> int:
    """Run ``scenesem ARGS`` in a child process; its peak resident set in bytes (ru_maxrss of that child).

    ``runs`` > 1: the smallest of that many runs; ``instancing``: the child's ``SCENESEM_INSTANCING``.
    """
    env = dict(os.environ)
    if instancing is not None:
        env["SCENESEM_INSTANCING"] = instancing
    peaks = []
    for _ in range(runs):  # a few runs of one command
        res = subprocess.run([sys.executable, "-c", _LAUNCHER, sys.executable, "-m", "semantics_cli", *args],
                             capture_output=True, text=True, check=True, env=env)
        code, maxrss = res.stdout.split()
        assert int(code) == 0, res.stderr
        peaks.append(int(maxrss) * 1024)
    return min(peaks)


# ------------------------------------------------------------------ the pure model
def test_sizes_parse_in_binary_units():
    assert mm.parse_size("512M") == 512 << 20 and mm.parse_size("3G") == 3 << 30
    assert mm.parse_size("1.5GiB") == 3 << 29 and mm.parse_size("800000000") == 800000000
    assert mm.parse_size(" 2 kb ") == 2048
    for bad in ("", "3X", "-1G", "0", "G", "1e9"):
        with pytest.raises(ValueError):
            mm.parse_size(bad)
    assert mm.format_size(3 << 30) == "3.0 GiB" and mm.format_size(512 << 20) == "512 MiB"


def test_geometry_term_counts_every_copy_and_grows_with_it():
    one = mm.GeometryCounts.of([960, 12], [561, 24], [1920, 24], [10, 1], objects=11)
    assert mm.frame_geometry(one) == (960 * 10 + 12, 561 * 10 + 24, 1920 * 10 + 24)
    # instanced: the prototype once, its copies in the instances term
    inst = mm.GeometryCounts.of([960, 12], [561, 24], [1920, 24], [10, 1], objects=11, instanced=[True, False])
    assert mm.frame_geometry(inst) == (960 + 12, 561 + 24, 1920 + 24) and inst.instanced_copies == 10
    assert mm.estimate_encode(inst, 640, 360, "exact").processes[0].terms["instances"] == 10 * mm.PER_INSTANCE["encode"]
    ten = mm.GeometryCounts.of([960, 12], [561, 24], [1920, 24], [100, 1], objects=101)
    for est in (mm.estimate_encode, mm.estimate_decode):
        a, b = est(one, 640, 360) if est is mm.estimate_decode else est(one, 640, 360, "exact"), None
        b = est(ten, 640, 360) if est is mm.estimate_decode else est(ten, 640, 360, "exact")
        assert b.total > a.total and b.processes[0].terms["geometry"] > 9 * a.processes[0].terms["geometry"]
    # more pixels, more frame buffers; a pool adds worker processes, each with its own accelerator
    small = mm.estimate_render(ten, 640, 360, ("mask", "id"))
    big = mm.estimate_render(ten, 1920, 1080, ("mask", "id"))
    assert big.total > small.total
    pool = mm.estimate_render(ten, 640, 360, ("mask", "id"), workers=3)
    assert [p.count for p in pool.processes] == [1, 3] and pool.total > small.total


def test_default_limit_is_a_share_of_physical_memory_per_worker():
    assert mm.default_limit(24 << 30) == int(0.8 * (24 << 30))
    assert mm.default_limit(24 << 30, share_of=2) == int(0.4 * (24 << 30))


# ------------------------------------------------------------------ counts from the stage
def test_geometry_counts_agree_with_the_flattened_frame_and_usd(tmp_path):
    src = balls(tmp_path / "b.usda", 37)
    stage = StageScene.open(src)
    counts = stage.geometry_counts(1.0)
    usd = Usd.Stage.Open(str(src))
    instances = len(UsdGeom.PointInstancer(usd.GetPrimAtPath("/World/Balls")).GetPositionsAttr().Get())
    assert counts.objects == instances == 37 and int(counts.copies.sum()) == 37
    frame = stage.frame(1.0)
    t, v, e = mm.frame_geometry(counts)
    assert (t, v, e) == (frame.triangles.shape[0], frame.vertices.shape[0], frame.edges.shape[0])


# ------------------------------------------------------------------ estimates against measured peaks
@pytest.fixture(scope="module")
def warm_kernels(tmp_path_factory):
    """The three commands once on a tiny scene, flattened and instanced: the first process on a machine compiles
    the kernels it uses (more at its peak, once: 1.7 GB for a cold render of the glass table with its light paths;
    the instanced paths have kernels of their own) and
    caches them; the estimates are for the processes after it. Returns the peak of a process that only imports
    the libraries (``scenesem --version``): the estimates' ``base`` assumes :data:`memory.IMPORT_RSS` of it."""
    d = tmp_path_factory.mktemp("warm")
    src = balls(d / "b.usda", 4)
    for instancing in ("never", "always"):  # the flattened and the instanced kernels
        enc = d / f"e_{instancing}.usda"
        peak_of("encode", str(src), "-o", str(enc), "--resolution", "320x180", instancing=instancing)
        peak_of("render", str(enc), "-o", str(d / f"r_{instancing}.####.exr"), "--aovs", "mask,id", "--spp", "1",
                "--workers", "1", instancing=instancing)
        peak_of("decode", str(enc), str(d / f"r_{instancing}.####.exr"), "-o", str(d / f"s_{instancing}.####.json"),
                instancing=instancing)
    return peak_of("--version")  # what the imports alone hold resident here


@pytest.mark.parametrize("n, instancing", [(60, None), (1200, "never"), (20_000, None)])
def test_estimates_are_within_30_percent_of_the_measured_peak(tmp_path, n, instancing, warm_kernels):
    """A small scene, a large flattened one (1.15 M triangles) and 20,000 instanced copies (the prototype once,
    a transform per copy: 19 M triangles flattened, which the estimate must not count)."""
    src = balls(tmp_path / "b.usda", n)
    res = (320, 180)
    counts = StageScene.open(src, instancing=instancing).geometry_counts(1.0)
    assert counts.instanced_copies == (n if n == 20_000 else 0)
    enc = tmp_path / "enc.usda"
    runs = 2 if n < 1000 else 1  # the small scene's commands take a second or two
    measured = {"encode": peak_of("encode", str(src), "-o", str(enc), "--resolution", "320x180", runs=runs,
                                  instancing=instancing)}
    estimated = {"encode": mm.estimate_encode(counts, *res, "exact").total}
    measured["render"] = peak_of("render", str(enc), "-o", str(tmp_path / "r.####.exr"), "--aovs", "mask,id",
                                 "--spp", "1", "--workers", "1", runs=runs, instancing=instancing)
    estimated["render"] = mm.estimate_render(counts, *res, ("mask", "id")).total
    if n != 1200:  # the large flattened scene's decode is the slow one; the others check it
        measured["decode"] = peak_of("decode", str(enc), str(tmp_path / "r.####.exr"), "-o",
                                     str(tmp_path / "s.####.json"), "--cutoff", "0.1", runs=runs,
                                     instancing=instancing)
        estimated["decode"] = mm.estimate_decode(counts, *res).total
    imports = warm_kernels - mm.IMPORT_RSS  # this venv's libraries against the machine BASE was measured on
    for kind, got in measured.items():
        got -= imports
        assert abs(estimated[kind] - got) <= 0.3 * got, (kind, estimated[kind] / 2**20, got / 2**20)
    if n == 1200:  # the large flattened scene: geometry and BVH, not the interpreter, make most of it
        assert measured["render"] > 2.5 * (300 << 20)


# ------------------------------------------------------------------ refusals
def test_over_the_limit_every_command_refuses_in_one_line_before_working(tmp_path, monkeypatch):
    src = balls(tmp_path / "b.usda", 20000)  # 19.2 M triangles once flattened
    monkeypatch.setenv("SCENESEM_INSTANCING", "never")  # flattened (instanced, its copies fit in 512 MiB)
    runner = CliRunner()
    res = runner.invoke(cli, ["encode", str(src), "-o", str(tmp_path / "e.usda"), "--max-memory", "512M"])
    assert res.exit_code == 1 and "Traceback" not in res.output
    (line,) = res.output.strip().splitlines()
    assert "encoding would need about" in line and "512 MiB" in line and "--max-memory" in line
    assert not (tmp_path / "e.usda").exists()
    res = runner.invoke(cli, ["run", str(src), "-o", str(tmp_path / "run"), "--aovs", "mask,id",
                              "--max-memory", "3G", "--workers", "1"])
    assert res.exit_code == 1
    (line,) = res.output.strip().splitlines()
    assert "each frame task" in line and "3.0 GiB per worker" in line
    assert not (tmp_path / "run" / "b.encoded.usda").exists()
    with pytest.raises(MemoryLimitError):
        from semantics_cli.pipeline.encode import EncodeConfig, encode_scene

        encode_scene(EncodeConfig(scene=src, output=tmp_path / "e.usda", max_memory=1 << 30))


def test_verbose_prints_the_estimate_and_the_limit(tmp_path):
    src = balls(tmp_path / "b.usda", 4)
    res = CliRunner().invoke(cli, ["encode", str(src), "-o", str(tmp_path / "e.usda"), "--resolution", "64x36",
                                   "--verbose", "--max-memory", "2G"])
    assert res.exit_code == 0, res.output
    line = next(x for x in res.output.splitlines() if x.startswith("memory:"))
    assert "estimated peak" in line and "limit 2.0 GiB (--max-memory 2.0 GiB)" in line and "geometry" in line


def test_verbose_shows_the_estimate_before_any_work(tmp_path):
    """encode, render and decode announce the estimate before their first frame (a long job says it first)."""
    from semantics_cli.pipeline.decode import DecodeConfig, decode_sequence
    from semantics_cli.pipeline.encode import EncodeConfig, encode_scene
    from semantics_cli.pipeline.render import RenderJobConfig, render_sequence

    src = balls(tmp_path / "b.usda", 4)
    events: list[str] = []

    def progress(n=1, total=None, info=None):
        events.append("frame" if total is None else "start")

    def announce(line):
        events.append(line)

    enc = tmp_path / "e.usda"
    renders, sem = str(tmp_path / "r.####.exr"), str(tmp_path / "s.####.json")
    encode_scene(EncodeConfig(scene=src, output=enc, resolution=(64, 36)), progress, announce)
    render_sequence(RenderJobConfig(scene=enc, output=renders, spp=1, aovs=("mask", "id")), progress, announce)
    decode_sequence(DecodeConfig(encoded=enc, renders=renders, output=sem), progress, announce)
    lines = [i for i, e in enumerate(events) if e.startswith("memory: estimated peak")]
    assert len(lines) == 3
    for at in lines:  # each command: its estimate, then its start and frames
        assert events[at + 1] == "start", events


def test_a_frame_that_cannot_fit_in_memory_is_refused_before_it_is_flattened(tmp_path):
    # 2e4 copies of a 200,000-triangle grid: 4e9 triangles, hundreds of gigabytes once flattened
    stage = Usd.Stage.CreateNew(str(tmp_path / "huge.usda"))
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    m = 317
    g = np.arange(m * m).reshape(m, m)
    quads = np.stack([g[:-1, :-1], g[:-1, 1:], g[1:, 1:], g[1:, :-1]], -1).reshape(-1)
    xy = np.stack(np.meshgrid(np.arange(m), np.arange(m)), -1).reshape(-1, 2) / m
    mesh = UsdGeom.Mesh.Define(stage, "/World/PI/Protos/Grid")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.c_[xy, np.zeros(m * m)].astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full((m - 1) ** 2, 4, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.astype(np.int32)))
    mesh.CreateSubdivisionSchemeAttr("none")
    pi = UsdGeom.PointInstancer.Define(stage, "/World/PI")
    pi.CreatePrototypesRel().SetTargets([mesh.GetPath()])
    n = 20_000
    pi.CreatePositionsAttr(Vt.Vec3fArray.FromNumpy(np.c_[np.arange(n), np.zeros((n, 2))].astype(np.float32)))
    pi.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(n, np.int32)))
    stage.GetRootLayer().Save()
    scene = StageScene.open(tmp_path / "huge.usda", instancing="never")
    with pytest.raises(SceneError, match="does not fit in the .* of memory available"):
        scene.frame(0.0)
    # instanced (the default for so many triangles), the grid is held once and the frame is read
    frame = StageScene.open(tmp_path / "huge.usda").frame(0.0)
    assert frame.triangles.shape[0] == 0 and frame.instances[0].num_copies == n
    assert frame.num_instanced_triangles == n * 2 * (m - 1) ** 2


def test_the_texture_term_is_the_cache_it_will_fill_at_most_its_budget(tmp_path, monkeypatch):
    # a 256 x 128 RGB 8-bit map: stored as uint16 linear texels, every mip level down to 1 x 1
    from texture_helpers import add_quad, bind, ortho_stage, textured_material, write_texture

    image = tmp_path / "map.png"
    write_texture(image, np.full((128, 256, 3), 200, np.uint8))
    stage, path = ortho_stage(tmp_path)
    quad = add_quad(stage, "/Quad", 0, 0, 1, 1, st=[(0, 0), (1, 0), (1, 1), (0, 1)])
    bind(quad, textured_material(stage, "/Mat", image.name))
    stage.Save()
    expected, w, h = 0, 256, 128
    while True:
        expected += w * h * 3 * 2
        if w == h == 1:
            break
        w, h = max(1, (w + 1) // 2), max(1, (h + 1) // 2)
    assert StageScene.open(path).geometry_counts().texture_bytes == expected
    monkeypatch.setenv("SCENESEM_TEXTURE_CACHE_MB", "0.0625")  # the cache's floor, 64 KiB: below the pyramid
    assert StageScene.open(path).geometry_counts().texture_bytes == 1 << 16
    untextured = balls(tmp_path / "balls.usda", 4)
    assert StageScene.open(untextured).geometry_counts().texture_bytes == 0
