"""`rewardlang compile`: artifact files, JSON summary, exit codes."""

import json
from pathlib import Path

import numpy as np

from typer.testing import CliRunner

from rewardlang.cli import app
from rewardlang.compiler import load_artifact

runner = CliRunner()
HOPPER = "specs/dmc/hopper_hop.rew"


def test_compile_writes_artifact_and_summary(tmp_path):
    result = runner.invoke(app, ["compile", HOPPER, "-o", str(tmp_path)])
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["hopper_hop.ir.json", "hopper_hop.sha256", "summary.json", "summary.txt"]
    text = (tmp_path / "summary.txt").read_text()
    for word in ("signals", "stored", "psi", "families", "proven ranges", "prc"):
        assert word in text
    compiled = load_artifact(tmp_path)
    assert compiled.hash in (tmp_path / "hopper_hop.sha256").read_text()


def test_compile_json_summary():
    result = runner.invoke(app, ["compile", HOPPER, "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout[result.stdout.index("{"):])
    assert data["stored"]["size"] == sum(s["size"] for s in data["stored"]["slots"])
    assert data["psi"]["slots"][0]["label"] == "selector"
    fams = {f["name"]: f for f in data["families"]}
    assert fams["prc"]["size"] == 1024 and fams["prc"]["cond_dim"] == 0
    assert all(len(t["interval"]) == 2 for t in data["terms"])


def test_compile_reports_spec_errors_and_usage_errors(tmp_path):
    bad = tmp_path / "bad.rew"
    bad.write_text('env gym("HalfCheetah-v5")\nsignal vx = info.x_velocity\nreward r = vxx\n')
    result = runner.invoke(app, ["compile", str(bad)])
    assert result.exit_code == 1
    assert "bad.rew:3:12" in result.output
    assert runner.invoke(app, ["compile", str(tmp_path / "missing.rew")]).exit_code == 2
    as_json = runner.invoke(app, ["compile", str(bad), "--json"])
    assert as_json.exit_code == 1
    report = json.loads(as_json.stdout)
    assert report["ok"] is False and report["diagnostics"][0]["line"] == 3
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    result = runner.invoke(app, ["compile", HOPPER, "-o", str(blocker)])
    assert result.exit_code == 2 and "Traceback" not in result.output


def test_mutated_shipped_specs_compile_or_fail_with_diagnostics():
    """Whatever the checker accepts, compile turns into functions or a SpecError, nothing else."""
    import glob
    import random
    import re

    import rewardlang
    from rewardlang.diagnostics import SpecError
    from rewardlang.loader import loads

    token = re.compile(r'\s+|#[^\n]*|\d+(?:\.\d+)?(?:[eE][+-]?\d+)?|[A-Za-z_]\w*|"[^"\n]*"|\.\.|.')
    numbers = "0 0.0 1e-320 1e308 .5 1 2 4 16 0.25 inf".split()
    sources = [open(p).read() for p in sorted(glob.glob("specs/gym/*.rew"))]
    rng = random.Random(0)
    compiled = 0
    for _ in range(80):
        tokens = token.findall(rng.choice(sources))
        nums = [k for k, t in enumerate(tokens) if t[:1].isdigit()]
        for k in rng.sample(nums, min(2, len(nums))):
            tokens[k] = rng.choice(numbers)
        try:
            spec = loads("".join(tokens), "mutated.rew")
        except SpecError:
            continue
        try:
            c = rewardlang.compile(spec)
        except SpecError:
            continue
        c.reward_np(c.nominal_psi, np.zeros(c.stored.size, np.float32))
        compiled += 1
    assert compiled > 15  # 22 of 80 with seed 0


def test_identical_set_members_warn_in_check_and_once_in_compile(tmp_path):
    path = tmp_path / "dup.rew"
    path.write_text(Path(HOPPER).read_text() + "\nfamily twice = set(hop, stand,\n    hop)\n")
    checked = runner.invoke(app, ["check", str(path)])
    assert checked.exit_code == 0, checked.output
    assert f"{path}:" in checked.output and "warning[W701]" in checked.output
    (line,) = [ln for ln in checked.output.splitlines() if "warning[W701]" in ln]
    assert line.startswith(f"{path}:{len(Path(HOPPER).read_text().splitlines()) + 3}:5:")
    compiled = runner.invoke(app, ["compile", str(path)])
    assert compiled.exit_code == 0 and compiled.output.count("warning[W701]") == 1
