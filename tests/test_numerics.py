"""Sound numerics: what would compute nan, inf or an invalid option is an error at its span, for
every parameter value in the declared ranges; what is always defined passes; rewards are scalars."""

import math

import numpy as np
import pytest

import rewardlang
from rewardlang.codegen.tolerance import tolerance
from rewardlang.diagnostics import SpecError
from rewardlang.loader import loads

PREAMBLE = 'env dmc("cheetah", "run")\nsignal speed = physics.speed()\nsignal a = action\n'
FIRST = PREAMBLE.count("\n") + 1  # the line of the first declaration after the preamble


def diagnostics(text: str):
    try:
        return list(loads(PREAMBLE + text, "t.rew").warnings)
    except SpecError as err:
        return err.diagnostics


def found(text: str) -> list[tuple[str, int, int]]:
    return [(d.code, d.span.line - FIRST + 1, d.span.col) for d in diagnostics(text)]


REJECTED = [
    # (spec after the preamble, code, line, col): line 1 is the first line after the preamble
    ("term t = speed + (inf - inf)\nreward r = sum(t, a[0])", "E504", 1, 19),
    ("term t = tolerance(speed, bounds=(0 * inf, 1), margin=1)\nreward r = sum(t, a[0])", "E504", 1, 35),
    ("term t = speed * 10 ^ 400\nreward r = sum(t, a[0])", "E504", 1, 18),
    ("term t = speed / 0\nreward r = sum(t, a[0])", "E505", 1, 18),
    ("term t = speed * 0 ^ -1\nreward r = sum(t, a[0])", "E505", 1, 18),
    ("param k = 1 / 0 in [0, 1]\nreward r = sum(k * speed, a[0])", "E505", 1, 11),
    ("param k = 1 in [0, 1] \nterm t = k * inf\nreward r = sum(t, a[0])", "E504", 2, 10),
    ("param k = 1e39 in [0, 1e39]\nreward r = sum(k * speed, a[0])", "E108", 1, 23),
    ("param k = 1 in [0, 3.5e38]\nreward r = sum(k * speed, a[0])", "E108", 1, 20),
    ("reward r(h: real in [-1e39, 1] = 0) = h * speed + a[0]", "E108", 1, 22),
    ("term t = clip(speed, 2, 1)\nreward r = sum(t, a[0])", "E306", 1, 10),
    ("param p = 1 in [0, 2]\nterm t = clip(speed, p, 1.5)\nreward r = sum(t, a[0])", "E306", 2, 10),
    ("reward r(p: real in [-1, 1] = 1) = tolerance(speed, bounds=(1 - p*p, 0.5)) + a[0]", "E306", 1, 60),
    ("reward r(m: real in [-1, 1] = 1) = tolerance(speed, margin=m * m - 0.25) + a[0]", "E307", 1, 60),
    ("reward r(v: real in [0, 1] = 0.5) = tolerance(speed, margin=1, value_at_margin=v) + a[0]",
     "E307", 1, 80),
    ("term t = tolerance(speed, bounds=(inf, inf))\nreward r = sum(t, a[0])", "E306", 1, 34),
    ("term t = tolerance(speed, margin=inf)\nreward r = sum(t, a[0])", "E307", 1, 34),
    ("reward r = sum(speed, a[0])\nfamily f = perturb(r, loguniform(1, 1))", "E604", 2, 23),
    ("reward r = sum(speed, a[0])\nfamily f = perturb(r, lognormal(0))", "E604", 2, 23),
    ("reward r = sum(speed, a[0])\nfamily f = perturb(r, loguniform(0, 2))", "E604", 2, 23),
    ("reward r(h: real in [0, 1] = 0.5) = h * speed + a[0]\nfamily f = sample(r, h ~ uniform(0.5, 0.5))",
     "E604", 2, 26),
    ("reward r(h: real in [0.1, 1] = 0.5) = h * speed + a[0]\nfamily f = sample(r, h ~ loguniform(0.5, 0.5))",
     "E604", 2, 26),
    ("term small = tolerance(a, margin=1)\nreward r = prod(small ^ 1.0)", "E302", 2, 17),
    ("term small = tolerance(a, margin=1)\nreward r = prod(speed ^ 2, small)", "E302", 2, 12),
    ("reward r = sum(a ^ 2)", "E302", 1, 16),
    ("term t = speed * 1e39\nreward r = sum(t, a[0])", "E504", 1, 18),
    ("term t = speed * (1e20 * 1e20)\nreward r = sum(t, a[0])", "E504", 1, 19),
    ("term t = speed + exp(100)\nreward r = sum(t, a[0])", "E504", 1, 18),
    ("reward r(k: real in [1, 10] = 1) = 1e38 * k * speed + a[0]", "E504", 1, 36),
    ("reward r = sum(1e38 * speed, a[0])\nfamily f = perturb(r, loguniform(0.5, 4))", "E504", 1, 16),
    ("term t = tolerance(speed, bounds=(1e39, inf))\nreward r = sum(t, a[0])", "E504", 1, 35),
    ("reward r(k: real in [1, 10] = 1) = tolerance(speed, margin=1e38 * k) + a[0]", "E504", 1, 60),
    ("term t = speed + 0 / 0\nreward r = sum(t, a[0])", "E505", 1, 22),
    ("reward r(q: real in [-1, 1] = 1) = tolerance(speed, margin=(0 / q) ^ 2) + a[0]", "E505", 1, 61),
    ("reward r(k: real in [0, 2] = 1) = sqrt(k - k * k) + a[0]", "E501", 1, 40),
    ("term t = speed / 1e-30 ^ 2\nreward r = sum(t, a[0])", "E505", 1, 18),
    ("term t = speed + inf / (3e38 * 0)\nreward r = sum(t, a[0])", "E505", 1, 25),
]


