"""`rewardlang sweep`: real Ray (one local instance for the module), real training at a tiny budget:
trials as run directories, a failing trial beside a finishing one, an interrupted sweep resumed,
the dry run, and bad sweep files (exit 2, the field named, no traceback)."""

import json
import shutil
import threading
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from rewardlang.cli import app

ROOT = Path(__file__).resolve().parent.parent
CHEETAH = str(ROOT / "specs/dmc/cheetah_run.rew")
STEPS = 400
TINY = {"agent": {"warmup_steps": 100, "critic_width": 32, "actor_width": 16, "batch_size": 16},
        "eval_every": 200, "eval_episodes": 1, "log_every": 100, "checkpoint_every": 200,
        "buffer_capacity": 2000, "max_episode_steps": 100}


def _sweep_file(tmp: Path, name: str = "sweep.yaml", **fields) -> Path:
    doc = {"out": str(tmp / "out"), "steps": STEPS, "specs": [CHEETAH],
           "variants": {"tiny": {"preset": "cpu-small", "config": TINY}}, "cpus_per_trial": 1, **fields}
    path = tmp / name
    path.write_text(yaml.safe_dump(doc))
    return path


def _sweep(*args):
    result = CliRunner().invoke(app, ["sweep", *map(str, args)])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def _index(root: Path) -> dict:
    return {t["name"]: t for t in json.loads((root / "sweep.json").read_text())["trials"]}


def _rows(output: str) -> dict[str, list[str]]:
    """The rows of a printed table: first cell -> the other cells."""
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in output.splitlines() if line.count("│") >= 3]
    return {c[0]: c[1:] for c in cells}


