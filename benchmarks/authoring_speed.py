"""Authoring at linter speed: whole-process `rewardlang check` and `compile` on shipped specs, with a
cold cache (a fresh `REWARDLANG_CACHE`) and a warm one, and how checking and compiling grow with a
family's size.

Each command runs in its own process, in interleaved rounds; the table gives the medians, and the
cold/warm ratio of each (the cold run is the baseline, measured in the same round). The family part
times `rewardlang.loads` (with the warm env cache, as `check` runs it) and `rewardlang.compile` in
this process on hopper-stand with its `height` grid at 10^2..10^5 members (the grid limit) and its
`prc` perturbation at 10^2..10^6 members.

    python benchmarks/authoring_speed.py --rounds 5 --json benchmarks/results/authoring_speed.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SPECS = ["specs/dmc/walker_walk.rew", "specs/dmc/cheetah_run.rew", "specs/dmc/hopper_hop.rew", "specs/gym/hopper.rew"]
HOPPER_STAND = ROOT / "specs" / "dmc" / "hopper_stand.rew"


def timed(command: list[str], cache: Path) -> float:
    env = {**os.environ, "REWARDLANG_CACHE": str(cache), "JAX_PLATFORMS": "cpu"}
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sys; from rewardlang.cli import main; main()", *command], cwd=ROOT,
                   env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def commands(rounds: int) -> dict:
    out = {}
    for spec in SPECS:
        for command in ("check", "compile"):
            cold, warm = [], []
            for _ in range(rounds):
                cache = Path(tempfile.mkdtemp(prefix="rewardlang-cache-"))
                try:
                    cold.append(timed([command, spec], cache))
                    warm.append(timed([command, spec], cache))
                finally:
                    shutil.rmtree(cache)
            out[f"{command} {spec}"] = {"cold": statistics.median(cold), "warm": statistics.median(warm),
                                        "all_cold": cold, "all_warm": warm}
            print(f"{command} {spec}: cold {out[f'{command} {spec}']['cold']:.2f} s, "
                  f"warm {out[f'{command} {spec}']['warm']:.2f} s", flush=True)
    return out


def families() -> dict:
    import rewardlang

    text = HOPPER_STAND.read_text()
    rewardlang.loads(text, str(HOPPER_STAND), cached_env=True)  # the env's facts in the cache
    rewardlang.compile(rewardlang.loads(text, str(HOPPER_STAND)))  # JAX and the draw compiled once
    out = {}
    cases = [("grid", n, text.replace("h = 0.30 .. 0.70 step 0.05", f"h = 0.30 .. 0.70 step {0.4 / (n - 1)!r}"))
             for n in (100, 1_000, 10_000, 100_000)]
    cases += [("perturb", n, text.replace("size=1024", f"size={n}")) for n in (100, 10_000, 1_000_000)]
    for kind, n, source in cases:
        start = time.perf_counter()
        spec = rewardlang.loads(source, str(HOPPER_STAND), cached_env=True)
        checked = time.perf_counter()
        rewardlang.compile(spec)
        done = time.perf_counter()
        out[f"{kind} {n}"] = {"members": n, "check": checked - start, "compile": done - checked}
        print(f"{kind} {n:>9,} members: check {checked - start:.3f} s, compile {done - checked:.2f} s", flush=True)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    doc = {"rounds": args.rounds, "load_average": os.getloadavg()[0], "commands": commands(args.rounds),
           "families": families()}
    print("| command | cold cache (s) | warm cache (s) | cold / warm |")
    print("| --- | ---: | ---: | ---: |")
    for name, t in doc["commands"].items():
        print(f"| `{name}` | {t['cold']:.2f} | {t['warm']:.2f} | {t['cold'] / t['warm']:.2f} |")
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
