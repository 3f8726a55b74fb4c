"""Fingerprint of a run: a hash of every named array of its newest checkpoint and of its metrics.

Two runs of the same spec, config and seed end in the same state when their fingerprints are equal;
this is how a change to the trainer is checked to change no learning result:

    rewardlang train specs/dmc/cheetah_run.rew --family prc --preset cpu-small --steps 1500 \\
        --config benchmarks/fixed_seed.json --out /tmp/before
    python benchmarks/state_hash.py /tmp/before > before.json        # ... change the code, train /tmp/after
    python benchmarks/state_hash.py /tmp/after --against before.json  # lists what differs

Metrics are hashed without their wall-clock `perf/` keys.

`--suite` trains the fixed-seed runs that guard a restructuring of the backend, one per path
through it, and fingerprints each (a few minutes on 2 CPU cores):

    python benchmarks/state_hash.py --suite > before.json             # ... change the code, then:
    python benchmarks/state_hash.py --suite --against before.json     # lists what differs, per run

Fixed-seed runs are bit-identical on one CPU type, not across types: compare fingerprints made on
the same machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np


def fingerprint(run: Path) -> dict:
    from rcrl_backend import checkpoint
    from rcrl_backend.metrics import read_jsonl

    last = checkpoint.latest(run / "checkpoints")
    digest = lambda data: hashlib.sha256(data).hexdigest()[:16]  # noqa: E731
    out = {}
    for name in ("agent", "state"):
        with np.load(last / f"{name}.npz") as f:
            out |= {f"{name}:{k}": digest(np.ascontiguousarray(f[k]).tobytes()) for k in f.files}
    meta = json.loads((last / "meta.json").read_text())
    out["meta"] = digest(json.dumps(meta, sort_keys=True).encode())
    records = [{k: v for k, v in r.items() if not k.startswith("perf/")} for r in read_jsonl(run / "metrics.jsonl")]
    out["metrics"] = digest(json.dumps(records, sort_keys=True).encode())
    return out


SMALL = {"warmup_steps": 200, "eval_every": 1000, "eval_episodes": 2, "log_every": 250,
         "checkpoint_every": 1000, "max_episode_steps": 250}
# name -> the `rcrl_backend.train` call of one fixed-seed run (each a different path through the backend)
SUITE = {
    "simbav2-prc": dict(spec="specs/dmc/cheetah_run.rew", family="prc", preset="cpu-small", steps=1500),
    "brc-family": dict(spec="specs/dmc/walker_walk.rew", agent="brc", preset="brc-cpu", family="prc", steps=1000,
                       critic_width=128, actor_width=64, batch_size=64),
    "brc-tasks-arc": dict(spec="specs/dmc/walker_walk.rew", agent="brc", preset="brc-cpu", tasks="tasks",
                          family="tasks", steps=1200, critic_width=128, actor_width=64, batch_size=64),
    "drqv2-states-cont": dict(spec="specs/dmc/cartpole_swingup.rew", agent="drqv2", preset="drqv2-cpu",
                              family="cont", steps=1500),
    "drqv2-pixels-cont": dict(spec="specs/dmc/cartpole_swingup.rew", agent="drqv2", preset="drqv2-cpu",
                              family="cont", obs="pixels", steps=600, warmup_steps=200, eval_every=600,
                              checkpoint_every=600, eval_episodes=1, buffer_capacity=2000),
}


def suite(root: Path) -> dict[str, dict]:
    import rcrl_backend
    from rcrl_backend.cli import configure_jax

    configure_jax()
    out = {}
    for name, call in SUITE.items():
        call = {**SMALL, **call}
        rcrl_backend.train(call.pop("spec"), out=root / name, progress=False, **call)
        out[name] = fingerprint(root / name)
    return out


def compare(mine: dict, other: dict) -> list[str]:
    return sorted(k for k in set(mine) | set(other) if mine.get(k) != other.get(k))


def main() -> None:
    import tempfile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, nargs="?")
    ap.add_argument("--suite", action="store_true", help="train and fingerprint the runs of SUITE")
    ap.add_argument("--against", type=Path, help="a fingerprint JSON to compare with")
    args = ap.parse_args()
    if args.suite == (args.run is not None):
        ap.error("pass a run directory or --suite")
    if args.suite:
        with tempfile.TemporaryDirectory() as tmp:
            mine = suite(Path(tmp))
    else:
        mine = fingerprint(args.run)
    if args.against is None:
        json.dump(mine, sys.stdout, indent=1, sort_keys=True)
        return
    other = json.loads(args.against.read_text())
    pairs = [(n, mine[n], other.get(n, {})) for n in mine] if args.suite else [("run", mine, other)]
    differ = 0
    for name, a, b in pairs:
        keys = compare(a, b)
        differ += len(keys)
        print(f"{name}: {len(a)} entries, {len(keys)} differ" + "".join(f"\n  {k}" for k in keys))
    raise SystemExit(1 if differ else 0)


if __name__ == "__main__":
    main()
