"""gymnasium envs of every space kind as signal sources, and envs that cannot be made here."""

import importlib.util
import sys

import gymnasium
import numpy as np
from gymnasium import spaces
import pytest
from typer.testing import CliRunner

import rewardlang
from rewardlang.ast import Span
from rewardlang.bindings import bind
from rewardlang.bindings.spaces import flat
from rewardlang.bindings.spaces import sample as space_sample
from rewardlang.bindings.rollout import random_rollout
from rewardlang.cli import app
from rewardlang.diagnostics import SpecError
from rewardlang.spec import EnvRef

DICT_PENDULUM = "rewardlang-test/DictPendulum-v0"
WIDE_REACHER = "rewardlang-test/WideReacher-v0"
GRID_REACHER = "rewardlang-test/GridReacher-v0"


def _dict_pendulum():
    """Pendulum whose observation is a Dict: {"angle": (cos, sin), "speed": a scalar Box}."""
    space = gymnasium.spaces.Dict({"angle": gymnasium.spaces.Box(-1, 1, (2,)),
                                   "speed": gymnasium.spaces.Box(-8, 8, ())})
    return gymnasium.wrappers.TransformObservation(
        gymnasium.make("Pendulum-v1"), lambda o: {"angle": o[:2], "speed": np.asarray(o[2], np.float32)}, space)


def _wide_reacher():
    """Reacher-v5 whose two actions range over [-1, 1] and [-3, 3]."""
    return gymnasium.wrappers.RescaleAction(gymnasium.make("Reacher-v5"), np.array([-1.0, -3.0], np.float32),
                                            np.array([1.0, 3.0], np.float32))


def _grid_reacher():
    """Reacher-v5 with a MultiDiscrete action: 5 bins per joint."""
    return gymnasium.wrappers.DiscretizeAction(gymnasium.make("Reacher-v5"), bins=5, multidiscrete=True)


@pytest.fixture(scope="module", autouse=True)
def registered_test_envs():
    makers = {DICT_PENDULUM: _dict_pendulum, WIDE_REACHER: _wide_reacher, GRID_REACHER: _grid_reacher}
    for env_id, maker in makers.items():
        gymnasium.register(env_id, entry_point=maker)
    yield
    for env_id in makers:
        del gymnasium.registry[env_id]


@pytest.mark.parametrize("space, shape, low, high", [
    (spaces.Box(0, 255, (2, 2, 3), np.uint8), (12,), 0, 255),
    (spaces.Box(-1, 1, ()), (), -1, 1),
    (spaces.Box(-np.inf, np.finfo(np.float32).max, (2,)), (2,), -np.inf, np.inf),  # the largest float: unbounded
    (spaces.Discrete(5, start=-2), (), -2, 2),
    (spaces.MultiDiscrete([3, 4], start=[1, 0]), (2,), [1, 0], [3, 3]),
    (spaces.MultiBinary((2, 3)), (6,), 0, 1),
    (spaces.Tuple((spaces.Discrete(2), spaces.Discrete(3))), (2,), 0, [1, 2]),
])
def test_space_forms_and_ranges(space, shape, low, high):
    form = flat(space)
    exact_low, exact_high = form.low, form.high
    assert form.shape == shape
    np.testing.assert_array_equal(np.broadcast_to(exact_low, shape), np.broadcast_to(low, shape))
    np.testing.assert_array_equal(np.broadcast_to(exact_high, shape), np.broadcast_to(high, shape))
    rng = np.random.default_rng(0)
    for _ in range(50):  # every value of the space lies within the range
        value = form.read(space_sample(space, rng))
        assert np.all(value >= exact_low) and np.all(value <= exact_high)


@pytest.mark.parametrize("space", [spaces.Tuple((spaces.Discrete(2), spaces.Box(0, 1, (2,)))),
                                   spaces.Dict({"a": spaces.Discrete(2)}), spaces.Text(5)])
def test_spaces_without_a_flat_form(space):
    assert flat(space) is None


def test_a_multidiscrete_action_is_a_vector_of_its_bins():
    s = spec(GRID_REACHER, "signal a = action\nterm t = sum(a)\nreward r = sum(1.0 * t)\n")
    assert s.signals["a"].shape == (2,) and s.terms["t"].interval == (0.0, 8.0)
    binding = bind(s.env)
    rollout = random_rollout(binding, binding.make({"a": s.signals["a"].expr}, seed=0), 30, seed=0)
    assert set(np.unique(rollout.signals["a"])) <= {0.0, 1.0, 2.0, 3.0, 4.0}


