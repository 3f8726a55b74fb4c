"""Every shipped spec's nominal reward equals its env's own reward on real random rollouts.

With action repeat R, one agent step's reward is the sum of the env's rewards over its R env steps
and the spec's is the sum of its reward over the stored rows of those steps, as in the trainer.
"""

from pathlib import Path

import numpy as np
import pytest

from dm_control.rl.control import PhysicsError

import rewardlang
from rewardlang.bindings import bind
from rewardlang.bindings.rollout import random_rollout, random_states

SPECS = sorted((Path(__file__).parent.parent / "specs").glob("*/*.rew"))
SLOW_ENVS = ("dog", "humanoid")  # hundreds of microseconds per env step


def is_slow(path: Path) -> bool:
    return path.stem.startswith(SLOW_ENVS)


def agent_step_error(path: Path, steps: int, repeat: int, seed: int = 0) -> float:
    spec = rewardlang.load(path)
    compiled = rewardlang.compile(spec)
    binding = bind(spec.env)
    env = binding.make({name: s.expr for name, s in spec.signals.items()}, seed=seed)
    rollout = random_rollout(binding, env, steps, seed, repeat=repeat)
    spec_reward = compiled.reward_np(compiled.nominal_psi, compiled.store(rollout.signals))
    per_agent_step = np.zeros((2, steps))
    np.add.at(per_agent_step[0], rollout.agent_step, spec_reward)
    np.add.at(per_agent_step[1], rollout.agent_step, rollout.env_reward)
    return float(np.max(np.abs(per_agent_step[0] - per_agent_step[1])))


def test_every_task_of_the_library_is_shipped():
    names = {f"{p.parent.name}/{p.stem}" for p in SPECS}
    assert {"dmc/cheetah_run", "dmc/hopper_hop", "dmc/hopper_stand", "dmc/walker_walk", "dmc/walker_run",
            "dmc/humanoid_walk", "dmc/humanoid_run", "dmc/cartpole_swingup", "dmc/dog_stand", "dmc/dog_walk",
            "dmc/dog_trot", "dmc/dog_run", "gym/half_cheetah", "gym/hopper", "gym/walker2d", "gym/ant",
            "gym/humanoid", "gym/pendulum", "gym/swimmer", "gym/inverted_pendulum",
            "gym/mountain_car_continuous", "gym/reacher", "gym/pusher", "gym/inverted_double_pendulum",
            "gym/humanoid_standup"} <= names
    from rewardlang.bindings.dmc import suite_module

    assert {f"dmc/{d}_{t}" for d, t in suite_module().BENCHMARKING} <= names  # all 28


@pytest.mark.parametrize("repeat", [1, 2])
@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.stem)
def test_nominal_matches_env(path, repeat):
    steps = 100 if is_slow(path) else 500
    assert agent_step_error(path, steps, repeat) <= 1e-5


@pytest.mark.slow
@pytest.mark.parametrize("repeat", [1, 2])
@pytest.mark.parametrize("path", [p for p in SPECS if is_slow(p)], ids=lambda p: p.stem)
def test_nominal_matches_env_long(path, repeat):
    assert agent_step_error(path, 1000, repeat, seed=1) <= 1e-5


def random_state_error(path: Path, states: int, seed: int = 0) -> float:
    """dm_control specs on random physics states, far from where random actions go (fast running,
    standing tall, flying): each state is set after a random-action step, then the task's reward is
    compared with the spec's on the signals read from that state."""
    spec = rewardlang.load(path)
    compiled = rewardlang.compile(spec)
    binding = bind(spec.env)
    env = binding.make({name: s.expr for name, s in spec.signals.items()}, seed=seed)
    env.reset(seed=seed)
    physics, rng = env.raw.physics, np.random.default_rng(seed)
    qpos0 = physics.data.qpos.copy()
    error = 0.0
    for _ in range(states):
        try:
            env.step(rng.uniform(binding.action_low, binding.action_high))
            with physics.reset_context():
                physics.data.qpos[:] = qpos0 + rng.normal(0, 0.5, qpos0.shape)
                physics.data.qvel[:] = rng.normal(0, rng.choice([1.0, 5.0, 15.0]), physics.data.qvel.shape)
        except PhysicsError:  # a state too entangled to simulate (the dog's many contacts, a fish flung)
            env.reset()
            continue
        spec_reward = compiled.reward_np(compiled.nominal_psi, compiled.store(env.read_signals()))
        error = max(error, abs(float(spec_reward) - env.raw.task.get_reward(physics)))
    return error


SPARSE = ("cartpole_balance_sparse", "cartpole_swingup_sparse", "pendulum_swingup", "reacher_easy", "reacher_hard",
          "point_mass_easy", "acrobot_swingup_sparse", "ball_in_cup_catch", "finger_turn_easy",
          "finger_turn_hard", "manipulator_bring_ball")  # rewards that random actions leave at (or near) 0; finger_spin's needs speed,
# which the random states of `test_nominal_matches_env_on_random_states` have


def rewarded_states_error(path: Path, tries: int, seed: int = 0) -> tuple[float, int]:
    """(max |spec - env|, how many states) over the random states (`validate --states random`)
    where the task's reward is non-zero."""
    spec = rewardlang.load(path)
    compiled = rewardlang.compile(spec)
    binding = bind(spec.env)
    env = binding.make({name: s.expr for name, s in spec.signals.items()}, seed=seed)
    states = random_states(binding, env, tries, seed)
    rewarded = states.env_reward > 1e-6
    spec_reward = compiled.reward_np(compiled.nominal_psi, compiled.store(states.signals))
    return float(np.max(np.abs(spec_reward - states.env_reward)[rewarded], initial=0.0)), int(rewarded.sum())


@pytest.mark.parametrize("name", SPARSE)
def test_sparse_rewards_match_where_they_are_non_zero(name):
    error, rewarded = rewarded_states_error(Path(__file__).parent.parent / "specs" / "dmc" / f"{name}.rew", 5000)
    assert rewarded >= 5 and error <= 1e-5, (rewarded, error)


@pytest.mark.parametrize("path", [p for p in SPECS if p.parent.name == "dmc"], ids=lambda p: p.stem)
def test_nominal_matches_env_on_random_states(path):
    assert random_state_error(path, 30 if is_slow(path) else 100) <= 1e-5
