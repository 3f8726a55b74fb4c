"""Run directories a user can trust, tried as a careless or hostile user would: a command never
destroys what it reads, `--force` replaces only a run, a run has one writer, a resume refuses what
it was not asked to continue, and a damaged checkpoint falls back to the newest intact one.

Every test drives the real command line on a real (tiny) run trained once for the module and
copied where a test damages it."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import rcrl_backend
from rcrl_backend import checkpoint
from rcrl_backend.cli import configure_jax
from rewardlang.cli import app

configure_jax()

CHEETAH = "specs/dmc/cheetah_run.rew"
ROOT = Path(__file__).resolve().parent.parent
AGENT = {"warmup_steps": 50, "critic_width": 32, "actor_width": 16, "batch_size": 16, "embed_dim": 8}
RUN = {"eval_every": 200, "eval_episodes": 1, "log_every": 100, "checkpoint_every": 100,
       "buffer_capacity": 2000, "max_episode_steps": 60}
runner = CliRunner()


def invoke(*args):
    result = runner.invoke(app, [str(a) for a in args])
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def cli(*args, env=None, **kwargs) -> subprocess.CompletedProcess:
    """The installed console script in a process of its own (what `main` checks runs too)."""
    exe = Path(sys.executable).parent / "rewardlang"
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, **(env or {})}, **kwargs)


def snapshot(path: Path) -> dict[str, str]:
    """Every file under `path` and a hash of its bytes: what 'nothing was touched' compares."""
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(path.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def config_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "tiny.json"
    path.write_text(json.dumps({"agent": AGENT, **RUN}))
    return path


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """cheetah-run with PRC, 200 env steps: checkpoints at 100 and 200, evaluations at 200."""
    out = tmp_path_factory.mktemp("src") / "run"
    rcrl_backend.train(CHEETAH, family="prc", preset="cpu-small", steps=200, out=out, progress=False,
                       **AGENT, **RUN)
    return out


@pytest.fixture
def run(source, tmp_path) -> Path:
    """A copy of the module's run, for a test to damage or continue."""
    copy = tmp_path / "run"
    shutil.copytree(source, copy)
    return copy


def steps_of(run: Path) -> list[str]:
    return [p.name for p in checkpoint.complete(run / "checkpoints")]


# -- a command never destroys what it reads ------------------------------------------------------

@pytest.mark.parametrize("where", ["the source itself", "inside the source"])
def test_finetune_into_its_own_source_is_refused_and_the_source_is_untouched(run, where):
    before = snapshot(run)
    out = run if where == "the source itself" else run / "eval" / "ft"
    result = invoke("finetune", run, "--reward", "run_at(v=3)", "--steps", 100, "--out", out, "--force")
    assert result.exit_code == 2 and "never writes into its source" in result.output
    assert snapshot(run) == before


@pytest.mark.parametrize("planted", ["config.json", "eval/notes.txt", "checkpoints/mine.txt", "data/x.csv", "tb"])
def test_force_never_removes_what_no_run_wrote(run, tmp_path, config_file, planted):
    target = run if planted != "config.json" else tmp_path / "mine"
    path = target / planted
    if planted == "tb":  # a file where a run keeps a directory
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('{"my": "notes"}')
    before = snapshot(target)
    result = invoke("train", CHEETAH, "--preset", "cpu-small", "--config", config_file, "--steps", 100,
                    "--force", "--out", target)
    assert result.exit_code == 2, result.output
    named = planted if planted.startswith(("eval/", "checkpoints/")) else planted.split("/")[0]
    assert named in result.output and "nothing was removed" in result.output
    assert snapshot(target) == before


