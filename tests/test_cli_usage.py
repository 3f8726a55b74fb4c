"""Hostile command lines: every mistake in a path or an option is a one-line usage error (exit 2)."""

import json
import shutil

import pytest
from typer.testing import CliRunner

from rewardlang.cli import app

runner = CliRunner()
CHEETAH = "specs/dmc/cheetah_run.rew"


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def usage_error(*args) -> str:
    result = invoke(*args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    return result.output


@pytest.mark.parametrize("command", ["check", "compile", "validate"])
def test_a_directory_or_an_empty_path_as_the_spec_is_a_usage_error(command, tmp_path):
    assert usage_error(command, tmp_path).strip() == f"error: {tmp_path} is a directory; expected a .rew file"
    assert "no spec file given" in usage_error(command, "")
    assert "no such file" in usage_error(command, tmp_path / "missing.rew")


def test_bad_out_directories_are_usage_errors(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert "is a file; expected a directory" in usage_error("compile", CHEETAH, "-o", a_file)
    assert "is a file, not a directory" in usage_error("compile", CHEETAH, "-o", a_file / "sub")
    assert len(usage_error("compile", CHEETAH, "-o", "/proc/no/such/dir").strip().splitlines()) == 1


def test_a_new_out_directory_is_created(tmp_path):
    result = invoke("compile", CHEETAH, "-o", tmp_path / "new" / "dir")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "new" / "dir" / "cheetah_run.ir.json").exists()


def test_bad_plot_paths_are_usage_errors_before_any_rollout(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert "is a directory; expected a file name" in usage_error("validate", CHEETAH, "--plot", tmp_path)
    assert "is a file, not a directory" in usage_error("validate", CHEETAH, "--plot", a_file / "x.png")
    assert len(usage_error("validate", CHEETAH, "--plot", "/proc/no/x.png").strip().splitlines()) == 1


@pytest.mark.parametrize("args", [["validate", CHEETAH, "--steps", "-5"],
                                  ["validate", CHEETAH, "--steps", "abc"],
                                  ["validate", CHEETAH, "--steps", "9" * 30],
                                  ["validate", CHEETAH, "--seed", "-3"],
                                  ["compile", CHEETAH, "--seed", "9" * 30],
                                  ["compile", CHEETAH, "--seed", ""]])
def test_out_of_range_or_malformed_numbers_are_usage_errors(args):
    assert "Invalid value" in usage_error(*args)


@pytest.mark.parametrize("make", ["missing", "directory", "empty", "binary", "none"])
def test_check_json_always_prints_json(make, tmp_path):
    path = {"missing": tmp_path / "nope.rew", "directory": tmp_path, "empty": "",
            "binary": tmp_path / "bad.rew", "none": None}[make]
    if make == "binary":
        path.write_bytes(b"term a = \xff\n")
    result = invoke("check", "--json", *([] if path is None else [path]))
    doc = json.loads(result.stdout)
    assert doc["ok"] is False and result.exit_code == (1 if make == "binary" else 2)
    assert doc["diagnostics"] or doc["error"]


def test_a_spec_path_with_odd_characters_checks_and_compiles(tmp_path):
    odd = tmp_path / "we ird [x] $`'.rew"
    shutil.copy(CHEETAH, odd)
    checked = invoke("check", odd)
    assert checked.exit_code == 0 and "[x]" in checked.output
    compiled = invoke("compile", odd, "-o", tmp_path / "out")
    assert compiled.exit_code == 0, compiled.output
    assert (tmp_path / "out" / "we ird [x] $`'.ir.json").exists()


@pytest.mark.parametrize("args", [["--bogus", "specs/dmc/hopper_hop.rew"], ["a.rew", "b.rew"]])
def test_check_json_answers_a_bad_option_in_json(args):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(sys.executable).with_name("rewardlang")
    proc = subprocess.run([str(script), "check", "--json", *args], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    doc = json.loads(proc.stdout)
    assert doc["ok"] is False and doc["error"] and doc["diagnostics"] == []


@pytest.mark.parametrize("variable", ["JAX_NUM_CPU_DEVICES=two", "JAX_ENABLE_X64=maybe"])
def test_a_jax_variable_jax_cannot_read_is_a_usage_error(variable):
    import os
    import subprocess
    import sys
    from pathlib import Path

    name, value = variable.split("=")
    script = Path(sys.executable).with_name("rewardlang")
    proc = subprocess.run([str(script), "validate", "specs/dmc/cheetah_run.rew"], capture_output=True, text=True,
                          timeout=120, env={**os.environ, name: value})
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("error: ") and value in proc.stderr and len(proc.stderr.splitlines()) == 1
