"""One reward instance parsed on its own (`finetune --reward`), and a compiled spec retargeted to it."""

import numpy as np
import pytest

import rewardlang
from rewardlang import ast
from rewardlang.diagnostics import SpecError, render

HOPPER_STAND = "specs/dmc/hopper_stand.rew"
SPEC = """env dmc("cheetah", "run")
signal speed = physics.speed()
param k = 1 in [0, 2]
term fast = k * speed
term slow = tolerance(speed, bounds=(0, 1), margin=1)
reward run = sum(1.0 * fast, 0.5 * slow)
reward crawl = prod(slow ^ 2.0)
reward unused = slow
nominal run
family tasks = set(run, crawl, run(k=0.5))
"""


def diagnostic(fn, *args):
    with pytest.raises(SpecError) as info:
        fn(*args)
    (d,) = [d for d in info.value.diagnostics if d.is_error]
    return d, info.value


@pytest.fixture(scope="module")
def compiled():
    return rewardlang.compile(rewardlang.loads(SPEC, "spec.rew"))


def test_a_reward_instance_parses_on_its_own():
    inst = rewardlang.parse_reward_instance("stand_at(h=0.5)")
    assert inst == ast.Call(ast.Name("stand_at"), (), (ast.Keyword("h", ast.Number(0.5)),))
    assert rewardlang.parse_reward_instance("  hop\n") == ast.Name("hop")


@pytest.mark.parametrize("text, col", [("stand_at(h=0.5) nominal hop", 17),
                                       ("hop\nreward x = 1", 1),
                                       ("hop hop", 5)])
def test_text_after_the_instance_is_an_error_at_that_text(text, col):
    d, err = diagnostic(rewardlang.parse_reward_instance, text, "--reward")
    assert d.code == "E104" and d.span.file == "--reward" and d.span.col == col
    assert "nothing after it" in d.message


def test_a_syntax_error_in_the_instance_points_into_the_argument():
    d, err = diagnostic(rewardlang.parse_reward_instance, "stand_at(h=0.5", "--reward")
    assert d.code == "E003" and d.span.file == "--reward"
    d, err = diagnostic(rewardlang.parse_reward_instance, "hop + 1", "--reward")
    assert d.code == "E104" and (d.span.col, d.span.end_col) == (1, 8)
    lines = render(d, err.source).splitlines()
    assert lines[0].startswith("--reward:1:1: error[E104]") and lines[1] == "   1 | hop + 1"


def test_with_nominal_checks_the_reward_against_the_spec(compiled):
    d, err = diagnostic(compiled.with_nominal, "crawll", "--reward")
    assert d.code == "E201" and d.hint == "did you mean 'crawl'?" and d.span.file == "--reward"
    d, err = diagnostic(compiled.with_nominal, "run(k=3)", "--reward")
    assert d.code == "E402" and d.span.col == 7
    d, err = diagnostic(compiled.with_nominal, "slow", "--reward")
    assert d.code == "E104"
    d, err = diagnostic(compiled.with_nominal, "unused", "--reward")
    assert d.code == "E701" and render(d, err.source).splitlines()[1] == "   1 | unused"


def test_with_nominal_makes_the_target_the_nominal(compiled):
    target = compiled.with_nominal("run(k=0.5)")
    assert target.spec.nominal.reward == "run" and dict(target.spec.nominal.args) == {"k": 0.5}
    np.testing.assert_array_equal(target.nominal_psi, compiled.psi_of(target.spec.nominal))
    assert not np.array_equal(target.nominal_psi, compiled.nominal_psi)
    np.testing.assert_array_equal(target.family("tasks").members[0], target.nominal_psi)
    assert target.psi_slots == compiled.psi_slots and target.stored == compiled.stored
    assert target.hash != compiled.hash


def test_a_retargeted_spec_logs_the_target_rewards_contributions_and_terms(compiled):
    signals = {"speed": np.array([0.5, 3.0])}
    slow = compiled.term_values(signals)["slow"]
    crawl = compiled.with_nominal("crawl").nominal_contributions(signals)
    assert list(crawl) == ["slow"]
    np.testing.assert_allclose(crawl["slow"], slow ** 2.0)
    halved = compiled.with_nominal("run(k=0.5)")
    np.testing.assert_allclose(halved.term_values(signals)["fast"], 0.5 * signals["speed"])
    np.testing.assert_allclose(halved.nominal_contributions(signals)["fast"], 0.5 * signals["speed"])
    np.testing.assert_allclose(compiled.nominal_contributions(signals)["fast"], signals["speed"])


def test_with_nominal_of_a_parameterized_reward_from_a_shipped_spec():
    compiled = rewardlang.compile(rewardlang.load(HOPPER_STAND))
    target = compiled.with_nominal("stand_at(h=0.45)")
    assert target.psi_of(target.spec.nominal)[1] == pytest.approx(0.45)
    assert set(compiled.with_nominal("hop").nominal_contributions(
        {"height": np.array([1.0]), "speed": np.array([0.0]), "u": np.zeros((1, 4))})) == {"standing", "hopping"}
