"""The motion AOV against an independent oracle (tests/motion_oracle.py), and its conventions."""

import json

import numpy as np
import pytest
from pxr import Usd  # noqa: E402  (after semantics_cli: the schema plugin first)

from semantics_cli.io.exr import read_exr
from semantics_cli.model import aovs
from semantics_cli.pipeline.render import RenderJobConfig, render_sequence
from tests.motion_oracle import HEIGHT, WIDTH, build_motion_stage, interior, oracle_flow


def _render(stage_path, out, frames="1-3", aov_kinds=("id", "depth", "motion"), step=1.0, workers=1):
    cfg = RenderJobConfig(scene=stage_path, output=str(out / "r.####.exr"), frames=frames, spp=1,
                          resolution=(WIDTH, HEIGHT), camera="/Cam", aovs=tuple(aov_kinds), workers=workers,
                          motion_step=step)
    return render_sequence(cfg)


def _channels(path):
    parts = read_exr(path)
    aux, mask = parts[aovs.PART_AUX], parts[aovs.PART_MASK]
    get = {c: aux.channel(c).reshape(-1).astype(np.float64) for c in aovs.MOTION_CHANNELS}
    ids = mask.channel(aovs.ID_CHANNEL).reshape(-1).astype(np.int64)
    manifest = aovs.id_manifest_of(mask.attributes)
    names = np.array([""] + [manifest[i] for i in range(len(manifest))])[ids]
    return get, names, aux.attributes


@pytest.fixture(scope="module")
def motion_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("motion")
    stage_path = build_motion_stage(tmp / "motion.usda")
    report = _render(stage_path, tmp)
    return tmp, stage_path, report


def _check_against_oracle(flow_x, flow_y, names, stage, t, other, min_share=0.99):
    want, oracle_names = oracle_flow(stage, t, other)
    inner = interior(oracle_names) & (names == oracle_names)
    assert np.count_nonzero(inner) > 0.6 * np.count_nonzero(interior(oracle_names))
    got = np.stack([flow_x, flow_y], axis=1)
    err = np.linalg.norm(got - want, axis=1)
    good = err <= 0.05 + 0.01 * np.linalg.norm(want, axis=1)
    assert np.mean(good[inner]) >= min_share, (t, other, float(np.mean(good[inner])))
    # every moving thing on its own: no object may hide in the total
    for name in np.unique(oracle_names[inner]):
        mine = inner & (oracle_names == name)
        if np.count_nonzero(mine) >= 20:
            assert np.mean(good[mine]) >= min_share, (name, t, other, float(np.mean(good[mine])))
    return want, inner


def test_flow_matches_the_oracle_both_ways(motion_run):
    tmp, stage_path, _ = motion_run
    stage = Usd.Stage.Open(str(stage_path))
    ch, names, head = _channels(tmp / "r.0002.exr")
    fwd, inner = _check_against_oracle(ch["flow_fwd.X"], ch["flow_fwd.Y"], names, stage, 2, 3)
    bwd, _ = _check_against_oracle(ch["flow_bwd.X"], ch["flow_bwd.Y"], names, stage, 2, 1)
    # the stage really moves everywhere: flows of several pixels, not a trivially small error budget
    assert np.median(np.linalg.norm(fwd[inner], axis=1)) > 1.0
    assert np.median(np.linalg.norm(bwd[inner], axis=1)) > 1.0
    for name in ("/Rig/Box", "/Sheet", "/Vel", "/PI/instance_0/Cube", "/PI/instance_1/Cube", "/Inst/Geo"):
        assert np.count_nonzero(inner & (names == name)) >= 20, name
    assert head[aovs.H_FLOW_FWD_TIME] == "3.0" and head[aovs.H_FLOW_BWD_TIME] == "1.0"
    assert head[aovs.H_MOTION_STEP] == "1.0"
    assert head[aovs.H_FLOW_CONVENTION] == aovs.FLOW_CONVENTION


