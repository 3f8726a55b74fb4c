"""BRC behind the agent protocol: presets, BroNet layout, init/act/update, reward scales, train + resume."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rcrl_backend
import rewardlang
from rcrl_backend import agents, config, rcrl, relabel
from rcrl_backend.agents import brc
from rcrl_backend.agents.protocol import BatchLayout, Spaces
from rcrl_backend.agents.brc.bronet import Critic
from rcrl_backend.envs import VecEnv
from rcrl_backend.normalize import ReturnRangeNormalizer
from rcrl_backend.replay import row_mask
from rewardlang.bindings import bind

WALKER = Path(__file__).parent.parent / "specs" / "dmc" / "walker_walk.rew"
TINY = {"critic_width": 32, "actor_width": 16, "nominal_batch": 16, "conditioned_batch": 16, "embed_dim": 4}


@pytest.fixture(scope="module")
def compiled():
    return rewardlang.compile(rewardlang.load(WALKER), seed=0)


@pytest.fixture(scope="module")
def collected(compiled):
    """Real walker transitions: (obs, action, next_obs, terminated, stored, mask), 48 of them."""
    env = VecEnv(bind(compiled.spec.env), compiled, 4, 0, 2)
    rng = np.random.default_rng(0)
    obs, parts = env.reset(np.arange(4)), []
    for _ in range(12):
        action = rng.uniform(-1, 1, (4, 6))
        step = env.step(action)
        parts.append((obs, action, step.next_obs, step.terminated, step.stored, row_mask(step.n_valid, 2)))
        obs = step.obs
    return [np.concatenate(p).astype(np.float32) for p in zip(*parts)]


def batch_of(collected, size):
    names = ("obs", "action", "next_obs", "terminated", "stored", "mask")
    return {n: jnp.asarray(v[:size]) for n, v in zip(names, collected)}


def tiny(**over):
    cfg = brc.BRCConfig(**{**TINY, **over})
    return cfg.resolve(episodic=False, action_repeat=1, max_episode_steps=1000, agent_steps=100)


def test_brc_preset_is_the_papers_table():
    table = config.build("brc", "brc")
    cfg = table.agent.resolve(episodic=False, action_repeat=1, max_episode_steps=1000, agent_steps=10)
    assert table.action_repeat == 1 and cfg.utd == 2 and cfg.discount == 0.99
    assert (cfg.critic_width, cfg.critic_blocks, cfg.actor_width, cfg.actor_blocks) == (4096, 2, 256, 1)
    assert (cfg.nominal_batch, cfg.conditioned_batch, cfg.alpha) == (1024, 1024, 0.5)
    assert (cfg.num_atoms, cfg.v_max, cfg.embed_dim) == (101, 10.0, 32)
    assert "brc" in agents.names() and list(agents.get("brc").presets) == ["brc", "brc-cpu", "gpu"]


def test_the_gpu_preset_is_the_papers_table_with_a_vmapped_ensemble():
    paper, gpu = config.build("brc", "brc"), config.build("brc", "gpu")
    assert gpu.agent == paper.agent.model_copy(update={"ensemble": "vmap"})
    assert gpu.model_copy(update={"agent": paper.agent}) == paper


def test_a_baseline_brc_batch_is_its_nominal_part():
    cfg = brc.BRCConfig(nominal_batch=1024, conditioned_batch=1024)
    assert cfg.layout == BatchLayout(2048, 1024, 0.0)
    assert cfg.model_copy(update={"alpha": 1.0}).layout == BatchLayout(1024, 1024, 1.0)


def test_bronet_critic_is_an_input_layer_residual_blocks_and_an_atom_head():
    params = Critic(8, 2, 101).init(jax.random.key(0), jnp.zeros((1, 5)))["params"]
    bronet = params["BroNet_0"]
    assert set(bronet) == {"Dense_0", "LayerNorm_0", "BroNetBlock_0", "BroNetBlock_1"}
    assert set(bronet["BroNetBlock_0"]) == {"Dense_0", "Dense_1", "LayerNorm_0", "LayerNorm_1"}
    assert params["Dense_0"]["kernel"].shape == (8, 101)
    kernel = np.asarray(bronet["BroNetBlock_0"]["Dense_0"]["kernel"])
    np.testing.assert_allclose(kernel.T @ kernel, 2.0 * np.eye(8), atol=1e-4)  # orthogonal, gain sqrt(2)


@pytest.mark.parametrize("family", [None, "tasks"])
def test_brc_protocol_init_act_update(compiled, collected, family):
    backbone = agents.get("brc")
    fam = compiled.family(family) if family else None
    cfg = tiny() if fam else tiny(alpha=1.0)
    cond = rcrl.conditioning(fam, cfg)
    state = backbone.init(jax.random.key(0), Spaces((24,), 6), cond, cfg)
    members = len(fam.members) if fam else 1
    assert len(state.critic["members"]) == 2 and ("embed" in state.critic) == (fam is not None)
    cond_row = np.zeros(3, np.int32)
    action = backbone.act(state, jnp.asarray(collected[0][:3]), cond_row, jax.random.key(1))
    assert action.shape == (3, 6) and np.all(np.abs(np.asarray(action)) <= 1.0)
    update = relabel.make_update(backbone, compiled, fam, cfg)
    batch = batch_of(collected, cfg.layout.size)
    before = jax.tree.map(np.asarray, state.actor)
    for i in range(3):
        state, metrics = update(state, batch, jnp.full((members,), 3.0), jax.random.key(i))
    assert all(np.isfinite(float(v)) for v in metrics.values())
    assert float(metrics["nominal_fraction"]) == (0.5 if fam else 1.0)
    assert int(state.step) == 3
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a) - b).max()), state.actor, before)
    assert max(jax.tree.leaves(moved)) > 0.0


def test_reward_divisor_adds_the_entropy_bonus_of_the_temperature():
    cfg = tiny()
    divisor = brc.reward_divisor(cfg, jnp.asarray([50.0, 0.0, -1.0]), 0.2, action_dim=6)
    bonus = 0.2 * 100.0 * 3.0 / 2.0  # temperature * 1/(1-0.99) * |-0.5 * 6| / 2
    np.testing.assert_allclose(np.asarray(divisor), [(50.0 + bonus) / 10.0, bonus / 10.0, 1.0], rtol=1e-6)


def _member_rewards_as_stored(stored, mask):
    """(T, 1, M) stored values that are the members' rewards themselves -> (M, T)."""
    return (stored[:, 0, :] * mask[:, :1]).T


