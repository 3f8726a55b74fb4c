"""Reward throughput: the compiled JAX reward on many transitions x many family members, against a
per-transition Python loop (what a gymnasium reward wrapper does) and hand-vectorized NumPy.

    python benchmarks/reward_throughput.py                              # 1e6 transitions x 1024 members
    python benchmarks/reward_throughput.py --transitions 100000 --repeats 1   # a quick look

The task, identical for every implementation, is what per-member reward normalization needs: for
each of the 1024 members of a spec's `prc` family and every transition, the reward, reduced to its
per-member sum and sum of squares. Two shipped specs: `gym/walker2d` (linear, 3 terms: weights
perturbed) and `dmc/hopper_hop` (multiplicative tolerance terms: exponents perturbed). Stored rows
are random in each term's range. Transitions are processed in chunks so memory stays bounded. The
Python loop is timed on a subsample and extrapolated per evaluation. Figures are ns per reward
evaluation (one transition under one member) and ratios against the compiled JAX reward.
`compiled.reward` evaluates every reward the spec compiles (hopper_hop has three, selected per
psi); the trainer's path, `rcrl_backend.rcrl.member_rewards` (what the loop calls at every step for
the per-member statistics, built on `compiled.reward_for` of the rewards the run can select), only
those the family's rows select, with the loop's (N, R, k) layout and row mask (R = 1 here).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import rewardlang

ROOT = Path(__file__).resolve().parent.parent
FAMILY = "trainer path: rcrl.member_rewards (reward_for)"


def stored_rows(compiled, n: int, rng) -> np.ndarray:
    """Random stored rows: tolerance-valued terms in [0, 1], others roughly unit scale."""
    cols = []
    for slot in compiled.stored.slots:
        term = compiled.spec.terms.get(slot.label)
        lo, hi = term.interval if term is not None else (-np.inf, np.inf)
        if np.isfinite(lo) and np.isfinite(hi):
            cols.append(rng.uniform(lo, hi, (n, slot.size)))
        else:
            cols.append(np.abs(rng.normal(0, 2, (n, slot.size))) if lo >= 0 else
                        rng.normal(0, 2, (n, slot.size)))
    return np.concatenate(cols, axis=1).astype(np.float32)


def jax_stats_fn(reward):
    """Per-member reward sum and sum of squares, chunk by chunk, with one jitted chunk kernel."""
    @jax.jit
    def stats(psi, rows):
        r = reward(psi[:, None, :], rows[None, :, :])  # (M, chunk)
        return r.sum(1), (r * r).sum(1)

    def run(members, stored, chunk):
        psi = jnp.asarray(members)
        s = ss = 0.0
        for start in range(0, len(stored), chunk):
            a, b = stats(psi, jnp.asarray(stored[start:start + chunk]))
            s, ss = s + a, ss + b
        return np.asarray(s), np.asarray(ss)

    return run


def trainer_stats_fn(compiled, family, members):
    """The same statistics through the function the training loop calls at every step."""
    from rcrl_backend import rcrl

    rewards = rcrl.member_rewards(compiled, family, members)  # called as the loop calls it
    reduce = jax.jit(lambda r: (r.sum(1), (r * r).sum(1)))  # the benchmark's own task, one pass

    def run(chunk_stored, chunk):
        s = ss = 0.0
        for start in range(0, len(chunk_stored), chunk):
            rows = jnp.asarray(chunk_stored[start:start + chunk])[:, None, :]  # (n, R = 1, k)
            a, b = reduce(rewards(rows, jnp.ones(rows.shape[:2], jnp.float32)))  # (M, n) -> (M,)
            s, ss = s + a, ss + b
        return np.asarray(s), np.asarray(ss)

    return run


def numpy_twin_stats(compiled, members, stored, chunk):
    s = ss = 0.0
    for start in range(0, len(stored), chunk):
        r = compiled.reward_np(members[:, None, :], stored[None, start:start + chunk, :])
        s, ss = s + r.sum(1), ss + np.einsum("ij,ij->i", r, r)
    return s, ss


def hand_numpy_linear(weights, stored, chunk):
    s = ss = 0.0
    for start in range(0, len(stored), chunk):
        r = weights @ stored[start:start + chunk].T  # (M, chunk)
        s, ss = s + r.sum(1), ss + np.einsum("ij,ij->i", r, r)
    return s, ss


def hand_numpy_prod(exponents, stored, chunk):
    s = ss = 0.0
    for start in range(0, len(stored), chunk):
        rows = stored[start:start + chunk]
        r = rows[None, :, 0] ** exponents[:, 0:1] * rows[None, :, 1] ** exponents[:, 1:2]
        s, ss = s + r.sum(1), ss + np.einsum("ij,ij->i", r, r)
    return s, ss


def python_loop_linear(weights, stored):
    """A reward wrapper: per transition, every member's reward in plain Python."""
    w = weights.tolist()
    s, ss = [0.0] * len(w), [0.0] * len(w)
    for row in stored.tolist():
        c0, c1, c2 = row
        for m, (w0, w1, w2) in enumerate(w):
            r = w0 * c0 + w1 * c1 + w2 * c2
            s[m] += r
            ss[m] += r * r
    return np.array(s), np.array(ss)


