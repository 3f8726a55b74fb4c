"""What the checkpoint manifest costs: `checkpoint.save` (which hashes every file it writes) and
`checkpoint.verify` (which hashes them again on resume and eval) against writing the same arrays
with `np.savez` alone, interleaved in one process.

    python benchmarks/checkpoint_manifest.py --transitions 100000 --rounds 5
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from rcrl_backend import checkpoint


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--transitions", type=int, default=100_000, help="replay size (cheetah-run: 17 obs dims)")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n = args.transitions
    arrays = {"replay/obs": rng.standard_normal((n, 17), np.float32),
              "replay/next_obs": rng.standard_normal((n, 17), np.float32),
              "replay/action": rng.standard_normal((n, 6), np.float32),
              "replay/stored": rng.standard_normal((n, 2, 3), np.float32)}
    agent = {"w": rng.standard_normal((1_000_000,), np.float32)}  # ~4 MB of parameters
    root = Path(tempfile.mkdtemp())
    plain, saved, verified = [], [], []
    try:
        for r in range(args.rounds):
            t = time.perf_counter()
            (root / "plain").mkdir()
            np.savez(root / "plain" / "agent.npz", **agent)
            np.savez(root / "plain" / "state.npz", **arrays)
            plain.append(time.perf_counter() - t)
            shutil.rmtree(root / "plain")
            t = time.perf_counter()
            path = checkpoint.save(root / "ckpt", r, agent, arrays, {"step": r})
            saved.append(time.perf_counter() - t)
            t = time.perf_counter()
            checkpoint.verify(path)
            verified.append(time.perf_counter() - t)
    finally:
        shutil.rmtree(root)
    size = sum(a.nbytes for a in arrays.values()) / 2**20
    print(f"{size:.0f} MiB of replay: savez {np.median(plain) * 1e3:.0f} ms, save with manifest "
          f"{np.median(saved) * 1e3:.0f} ms ({np.median(saved) / np.median(plain):.2f}x), verify "
          f"{np.median(verified) * 1e3:.0f} ms ({np.median(verified) / np.median(plain):.2f}x of savez)")


if __name__ == "__main__":
    main()