def _step(norm, rewards, done, truncated=None):
    """rewards (M, N) of one agent step, stored as (N, 1, M) values."""
    rewards = np.asarray(rewards, np.float32)
    return norm.observe(rewards.T[:, None, :], np.ones((rewards.shape[1], 1), np.float32), np.asarray(done),
                        truncated=None if truncated is None else np.asarray(truncated))


def test_return_range_is_the_largest_discounted_return_of_finished_episodes():
    norm = ReturnRangeNormalizer(2, 2, gamma=0.5, rewards_of=_member_rewards_as_stored)
    assert _step(norm, [[1.0, 0.0], [-2.0, 0.0]], [False, False]).shape == (2, 0)
    assert np.all(norm.scale() == 0.0)  # nothing finished yet
    ended = _step(norm, [[1.0, 0.0], [4.0, 0.0]], [True, False], [False, False])
    np.testing.assert_allclose(ended, [[1.0, 1.0], [-2.0, 4.0]])  # env 0's episode, computed at its end
    # member 0, env 0: returns 1 + 0.5 * 1 = 1.5 and 1; member 1: -2 + 0.5 * 4 = 0 and 4
    np.testing.assert_allclose(norm.scale(), [1.5, 4.0])
    _step(norm, [[0.0, 2.0], [0.0, 0.0]], [False, True], [False, True])
    # env 1 was cut: its member-0 rewards 0, 0, 2 bootstrap with mean 2/3 / (1 - 0.5)
    last = 2.0 + 0.5 * (2.0 / 3.0) / 0.5
    np.testing.assert_allclose(norm.scale()[0], max(1.5, last))
    assert np.all(ReturnRangeNormalizer(2, 1, 0.9, _member_rewards_as_stored, enabled=False).scale() == -1.0)