@pytest.mark.parametrize("text, code, line, col", REJECTED, ids=[f"{c}-{i}" for i, (_, c, _, _) in
                                                               enumerate(REJECTED)])
def test_unsound_spec_is_an_error_at_its_span(text, code, line, col):
    assert (code, line, col) in found(text)


def test_inverted_bounds_name_a_parameter_value_that_breaks_them():
    text = "reward r(p: real in [-1, 1] = 1) = tolerance(speed, bounds=(1 - p*p, 0.5)) + a[0]"
    (d,) = [d for d in diagnostics(text) if d.code == "E306"]
    assert "1 > 0.5 with p = 0" in d.message  # every corner (p = -1, p = 1) is fine
    (d,) = [d for d in diagnostics("param p = 1 in [0, 2]\nterm t = clip(speed, p, 1.5)\n"
                                   "reward r = sum(t, a[0])") if d.code == "E306"]
    assert "with p = 2" in d.message


def test_nan_bounds_would_take_tolerance_outside_the_unit_interval():
    """Why `0 * inf` in bounds is an error: with a nan lower bound, tolerance reaches 2."""
    x = np.linspace(-3, 3, 61)
    with np.errstate(invalid="ignore"):
        values = tolerance(np, x, 0 * np.inf, 1.0, 1.0, "linear", 0.1)
    assert values.max() > 1.5


PASSING = [
    "reward r(h: real in [0.3, 0.7] = 0.5) = tolerance(speed, bounds=(h - 0.1, h + 0.1)) + a[0]",
    "reward r(h: real in [0, 1] = 0.5) = tolerance(speed, bounds=(h * h, h * h), margin=0.1) + a[0]",
    "reward r(h: real in [0, 1] = 0.5) = tolerance(speed, bounds=(h * h - 1, 2 - h), margin=1) + a[0]",
    'term t = tolerance(speed, bounds=(2, inf), margin=1, sigmoid="linear", value_at_margin=0)\n'
    "reward r = sum(t, a[0])",
    "term t = tolerance(speed, bounds=(-inf, inf))\nreward r = sum(t, a[0])",
    "param p = 1 in [0, 1]\nterm t = clip(speed, p - 1, p)\nreward r = sum(t, a[0])",
    "term t = sqrt(speed * speed) + sqrt((speed - 1) ^ 2) + sqrt((a[0] + 1) * (a[0] + 1))\n"
    "reward r = sum(t, a[0])",
    "term t = (1 + speed * speed) * inf\nreward r = sum(a[0], t)",
    "param k = 3e38 in [0, 3.4e38]\nreward r = sum(k * a[0], speed)",
    "reward r(v: real in [0, 12] = 3) = tolerance(speed, bounds=(v - 0.1 * v * v / 12, v), margin=1) + a[0]",
    "reward r(p: real in [0, 1] = 0.5) = tolerance(speed, margin=p * p - p * p * p) + a[0]",
    "reward r(p: real in [0, 1] = 0.5) = clip(speed, p * p, p) + a[0]",
    "reward r(p: real in [0, 4] = 1) = clip(speed, sqrt(p), 1 + p / 2) + a[0]",
    "reward r(k: real in [1, 3] = 1) = 1e38 * k * speed + a[0]",
    "reward r = sum(1e38 * speed, a[0])\nfamily f = perturb(r, loguniform(0.5, 2))",
    "reward r(k: real in [0, 1] = 1) = log(k * k + 1 - k) + sqrt(k - k * k) + (k - k * k) ^ 0.5 + a[0]",
]


@pytest.mark.parametrize("text", PASSING)
def test_always_defined_spec_passes(text):
    assert not [d for d in diagnostics(text) if d.is_error]


def test_a_proven_interval_beyond_float32_is_unbounded():
    """The reward runs in float32: a value that reaches 6e38 is inf there, not a finite bound."""
    spec = loads(PREAMBLE + "reward r = sum(2, a[0] * 3e38 + 3e38)")
    assert spec.rewards["r"].interval == (2.0, math.inf)
    spec = loads(PREAMBLE + "reward r = sum(speed, (2 <= 0.5) * where(a[0] > 0, inf, a[0]))")
    assert spec.rewards["r"].interval == (-math.inf, math.inf)  # 0 * inf is nan