def test_background_is_exactly_zero_and_held_ends(motion_run):
    tmp, stage_path, _ = motion_run
    stage = Usd.Stage.Open(str(stage_path))
    for frame in (1, 2, 3):
        ch, names, head = _channels(tmp / f"r.000{frame}.exr")
        bg = names == ""
        assert bg.any()
        for c in aovs.MOTION_CHANNELS:
            assert (ch[c][bg] == 0.0).all(), (frame, c)
    # frame 1's backward and frame 3's forward neighbour lie outside the authored range 1..3: held, all 0
    ch, names, head = _channels(tmp / "r.0001.exr")
    assert head[aovs.H_FLOW_BWD_TIME] == aovs.FLOW_HELD
    assert all((ch[c] == 0.0).all() for c in aovs.FLOW_BWD_CHANNELS)
    _check_against_oracle(ch["flow_fwd.X"], ch["flow_fwd.Y"], names, stage, 1, 2)
    ch, names, head = _channels(tmp / "r.0003.exr")
    assert head[aovs.H_FLOW_FWD_TIME] == aovs.FLOW_HELD
    assert all((ch[c] == 0.0).all() for c in aovs.FLOW_FWD_CHANNELS)
    _check_against_oracle(ch["flow_bwd.X"], ch["flow_bwd.Y"], names, stage, 3, 2)


def test_static_scene_under_a_still_camera_has_zero_flow(tmp_path):
    """Nothing moves for the still camera's static wall: exactly 0, not a float residue."""
    stage_path = build_motion_stage(tmp_path / "still.usda", camera_motion=False)
    _render(stage_path, tmp_path, frames="2")
    ch, names, _ = _channels(tmp_path / "r.0002.exr")
    wall = names == "/Wall"
    assert wall.any()
    for c in aovs.MOTION_CHANNELS:
        assert (ch[c][wall & (ch["flow_fwd.occluded"] == 0) & (ch["flow_bwd.occluded"] == 0)] == 0.0).all(), c


def test_motion_step_and_sparse_frames(tmp_path):
    """--motion-step 2 from frame 1 goes to 3 (backward held); a lone frame traces its neighbours itself."""
    stage_path = build_motion_stage(tmp_path / "step.usda")
    stage = Usd.Stage.Open(str(stage_path))
    _render(stage_path, tmp_path, frames="1", step=2.0)
    ch, names, head = _channels(tmp_path / "r.0001.exr")
    assert head[aovs.H_FLOW_FWD_TIME] == "3.0" and head[aovs.H_FLOW_BWD_TIME] == aovs.FLOW_HELD
    _check_against_oracle(ch["flow_fwd.X"], ch["flow_fwd.Y"], names, stage, 1, 3)


def test_skinned_motion_matches_the_oracle_of_the_baked_stage(tmp_path):
    """A skinned, blend-shaped leg (UsdSkel): the flow of the unbaked stage against the oracle run on its
    UsdSkel.BakeSkinning copy (the oracle reads only the baked points through the USD API)."""
    from pxr import Gf, UsdGeom

    from tests import skel_helpers as S

    src = tmp_path / "leg.usda"
    stage = S.build_skinned_stage(src)
    for path in ("/World/Leg/Foot", "/World/Leg/Knee", "/World/Leg/Hair", "/World/Leg/Dots"):
        stage.GetPrimAtPath(path).SetActive(False)  # the oracle casts meshes: the tube and the floor
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0.6, 1.6, 7.0))
    cam.CreateFocalLengthAttr(30.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)  # 36 / 24 = 96 / 64: no conform (the oracle's frustum is the camera's)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100.0))
    stage.GetRootLayer().Save()
    baked = Usd.Stage.Open(str(S.baked_copy(src, tmp_path / "leg.baked.usda")))
    _render(src, tmp_path, frames="4")
    ch, names, _ = _channels(tmp_path / "r.0004.exr")
    fwd, inner = _check_against_oracle(ch["flow_fwd.X"], ch["flow_fwd.Y"], names, baked, 4, 5)
    _check_against_oracle(ch["flow_bwd.X"], ch["flow_bwd.Y"], names, baked, 4, 3)
    tube = inner & (names == "/World/Leg/Tube")
    assert np.count_nonzero(tube) >= 100 and np.median(np.linalg.norm(fwd[tube], axis=1)) > 0.5  # it moves


def test_motion_channels_and_refusals(motion_run, tmp_path):
    tmp, stage_path, report = motion_run
    parts = read_exr(tmp / "r.0002.exr")
    assert set(aovs.MOTION_CHANNELS) <= set(parts[aovs.PART_AUX].channels)
    assert parts[aovs.PART_AUX].pixels.dtype == np.float32
    for c in ("flow_fwd.occluded", "flow_bwd.occluded"):
        assert set(np.unique(parts[aovs.PART_AUX].channel(c))) <= {0.0, 1.0}
    assert json.loads(json.dumps(report.warnings)) == report.warnings
    from semantics_cli.errors import RenderError

    with pytest.raises(RenderError, match="motion step"):
        _render(stage_path, tmp_path, frames="2", step=0.0)