def test_return_range_keeps_the_episodes_in_flight_across_a_checkpoint():
    rng = np.random.default_rng(0)
    steps = [rng.normal(size=(3, 2)) for _ in range(7)]
    done = [np.array([t == 4, t == 6]) for t in range(7)]
    whole = ReturnRangeNormalizer(3, 2, 0.9, _member_rewards_as_stored)
    first = ReturnRangeNormalizer(3, 2, 0.9, _member_rewards_as_stored)
    for t in range(7):
        _step(whole, steps[t], done[t])
        if t < 3:
            _step(first, steps[t], done[t])
    resumed = ReturnRangeNormalizer(3, 2, 0.9, _member_rewards_as_stored)
    resumed.load_state_dict(first.state_dict())
    for t in range(3, 7):
        _step(resumed, steps[t], done[t])
    np.testing.assert_array_equal(resumed.scale(), whole.scale())
    assert np.all(whole.scale() > 0)


def test_brc_trains_evaluates_checkpoints_and_resumes(tmp_path):
    over = {"agent": {**TINY, "warmup_steps": 100}, "max_episode_steps": 100, "eval_episodes": 1,
            "checkpoint_every": 150, "eval_every": 150}
    run = rcrl_backend.train(WALKER, agent="brc", preset="brc-cpu", steps=150, out=tmp_path / "run",
                             config=over, progress=False)
    assert run.state["env_steps"] == 150 and run.state["updates"] == 2 * 51
    assert run.config.agent.name == "brc" and run.config.action_repeat == 1
    first = [r for r in run.metrics("eval")]
    assert len(first) == 1 and np.isfinite(first[0]["return"])
    assert run.metrics("train")[-1]["reward_scale/nominal"] > 0.0  # episodes of 100 steps finished
    run.resume(300, progress=False)
    assert run.state["env_steps"] == 300 and run.state["updates"] == 2 * 201
    assert [r["step"] for r in run.metrics("eval")] == [150, 300]


def test_a_vmapped_brc_ensemble_trains_like_the_member_by_member_one(compiled, collected):
    fam = compiled.family("tasks")
    states = []
    for mode in ("loop", "vmap"):
        cfg = tiny(ensemble=mode)
        state = brc.init_agent(jax.random.key(4), 24, 6, rcrl.conditioning(fam, cfg), cfg)
        update = relabel.make_update(agents.get("brc"), compiled, fam, cfg)
        for i in range(3):
            state, _ = update(state, batch_of(collected, cfg.layout.size), jnp.full((len(fam.members),), 3.0),
                              jax.random.key(i))
        states.append(state)
    for a, b in zip(*(jax.tree.leaves((s.actor, s.critic, s.target_critic, s.log_temp)) for s in states)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_the_input_layer_gives_the_dense_layer_of_the_concatenated_input():
    """Part by part, and a small embedding table mapped once per row, are the same arithmetic as
    BroNet's Dense layer on concat(obs, action, embedding rows)."""
    from rcrl_backend.agents.brc.bronet import TableRows, task_embedding

    keys = jax.random.split(jax.random.key(0), 4)
    obs, action = jax.random.normal(keys[0], (6, 5)), jax.random.normal(keys[1], (6, 2))
    table, rows = jax.random.normal(keys[2], (3, 4)), jnp.asarray([0, 2, 1, 2, 2, 0])
    params = Critic(8, 1, 11).init(keys[3], obs, action, table[rows])["params"]
    whole = Critic(8, 1, 11).apply({"params": params}, jnp.concatenate([obs, action, table[rows]], -1))
    for feat in (table[rows], TableRows(table, rows)):
        np.testing.assert_allclose(Critic(8, 1, 11).apply({"params": params}, obs, action, feat), whole,
                                   rtol=1e-5, atol=1e-6)
    small, large = task_embedding(table, rows), task_embedding(jnp.tile(table, (3, 1)), rows)
    assert isinstance(small, TableRows) and not isinstance(large, TableRows)  # 3 rows < 6, 9 rows >= 6
    np.testing.assert_allclose(small.table[small.index], large, rtol=1e-6)