def spec(env_id: str, body: str):
    return rewardlang.loads(f'env gym("{env_id}")\n{body}', "t.rew")


def errors(env_id: str, body: str):
    with pytest.raises(SpecError) as info:
        spec(env_id, body)
    return [d for d in info.value.diagnostics if d.is_error]


def test_a_discrete_action_is_a_scalar_within_its_values():
    s = spec("CartPole-v1", "signal a = action\nsignal x = obs[0]\nterm t = a + x\nreward r = sum(1.0 * t)\n")
    assert s.signals["a"].shape == () and s.signals["x"].shape == ()
    assert s.terms["t"].interval == pytest.approx((-4.8, 5.8))  # the cart's position in its Box of +-4.8, + 0..1
    assert rewardlang.loads('env gym("CartPole-v1")\nsignal a = action\nterm t = a\nreward r = sum(1.0 * t)\n',
                            "t.rew").terms["t"].interval == (0.0, 1.0)


def test_cartpole_spec_compiles_and_validates(tmp_path):
    path = tmp_path / "cartpole.rew"
    path.write_text('env gym("CartPole-v1")\nsignal a = action\nterm alive = 1 + 0 * a\n'
                    'reward r = sum(1.0 * alive)\n')
    result = CliRunner().invoke(app, ["validate", str(path), "--steps", "100", "--json"])
    assert result.exit_code == 0, result.output
    assert '"max_abs_error": 0.0' in result.output


def test_a_tuple_of_scalars_reads_as_a_vector():
    s = spec("Blackjack-v1", "signal o = obs\nsignal total = obs[0]\nsignal card = obs[1]\nterm t = total\n"
             "term c = card\nreward r = sum(1.0 * t, 1.0 * c, sum(o))\n")
    assert s.signals["o"].shape == (3,)
    assert (s.terms["t"].interval, s.terms["c"].interval) == ((0.0, 31.0), (0.0, 10.0))  # Discrete(32), (11)


def test_a_dict_observation_is_read_by_key():
    s = spec(DICT_PENDULUM, 'signal c = obs["angle"][0]\nsignal v = obs["speed"]\nterm t = c * v\n'
             "reward r = sum(1.0 * t)\n")
    assert (s.signals["c"].shape, s.signals["v"].shape) == ((), ())
    binding = bind(s.env)
    env = binding.make({n: d.expr for n, d in s.signals.items()}, seed=0)
    rollout = random_rollout(binding, env, 20, seed=0)
    np.testing.assert_allclose(rollout.signals["c"] ** 2 + np.sin(np.arccos(rollout.signals["c"])) ** 2, 1, atol=1e-6)


def test_a_dict_observation_as_a_whole_is_an_error_naming_its_keys():
    (diag,) = errors(DICT_PENDULUM, "signal o = obs\nreward r = sum(o)\n")
    assert (diag.code, diag.span.line, diag.span.col) == ("E805", 2, 12)
    assert diag.hint == "select an entry: obs['angle'], obs['speed']"
    (diag,) = errors(DICT_PENDULUM, 'signal o = obs["sped"]\nreward r = sum(o)\n')
    assert (diag.code, diag.hint) == ("E802", "select an entry: obs['angle'], obs['speed']")


def test_action_ranges_are_per_element():
    s = spec(WIDE_REACHER, "signal a0 = action[0]\nsignal a1 = action[1]\nterm t = a0 + a1\n"
             "term s = sqrt(a0 + 1)\nreward r = sum(1.0 * t, 1.0 * s)\n")
    assert s.terms["t"].interval == (-4.0, 4.0)


def test_jax_based_envs_bind_and_roll():
    s = spec("phys2d/CartPole-v1", "signal a = action\nsignal x = next_obs[0]\nterm t = a + x\n"
             "reward r = sum(1.0 * t)\n")
    binding = bind(s.env)
    env = binding.make({n: d.expr for n, d in s.signals.items()}, seed=0)
    env.reset(seed=0)
    step = env.step(1)
    assert step.signals["a"] == 1.0 and step.signals["x"] == np.asarray(step.obs)[0]


