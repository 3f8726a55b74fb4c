"""The gymnasium wrapper in a plain gymnasium loop: nominal reward, info contents, vector view."""

from pathlib import Path

import gymnasium
import numpy as np
import pytest

import rewardlang
from rewardlang.diagnostics import SpecError
from rewardlang.gym import RewardSpecWrapper, VectorRewardView

ROOT = Path(__file__).parent.parent
SPECS = ROOT / "specs" / "gym"


def test_wrapper_returns_the_spec_reward_and_its_parts():
    env = RewardSpecWrapper(gymnasium.make("Hopper-v5"), SPECS / "hopper.rew", family="prc")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (11,)
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert abs(reward - info["env_reward"]) <= 1e-5
        assert set(info["reward_terms"]) == {"forward", "healthy", "control_cost"}
        assert info["stored"].shape == (env.compiled.stored.size,)
        np.testing.assert_array_equal(info["psi"], env.compiled.nominal_psi)
        assert info["family_rewards"].shape == (1025,)
        assert info["family_rewards"][0] == pytest.approx(reward)
        if terminated or truncated:
            obs, _ = env.reset()


def test_vector_reward_view_weights_give_the_nominal():
    env = VectorRewardView(gymnasium.make("HalfCheetah-v5"), SPECS / "half_cheetah.rew")
    assert env.reward_terms == ("forward", "control_cost")
    np.testing.assert_allclose(env.reward_weights, [1.0, 0.1])  # MO-Gymnasium's: weights >= 0, entries maximised
    np.testing.assert_array_equal(env.reward_signs, [1.0, -1.0])  # the control cost enters negated
    assert env.unwrapped.reward_space.shape == (2,) and env.reward_dim == env.unwrapped.reward_dim == 2
    assert env.reward_space.high[1] == 0.0  # minus a sum of squares
    env.reset(seed=1)
    for _ in range(100):
        _, vector, _, _, info = env.step(env.action_space.sample())
        assert vector.shape == (2,) and vector.dtype == np.float32
        assert abs(float(vector @ env.reward_weights) - info["env_reward"]) <= 1e-5


def test_wrapped_envs_vectorize():
    envs = gymnasium.vector.SyncVectorEnv(
        [lambda: RewardSpecWrapper(gymnasium.make("HalfCheetah-v5"), SPECS / "half_cheetah.rew")] * 2)
    envs.reset(seed=0)
    _, rewards, _, _, infos = envs.step(envs.action_space.sample())
    assert rewards.shape == (2,)
    np.testing.assert_allclose(rewards, infos["env_reward"], atol=1e-5)


def test_wrong_env_or_nonlinear_spec_is_a_spec_error():
    with pytest.raises(SpecError):
        RewardSpecWrapper(gymnasium.make("Walker2d-v5"), SPECS / "hopper.rew")
    spec = rewardlang.loads('env gym("HalfCheetah-v5")\nsignal vx = info.x_velocity\n'
                            'term fwd = vx\nreward r = prod(abs(fwd) ^ 1.0)\n')
    with pytest.raises(SpecError):
        VectorRewardView(gymnasium.make("HalfCheetah-v5"), spec)


def test_vector_reward_flag_is_the_view():
    env = RewardSpecWrapper(gymnasium.make("Ant-v5"), SPECS / "ant.rew", vector_reward=True)
    env.reset(seed=2)
    _, vector, _, _, info = env.step(env.action_space.sample())
    assert env.reward_terms == ("forward", "healthy", "control_cost", "contact_cost")
    assert abs(float(vector @ env.reward_weights) - info["env_reward"]) <= 1e-5


@pytest.mark.filterwarnings("ignore::UserWarning")  # the checker's advice on HalfCheetah's own infinite Box and on vector rewards
@pytest.mark.parametrize("variant", ["plain", "family", "vector"])
def test_gymnasiums_own_env_checker_passes(variant):
    from gymnasium.utils.env_checker import check_env

    options = {"family": {"family": "prc"}, "vector": {"vector_reward": True}}.get(variant, {})
    env = RewardSpecWrapper(gymnasium.make("HalfCheetah-v5"), SPECS / "half_cheetah.rew", **options)
    check_env(env, skip_render_check=True)
    remade = gymnasium.make(env.spec)  # RecordConstructorArgs: the wrapped env re-made from its spec
    assert type(remade).__name__ == "RewardSpecWrapper" and remade.reward_terms == env.reward_terms


CAREFUL_CHEETAH = """env dmc("cheetah", "run")
signal speed = physics.speed()
signal u = control
term running = tolerance(speed, bounds=(10, inf), margin=10, value_at_margin=0, sigmoid="linear")
term effort = mean(u ^ 2)
reward careful = sum(1.0 * running, -0.1 * effort)
nominal careful custom
"""