def test_force_on_a_run_says_what_it_removed_and_keeps_a_sweeps_log(run, config_file):
    (run / "trial.log").write_text("a sweep's log\n")
    result = invoke("train", CHEETAH, "--preset", "cpu-small", "--config", config_file, "--steps", 100,
                    "--force", "--out", run)
    assert result.exit_code == 0, result.output
    removed = " ".join(result.output.split()).split("removed the previous run's ")[1].split(" from ")[0]
    assert {"checkpoints/", "tb/", "config.json", "metrics.jsonl"} <= set(removed.split(", "))
    assert steps_of(run) == ["step_000000000100"] and (run / "trial.log").read_text() == "a sweep's log\n"


def test_force_refuses_an_input_that_lives_in_the_directory_it_would_clear(run, config_file):
    mine = run / "spec.rew"
    before = snapshot(run)
    result = invoke("train", mine, "--preset", "cpu-small", "--config", config_file, "--steps", 100, "--force",
                    "--out", run)
    assert result.exit_code == 2 and "which --force would clear" in result.output
    assert snapshot(run) == before


# -- one writer ------------------------------------------------------------------------------------

def test_a_run_has_one_writer_readers_still_work_and_a_killed_writers_lock_is_not_stale(run, config_file):
    writer = subprocess.Popen([str(Path(sys.executable).parent / "rewardlang"), "train", CHEETAH, "--resume",
                               "--steps", "100000", "--out", str(run)], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while not (run / ".lock").exists() or not (run / ".lock").read_text():
            assert writer.poll() is None and time.time() < deadline
            time.sleep(0.05)
        owner = (run / ".lock").read_text()
        assert f"process {writer.pid}" in owner
        for second in (["train", CHEETAH, "--preset", "cpu-small", "--config", config_file, "--steps", 100,
                        "--force", "--out", run], ["train", CHEETAH, "--resume", "--out", run]):
            result = invoke(*second)
            assert result.exit_code == 2 and "is being written by process" in result.output, result.output
        assert invoke("eval", run, "--episodes", 1, "--members", 2, "--out", run.parent / "ev").exit_code == 0
        assert invoke("report", run, "-o", run.parent / "report").exit_code == 0
    finally:
        writer.send_signal(signal.SIGKILL)
        writer.wait()
    assert (run / ".lock").exists()  # left behind by the kill, held by nobody
    result = invoke("train", CHEETAH, "--resume", "--steps", 300, "--out", run)
    assert result.exit_code == 0, result.output
    assert not (run / ".lock").exists() and rcrl_backend.Run(run).state["env_steps"] == 300


def test_two_trainings_started_together_leave_one_whole_run(tmp_path, config_file):
    out = tmp_path / "both"
    args = ["train", CHEETAH, "--preset", "cpu-small", "--config", config_file, "--steps", 100, "--force",
            "--out", out]
    exe = str(Path(sys.executable).parent / "rewardlang")
    procs = [subprocess.Popen([exe, *map(str, args), "--seed", str(seed)], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for seed in (1, 2)]
    outputs = [p.communicate()[0] for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes in ([0, 0], [0, 2]), outputs  # the second either waited its turn out or was refused
    if codes == [0, 2]:
        assert any("is being written by process" in o for o in outputs), outputs
    seed = json.loads((out / "config.json").read_text())["seed"]
    evals = [r for r in rcrl_backend.Run(out).metrics("eval")]
    assert len(evals) == 1 and steps_of(out) == ["step_000000000100"]
    meta = json.loads((out / "checkpoints" / "step_000000000100" / "meta.json").read_text())
    assert meta["env_steps"] == 100 and seed in (1, 2)
    owner = checkpoint.manifest(out / "checkpoints" / "step_000000000100")["owner"]["run_id"]
    assert owner == json.loads((out / "run.json").read_text())["run_id"]


# -- a resume continues the run it was asked to, or nothing --------------------------------------

@pytest.mark.parametrize("options, named", [
    (["--agent", "brc"], "--agent simbav2, not brc"),
    (["--family", "target_speed"], "family: prc -> target_speed"),
    (["--preset", "simbav2"], "agent.critic_width: 32 -> "),
    (["--alpha", "0.25"], "agent.alpha: 0.5 -> 0.25"),
    (["--seed", "3"], "seed: 0 -> 3"),
    (["--num-envs", "2"], "num_envs: 1 -> 2"),
    (["--config", "OTHER"], "agent.batch_size: 16 -> 32"),
])
def test_a_resume_asked_for_other_settings_names_them_and_changes_nothing(run, tmp_path, options, named):
    if "OTHER" in options:
        other = tmp_path / "other.yaml"
        other.write_text("agent: {batch_size: 32}\n")
        options = [str(other) if o == "OTHER" else o for o in options]
    before = snapshot(run)
    result = invoke("train", CHEETAH, "--resume", "--steps", 300, "--out", run, *options)
    assert result.exit_code == 2, result.output
    assert named in " ".join(result.output.split())
    assert snapshot(run) == before  # config.json included: a failed resume rewrites nothing


def test_a_resume_with_an_edited_spec_names_both_hashes(run, tmp_path):
    edited = tmp_path / "cheetah_run.rew"
    edited.write_text(Path(CHEETAH).read_text().replace("bounds=(10, inf)", "bounds=(9, inf)"))
    assert edited.read_text() != Path(CHEETAH).read_text()
    before = snapshot(run)
    result = invoke("train", edited, "--resume", "--steps", 300, "--out", run)
    assert result.exit_code == 2 and "is not the spec" in result.output
    stored = json.loads((run / "run.json").read_text())["spec_hash"][:12]
    assert stored in result.output
    assert snapshot(run) == before


def test_a_resume_may_change_its_length_and_what_it_logs(run):
    result = invoke("train", CHEETAH, "--resume", "--steps", 300, "--eval-every", 150, "--checkpoint-every", 150,
                    "--family", "prc", "--preset", "cpu-small", "--config", run / "config.json", "--out", run)
    assert result.exit_code == 0, result.output
    cfg = json.loads((run / "config.json").read_text())
    assert (cfg["steps"], cfg["eval_every"], cfg["checkpoint_every"]) == (300, 150, 150)
    assert [r["step"] for r in rcrl_backend.Run(run).metrics("eval")] == [200, 300]


# -- a damaged checkpoint is not a dead end -------------------------------------------------------

def _garble(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).bytes(max(path.stat().st_size, 64)))


DAMAGE = {
    "random bytes in agent.npz": lambda c: _garble(c / "agent.npz"),
    "half of agent.npz": lambda c: (c / "agent.npz").write_bytes((c / "agent.npz").read_bytes()[:1000]),
    "an empty agent.npz": lambda c: (c / "agent.npz").write_bytes(b""),
    "an empty state.npz": lambda c: (c / "state.npz").write_bytes(b""),
    "meta.json garbage": lambda c: (c / "meta.json").write_text("garbage{"),
    "meta.json {}": lambda c: (c / "meta.json").write_text("{}"),
    "no meta.json": lambda c: (c / "meta.json").unlink(),
    "a manifest that is not one": lambda c: (c / "manifest.json").write_text("[1, 2]"),
    "no manifest": lambda c: (c / "manifest.json").unlink(),
}


def _foreign_checkpoint(c: Path, keep_manifest: bool) -> None:
    """Another agent's checkpoint copied over this one (a BRC run's, say): arrays that fit nothing."""
    shutil.rmtree(c)
    made = checkpoint.save(c.parent, int(c.name.removeprefix("step_")), {"bronet": np.zeros(3)}, {}, {
        "env_steps": 200, "agent_steps": 100, "updates": 1, "episodes": 1, "last_eval": 0.0, "rng": {}},
        owner={"run_id": "another-run"})
    if not keep_manifest:
        (made / "manifest.json").unlink()


DAMAGE["another run's checkpoint"] = lambda c: _foreign_checkpoint(c, keep_manifest=True)
DAMAGE["another agent's arrays, no manifest"] = lambda c: _foreign_checkpoint(c, keep_manifest=False)


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_eval_falls_back_from_a_damaged_newest_checkpoint_with_a_warning(run, damage):
    DAMAGE[damage](run / "checkpoints" / "step_000000000200")
    result = invoke("eval", run, "--episodes", 1, "--members", 2)
    assert result.exit_code == 0, result.output
    assert "warning: skipped a damaged checkpoint" in result.output and "step_000000000200" in result.output
    assert "using step_000000000100 (env step 100)" in " ".join(result.output.split())
    doc = json.loads((run / "eval" / "sweep-prc.json").read_text())
    assert doc["checkpoint"] == "step_000000000100" and doc["env_steps"] == 100


@pytest.mark.parametrize("damage", ["random bytes in agent.npz", "an empty state.npz", "meta.json {}"])
def test_resume_falls_back_to_the_newest_intact_checkpoint_and_continues(run, damage):
    DAMAGE[damage](run / "checkpoints" / "step_000000000200")
    result = invoke("train", CHEETAH, "--resume", "--steps", 300, "--out", run)
    assert result.exit_code == 0, result.output
    assert "skipped a damaged checkpoint" in result.output
    assert steps_of(run)[-1] == "step_000000000300"
    assert checkpoint.verify(run / "checkpoints" / "step_000000000200") is not None  # rewritten whole
    assert [r["step"] for r in rcrl_backend.Run(run).metrics("eval")] == [200, 300]  # the redone steps once


def test_with_no_intact_checkpoint_every_reader_is_a_usage_error_naming_the_damage(run, tmp_path):
    for step in steps_of(run):
        (run / "checkpoints" / step / "agent.npz").write_bytes(b"")
    config = (run / "config.json").read_bytes()
    for args in (["eval", run, "--episodes", 1], ["train", CHEETAH, "--resume", "--steps", 300, "--out", run],
                 ["finetune", run, "--reward", "run_at(v=3)", "--steps", 100, "--out", tmp_path / "ft"]):
        result = invoke(*args)
        assert result.exit_code == 2, result.output
        assert "no intact checkpoint" in result.output and "agent.npz has 0 bytes" in result.output
    assert (run / "config.json").read_bytes() == config and not (tmp_path / "ft").exists()


@pytest.mark.parametrize("file, content", [("config.json", "garbage{"), ("config.json", "{}"),
                                           ("run.json", "[1, 2, 3]"), ("spec.rew", b"\xff\xfe\x00")])
def test_a_damaged_run_file_is_a_usage_error_naming_it(run, tmp_path, file, content):
    (run / file).write_bytes(content if isinstance(content, bytes) else content.encode())
    for args in (["eval", run, "--episodes", 1], ["train", CHEETAH, "--resume", "--out", run],
                 ["report", run, "-o", tmp_path / "report"]):
        result = invoke(*args)
        assert result.exit_code == 2 and file in result.output, (args, result.output)


def test_seeds_resume_together_from_the_newest_step_intact_in_every_seed(tmp_path, config_file):
    out = tmp_path / "group"
    result = invoke("train", CHEETAH, "--preset", "cpu-small", "--config", config_file, "--steps", 200,
                    "--seeds", "0,1", "--out", out)
    assert result.exit_code == 0, result.output
    DAMAGE["random bytes in agent.npz"](out / "s1" / "checkpoints" / "step_000000000200")
    result = invoke("train", CHEETAH, "--seeds", "0,1", "--resume", "--steps", 300, "--out", out)
    assert result.exit_code == 0, result.output
    assert "skipped" in result.output or "previous shared checkpoint" in result.output
    for seed in ("s0", "s1"):
        assert [r["step"] for r in rcrl_backend.Run(out / seed).metrics("eval")] == [200, 300]


def test_a_sweep_trial_whose_run_has_no_intact_checkpoint_fails_untouched(run, tmp_path):
    import yaml

    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(yaml.safe_dump({"out": str(tmp_path / "out"), "steps": 300, "specs": [CHEETAH], "seeds": [0]}))
    trial = tmp_path / "out" / "cheetah_run-default-baseline-s0"
    shutil.copytree(run, trial)
    for step in steps_of(trial):
        (trial / "checkpoints" / step / "meta.json").write_text("{}")
    before = snapshot(trial)
    result = invoke("sweep", sweep, "--dry-run")
    assert result.exit_code == 1 and "fail: no intact checkpoint" in result.output, result.output
    assert snapshot(trial) == before


def test_malformed_metrics_lines_are_skipped_and_counted(run, tmp_path):
    with open(run / "metrics.jsonl", "ab") as f:
        f.write(b"[1, 2, 3]\n" + np.random.default_rng(1).bytes(300).replace(b"\n", b"") + b"\n")
        f.write(json.dumps({"kind": "eval", "step": 150, "return": "abc"}).encode() + b"\n")
    assert [r["step"] for r in rcrl_backend.Run(run).metrics("eval")] == [200, 150]
    result = invoke("report", run, "-o", tmp_path / "report")
    assert result.exit_code == 0, result.output
    assert "3 malformed line(s) or eval record(s) skipped" in result.output
    doc = json.loads((tmp_path / "report" / "report.json").read_text())
    assert doc["runs"][0]["evals"] == 1
    result = invoke("train", CHEETAH, "--resume", "--steps", 300, "--out", run)  # the writer reads them too
    assert result.exit_code == 0, result.output


def test_report_counts_a_run_once_however_it_is_named(run, tmp_path):
    twin = tmp_path / "copy"
    shutil.copytree(run, twin)
    result = invoke("report", run, run.resolve(), run.parent / ".." / run.parent.name / "run", twin,
                    "-o", tmp_path / "report")
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "report" / "report.json").read_text())
    assert len(doc["runs"]) == 1 and len(doc["notes"]) == 3
    assert "a copy of the same run" in " ".join(result.output.split())


