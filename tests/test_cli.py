"""The command line: help with examples, exit codes, one-line errors, nothing half-written."""

import pytest
from click.testing import CliRunner

from semantics_cli.cli.app import cli
from tests.conftest import TABLE

COMMANDS = ["info", "example", "encode", "render", "decode", "show", "run", "bench", "corpus"]


@pytest.fixture
def runner():
    return CliRunner()


def test_top_level_help(runner):
    res = runner.invoke(cli, ["--help"])
    assert res.exit_code == 0
    for c in COMMANDS:
        assert c in res.output


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help_with_examples(runner, command):
    res = runner.invoke(cli, [command, "--help"])
    assert res.exit_code == 0, res.output
    assert "Examples:" in res.output and f"scenesem {command}" in res.output


def _one_line_error(res):
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert res.exit_code == 1, res.output
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
    assert "Traceback" not in res.output


def test_info(runner):
    res = runner.invoke(cli, ["info", str(TABLE)])
    assert res.exit_code == 0
    assert "/Camera" in res.output and "10082 triangles" in res.output
    res = runner.invoke(cli, ["info", str(TABLE), "--json"])
    import json

    data = json.loads(res.output)
    assert data["up_axis"] == "Y" and len(data["objects"]) == 23


def test_missing_and_foreign_files(runner, tmp_path):
    _one_line_error(runner.invoke(cli, ["info", str(tmp_path / "nope.usda")]))
    bad = tmp_path / "bad.usda"
    bad.write_bytes(b"\x00\x01garbage")
    _one_line_error(runner.invoke(cli, ["encode", str(bad), "-o", str(tmp_path / "o.usda")]))
    assert not (tmp_path / "o.usda").exists()


def test_usage_errors_exit_2(runner, tmp_path):
    out = str(tmp_path / "o.usda")
    assert runner.invoke(cli, ["encode", str(TABLE), "-o", out, "--bits", "6"]).exit_code == 2
    assert runner.invoke(cli, ["encode", str(TABLE), "-o", out, "--frames", "a-b"]).exit_code == 2
    assert runner.invoke(cli, ["encode", str(TABLE), "-o", out, "--resolution", "big"]).exit_code == 2
    assert runner.invoke(cli, ["encode", str(TABLE)]).exit_code == 2
    assert runner.invoke(cli, ["nope"]).exit_code == 2
    assert not (tmp_path / "o.usda").exists()


def test_encode_summary(runner, tmp_path):
    out = tmp_path / "t.usdc"
    res = runner.invoke(cli, ["encode", str(TABLE), "-o", str(out), "--frames", "1-5", "--bits", "16", "--resolution", "640x360"])
    assert res.exit_code == 0, res.output
    assert "encoded 23 objects over 5 frames" in res.output and "ghost blocks per frame" in res.output
    assert out.exists()


def test_frames_outside_the_stage_range_warn_once(runner, tmp_path):
    from pxr import Usd

    stage = Usd.Stage.Open(str(TABLE))
    authored = f"time range {stage.GetStartTimeCode():g}..{stage.GetEndTimeCode():g}"  # USD's own answer
    enc = tmp_path / "t.usda"
    small = ["--resolution", "96x54"]
    res = runner.invoke(cli, ["encode", str(TABLE), "-o", str(enc), "--frames", "500-501", *small])
    assert res.exit_code == 0, res.output
    warns = [ln for ln in res.stderr.splitlines() if "outside the stage's" in ln]
    assert len(warns) == 1 and authored in warns[0] and warns[0].startswith("warning: --frames 500-501:")
    res = runner.invoke(cli, ["render", str(enc), "-o", str(tmp_path / "r.####.exr"), "--frames", "120-121",
                              "--spp", "1", "--aovs", "beauty"])  # fmt: skip
    assert res.exit_code == 0, res.output
    warns = [ln for ln in res.stderr.splitlines() if "outside the stage's" in ln]
    assert len(warns) == 1 and authored in warns[0] and "1 of 2 frame(s) (121)" in warns[0]
    res = runner.invoke(cli, ["encode", str(TABLE), "-o", str(enc), "--frames", "1,120", *small])
    assert res.exit_code == 0 and "outside the stage's" not in res.stderr