@pytest.mark.filterwarnings("ignore::UserWarning")  # the checker's advice on unbounded observations and vector rewards
@pytest.mark.parametrize("variant", ["plain", "family", "vector"])
def test_gymnasiums_own_env_checker_passes_on_dm_control(variant, tmp_path):
    """A dm_control task as a gymnasium env (`DmControlEnv`) under each view of the wrapper."""
    from gymnasium.utils.env_checker import check_env

    from rewardlang.gym import DmControlEnv, make

    spec = ROOT / "specs" / "dmc" / "cheetah_run.rew"
    if variant == "vector":
        spec = tmp_path / "careful.rew"
        spec.write_text(CAREFUL_CHEETAH)
    env = make(spec, family="prc" if variant == "family" else None, vector_reward=variant == "vector")
    assert isinstance(env.unwrapped, DmControlEnv)
    check_env(env, skip_render_check=True)
    remade = gymnasium.make(env.spec)
    assert isinstance(remade.unwrapped, DmControlEnv) and remade.reward_terms == env.reward_terms
    obs, _ = env.reset(seed=3)
    again, _ = remade.reset(seed=3)
    np.testing.assert_array_equal(obs, again)  # the task's start comes from the reset's seed
    for _ in range(20):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        if variant == "vector":
            assert reward.shape == (2,) and env.reward_weights.tolist() == [1.0, pytest.approx(0.1)]
        else:
            assert abs(reward - info["env_reward"]) <= 1e-5  # the shipped spec is the task's reward
        if variant == "family":
            assert info["family_rewards"].shape == (1025,) and info["family_rewards"][0] == pytest.approx(reward)
        assert not (terminated or truncated)


def test_a_dm_control_env_runs_to_its_time_limit_and_renders():
    from rewardlang.gym import make

    env = make(ROOT / "specs" / "dmc" / "cheetah_run.rew", render_mode="rgb_array")
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.zeros(6, np.float32))
        steps += 1
        assert not terminated
    assert steps == 1000  # dm_control's own 1000-step limit, reported as a truncation
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8 and frame.std() > 0
    with pytest.raises(SpecError):  # a cheetah spec on another task
        from rewardlang.gym import DmControlEnv

        RewardSpecWrapper(DmControlEnv("hopper", "stand"), ROOT / "specs" / "dmc" / "cheetah_run.rew")


def test_every_array_in_info_is_the_steps_own():
    """Writing into one step's `info` changes neither the next step's nor the spec's rewards."""
    env = RewardSpecWrapper(gymnasium.make("HalfCheetah-v5"), SPECS / "half_cheetah.rew")
    env.reset(seed=0)
    action = np.zeros(6, np.float32)
    _, _, _, _, first = env.step(action)
    first["psi"][:] = 0.0
    first["stored"][:] = 0.0
    for values in first["reward_terms"].values():
        values[...] = 0.0
    _, reward, _, _, second = env.step(action)
    np.testing.assert_array_equal(second["psi"], env.compiled.nominal_psi)
    assert abs(reward - second["env_reward"]) <= 1e-5 and reward != 0.0


def test_mo_gymnasiums_wrappers_take_the_vector_view():
    from mo_gymnasium.wrappers import LinearReward, MORecordEpisodeStatistics
    from mo_gymnasium.wrappers.vector import MOSyncVectorEnv

    view = VectorRewardView(gymnasium.make("HalfCheetah-v5"), SPECS / "half_cheetah.rew")
    env = MORecordEpisodeStatistics(LinearReward(view, weight=view.reward_weights), gamma=0.99)
    env.reset(seed=3)
    for _ in range(50):  # the spec's weights reproduce the scalar reward, the env's own
        _, reward, _, _, info = env.step(env.action_space.sample())
        assert abs(float(reward) - info["env_reward"]) <= 1e-5
        np.testing.assert_allclose(float(info["vector_reward"] @ view.reward_weights), reward, atol=1e-6)
    equal = LinearReward(VectorRewardView(gymnasium.make("HalfCheetah-v5"), SPECS / "half_cheetah.rew"))
    equal.reset(seed=4)
    _, reward, _, _, info = equal.step(np.ones(6, np.float32))  # full throttle: a large control cost
    assert reward < info["vector_reward"][0]  # equal weights subtract the cost, never reward it
    envs = MOSyncVectorEnv([lambda: VectorRewardView(gymnasium.make("HalfCheetah-v5"), SPECS / "half_cheetah.rew")] * 2)
    envs.reset(seed=0)
    _, rewards, *_ = envs.step(envs.action_space.sample())
    assert rewards.shape == (2, 2)
