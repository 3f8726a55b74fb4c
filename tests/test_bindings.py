"""Env bindings: shapes of sources, errors pointing at the bad source, live per-step signals."""

import numpy as np
import pytest

from rewardlang.bindings import bind
from rewardlang.diagnostics import SpecError
from rewardlang.parser import parse
from rewardlang.spec import EnvRef
from rewardlang.ast import Span

HOPPER = EnvRef("dmc", ("hopper", "hop"), Span.unknown())
CHEETAH_V5 = EnvRef("gym", ("HalfCheetah-v5",), Span.unknown())


def source(text: str):
    """The expression of `signal x = <text>`, parsed with real spans."""
    return parse(f"signal x = {text}", "t.rew").decls[0].expr


def error_of(binding, text: str):
    with pytest.raises(SpecError) as info:
        binding.source_shape(source(text))
    (diag,) = info.value.diagnostics
    return diag


def test_dmc_binding_facts_and_cache():
    b = bind(HOPPER)
    assert (b.kind, b.id, b.default_action_repeat) == ("dmc", "hopper-hop", 2)
    assert b.obs_shape == (15,) and b.action_shape == (4,)
    np.testing.assert_array_equal(b.action_low, -1.0)
    assert bind(EnvRef("dmc", ("hopper", "hop"), Span.unknown())) is b


@pytest.mark.parametrize("text, shape", [
    ("physics.height()", ()),
    ("physics.touch()", (2,)),
    ("physics.height() - 1", ()),
    ("sensor.torso_subtreelinvel", (3,)),
    ('sensor["torso_subtreelinvel"][0]', ()),
    ("qpos.rootz", ()),
    ("qpos[1:3]", (2,)),
    ("qvel", (7,)),
    ("body.torso", (3,)),
    ('physics.named.data.xmat["torso"][8]', ()),
    ("physics.named.data.xipos.foot", (3,)),
    ("physics.data.cfrc_ext", (36,)),
    ("control", (4,)),
    ("action", (4,)),
    ("next_obs", (15,)),
])
def test_dmc_source_shapes(text, shape):
    assert bind(HOPPER).source_shape(source(text)) == shape


@pytest.mark.parametrize("text, bad, hint", [
    ("physics.heigth()", "physics.heigth", "did you mean 'height'?"),
    ("sensor.torso_subtreelinvl", "sensor.torso_subtreelinvl", "did you mean 'torso_subtreelinvel'?"),
    ("qpos[15]", "qpos[15]", "qpos has 7 entries (valid indices 0..6)"),
    ("physics.height", "physics.height", "call it: physics.height()"),
    ("physics.height() + speed", "speed", None),
])
def test_dmc_unknown_source_points_at_it(text, bad, hint):
    diag = error_of(bind(HOPPER), text)
    start = len("signal x = ") + text.index(bad)
    assert (diag.span.line, diag.span.col) == (1, start + 1)
    assert diag.span.end - diag.span.start == len(bad)
    if hint:
        assert diag.hint == hint


def test_physics_method_arguments_are_checked():
    diag = error_of(bind(HOPPER), "physics.height(1)")
    assert diag.code == "E804"


def test_unknown_env_points_at_declaration():
    span = parse('env dmc("hoper", "hop")', "t.rew").decls[0].span
    with pytest.raises(SpecError) as info:
        bind(EnvRef("dmc", ("hoper", "hop"), span))
    assert info.value.diagnostics[0].hint == "did you mean 'hopper'?"
    with pytest.raises(SpecError) as info:
        bind(EnvRef("gym", ("HalfCheetah-v9",), span))
    assert info.value.diagnostics[0].span == span


def test_dmc_signals_are_read_after_each_step():
    b = bind(HOPPER)
    env = b.make({"h": source("physics.height()"), "q": source("qpos"), "u": source("control")}, seed=3)
    env.reset()
    physics = env.raw.physics
    first = env.step(np.full(4, 0.5))
    assert first.signals["h"] == physics.height()
    np.testing.assert_array_equal(first.signals["u"], 0.5)
    kept = first.signals["q"].copy()
    second = env.step(-np.ones(4))
    np.testing.assert_array_equal(first.signals["q"], kept)  # a copy, not a view of MjData
    np.testing.assert_array_equal(second.signals["q"], physics.data.qpos)
    assert second.reward == env.raw.task.get_reward(physics)


