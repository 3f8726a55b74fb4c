"""Update throughput of our BRC update vs the reference BRC update, and the cost of ARC relabelling.

All settings share one size (critic width x depth, actor width, batch) on walker (24 obs, 6 actions)
and are timed in interleaved rounds inside one run (the machine is shared, so load drifts); each
figure is the median over rounds, ratios compare settings of the same run, per second of wall time
and of process CPU time. Settings:

    brc            ours, one task, no conditioning            reference      the reference, one task
    brc-mt         ours, 3 tasks, task embeddings             reference-mt   the reference, 3 tasks
    brc-mt-arc     ours, 3 tasks, ARC: B/2 own task + B/2 relabelled with another task's reward
    brc-loop       ours, one task, critic members applied one by one (`ensemble: loop`)
    brc-vmap       ours, one task, critic members vmapped (`ensemble: vmap`)

`brc`, `brc-mt` and `brc-mt-arc` use `ensemble: auto`, the device's choice (loop on CPU).

    python benchmarks/brc_update_throughput.py --reference-python /work/venv-brc/bin/python \\
        --reference-path /path/to/BiggerRegularizedCategorical \\
        --out benchmarks/results/brc_update_throughput.json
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
from rcrl_backend.agents import brc

ROOT = Path(__file__).resolve().parent.parent
OBS, ACT = 24, 6  # dmc walker


class Ours:
    """One configuration of our BRC update with its state and a fixed batch of valid stored values."""

    def __init__(self, compiled, family, cfg, multitask: bool):
        rng = np.random.default_rng(0)
        size = cfg.layout.size
        arr = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)  # noqa: E731
        self.batch = {"obs": arr(size, OBS), "next_obs": arr(size, OBS), "action": jnp.tanh(arr(size, ACT)),
                      "terminated": jnp.zeros(size), "mask": jnp.ones((size, 1)),
                      "stored": jnp.asarray(rng.uniform(size=(size, 1, compiled.stored.size)), jnp.float32)}
        members = 1
        cond = rcrl.Conditioning()
        if multitask:
            self.batch["task"] = jnp.asarray(np.arange(size) % family.size + 1, jnp.int32)
            members = family.size + 1
            cond = rcrl.Conditioning("embedding", num=members, dim=cfg.embed_dim)
        self.scale = jnp.full((members,), 50.0)
        backbone = agents.get("brc")
        self.state = backbone.init(jax.random.key(0), agents.Spaces((OBS,), ACT), cond, cfg)
        self.update = relabel.make_update(backbone, compiled, family if multitask else None, cfg)
        self.count = 0
        self._run(3)

    def _run(self, n):
        for _ in range(n):
            self.state, _ = self.update(self.state, self.batch, self.scale, jax.random.key(self.count))
            self.count += 1
        jax.block_until_ready(self.state)

    def time(self, seconds):
        count, start, cpu = 0, time.perf_counter(), time.process_time()
        while time.perf_counter() - start < seconds:
            self._run(1)
            count += 1
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        return {"updates_per_s": count / wall, "updates_per_cpu_s": count / cpu}


class Reference:
    """The reference BRC update, served by `reference_brc.py --serve` in its own venv."""

    def __init__(self, python, path, args, tasks):
        cmd = [python, str(ROOT / "benchmarks" / "reference_brc.py"), "--serve", "--path", path,
               "--batch", str(args.batch), "--critic-width", str(args.critic_width),
               "--critic-depth", str(args.critic_depth), "--actor-width", str(args.actor_width),
               "--tasks", str(tasks), "--utd", "2"]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert json.loads(self.proc.stdout.readline())["ready"]

    def time(self, seconds):
        self.proc.stdin.write(f"{seconds}\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--critic-width", type=int, default=256)
    parser.add_argument("--critic-depth", type=int, default=2)
    parser.add_argument("--actor-width", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--reference-python", help="interpreter with the reference's dependencies")
    parser.add_argument("--reference-path", help="a checkout of naumix/BiggerRegularizedCategorical")
    parser.add_argument("--only", nargs="*", help="names of the settings to run")
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args()

    compiled = rewardlang.compile(rewardlang.load(ROOT / "specs/dmc/walker_walk.rew"))
    family = compiled.family("tasks")
    size = {"critic_width": args.critic_width, "critic_blocks": args.critic_depth,
            "actor_width": args.actor_width}
    resolve = lambda cfg: cfg.resolve(episodic=False, action_repeat=1, max_episode_steps=1000,  # noqa: E731
                                      agent_steps=1)
    plain = resolve(brc.BRCConfig(**size, batch_size=args.batch, alpha=1.0))
    arc = resolve(brc.BRCConfig(**size, nominal_batch=args.batch // 2, conditioned_batch=args.batch // 2))
    settings = {
        "brc": lambda: Ours(compiled, None, plain, False),
        "brc-mt": lambda: Ours(compiled, family, plain, True),
        "brc-mt-arc": lambda: Ours(compiled, family, arc, True),
        "brc-loop": lambda: Ours(compiled, None, plain.model_copy(update={"ensemble": "loop"}), False),
        "brc-vmap": lambda: Ours(compiled, None, plain.model_copy(update={"ensemble": "vmap"}), False),
    }
    if args.reference_python:
        settings["reference"] = lambda: Reference(args.reference_python, args.reference_path, args, 1)
        settings["reference-mt"] = lambda: Reference(args.reference_python, args.reference_path, args,
                                                     family.size + 1)
    names = args.only or list(settings)
    built = {name: settings[name]() for name in names}
    samples = {name: [] for name in names}
    for _ in range(args.rounds):
        for name in names:
            samples[name].append(built[name].time(args.seconds))
            print(name, json.dumps(samples[name][-1]), file=sys.stderr, flush=True)

    rates = ("updates_per_s", "updates_per_cpu_s")
    results = {name: {k: statistics.median(s[k] for s in samples[name]) for k in rates} for name in names}
    ratios = {}
    for a, b in [("brc", "reference"), ("brc-mt", "reference-mt"), ("brc-mt-arc", "brc-mt"),
                 ("brc-vmap", "brc-loop")]:
        if a in results and b in results:
            ratios[f"{a} / {b}"] = {k: results[a][k] / results[b][k] for k in results[a]}
    report = {"device": jax.devices()[0].device_kind, "batch": args.batch,
              "critic": f"{args.critic_width} x {args.critic_depth}", "actor": args.actor_width,
              "rounds": args.rounds, "seconds": args.seconds, "results": results, "ratios": ratios}
    print(json.dumps(report, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
