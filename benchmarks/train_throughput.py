"""End-to-end training throughput, env collection included, with a breakdown of where time goes.

For the baseline (no family) and RCRL (a finite family, alpha 0.5), in the same process: fill the
warm-up buffer, run one training step to compile everything, then time `--window` agent steps of
the real loop (act, env steps with signal extraction, stored values, per-member reward statistics,
replay, `utd` updates). Reports env steps/s and each part's share of the window, and RCRL's
end-to-end time relative to the baseline's.

    python benchmarks/train_throughput.py --spec specs/dmc/cheetah_run.rew --family prc --preset cpu-small
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def measure(compiled, family: str | None, preset: str, window: int, seed: int) -> dict:
    from rcrl_backend.config import build
    from rcrl_backend.metrics import MetricsWriter
    from rcrl_backend.train import Trainer, make_setup

    cfg = build(preset, {"family": family, "seed": seed, "steps": 10**7, "eval_every": 10**9,
                         "log_every": 10**9, "checkpoint_every": 10**9, "buffer_capacity": 100_000})
    setup = make_setup(compiled, cfg)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(setup, Path(tmp), progress=False)
        writer = MetricsWriter(Path(tmp), tensorboard=False)
        while trainer.replay.size < cfg.agent.warmup_steps:
            trainer.collect(writer)
        for _ in range(3):  # compile act and update, outside the timed window
            trainer.collect(writer)
            trainer.train_updates()
        trainer._timers = dict.fromkeys(trainer._timers, 0.0)
        trainer.env.timers = dict.fromkeys(trainer.env.timers, 0.0)
        steps0, updates0, t0 = trainer.env_steps, trainer.updates, time.perf_counter()
        for _ in range(window):
            trainer.collect(writer)
            trainer.train_updates()
        wall = time.perf_counter() - t0
        writer.close()
    env_t = trainer.env.timers
    parts = {
        "env step + extraction": env_t["env"],
        "stored values": env_t["store"],
        "per-term episode sums": env_t["terms"],
        "vector-env bookkeeping": trainer._timers["env"] - sum(env_t.values()),
        "act": trainer._timers["act"],
        "member rewards + normalizer": trainer._timers["normalize"],
        "replay add": trainer._timers["replay"],
        "updates (sample + jitted update)": trainer._timers["update"],
    }
    parts["other loop overhead"] = wall - sum(parts.values())
    return {"family": family, "members": int(len(setup.members)), "wall_s": wall,
            "env_steps_per_s": (trainer.env_steps - steps0) / wall,
            "updates_per_s": (trainer.updates - updates0) / wall,
            "agent_steps": window, "shares": {k: v / wall for k, v in parts.items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="specs/dmc/cheetah_run.rew")
    ap.add_argument("--family", default="prc")
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--window", type=int, default=500, help="timed agent steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()

    import jax

    import rewardlang
    from rcrl_backend.train import use_compilation_cache

    use_compilation_cache()
    compiled = rewardlang.compile(rewardlang.load(args.spec), seed=args.seed)
    results = [measure(compiled, fam, args.preset, args.window, args.seed) for fam in (None, args.family)]
    base, rcrl = results
    print(f"{args.spec}, preset {args.preset}, {args.window} timed agent steps, jax {jax.__version__}, "
          f"{jax.devices()[0].platform}")
    print("| | baseline | RCRL (" + f"{args.family}, {rcrl['members']} members) |")
    print("| --- | --- | --- |")
    print(f"| env steps/s | {base['env_steps_per_s']:.1f} | {rcrl['env_steps_per_s']:.1f} |")
    print(f"| updates/s | {base['updates_per_s']:.1f} | {rcrl['updates_per_s']:.1f} |")
    for part in base["shares"]:
        print(f"| share: {part} | {base['shares'][part]:.1%} | {rcrl['shares'][part]:.1%} |")
    ratio = rcrl["wall_s"] / base["wall_s"]
    print(f"\nRCRL / baseline wall time for the same window: {ratio:.3f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                         "results": results, "rcrl_over_baseline": ratio}, indent=2))


if __name__ == "__main__":
    main()
