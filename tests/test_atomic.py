"""The one atomic writer: nothing half-written, temps of dead writers recognised and removed."""

import os
import stat
import subprocess
import sys

import pytest

from semantics_cli.errors import DecodeError, OutputError
from semantics_cli.io import atomic


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_write_text_replaces_and_leaves_no_temp(tmp_path):
    target = tmp_path / "a" / "b.json"
    atomic.write_text(target, "one\n")
    atomic.write_text(target, "two\n")
    assert target.read_text() == "two\n"
    assert sorted(p.name for p in target.parent.iterdir()) == ["b.json"]


def test_failure_in_body_leaves_nothing(tmp_path):
    target = tmp_path / "x.exr"
    with pytest.raises(RuntimeError), atomic.atomic_output(target) as tmp:
        tmp.write_bytes(b"partial")
        raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_body_that_writes_nothing_is_an_error(tmp_path):
    with pytest.raises(DecodeError, match="could not write"), atomic.atomic_output(tmp_path / "y.txt", error=DecodeError):
        pass
    assert list(tmp_path.iterdir()) == []


def test_temp_keeps_suffix_and_names_pid(tmp_path):
    tmp = atomic.temp_path_for(tmp_path / "table.0001.exr")
    assert tmp.suffix == ".exr" and tmp.name.startswith(".table.0001.exr.")
    assert atomic.parse_temp_name(tmp.name) == ("table.0001.exr", os.getpid())
    assert atomic.parse_temp_name(".table.0001.exr.tmp") is None
    assert atomic.parse_temp_name("table.0001.exr") is None


def test_remove_stale_temps_keeps_live_writers(tmp_path):
    dead = tmp_path / f".f.exr.{_dead_pid()}.0123abcd.{atomic.TEMP_TAG}.exr"
    live = tmp_path / f".g.exr.{os.getpid()}.0123abcd.{atomic.TEMP_TAG}.exr"
    other = tmp_path / ".h.exr.tmp"
    for p in (dead, live, other):
        p.write_bytes(b"x")
    assert atomic.remove_stale_temps(tmp_path) == 1
    assert not dead.exists() and live.exists() and other.exists()
    assert atomic.remove_stale_temps(tmp_path / "missing") == 0


def test_mode_of_new_and_replaced_files(tmp_path):
    target = tmp_path / "m.txt"
    umask = os.umask(0o022)
    try:
        atomic.write_text(target, "a")
        assert stat.S_IMODE(target.stat().st_mode) == 0o644
        os.chmod(target, 0o600)
        atomic.write_text(target, "b")
        assert stat.S_IMODE(target.stat().st_mode) == 0o600
    finally:
        os.umask(umask)


def test_unwritable_parent_is_one_line_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(OutputError, match=r"cannot write .*file/sub/out.json"):
        atomic.write_text(blocker / "sub" / "out.json", "{}")
    with pytest.raises(OutputError, match="does not exist"):
        atomic.write_text(tmp_path / "nope" / "o.json", "{}", create_parents=False)


def test_dead_pid_is_dead():
    assert not atomic.pid_alive(_dead_pid())
    assert atomic.pid_alive(os.getpid())
