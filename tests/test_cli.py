"""The command line: help with examples, exit codes, one-line errors, nothing half-written."""

import pytest
from click.testing import CliRunner

from semantics_cli.cli.app import cli
from tests.conftest import TABLE

COMMANDS = ["info", "example", "encode", "render", "decode", "show", "run", "bench", "corpus", "export"]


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


@pytest.mark.parametrize("command", ["export coco", "export flow"])
def test_every_subcommand_has_help_with_examples(runner, command):
    res = runner.invoke(cli, [*command.split(), "--help"])
    assert res.exit_code == 0, res.output
    assert "Examples:" in res.output and f"scenesem {command}" in res.output


def _help_examples(command: str) -> list[list[str]]:
    """The example command lines of one command's --help, split like a shell (continuations joined)."""
    import shlex

    text = CliRunner().invoke(cli, [*command.split(), "--help"]).output
    block = text.split("Examples:")[1].split("Options:")[0].replace("\\\n", " ")
    return [shlex.split(line.split("  #")[0]) for line in block.splitlines() if line.strip().startswith("scenesem ")]


@pytest.mark.parametrize("command", [c for c in COMMANDS if c != "export"] + ["export coco", "export flow"])
def test_help_examples_name_options_and_bundled_prims_that_exist(command):
    """Each example's options are options of the command it runs, and a prim of the bundled table it names is
    in data/table.usda (``show --prim /Table/Rings/Outer`` named a prim the table does not have)."""
    import click
    from pxr import Usd

    table = Usd.Stage.Open(str(TABLE))
    for args in _help_examples(command):
        cmd, rest = cli, args[1:]
        while isinstance(cmd, click.Group):
            cmd, rest = cmd.commands[rest[0]], rest[1:]
        known = {o for p in cmd.params for o in (*p.opts, *p.secondary_opts)} | {"--help", "-h"}
        for token in rest:
            if token.startswith("-") and not token.lstrip("-").replace(".", "").isdigit():
                assert token.split("=")[0] in known, (args, token)
            if token.startswith("/Table/"):
                assert table.GetPrimAtPath(token).IsValid(), (args, token)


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


def test_a_reversed_stage_range_is_named_reversed_not_outside(runner, tmp_path):
    """A stage whose endTimeCode precedes its startTimeCode (the USD-WG foundation's start_end_timeCodes_swapped):
    its start frame used to be reported as lying outside the range 100..0."""
    from pxr import Usd, UsdGeom

    path = tmp_path / "swapped.usda"
    stage = Usd.Stage.CreateNew(str(path))
    stage.SetStartTimeCode(100)
    stage.SetEndTimeCode(0)
    UsdGeom.Cube.Define(stage, "/World/Box")
    UsdGeom.Camera.Define(stage, "/World/Cam").AddTranslateOp().Set((0.0, 0.0, 6.0))
    stage.GetRootLayer().Save()
    reopened = Usd.Stage.Open(str(path))
    assert (reopened.GetStartTimeCode(), reopened.GetEndTimeCode()) == (100.0, 0.0)  # USD keeps them as authored
    res = runner.invoke(cli, ["encode", str(path), "-o", str(tmp_path / "e.usda"), "--frames", "100",
                              "--resolution", "32x18"])
    assert res.exit_code == 0, res.output
    warns = [ln for ln in res.stderr.splitlines() if "--frames 100" in ln]
    assert len(warns) == 1 and "time range 100..0 is reversed" in warns[0] and "outside" not in warns[0]


# ------------------------------------------------------------------ the options and commands added with motion, memory
@pytest.mark.parametrize("command", ["render", "run"])
@pytest.mark.parametrize("step", ["0", "-1", "nan", "inf", "one"])
def test_a_motion_step_that_is_not_a_positive_number_is_a_usage_error(runner, tmp_path, command, step):
    out = ["-o", str(tmp_path / ("r.####.exr" if command == "render" else "run"))]
    res = runner.invoke(cli, [command, str(TABLE), *out, "--aovs", "mask,id,motion", "--motion-step", step])
    assert res.exit_code == 2 and "--motion-step" in res.output and "Traceback" not in res.output
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("size", ["0", "-3G", "3X", "G"])
def test_a_memory_limit_that_is_not_a_size_is_a_usage_error(runner, tmp_path, size):
    for command, out in (("encode", "e.usda"), ("render", "r.####.exr"), ("run", "run")):
        res = runner.invoke(cli, [command, str(TABLE), "-o", str(tmp_path / out), "--max-memory", size])
        assert res.exit_code == 2 and "--max-memory" in res.output and "Traceback" not in res.output, res.output
    assert not any(tmp_path.iterdir())


def test_a_tiny_memory_limit_refuses_in_one_line_naming_it(runner, tmp_path):
    res = runner.invoke(cli, ["render", str(TABLE), "-o", str(tmp_path / "r.####.exr"), "--frames", "1",
                              "--max-memory", "1K", "--workers", "1"])
    _one_line_error(res)
    assert "more than the memory limit of 1 KiB (--max-memory 1 KiB)" in res.output  # not "0 MiB"
    assert not any(tmp_path.iterdir())


def test_example_refuses_bad_destinations_in_one_line(runner, tmp_path):
    for name in ("table", "table-orbit", "dome"):
        _one_line_error(runner.invoke(cli, ["example", name, "-o", str(tmp_path / "missing" / "x.usda")]))
        _one_line_error(runner.invoke(cli, ["example", name, "-o", str(tmp_path / "x.txt")]))
    assert not any(tmp_path.iterdir())
    assert runner.invoke(cli, ["example", "nope", "-o", str(tmp_path / "x.usda")]).exit_code == 2


def test_export_flow_refuses_sources_without_motion_in_one_line_writing_nothing(runner, tmp_path):
    _one_line_error(runner.invoke(cli, ["export", "flow", str(tmp_path / "nope"), "-o", str(tmp_path / "f")]))
    enc, renders, sem = tmp_path / "t.usda", str(tmp_path / "r" / "t.####.exr"), str(tmp_path / "s" / "t.####.json")
    for args in (["encode", str(TABLE), "-o", str(enc), "--frames", "1", "--resolution", "32x18"],
                 ["render", str(enc), "-o", renders, "--aovs", "mask,id", "--workers", "1"],
                 ["decode", str(enc), renders, "-o", sem]):
        assert runner.invoke(cli, args).exit_code == 0
    res = runner.invoke(cli, ["export", "flow", sem, "-o", str(tmp_path / "f")])
    _one_line_error(res)
    assert "motion AOV" in res.output and "--aovs ...,motion" in res.output
    assert not (tmp_path / "f").exists()