# ------------------------------------------------------------------ the carrying key, on hand-made frames
def _frame(tri_object, corners, mats=None):
    from semantics_cli.model.scene import FrameScene

    corners = np.asarray(corners, dtype=np.float64)
    n = corners.shape[0]
    k = int(np.max(tri_object)) + 1
    return FrameScene(time=0.0, paths=tuple(f"/o{i}" for i in range(k)), anchors=tuple(f"/o{i}" for i in range(k)),
                      vertices=corners.reshape(-1, 3), triangles=np.arange(3 * n).reshape(n, 3),
                      tri_object=np.asarray(tri_object, dtype=np.int32),
                      world_from_object=np.tile(np.eye(4), (k, 1, 1)) if mats is None else np.asarray(mats),
                      bounds=np.zeros((k, 2, 3)), present=np.ones(k, bool), material_index=np.full(k, -1))


def test_carrying_survives_reordered_triangles_and_mirroring():
    from semantics_cli.model import motion

    rng = np.random.default_rng(3)
    tri_object = np.array([0, 0, 1, 1, 1, 2])
    src_corners = rng.normal(size=(6, 3, 3))
    moved = src_corners + np.array([1.0, 2.0, 3.0])
    # the other frame lists the triangles in another order (objects interleaved, static first, ...)
    perm = np.array([5, 2, 0, 3, 1, 4])
    dst_corners = moved[perm].copy()
    mats = np.tile(np.eye(4), (3, 1, 1))
    mirrored = mats.copy()
    mirrored[1, 0, 0] = -1.0  # object 1 mirrors in the other frame: the reader wound its triangles a, c, b
    flip = tri_object[perm] == 1
    dst_corners[flip] = dst_corners[flip][:, [0, 2, 1]]
    src, dst = _frame(tri_object, src_corners, mats), _frame(tri_object[perm], dst_corners, mirrored)
    prim = np.arange(6)
    u, v = rng.uniform(0, 0.5, 6), rng.uniform(0, 0.5, 6)
    carried = motion.carry(src, motion.ObjectTriangles.from_frame(src), dst, motion.ObjectTriangles.from_frame(dst),
                           prim, u, v)
    a, b, c = moved[:, 0], moved[:, 1], moved[:, 2]
    want = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    assert carried.valid.all()
    np.testing.assert_allclose(carried.points, want, atol=1e-12)
    # an object with another triangle count in the other frame cannot be carried
    fewer = _frame(np.array([0, 0, 1, 1, 2]), moved[:5])
    carried = motion.carry(src, motion.ObjectTriangles.from_frame(src), fewer,
                           motion.ObjectTriangles.from_frame(fewer), prim, u, v)
    assert carried.valid.tolist() == [True, True, False, False, False, True]


# ---------------------------------------------------------------------------------------------- occlusion
def test_occlusion_matches_the_oracle(motion_run):
    """Points hidden by another surface, leaving the image or going behind the camera at t +/- 1."""
    from tests.motion_oracle import boundary, oracle_occlusion

    tmp, stage_path, _ = motion_run
    stage = Usd.Stage.Open(str(stage_path))
    ch, names, _ = _channels(tmp / "r.0002.exr")
    for other, channel in ((3, "flow_fwd.occluded"), (1, "flow_bwd.occluded")):
        want = oracle_occlusion(stage, 2, other)
        _, oracle_names = oracle_flow(stage, 2, other)
        judged = (names != "") & (names == oracle_names) & ~boundary(want) & interior(oracle_names)
        got = ch[channel] == 1.0
        assert np.count_nonzero(want & judged) >= 30  # the stage hides something in both directions
        assert np.mean(got[judged] == want[judged]) >= 0.99, (other, float(np.mean(got[judged] == want[judged])))


