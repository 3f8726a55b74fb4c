"""Multi-task collection from one spec, ARC relabelling against the envs' own rewards, merged rows."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rcrl_backend
import rewardlang
from rcrl_backend import config, tasks
from rcrl_backend.api import _task_row
from rcrl_backend.agents import brc
from rcrl_backend.envs import VecEnv
from rcrl_backend.errors import UsageError
from rcrl_backend.loop import Trainer
from rcrl_backend.metrics import MetricsWriter
from rcrl_backend.relabel import relabeller
from rcrl_backend.replay import row_mask
from rcrl_backend.run import RunDir, make_setup
from rewardlang.bindings import bind

ROOT = Path(__file__).parent.parent
WALKER = ROOT / "specs" / "dmc" / "walker_walk.rew"
TINY = {"critic_width": 32, "actor_width": 16, "nominal_batch": 16, "conditioned_batch": 16, "embed_dim": 4}
TASK_OF_ROW = {1: "stand", 2: "walk", 3: "run"}  # the `tasks` set's rows and dm_control's walker tasks


@pytest.fixture(scope="module")
def compiled():
    return rewardlang.compile(rewardlang.load(WALKER), seed=0)


def walker_env(compiled, task: str, n: int, repeat: int) -> VecEnv:
    """dm_control's walker-`task` (its own reward), storing the walker spec's values."""
    source = compiled.spec.source.replace('dmc("walker", "walk")', f'dmc("walker", "{task}")')
    return VecEnv(bind(rewardlang.loads(source).env), compiled, n, 0, repeat)


@pytest.fixture(scope="module")
def same_transitions(compiled):
    """The same random transitions stepped in walker-stand, -walk and -run: the walk env's stored
    values and every task's own env reward, (N,) per task."""
    envs = {row: walker_env(compiled, task, 4, 2) for row, task in TASK_OF_ROW.items()}
    rng = np.random.default_rng(1)
    for env in envs.values():
        env.reset(np.arange(4))
    stored, mask, reward = [], [], {row: [] for row in envs}
    for _ in range(40):
        action = rng.uniform(-1, 1, (4, 6))
        steps = {row: env.step(action) for row, env in envs.items()}
        np.testing.assert_array_equal(steps[1].next_obs, steps[3].next_obs)  # one trajectory
        stored.append(steps[2].stored)
        mask.append(row_mask(steps[2].n_valid, 2))
        for row, step in steps.items():
            reward[row].append(step.reward)
    return (jnp.asarray(np.concatenate(stored)), jnp.asarray(np.concatenate(mask)),
            {row: np.concatenate(r) for row, r in reward.items()})


def arc_relabel(compiled, family, cfg):
    """ARC's `relabel(key, stored, mask, own, rep) -> (reward, row, is_own)`."""
    relabel = relabeller(compiled, family, cfg.layout, cfg.discount, arc=True)

    def run(key, stored, mask, own, rep):
        n = stored.shape[0]
        out = relabel(key, {"stored": stored, "mask": mask, "task": own, "member_rep": rep, "obs": jnp.zeros((n, 1)),
                            "action": jnp.zeros((n, 1)), "next_obs": jnp.zeros((n, 1)), "terminated": jnp.zeros(n)})
        return out["reward"], out["cond"], out["is_nominal"]

    return run


def arc_cfg(nominal: int, conditioned: int):
    return brc.BRCConfig(nominal_batch=nominal, conditioned_batch=conditioned).resolve(
        episodic=False, action_repeat=2, max_episode_steps=1000, agent_steps=1)


def test_relabelled_reward_of_a_task_equals_its_env_reward_on_the_same_transition(compiled, same_transitions):
    stored, mask, env_reward = same_transitions
    family = compiled.family("tasks")
    n = stored.shape[0]
    own_part = jax.jit(arc_relabel(compiled, family, arc_cfg(n, 0)))
    for row in TASK_OF_ROW:
        reward, got_row, is_own = own_part(jax.random.key(0), stored, mask, jnp.full((n,), row, jnp.int32),
                                           jnp.asarray(tasks.identity(4)))
        assert np.all(np.asarray(is_own)) and np.all(np.asarray(got_row) == row)
        np.testing.assert_allclose(np.asarray(reward), env_reward[row], atol=1e-5)


def test_arc_draws_the_other_tasks_and_their_rewards_are_exact(compiled, same_transitions):
    stored, mask, env_reward = same_transitions
    n = stored.shape[0]
    relabel = jax.jit(arc_relabel(compiled, compiled.family("tasks"), arc_cfg(0, n)))
    own = jnp.asarray(np.arange(n) % 3 + 1, jnp.int32)
    reward, row, is_own = relabel(jax.random.key(3), stored, mask, own, jnp.asarray(tasks.identity(4)))
    row = np.asarray(row)
    assert not np.any(np.asarray(is_own)) and np.all(row != np.asarray(own)) and np.all(row >= 1)
    assert set(row) == {1, 2, 3}
    expected = np.choose(row - 1, [env_reward[1], env_reward[2], env_reward[3]])
    np.testing.assert_allclose(np.asarray(reward), expected, atol=1e-5)


