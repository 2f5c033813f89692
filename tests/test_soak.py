"""The soak: a semantics-only ``run`` survives its faults and resumes to the bytes of an undisturbed run.

``scenesem run data/table.usda --aovs mask,id --resolution 480x270`` over subframes of the
bundled scene (``SCENESEM_SOAK_FRAMES``, default 40; ``make soak`` runs 1,000), first
undisturbed, then on an output disk of its own (a real tmpfs of fixed size) with three faults:

1. a Dask worker process is SIGKILLed a quarter of the way through: the run goes on (the
   lost worker's tasks are rescheduled);
2. the client (the ``scenesem run`` process) is SIGKILLed half way: its workers go with it
   and nothing is left half-written;
3. the run is resumed (``--resume``) with the disk filled so that every remaining frame but
   one fits: one file gets ENOSPC from the kernel, the run ends with exit 1 in one-line
   messages and leaves no temporary file;

then the space is freed and ``--resume`` finishes: every frame verifies, and every render,
semantics JSON, the encoded layer and the contact sheet are byte-identical to the undisturbed
run's (the index too, but for the frames' ``done``/``kept`` status).

The tmpfs needs ``mount`` (root, as on this project's machines and CI); elsewhere the test skips.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from semantics_cli.io.atomic import TEMP_TAG
from tests.conftest import TABLE

FRAMES = int(os.environ.get("SCENESEM_SOAK_FRAMES", "40"))
STEP = (118000 // (FRAMES - 1)) / 1000  # subframes of 1..120: 0.118 for 1,000 frames
SPEC = f"1-{1 + STEP * (FRAMES - 1):.3f}x{STEP:g}"
ARGS = ["--frames", SPEC, "--aovs", "mask,id", "--resolution", "480x270", "--workers", "2"]
PAGE = 4096
_STARTED: list[subprocess.Popen] = []


def start(out: Path, log: Path, *extra: str) -> subprocess.Popen:
    """``scenesem run`` in a child process (its own session, so signals reach it alone)."""
    cmd = [sys.executable, "-m", "semantics_cli", "run", str(TABLE), "-o", str(out), *ARGS, *extra]
    proc = subprocess.Popen(cmd, stdout=log.open("w"), stderr=subprocess.STDOUT, start_new_session=True)
    _STARTED.append(proc)
    return proc


def done(out: Path) -> int:
    folder = out / "semantics"
    return sum(1 for p in folder.glob("*.json")) if folder.is_dir() else 0


def wait_for(cond, timeout: float, what: str, proc: subprocess.Popen | None = None) -> None:
    t0 = time.monotonic()
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the run ended (exit {proc.returncode}) before {what}")
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def outputs(out: Path) -> dict[str, Path]:
    """Every output the runs must agree on, by path relative to OUT_DIR."""
    files = [*out.glob("renders/*.exr"), *out.glob("semantics/*.json"), *out.glob("*.encoded.usda"),
             *out.glob("*.png")]
    return {str(p.relative_to(out)): p for p in files}


def pages(n: int) -> int:
    return -(-n // PAGE) * PAGE


@pytest.fixture
def disk(tmp_path):
    """A tmpfs of its own (the output disk that can fill up), unmounted afterwards."""
    if shutil.which("mount") is None or os.geteuid() != 0:
        pytest.skip("the soak's output disk is a tmpfs: needs mount as root")
    mnt = tmp_path / "disk"
    mnt.mkdir()
    size = 96 + FRAMES // 4  # MiB: the 1,000-frame run writes about 180 MiB
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}m", "tmpfs", str(mnt)], capture_output=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.decode().strip()}")
    yield mnt
    for proc in _STARTED:  # a failed assertion must not leave a run (and its workers) behind
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    _STARTED.clear()
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_soak_run_survives_worker_kill_client_kill_and_a_full_disk(tmp_path, disk):
    figures = {}
    # ---------------------------------------------------------------- the undisturbed run
    # at the depth of the disturbed run's folder: the encoded layer names the scene by a relative path
    ref = tmp_path / "ref" / "out"
    t0 = time.monotonic()
    p = start(ref, tmp_path / "ref.log")
    assert p.wait(timeout=3600) == 0, (tmp_path / "ref.log").read_text()[-2000:]
    figures["undisturbed"] = time.monotonic() - t0
    want = outputs(ref)
    manifest = json.loads((ref / "run.json").read_text())
    assert len(manifest["frames"]) == FRAMES and all(f["verified"] for f in manifest["frames"])
    assert manifest["memory"]["task"]["bytes"] > 0  # the estimate is kept in run.json

    out = disk / "out"
    t0 = time.monotonic()
    # ---------------------------------------------------------------- fault 1: a worker SIGKILLed
    p = start(out, tmp_path / "phase1.log")
    wait_for(lambda: done(out) >= FRAMES // 4, 1800, "a quarter of the frames", p)
    workers = [c for c in children(p.pid) if "spawn_main" in cmdline(c)]
    assert workers, "no worker process found under the client"
    os.kill(workers[0], signal.SIGKILL)
    at_kill = done(out)
    # ---------------------------------------------------------------- fault 2: the client SIGKILLed
    wait_for(lambda: done(out) >= max(FRAMES // 2, at_kill + 2), 1800, "frames after the lost worker", p)
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=60)
    wait_for(lambda: not any("spawn_main" in cmdline(c) for c in workers), 60, "the workers to end")
    figures["killed_at"] = done(out)
    assert 0 < figures["killed_at"] < FRAMES
    # ---------------------------------------------------------------- fault 3: the disk full for one frame
    have = outputs(out)
    missing = [k for k in want if k not in have and not k.endswith((".usda", ".png"))]
    need = sum(pages(want[k].stat().st_size) for k in missing)
    smallest = min(pages(want[k].stat().st_size) for k in missing)
    st = os.statvfs(disk)
    # the killed run's temporary files are removed when the next run starts: their space is free then
    free = st.f_bavail * st.f_frsize + sum(pages(t.stat().st_size) for t in out.rglob(f"*{TEMP_TAG}*"))
    filler = disk / "filler"
    with filler.open("wb") as f:  # leaves room for every missing file but half of the smallest
        f.write(b"\0" * (free - (need - smallest // 2)))
    p = start(out, tmp_path / "phase3.log", "--resume")
    assert p.wait(timeout=3600) == 1
    log = (tmp_path / "phase3.log").read_text()
    assert "Traceback" not in log and "No space left on device" in log, log[-2000:]
    figures["enospc"] = [line for line in log.splitlines() if "No space left" in line][0]
    after = outputs(out)
    # one frame's file got ENOSPC (the index or the sheet written after it may have too)
    assert len([k for k in want if k not in after and not k.endswith(".png")]) == 1
    assert not list(out.rglob(f"*{TEMP_TAG}*"))
    # ---------------------------------------------------------------- space back: resume to the end
    filler.unlink()
    p = start(out, tmp_path / "phase4.log", "--resume")
    assert p.wait(timeout=3600) == 0, (tmp_path / "phase4.log").read_text()[-2000:]
    figures["disturbed"] = time.monotonic() - t0
    final = json.loads((out / "run.json").read_text())
    assert len(final["frames"]) == FRAMES and all(f["verified"] for f in final["frames"])
    got = outputs(out)
    assert sorted(got) == sorted(want)
    differ = [k for k in want if want[k].read_bytes() != got[k].read_bytes()]
    assert not differ, differ[:5]
    index = [{k: v for k, v in json.loads(line).items() if k != "status"}
             for line in (out / "semantics" / "index.jsonl").read_text().splitlines()]
    ref_index = [{k: v for k, v in json.loads(line).items() if k != "status"}
                 for line in (ref / "semantics" / "index.jsonl").read_text().splitlines()]
    rel = [{**r, "exr": Path(r["exr"]).name, "json": Path(r["json"]).name} for r in index]
    ref_rel = [{**r, "exr": Path(r["exr"]).name, "json": Path(r["json"]).name} for r in ref_index]
    assert rel == ref_rel
    sys.stdout.write(f"\nsoak: {FRAMES} frames ({SPEC}), undisturbed {figures['undisturbed']:.1f} s, disturbed "
                     f"{figures['disturbed']:.1f} s in four runs (client killed after {figures['killed_at']} frames), "
                     f"{len(want)} outputs byte-identical; the full disk: {figures['enospc']}\n")