def test_gym_binding_sources_and_errors():
    b = bind(CHEETAH_V5)
    assert (b.kind, b.default_action_repeat, b.obs_shape, b.action_shape) == ("gym", 1, (17,), (6,))
    assert b.source_shape(source("info.x_velocity")) == ()
    assert b.source_shape(source("data.qpos[0] - 1")) == ()
    assert b.source_shape(source("data.cfrc_ext")) == (48,)
    assert error_of(b, "info.x_velocty").hint == "did you mean 'x_velocity'?"
    assert error_of(b, "data.qpos[9]").hint == "data.qpos has 9 entries (valid indices 0..8)"
    assert error_of(b, "data.qpoz").hint == "did you mean 'qpos'?"


def test_gym_signals_follow_info_and_data():
    env = bind(CHEETAH_V5).make({"vx": source("info.x_velocity"), "x": source("data.qpos[0]"),
                                 "a": source("action")}, seed=0)
    env.reset(seed=1)
    step = env.step(np.full(6, 0.3))
    assert step.signals["x"] == env.raw.unwrapped.data.qpos[0]
    np.testing.assert_allclose(step.reward, step.signals["vx"] - 0.1 * np.sum(step.signals["a"] ** 2))


def test_loading_a_spec_reports_unknown_sources_with_carets():
    import rewardlang
    from rewardlang.diagnostics import render

    text = 'env dmc("hopper", "hop")\nsignal h = physics.heigth()\nterm t = tolerance(h, bounds=(0.6, 2))\n' \
           'reward r = prod(t ^ 1.0)\n'
    with pytest.raises(SpecError) as info:
        rewardlang.loads(text, "x.rew")
    (diag,) = [d for d in info.value.diagnostics if d.is_error]
    assert render(diag, text).splitlines()[0] == \
        "x.rew:2:12: error[E802]: dm_control.suite.hopper.Physics has no method 'heigth'"


def test_gym_binding_of_a_discrete_env():
    b = bind(EnvRef("gym", ("CartPole-v1",), Span.unknown()))
    assert (b.obs_shape, b.action_shape, b.action_low, b.action_high) == ((4,), (), 0.0, 1.0)
    assert error_of(b, "data.qpos").message == "CartPole-v1 is not a MuJoCo env: it has no data.*"


@pytest.mark.parametrize("env, text, code, bad", [
    (HOPPER, "physics.height(3)", "E804", "physics.height(3)"),
    (HOPPER, 'physics.named.data.xpos["nope"]', "E802", 'physics.named.data.xpos["nope"]'),
    (HOPPER, 'physics.speed("x")', "E804", 'physics.speed("x")'),  # a string argument is taken: the signature is not
    (EnvRef("dmc", ("quadruped", "walk"), Span.unknown()), "physics.rangefinder()", "E804",
     "physics.rangefinder()"),  # reads sites the walk task's model does not have
])
def test_physics_methods_called_wrongly_are_errors_at_the_signal(env, text, code, bad):
    diag = error_of(bind(env), text)
    assert diag.code == code
    assert diag.span.col == len("signal x = ") + text.index(bad) + 1


def test_a_source_that_gives_no_numbers_is_an_error():
    from rewardlang.bindings.sources import compile_source

    with pytest.raises(SpecError) as info:
        compile_source(source("physics.info()"), lambda expr: lambda: {"a": 1})
    (diag,) = info.value.diagnostics
    assert (diag.code, diag.message) == ("E805", "'physics.info(...)' does not give numbers (it gives a dict)")


@pytest.mark.parametrize("env, text, hint", [
    (HOPPER, "physcs.height()", "did you mean 'physics'?"),
    (HOPPER, "sensr.torso_subtreelinvel", "did you mean 'sensor'?"),
    (CHEETAH_V5, "inf.x_velocity", "did you mean 'info'?"),
])
def test_an_unknown_source_root_gets_a_did_you_mean_from_the_envs_roots(env, text, hint):
    diag = error_of(bind(env), text)
    assert (diag.code, diag.hint, diag.span.col) == ("E802", hint, len("signal x = ") + 1)


@pytest.mark.parametrize("env", [HOPPER, CHEETAH_V5], ids=["dmc", "gym"])
def test_every_registered_root_is_a_source_of_its_env(env):
    from rewardlang.bindings.kinds import KINDS

    for root in KINDS[env.kind].roots:
        try:
            bind(env).source_shape(source(root))
        except SpecError as err:  # a root that needs a name after it (`sensor`, `physics`, `info`), or
            message = err.diagnostics[0].message  # `state`, which a MuJoCo env keeps in data.qpos and data.qvel
            assert "needs a" in message or (root == "state" and "data.qpos" in err.diagnostics[0].hint), (root, message)