def test_an_action_outside_the_action_space_is_refused():
    binding = bind(EnvRef("gym", ("Pendulum-v1",), Span.unknown()))
    env = binding.make({}, seed=0)
    env.reset()
    with pytest.raises(ValueError, match="outside the action bounds"):
        env.step(np.array([2.5]))


def test_a_missing_box2d_is_an_error_at_the_env_line_naming_the_extra(monkeypatch):
    if importlib.util.find_spec("Box2D") is not None:  # installed here: make its import fail as if it were not
        monkeypatch.setitem(sys.modules, "Box2D", None)
        for name in [m for m in sys.modules if m.startswith("gymnasium.envs.box2d")]:
            monkeypatch.delitem(sys.modules, name)
    (diag,) = errors("LunarLander-v3", "signal a = action\nreward r = sum(a)\n")
    assert (diag.code, diag.span.line) == ("E808", 1)
    assert "Box2D" in diag.message and diag.hint == 'pip install "gymnasium[box2d]"'


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_a_removed_version_is_an_error_naming_the_supported_one(tmp_path):
    (diag,) = errors("HalfCheetah-v3", "signal a = action\nreward r = sum(a)\n")
    assert (diag.code, diag.span.line, diag.hint) == ("E801", 1, "use HalfCheetah-v5, the newest version")
    path = tmp_path / "old.rew"
    path.write_text('env gym("HalfCheetah-v3")\nsignal a = action\nterm t = sum(a)\nreward r = sum(1.0 * t)\n')
    for command in ("check", "compile", "validate"):
        result = CliRunner().invoke(app, [command, str(path)])
        assert result.exit_code == 1 and isinstance(result.exception, (SystemExit, type(None)))  # no traceback
        assert "E801" in result.output


def test_an_unknown_id_gets_a_did_you_mean():
    (diag,) = errors("CartPole-v9", "signal a = action\nreward r = sum(a)\n")
    assert (diag.code, diag.hint) == ("E801", "did you mean 'CartPole-v1'?")


def test_the_wrapper_refuses_an_action_outside_the_action_space():
    from pathlib import Path

    from rewardlang.gym import RewardSpecWrapper

    env = RewardSpecWrapper(gymnasium.make("Hopper-v5"), Path(__file__).parent.parent / "specs" / "gym" / "hopper.rew")
    env.reset(seed=0)
    env.step(np.full(3, 1.0))  # on the bound is inside
    with pytest.raises(ValueError, match="outside the action bounds"):
        env.step(np.full(3, 1.5))


def test_observation_space_bounds_are_facts():
    """Pendulum's observation is (cos theta, sin theta, theta dot) in a Box of [-1, 1]^2 x [-8, 8]:
    acos of its first entry needs no clip."""
    s = spec("Pendulum-v1", "signal c = obs[0]\nsignal w = obs[2]\nterm angle = acos(c)\nterm spin = w\n"
                            "reward r = sum(-1.0 * angle, -0.1 * spin)\n")
    assert s.signals["c"].interval == (-1.0, 1.0) and s.signals["w"].interval == (-8.0, 8.0)
    assert s.terms["angle"].interval == pytest.approx((0.0, np.pi))


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1", "MountainCarContinuous-v0"])
def test_the_envs_own_state_is_a_source(env_id):
    """`state` (unwrapped.state) of an env without MjData, read after each step: for these envs
    the next observation is a function of it."""
    s = spec(env_id, "signal s = state\nsignal o = next_obs\nterm t = sum(s) + sum(o)\nreward r = t\n")
    binding = bind(s.env)
    env = binding.make({n: d.expr for n, d in s.signals.items()}, seed=0)
    rollout = random_rollout(binding, env, 50, seed=0)
    state, obs = rollout.signals["s"], rollout.signals["o"]
    expected = np.stack([np.cos(state[:, 0]), np.sin(state[:, 0]), state[:, 1]], axis=1) \
        if env_id == "Pendulum-v1" else state
    np.testing.assert_allclose(obs, expected, rtol=1e-6, atol=1e-6)


def test_an_attribute_the_env_lacks_names_the_ones_it_has():
    (err,) = errors("Pendulum-v1", "signal x = unwrapped.stat\nreward r = x\n")
    assert err.code == "E802" and "did you mean 'state'?" in err.hint
    (err,) = errors("Pendulum-v1", "signal x = unwrapped.render_mode\nreward r = x\n")
    assert err.code == "E802"
