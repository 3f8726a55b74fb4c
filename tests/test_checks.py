"""Static checks: the checked Spec of valid files, and one diagnostic per error class at its place."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from rewardlang.cli import app
from rewardlang.diagnostics import SpecError
from rewardlang.loader import load, loads
from rewardlang.spec import Distribution, GridFamily, PerturbFamily, RewardInstance, SampleFamily, SetFamily

SPECS = Path(__file__).parent / "specs"
DESIGN_EXAMPLE = SPECS / "design_example.rew"
BROKEN = sorted((SPECS / "errors").glob("*.rew"))

PREAMBLE = """
signal height = physics.height()
signal speed  = physics.speed()
term standing = tolerance(height, bounds=(0.6, 2.0))
"""


def diagnostics(text: str):
    """Every diagnostic of a spec (errors raise; warnings ride on the Spec)."""
    try:
        return list(loads(text, "t.rew").warnings)
    except SpecError as err:
        return err.diagnostics


def codes(text: str) -> list[str]:
    return [d.code for d in diagnostics(text)]


# --- the DESIGN.md example -------------------------------------------------------------------


@pytest.fixture(scope="module")
def design():
    return load(DESIGN_EXAMPLE)


def test_design_example_checks_with_only_unused_warnings(design):
    assert sorted((w.code, w.span.line) for w in design.warnings) == [("W201", 13), ("W201", 23)]
    assert design.env.kind == "dmc" and design.env.args == ("hopper", "hop")
    assert list(design.signals) == ["height", "speed", "u"]
    assert design.nominal == RewardInstance("hop")


def test_design_example_shapes_and_intervals_come_from_the_env(design):
    assert design.signals["height"].shape == () and design.signals["u"].shape == (4,)
    assert {n: (t.shape, t.interval) for n, t in design.terms.items()} == {
        "standing": ((), (0.0, 1.0)),
        "hopping": ((), (0.0, 1.0)),
        "effort": ((), (0.0, 4.0)),  # four actions in [-1, 1]
    }
    assert design.rewards["hop"].interval == (0.0, 1.0)


def test_design_example_families_are_reduced(design):
    fams = {n: f.kind for n, f in design.families.items()}
    assert fams["prc"] == PerturbFamily("hop", "loguniform", 0.25, 4.0, 0.0, True, 1024)
    assert fams["height"] == GridFamily(
        "stand_at", (("h", (0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7)),)
    )
    assert fams["tasks"] == SetFamily((RewardInstance("hop"), RewardInstance("stand_at", (("h", 0.5),))))


def test_design_example_prod_has_exponent_slots(design):
    combo = design.rewards["hop"].combination
    assert combo.kind == "prod"
    assert [(s.coefficient, s.body.id, s.interval) for s in combo.slots] == [
        (1.0, "standing", (0.0, 1.0)),
        (1.0, "hopping", (0.0, 1.0)),
    ]
    assert design.rewards["stand_at"].combination is None


# --- one broken spec per error class ---------------------------------------------------------


@pytest.mark.parametrize("path", BROKEN, ids=[p.stem for p in BROKEN])
def test_broken_spec_reports_its_code_at_its_place(path):
    code, line, col = re.match(r"# expect: (\w+) at (\d+):(\d+)", path.read_text()).groups()
    try:
        found = list(load(path).warnings)
    except SpecError as err:
        found = err.diagnostics
    assert (code, int(line), int(col)) in [(d.code, d.span.line, d.span.col) for d in found]
    assert all(d.span.file == str(path) for d in found if not d.code.startswith("E8"))


def test_every_documented_code_has_a_broken_spec():
    import rewardlang.diagnostics as diagnostics_module

    documented = set(re.findall(r"^\| ([EW]\d{3}) \|", diagnostics_module.__doc__, re.M))
    covered = {p.stem.split("_")[0] for p in BROKEN}
    # E004 (deep nesting) is tested in test_parser.py; the E7xx codes come from `compile`
    # and E806/E807 from the gymnasium wrapper, not from `load`.
    assert documented - covered == {"E004", "E701", "E702", "E703", "E806", "E807"}


# --- coefficient slots -----------------------------------------------------------------------


def slots_of(reward: str):
    spec = loads(PREAMBLE + "param k = 1 in [0, 2]\nsignal v = obs\n" + reward)
    combo = spec.rewards["r"].combination
    return combo and (combo.kind, [s.coefficient for s in combo.slots])


def test_sum_weights_and_prod_exponents():
    assert slots_of("reward r = sum(standing, -0.1 * speed, speed * 2, -standing, speed / 4)") == (
        "sum",
        [1.0, -0.1, 2.0, -1.0, 0.25],
    )
    assert slots_of("reward r = prod(standing ^ 2, standing)") == ("prod", [2.0, 1.0])
    assert slots_of("reward r = sum(k * standing, (0.5 * 3) * speed, 1 / 4 * speed)") == (
        "sum",
        [1.0, 1.5, 0.25],
    )
    assert slots_of("reward r = prod(standing ^ k, standing ^ (1 / 2))") == ("prod", [1.0, 0.5])
    assert slots_of("reward r = sum(k)") == ("sum", [1.0])
    assert slots_of("reward r = sum(standing)") is None  # one argument of unknown shape may be a vector


def test_reductions_and_other_top_levels_have_no_slots():
    assert slots_of("reward r = sum([1, 2] * standing)") is None
    assert slots_of("reward r = standing + speed") is None
    assert "E602" in codes(PREAMBLE + "reward r = 2 * standing\nfamily f = perturb(r, lognormal(0.5))")


# --- types and shapes ------------------------------------------------------------------------


def test_min_max_reduce_one_argument_and_combine_several():
    spec = loads(PREAMBLE + "term a = max([1, -2])\nterm b = min([1, -2], 0)\nreward r = sum(a, sum(b))")
    assert spec.terms["a"].shape == () and spec.terms["a"].interval == (-2.0, 1.0)
    assert spec.terms["b"].shape == (2,) and spec.terms["b"].interval == (-2.0, 0.0)


def test_broadcasting_and_reduction_shapes():
    spec = loads(
        PREAMBLE
        + "term v = [1, 2, 3] * standing + 1\nterm n = norm(v)\nterm m = mean(v[1:])\nreward r = sum(n, m)"
    )
    assert spec.terms["v"].shape is None  # standing reads a signal of unknown shape
    assert spec.terms["n"].shape == () and spec.terms["m"].shape == ()
    assert "E310" in codes(PREAMBLE + "term a = standing[0]\nterm b = sum([1, 2])[0]\nreward r = sum(a, b)")


def test_unknown_names_suggest_the_closest_visible_name():
    (d,) = [d for d in diagnostics(PREAMBLE + "reward r(hh: real in [0, 1]) = standin * h") if d.is_error][:1]
    assert (d.code, d.hint) == ("E201", "did you mean 'standing'?")


def test_independent_errors_are_reported_together():
    text = "param k = 5 in [0, 1]\nterm t = kk\nterm u = tt\nreward r = sum(t, u)\n"
    assert [(d.code, d.span.line) for d in diagnostics(text)] == [("E402", 1), ("E201", 2), ("E201", 3)]


def test_names_out_of_reach_say_where_they_live():
    text = PREAMBLE + "reward r(h: real in [0, 1] = 0.5) = h * standing\nfamily g = set(r)\nterm t = {}\n"
    hints = [d.hint for d in diagnostics(text.format("h * g")) if d.code == "E201"]
    assert hints == [
        "'h' is a parameter of reward 'r' and is visible only there",
        "'g' is a family; expressions read signals, terms and params",
    ]


def test_unused_reward_parameter_is_a_warning():
    spec = loads(PREAMBLE + "reward r(h: real in [0, 1] = 0.5) = sum(standing)")
    assert [(w.code, w.span.col) for w in spec.warnings if "'h'" in w.message] == [("W201", 10)]


def test_reward_parameters_may_not_shadow_globals():
    assert "E202" in codes(PREAMBLE + "reward r(standing: real in [0, 1]) = standing")


# --- intervals -------------------------------------------------------------------------------


def interval(expr: str, extra: str = ""):
    spec = loads(PREAMBLE + extra + f"term t = {expr}\nreward r = sum(t)")
    return spec.terms["t"].interval


def test_interval_facts():
    assert interval("(speed - 1) ^ 2") == (0.0, math.inf)
    assert interval("abs(speed) + exp(speed)") == (0.0, math.inf)
    assert interval("2 * standing - 1") == (-1.0, 1.0)
    assert interval("standing ^ 3") == (0.0, 1.0)
    assert interval("clip(speed, -1, 2)") == (-1.0, 2.0)
    assert interval("where(speed > 0, standing, 3)") == (0.0, 3.0)
    assert interval("sqrt(standing) * log(1 + standing)") == (0.0, math.log(2))
    assert interval("tanh(speed)") == (-1.0, 1.0)
    assert interval("k * standing", "param k = 1 in [0.5, 2]\n") == (0.0, 2.0)


def test_where_narrows_a_compared_name_in_each_branch():
    assert interval("where(speed > 0, log(speed), sqrt(-speed))")[1] == math.inf  # no E501, no E502
    assert interval("where(0 <= speed, sqrt(speed), 0)") == (0.0, math.inf)
    assert interval("where(speed < 1, 1, speed)") == (1.0, math.inf)
    assert "E501" in codes(PREAMBLE + "term t = where(speed > -1, sqrt(speed), 0)\nreward r = sum(t)")


def test_declared_signal_ranges_bound_the_analysis():
    text = "signal c = physics.pole_angle_cosine() in [-1, 1]\nterm up = mean((c + 1) / 2)\nreward r = prod(up ^ 1.0)\nfamily f = perturb(r, loguniform(0.25, 4.0))\n"
    spec = loads(text)
    assert spec.signals["c"].range == (-1.0, 1.0)
    assert spec.terms["up"].interval == (0.0, 1.0)
    assert "E603" in codes(text.replace(" in [-1, 1]", ""))


def test_division_by_possible_zero_is_a_warning_only():
    spec = loads(PREAMBLE + "term t = standing / speed\nreward r = sum(t)")
    assert [w.code for w in spec.warnings] == ["W501"]
    assert spec.terms["t"].interval == (-math.inf, math.inf)
    assert interval("standing / (1 + standing)") == (0.0, 1.0)


def test_integer_powers_of_negative_values_are_fine_but_perturbed_ones_are_not():
    assert interval("speed ^ 2") == (0.0, math.inf)
    text = (
        PREAMBLE
        + "term signed = speed ^ 3\nreward r = prod(signed ^ 2, standing)\nfamily f = perturb(r, lognormal(0.5))"
    )
    assert "E603" in codes(text)
    assert "E603" not in codes(text.replace("perturb(r, lognormal(0.5))", "set(r)"))


# --- tolerance options and parameter corners -------------------------------------------------


def test_parameterized_bounds_are_checked_at_every_corner():
    ok = (
        PREAMBLE
        + "reward r(h: real in [0.3, 0.7]) = tolerance(height, bounds=(h - 0.1, h + 0.1))\nnominal r(h=0.5)"
    )
    assert loads(ok).nominal == RewardInstance("r", (("h", 0.5),))
    bad = PREAMBLE + "reward r(h: real in [0, 1]) = tolerance(height, bounds=(h, 0.5))\nnominal r(h=0.2)"
    (d,) = [d for d in diagnostics(bad) if d.is_error]
    assert d.code == "E306" and "with h = 1" in d.message


def test_value_at_margin_depends_on_the_sigmoid():
    base = (
        PREAMBLE + 'term t = tolerance(speed, margin=1, value_at_margin=0, sigmoid="{}")\nreward r = sum(t)'
    )
    assert "E307" not in codes(base.format("linear"))
    assert "E307" in codes(base.format("gaussian"))


# --- families --------------------------------------------------------------------------------

STAND_AT = (
    PREAMBLE
    + "param k = 1 in [0.5, 2]\nreward r(h: real in [0.3, 0.7] = 0.5) = k * tolerance(height, bounds=(h, h), margin=0.1)\n"
)


def test_grid_axes_may_name_global_params():
    spec = loads(STAND_AT + "family g = grid(r, h in [0.3, 0.7], k = 0.5 .. 2 step 0.5)")
    assert spec.families["g"].kind == GridFamily("r", (("h", (0.3, 0.7)), ("k", (0.5, 1.0, 1.5, 2.0))))


def test_grid_over_the_nominal_must_contain_it():
    assert "E605" in codes(STAND_AT + "family g = grid(r, h = 0.6 .. 0.7 step 0.05)")
    assert "E402" in codes(STAND_AT + "family g = grid(r, h in [0.3, 0.9])")


def test_sample_family_and_its_support():
    spec = loads(STAND_AT + "family s = sample(r, h ~ uniform(0.4, 0.6), k ~ loguniform(0.5, 2))")
    assert spec.families["s"].kind == SampleFamily(
        "r", (("h", Distribution("uniform", (0.4, 0.6))), ("k", Distribution("loguniform", (0.5, 2.0))))
    )
    assert "E402" in codes(STAND_AT + "family s = sample(r, h ~ normal(0.5, 0.1))")
    assert "E605" in codes(STAND_AT + "family s = sample(r, h ~ uniform(0.6, 0.7))")
    assert "E604" in codes(STAND_AT + "family s = sample(r, h ~ uniform(0.7, 0.6))")


def test_perturb_options():
    spec = loads(
        PREAMBLE + "reward r = sum(standing, -0.1 * speed)\nfamily p = perturb(r, lognormal(0.3), size=8)"
    )
    assert spec.families["p"].kind == PerturbFamily("r", "lognormal", 0.0, math.inf, 0.3, False, 8)
    base = PREAMBLE + "reward r = sum(standing, -0.1 * speed)\nfamily p = perturb(r, {})"
    assert "E606" in codes(base.format("lognormal(0.3), stratified"))
    assert "E606" in codes(base.format("loguniform(0.25, 4), size=0.5"))
    assert "E606" in codes(base.format("loguniform(0.25, 4), sizes=4"))
    assert "E604" in codes(base.format("lognormal(-1)"))
    assert "E606" in codes(base.format("lognormal(0.3), size=2, size=3"))
    assert "E606" in codes(base.format("lognormal(0.3), lognormal(0.2)"))


def test_set_members_bind_parameters_with_defaults():
    spec = loads(STAND_AT + "family s = set(r, r(0.3), r(h=0.7, k=2))")
    assert [m.args for m in spec.families["s"].kind.members] == [
        (("h", 0.5),),
        (("h", 0.3),),
        (("h", 0.7), ("k", 2.0)),
    ]
    assert "E402" in codes(STAND_AT + "family s = set(r(h=0.9))")
    assert "E404" in codes(STAND_AT + "family s = set(r(hh=0.5))")


def test_single_reward_is_the_implicit_nominal():
    assert loads(PREAMBLE + "reward r = sum(standing)").nominal == RewardInstance("r")
    assert "E102" in codes(PREAMBLE)


# --- the check command -----------------------------------------------------------------------


def test_check_command_exit_codes_and_output(tmp_path):
    runner = CliRunner()
    ok = runner.invoke(app, ["check", str(DESIGN_EXAMPLE), "--ranges"])
    assert ok.exit_code == 0, ok.output
    assert "proven range" in ok.stdout and "effort" in ok.stdout
    broken = SPECS / "errors" / "E201_unknown_name.rew"
    bad = runner.invoke(app, ["check", str(broken)])
    assert bad.exit_code == 1
    assert f"{broken}:5:22: error[E201]: unknown name 'heigth'" in bad.stderr
    assert "did you mean 'height'?" in bad.stderr
    missing = runner.invoke(app, ["check", str(tmp_path / "nope.rew")])
    assert missing.exit_code == 2


def test_check_json_is_machine_readable():
    runner = CliRunner()
    bad = runner.invoke(app, ["check", str(SPECS / "errors" / "E306_bounds_inverted.rew"), "--json"])
    assert bad.exit_code == 1
    report = json.loads(bad.stdout)
    assert report["ok"] is False
    assert [(d["code"], d["line"], d["col"]) for d in report["diagnostics"]] == [("E306", 5, 36)]
    ok = runner.invoke(app, ["check", str(DESIGN_EXAMPLE), "--json", "--ranges"])
    report = json.loads(ok.stdout)
    assert report["ok"] is True and {d["code"] for d in report["diagnostics"]} == {"W201"}
    assert report["ranges"]["terms"]["hopping"]["interval"] == [0.0, 1.0]
    assert report["ranges"]["signals"]["u"] == {"shape": [4], "declared": None}


def test_console_script_exit_code_for_a_spec_error():
    broken = SPECS / "errors" / "E501_sqrt_negative.rew"
    proc = subprocess.run(
        [str(Path(sys.executable).with_name("rewardlang")), "check", str(broken)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert "error[E501]" in proc.stderr and "Traceback" not in proc.stderr