def test_the_name_check_reads_the_envs_roots():
    import rewardlang

    def codes(text):
        try:
            return [d.code for d in rewardlang.loads(text, "t.rew").warnings]
        except SpecError as err:
            return [d.code for d in err.diagnostics if d.is_error]

    assert codes('env dmc("hopper", "hop")\nterm t = sensor\nreward r = sum(1.0 * t)\n') == ["E206"]
    assert codes('env gym("Hopper-v5")\nterm t = physics\nreward r = sum(1.0 * t)\n') == ["E201"]
    assert codes("term t = qvel\nreward r = sum(1.0 * t)\n") == ["E206"]  # no env: any kind's roots


def test_the_checker_imports_no_env_library():
    import subprocess
    import sys

    code = ("import sys, rewardlang\nrewardlang.loads('signal a = action\\nterm t = a\\nreward r = sum(1.0 * t)\\n')\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'gymnasium', 'dm_control', 'mujoco'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("env_id, source, read", [
    ("Hopper-v5", "data.xpos.torso", lambda d: d.body("torso").xpos),
    ("Hopper-v5", 'data.xpos["foot"]', lambda d: d.body("foot").xpos),
    ("Hopper-v5", "data.qpos.rooty", lambda d: d.joint("rooty").qpos[0]),
    ("Hopper-v5", 'data.qvel["thigh_joint"]', lambda d: d.joint("thigh_joint").qvel[0]),
    ("Humanoid-v5", "data.ctrl.abdomen_y", lambda d: d.actuator("abdomen_y").ctrl[0]),
    ("Ant-v5", "data.qpos.root", lambda d: d.joint("root").qpos),  # a free joint: 7 positions
    ("Ant-v5", "data.qvel.root", lambda d: d.joint("root").qvel),  # and 6 velocities
    ("Ant-v5", "data.geom_xpos.torso_geom", lambda d: d.geom("torso_geom").xpos),
    ("Reacher-v5", "data.xpos.fingertip", lambda d: d.body("fingertip").xpos),
])
def test_gym_mujoco_rows_are_read_by_their_names(env_id, source, read):
    """As dm_control's `physics.named.data`: the model's names select the rows, not row numbers."""
    import rewardlang

    spec = rewardlang.loads(f'env gym("{env_id}")\nsignal s = {source}\nreward r = mean(s)\n')
    binding = bind(spec.env)
    env = binding.make({"s": spec.signals["s"].expr}, seed=0)
    env.reset(0)
    env.step(np.zeros(binding.action_shape))
    np.testing.assert_allclose(env.read_signals()["s"], read(env.raw.unwrapped.data))


@pytest.mark.parametrize("source, message, hint", [
    ("data.xpos.torsoo", "'torsoo' is not a body of Hopper-v5", "did you mean 'torso'?"),
    ('data.qpos["rooty2"]', "is not a joint of Hopper-v5", "rooty"),
    ("data.qacc_warmstart.torso", "data.qacc_warmstart has no named rows", "names select rows"),
    ("data.ctrl.thigh_joint", "'thigh_joint' is not an actuator of Hopper-v5", "have no names: index data.ctrl by row"),
])
def test_an_unknown_name_of_a_gym_mujoco_model_points_at_it(source, message, hint):
    import rewardlang

    with pytest.raises(SpecError) as info:
        rewardlang.loads(f'env gym("Hopper-v5")\nsignal s = {source}\nreward r = mean(s)\n')
    (diag,) = info.value.diagnostics
    assert message in diag.message and hint in (diag.hint or "")


def test_physics_methods_take_names_as_string_arguments():
    import rewardlang

    spec = rewardlang.loads('env dmc("manipulator", "bring_ball")\n'
                            'signal d = physics.site_distance("ball", "target_ball")\nreward r = -d\n')
    binding = bind(spec.env)
    env = binding.make({"d": spec.signals["d"].expr}, seed=0)
    env.reset(0)
    env.step(np.zeros(binding.action_shape))
    assert env.read_signals()["d"] == env.raw.physics.site_distance("ball", "target_ball")
    with pytest.raises(SpecError, match="literal numbers or strings"):
        rewardlang.loads('env dmc("manipulator", "bring_ball")\nsignal q = qpos[0]\n'
                         'signal d = physics.site_distance(q, "target_ball")\nreward r = -d\n')
