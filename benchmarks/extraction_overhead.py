"""Signal extraction overhead: stepping a BoundEnv (a spec's signals read after every env step)
against stepping the raw env, in the same process, as a ratio.

    python benchmarks/extraction_overhead.py                       # the default specs
    python benchmarks/extraction_overhead.py specs/dmc/dog_run.rew --steps 1000

Three envs of the spec (raw, bound, bound + store) replay the same trajectory each round: same
seed, same random actions (the cost of a MuJoCo step depends on the state, its contacts above
all). Short rounds alternate between them so that machine noise hits all alike, and each keeps its
fastest round (noise only ever adds time); times are this process's CPU time, so that waiting for
a core another process holds is not counted. The ratio is fastest bound / fastest raw. A second ratio adds
`compiled.store(signals)` per step, the cost the trainer pays on top when it stores one env step at
a time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import rewardlang
from rewardlang.bindings import bind

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ["dmc/cheetah_run", "dmc/hopper_hop", "dmc/walker_walk", "dmc/humanoid_walk",
           "gym/half_cheetah", "gym/hopper", "gym/humanoid"]


def raw_loop(env, actions) -> float:
    raw, is_dmc = env.raw, hasattr(env.raw, "physics")
    start = time.process_time()
    for a in actions:
        if is_dmc:
            if raw.step(a).last():
                raw.reset()
        else:
            _, _, terminated, truncated, _ = raw.step(a)
            if terminated or truncated:
                raw.reset()
    return time.process_time() - start


def bound_loop(env, actions, store=None) -> float:
    start = time.process_time()
    for a in actions:
        step = env.step(a)
        if store is not None:
            store(step.signals)
        if step.terminated or step.truncated:
            env.reset()
    return time.process_time() - start


def measure(path: Path, steps: int, rounds: int) -> dict:
    spec = rewardlang.load(path)
    compiled = rewardlang.compile(spec)
    binding = bind(spec.env)
    signals = {name: s.expr for name, s in spec.signals.items()}
    raw_env, bound_env, store_env = (binding.make(s, seed=0) for s in ({}, signals, signals))
    actions = np.random.default_rng(0).uniform(binding.action_low, binding.action_high,
                                               (steps, *binding.action_shape))
    loops = {"raw": lambda: raw_loop(raw_env, actions), "bound": lambda: bound_loop(bound_env, actions),
             "store": lambda: bound_loop(store_env, actions, compiled.store)}
    envs = {"raw": raw_env, "bound": bound_env, "store": store_env}
    best = {name: np.inf for name in loops}
    for _ in range(rounds):  # every round replays the same trajectory in all three envs
        for name, loop in loops.items():
            envs[name].reset(seed=0)
            best[name] = min(best[name], loop())
    return {"spec": f"{path.parent.name}/{path.stem}", "signals": len(signals),
            "raw_us": best["raw"] / steps * 1e6,
            "ratio": best["bound"] / best["raw"], "ratio_with_store": best["store"] / best["raw"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("specs", nargs="*", type=Path)
    parser.add_argument("--steps", type=int, default=500, help="env steps per round")
    parser.add_argument("--rounds", type=int, default=20)
    args = parser.parse_args()
    paths = args.specs or [ROOT / "specs" / f"{name}.rew" for name in DEFAULT]
    print("| spec | signals | raw env step (us) | bound / raw | bound + store / raw |")
    print("| --- | --- | --- | --- | --- |")
    for path in paths:
        r = measure(path, args.steps, args.rounds)
        print(f"| {r['spec']} | {r['signals']} | {r['raw_us']:.1f} | {r['ratio']:.3f} | {r['ratio_with_store']:.3f} |",
              flush=True)


if __name__ == "__main__":
    main()