def _card_stage(path, gap):
    """A wall at z = -4 and a card ``gap`` in front of it sliding left over it; a still camera at z = 10."""
    from pxr import Gf, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    for name, size, z in (("/Wall", 12.0, -4.0), ("/Card", 2.0, -4.0 + gap)):
        m = UsdGeom.Mesh.Define(stage, name)
        h = size / 2
        m.CreatePointsAttr([(-h, -h, z), (h, -h, z), (h, h, z), (-h, h, z)])
        m.CreateFaceVertexCountsAttr([4])
        m.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        m.CreateSubdivisionSchemeAttr("none")
        if name == "/Card":
            tr = m.AddTranslateOp()
            tr.Set(Gf.Vec3d(0, 0, 0), 1)
            tr.Set(Gf.Vec3d(-0.6, 0, 0), 2)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    cam.CreateFocalLengthAttr(30.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("share, hidden", [(0.4, False), (4.0, True)])
def test_occlusion_tolerance(tmp_path, share, hidden):
    """A card ``share`` x OCCLUSION_TOLERANCE of the wall's depth in front of it hides the wall points it
    slides over beyond the tolerance, not within it."""
    from semantics_cli.model.motion import OCCLUSION_TOLERANCE

    depth = 14.0  # camera at z = 10, wall at z = -4
    path = _card_stage(tmp_path / "card.usda", share * OCCLUSION_TOLERANCE * depth)
    _render(path, tmp_path, frames="1")
    ch, names, _ = _channels(tmp_path / "r.0001.exr")
    wall = names == "/Wall"
    x = np.arange(WIDTH * HEIGHT) % WIDTH
    # the wall pixels the card covers at frame 2: just left of its left edge at frame 1
    card = names == "/Card"
    assert (ch["flow_fwd.X"][wall] == 0.0).all()  # the wall and the camera stand still
    left = np.flatnonzero(card.reshape(HEIGHT, WIDTH).any(axis=0)).min()
    shift = -ch["flow_fwd.X"][card].mean()
    assert shift > 3.0
    under = wall & (x < left - 0.5) & (x > left - shift + 1.0)
    under &= card.reshape(HEIGHT, WIDTH).any(axis=1)[np.arange(WIDTH * HEIGHT) // WIDTH]
    assert np.count_nonzero(under) >= 8
    occluded = ch["flow_fwd.occluded"] == 1.0
    assert occluded[under].all() if hidden else not occluded[under].any()
    # the card itself is never hidden by the wall behind it, nor the wall beside it
    assert not occluded[card].any()
    assert not occluded[wall & (x > left + 20)].any()


def test_pixel_centres_traced_once_and_kept_passes_unchanged(tmp_path):
    """Consecutive frames reuse each neighbour's pixel-centre pass; those frames' id, depth and normal are
    the ones a render without motion writes."""
    stage_path = build_motion_stage(tmp_path / "m.usda")
    with_motion = tmp_path / "a"
    without = tmp_path / "b"
    report = _render(stage_path, with_motion, aov_kinds=("id", "depth", "normal", "motion"))
    _render(stage_path, without, aov_kinds=("id", "depth", "normal"))
    assert not any("traced for their pixel-centre" in n for n in report.notes)  # 1-3: every neighbour rendered
    for frame in (1, 2, 3):
        a, b = read_exr(with_motion / f"r.000{frame}.exr"), read_exr(without / f"r.000{frame}.exr")
        np.testing.assert_array_equal(a[aovs.PART_MASK].pixels, b[aovs.PART_MASK].pixels)
        for c in (aovs.DEPTH_CHANNEL, *aovs.NORMAL_CHANNELS):
            np.testing.assert_array_equal(a[aovs.PART_AUX].channel(c), b[aovs.PART_AUX].channel(c))
    report = _render(stage_path, tmp_path / "c", frames="1-3x2")  # 1 and 3: neighbour 2 traced for both, once
    assert any("1 neighbour frame(s) traced for their pixel-centre" in n for n in report.notes), report.notes
    report = _render(stage_path, tmp_path / "d", frames="2")
    assert any("2 neighbour frame(s) traced for their pixel-centre" in n for n in report.notes), report.notes
    from semantics_cli.pipeline.render import RenderSession

    for frames in ("1-3", "1-3x2", "2"):  # whatever the frames, times 1, 2 and 3 are each traced once
        session = RenderSession(RenderJobConfig(
            scene=stage_path, output=str(tmp_path / "e" / f"{frames}.####.exr"), frames=frames, spp=1,
            resolution=(WIDTH, HEIGHT), camera="/Cam", aovs=("id", "motion"), workers=1))
        for t in session.plan.times:
            session.render(t)
        assert session.motion.centre_passes == 3, frames


def test_compiled_motion_equals_the_numpy_reference(tmp_path, monkeypatch):
    """The fused kernels (render/motion.py) against model.motion's whole-array reference, same render."""
    from semantics_cli.render import kernels

    if not kernels.COMPILED:
        pytest.skip("numba is not installed: only the numpy reference runs")
    stage_path = build_motion_stage(tmp_path / "k.usda")
    out = {}
    for active in (True, False):
        monkeypatch.setattr(kernels, "ACTIVE", active)
        _render(stage_path, tmp_path / str(active), frames="2")
        out[active], _, _ = _channels(tmp_path / str(active) / "r.0002.exr")
    for c in aovs.MOTION_CHANNELS:
        if c.endswith("occluded"):
            np.testing.assert_array_equal(out[True][c], out[False][c], err_msg=c)
        else:
            np.testing.assert_allclose(out[True][c], out[False][c], rtol=0, atol=1e-4, err_msg=c)


def test_varying_topology_is_marked_not_guessed(tmp_path):
    """A mesh whose triangle count changes between frames: its pixels get flow 0 and occluded 1 on that side,
    with one warning; a rigid neighbour keeps its flow."""
    from pxr import Gf, UsdGeom

    stage = Usd.Stage.CreateNew(str(tmp_path / "topo.usda"))
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    blob = UsdGeom.Mesh.Define(stage, "/Blob")
    pts = blob.CreatePointsAttr()
    counts = blob.CreateFaceVertexCountsAttr()
    idx = blob.CreateFaceVertexIndicesAttr()
    blob.CreateSubdivisionSchemeAttr("none")
    square = [(-2, -1, 0), (0, -1, 0), (0, 1, 0), (-2, 1, 0)]
    pts.Set(square, 1)
    counts.Set([4], 1)  # two triangles at 1
    idx.Set([0, 1, 2, 3], 1)
    pts.Set(square + [(-1, 1.5, 0)], 2)
    counts.Set([4, 3], 2)  # three at 2
    idx.Set([0, 1, 2, 3, 3, 2, 4], 2)
    box = UsdGeom.Mesh.Define(stage, "/Box")
    box.CreatePointsAttr([(1, -1, 0), (3, -1, 0), (3, 1, 0), (1, 1, 0)])
    box.CreateFaceVertexCountsAttr([4])
    box.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    box.CreateSubdivisionSchemeAttr("none")
    op = box.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1)
    op.Set(Gf.Vec3d(0.3, 0, 0), 2)
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 10))
    cam.CreateFocalLengthAttr(30.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    stage.GetRootLayer().Save()
    report = _render(tmp_path / "topo.usda", tmp_path, frames="1")
    ch, names, _ = _channels(tmp_path / "r.0001.exr")
    blob_px, box_px = names == "/Blob", names == "/Box"
    assert blob_px.sum() > 50 and box_px.sum() > 50
    assert (ch["flow_fwd.X"][blob_px] == 0).all() and (ch["flow_fwd.Y"][blob_px] == 0).all()
    assert (ch["flow_fwd.occluded"][blob_px] == 1).all()
    assert np.median(ch["flow_fwd.X"][box_px]) > 0.5 and np.mean(ch["flow_fwd.occluded"][box_px] == 0) > 0.9
    assert sum("/Blob changes its triangle count" in w for w in report.warnings) == 1, report.warnings


def _torus_cage(nu, nv, major, minor, twist):
    """(nu*nv, 3) points of a torus cage (nu around the ring, nv around the tube, the tube's section turned
    by ``twist`` radians along the ring) and its quads: every vertex has four faces, so the cage is regular."""
    u = 2 * np.pi * np.arange(nu)[:, None] / nu
    v = 2 * np.pi * np.arange(nv)[None, :] / nv + twist * np.arange(nu)[:, None] / nu
    r = major + minor * np.cos(v)
    pts = np.stack([r * np.cos(u), minor * np.sin(v) * np.ones_like(u), r * np.sin(u)], axis=-1).reshape(-1, 3)
    quads = [(i * nv + j, i * nv + (j + 1) % nv, ((i + 1) % nu) * nv + (j + 1) % nv, ((i + 1) % nu) * nv + j)
             for i in range(nu) for j in range(nv)]
    return pts, quads


def _bspline_limit(cage, nu, nv, level):
    """The Catmull-Clark limit surface at the level-``level`` vertices of a regular closed quad cage, in closed form.

    Where every vertex has four faces the limit surface is the uniform bicubic B-spline of the control points
    (periodic here), so the limit point of parameter (s, t) (control point (i, j) at (i, j)) is
    sum_ij N(s - i) N(t - j) P_ij with the centred cubic B-spline N. Level L has a vertex at every 2^-L of a
    parameter: (2^L nu) x (2^L nv) points, and each cage quad becomes 4^L.
    """
    def basis(x):
        a = np.abs(x)
        return np.where(a < 1, (4 - 6 * a**2 + 3 * a**3) / 6, np.where(a < 2, (2 - a) ** 3 / 6, 0.0))

    k = 2**level
    grid = cage.reshape(nu, nv, 3)
    wi = basis(np.arange(k * nu)[:, None] / k - np.arange(-2, nu + 2)[None, :])  # (k nu, nu + 4): wrapped
    wj = basis(np.arange(k * nv)[:, None] / k - np.arange(-2, nv + 2)[None, :])
    ctrl = grid[np.arange(-2, nu + 2) % nu][:, np.arange(-2, nv + 2) % nv]  # (nu + 4, nv + 4, 3)
    limit = np.einsum("ai,bj,ijk->abk", wi, wj, ctrl).reshape(-1, 3)
    _, quads = _torus_cage(k * nu, k * nv, 1.0, 0.5, 0.0)  # the same grid's quads
    return limit, quads


def test_subdivided_motion_matches_the_oracle_of_the_closed_form_limit(tmp_path):
    """A Catmull-Clark torus whose cage points are time-sampled (it swells and twists) on a turning xform: the
    flow rendered at subdivision level 2 against the oracle run on a copy whose mesh is the closed-form limit
    surface at the level-2 vertices (the uniform bicubic B-spline of the cage: every cage vertex is regular),
    so the oracle reads the refined points through the USD API and knows nothing of scenesem's refinement
    (each refined quad it splits on its own diagonal: at level 2 the choice is well inside the tolerance)."""
    from pxr import Gf, UsdGeom

    nu, nv = 8, 6
    src, limit_path = tmp_path / "torus.usda", tmp_path / "torus.limit.usda"
    stages = {}
    for path, limit in ((src, False), (limit_path, True)):
        stage = Usd.Stage.CreateNew(str(path))
        stage.SetStartTimeCode(1)
        stage.SetEndTimeCode(3)
        mesh = UsdGeom.Mesh.Define(stage, "/Torus")
        rot = mesh.AddRotateXYZOp()
        for t in (1, 2, 3):
            rot.Set(Gf.Vec3f(55 + 4 * t, 12 * t, 0), t)
            cage, quads = _torus_cage(nu, nv, 1.5 + 0.08 * t, 0.55 + 0.05 * t, 0.5 * t)
            points, faces = _bspline_limit(cage, nu, nv, 2) if limit else (cage, quads)
            mesh.GetPointsAttr().Set([tuple(map(float, p)) for p in points], t) if mesh.GetPointsAttr() \
                else mesh.CreatePointsAttr().Set([tuple(map(float, p)) for p in points], t)
        mesh.CreateFaceVertexCountsAttr([4] * len(faces))
        mesh.CreateFaceVertexIndicesAttr([i for q in faces for i in q])
        mesh.CreateSubdivisionSchemeAttr("none" if limit else "catmullClark")
        cam = UsdGeom.Camera.Define(stage, "/Cam")
        cam.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 7.0))
        cam.CreateFocalLengthAttr(30.0)
        cam.CreateHorizontalApertureAttr(36.0)
        cam.CreateVerticalApertureAttr(24.0)  # 36 / 24 = 96 / 64: no conform
        cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100.0))
        stage.GetRootLayer().Save()
        stages[limit] = stage
    cfg = RenderJobConfig(scene=src, output=str(tmp_path / "r.####.exr"), frames="2", spp=1, resolution=(WIDTH, HEIGHT),
                          camera="/Cam", aovs=("id", "depth", "motion"), workers=1, subdivision_level=2)
    render_sequence(cfg)
    ch, names, _ = _channels(tmp_path / "r.0002.exr")
    oracle = Usd.Stage.Open(str(limit_path))
    fwd, inner = _check_against_oracle(ch["flow_fwd.X"], ch["flow_fwd.Y"], names, oracle, 2, 3)
    _check_against_oracle(ch["flow_bwd.X"], ch["flow_bwd.Y"], names, oracle, 2, 1)
    torus = inner & (names == "/Torus")
    assert np.count_nonzero(torus) >= 500 and np.median(np.linalg.norm(fwd[torus], axis=1)) > 0.5  # it moves
    # the cage itself is not what was rendered: its flow misses the closed form on many pixels
    cage_flow, cage_names = oracle_flow(stages[False], 2, 3)
    both = torus & (cage_names == "/Torus")
    off = np.linalg.norm(cage_flow[both] - fwd[both], axis=1) > 0.05 + 0.01 * np.linalg.norm(fwd[both], axis=1)
    assert np.mean(off) > 0.5  # 94 %
