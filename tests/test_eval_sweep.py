"""Eval sweeps over continuous families, sweeps under the nominal judged from one set of rollouts,
and finetuning onto a member of a continuous family: on a tiny cheetah-run run conditioned on a
`sample` family of target speeds."""

import json
import math
from pathlib import Path

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import rcrl_backend
from rcrl_backend.cli import configure_jax
from rcrl_backend.envs import VecEnv
from rcrl_backend.evaluate import masked_reward_np, rollout
from rcrl_backend.normalize import ObsNormalizer
from rcrl_backend.run import EVAL_SEED
from rewardlang.cli import app

configure_jax()  # as the command line does: the runs here reuse compiled updates

CHEETAH = Path("specs/dmc/cheetah_run.rew")
FAMILIES = ("family speed = sample(run_at, v ~ uniform(0, 5))\n"
            "family wide = perturb(run, loguniform(0.5, 2.0))\n")
TINY = {"warmup_steps": 100, "critic_width": 32, "actor_width": 16, "batch_size": 16,
        "eval_every": 200, "eval_episodes": 1, "log_every": 100, "checkpoint_every": 100,
        "buffer_capacity": 5000, "max_episode_steps": 120}
SPEED_SCALE = 5.0 / math.sqrt(12.0)  # the standard deviation of uniform(0, 5): its conditioning unit


