"""SAC, the fourth backbone, written as one package behind the protocol: it trains with and without
a family from the command line and from Python, resumes bit for bit, finetunes, and its update
fits the TD target CleanRL's does."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

import rcrl_backend
from rcrl_backend import rcrl
from rcrl_backend.agents import sac
from rcrl_backend.cli import configure_jax
from rewardlang.cli import app

configure_jax()

CHEETAH = "specs/dmc/cheetah_run.rew"
TINY = {"warmup_steps": 100, "hidden": 32, "batch_size": 32, "embed_dim": 8, "eval_every": 200,
        "eval_episodes": 1, "log_every": 100, "checkpoint_every": 100, "buffer_capacity": 5000,
        "max_episode_steps": 100}


def _cli(*args):
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


@pytest.mark.parametrize("family", [None, "prc"])
def test_sac_trains_from_the_command_line_with_and_without_a_family(tmp_path, family):
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({"agent": {k: v for k, v in TINY.items() if k in ("warmup_steps", "hidden",
                                                                                  "batch_size", "embed_dim")},
                                  **{k: v for k, v in TINY.items() if k not in ("warmup_steps", "hidden",
                                                                                "batch_size", "embed_dim")}}))
    args = ["train", CHEETAH, "--agent", "sac", "--preset", "sac-cpu", "--config", config, "--steps", 300,
            "--out", tmp_path / "run"] + (["--family", family] if family else [])
    result = _cli(*args)
    assert result.exit_code == 0, result.output
    run = rcrl_backend.Run(tmp_path / "run")
    train = run.metrics("train")
    assert train and all(np.isfinite(r["critic_loss"]) for r in train if "critic_loss" in r)
    assert run.config.agent.name == "sac" and (run.config.family == family)
    fraction = [r["nominal_fraction"] for r in train if "nominal_fraction" in r]
    assert fraction and (max(fraction) == 1.0 if family is None else 0.2 < np.mean(fraction) < 0.8)


def test_sac_from_python_resumes_bit_for_bit_and_finetunes(tmp_path):
    straight = rcrl_backend.train(CHEETAH, agent="sac", preset="sac-cpu", family="prc", steps=300,
                                  out=tmp_path / "straight", progress=False, **TINY)
    half = rcrl_backend.train(CHEETAH, agent="sac", preset="sac-cpu", family="prc", steps=200,
                              out=tmp_path / "half", progress=False, **TINY)
    half.resume(300, progress=False)
    last = lambda run: run.path / "checkpoints" / (run.path / "checkpoints" / "latest").read_text()  # noqa: E731
    for name in ("agent.npz", "state.npz"):
        with np.load(last(straight) / name) as a, np.load(last(half) / name) as b:
            assert sorted(a.files) == sorted(b.files)
            assert not [k for k in a.files if not np.array_equal(a[k], b[k])]
    ft = straight.finetune("run_at(v=3)", steps=100, out=tmp_path / "ft", progress=False)
    assert ft.state["env_steps"] == 100 and json.loads((ft.path / "run.json").read_text())["reward"] == "run_at(v=3)"
    doc = straight.evaluate(episodes=1, members=2, out=tmp_path / "ev")
    assert doc["conditioning"] == "member" and len(doc["members"]) == 2


def test_sac_refuses_tasks_because_its_update_reads_no_task(tmp_path):
    result = _cli("train", "specs/dmc/walker_walk.rew", "--agent", "sac", "--tasks", "tasks", "--out", tmp_path / "r")
    assert result.exit_code == 2 and "needs a multi-task agent (brc)" in result.output


def test_the_critics_converge_to_the_td_target_of_a_terminal_batch():
    """With every transition terminal the target is the reward itself: both critics fit it."""
    cfg = sac.SACConfig(hidden=32, batch_size=64).resolve(episodic=False, action_repeat=1, max_episode_steps=1000,
                                                        agent_steps=1000)
    state = sac.init_agent(jax.random.key(0), 5, 2, rcrl.Conditioning(), cfg)
    keys = jax.random.split(jax.random.key(1), 4)
    obs, next_obs = (jax.random.normal(k, (64, 5)) for k in keys[:2])
    action = jax.random.uniform(keys[2], (64, 2), minval=-1, maxval=1)
    reward = 1.0 + obs[:, 0]  # a reward the critic can read off the observation
    step = jax.jit(sac.sac_step)
    for i in range(400):
        state, metrics = step(state, obs, action, reward, next_obs, jnp.zeros(64), None, jax.random.key(i))  # no bootstrap
    q = sac._q(cfg, state.critic, obs, action, None)
    assert float(jnp.abs(q - reward).mean()) < 0.05 * float(jnp.abs(reward).mean())
    assert np.isfinite(float(metrics["temperature"])) and float(metrics["temperature"]) < cfg.temp_init
