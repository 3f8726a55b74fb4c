"""Learning benchmark: SimbaV2 baseline vs SimbaV2+RCRL-PRC under a fixed env-step budget.

Every (task, variant, seed) is one real `rcrl_backend` run in `--out/<task>-<variant>-s<seed>`
(a finished run is reused and an interrupted one resumed from its checkpoint, so a stopped
benchmark continues where it stopped). Scores are the
nominal evaluation returns (deterministic episodes) normalized per task by (random, optimal)
reference returns: `final` is the last evaluation, `auc` the mean over all evaluations (the
normalized area under the learning curve). Aggregates are rliable's IQM over runs x tasks with 95%
percentile intervals of a stratified bootstrap (runs resampled within each task). References,
scores and intervals are `rcrl_backend.report.scores`, the definitions `rewardlang report` uses.

    python benchmarks/learning.py --tasks cheetah_run,hopper --seeds 0,1 --steps 100000 --preset cpu-small

`--suite` picks the comparison: `simbav2` (baseline vs RCRL-PRC, above), `brc-mt` (walker's
{stand_only, walk, run} multi-task BRC vs BRC+ARC; the score is the mean over the three tasks) or
`brc-st` (walker-walk BRC vs BRC+ARC with the other two walker tasks as auxiliary rewards):

    python benchmarks/learning.py --suite brc-mt --tasks walker_walk --seeds 0,1,2 --steps 20000
"""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

import numpy as np

TASKS = {  # name -> spec; normalized by the reference returns of its env (the paper's appendix F)
    "cheetah_run": "specs/dmc/cheetah_run.rew",
    "walker_walk": "specs/dmc/walker_walk.rew",
    "hopper_hop": "specs/dmc/hopper_hop.rew",
    "half_cheetah": "specs/gym/half_cheetah.rew",
    "hopper": "specs/gym/hopper.rew",
}
VARIANTS = {"baseline": {"family": None}, "rcrl-prc": {"family": "prc"}}
SUITES = {  # suite -> (default preset, variants)
    "simbav2": ("cpu-small", VARIANTS),
    "brc-mt": ("brc-cpu", {"brc-mt": {"agent": "brc", "tasks": "tasks"},
                           "brc-mt-arc": {"agent": "brc", "tasks": "tasks", "family": "tasks"}}),
    "brc-st": ("brc-cpu", {"brc": {"agent": "brc"}, "brc-arc": {"agent": "brc", "family": "tasks"}}),
}


def run_one(task: str, variant: str, seed: int, args) -> list[dict]:
    """Train (or reuse, or resume) one run through the Python API; its eval records."""
    import rcrl_backend

    out = args.out / f"{task}-{variant}-s{seed}"
    run = rcrl_backend.Run(out)
    if run.dir.latest() is not None:
        if run.state["env_steps"] < args.steps:  # interrupted: continue it
            run.resume(progress=False)
        return run.metrics("eval")
    overrides = {"eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
                 "checkpoint_every": args.eval_every, "log_every": args.eval_every,
                 "eval_at_start": True}  # step 0: the untrained policy, the curve's first point
    if args.warmup is not None:
        overrides["warmup_steps"] = args.warmup
    run = rcrl_backend.train(TASKS[task], preset=args.preset, seed=seed, steps=args.steps, out=out,
                             force=True, progress=False, **SUITES[args.suite][1][variant], **overrides)
    return run.metrics("eval")


@functools.lru_cache(maxsize=None)
def reference(task: str) -> tuple[float, float]:
    """(random, optimal) return of the task's env for its own reward."""
    import rewardlang
    from rcrl_backend.report import scores as report_scores

    env = rewardlang.load(TASKS[task]).env
    return report_scores.reference((env.kind, *env.args), own_reward=True)


def scores(evals: list[dict], task: str) -> tuple[float, float]:
    """(final, auc) normalized scores of one run's eval records."""
    from rcrl_backend.report import scores as report_scores

    returns = [r["return"] for r in sorted(evals, key=lambda r: r["step"])]
    return report_scores.final_and_auc(report_scores.normalize(returns, reference(task)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="cheetah_run,hopper", help=f"comma list of {', '.join(TASKS)}")
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--steps", type=int, default=100_000, help="env steps per run")
    ap.add_argument("--eval-every", type=int, default=10_000)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=None, help="override the preset's warm-up transitions")
    ap.add_argument("--suite", default="simbav2", choices=list(SUITES))
    ap.add_argument("--preset", default=None, help="default: the suite's (cpu-small, brc-cpu)")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/learning"))
    ap.add_argument("--reps", type=int, default=2000, help="bootstrap replications")
    args = ap.parse_args()
    args.preset = args.preset or SUITES[args.suite][0]
    variants = SUITES[args.suite][1]


    from rcrl_backend.cli import configure_jax
    from rcrl_backend.report import scores as report_scores

    configure_jax()
    tasks = args.tasks.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    table = {v: {"final": np.zeros((len(seeds), len(tasks))), "auc": np.zeros((len(seeds), len(tasks)))}
             for v in variants}
    raw = {}
    for j, task in enumerate(tasks):
        for variant in variants:
            for i, seed in enumerate(seeds):
                evals = run_one(task, variant, seed, args)
                table[variant]["final"][i, j], table[variant]["auc"][i, j] = scores(evals, task)
                raw[f"{task}/{variant}/s{seed}"] = [(r["step"], r["return"]) for r in evals]

    summary = {}
    for kind in ("final", "auc"):
        summary[kind] = {}
        for v in variants:
            point, low, high = report_scores.interval(table[v][kind], report_scores.iqm, args.reps)
            low, high = (point, point) if low is None else (low, high)  # one seed: nothing to resample
            summary[kind][v] = {"iqm": float(point), "ci95": [float(low), float(high)]}
    print(f"tasks {tasks}, seeds {seeds}, {args.steps} env steps, preset {args.preset}, "
          f"{args.eval_episodes} eval episodes every {args.eval_every}")
    print("| variant | final IQM [95% CI] | AUC IQM [95% CI] |")
    print("| --- | --- | --- |")
    for v in variants:
        f, a = summary["final"][v], summary["auc"][v]
        print(f"| {v} | {f['iqm']:.3f} [{f['ci95'][0]:.3f}, {f['ci95'][1]:.3f}] | "
              f"{a['iqm']:.3f} [{a['ci95'][0]:.3f}, {a['ci95'][1]:.3f}] |")
    print("\nper task, mean normalized final return over seeds:")
    for j, task in enumerate(tasks):
        print(f"  {task}: " + ", ".join(f"{v} {table[v]['final'][:, j].mean():.3f}" for v in variants))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(
        {"args": {k: str(v) for k, v in vars(args).items()}, "summary": summary,
         "normalized": {v: {k: table[v][k].tolist() for k in table[v]} for v in variants},
         "curves": raw}, indent=2))


if __name__ == "__main__":
    main()
