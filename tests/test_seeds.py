"""Many seeds in one process (`train --seeds`): each seed's run equals a single-seed run of that
seed, whether the seeds' updates run in turn or vmapped in one call; a group resumes, and a
diverging seed stops it with exit 3."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rewardlang.cli import app
from rcrl_backend import api, checkpoint, seeds
from rcrl_backend.cli import configure_jax
from rcrl_backend.errors import Diverged
from rcrl_backend.metrics import read_jsonl

configure_jax()  # as the command line does: the runs here reuse compiled updates

CHEETAH = "specs/dmc/cheetah_run.rew"
TINY = {"agent": {"warmup_steps": 100, "critic_width": 64, "actor_width": 32, "batch_size": 32},
        "eval_every": 400, "eval_episodes": 1, "log_every": 100, "checkpoint_every": 200,
        "buffer_capacity": 5000, "max_episode_steps": 100}
STEPS = 400  # 200 agent steps: 100 of warm-up, then 100 with 2 updates each
# vmapped updates reassociate float32 sums (batched matmuls); over 200 updates the parameters and
# the collected observations move by ~1e-5 (measured: at most 6e-5 on observations of scale 12)
TOL = {"rtol": 1e-3, "atol": 1e-3}


def _train(*args):
    result = CliRunner().invoke(app, ["train", *map(str, args)])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


def _checkpoint(run: Path) -> dict[str, np.ndarray]:
    last = checkpoint.latest(run / "checkpoints")
    with np.load(last / "agent.npz") as agent, np.load(last / "state.npz") as state:
        return {**{f"agent/{k}": agent[k] for k in agent.files}, **{k: state[k] for k in state.files}}


def _counters(run: Path) -> dict:
    meta = json.loads((checkpoint.latest(run / "checkpoints") / "meta.json").read_text())
    return {k: meta[k] for k in ("env_steps", "agent_steps", "updates", "episodes")}


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("seeds")


@pytest.fixture(scope="module")
def singles(tmp):
    """Seeds 0 and 1 trained one at a time, each in its own run."""
    for seed in (0, 1):
        api.train(CHEETAH, family="prc", preset="cpu-small", steps=STEPS, seed=seed, config=TINY,
                  out=tmp / "single" / f"s{seed}", progress=False)
    return tmp / "single"


@pytest.fixture(scope="module")
def group(tmp):
    """Seeds 0 and 1 in one process from the command line (on the CPU: updates in turn)."""
    config = tmp / "tiny.json"
    config.write_text(json.dumps(TINY))
    result = _train(CHEETAH, "--family", "prc", "--preset", "cpu-small", "--config", config,
                    "--steps", STEPS, "--seeds", "0,1", "--out", tmp / "group")
    assert result.exit_code == 0, result.output
    return tmp / "group"


def test_seeds_trained_together_in_turn_equal_single_seed_runs_exactly(group, singles):
    for seed in ("s0", "s1"):
        mine, theirs = _checkpoint(group / seed), _checkpoint(singles / seed)
        assert mine.keys() == theirs.keys()
        for name in mine:
            np.testing.assert_array_equal(mine[name], theirs[name], err_msg=f"{seed}: {name}")
        assert _counters(group / seed) == _counters(singles / seed)
    assert not np.allclose(_checkpoint(group / "s0")["replay/obs"], _checkpoint(group / "s1")["replay/obs"])


def test_seeds_vmapped_in_one_update_equal_single_seed_runs_up_to_reassociation(tmp, singles):
    """Each seed's finite family (prc, size 1024) is drawn from its seed: a constant that differs
    between the seeds' updates, batched over seeds in the vmapped one."""
    cfg = api._config(None, "cpu-small", TINY, {"family": "prc", "steps": STEPS})
    seeds.train(Path(CHEETAH), cfg, [0, 1], tmp / "vmapped", progress=False, vectorize=True)
    for seed in ("s0", "s1"):
        mine, theirs = _checkpoint(tmp / "vmapped" / seed), _checkpoint(singles / seed)
        for name in mine:
            if mine[name].dtype.kind == "f":
                np.testing.assert_allclose(mine[name], theirs[name], **TOL, err_msg=f"{seed}: {name}")
            else:  # replay positions, episode counters, env RNG and step counts
                np.testing.assert_array_equal(mine[name], theirs[name], err_msg=f"{seed}: {name}")
        assert _counters(tmp / "vmapped" / seed) == _counters(singles / seed)


