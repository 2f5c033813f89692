"""`scenesem run` on a real Dask cluster on 127.0.0.1: faults survived, nothing lost or partial.

A scheduler and two workers are started as real `dask` processes. Frames are
tiny (96x54, 2 spp) so each test runs in seconds.
"""

import json
import os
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
from tests.conftest import TABLE
from tests.dask_helpers import DASK, Cluster

FRAMES = "1-6"
OPTS = dict(frames=FRAMES, encode=dict(bits=8, resolution=(96, 54)), render=dict(spp=2, max_depth=3), retries=1)

pytestmark = pytest.mark.skipif(not DASK.exists(), reason="dask CLI not installed")


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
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


def _mount_tmpfs(path: Path, size: str, ro: bool = False) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (",ro" if ro else "")
    return subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True).returncode == 0


def test_read_only_out_dir_is_a_clear_error(cluster, tmp_path):
    mnt = tmp_path / "ro"
    if not _mount_tmpfs(mnt, "1m", ro=True):
        pytest.skip("cannot mount a tmpfs here")
    try:
        with pytest.raises(ScenesemError, match="cannot write"):
            run_pipeline(RunConfig.of(TABLE, mnt, scheduler=cluster.address, **OPTS))
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


def test_full_disk_fails_frames_cleanly(cluster, tmp_path):
    mnt = tmp_path / "small"
    if not _mount_tmpfs(mnt, "900k"):
        pytest.skip("cannot mount a tmpfs here")
    try:
        rep = run_pipeline(RunConfig.of(TABLE, mnt / "out", scheduler=cluster.address, **OPTS))
        assert rep.exit_code == 1
        failed = [f for f in rep.frames if f.status == "failed"]
        assert failed and all("space" in (f.error or "").lower() or "write" in (f.error or "").lower() for f in failed)
        _no_partial(mnt / "out")
    finally:
        subprocess.run(["umount", str(mnt)], check=False)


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
    assert _outputs(out) == _outputs(reference)  # chunks 1-3 then 4-6 equal one 1-6 run
