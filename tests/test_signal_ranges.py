"""Every range a binding claims for a source holds on real rollouts (random actions) and on random
physics states; and the checker uses those ranges, so natural transcriptions pass."""

import numpy as np
import pytest
from dm_control.rl.control import PhysicsError

import rewardlang
from rewardlang.ast import Span
from rewardlang.bindings import bind
from rewardlang.bindings.dmc import _ROTATION_METHODS, DmcEnv
from rewardlang.bindings.sources import compile_source
from rewardlang.diagnostics import SpecError
from rewardlang.parser import parse
from rewardlang.spec import EnvRef

TASKS = {"acrobot": "swingup", "cartpole": "swingup", "dog": "walk", "fish": "swim", "humanoid": "walk",
         "humanoid_CMU": "walk", "pendulum": "swingup", "quadruped": "walk", "walker": "walk"}
MUJOCO_SOURCES = ["physics.data.xmat", "physics.data.ximat", "physics.data.geom_xmat", "physics.data.xquat",
                  "physics.named.data.xmat[1]", "control", "physics.control()", "physics.data.ctrl", "action",
                  "physics.time()", "physics.data.qpos"]


def source(text: str):
    return parse(f"signal x = {text}", "t.rew").decls[0].expr


def assert_within(compiled: dict, values: dict) -> None:
    for name, c in compiled.items():
        value = np.asarray(values[name], dtype=np.float64).reshape(c.shape)
        assert np.all(value >= c.low) and np.all(value <= c.high), (name, value, c.low, c.high)


def random_states(env, physics, rng, count: int):
    """Random positions and velocities, far from where random actions go; yields after each."""
    qpos0 = physics.data.qpos.copy()
    for _ in range(count):
        try:
            with physics.reset_context():
                physics.data.qpos[:] = qpos0 + rng.normal(0, 0.5, qpos0.shape)
                physics.data.qvel[:] = rng.normal(0, rng.choice([1.0, 5.0, 15.0]), physics.data.qvel.shape)
        except PhysicsError:  # too entangled to simulate (the dog's contacts)
            continue
        yield


def test_every_method_in_the_rotation_table_has_a_task_here():
    assert set(_ROTATION_METHODS) == set(TASKS)


