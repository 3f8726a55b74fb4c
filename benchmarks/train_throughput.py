"""End-to-end training throughput, env collection included, with a breakdown of where time goes.

For the baseline (no family) and RCRL (a finite family, alpha 0.5), in the same process: fill the
warm-up buffer, run a few training steps to compile everything, then time `--window` agent steps of
the real loop (act, env steps with signal extraction, stored values, per-member reward statistics,
replay, `utd` updates), alternating between the two variants in `--rounds` chunks so that load from
other processes hits both alike. Reports env steps/s, each part's share of the time, and RCRL's
end-to-end time relative to the baseline's: the median over rounds of the per-round ratio, in wall
time and in process CPU time (steadier when other processes share the cores). Then times what the
host does for one update batch before the jitted update (replay sample, observation
normalization, transfer to the device) against the time of an update.

    python benchmarks/train_throughput.py --spec specs/dmc/cheetah_run.rew --family prc --preset cpu-small
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def make_trainer(compiled, family: str | None, agent: str, preset: str | None, seed: int, tmp: Path):
    """A trainer with a full warm-up buffer and everything compiled. A split batch (BRC: nominal +
    conditioned) is compared at equal batch: the baseline, which drops the conditioned part, gets
    a nominal part as large as the whole."""
    from rcrl_backend.config import build
    from rcrl_backend.loop import Trainer
    from rcrl_backend.metrics import MetricsWriter
    from rcrl_backend.run import RunDir, make_setup

    over = {"family": family, "seed": seed, "steps": 10**7, "eval_every": 10**9,
            "log_every": 10**9, "checkpoint_every": 10**9, "buffer_capacity": 100_000}
    cfg = build(agent, preset, over)
    if family is None and cfg.agent.split_batch:  # equal batch: the baseline's is nominal + conditioned
        whole = cfg.agent.nominal_batch + cfg.agent.conditioned_batch
        cfg = build(agent, preset, {**over, "agent": {"nominal_batch": whole, "conditioned_batch": whole}})
    trainer = Trainer(make_setup(compiled, cfg), RunDir(tmp))
    writer = MetricsWriter(tmp, tensorboard=False)
    while trainer.replay.size < cfg.agent.warmup_steps + 3:
        trainer.collect(writer)
        trainer.train_updates()
    return trainer, writer


def timed(trainer, writer, steps: int, totals: dict) -> tuple[float, float]:
    """Run `steps` agent steps of the real loop, add where the time went to `totals`, and
    return (wall, process CPU) seconds.

    The loop dispatches its updates without waiting for them, so an update's time would show up
    in whatever next waits for the agent (the next act). Here each agent step's updates are waited
    for where they are dispatched, and that wait is booked to the updates: every share is timed
    where its work completes."""
    import jax

    trainer.timers = dict.fromkeys(trainer.timers, 0.0)
    trainer.env.timers = dict.fromkeys(trainer.env.timers, 0.0)
    steps0, updates0, t0, cpu0 = trainer.env_steps, trainer.updates, time.perf_counter(), time.process_time()
    for _ in range(steps):
        trainer.collect(writer)
        trainer.train_updates()
        t = time.perf_counter()
        jax.block_until_ready(trainer.agent)
        trainer.timers["update"] += time.perf_counter() - t
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    env_t, loop_t = trainer.env.timers, trainer.timers
    parts = {
        "env step + extraction": env_t["env"],
        "stored values": env_t["store"],
        "per-term episode sums": env_t["terms"],
        "vector-env bookkeeping": loop_t["env"] - sum(env_t.values()),
        "act": loop_t["act"],
        "member rewards + normalizer": loop_t["normalize"],
        "replay add": loop_t["replay"],
        "updates (sample + jitted update, to completion)": loop_t["update"],
    }
    parts["other loop overhead"] = wall - sum(parts.values())
    for k, v in {**parts, "wall": wall, "env_steps": trainer.env_steps - steps0,
                 "updates": trainer.updates - updates0}.items():
        totals[k] = totals.get(k, 0.0) + v
    return wall, cpu


def host_batch_cost(trainer, batch_size: int, n: int = 200) -> float:
    """Mean seconds per update of what the host does before the jitted update runs: sampling the
    replay, normalizing the observations, and the transfer of the batch onto the device (the loop's
    own `train_updates` steps, with a generator of its own so the trainer's stream is untouched)."""
    import jax

    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(n):
        batch = trainer.replay.sample(rng, batch_size)
        batch["obs"] = trainer.obs_norm(batch["obs"])
        batch["next_obs"] = trainer.obs_norm(batch["next_obs"])
        jax.block_until_ready(jax.device_put(batch))
    return (time.perf_counter() - t) / n


def summarize(totals: dict, members: int, family) -> dict:
    wall = totals["wall"]
    shares = {k: v / wall for k, v in totals.items() if k not in ("wall", "env_steps", "updates")}
    return {"family": family, "members": members, "wall_s": wall,
            "env_steps_per_s": totals["env_steps"] / wall, "updates_per_s": totals["updates"] / wall,
            "shares": shares}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="specs/dmc/cheetah_run.rew")
    ap.add_argument("--family", default="prc")
    ap.add_argument("--agent", default="simbav2")
    ap.add_argument("--preset", default="cpu-small")
    ap.add_argument("--window", type=int, default=500, help="timed agent steps per variant")
    ap.add_argument("--rounds", type=int, default=5, help="alternations between the variants")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    ap.add_argument("--host-batch", type=int, nargs="*", default=[],
                    help="also time the host's batch preparation at these batch sizes (e.g. the paper's)")
    args = ap.parse_args()

    import jax

    import rewardlang
    from rcrl_backend.cli import configure_jax

    configure_jax()
    compiled = rewardlang.compile(rewardlang.load(args.spec), seed=args.seed)
    families = (None, args.family)
    with tempfile.TemporaryDirectory() as tmp:
        runs = [make_trainer(compiled, fam, args.agent, args.preset, args.seed, Path(tmp) / str(fam)) for fam in families]
        totals, rounds = [{}, {}], []
        chunk = max(args.window // args.rounds, 1)
        for _ in range(args.rounds):
            rounds.append([timed(trainer, writer, chunk, tot) for (trainer, writer), tot in zip(runs, totals)])
        for _, writer in runs:
            writer.close()
    results = [summarize(tot, len(tr.setup.members), fam) for (tr, _), tot, fam in zip(runs, totals, families)]
    trainer = runs[1][0]
    sizes = dict.fromkeys((trainer.cfg.agent.layout.size, *args.host_batch))
    host = {size: host_batch_cost(trainer, size) for size in sizes}
    base, rcrl = results
    print(f"{args.spec}, preset {args.preset}, {args.window} timed agent steps, jax {jax.__version__}, "
          f"{jax.devices()[0].platform}")
    print("| | baseline | RCRL (" + f"{args.family}, {rcrl['members']} members) |")
    print("| --- | --- | --- |")
    print(f"| env steps/s | {base['env_steps_per_s']:.1f} | {rcrl['env_steps_per_s']:.1f} |")
    print(f"| updates/s | {base['updates_per_s']:.1f} | {rcrl['updates_per_s']:.1f} |")
    for part in base["shares"]:
        print(f"| share: {part} | {base['shares'][part]:.1%} | {rcrl['shares'][part]:.1%} |")
    per_update = totals[1]["updates (sample + jitted update, to completion)"] / totals[1]["updates"]
    print(f"| host batch (sample + normalize + transfer), ms per update | " + ", ".join(
        f"{t * 1e3:.3f} at batch {size}" for size, t in host.items())
          + f" | of the RCRL update's {per_update * 1e3:.2f} ms: {host[trainer.cfg.agent.layout.size] / per_update:.1%} |")
    ratios = {kind: statistics.median(r[i] / b[i] for b, r in rounds) for i, kind in enumerate(("wall", "cpu"))}
    print(f"\nRCRL / baseline time, median over {args.rounds} rounds of {chunk} agent steps: "
          f"{ratios['wall']:.3f} wall, {ratios['cpu']:.3f} CPU (per round, wall: "
          + " ".join(f"{r[0] / b[0]:.3f}" for b, r in rounds) + ")")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                         "results": results, "rcrl_over_baseline": ratios,
                                         "rounds": rounds, "host_batch_s": host,
                                         "update_s": per_update}, indent=2))


if __name__ == "__main__":
    main()
