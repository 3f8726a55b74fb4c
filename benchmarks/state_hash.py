"""Fingerprint of a run: a hash of every named array of its newest checkpoint and of its metrics.

Two runs of the same spec, config and seed end in the same state when their fingerprints are equal;
this is how a change to the trainer is checked to change no learning result:

    rewardlang train specs/dmc/cheetah_run.rew --family prc --preset cpu-small --steps 1500 \\
        --config benchmarks/fixed_seed.json --out /tmp/before
    python benchmarks/state_hash.py /tmp/before > before.json        # ... change the code, train /tmp/after
    python benchmarks/state_hash.py /tmp/after --against before.json  # lists what differs

Metrics are hashed without their wall-clock `perf/` keys.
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--against", type=Path, help="a fingerprint JSON to compare with")
    args = ap.parse_args()
    mine = fingerprint(args.run)
    if args.against is None:
        json.dump(mine, sys.stdout, indent=1, sort_keys=True)
        return
    other = json.loads(args.against.read_text())
    differ = sorted(k for k in set(mine) | set(other) if mine.get(k) != other.get(k))
    print(f"{len(mine)} entries, {len(differ)} differ" + "".join(f"\n  {k}" for k in differ))
    raise SystemExit(1 if differ else 0)


if __name__ == "__main__":
    main()