def test_each_seed_is_a_run_directory_that_eval_reads(group):
    result = CliRunner().invoke(app, ["eval", str(group / "s1"), "--episodes", "1", "--members", "2"])
    assert result.exit_code == 0, result.output
    assert json.loads((group / "s1" / "config.json").read_text())["seed"] == 1
    assert [r for r in read_jsonl(group / "s1" / "metrics.jsonl") if r["kind"] == "eval"]


def test_a_group_whose_seeds_stopped_a_checkpoint_apart_resumes_from_their_common_step(group, tmp):
    """As a kill between two seeds' saves leaves them: s1 lacks its newest checkpoint. The group
    continues from s1's, s0 redoes those steps, and both end as the uninterrupted run did."""
    copy = tmp / "resumed"
    shutil.copytree(group, copy)
    newest = checkpoint.latest(copy / "s1" / "checkpoints")
    shutil.rmtree(newest)
    (copy / "s1" / "checkpoints" / "latest").write_text(checkpoint.latest(copy / "s1" / "checkpoints").name)
    result = _train(CHEETAH, "--seeds", "0,1", "--out", copy, "--resume")
    assert result.exit_code == 0, result.output
    for seed in ("s0", "s1"):
        mine, theirs = _checkpoint(copy / seed), _checkpoint(group / seed)
        for name in mine:
            np.testing.assert_array_equal(mine[name], theirs[name], err_msg=f"{seed}: {name}")


def test_bad_seed_lists_are_usage_errors(tmp):
    for args in (["--seeds", "1,1"], ["--seeds", "0,x"], ["--seeds", "0,1", "--seed", "2"]):
        result = _train(CHEETAH, *args, "--steps", 10, "--out", tmp / "bad")
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output
    assert not (tmp / "bad").exists()


def test_a_diverging_seed_stops_the_group_and_no_later_checkpoint_is_written(tmp):
    """An absurd learning rate overflows within a few vmapped updates; its metrics reach the host
    only at the next log point, where the divergence is reported with the seed."""
    cfg = api._config(None, "cpu-small", {**TINY, "checkpoint_every": 100, "agent": {
        **TINY["agent"], "lr_init": 1e12, "lr_end": 1e12}}, {"steps": 2000})
    with pytest.raises(Diverged) as err:
        seeds.train(Path(CHEETAH), cfg, [0, 1], tmp / "diverged", progress=False, vectorize=True)
    assert "diverged" in str(err.value) and "seed 0" in str(err.value)
    for seed in ("s0", "s1"):
        kept = sorted(p.name for p in (tmp / "diverged" / seed / "checkpoints").glob("step_*"))
        assert kept == ["step_000000000100"]


def test_a_stopped_group_saves_every_seed_before_it_raises_interrupted(tmp):
    import threading

    from rcrl_backend.errors import Interrupted

    stop = threading.Event()
    stop.set()
    with pytest.raises(Interrupted, match="--resume"):
        api.train(CHEETAH, preset="cpu-small", config=TINY, steps=STEPS, seeds=[0, 1], out=tmp / "stopped",
                  progress=False, stop=stop)
    for seed in ("s0", "s1"):
        assert _counters(tmp / "stopped" / seed)["env_steps"] == 0


def test_training_seeds_from_python_returns_a_group_with_a_runs_interface(tmp):
    group = api.train(CHEETAH, preset="cpu-small", config=TINY, steps=200, seeds=[0, 1], out=tmp / "api-group",
                      progress=False)
    assert isinstance(group, api.RunGroup) and [r.path.name for r in group] == ["s0", "s1"] and len(group) == 2
    assert [s["env_steps"] for s in group.state] == [200, 200]
    assert [c.seed for c in group.config] == [0, 1]
    group.resume(300, progress=False)
    assert [s["env_steps"] for s in group.state] == [300, 300]
    assert [len(m) for m in group.metrics("eval")] == [2, 2]
    single = api.train(CHEETAH, preset="cpu-small", config=TINY, steps=100, out=tmp / "one", progress=False)
    assert list(single) == [single] and len(single) == 1
