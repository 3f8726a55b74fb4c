"""`rewardlang validate`: the report's figures, exit codes, JSON and the heatmap."""

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from rewardlang.cli import app
from rewardlang.commands.validate import run_validate

SPECS = Path(__file__).parent.parent / "specs"
CHEETAH = (SPECS / "dmc" / "cheetah_run.rew").read_text()


def validate_json(path, capsys, steps=300):
    code = run_validate(path, steps=steps, seed=0, as_json=True)
    return code, json.loads(capsys.readouterr().out)


def test_shipped_spec_report(capsys):
    code, report = validate_json(SPECS / "dmc" / "cheetah_run.rew", capsys)
    assert code == 0 and report["ok"]
    assert report["max_abs_error"] <= 1e-5 and report["steps"] == 300
    (term,) = report["terms"]
    assert term["name"] == "running" and term["static"] == [0.0, 1.0]
    assert 0 <= term["min"] <= term["max"] <= 1
    prc, speeds = report["families"]
    assert (prc["kind"], prc["size"], prc["evaluated"]) == ("perturb", 1024, 1025)
    assert "members" not in prc  # summarized, not listed
    assert [m["label"] for m in speeds["members"]][:2] == ["nominal", "run_at(v=0)"]
    # slow random running: the far targets are all zero on the data, hence identical
    assert any("run_at(v=12)" in group for group in speeds["duplicates"])


def test_gym_spec_and_heatmap(capsys, tmp_path):
    plot = tmp_path / "corr.png"
    assert run_validate(SPECS / "gym" / "hopper.rew", steps=300, plot=plot) == 0
    assert "max |spec - env|" in capsys.readouterr().out
    assert plot.read_bytes()[:4] == b"\x89PNG"


def test_mismatch_exits_1(tmp_path, capsys):
    wrong = tmp_path / "cheetah_wrong.rew"
    wrong.write_text(CHEETAH.replace("margin=10, value_at_margin=0", "margin=5, value_at_margin=0", 1))
    code, report = validate_json(wrong, capsys)
    assert code == 1 and report["max_abs_error"] > 1e-5


def test_a_custom_nominal_reports_its_difference_and_passes(tmp_path, capsys):
    """`nominal r custom`: the difference from the env's reward is reported, not a failure; every
    other check still is (a declared range the env leaves fails a custom spec too)."""
    custom = tmp_path / "custom.rew"
    custom.write_text(CHEETAH.replace("margin=10, value_at_margin=0", "margin=5, value_at_margin=0", 1)
                      .replace("nominal run\n", "nominal run custom   # our own margin\n"))
    code, report = validate_json(custom, capsys)
    assert code == 0 and report["ok"] and report["nominal_custom"] and report["max_abs_error"] > 1e-5
    result = CliRunner().invoke(app, ["validate", str(custom), "--steps", "100"])
    assert result.exit_code == 0 and "custom: reported, not judged" in result.output
    ranged = tmp_path / "ranged.rew"
    ranged.write_text(custom.read_text().replace("signal speed = physics.speed()",
                                                 "signal speed = physics.speed() in [5, 6]"))
    assert validate_json(ranged, capsys)[0] == 1


def test_nonfinite_member_exits_1(tmp_path, capsys):
    spec = tmp_path / "nan.rew"
    spec.write_text(CHEETAH + "\nterm ratio = running / running\nreward odd = sum(1.0 * ratio)\n"
                    "family extra = set(run, odd)\n")
    code, report = validate_json(spec, capsys)
    assert code == 1 and report["max_abs_error"] <= 1e-5
    assert report["families"][-1]["nonfinite_members"] == 1


def test_cli_constant_term_warning(tmp_path):
    spec = tmp_path / "const.rew"
    spec.write_text(CHEETAH + "\nterm always = tolerance(speed, bounds=(-100, 100))\n"
                    "reward both = prod(running ^ 1.0, always ^ 1.0)\nfamily extra = set(both)\n")
    result = CliRunner().invoke(app, ["validate", str(spec), "--steps", "200"])
    assert result.exit_code == 0
    assert "term 'always' is constant" in result.output


def test_continuous_families_are_sampled(tmp_path, capsys):
    spec = tmp_path / "continuous.rew"
    spec.write_text(CHEETAH + "\nfamily cont = perturb(run, loguniform(0.25, 4.0))\n"
                    "family speeds = sample(run_at, v ~ uniform(0, 12))\n")
    code, report = validate_json(spec, capsys, steps=200)
    cont, speeds = report["families"][-2:]
    assert code == 0
    assert (cont["size"], cont["evaluated"], speeds["kind"]) == (None, 257, "sample")