@pytest.mark.parametrize("domain", sorted(TASKS))
def test_dm_control_ranges_hold_on_rollouts_and_random_states(domain):
    binding = bind(EnvRef("dmc", (domain, TASKS[domain]), Span.unknown()))
    texts = MUJOCO_SOURCES + [f"physics.{m}()" for m in _ROTATION_METHODS[domain]]
    exprs = {f"s{i}": source(t) for i, t in enumerate(texts)}
    compiled = {n: binding.source(e) for n, e in exprs.items()}
    for m in _ROTATION_METHODS[domain]:  # the table's claim reaches the checker
        c = binding.source(source(f"physics.{m}()"))
        assert np.all(c.low == -1) and np.all(c.high == 1)
    env = binding.make(exprs, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(60):
        step = env.step(binding.sample_action(rng))
        assert_within(compiled, step.signals)
        if step.terminated or step.truncated:
            env.reset()
    for _ in random_states(env, env.raw.physics, rng, 30):
        assert_within(compiled, env.read_signals())


def test_sensor_cutoffs_clamp_and_are_known():
    env = DmcEnv("hopper", "hop", seed=0)
    model = env.raw.physics.model
    model.sensor_cutoff[:] = 0.5  # subtreelinvel is real-valued, touch is positive
    compiled = {"s": compile_source(source("physics.data.sensordata"), env.resolve),
                "v": compile_source(source("sensor.torso_subtreelinvel"), env.resolve),
                "toe": compile_source(source("sensor.touch_toe"), env.resolve)}
    assert list(compiled["v"].low) == [-0.5] * 3 and compiled["toe"].high == 0.5 and compiled["toe"].low == -np.inf
    env.attach({n: source(t) for n, t in [("s", "physics.data.sensordata"), ("v", "sensor.torso_subtreelinvel"),
                                          ("toe", "sensor.touch_toe")]})
    env.reset(seed=0)
    rng, seen = np.random.default_rng(1), []
    for _ in range(200):
        step = env.step(rng.uniform(-1, 1, 4))
        assert_within(compiled, step.signals)
        seen.append(step.signals["s"])
        if step.terminated or step.truncated:
            env.reset()
    for _ in random_states(env, env.raw.physics, rng, 30):
        assert_within(compiled, env.read_signals())
        seen.append(env.read_signals()["s"])
    assert np.any(np.isclose(np.abs(seen), 0.5))  # the cutoff did clamp: the test is not vacuous


@pytest.mark.parametrize("env_id, texts", [
    ("Hopper-v5", ["action", "data.ctrl", "data.xmat", "data.xquat", "data.qpos"]),
    ("CartPole-v1", ["action", "obs"]),
    ("Taxi-v4", ["action", "obs", "next_obs"]),
    ("FrozenLake-v1", ["obs"]),
    ("Blackjack-v1", ["obs", "obs[2]"]),
    ("tabular/CliffWalking-v0", ["action", "obs"]),
])
def test_gymnasium_ranges_hold_on_rollouts(env_id, texts):
    binding = bind(EnvRef("gym", (env_id,), Span.unknown()))
    exprs = {f"s{i}": source(t) for i, t in enumerate(texts)}
    compiled = {n: binding.source(e) for n, e in exprs.items()}
    assert any(np.all(np.isfinite(c.low)) for c in compiled.values())  # something is claimed
    env = binding.make(exprs, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        step = env.step(binding.sample_action(rng))
        assert_within(compiled, step.signals)
        if step.terminated or step.truncated:
            env.reset()
    unwrapped = env.raw.unwrapped
    if hasattr(unwrapped, "set_state"):  # MuJoCo: random states too
        for _ in range(30):
            unwrapped.set_state(unwrapped.init_qpos + rng.normal(0, 0.5, unwrapped.model.nq),
                                rng.normal(0, 5.0, unwrapped.model.nv))
            assert_within(compiled, env.read_signals())


def test_joint_positions_get_no_range():
    binding = bind(EnvRef("dmc", ("walker", "walk"), Span.unknown()))
    c = binding.source(source("qpos.right_hip"))
    assert (c.low, c.high) == (-np.inf, np.inf)  # MuJoCo does not hard-enforce joint limits


WALKER = """env dmc("walker", "walk")
signal torso_height = physics.torso_height()
signal torso_up     = physics.torso_upright()
signal speed        = physics.horizontal_velocity()
term standing = tolerance(torso_height, bounds=(1.2, inf), margin=0.6)
term upright  = (1 + torso_up) / 2
term stand    = (3 * standing + upright) / 4
term walking  = (5 * tolerance(speed, bounds=(1, inf), margin=0.5, value_at_margin=0.5, sigmoid="linear") + 1) / 6
reward walk = prod(stand ^ 1.0, walking ^ 1.0)
family prc = perturb(walk, loguniform(0.25, 4.0), stratified, size=16)
"""


def test_walker_reward_as_dm_control_writes_it_checks_and_compiles():
    spec = rewardlang.loads(WALKER, "walker.rew")
    assert spec.terms["upright"].interval == (0.0, 1.0)
    compiled = rewardlang.compile(spec)
    assert compiled.family("prc").size == 16


def test_a_declared_range_disjoint_from_the_env_is_an_error_with_the_known_range():
    text = 'env gym("Pendulum-v1")\nsignal a = action in [2.5, 3]\nterm t = sum(tolerance(a, margin=1))\nreward r = t\n'
    with pytest.raises(SpecError) as info:
        rewardlang.loads(text, "t.rew")
    (diag,) = [d for d in info.value.diagnostics if d.is_error]
    assert (diag.code, diag.span.line, diag.span.col) == ("E809", 2, 22)
    assert "guarantees it lies in [-2, 2]" in diag.message


def test_a_declared_range_narrower_than_the_env_is_the_users_claim():
    text = 'env gym("Pendulum-v1")\nsignal a = action in [0, 1]\nterm t = sqrt(a)\nreward r = sum(1.0 * sum(t))\n'
    assert rewardlang.loads(text, "t.rew").terms["t"].interval == (0.0, 1.0)


def test_a_declared_range_overlapping_the_envs_is_narrowed_to_both():
    text = 'env gym("Pendulum-v1")\nsignal a = action in [-5, 1]\nterm t = sqrt(a + 2)\nreward r = sum(1.0 * sum(t))\n'
    spec = rewardlang.loads(text, "t.rew")
    assert spec.terms["t"].interval == (0.0, np.sqrt(3.0))
    assert spec.signals["a"].range == (-5.0, 1.0)  # the declaration itself is kept, for validate
