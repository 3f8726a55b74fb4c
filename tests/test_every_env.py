"""`check` on every registered gymnasium id and every dm_control task: a clean result or a clean
diagnostic, never any other exception. Each env is made once (the bindings cache it)."""

import gymnasium
import pytest

import rewardlang
from rewardlang.bindings.dmc import suite_module
from rewardlang.diagnostics import SpecError

GYM_IDS = sorted(gymnasium.registry)


def outcome(env_line: str, signals: str) -> list:
    """The error diagnostics of checking a spec over `env_line` (empty if it checks)."""
    text = f"{env_line}\n{signals}\nterm t = sum(a) + sum(o)\nreward r = sum(1.0 * t)\n"
    try:
        rewardlang.loads(text, "every.rew")
    except SpecError as err:
        return [d for d in err.diagnostics if d.is_error]
    return []


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # gymnasium: "v4 is out of date"
@pytest.mark.parametrize("env_id", GYM_IDS)
def test_every_gymnasium_env_checks_or_fails_at_the_env_line(env_id):
    errors = outcome(f'env gym("{env_id}")', "signal a = action\nsignal o = obs")
    for d in errors:
        assert d.span.line == 1 and d.code in ("E801", "E808") and d.hint is not None or d.code == "E805", d
    if env_id in ("CartPole-v1", "Pendulum-v1", "Taxi-v4", "Blackjack-v1", "phys2d/CartPole-v1",
                  "tabular/Blackjack-v0", "HalfCheetah-v5"):
        assert errors == []


@pytest.mark.parametrize("domain, task", sorted(suite_module().ALL_TASKS))
def test_every_dm_control_task_checks_or_fails_at_the_env_line(domain, task):
    errors = outcome(f'env dmc("{domain}", "{task}")', "signal a = action\nsignal o = obs")
    assert all(d.span.line == 1 and d.code == "E808" and d.hint for d in errors), errors
    if (domain, task) != ("quadruped", "escape"):  # it renders a heightfield: needs OpenGL
        assert errors == []