# -- bad values and resources: a usage error before anything is written -----------------------------

@pytest.mark.parametrize("args", [["--seed", "-1"], ["--seed", str(2**64 + 1)], ["--seeds", "0-99999999999"],
                                  ["--seeds", "4294967295-4294967296"], ["--num-envs", "100000000"],
                                  ["--tasks", "prc", "--agent", "brc"]])
def test_a_bad_or_huge_setting_is_a_usage_error_and_writes_nothing(tmp_path, args):
    out = tmp_path / "new"
    result = invoke("train", CHEETAH, "--steps", 100, "--out", out, *args)
    assert result.exit_code == 2, result.output
    assert not out.exists()


def test_a_replay_larger_than_the_machine_is_a_usage_error(tmp_path):
    big = tmp_path / "big.json"
    big.write_text(json.dumps({"buffer_capacity": 10**12}))
    result = invoke("train", CHEETAH, "--config", big, "--steps", 100, "--out", tmp_path / "new")
    assert result.exit_code == 2 and "GiB" in result.output and not (tmp_path / "new").exists()


def test_an_eval_sweep_too_large_to_hold_is_a_usage_error(source):
    result = invoke("eval", source, "--family", "target_speed", "--episodes", 10**9, "--out", source.parent / "x")
    assert result.exit_code == 2 and "at most 4096" in result.output