def test_identical_rewards_are_merged_into_the_row_an_env_acts_under():
    rewards = np.array([[1.0, 2.0], [0.0, 2.0], [1.0, 2.0], [3.0, 2.0]])
    assert list(tasks.merge_identical(rewards, acting_rows=[0])) == [0, 1, 0, 3]
    assert list(tasks.merge_identical(rewards, acting_rows=[1, 2, 3])) == [2, 1, 2, 3]
    assert tasks.merged_pairs(np.array([2, 1, 2, 3]), ["nominal", "a", "b", "c"]) == ["nominal = b"]


def test_merged_rows_are_never_drawn_as_alternatives(compiled, same_transitions):
    stored, mask, _ = same_transitions
    n = stored.shape[0]
    relabel = jax.jit(arc_relabel(compiled, compiled.family("tasks"), arc_cfg(0, n)))
    rep = jnp.asarray([0, 1, 0, 3], jnp.int32)  # the nominal walk and the set's walk merged
    _, row, _ = relabel(jax.random.key(0), stored, mask, jnp.zeros((n,), jnp.int32), rep)
    assert set(np.asarray(row)) == {1, 3}


def trainer(tmp_path, **over):
    cfg = config.build("brc", "brc-cpu", config.merge(
        {"agent": {**TINY, "warmup_steps": 30}, "tasks": "tasks", "steps": 300}, over))
    setup = make_setup(rewardlang.compile(rewardlang.load(WALKER), seed=0), cfg)
    return Trainer(setup, RunDir(tmp_path))


def test_each_env_acts_under_its_own_task_and_batches_are_task_balanced(tmp_path):
    t = trainer(tmp_path)
    assert t.cfg.num_envs == 3 and list(t.act_cond) == [1, 2, 3]
    writer = MetricsWriter(tmp_path, tensorboard=False)
    for _ in range(12):
        t.collect(writer)
    writer.close()
    assert [b.size for b in t.replay.buffers] == [12, 12, 12]
    for i, buffer in enumerate(t.replay.buffers):  # env i's transitions went to task i's buffer
        np.testing.assert_array_equal(buffer.data["next_obs"][11], t.obs[i])
    batch = t.replay.sample(np.random.default_rng(0), 32)
    assert np.bincount(batch["task"], minlength=4).tolist() == [0, 11, 11, 10]
    assert np.bincount(batch["task"][:16], minlength=4).tolist() == [0, 6, 5, 5]  # the nominal part too
    state = t.agent
    obs = jnp.asarray(t.obs_norm(t.obs))
    own = np.asarray(t.backbone.act(state, obs, t.act_cond, jax.random.key(0), True))
    for i, row in enumerate([1, 2, 3]):
        alone = np.asarray(t.backbone.act(state, obs[i:i + 1], np.array([row]), jax.random.key(0), True))
        np.testing.assert_allclose(own[i], alone[0], atol=1e-6)
    other = np.asarray(t.backbone.act(state, obs, np.zeros(3, np.int32), jax.random.key(0), True))
    assert not np.allclose(own, other)


def test_tasks_needs_a_finite_family_of_the_spec_and_a_multitask_agent(tmp_path):
    with pytest.raises(UsageError, match="no family 'nope'"):
        trainer(tmp_path, tasks="nope")
    with pytest.raises(UsageError, match="--family tasks"):
        trainer(tmp_path, family="prc")
    with pytest.raises(UsageError, match="multi-task agent \\(brc\\)"):
        rcrl_backend.train(WALKER, agent="simbav2", tasks="tasks", steps=10, out=tmp_path / "s",
                           progress=False)