def test_a_declared_range_the_env_leaves_exits_1(tmp_path, capsys):
    spec = tmp_path / "declared.rew"
    spec.write_text(CHEETAH + "\nsignal slow = physics.speed() in [-0.1, 0.1]\n"
                    "term calm = tolerance(slow, bounds=(0, 0), margin=1)\nreward c = prod(calm ^ 1.0)\n"
                    "family extra = set(c)\n")
    code, report = validate_json(spec, capsys, steps=200)
    (row,) = [s for s in report["signals"] if s["name"] == "slow"]
    assert code == 1 and not report["ok"] and report["max_abs_error"] <= 1e-5
    assert row["declared"] == [-0.1, 0.1] and 0 < row["steps_outside"] <= 200
    assert row["min"] < -0.1 or row["max"] > 0.1
    assert any("left its declared range" in w["message"] for w in report["warnings"])


def test_a_spec_without_an_env_line_checks_but_does_not_validate(tmp_path):
    spec = tmp_path / "noenv.rew"
    spec.write_text("signal a = action\nterm t = tolerance(a, bounds=(0, 1))\nreward r = prod(t ^ 1.0)\n")
    assert CliRunner().invoke(app, ["check", str(spec)]).exit_code == 0
    result = CliRunner().invoke(app, ["validate", str(spec)])
    assert result.exit_code == 1 and isinstance(result.exception, (SystemExit, type(None)))  # no traceback
    assert f"{spec}:1:1: error[E101]: this spec declares no env" in result.output


def test_a_rollout_whose_env_reward_never_moves_says_so(tmp_path, capsys):
    """Random actions keep dm_control's reacher away from its target: the env's reward is 0 on every
    step, and validate says the comparison exercised nothing else."""
    code, report = validate_json(SPECS / "dmc" / "cheetah_run.rew", capsys, steps=300)
    assert not any("every step" in w["message"] for w in report["warnings"])  # cheetah's reward moves
    spec = tmp_path / "still.rew"
    spec.write_text('env dmc("reacher", "easy")\nsignal d = physics.finger_to_target_dist()\n'
                    "term near = tolerance(d, bounds=(0, 0.015))\nreward r = prod(near ^ 1.0)\nnominal r\n")
    code, report = validate_json(spec, capsys, steps=100)
    assert any("env's own reward was 0 on every step" in w["message"] for w in report["warnings"]), report["warnings"]


class _OutsideItsSpace(__import__("gymnasium").Env):
    """An env whose observations leave the Box it declares (from the 5th step on)."""

    def __init__(self):
        import gymnasium

        self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(1, 0.5 * self.t, np.float32), float(action[0]), False, self.t >= 20, {}


def test_an_env_that_leaves_its_own_observation_space_fails_validation(tmp_path, capsys):
    import gymnasium

    gymnasium.register("OutsideItsSpace-v0", entry_point=_OutsideItsSpace)
    spec = tmp_path / "outside.rew"
    spec.write_text('env gym("OutsideItsSpace-v0")\nsignal u = action[0]\nsignal x = obs[0]\n'
                    'term t = u\nterm seen = x\nreward r = sum(1.0 * t, 0.0 * seen)\n')
    code, report = validate_json(spec, capsys, steps=40)
    (x,) = [s for s in report["signals"] if s["name"] == "x"]
    assert code == 1 and x["steps_outside"] > 0 and report["max_abs_error"] <= 1e-5
    assert any("outside its own declared space" in w["hint"] for w in report["warnings"])


def test_random_states_exercise_a_sparse_reward(capsys):
    """cartpole-swingup_sparse is 0 on random-action steps; on random states it is not, and the
    spec still equals the task's reward there."""
    sparse = SPECS / "dmc" / "cartpole_swingup_sparse.rew"
    _, rolled = validate_json(sparse, capsys, steps=200)
    assert rolled["env_reward"]["max"] == 0.0 and any("--states random" in w["hint"] for w in rolled["warnings"])
    code = run_validate(sparse, steps=200, seed=0, as_json=True, states="random")
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["env_reward"]["max"] == 1.0 and report["max_abs_error"] <= 1e-5


def test_random_states_of_a_gym_mujoco_env_and_of_one_without_physics(tmp_path, capsys):
    assert run_validate(SPECS / "gym" / "hopper.rew", steps=100, states="random") == 0
    assert "max |spec - env|" in capsys.readouterr().out
    result = CliRunner().invoke(app, ["validate", str(SPECS / "gym" / "pendulum.rew"), "--states", "random"])
    assert result.exit_code == 2 and "no MuJoCo physics" in result.output


def test_a_perturbation_family_is_not_warned_of_its_own_scale(capsys):
    """cheetah-run's prc raises a tolerance factor near 0 (slow random running) to exponents from
    1/4 to 4: the members' scales differ by orders of magnitude by design, which per-member
    normalization is for (about 200 of its 1024 members are over 100x off the nominal's here)."""
    _, report = validate_json(SPECS / "dmc" / "cheetah_run.rew", capsys, steps=200)
    assert not any("reward scale" in w["message"] and "'prc'" in w["message"] for w in report["warnings"])