def test_the_largest_seed_trains(tmp_path, config_file):
    result = invoke("train", CHEETAH, "--preset", "cpu-small", "--config", config_file, "--steps", 100,
                    "--seed", 2**32 - 1, "--out", tmp_path / "r")
    assert result.exit_code == 0, result.output


# -- files that are not what they seem ------------------------------------------------------------

@pytest.fixture
def fifo(tmp_path) -> Path:
    path = tmp_path / "spec.rew"
    os.mkfifo(path)
    return path


@pytest.mark.timeout(60)
@pytest.mark.parametrize("command", ["check", "validate", "train"])
def test_a_fifo_or_a_device_as_the_spec_is_an_error_not_a_hang(fifo, command):
    for spec in (fifo, "/dev/zero"):
        result = invoke(command, spec) if command != "train" else invoke("train", spec, "--out", fifo.parent / "o")
        assert result.exit_code == 2 and "not a regular file" in result.output, result.output


@pytest.mark.timeout(60)
def test_a_fifo_as_the_config_is_an_error_not_a_hang(fifo, tmp_path):
    config = fifo.with_suffix(".yaml")
    os.mkfifo(config)
    result = invoke("train", CHEETAH, "--config", config, "--out", tmp_path / "o")
    assert result.exit_code == 2 and "not a regular file" in result.output


