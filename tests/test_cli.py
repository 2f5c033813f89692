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