@pytest.fixture(scope="module")
def spec(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("spec") / "cheetah_speeds.rew"
    path.write_text(CHEETAH.read_text() + FAMILIES)
    return path


@pytest.fixture(scope="module")
def speed_run(spec, tmp_path_factory):
    """RCRL on cheetah-run conditioned on the continuous family `speed`, 300 env steps."""
    out = tmp_path_factory.mktemp("speed") / "run"
    return rcrl_backend.train(spec, family="speed", preset="cpu-small", steps=300, out=out, progress=False,
                              **TINY)


def _eval(*args):
    return CliRunner().invoke(app, ["eval", *map(str, args)])


def _policy(run):
    """(setup, agent state, obs normalizer) of a run's newest checkpoint."""
    setup = run.dir.setup()
    agent, parts, _ = run.dir.load(setup)
    obs_norm = ObsNormalizer(setup.spaces.obs_dim, run.config.normalize_obs)
    obs_norm.load_state_dict(parts["obs_norm"])
    return setup, agent, obs_norm


def _roll(run, cond, psi, episodes: int) -> dict:
    """`episodes` deterministic episodes per row of cond, from the sweep's episode seeds."""
    setup, agent, obs_norm = _policy(run)
    n = len(cond)
    env = VecEnv(setup.binding, setup.compiled, n, run.config.seed + EVAL_SEED, setup.repeat,
                 run.config.max_episode_steps)
    seeds = run.config.seed * 7919 + EVAL_SEED + np.tile(np.arange(episodes), n // episodes)
    return rollout(setup.backbone, agent, env, setup.compiled, obs_norm, np.asarray(cond), psi, seeds)


def test_eval_of_a_continuous_family_draws_sorted_members_each_steered_by_its_own_vector(speed_run, tmp_path):
    result = _eval(speed_run.path, "--family", "speed", "--members", 4, "--episodes", 1, "--out", tmp_path / "a")
    assert result.exit_code == 0, result.output
    assert "run_at(v=" in result.output
    doc = json.loads((tmp_path / "a" / "sweep-speed.json").read_text())
    assert doc["conditioning"] == "member" and doc["continuous"] and doc["rollouts"] == 4
    v = np.array([m["psi"]["v"] for m in doc["members"]])
    assert len(v) == 4 and (np.diff(v) > 0).all() and (v >= 0).all() and (v <= 5).all()
    assert [m["label"] for m in doc["members"]] == [f"run_at(v={x:.4g})" for x in v]
    assert (tmp_path / "a" / "sweep-speed.png").stat().st_size > 0
    header = (tmp_path / "a" / "sweep-speed.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["member", "label", "return"] and header[-1] == "psi/v"
    again = _eval(speed_run.path, "--family", "speed", "--members", 4, "--episodes", 1, "--out", tmp_path / "b")
    assert again.exit_code == 0, again.output
    assert json.loads((tmp_path / "b" / "sweep-speed.json").read_text())["members"] == doc["members"]

    compiled = speed_run.dir.compiled()
    psi = np.repeat(compiled.with_nominal("run_at(v=1)").nominal_psi[None], 4, axis=0)
    psi[:, compiled.family("speed").slots[0]] = v
    own = _roll(speed_run, ((v - 2.5) / SPEED_SCALE)[:, None], psi, 1)  # each member's standardized v
    np.testing.assert_allclose([m["return"] for m in doc["members"]], own["return"], rtol=1e-5)
    nominal = _roll(speed_run, np.repeat(speed_run.dir.setup().nominal_conds(1), 4, axis=0), psi, 1)
    assert not np.allclose(own["return"], nominal["return"])  # the conditioning really is each member's


@pytest.mark.parametrize("family, members", [("target_speed", 4), ("wide", 3)])
def test_a_sweep_under_the_nominal_judges_one_set_of_rollouts_with_every_members_reward(speed_run, family,
                                                                                       members, tmp_path):
    """A family the run was not conditioned on (finite, then continuous): 2 rollouts in all, and
    every member's return is what re-rolling the sweep per member gives, and what summing that
    member's reward over each env step of the rollout gives."""
    doc = speed_run.evaluate(family, episodes=2, members=members, out=tmp_path)
    assert doc["conditioning"] == "nominal" and doc["rollouts"] == 2 and len(doc["members"]) == members
    compiled = speed_run.dir.compiled()
    fam = compiled.family(family)
    if fam.members is not None:
        psi = fam.members[[m["member"] for m in doc["members"]]]
    else:
        coefficient = np.array([m["psi"]["running"] for m in doc["members"]])
        assert (np.diff(coefficient) > 0).all() and (coefficient >= 0.5).all() and (coefficient <= 2).all()
        psi = np.repeat(compiled.nominal_psi[None], members, axis=0)
        psi[:, fam.slots[0]] = coefficient
    setup = speed_run.dir.setup()
    rerolled = _roll(speed_run, setup.nominal_conds(2 * members), np.repeat(psi, 2, axis=0), 2)
    returns = rerolled["return"].reshape(members, 2)
    np.testing.assert_allclose([m["return"] for m in doc["members"]], returns.mean(1), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose([m["return_std"] for m in doc["members"]], returns.std(1), rtol=1e-5, atol=1e-6)

    _, agent, obs_norm = _policy(speed_run)
    env = VecEnv(setup.binding, compiled, 2, speed_run.config.seed + EVAL_SEED, setup.repeat, TINY["max_episode_steps"])
    obs, done = env.reset(speed_run.config.seed * 7919 + EVAL_SEED + np.arange(2)), np.zeros(2, bool)
    summed = np.zeros((members, 2))
    while not done.all():
        step = env.step(np.asarray(setup.backbone.act(agent, obs_norm(obs), setup.nominal_conds(2),
                                                      jax.random.key(0), True)))
        for j in range(members):
            summed[j] += np.where(done, 0.0, masked_reward_np(compiled, psi[j], step.stored, step.n_valid))
        done |= step.terminated | step.truncated
        obs = step.obs
    np.testing.assert_allclose([m["return"] for m in doc["members"]], summed.mean(1), rtol=1e-6, atol=1e-6)
    assert len({round(m["return"], 6) for m in doc["members"]}) == members  # members really differ


def test_a_continuous_family_conditions_a_member_on_its_standardized_vector(spec):
    import rewardlang

    compiled = rewardlang.compile(rewardlang.load(spec))
    speed, wide = compiled.family("speed"), compiled.family("wide")
    target = lambda reward: compiled.with_nominal(reward).nominal_psi  # noqa: E731
    np.testing.assert_allclose(speed.condition(target("run_at(v=4)")), [(4 - 2.5) / SPEED_SCALE], rtol=1e-6)
    np.testing.assert_allclose(speed.condition(target("run_at(v=0)")), [-math.sqrt(3)], rtol=1e-6)
    assert speed.condition(target("run")) is None  # another reward: not one of the family's
    with pytest.raises(ValueError, match=r"v=7 is outside the support of family 'speed' \(v ~ uniform\(0, 5\)\)"):
        speed.condition(target("run_at(v=7)"))
    psi, cond = speed.sample(jax.random.PRNGKey(0), 5)
    np.testing.assert_allclose([speed.condition(p) for p in np.asarray(psi)], cond, rtol=1e-5, atol=1e-6)
    psi, cond = wide.sample(jax.random.PRNGKey(0), 5)  # perturb: log Delta over log-uniform(0.5, 2)
    np.testing.assert_allclose([wide.condition(p) for p in np.asarray(psi)], cond, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(wide.condition(compiled.nominal_psi), [0.0], atol=1e-7)
    assert wide.condition(target("run_at(v=4)")) is None
    tripled = compiled.nominal_psi.copy()
    tripled[wide.slots[0]] *= 3
    with pytest.raises(ValueError, match="outside the support of family 'wide'"):
        wide.condition(tripled)


def _state(run: Path) -> dict:
    last = run / "checkpoints" / (run / "checkpoints" / "latest").read_text()
    with np.load(last / "state.npz") as f:
        return {k: f[k] for k in f.files} | {"meta": json.loads((last / "meta.json").read_text())}


def test_finetune_onto_a_continuous_member_acts_under_its_standardized_vector_and_resumes(speed_run, spec,
                                                                                         tmp_path):
    ft = tmp_path / "ft"
    result = CliRunner().invoke(app, ["finetune", str(speed_run.path), "--reward", "run_at(v=4)",
                                      "--steps", "100", "--out", str(ft)])
    assert result.exit_code == 0, result.output
    vector = [(4.0 - 2.5) / SPEED_SCALE]
    info = json.loads((ft / "run.json").read_text())
    np.testing.assert_allclose(info["retarget"]["cond"], vector, rtol=1e-6)
    state = _state(ft)
    assert state["meta"]["updates"] == 0  # still in the warm-up: what acted is the transferred policy
    last = lambda run: run / "checkpoints" / (run / "checkpoints" / "latest").read_text()  # noqa: E731
    with np.load(last(speed_run.path) / "agent.npz") as src, np.load(last(ft) / "agent.npz") as got:
        actor = [k for k in got.files if k.startswith("actor/")]
        assert actor and all(np.array_equal(got[k], src[k]) for k in actor)
        assert not any(got[k].any() for k in got.files if k.startswith("actor_opt/"))  # a fresh optimizer
    np.testing.assert_allclose(state["act_cond"], [vector], rtol=1e-6)
    result = CliRunner().invoke(app, ["train", str(spec), "--resume", "--steps", "200", "--out", str(ft)])
    assert result.exit_code == 0, result.output
    state = _state(ft)
    assert state["meta"]["env_steps"] == 200 and state["meta"]["updates"] > 0
    np.testing.assert_allclose(state["act_cond"], [vector], rtol=1e-6)
    evals = rcrl_backend.Run(ft).metrics("eval")
    assert evals[-1]["return"] != evals[-1]["env_return"]  # judged under the target, not the env's reward

    result = CliRunner().invoke(app, ["finetune", str(speed_run.path), "--reward", "run_at(v=7)",
                                      "--steps", "100", "--out", str(tmp_path / "far")])
    assert result.exit_code == 2 and "outside the support" in result.output and "uniform(0, 5)" in result.output
    assert not (tmp_path / "far").exists()
    other = speed_run.finetune("run", steps=100, out=tmp_path / "other", progress=False)  # not a member
    np.testing.assert_allclose(_state(other.path)["act_cond"], speed_run.dir.setup().nominal_conds(1))