@pytest.mark.timeout(60)
@pytest.mark.parametrize("content, message", [
    (bytes(range(256)) * 8, "not a text file"),
    ("a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
        for p, c in zip("abcdefgh", "bcdefghi")), "expands to more than"),
])
def test_a_binary_or_exploding_sweep_file_is_a_usage_error(tmp_path, content, message):
    path = tmp_path / "sweep.yaml"
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    result = invoke("sweep", path, "--dry-run")
    assert result.exit_code == 2 and message in result.output, result.output


def test_a_huge_one_line_spec_gets_its_diagnostic_with_the_line_cut_around_the_caret(tmp_path):
    path = tmp_path / "big.rew"
    path.write_text('env dmc("cheetah", "run")\nsignal speed = physics.speed()\n' + "x" * 5_000_000 + " ?\n")
    result = invoke("check", path)
    assert result.exit_code == 1 and "E00" in result.output
    assert len(result.output) < 2000 and "..." in result.output


# -- the environment ------------------------------------------------------------------------------

def test_an_unknown_gl_backend_is_one_line_for_what_may_render_and_no_matter_for_check(tmp_path):
    env = {"MUJOCO_GL": "nonsense"}
    assert cli("check", CHEETAH, env=env).returncode == 0
    for args in (["validate", CHEETAH, "--steps", 10],
                 ["train", CHEETAH, "--agent", "drqv2", "--obs", "pixels", "--out", tmp_path / "p"]):
        done = cli(*args, env=env)
        assert done.returncode == 2 and done.stderr.count("\n") == 1 and "MUJOCO_GL='nonsense'" in done.stderr


