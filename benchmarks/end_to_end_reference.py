"""End-to-end training speed against the reference SimbaV2 training loop: env steps per second of
our loop / theirs, dm_control cheetah-run, no family, the same network sizes, UTD and batch.

Ours is the real loop (`loop.Trainer`: act, env steps with signal extraction and stored values,
reward statistics, replay, `utd` updates dispatched without waiting), with the `simbav2` preset on
`specs/dmc/cheetah_run.rew`; evaluation, logging and checkpoints are off. Theirs is the reference
repository's own envs, buffer, agent and `run_online.py` loop body, driven by
`reference_simbav2_loop.py` in its own venv. Both fill their warm-up buffer with random actions
and compile first; then they alternate rounds of `--window` agent steps (one process waits while
the other runs), each round ending when its last update is done, so that load from other
processes hits both alike. The figure is the median over rounds of the per-round ratio, in wall
and in process CPU time.

    python benchmarks/end_to_end_reference.py --reference-python /work/refvenv/bin/python \\
        --reference-path /path/to/SimbaV2 --rounds 6 --window 40 --json benchmarks/results/end_to_end_reference.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def our_trainer(tmp: Path, seed: int):
    """Our loop at the reference's sizes, warm-up buffer full and everything compiled."""
    import rewardlang
    from rcrl_backend.config import build
    from rcrl_backend.loop import Trainer
    from rcrl_backend.metrics import MetricsWriter
    from rcrl_backend.run import RunDir, make_setup

    over = {"seed": seed, "steps": 1_000_000, "eval_every": 10**9, "log_every": 10**9,
            "checkpoint_every": 10**9, "eval_at_start": False}
    cfg = build("simbav2", "simbav2", over)
    compiled = rewardlang.compile(rewardlang.load(ROOT / "specs/dmc/cheetah_run.rew"), seed=seed)
    trainer = Trainer(make_setup(compiled, cfg), RunDir(tmp))
    writer = MetricsWriter(tmp, tensorboard=False)
    while trainer.replay.size < trainer.cfg.agent.warmup_steps + 3:
        trainer.collect(writer)
        trainer.train_updates()
    wait(trainer)
    return trainer, writer


def wait(trainer) -> None:
    import jax

    jax.block_until_ready(trainer.agent)
    trainer.check_metrics()


def our_round(trainer, writer, steps: int) -> dict:
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        trainer.collect(writer)
        trainer.train_updates()
    wait(trainer)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env_steps = steps * trainer.cfg.num_envs * trainer.setup.repeat
    return {"env_steps_per_s": env_steps / wall, "env_steps_per_cpu_s": env_steps / cpu}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference-python", required=True, help="interpreter with the reference's dependencies")
    parser.add_argument("--reference-path", required=True, help="a checkout of DAVIAN-Robotics/SimbaV2")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--window", type=int, default=40, help="agent (interaction) steps per round")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    env = {**os.environ, "JAX_PLATFORMS": os.environ.get("JAX_PLATFORMS", "cpu")}
    reference = subprocess.Popen(
        [args.reference_python, str(Path(__file__).with_name("reference_simbav2_loop.py")), "--path",
         args.reference_path, "--seed", str(args.seed)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    with tempfile.TemporaryDirectory() as tmp:
        trainer, writer = our_trainer(Path(tmp), args.seed)
        theirs_setup = json.loads(reference.stdout.readline())  # ready once its warm-up is compiled
        agent = trainer.cfg.agent
        ours_setup = {"action_repeat": trainer.setup.repeat, "utd": agent.utd, "batch": agent.layout.size,
                      "warmup_steps": agent.warmup_steps, "critic_width": agent.critic_width,
                      "actor_width": agent.actor_width, "num_critics": agent.num_critics,
                      "discount": agent.discount}
        rounds = []
        for _ in range(args.rounds):
            ours = our_round(trainer, writer, args.window)
            reference.stdin.write(f"{args.window}\n")
            reference.stdin.flush()
            theirs = json.loads(reference.stdout.readline())
            rounds.append({"ours": ours, "reference": theirs})
            print(json.dumps(rounds[-1]), flush=True)
        writer.close()
    reference.stdin.close()
    reference.wait()

    def median(who, key):
        return statistics.median(r[who][key] for r in rounds)

    ratio = {key: statistics.median(r["ours"][key] / r["reference"][key] for r in rounds)
             for key in ("env_steps_per_s", "env_steps_per_cpu_s")}
    doc = {"ours": ours_setup, "reference": theirs_setup, "window": args.window, "rounds": rounds,
           "median": {who: {k: median(who, k) for k in ("env_steps_per_s", "env_steps_per_cpu_s")}
                      for who in ("ours", "reference")},
           "ours / reference": ratio}
    print(f"ours {doc['median']['ours']['env_steps_per_s']:.2f} env steps/s, reference "
          f"{doc['median']['reference']['env_steps_per_s']:.2f}; ours / reference, median of {args.rounds} rounds: "
          f"{ratio['env_steps_per_s']:.3f} wall, {ratio['env_steps_per_cpu_s']:.3f} CPU")
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    sys.exit(main())
