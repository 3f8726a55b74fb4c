"""Seeds per process: a `--seeds 0..N-1` group end to end against N single-seed trainers in turn.

For each preset and N: N trainers (seeds 0..N-1, the spec's `--family`), warm-up buffers full and
everything compiled, then interleaved rounds of three modes over the same trainers, each running
`--window` agent steps of every seed (act, env steps, stored values, reward statistics, replay,
`utd` updates):

- `sequential`: one trainer after the other, `--window` steps each: what N single-seed processes
  run one after another do, in this process (no process start-up or compile counted);
- `group, in turn`: the seeds in lockstep, each dispatching its own update (the CPU default);
- `group, vmapped`: the seeds in lockstep, their stacked states updated in one vmapped call and
  acting in one call.

Each round ends when every update has finished. Reported: seeds x updates/s and seeds x env
steps/s per mode (the fastest round), and each group mode's median per-round ratio to
`sequential`, in wall time and in process CPU time (steadier while other processes share the
cores; a mode that uses the cores better shows in wall time only).

    python benchmarks/seeds_throughput.py --presets cpu-small simbav2 --seeds 1 2 4
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path


def make_trainers(spec: Path, family: str | None, preset: str, n: int, tmp: Path, warmup: int):
    """n trainers of seeds 0..n-1, each past warm-up with its update and act compiled."""
    from rcrl_backend.config import build
    from rcrl_backend.loop import Trainer
    from rcrl_backend.metrics import MetricsWriter
    from rcrl_backend.run import RunDir, load_compiled, make_setup

    trainers, writers = [], []
    for seed in range(n):
        cfg = build("simbav2", preset, {"family": family, "seed": seed, "steps": 10**7, "eval_every": 10**9,
                                        "log_every": 10**9, "checkpoint_every": 10**9,
                                        "buffer_capacity": 50_000, "agent": {"warmup_steps": warmup}})
        run = RunDir(tmp / f"s{seed}")
        trainer = Trainer(make_setup(load_compiled(spec, seed), cfg), run)
        writer = MetricsWriter(run.path, tensorboard=False)
        while trainer.replay.size < warmup + 2:
            trainer.collect(writer)
            trainer.train_updates()
        trainer.check_metrics()
        trainers.append(trainer)
        writers.append(writer)
    return trainers, writers


def _finish(trainers, group=None) -> None:
    import jax

    jax.block_until_ready(group.stacked if group is not None and group.vectorize else [t.agent for t in trainers])
    for t in trainers:
        t.pending.clear()
        t._since_log.clear()
    if group is not None:
        group._pending.clear()


def catch_up(trainers, writers) -> None:
    """Bring the trainers to one env step (a group starts in lockstep), untimed."""
    top = max(t.env_steps for t in trainers)
    for t, w in zip(trainers, writers):
        while t.env_steps < top:
            t.collect(w)
            t.train_updates()
    _finish(trainers)


def sequential(trainers, writers, steps: int) -> None:
    for t, w in zip(trainers, writers):
        for _ in range(steps):
            t.collect(w)
            t.train_updates()
    _finish(trainers)


def grouped(group, writers, steps: int) -> None:
    from rcrl_backend.seeds import _stack

    if group.vectorize:
        group.stacked = _stack([t.agent for t in group.trainers])
    for _ in range(steps):
        group.collect(writers)
        group.train_updates()
    _finish(group.trainers, group)
    if group.vectorize:
        group._unstack()


def measure(trainers, writers, window: int, rounds: int) -> dict:
    from rcrl_backend.loop import Loop

    modes = {"sequential": lambda k: sequential(trainers, writers, k)}
    if len(trainers) > 1:
        in_turn, vmapped = Loop(trainers, vectorize=False), Loop(trainers, vectorize=True)
        modes["group, in turn"] = lambda k: grouped(in_turn, writers, k)
        modes["group, vmapped"] = lambda k: grouped(vmapped, writers, k)
        modes["group, vmapped"](2)  # compile the vmapped act and update outside the timing
    times: dict[str, list[float]] = {m: [] for m in modes}
    cpu: dict[str, list[float]] = {m: [] for m in modes}
    counts: dict[str, list[tuple[int, int]]] = {m: [] for m in modes}
    for _ in range(rounds):
        for name, run in modes.items():
            steps0, updates0 = sum(t.env_steps for t in trainers), sum(t.updates for t in trainers)
            t0, c0 = time.perf_counter(), time.process_time()
            run(window)
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            counts[name].append((sum(t.env_steps for t in trainers) - steps0,
                                 sum(t.updates for t in trainers) - updates0))
    out = {}
    for name in modes:
        best = min(range(rounds), key=lambda r: times[name][r])
        env_steps, updates = counts[name][best]
        ratio = lambda t: statistics.median(s / g for s, g in zip(t["sequential"], t[name]))  # noqa: E731
        out[name] = {"updates_per_s": updates / times[name][best], "env_steps_per_s": env_steps / times[name][best],
                     "vs_sequential": ratio(times), "vs_sequential_cpu": ratio(cpu)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", default="specs/dmc/cheetah_run.rew")
    ap.add_argument("--family", default="prc")
    ap.add_argument("--presets", nargs="+", default=["cpu-small", "simbav2"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 4], help="group sizes N")
    ap.add_argument("--window", type=int, nargs="+", default=[20, 4],
                    help="agent steps per seed per round, one per preset")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=500, help="warm-up transitions (smaller than the presets')")
    args = ap.parse_args()
    import jax

    print(f"device: {jax.default_backend()}; family {args.family}; {args.rounds} rounds, fastest shown; "
          f"ratio = median per-round sequential time / this mode's time (wall, process CPU)")
    print("| preset | N | mode | seeds x updates/s | seeds x env steps/s | vs sequential, wall | CPU |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: |")
    for preset, window in zip(args.presets, args.window * len(args.presets)):
        with tempfile.TemporaryDirectory() as tmp:
            everyone, writers = make_trainers(Path(args.spec), args.family, preset, max(args.seeds), Path(tmp),
                                              args.warmup)
            for n in args.seeds:
                catch_up(everyone[:n], writers[:n])
                result = measure(everyone[:n], writers[:n], window, args.rounds)
                for mode, r in result.items():
                    print(f"| {preset} | {n} | {mode} | {r['updates_per_s']:.1f} | {r['env_steps_per_s']:.0f} | "
                          f"{r['vs_sequential']:.2f} | {r['vs_sequential_cpu']:.2f} |", flush=True)
            for w in writers:
                w.close()


if __name__ == "__main__":
    main()