def python_loop_prod(exponents, stored):
    e = exponents.tolist()
    s, ss = [0.0] * len(e), [0.0] * len(e)
    for row in stored.tolist():
        standing, hopping = row[:2]
        for m, (e0, e1) in enumerate(e):
            r = standing ** e0 * hopping ** e1
            s[m] += r
            ss[m] += r * r
    return np.array(s), np.array(ss)


def interleaved(fns: dict, rounds: int) -> tuple[dict, dict]:
    """Best wall time of each function over rounds that alternate between them, so that noise
    from other processes on the machine hits every implementation alike."""
    best, out = {k: np.inf for k in fns}, {}
    for _ in range(rounds):
        for name, fn in fns.items():
            start = time.perf_counter()
            out[name] = fn()
            best[name] = min(best[name], time.perf_counter() - start)
    return best, out


def bench(spec_path, hand, loop, coef_slots, args, rng) -> dict:
    compiled = rewardlang.compile(rewardlang.load(ROOT / spec_path))
    family = compiled.family("prc")
    members = family.members[1:][: args.members]  # the 1024 alternatives
    stored = stored_rows(compiled, args.transitions, rng)
    coefs = members[:, coef_slots].astype(np.float32)
    jax_stats = jax_stats_fn(compiled.reward)
    trainer = trainer_stats_fn(compiled, family, members)
    tail = len(stored) % args.chunk
    for part in (stored[: args.chunk], stored[-tail:] if tail else None):  # compile outside the timing
        if part is not None:
            jax_stats(members, part, args.chunk)
            trainer(part, args.chunk)

    sub, sub_loop = stored[: args.twin_transitions], stored[: args.loop_transitions]
    evals = {"compiled JAX reward": len(stored), FAMILY: len(stored),
             "hand-vectorized NumPy": len(stored),
             "compiled NumPy twin (float64)": len(sub), "Python loop (reward wrapper)": len(sub_loop)}
    t, out = interleaved({
        "compiled JAX reward": lambda: jax_stats(members, stored, args.chunk),
        FAMILY: lambda: trainer(stored, args.chunk),
        "hand-vectorized NumPy": lambda: hand(coefs, stored, args.numpy_chunk),
        "compiled NumPy twin (float64)": lambda: numpy_twin_stats(compiled, members, sub,
                                                                  args.numpy_chunk),
        "Python loop (reward wrapper)": lambda: loop(coefs.astype(np.float64), sub_loop),
    }, args.repeats)
    s_jax, s_np = out["compiled JAX reward"][0], out["hand-vectorized NumPy"][0]
    s_twin, s_loop = out["compiled NumPy twin (float64)"][0], out["Python loop (reward wrapper)"][0]
    scale = np.abs(s_np).max() + 1.0
    assert np.abs(s_jax - s_np).max() / scale < 1e-3, "JAX and hand NumPy disagree"
    assert np.abs(out[FAMILY][0] - s_np).max() / scale < 1e-3
    assert np.abs(s_twin - hand(coefs, sub, args.numpy_chunk)[0]).max() / scale < 1e-3
    assert np.abs(s_loop - hand(coefs, sub_loop, args.numpy_chunk)[0]).max() / scale < 1e-3

    ns = {k: 1e9 * t[k] / (evals[k] * len(members)) for k in t}
    return {"spec": spec_path, "transitions": len(stored), "members": len(members),
            "stored_k": compiled.stored.size, "ns_per_eval": ns,
            "vs_reward": {k: v / ns["compiled JAX reward"] for k, v in ns.items()},
            "vs_reward_for": {k: v / ns[FAMILY] for k, v in ns.items()}}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--transitions", type=int, default=1_000_000)
    p.add_argument("--members", type=int, default=1024)
    p.add_argument("--chunk", type=int, default=512,
                   help="Transitions per JAX kernel call: (members, chunk) rewards stay in cache.")
    p.add_argument("--numpy-chunk", type=int, default=4096,
                   help="Transitions per NumPy step (larger amortizes NumPy's per-call cost).")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--loop-transitions", type=int, default=200)
    p.add_argument("--twin-transitions", type=int, default=50_000)
    p.add_argument("--out", type=Path, default=None, help="Write the results as JSON here.")
    args = p.parse_args()
    rng = np.random.default_rng(0)
    results = [
        bench("specs/gym/walker2d.rew", hand_numpy_linear, python_loop_linear, [1, 2, 3], args, rng),
        bench("specs/dmc/hopper_hop.rew", hand_numpy_prod, python_loop_prod, [2, 3], args, rng),
    ]
    for r in results:
        print(f"\n{r['spec']}: {r['transitions']:,} transitions x {r['members']} members, "
              f"k={r['stored_k']}")
        print("| implementation | ns / evaluation | / compiled.reward | / reward_for |")
        print("| --- | ---: | ---: | ---: |")
        for name, ns in r["ns_per_eval"].items():
            print(f"| {name} | {ns:.3g} | {r['vs_reward'][name]:.3g} | "
                  f"{r['vs_reward_for'][name]:.3g} |")
    if args.out:
        args.out.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
