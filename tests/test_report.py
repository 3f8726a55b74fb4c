"""`rewardlang report`: scores, aggregates and steering numbers checked by hand, on one real run and
run directories written with the trainer's own writers (RunDir.write, MetricsWriter)."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import rcrl_backend
import rewardlang
from rewardlang.cli import app
from rcrl_backend import config as config_mod
from rcrl_backend.metrics import MetricsWriter, read_jsonl
from rcrl_backend.report import build
from rcrl_backend.run import RunDir, make_setup

CHEETAH = "specs/dmc/cheetah_run.rew"
HOPPER = "specs/gym/hopper.rew"
HOPPER_STAND = "specs/dmc/hopper_stand.rew"
HOPPER_REF = (18.791, 3226.0)  # the paper's appendix F, Hopper
TINY = {"agent": {"warmup_steps": 100, "critic_width": 64, "actor_width": 32, "batch_size": 32},
        "eval_every": 100, "eval_episodes": 1, "log_every": 100, "checkpoint_every": 200,
        "buffer_capacity": 1000, "max_episode_steps": 50, "eval_at_start": True}
# (task, variant family, seed) -> nominal returns at steps 0, 1000, 2000
RETURNS = {
    ("cheetah", None, 0): [5.0, 200.0, 400.0], ("cheetah", None, 1): [3.0, 150.0, 300.0],
    ("cheetah", None, 2): [8.0, 250.0, 500.0],
    ("cheetah", "prc", 0): [6.0, 300.0, 600.0], ("cheetah", "prc", 1): [4.0, 350.0, 700.0],
    ("cheetah", "prc", 2): [7.0, 100.0, 200.0],
    ("hopper", None, 0): [20.0, 500.0, 1000.0], ("hopper", None, 1): [25.0, 700.0, 1500.0],
    ("hopper", None, 2): [30.0, 400.0, 800.0],
    ("hopper", "prc", 0): [18.0, 900.0, 2000.0], ("hopper", "prc", 1): [22.0, 800.0, 2500.0],
    ("hopper", "prc", 2): [19.0, 1200.0, 3000.0],
}
SPEEDS = [0.1, 0.9, 0.8, 2.9, 4.2]  # behaviour at v = 0..4: ranks 1, 3, 2, 4, 5, so rho = 1 - 6*2/(5*24) = 0.9


@pytest.fixture(scope="module")
def compiled():
    return {name: rewardlang.compile(rewardlang.load(path), seed=0)
            for name, path in (("cheetah", CHEETAH), ("hopper", HOPPER), ("hopper_stand", HOPPER_STAND))}


def _write_run(path: Path, compiled, evals: list[tuple[int, dict]], agent: str = "simbav2",
               preset: str = "cpu-small", agent_over: dict | None = None, **over) -> Path:
    over = config_mod.merge(over, {"agent": agent_over}) if agent_over else over
    setup = make_setup(compiled, config_mod.build(agent, preset, over))  # the config as the trainer keeps it
    RunDir(path).write(setup.cfg, compiled)
    writer = MetricsWriter(path, tensorboard=False)
    for step, record in evals:
        writer.write("eval", step, record)
    writer.close()
    return path


def _sweep(run: Path, family: str, members: list[dict]) -> None:
    (run / "eval").mkdir(exist_ok=True)
    doc = {"run": str(run), "checkpoint": "step_000000002000", "env_steps": 2000, "family": family,
           "conditioning": "member", "episodes": 1, "members": members, "files": []}
    (run / "eval" / f"sweep-{family}.json").write_text(json.dumps(doc))


@pytest.fixture(scope="module")
def hand_runs(tmp_path_factory, compiled):
    """12 runs (cheetah-run and Hopper, baseline and RCRL-PRC, seeds 0-2) with known returns; the
    PRC cheetah runs carry a target_speed sweep (seed 0: member rows; seed 1: `psi` values)."""
    root = tmp_path_factory.mktemp("hand")
    paths = []
    for (task, family, seed), returns in RETURNS.items():
        path = root / f"{task}-{family or 'baseline'}-s{seed}"
        evals = [(1000 * i, {"return": r, "return_std": 0.0, "env_return": r, "length": 1000.0})
                 for i, r in enumerate(returns)]
        paths.append(_write_run(path, compiled[task], evals, family=family, seed=seed))
        if task == "cheetah" and family == "prc" and seed < 2:
            members = [{"member": 0, "label": "nominal", "return": 1.0, "return_std": 0.0, "length": 1000.0,
                        "signal_mean/speed": 3.0}]
            for v, speed in enumerate(SPEEDS):
                entry = {"member": v + 1, "label": f"run_at(v={v})", "return": 100.0 * (v + 1),
                         "return_std": 0.0, "length": 1000.0, "signal_mean/speed": speed if seed == 0 else speed + 1}
                if seed == 1:
                    entry = {**entry, "member": 99, "psi": {"v": float(v)}}  # x from psi, not from a row
                members.append(entry)
            _sweep(path, "target_speed", members)
    return paths


@pytest.fixture(scope="module")
def hand_report(hand_runs, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return build(hand_runs, out, reps=300), out


@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """A real baseline run on cheetah-run (200 env steps, evaluated at 0, 100 and 200) and its
    target_speed sweep under the nominal conditioning (3 members)."""
    out = tmp_path_factory.mktemp("real") / "cheetah-baseline-s0"
    run = rcrl_backend.train(CHEETAH, preset="cpu-small", steps=200, out=out, progress=False, config=TINY)
    run.evaluate("target_speed", episodes=1, members=3)
    return out


def _norm(r, ref):
    return (np.asarray(r) - ref[0]) / (ref[1] - ref[0])


def test_the_score_table_normalizes_by_the_papers_reference_returns(hand_report):
    doc, _ = hand_report
    hopper = doc["tasks"]["hopper"]
    assert tuple(hopper["reference"]) == HOPPER_REF
    assert tuple(doc["tasks"]["cheetah_run"]["reference"]) == (0.0, 1000.0)
    prc = hopper["variants"]["simbav2 rcrl:prc"]
    assert prc["seeds"] == [0, 1, 2]
    assert prc["final"] == pytest.approx([(2000 - 18.791) / (3226 - 18.791), (2500 - 18.791) / (3226 - 18.791),
                                          (3000 - 18.791) / (3226 - 18.791)])
    # AUC: the mean normalized return over the three evaluation points
    assert prc["auc"][0] == pytest.approx(np.mean(_norm([18.0, 900.0, 2000.0], HOPPER_REF)))
    assert doc["tasks"]["cheetah_run"]["variants"]["simbav2 baseline"]["auc"][2] == pytest.approx((8 + 250 + 500) / 3000)


def test_variants_are_the_family_and_the_seeds_are_replicates(hand_report):
    doc, out = hand_report
    assert doc["variants"] == ["simbav2 baseline", "simbav2 rcrl:prc"]
    assert doc["variant_fields"] == []  # alpha differs (1 for a baseline) but never within a variant
    text = (out / "report.md").read_text()
    assert "Seeds are the replicates" in text and "| simbav2 rcrl:prc | 2 | 3 |" in text


def test_iqm_mean_median_and_optimality_gap_match_a_hand_computation(hand_report):
    doc, _ = hand_report
    final = {k: (r[-1] / 1000 if t == "cheetah" else (r[-1] - HOPPER_REF[0]) / (HOPPER_REF[1] - HOPPER_REF[0]))
             for k, r in RETURNS.items() for t in [k[0]]}
    scores = sorted(v for (t, f, s), v in final.items() if f == "prc")
    per_task = [np.mean([v for (t, f, s), v in final.items() if f == "prc" and t == task]) for task in ("cheetah", "hopper")]
    got = doc["aggregates"]["final"]["simbav2 rcrl:prc"]["metrics"]
    assert got["IQM"]["point"] == pytest.approx(np.mean(scores[1:5]))  # 6 scores: drop the lowest and highest
    assert got["mean"]["point"] == pytest.approx(np.mean(per_task))
    assert got["median"]["point"] == pytest.approx(np.median(per_task))
    assert got["optimality gap"]["point"] == pytest.approx(1 - np.mean(np.minimum(scores, 1)))
    for m in got.values():
        low, high = m["ci95"]
        assert min(scores) - 1e-9 <= low <= m["point"] <= high <= max(scores) + 1e-9
    assert got["IQM"]["ci95"][1] > got["IQM"]["ci95"][0]  # runs differ: the interval has width


def test_the_performance_profile_is_the_fraction_of_runs_above_tau(hand_report):
    doc, _ = hand_report
    taus = np.array(doc["profiles"]["taus"])
    frac = np.array(doc["profiles"]["variants"]["simbav2 baseline"]["fraction"])
    baseline = [0.4, 0.3, 0.5] + list(_norm([1000.0, 1500.0, 800.0], HOPPER_REF))
    i = int(np.searchsorted(taus, 0.35))
    assert frac[i] == pytest.approx(np.mean(np.array(baseline) > taus[i]))
    assert frac[0] == 1.0 and frac[-1] == 0.0


def test_a_steering_sweep_is_on_the_members_parameter_with_spearman_rho(hand_report):
    doc, out = hand_report
    (entry,) = doc["steering"]
    assert (entry["task"], entry["family"], entry["param"], entry["signal"]) == ("cheetah_run", "target_speed", "v", "speed")
    assert entry["shares_units"]  # v bounds the tolerance on speed: y = x is drawn
    runs = entry["variants"]["simbav2 rcrl:prc"]["runs"]
    assert [r["x"] for r in runs] == [[0.0, 1.0, 2.0, 3.0, 4.0]] * 2  # the nominal row has no v: left out
    assert [r["rho"] for r in runs] == [pytest.approx(0.9)] * 2
    assert entry["variants"]["simbav2 rcrl:prc"]["rho_mean"] == pytest.approx(0.9)
    assert runs[0]["returns"] == [100.0, 200.0, 300.0, 400.0, 500.0]
    assert (out / entry["figure"]).stat().st_size > 0


def test_each_task_of_a_multitask_run_is_its_own_task(tmp_path, compiled):
    evals = [(0, {"return": 15.0, "return/stand": 20.0, "return/hop": 10.0}),
             (500, {"return": 150.0, "return/stand": 250.0, "return/hop": 50.0})]
    run = _write_run(tmp_path / "mt", compiled["hopper_stand"], evals, agent="brc", preset="brc-cpu", tasks="tasks")
    doc = build([run], tmp_path / "report", reps=100)
    assert set(doc["tasks"]) == {"hopper_stand:stand", "hopper_stand:hop"}
    v = doc["tasks"]["hopper_stand:hop"]["variants"]["brc baseline tasks:tasks"]
    assert v["final"] == [pytest.approx(0.05)] and v["auc"] == [pytest.approx(0.03)]


def test_a_config_field_that_differs_between_runs_names_the_variant(tmp_path, compiled):
    evals = [(0, {"return": 1.0}), (100, {"return": 2.0})]
    runs = [_write_run(tmp_path / f"a{alpha}", compiled["cheetah"], evals, family="prc", agent_over={"alpha": alpha})
            for alpha in (0.3, 0.5)]
    doc = build(runs, tmp_path / "report", reps=100)
    assert doc["variant_fields"] == ["agent.alpha"]
    assert doc["variants"] == ["simbav2 rcrl:prc agent.alpha=0.3", "simbav2 rcrl:prc agent.alpha=0.5"]


def test_a_sweeps_variant_names_stand_for_its_fields_when_they_tell_variants_apart(tmp_path, compiled):
    evals = [(0, {"return": 1.0}), (100, {"return": 2.0})]

    def trained(name, utd, variant):  # as `rewardlang sweep` leaves a trial: its settings in trial.json
        run = _write_run(tmp_path / name, compiled["cheetah"], evals, family="prc", agent_over={"utd": utd})
        (run / "trial.json").write_text(json.dumps({"name": name, "variant": variant, "seed": 0}))
        return run

    doc = build([trained("a", 2, "base"), trained("b", 4, "utd4")], tmp_path / "report", reps=100)
    assert doc["variants"] == ["simbav2 rcrl:prc base", "simbav2 rcrl:prc utd4"]
    assert doc["variant_fields"] == ["agent.lr_decay_steps", "agent.utd"] and doc["variants_named_by"] == "sweep"
    assert "sweep variant names" in (tmp_path / "report" / "report.md").read_text()
    # one name for two settings (a sweep's override grid), or a run no sweep trained: the fields name them
    for other in (trained("c", 4, "base"), _write_run(tmp_path / "d", compiled["cheetah"], evals, family="prc",
                                                      agent_over={"utd": 4})):
        doc = build([tmp_path / "a", other], tmp_path / "report", reps=100)
        assert doc["variants_named_by"] == "fields"
        assert {v.split()[-1] for v in doc["variants"]} == {"agent.utd=2", "agent.utd=4"}


def test_a_run_without_eval_records_is_reported_as_such(tmp_path, compiled):
    run = _write_run(tmp_path / "empty", compiled["cheetah"], [])
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "curves.png").write_bytes(b"from an earlier report")
    result = CliRunner().invoke(app, ["report", str(run), "-o", str(tmp_path / "report")])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "report" / "report.md").read_text()
    assert "no eval records" in text and "nothing to aggregate" in text
    assert not (tmp_path / "report" / "curves.png").exists()  # no stale figure beside the new report


def test_report_on_a_real_run_writes_markdown_json_and_figures(real_run, tmp_path):
    result = CliRunner().invoke(app, ["report", str(real_run), "-o", str(tmp_path / "r"), "--reps", "100"])
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "r" / "report.json").read_text())
    evals = [r for r in read_jsonl(real_run / "metrics.jsonl") if r["kind"] == "eval"]
    assert [r["step"] for r in evals] == [0, 100, 200]
    v = doc["tasks"]["cheetah_run"]["variants"]["simbav2 baseline"]
    assert v["final"] == [pytest.approx(evals[-1]["return"] / 1000)]
    assert v["auc"] == [pytest.approx(np.mean([r["return"] for r in evals]) / 1000)]
    sweep = json.loads((real_run / "eval" / "sweep-target_speed.json").read_text())
    members = [m for m in sweep["members"] if m["label"] != "nominal"]
    (entry,) = doc["steering"]
    (r,) = entry["variants"]["simbav2 baseline"]["runs"]
    assert r["x"] == [float(re.search(r"v=([\d.]+)", m["label"]).group(1)) for m in members]
    assert r["signal"] == [m["signal_mean/speed"] for m in members]
    for name in ("report.md", "curves.png", "aggregates.png", "profile.png", entry["figure"]):
        assert (tmp_path / "r" / name).stat().st_size > 0


def test_paths_that_are_not_runs_are_a_usage_error_naming_them(tmp_path, hand_runs):
    (tmp_path / "notarun").mkdir()
    result = CliRunner().invoke(app, ["report", str(hand_runs[0]), str(tmp_path / "notarun"),
                                      str(tmp_path / "missing"), "-o", str(tmp_path / "r")])
    assert result.exit_code == 2 and "missing" in result.output
    result = CliRunner().invoke(app, ["report", str(hand_runs[0]), str(tmp_path / "notarun"), "-o", str(tmp_path / "r")])
    assert result.exit_code == 2 and "notarun" in result.output and "Traceback" not in result.output
    result = CliRunner().invoke(app, ["report", str(hand_runs[0].parent), "-o", str(tmp_path / "r")])
    assert result.exit_code == 2 and f"pass them ({hand_runs[0].parent / '*'})" in result.output
    (tmp_path / "file").write_text("")
    result = CliRunner().invoke(app, ["report", str(hand_runs[0]), "-o", str(tmp_path / "file")])
    assert result.exit_code == 2 and "not a directory" in result.output


def test_the_steering_signal_is_the_one_a_user_names(tmp_path, compiled):
    run = _write_run(tmp_path / "stand", compiled["hopper_stand"], [(0, {"return": 1.0})], family="height")
    heights, speeds = [0.2, 0.3, 0.25, 0.5], [0.4, 0.3, 0.2, 0.1]
    _sweep(run, "height", [{"member": i + 1, "label": f"stand_at(h={0.3 + 0.05 * i:g})", "return": 10.0,
                            "signal_mean/height": h, "signal_mean/speed": v}
                           for i, (h, v) in enumerate(zip(heights, speeds))])
    _sweep(run, "tasks", [{"member": i, "label": name, "return": 5.0} for i, name in enumerate(("nominal", "stand", "hop"))])
    (auto,) = build([run], tmp_path / "a", reps=100)["steering"]
    assert (auto["param"], auto["signal"], auto["shares_units"]) == ("h", "height", True)
    assert auto["variants"]["simbav2 rcrl:height"]["runs"][0]["rho"] == pytest.approx(0.8)  # ranks 1, 3, 2, 4
    doc = build([run], tmp_path / "b", signal="speed", reps=100)
    (named,) = doc["steering"]
    assert (named["signal"], named["shares_units"]) == ("speed", False)
    assert named["variants"]["simbav2 rcrl:height"]["runs"][0]["rho"] == pytest.approx(-1.0)
    assert doc["steering_skipped"] == [{"path": str(run), "family": "tasks"}]  # a set family: no numeric axis
    result = CliRunner().invoke(app, ["report", str(run), "-o", str(tmp_path / "c"), "--signal", "torque"])
    assert result.exit_code == 2 and "torque" in result.output


def test_a_finetuned_run_is_scored_on_its_target_reward(tmp_path, compiled):
    evals = [(0, {"return": 100.0}), (500, {"return": 300.0})]
    dmc = _write_run(tmp_path / "ft", compiled["cheetah"], evals, family="target_speed")
    gym = _write_run(tmp_path / "gym-ft", compiled["hopper"], evals)
    for run, reward in ((dmc, "run_at(v=3)"), (gym, "hop")):
        info = json.loads((run / "run.json").read_text())
        (run / "run.json").write_text(json.dumps({**info, "finetune_of": "src", "reward": reward}))
    doc = build([dmc, gym], tmp_path / "report", reps=100)
    assert doc["tasks"]["cheetah_run:run_at(v=3)"]["variants"]["simbav2 rcrl:target_speed finetuned"]["final"] == [pytest.approx(0.3)]
    assert doc["tasks"]["hopper:hop"]["reference"] is None  # a gymnasium env's references are for its own reward
    assert list(doc["aggregates"]["final"]) == ["simbav2 rcrl:target_speed finetuned"]


def test_unequal_seed_counts_aggregate_the_seeds_every_task_has(tmp_path, compiled):
    evals = lambda r: [(0, {"return": r})]  # noqa: E731
    runs = [_write_run(tmp_path / f"c{s}", compiled["cheetah"], evals(100.0 * (s + 1)), seed=s) for s in (0, 1)]
    runs.append(_write_run(tmp_path / "h0", compiled["hopper"], evals(1000.0), seed=0))
    doc, out = build(runs, tmp_path / "report", reps=100), tmp_path / "report"
    agg = doc["aggregates"]["final"]["simbav2 baseline"]
    assert (agg["runs_per_task"], agg["runs_left_out"]) == (1, 1)
    assert agg["metrics"]["mean"]["point"] == pytest.approx((0.1 + (1000 - 18.791) / (3226 - 18.791)) / 2)
    assert agg["metrics"]["mean"]["ci95"] is None and "(no CI)" in (out / "report.md").read_text()


def test_gym_references_apply_only_where_the_return_is_the_envs_own(tmp_path, compiled):
    own = _write_run(tmp_path / "own", compiled["hopper"], [(0, {"return": 500.0, "env_return": 500.0})])
    other = _write_run(tmp_path / "other", compiled["hopper"], [(0, {"return": 80.0, "env_return": 500.0})], seed=1)
    assert tuple(build([own], tmp_path / "a", reps=100)["tasks"]["hopper"]["reference"]) == HOPPER_REF
    doc = build([own, other], tmp_path / "b", reps=100)
    assert doc["tasks"]["hopper"]["reference"] is None  # a nominal that is not the env's reward: raw returns
    assert doc["tasks"]["hopper"]["variants"]["simbav2 baseline"]["final_return"] == [500.0, 80.0]


def test_a_broken_sweep_file_is_skipped_with_a_note_naming_it(tmp_path, compiled):
    run = _write_run(tmp_path / "run", compiled["cheetah"], [(0, {"return": 1.0})])
    (run / "eval").mkdir()
    (run / "eval" / "sweep-target_speed.json").write_text('{"family": "target_speed", "members": [')
    result = CliRunner().invoke(app, ["report", str(run), "-o", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    assert "sweep-target_speed.json: not an eval sweep file" in result.output
    assert "sweep-target_speed.json: not an eval sweep file" in (tmp_path / "r" / "report.md").read_text()


def test_a_parameter_shares_units_with_the_signal_its_tolerance_bounds_however_the_call_is_written():
    import rewardlang
    from rcrl_backend.report.steering import shared_units

    source = Path("specs/dmc/cheetah_run.rew").read_text() + (
        "reward kw_at(w: real in [0, 12]) = tolerance(bounds=(w, w), x=speed, margin=10)\n"
        "reward pos_at(u: real in [0, 12]) = tolerance(speed, (u, u + 1), 10)\n")
    spec = rewardlang.loads(source, "cheetah_kw.rew")
    assert shared_units(spec, "w") == {"speed"} and shared_units(spec, "u") == {"speed"}
    assert shared_units(spec, "v") == {"speed"}


def test_rho_within_reach_judges_a_policy_on_the_commands_it_could_follow():
    from rcrl_backend.report.steering import within_reach

    x = np.arange(13.0)  # commanded speeds 0..12
    y = np.minimum(x, 4.1) + 0.01 * np.sin(x)  # follows up to 4.1 m/s, then saturates (and wobbles)
    top, reach = within_reach(x, y)
    assert top == pytest.approx(y.max()) and reach == pytest.approx(1.0)
    assert within_reach(x, np.full(13, np.nan))[0] != within_reach(x, np.full(13, np.nan))[0]  # nan: nothing reached


def test_the_aggregates_are_rliables_definitions_by_hand():
    """IQM: the mean of the middle half of all scores; mean and median: of the per-task means;
    optimality gap: the mean shortfall below 1 (rliable's definitions, written out)."""
    from rcrl_backend.report import scores

    table = np.array([[0.1, 0.9], [0.3, 1.4], [0.2, 0.5], [0.8, 0.0]])  # 4 runs x 2 tasks
    flat = np.sort(table.ravel())  # 8 scores: drop the lowest 2 and the highest 2
    assert scores.iqm(table) == pytest.approx(flat[2:6].mean())
    assert scores.mean(table) == pytest.approx(np.mean([0.35, 0.7]))
    assert scores.median(table) == pytest.approx(np.median([0.35, 0.7]))
    assert scores.optimality_gap(table) == pytest.approx(np.mean(1 - np.minimum(table, 1)))
    try:
        from rliable import metrics as rly
    except ImportError:
        return
    for ours, theirs in ((scores.iqm, rly.aggregate_iqm), (scores.mean, rly.aggregate_mean),
                         (scores.median, rly.aggregate_median), (scores.optimality_gap, rly.aggregate_optimality_gap)):
        assert ours(table) == pytest.approx(theirs(table))