def test_a_jax_platform_that_is_not_there_is_one_line(tmp_path):
    done = cli("train", CHEETAH, "--steps", 100, "--out", tmp_path / "g", env={"JAX_PLATFORMS": "gpu"})
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "JAX_PLATFORMS='gpu'" in done.stderr
    assert not (tmp_path / "g").exists()


# -- sweeps: the dry run is the run's own check ------------------------------------------------------

def _sweep(tmp_path: Path, **fields) -> Path:
    import yaml

    doc = {"out": str(tmp_path / "out"), "steps": 100, "specs": [CHEETAH], "seeds": [0],
           "variants": {"a": {"preset": "cpu-small"}}, **fields}
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize("fields, message", [
    ({"families": ["no_such_family"]}, "the spec has no family 'no_such_family'"),
    ({"variants": {"a": {"agent": "nope"}}}, "nope"),
    ({"overrides": {"no_such_field": [1]}}, "no_such_field"),
])
def test_the_dry_run_fails_each_trial_the_run_would_fail(tmp_path, fields, message):
    result = invoke("sweep", _sweep(tmp_path, **fields), "--dry-run")
    assert result.exit_code == 1, result.output
    assert "would fail" in result.output and message in " ".join(result.output.split())
    assert not (tmp_path / "out").exists()


def test_a_sweep_whose_out_is_a_file_is_a_bad_sweep_file(tmp_path):
    (tmp_path / "out").write_text("mine")
    result = invoke("sweep", _sweep(tmp_path), "--dry-run")
    assert result.exit_code == 2 and "exists and is not a directory" in result.output