def test_multitask_arc_run_reports_merged_rows_evaluates_every_task_and_resumes(tmp_path):
    out = tmp_path / "run"
    cfg = tmp_path / "over.json"
    cfg.write_text(json.dumps({"agent": {**TINY, "warmup_steps": 60}, "max_episode_steps": 50,
                               "checkpoint_every": 90}))
    cli = [str(Path(sys.executable).parent / "rewardlang"), "train", str(WALKER), "--agent", "brc",
           "--preset", "brc-cpu", "--tasks", "tasks", "--family", "tasks", "--eval-episodes", "1", "--eval-every", "90",
           "--config", str(cfg), "--out", str(out)]
    done = subprocess.run(cli + ["--steps", "90"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    run = rcrl_backend.Run(out)
    (arc,) = run.metrics("arc")
    assert arc["merged"] == "nominal = walk" and arc["distinct_rows"] == "stand_only walk run"
    (ev,) = run.metrics("eval")
    assert {"return/stand_only", "return/walk", "return/run"} <= set(ev)
    per_task = [ev[f"return/{t}"] for t in ("stand_only", "walk", "run")]
    np.testing.assert_allclose(ev["return"], np.mean(per_task))
    assert run.metrics("train")[-1]["nominal_fraction"] == 0.5
    done = subprocess.run(cli + ["--steps", "180", "--resume"], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert run.state["env_steps"] == 180 and len(run.metrics("arc")) == 1


def test_single_task_arc_relabels_with_the_other_members_and_merges_the_nominal(tmp_path):
    over = {"agent": {**TINY, "warmup_steps": 40}, "max_episode_steps": 50, "eval_episodes": 1}
    run = rcrl_backend.train(WALKER, agent="brc", preset="brc-cpu", family="tasks", steps=60,
                             out=tmp_path / "run", config=over, progress=False)
    (arc,) = run.metrics("arc")
    assert arc["merged"] == "walk = nominal" and arc["distinct_rows"] == "nominal stand_only run"
    assert run.config.num_envs == 1 and run.metrics("train")[-1]["nominal_fraction"] == 0.5
    # finetuned onto a member, the env acts under that member's row, so its row is the one updates train
    ft = run.finetune("run", steps=60, out=tmp_path / "ft", progress=False)
    (arc,) = ft.metrics("arc")
    assert ft.dir.target_cond() == 3 and arc["merged"] == "nominal = run"


def test_finetune_of_a_multitask_run_trains_one_task_under_its_row_and_judges_it_by_its_reward(tmp_path):
    """40 env steps of finetuning stay inside the warm-up (no update yet), so its checkpoint shows
    what was carried over; the one env acts under the target's task row."""
    over = {"agent": {**TINY, "warmup_steps": 60}, "max_episode_steps": 50, "eval_episodes": 1}
    source = rcrl_backend.train(WALKER, agent="brc", preset="brc-cpu", tasks="tasks", steps=90,
                                out=tmp_path / "mt", config=over, progress=False)
    ft = source.finetune("run", steps=40, out=tmp_path / "ft", progress=False)
    assert ft.config.num_envs == 1 and ft.dir.target_cond() == 3
    setup = ft.dir.setup()
    assert list(setup.env_tasks) == [3] and list(setup.acting_conds(1)) == [3]
    src, got = (_checkpoint(run.path) for run in (source, ft))
    assert got["meta"]["updates"] == 0
    for name in [k for k in got["agent"] if k.startswith(("actor/", "critic/", "target_critic/"))]:
        np.testing.assert_array_equal(got["agent"][name], src["agent"][name], err_msg=name)
    opt = [k for k in got["agent"] if k.startswith(("actor_opt/", "critic_opt/"))]
    assert opt and all(not got["agent"][k].any() for k in opt) and any(src["agent"][k].any() for k in opt)
    added = got["meta"]["agent_steps"]  # one observation of one env per agent step
    assert got["state"]["obs_norm/count"] == src["state"]["obs_norm/count"] + added
    (ev,) = [r for r in ft.metrics("eval") if r["step"] == 40]
    assert "return/run" in ev and "return/walk" not in ev and ev["return"] == ev["return/run"]
    compiled = ft.dir.compiled()
    np.testing.assert_array_equal(compiled.nominal_psi, compiled.family("tasks").members[3])
    ft.resume(steps=100, progress=False)  # past the warm-up: updates on the one task
    assert ft.state["updates"] > 0 and ft.metrics("train")[-1]["nominal_fraction"] == 1.0
    with pytest.raises(UsageError, match="not one of the run's tasks \\(stand_only, walk, run\\)"):
        _task_row(compiled.family("tasks"), compiled.family("prc").members[1], "walk'")


def _checkpoint(run: Path) -> dict:
    last = run / "checkpoints" / (run / "checkpoints" / "latest").read_text()
    out = {"meta": json.loads((last / "meta.json").read_text())}
    for name in ("agent", "state"):
        with np.load(last / f"{name}.npz") as f:
            out[name] = {k: f[k] for k in f.files}
    return out


def test_arc_draws_every_other_distinct_row_equally_often():
    rep = jnp.asarray([2, 1, 2, 3, 1, 5], jnp.int32)  # representatives among rows 1..: 1, 2, 3, 5
    own = np.repeat(np.arange(6, dtype=np.int32), 6000)
    alt = np.asarray(jax.jit(tasks.draw_other)(jax.random.key(0), rep, rep[own]))
    for row in range(6):
        drawn = alt[own == row]
        others = sorted({1, 2, 3, 5} - {int(rep[row])})
        assert sorted(np.unique(drawn)) == others
        np.testing.assert_allclose(np.bincount(drawn, minlength=6)[others] / len(drawn), 1 / 3, atol=0.03)
    alone = tasks.draw_other(jax.random.key(1), jnp.asarray([0, 1], jnp.int32), jnp.asarray([1, 0], jnp.int32))
    assert np.asarray(alone).tolist() == [1, 1]  # no other row: the own one; from the nominal: the one task
