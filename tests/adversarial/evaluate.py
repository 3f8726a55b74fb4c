"""Run a checked spec the way the trainer would, and hold its NumPy and JAX rewards to each other
and to the checker's proven intervals.

Signals come from a short random-action rollout of the spec's real env (each signal's rows shuffled
on their own, so combinations the interval analysis allows but one trajectory would not show up
too); a signal with a declared range is drawn uniformly from what the analysis assumed of it
instead (the declaration narrowed by what the env guarantees). psi comes from
every family: all members of a finite one, draws from a continuous one, and the nominal. A
perturbed member scales the reward's coefficients, so only the other rows must stay inside the
reward's proven interval; every row must be finite where that interval is.
"""

from __future__ import annotations

import functools
import math

import numpy as np

ROLLOUT_STEPS = 64
DRAWS = 16
RTOL = 1e-5  # float32 against float64 rounded to float32 (beyond its range both are inf)


def signal_values(spec, seed: int = 0) -> dict[str, np.ndarray]:
    """(T, ...) per signal: rollout values within what the env produces, declared ranges sampled."""
    rng = np.random.default_rng(seed)
    rolled = _rollout(spec.env.kind, spec.env.args, tuple((n, s.expr) for n, s in spec.signals.items()), seed)
    values = {}
    for name, sig in spec.signals.items():
        rows = rolled[name]
        if sig.range is not None:
            lo, hi = (np.clip(b, -1e6, 1e6) for b in sig.interval)
            rows = rng.uniform(lo, hi, size=rows.shape)
        values[name] = np.concatenate([rows, rng.permutation(rows)])
    return values


@functools.lru_cache(maxsize=32)
def _rollout(kind: str, args: tuple, signals: tuple, seed: int) -> dict[str, np.ndarray]:
    """A random-action rollout of the env, once per env and set of signals (binding one is slow)."""
    from rewardlang.bindings import bind
    from rewardlang.bindings.rollout import random_rollout
    from rewardlang.spec import EnvRef

    binding = bind(EnvRef(kind, args, None))
    env = binding.make(dict(signals), seed=seed)
    rollout = random_rollout(binding, env, ROLLOUT_STEPS, seed)
    return {name: np.asarray(rollout.signals[name], dtype=np.float64) for name, _ in signals}


def psi_rows(compiled, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(M, p): the nominal, every finite family's members, draws of every continuous family; and
    (M,) whether each row comes from a `perturb` family."""
    import jax

    rows, perturbed = [compiled.nominal_psi[None]], [np.zeros(1, bool)]
    for i, name in enumerate(compiled.families):
        fam = compiled.family(name)
        if fam.members is not None:
            psi = np.asarray(fam.members, dtype=np.float32)
        else:
            psi = np.asarray(fam.sample(jax.random.PRNGKey(seed + i), DRAWS)[0], dtype=np.float32)
        rows.append(psi)
        perturbed.append(np.full(len(psi), fam.kind == "perturb"))
    return np.concatenate(rows), np.concatenate(perturbed)


def assert_runs(spec, compiled, seed: int = 0) -> None:
    """NumPy and JAX agree, and are finite and inside the proven interval where that is finite."""
    import jax.numpy as jnp

    if spec.env is None and spec.signals:
        return  # no env to read values from
    stored = compiled.store(signal_values(spec, seed)) if spec.signals else np.zeros((1, 0), np.float32)
    psi, perturbed = psi_rows(compiled, seed)
    rows = np.broadcast_to(psi[:, None, :], (len(psi), len(stored), psi.shape[1]))  # one psi per transition
    r_np = np.asarray(compiled.reward_np(rows, stored[None]), dtype=np.float64)
    r_jax = np.asarray(compiled.reward(jnp.asarray(rows), jnp.asarray(stored[None])), dtype=np.float64)
    assert r_np.shape == r_jax.shape == (len(psi), len(stored)), (r_np.shape, r_jax.shape)
    scale = max(1.0, float(np.max(np.abs(r_np[np.isfinite(r_np)]), initial=0.0)))
    with np.errstate(over="ignore"):
        r_np32 = r_np.astype(np.float32)
    np.testing.assert_allclose(r_jax, r_np32, rtol=RTOL, atol=RTOL * scale, equal_nan=True,
                               err_msg="the JAX reward differs from the NumPy twin")
    for row, scaled, values_np, values_jax in zip(psi, perturbed, r_np, r_jax):
        name = compiled.analysis.rewards[int(row[0])]
        lo, hi = spec.rewards[name].interval
        slack = 1e-5 * max(1.0, abs(lo) if math.isfinite(lo) else 0.0, abs(hi) if math.isfinite(hi) else 0.0)
        for values in (values_np, values_jax):
            if math.isfinite(lo) and math.isfinite(hi):
                assert np.all(np.isfinite(values)), f"reward '{name}' is proven in [{lo}, {hi}] but is not finite"
            finite = values[np.isfinite(values)]
            assert scaled or np.all(finite >= lo - slack) and np.all(finite <= hi + slack), (
                f"reward '{name}' reaches [{finite.min()}, {finite.max()}] outside its proven [{lo}, {hi}]")