@pytest.mark.timeout(120)
def test_a_dry_run_of_200000_trials_prints_the_count_first_and_lists_a_few(tmp_path):
    grid = {f: list(range(16, 16 + 10 * 16, 16)) for f in ("critic_width", "actor_width", "batch_size")}
    grid["warmup_steps"] = list(range(100, 1100, 100))
    result = invoke("sweep", _sweep(tmp_path, overrides=grid, seeds=list(range(10)), families=[None, "prc"]),
                    "--dry-run")
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].startswith("200000 trials") and result.output.count("cheetah_run-a-") <= 60
    assert "start 200000" in result.output


def test_a_damaged_compile_artifact_is_a_usage_error(tmp_path):
    assert invoke("compile", CHEETAH, "-o", tmp_path / "art").exit_code == 0
    (tmp_path / "art" / "cheetah_run.ir.json").write_text("garbage{")
    result = invoke("train", tmp_path / "art", "--steps", 100, "--out", tmp_path / "run")
    assert result.exit_code == 2 and "not a compile artifact" in result.output
    assert not (tmp_path / "run").exists()


def test_an_eval_sweep_of_a_billion_continuous_members_is_refused_before_any_allocation(tmp_path):
    import rewardlang
    from rcrl_backend import config as config_mod
    from rcrl_backend.run import RunDir, make_setup

    compiled = rewardlang.compile(rewardlang.load("specs/dmc/walker_walk.rew"), seed=0)
    setup = make_setup(compiled, config_mod.build("simbav2", "cpu-small", {"family": "prc"}))
    RunDir(tmp_path / "run").write(setup.cfg, compiled)  # the sweep is sized before anything is read
    result = invoke("eval", tmp_path / "run", "--family", "cont", "--members", 10**9, "--episodes", 1)
    assert result.exit_code == 2 and "1000000000 members" in result.output and "at most 4096" in result.output


def test_a_run_from_before_manifests_is_read_unverified_and_still_falls_back(run):
    info = json.loads((run / "run.json").read_text())
    del info["run_id"]
    (run / "run.json").write_text(json.dumps(info))
    for step in steps_of(run):
        (run / "checkpoints" / step / "manifest.json").unlink()
    meta = run / "checkpoints" / "step_000000000200" / "meta.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "env_steps": "abc"}))
    shutil.copytree(run / "checkpoints" / "step_000000000100", run / "checkpoints" / "step_latest")  # not a step
    result = invoke("eval", run, "--episodes", 1, "--members", 2)
    assert result.exit_code == 0, result.output
    assert "env_steps is not a count" in result.output and "using step_000000000100" in " ".join(result.output.split())
    from rcrl_backend.errors import DamagedCheckpoint

    with pytest.warns(DamagedCheckpoint, match="step_000000000200"):  # from Python: a warning of its own kind
        assert rcrl_backend.Run(run).state["env_steps"] == 100


def test_a_second_writer_of_a_directory_the_first_just_made_is_refused_by_the_lock(tmp_path):
    from rcrl_backend.errors import UsageError
    from rcrl_backend.run import RunDir

    first, second = RunDir(tmp_path / "new"), RunDir(tmp_path / "new")
    with first.writing():
        with pytest.raises(UsageError, match="is being written by process"):
            with second.writing():
                pass
        assert (tmp_path / "new" / ".lock").exists()
    assert not (tmp_path / "new").exists()  # made by the first, left empty: removed


def test_force_recognises_what_evaluation_and_tensorboard_write(tmp_path):
    """A nominal evaluation's file and TensorBoard's hparams run are a run's own: --force clears them."""
    from rcrl_backend.run import RunDir

    run = RunDir(tmp_path / "run")
    (run.path / "eval").mkdir(parents=True)
    (run.path / "tb" / "hparams").mkdir(parents=True)
    for name in ("eval/nominal.json", "eval/sweep-prc.json", "tb/hparams/events.out.tfevents.1.vm",
                 "tb/events.out.tfevents.2.vm"):
        (run.path / name).write_text("x")
    assert run.foreign() == []
    (run.path / "eval" / "notes.txt").write_text("mine")
    assert run.foreign() == ["eval/notes.txt"]