@pytest.mark.parametrize("call, code", [("log(0)", "E502"), ("log(-1)", "E502"), ("sqrt(-1)", "E501"),
                                        ("(-1) ^ 0.5", "E503"), ("0 ^ -1", "E505"), ("1 / 0", "E505")])
def test_an_undefined_constant_is_one_error(call, code):
    assert [c for c, _, _ in found(f"term t = speed + {call}\nreward r = sum(t, a[0])")] == [code]


def test_a_condition_no_proof_decides_is_an_error_naming_the_region():
    text = ("reward r(p: real in [0, 10] = 1) = tolerance(speed, bounds=(sin(p) * sin(p) + cos(p) * cos(p)"
            " - 1e-9, 1)) + a[0]")
    (d,) = [d for d in diagnostics(text) if d.is_error]
    assert d.code == "E306" and "could not be proven otherwise for p in [" in d.message


def test_a_condition_is_tested_at_every_float32_value_it_cannot_prove():
    """A failure at one float32 value, which no midpoint hits, is found by enumeration."""
    from rewardlang import ast
    from rewardlang.check.intervals import counterexample

    target = float(np.float32(0.3))
    p = ast.Name("p")
    square = ast.BinOp("*", p, p)
    found = counterexample([square], {"p": (0.0, 1.0)}, lambda v: v != target * target,
                           lambda I: not I(square)[0] <= target * target <= I(square)[1])
    assert found == {"p": target}


@pytest.mark.parametrize("square", ["speed * speed", "0.5 * speed * speed", "speed * 2 * speed",
                                    "(speed - 1) ^ 2 * 3", "speed * speed * speed * speed"])
def test_a_square_is_nonnegative(square):
    spec = loads(PREAMBLE + f"term t = {square}\nterm s = sqrt(t)\nreward r = sum(s, a[0])")
    assert spec.terms["t"].interval == (0.0, math.inf)
    assert ("E501", 2, 15) in found("term t = speed * speed * speed\nterm s = sqrt(t)\nreward r = sum(s, a[0])")


def test_tiny_grid_steps_count_with_a_relative_tolerance():
    spec = loads(PREAMBLE + "reward r(h: real in [0, 1] = 1e-13) = tolerance(speed, bounds=(h, h), margin=1)"
                 " + a[0]\nfamily g = grid(r, h = 1e-13 .. 1e-12 step 1e-13)")
    values = spec.families["g"].kind.axes[0][1]
    assert len(values) == 10 and values[0] == 1e-13 and values[-1] == 1e-12


def test_negative_fractional_power_of_a_possible_zero_warns():
    assert ("W501", 1, 10) in found("term t = abs(speed) ^ -0.5\nreward r = sum(t, a[0])")
    assert ("W501", 1, 10) not in found("term t = (abs(speed) + 1) ^ -0.5\nreward r = sum(t, a[0])")


def test_an_unknown_signal_range_hint_says_how_to_declare_one():
    (d,) = [d for d in diagnostics("term t = sqrt(speed - 1)\nreward r = sum(t, a[0])") if d.code == "E501"]
    assert "signal speed = ... in [lo, hi]" in d.hint
    text = "term up = (1 + speed) / 2\nreward r = prod(up ^ 1.0)\nfamily f = perturb(r, loguniform(0.5, 2))"
    (d,) = [d for d in diagnostics(text) if d.code == "E603"]
    assert "signal speed = ... in [lo, hi]" in d.hint
    declared = PREAMBLE.replace("physics.speed()", "physics.speed() in [-1, 1]")
    assert loads(declared + text.replace("(1 + speed)", "(1 + speed) + 0 * a[0]")).families


def test_identical_members_warn_at_check():
    text = ("reward r(h: real in [0, 1] = 0.5) = tolerance(speed, bounds=(h, h), margin=1) + a[0]\n"
            "family s = set(r(h=0.2), r(0.2))\nfamily g = grid(r, h in [0.5, 0.2, 0.5])")
    assert [(c, line) for c, line, _ in found(text) if c == "W701"] == [("W701", 2), ("W701", 3)]


def test_spec_at_the_float32_edge_compiles_to_finite_agreeing_rewards():
    """A spec these rules accept (a param near the float32 limit, a square under sqrt) runs."""
    spec = loads(PREAMBLE + "param k = 3e38 in [0, 3.4e38]\nterm t = sqrt(speed * speed)\n"
                 "reward r = sum(t, -1e-38 * k * a[0])")
    c = rewardlang.compile(spec)
    rng = np.random.default_rng(0)
    stored = c.store({"speed": rng.normal(size=32), "a": rng.uniform(-1, 1, (32, 6))})
    psi = np.broadcast_to(c.nominal_psi, (32, c.psi_size))
    r_np, r_jax = c.reward_np(psi, stored), np.asarray(c.reward(psi, stored))
    assert np.isfinite(r_np).all() and np.isfinite(r_jax).all()
    np.testing.assert_allclose(r_jax, r_np, rtol=1e-5, atol=1e-5)
