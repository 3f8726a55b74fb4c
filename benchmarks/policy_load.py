"""How long a trained policy takes to come back and act, each way, in a fresh process (imports
included), and how large its files are.

For one run directory (default: a run at the quick start's sizes, trained here for 1200 env steps
when `--run` does not exist yet), each of these runs in its own fresh Python process, in
interleaved rounds, and reports its wall time from the process's first line:

- `init template`: the run's setup, a full agent template by running `init` (critics, optimizers),
  then the checkpoint read against it: how a run was reopened before templates were shapes;
- `eval_shape template`: the same with the template from `jax.eval_shape` (what `eval` does now);
- the same as the command line runs it: with its caches (the built parser, JAX's compiled
  programs), warm after the first round;
- `load_policy(run)` + the first `predict`;
- `load_policy(export)` + the first `predict`: the exported file alone, no spec compiled;

and, as the floor every way stands on, JAX's own import with its CPU client. Each way's time is
also given as a ratio to the first (how runs were reopened) and as seconds above the floor, which
carry from one machine's speed to another's better than the seconds do.

    python benchmarks/policy_load.py --run runs/quickstart --rounds 3 --json benchmarks/results/policy_load.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

PROGRAMS = {
    "JAX's import and its CPU client (the floor of any way)": """
import jax
jax.devices()
""",
    "init template": """
from rcrl_backend import checkpoint
from rcrl_backend.run import RunDir
import jax
run = RunDir(PATH)
setup = run.setup()
template = setup.init_agent(jax.random.key(0))
checkpoint.load(run.latest(), template)
""",
    "eval_shape template": """
from rcrl_backend.run import RunDir
run = RunDir(PATH)
run.load(run.setup())
""",
    "eval_shape template, the command line's caches": """
from rcrl_backend.cli import configure_jax
configure_jax()
from rcrl_backend.run import RunDir
run = RunDir(PATH)
run.load(run.setup())
""",
    "load_policy(run) + predict": """
import numpy as np, rcrl_backend
policy = rcrl_backend.load_policy(PATH)
policy.predict(np.zeros(policy.obs_shape))
""",
    "load_policy(export) + predict": """
import numpy as np, rcrl_backend
policy = rcrl_backend.load_policy(EXPORT)
policy.predict(np.zeros(policy.obs_shape))
""",
}


def timed(program: str, path: Path, export: Path) -> float:
    code = (f"import time; t0 = time.perf_counter()\nPATH, EXPORT = {str(path)!r}, {str(export)!r}\n" + program
            + "\nprint(time.perf_counter() - t0)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                          env={"JAX_PLATFORMS": "cpu", "PATH": "", "HOME": str(Path.home())})
    return float(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=ROOT / "runs" / "policy-load")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    if not args.run.exists():  # the quick start's sizes (cpu-small, prc), trained just past warm-up
        import rcrl_backend

        rcrl_backend.train(ROOT / "specs/dmc/cheetah_run.rew", family="prc", preset="cpu-small", steps=1200,
                           out=args.run, progress=False)
    import rcrl_backend

    export = rcrl_backend.load_policy(args.run).export(args.run.parent / f"{args.run.name}-policy.npz")
    agent = Path(args.run) / "checkpoints" / (Path(args.run) / "checkpoints" / "latest").read_text().strip() / "agent.npz"
    times: dict[str, list[float]] = {name: [] for name in PROGRAMS}
    for _ in range(args.rounds):
        for name, program in PROGRAMS.items():
            times[name].append(timed(program, args.run, export))
            print(f"{name}: {times[name][-1]:.2f} s", flush=True)
    doc = {"run": str(args.run), "rounds": args.rounds,
           "seconds": {name: statistics.median(t) for name, t in times.items()}, "all": times,
           "bytes": {"checkpoint agent.npz": agent.stat().st_size, "export": export.stat().st_size}}
    floor, *ways = doc["seconds"]
    for name in ways:
        t = doc["seconds"][name]
        print(f"| {name} | {t:.2f} | {t / doc['seconds'][ways[0]]:.2f} | {t - doc['seconds'][floor]:.2f} |")
    print(f"| {floor} | {doc['seconds'][floor]:.2f} | | |")
    print(f"agent.npz {doc['bytes']['checkpoint agent.npz']:,} bytes, export {doc['bytes']['export']:,} bytes "
          f"({doc['bytes']['export'] / doc['bytes']['checkpoint agent.npz']:.1%})")
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
