"""Vector envs over real dm_control and gymnasium envs: repeat, rescaling, limits, autoreset."""

import numpy as np
import pytest

import rewardlang
from rewardlang.bindings import bind
from rcrl_backend.envs import VecEnv
from rcrl_backend.evaluate import masked_reward_np


def _compiled(path):
    return rewardlang.compile(rewardlang.load(path), seed=0)


@pytest.fixture(scope="module")
def cheetah():
    return _compiled("specs/dmc/cheetah_run.rew")


@pytest.fixture(scope="module")
def hopper():
    return _compiled("specs/gym/hopper.rew")


def test_actions_are_rescaled_to_native_bounds(hopper):
    b = bind(hopper.spec.env)
    env = VecEnv(b, hopper, 1, 0, 1)
    np.testing.assert_allclose(env.to_native(-np.ones(3)), b.action_low)
    np.testing.assert_allclose(env.to_native(np.ones(3)), b.action_high)
    np.testing.assert_allclose(env.to_native(np.full(3, 7.0)), b.action_high)  # clipped


def test_dmc_repeat_and_time_limit(cheetah):
    """Action repeat 2 and a 20-env-step limit: truncated (not terminated) after 10 agent steps,
    every row real, and the stored values give back the env's reward exactly."""
    env = VecEnv(bind(cheetah.spec.env), cheetah, 2, 0, 2, max_episode_steps=20)
    env.reset()
    rng = np.random.default_rng(0)
    for t in range(1, 11):
        step = env.step(rng.uniform(-1, 1, (2, 6)))
        assert step.stored.shape == (2, 2, cheetah.stored.size)
        assert (step.n_valid == 2).all() and not step.terminated.any()
        assert step.truncated.all() == (t == 10)
        np.testing.assert_allclose(masked_reward_np(cheetah, cheetah.nominal_psi, step.stored, step.n_valid),
                                   step.reward, atol=1e-5)
    assert [ep.length for ep in step.episodes] == [20, 20]
    assert env.elapsed.tolist() == [0, 0]


def _first_episode(compiled, seed):
    """Run one VecEnv (repeat 3) and an independent env on the same actions until termination."""
    b = bind(compiled.spec.env)
    env = VecEnv(b, compiled, 1, seed=seed, action_repeat=3)
    reference = b.make({n: s.expr for n, s in compiled.spec.signals.items()}, seed)
    env.reset()
    reference.reset(env.episode_seed(0, 0))  # each episode starts from its own seed
    rng = np.random.default_rng(seed)
    while True:
        action = rng.uniform(-1, 1, (1, 3))
        step = env.step(action)
        ref_obs, ref_reward = None, 0.0
        for _ in range(int(step.n_valid[0])):
            r = reference.step(env.to_native(action)[0])
            ref_obs, ref_reward = r.obs, ref_reward + r.reward
        np.testing.assert_allclose(step.next_obs[0], ref_obs, rtol=1e-6)
        got = masked_reward_np(compiled, compiled.nominal_psi, step.stored, step.n_valid)[0]
        assert abs(got - ref_reward) < 1e-5 and abs(step.reward[0] - ref_reward) < 1e-9
        if step.terminated[0] or step.truncated[0]:
            return step
        np.testing.assert_allclose(step.obs[0], step.next_obs[0])


def test_autoreset_keeps_the_final_obs_and_pads_a_cut_repeat(hopper):
    """Hopper terminates under random actions; with repeat 3 an episode can end inside a repeat.
    The transition keeps the true final observation (equal to an independent env's on the same
    actions), padding rows are masked out of the reward, and the next acting obs is a reset obs."""
    cut = 0
    for seed in range(8):
        step = _first_episode(hopper, seed)
        assert step.terminated[0] and not step.truncated[0]
        assert not np.allclose(step.obs[0], step.next_obs[0])
        assert len(step.episodes) == 1
        if step.n_valid[0] < 3:
            cut += 1
            np.testing.assert_array_equal(step.stored[0, 2], step.stored[0, int(step.n_valid[0]) - 1])
    assert cut > 0, "no episode ended inside a repeat"


def test_episode_records_carry_per_term_sums(hopper):
    env = VecEnv(bind(hopper.spec.env), hopper, 2, 0, 1)
    env.reset()
    rng = np.random.default_rng(2)
    episodes = []
    while len(episodes) < 2:
        episodes += env.step(rng.uniform(-1, 1, (2, 3))).episodes
    ep = episodes[0]
    assert set(ep.terms) == {"forward", "healthy", "control_cost"}
    assert abs(sum(ep.contributions.values()) - ep.reward) < 1e-4


def test_an_env_restored_mid_episode_continues_exactly(hopper):
    """What a checkpoint keeps of the envs (episode counters and the actions of the episodes in
    flight) puts fresh envs into the same state: the same actions then give the same transitions,
    across an episode end."""
    b = bind(hopper.spec.env)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (40, 2, 3))
    env = VecEnv(b, hopper, 2, seed=5, action_repeat=2)
    env.reset()
    for a in actions[:15]:
        env.step(a)
    state = {k: v.copy() for k, v in env.state_dict().items()}
    assert state["episode"].max() >= 1 and state["agent_steps"].min() > 0  # ended once, mid-episode now
    restored = VecEnv(b, hopper, 2, seed=5, action_repeat=2)
    np.testing.assert_array_equal(restored.load_state_dict(state), env.obs)
    ended = 0
    for a in actions[15:]:
        x, y = env.step(a), restored.step(a)
        for field in ("obs", "next_obs", "stored", "n_valid", "terminated", "reward"):
            np.testing.assert_array_equal(getattr(x, field), getattr(y, field))
        assert [e.reward for e in x.episodes] == [e.reward for e in y.episodes]
        ended += len(x.episodes)
    assert ended > 0
