"""Update throughput of the jitted SimbaV2 update: baseline vs RCRL, and vs the reference SimbaV2.

Settings are timed in interleaved rounds inside one run (the machine is shared, so load drifts);
each figure is the median over rounds, and ratios compare settings of the same run. Rates are given
per second of wall time and per second of process CPU time (the latter is steadier under load).
FLOPs per update come from XLA's cost analysis of the compiled update. Our settings use the
device's critic ensemble mode (`ensemble: auto`), except `-loop` (members applied one by one) and
`-vmap` (members vmapped).

    python benchmarks/update_throughput.py                       # ours only
    python benchmarks/update_throughput.py --reference-python /work/refvenv/bin/python \\
        --reference-path /path/to/SimbaV2                          # plus the reference, same rounds
"""

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import rewardlang
from rcrl_backend import agents, rcrl, relabel

ROOT = Path(__file__).resolve().parent.parent


class Ours:
    """One configuration of our update with its state, batch and FLOP count."""

    def __init__(self, backbone, compiled, family, cfg, obs_dim, action_dim, seed=0):
        rng = np.random.default_rng(seed)
        size, arr = cfg.layout.size, lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)
        self.batch = {"obs": arr(size, obs_dim), "next_obs": arr(size, obs_dim),
                      "action": jnp.tanh(arr(size, action_dim)), "terminated": jnp.zeros(size),
                      "stored": arr(size, 2, compiled.stored.size)}
        self.scale = jnp.ones((family.size + 1,) if family is not None else (1,))
        self.state = backbone.init(jax.random.key(seed), agents.Spaces((obs_dim,), action_dim),
                                   rcrl.conditioning(family, cfg), cfg)
        self.update = relabel.make_update(backbone, compiled, family, cfg)
        key = jax.random.key(0)
        cost = self.update.lower(self.state, self.batch, self.scale, key).compile().cost_analysis()
        self.flops = float(cost["flops"])
        self.step_count = 0
        self._run(3)

    def _run(self, n):
        for _ in range(n):
            self.state, _ = self.update(self.state, self.batch, self.scale,
                                        jax.random.key(self.step_count))
            self.step_count += 1
        jax.block_until_ready(self.state)

    def time(self, seconds):
        count, start, cpu = 0, time.perf_counter(), time.process_time()
        while time.perf_counter() - start < seconds:
            self._run(1)
            count += 1
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        return {"updates_per_s": count / wall, "updates_per_cpu_s": count / cpu}


class Reference:
    """The reference SimbaV2 update, served by `reference_simbav2.py --serve` in its own venv."""

    flops = None

    def __init__(self, python, path, obs_dim, action_dim, batch, critics):
        cmd = [python, str(ROOT / "benchmarks" / "reference_simbav2.py"), "--serve",
               "--path", path, "--obs-dim", str(obs_dim), "--action-dim", str(action_dim),
               "--batch", str(batch), "--critics", str(critics)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        assert json.loads(self.proc.stdout.readline())["ready"]

    def time(self, seconds):
        self.proc.stdin.write(f"{seconds}\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default=str(ROOT / "specs/dmc/cheetah_run.rew"))
    parser.add_argument("--family", default="prc")
    parser.add_argument("--agent", default="simbav2")
    parser.add_argument("--preset", default="simbav2")
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--reference-python", help="interpreter with the reference's dependencies")
    parser.add_argument("--reference-path", help="a checkout of DAVIAN-Robotics/SimbaV2")
    parser.add_argument("--only", nargs="*", help="names of the settings to run")
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args()

    compiled = rewardlang.compile(rewardlang.load(args.spec))
    family = compiled.family(args.family)
    obs_dim, action_dim = 17, 6  # dmc cheetah-run
    backbone = agents.get(args.agent)
    layout = ("batch_size", "nominal_batch", "conditioned_batch")  # the setting names give the batch
    preset = {k: v for k, v in backbone.presets[args.preset].get("agent", {}).items() if k not in layout}
    base = backbone.config(**{**preset, "batch_size": 256}).resolve(
        episodic=False, action_repeat=2, max_episode_steps=1000, agent_steps=500_000)
    split = base.model_copy(update={"nominal_batch": 256, "conditioned_batch": 256})
    wide = base.model_copy(update={"batch_size": 512})
    double = base.model_copy(update={"num_critics": 2})
    settings = {
        "baseline-256": lambda: Ours(backbone, compiled, None, base, obs_dim, action_dim),
        "rcrl-256": lambda: Ours(backbone, compiled, family, base, obs_dim, action_dim),
        "baseline-512": lambda: Ours(backbone, compiled, None, wide, obs_dim, action_dim),
        "rcrl-256+256": lambda: Ours(backbone, compiled, family, split, obs_dim, action_dim),
        "baseline-256-2q": lambda: Ours(backbone, compiled, None, double, obs_dim, action_dim),
        "baseline-256-2q-loop": lambda: Ours(backbone, compiled, None, double.model_copy(
            update={"ensemble": "loop"}), obs_dim, action_dim),
        "baseline-256-2q-vmap": lambda: Ours(backbone, compiled, None, double.model_copy(
            update={"ensemble": "vmap"}), obs_dim, action_dim),
    }
    if args.reference_python:
        for critics, suffix in [(1, ""), (2, "-2q")]:
            settings[f"reference-256{suffix}"] = lambda critics=critics: Reference(
                args.reference_python, args.reference_path, obs_dim, action_dim, 256, critics)
    names = args.only or list(settings)
    built = {name: settings[name]() for name in names}

    samples = {name: [] for name in names}
    for _ in range(args.rounds):
        for name in names:
            samples[name].append(built[name].time(args.seconds))
            print(name, json.dumps(samples[name][-1]), file=sys.stderr, flush=True)

    results = {}
    for name in names:
        wall = statistics.median(s["updates_per_s"] for s in samples[name])
        cpu = statistics.median(s["updates_per_cpu_s"] for s in samples[name])
        flops = built[name].flops
        results[name] = {"updates_per_s": wall, "updates_per_cpu_s": cpu, "gflop_per_update":
                         flops and flops / 1e9, "gflop_per_s": flops and flops * wall / 1e9}
    ratios = {}
    for a, b in [("rcrl-256", "baseline-256"), ("rcrl-256+256", "baseline-256"),
                 ("rcrl-256+256", "baseline-512"), ("baseline-256", "reference-256"),
                 ("baseline-256-2q", "reference-256-2q"),
                 ("baseline-256-2q-vmap", "baseline-256-2q-loop")]:
        if a in results and b in results:
            ratios[f"{a} / {b}"] = {k: results[a][k] / results[b][k]
                                    for k in ("updates_per_s", "updates_per_cpu_s")}
    report = {"device": jax.devices()[0].device_kind, "preset": args.preset,
              "rounds": args.rounds, "seconds": args.seconds, "results": results,
              "ratios": ratios}
    print(json.dumps(report, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