def _env_steps(run: Path) -> int:
    latest = (run / "checkpoints" / "latest").read_text()
    return json.loads((run / "checkpoints" / latest / "meta.json").read_text())["env_steps"]


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray for the module (its startup costs seconds); `sweep` reuses an initialized Ray."""
    import ray

    ray.init("local", num_cpus=2, num_gpus=0, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def swept(ray_local, tmp_path_factory):
    """cheetah-run baseline and RCRL-PRC; the trials of a spec with an error and of a variant with a
    misspelt config field fail."""
    tmp = tmp_path_factory.mktemp("sweep")
    broken = tmp / "broken.rew"
    broken.write_text(Path(CHEETAH).read_text().replace("nominal ", "nominal missing_"))
    variants = {"tiny": {"preset": "cpu-small", "config": TINY},
                "typo": {"preset": "cpu-small", "config": {"agent": {"critic_widht": 8}}}}
    path = _sweep_file(tmp, specs=[{"spec": CHEETAH, "families": [None, "prc"]}, str(broken)], variants=variants)
    return path, tmp / "out", _sweep(path)


def test_a_sweep_trains_each_trial_into_its_own_run_directory_listed_in_sweep_json(swept):
    _, root, result = swept
    index = _index(root)
    for family in ("baseline", "prc"):
        name = f"cheetah_run-tiny-{family}-s0"
        assert index[name]["status"] == "done" and index[name]["run"] == name
        assert _env_steps(root / name) == STEPS
        assert json.loads((root / name / "config.json").read_text())["family"] == (None if family == "baseline"
                                                                                  else "prc")
        assert _rows(result.output)[name] == ["done", str(STEPS), f"{index[name]['last_eval']:.1f}"]
    assert sorted(p.name for p in root.iterdir() if p.is_dir()) == sorted(index)


def test_a_failing_trial_is_reported_with_its_log_and_the_others_finish(swept):
    _, root, result = swept
    assert result.exit_code == 1, result.output
    index = _index(root)
    failures = {"broken-tiny-baseline-s0": ("unknown reward 'missing_run'", "broken.rew:14:9: error[E"),
                "cheetah_run-typo-prc-s0": ("critic_widht", "error: bad configuration")}
    for name, (error, logged) in failures.items():
        assert index[name]["status"] == "failed" and error in index[name]["error"]
        log = root / name / "trial.log"
        assert logged in log.read_text() and "Traceback" not in log.read_text()
        assert f"failed: {name}" in result.output and str(log) in result.output.replace("\n", "")
    assert {n for n, t in index.items() if t["status"] == "failed"} == {
        "broken-tiny-baseline-s0", "broken-typo-baseline-s0", "cheetah_run-typo-baseline-s0",
        "cheetah_run-typo-prc-s0"}
    assert index["cheetah_run-tiny-prc-s0"]["status"] == "done"


def test_the_dry_run_lists_every_trial_and_what_a_run_would_do(swept):
    path, root, _ = swept
    before = sorted(p.name for p in root.rglob("*"))
    result = _sweep(path, "--dry-run")
    assert result.exit_code == 1, result.output  # the trials the run failed, the dry run fails too
    rows = {name: cells[0].split(":")[0] for name, cells in _rows(result.output).items() if name}
    assert rows == {"cheetah_run-tiny-baseline-s0": "skip", "cheetah_run-tiny-prc-s0": "skip",
                    "cheetah_run-typo-baseline-s0": "fail", "cheetah_run-typo-prc-s0": "fail",
                    "broken-tiny-baseline-s0": "fail", "broken-typo-baseline-s0": "fail"}
    assert "would fail: broken-tiny-baseline-s0:" in result.output and "unknown reward 'missing_run'" in result.output
    assert sorted(p.name for p in root.rglob("*")) == before


def test_an_interrupted_sweep_resumes_its_unfinished_trial_and_skips_the_finished_one(swept, tmp_path):
    """Seed 0 is finished (copied from the sweep above); seed 1 is stopped after its first checkpoint
    as Ctrl-C stops it (Ray cancels the task, the worker saves a checkpoint); the rerun resumes it."""
    from rcrl_backend import cli, sweep

    shutil.copytree(swept[1] / "cheetah_run-tiny-baseline-s0", tmp_path / "out" / "cheetah_run-tiny-baseline-s0")
    finished = tmp_path / "out" / "cheetah_run-tiny-baseline-s0"
    kept = {p: p.stat().st_mtime_ns for p in finished.rglob("*")}
    plan = sweep.load(_sweep_file(tmp_path, seeds=[0, 1]))
    second = tmp_path / "out" / "cheetah_run-tiny-baseline-s1"
    stop = threading.Event()

    def press_ctrl_c_after_the_first_checkpoint():
        while not (second / "checkpoints" / "latest").exists():
            time.sleep(0.05)
        stop.set()

    threading.Thread(target=press_ctrl_c_after_the_first_checkpoint, daemon=True).start()
    first = {r["name"]: r for r in sweep.run(plan, stop=stop, trial_fn=cli._sweep_trial, progress=False)}
    assert first["cheetah_run-tiny-baseline-s0"]["status"] == "skipped"
    assert first["cheetah_run-tiny-baseline-s1"]["status"] == "interrupted"
    interrupted_at = _env_steps(second)
    assert 200 <= interrupted_at < STEPS
    assert "interrupted" in (second / "trial.log").read_text()

    again = {r["name"]: r for r in sweep.run(plan, trial_fn=cli._sweep_trial, progress=False)}
    assert again["cheetah_run-tiny-baseline-s0"]["status"] == "skipped"
    assert again["cheetah_run-tiny-baseline-s1"]["status"] == "resumed"
    assert _env_steps(second) == STEPS
    evals = [json.loads(line) for line in (second / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in evals if r["kind"] == "eval"] == [200, STEPS]
    assert {p: p.stat().st_mtime_ns for p in finished.rglob("*")} == kept


@pytest.mark.parametrize("change, message", [
    ({"seed": [0, 1]}, "seed: Extra inputs are not permitted"),
    ({"specs": [CHEETAH, "specs/dmc/nope.rew"]}, "specs[1].spec: no such file or directory: specs/dmc/nope.rew"),
    ({"steps": 0}, "steps: Input should be greater than 0"),
    ({"variants": {"tiny": {"preset": "cpu-small", "config": {"family": "prc"}}}},
     "variants.tiny.config: 'family' is an axis of the sweep: set it with the sweep's 'families' field"),
    ({"variants": {"a/b": {}}}, "variant name 'a/b'"),
    ({"overrides": {"critic_width": []}}, "overrides: critic_width: give at least one value"),
    ({"overrides": {"preset": ["cpu-small"]}}, "overrides: 'preset' is not a config field"),
    ({"seeds": [0, 0]}, "seeds: values repeat"),
])
def test_a_bad_sweep_file_is_a_usage_error_that_names_the_field(tmp_path, change, message):
    result = _sweep(_sweep_file(tmp_path, **change))
    assert result.exit_code == 2, result.output
    assert message in result.output and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


def test_a_sweep_file_that_is_not_yaml_is_a_usage_error(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("steps: [1, 2\n")
    result = _sweep(path)
    assert result.exit_code == 2 and "not valid YAML" in result.output and "line 2" in result.output


def test_trials_are_the_product_of_the_axes_with_stable_names(tmp_path):
    from rcrl_backend import sweep

    hopper = str(ROOT / "specs/dmc/hopper_stand.rew")
    plan = sweep.load(_sweep_file(tmp_path, specs=[{"spec": CHEETAH, "families": ["target_speed"]}, hopper],
                                  families=[None], seeds=[0, 1], overrides={"critic_width": [32, 64]}))
    names = [t.name for t in plan.trials()]
    assert names == [f"{spec}-tiny-{family}-s{seed}-critic_width={w}"
                     for spec, family in (("cheetah_run", "target_speed"), ("hopper_stand", "baseline"))
                     for w in (32, 64) for seed in (0, 1)]
    trial = plan.trials()[1]
    assert (trial.family, trial.seed, trial.overrides, Path(trial.run)) == (
        "target_speed", 1, {"critic_width": 32}, tmp_path / "out" / names[1])
    assert trial.config == {**TINY} and trial.preset == "cpu-small"


@pytest.mark.parametrize("name", ["simbav2_prc.yaml", "zero_shot.yaml", "tiny.yaml"])
def test_the_shipped_sweep_files_name_families_their_specs_have(name, monkeypatch):
    import rewardlang
    from rcrl_backend import sweep

    monkeypatch.chdir(ROOT)  # their paths are relative to the repository root
    trials = sweep.load(ROOT / "benchmarks" / "sweeps" / name).trials()
    families = {spec: set(rewardlang.load(spec).families) for spec in {t.spec for t in trials}}
    assert trials and all(t.family is None or t.family in families[t.spec] for t in trials)
    assert len({t.seed for t in trials}) == (1 if name == "tiny.yaml" else 3)


def test_a_trial_larger_than_every_ray_node_is_a_usage_error_not_a_wait(ray_local, tmp_path):
    from rcrl_backend import sweep
    from rcrl_backend.errors import UsageError

    with pytest.raises(UsageError, match="3 CPUs per trial, but the largest Ray node has 2"):
        sweep.run(sweep.load(_sweep_file(tmp_path)), cpus_per_trial=3, progress=False)
    with pytest.raises(UsageError, match="1 GPUs per trial, but the largest Ray node has 0"):
        sweep.run(sweep.load(_sweep_file(tmp_path, gpus_per_trial=1)), progress=False)
    assert not list((tmp_path / "out").iterdir())


def test_a_trial_whose_settings_changed_since_its_run_started_fails_and_keeps_its_run(swept, tmp_path):
    _, root, _ = swept
    run = root / "cheetah_run-tiny-baseline-s0"
    kept = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    edited = _sweep_file(tmp_path, out=str(root), variants={"tiny": {"preset": "cpu-small",
                                                                     "config": {**TINY, "eval_episodes": 2}}})
    assert _rows(_sweep(edited, "--dry-run").output)["cheetah_run-tiny-baseline-s0"] == ["fail: settings changed"]
    result = _sweep(edited)
    assert result.exit_code == 1
    assert _rows(result.output)["cheetah_run-tiny-baseline-s0"][0] == "failed"
    assert "(config.eval_episodes: 1 -> 2)" in result.output.replace("\n", "")
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == kept


def test_a_sweep_without_ray_installed_names_the_extra(tmp_path, monkeypatch):
    """Ray is the `sweep` extra: without it a sweep exits 2 saying what to install, and the dry run
    still works."""
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    path = _sweep_file(tmp_path)
    result = _sweep(path)
    assert result.exit_code == 2 and "pip install 'rewardlang[sweep]'" in result.output, result.output
    assert _sweep(path, "--dry-run").exit_code == 0
