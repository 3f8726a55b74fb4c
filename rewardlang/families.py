"""Family samplers: the distribution p_Psi of alternative psi vectors, with what the agent sees.

Every sampler is pure JAX (`sample(key, n)` jit-able, n static). Finite families (`grid`, `set`,
`perturb(..., size=N)`) hold `members`, row 0 the nominal psi; `sample` draws rows 1.. uniformly
and conditions on the row index. Continuous families condition on a standardized vector: the
log-perturbation for `perturb` (standardized over its log-uniform range, or divided by sigma for
log-normal), each axis' value for `sample` (log-space for log-scale distributions).

Stratified perturbation: the paper names a stratified log-uniform without spelling out the
strata, so each batch is a Latin hypercube in log space: for every coefficient, the n draws fall
one each into the n equal-probability strata of [log low, log high], in a random order that is
independent across coefficients. Marginals stay exactly log-uniform; a batch (or a size=N set)
covers the whole range evenly instead of clustering.
"""

from __future__ import annotations

import itertools
import math
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from rewardlang import spec as S
from rewardlang.analysis import Analysis

_SQRT12 = math.sqrt(12.0)


@dataclass(frozen=True, eq=False)
class Family:
    """One family of a compiled spec; see docs/contract.md for the contract."""

    name: str
    kind: str  # "perturb" | "grid" | "set" | "sample"
    size: int | None  # alternatives (rows 1..); None when continuous
    members: np.ndarray | None  # (size + 1, p) float32, row 0 the nominal
    labels: list[str] | None
    cond_dim: int  # 0: cond is an int32 row index; else the standardized vector's length
    nominal_cond: Any
    slots: tuple[int, ...]  # the psi slots this family varies
    rewards: tuple[str, ...]  # the rewards its rows (nominal included) select
    _draw: Callable = field(repr=False)
    _condition: Callable | None = field(default=None, repr=False)  # continuous families

    def sample(self, key: jax.Array, n: int):
        """(psi (n, p) float32, cond): int32 rows (finite) or float32 (n, cond_dim) vectors."""
        return self._draw(key, n)

    def condition(self, psi) -> np.ndarray | None:
        """A continuous family's conditioning vector (cond_dim,) for one psi (p,), standardized as
        `sample` standardizes its draws: what an agent acts under to be steered to that member.
        None when psi is not one of the family's (another reward, or a slot the family does not
        vary differs); ValueError, naming the value, when it lies outside the family's support."""
        if self._condition is None:
            raise TypeError(f"family '{self.name}' is finite: its members are rows, not vectors")
        return self._condition(np.asarray(psi, np.float64))


def _uniforms(key, n: int, m: int, stratified: bool) -> jax.Array:
    """(n, m) uniforms in [0, 1); stratified: one per 1/n stratum per column, shuffled."""
    k_rank, k_jitter = jax.random.split(key)
    u = jax.random.uniform(k_jitter, (n, m))
    if stratified:
        ranks = jnp.argsort(jax.random.uniform(k_rank, (n, m)), axis=0).astype(jnp.float32)
        u = (ranks + u) / n
    return u


def perturbation_sampler(kind: S.PerturbFamily, m: int):
    """(draw, standardize) for a perturbation distribution over m coefficients:
    `draw(key, n) -> (log_delta (n, m), cond (n, m))`, `standardize(log_delta) -> cond`."""
    if kind.dist == "lognormal":
        sigma = float(kind.sigma)

        def draw(key, n):
            log_delta = sigma * jax.random.normal(key, (n, m))
            return log_delta, log_delta / sigma

        return draw, lambda log_delta: log_delta / sigma
    a, b = math.log(kind.low), math.log(kind.high)
    mid, scale = 0.5 * (a + b), _width(a, b)

    def draw(key, n):
        log_delta = a + (b - a) * _uniforms(key, n, m, kind.stratified)
        return log_delta, (log_delta - mid) / scale

    return draw, lambda log_delta: (log_delta - mid) / scale


def _width(lo: float, hi: float) -> float:
    """The standard deviation of uniform(lo, hi), the unit of its standardized conditioning; a
    zero-width range (`spread=1`) has one value, standardized to 0 rather than 0 / 0."""
    return (hi - lo) / _SQRT12 if hi > lo else 1.0


def _seed_key(seed: int, name: str) -> jax.Array:
    return jax.random.fold_in(jax.random.PRNGKey(seed), zlib.crc32(name.encode()))


def _finite(name, kind_name, rows: np.ndarray, labels: list[str], slots, an: Analysis) -> Family:
    members = jnp.asarray(rows, jnp.float32)
    size = rows.shape[0] - 1
    rewards = tuple(an.rewards[i] for i in sorted({int(s) for s in rows[:, 0]}))

    def draw(key, n):
        idx = jax.random.randint(key, (n,), 1, size + 1, dtype=jnp.int32)
        return members[idx], idx

    return Family(name, kind_name, size, np.asarray(rows, np.float32), labels, 0, 0,
                  tuple(int(s) for s in slots), rewards, draw)


def _varies_only(base: np.ndarray, slots, psi: np.ndarray) -> bool:
    """Whether psi equals the family's base psi outside the slots it varies (selector included)."""
    others = np.ones(len(base), bool)
    others[list(slots)] = False
    return bool(np.allclose(psi[others], base[others], rtol=1e-6, atol=1e-6))


def _within(x: float, lo: float, hi: float, open_low: bool = False) -> bool:
    """lo <= x <= hi up to float32 rounding of x (x > lo for an open lower end)."""
    tol = 1e-6 * max(1.0, abs(x))
    return (x > lo if open_low else x >= lo - tol) and x <= hi + tol


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _perturb(fam: S.FamilyDef, an: Analysis, nominal: np.ndarray, seed: int) -> Family:
    kind: S.PerturbFamily = fam.kind
    base = an.psi_of(S.RewardInstance(kind.reward))
    slots = np.array([s for s, _ in an.coefficients[kind.reward]])
    draw_log, standardize = perturbation_sampler(kind, len(slots))
    base_j, slots_j = jnp.asarray(base, jnp.float32), jnp.asarray(slots)

    def psi_of(log_delta):
        psi = jnp.broadcast_to(base_j, log_delta.shape[:1] + base_j.shape)
        return psi.at[:, slots_j].multiply(jnp.exp(log_delta))

    if kind.size is not None:
        log_delta, _ = draw_log(_seed_key(seed, fam.name), kind.size)
        rows = np.vstack([nominal[None], np.asarray(psi_of(log_delta), np.float64)])
        deltas = np.exp(np.asarray(log_delta, np.float64))
        labels = ["nominal"] + ["delta=(" + ", ".join(_fmt(d) for d in row) + ")" for row in deltas]
        return _finite(fam.name, "perturb", rows, labels, slots, an)

    def draw(key, n):
        log_delta, cond = draw_log(key, n)
        return psi_of(log_delta), cond.astype(jnp.float32)

    nominal_cond = np.asarray(standardize(np.zeros(len(slots))), np.float32)
    coefficients = np.asarray(base, np.float64)[slots]
    names = [an.psi_slots[s].name for s in slots]

    def condition(psi):
        if not _varies_only(np.asarray(base, np.float64), slots, psi):
            return None
        zero = coefficients == 0
        if not np.allclose(psi[slots][zero], 0.0):
            return None  # Delta scales a zero coefficient to zero
        delta = np.where(zero, 1.0, psi[slots] / np.where(zero, 1.0, coefficients))
        lo, hi = (0.0, np.inf) if kind.dist == "lognormal" else (kind.low, kind.high)
        for name, d in zip(names, delta):
            if not _within(float(d), lo, hi, open_low=kind.dist == "lognormal"):
                dist = f"lognormal({kind.sigma:g})" if kind.dist == "lognormal" else \
                    f"loguniform({kind.low:g}, {kind.high:g})"
                raise ValueError(f"Delta[{name}] = {d:.4g} is outside the support of family "
                                 f"'{fam.name}' ({dist})")
        return np.asarray(standardize(np.log(delta)), np.float32)

    return Family(fam.name, "perturb", None, None, None, len(slots), nominal_cond,
                  tuple(int(s) for s in slots), _continuous_rewards(an, kind.reward), draw, condition)


def _axis_slot(an: Analysis, reward: str, name: str) -> int:
    for slot in an.psi_slots[1:]:
        if slot.name == name and slot.kind in ("reward_param", "param") and (
                slot.reward in (reward, None)):
            return slot.index
    raise KeyError(name)


def _grid(fam: S.FamilyDef, an: Analysis, nominal: np.ndarray) -> Family:
    kind: S.GridFamily = fam.kind
    names = [n for n, _ in kind.axes]
    insts = [S.RewardInstance(kind.reward, tuple(zip(names, point)), fam.span)
             for point in itertools.product(*(vals for _, vals in kind.axes))]
    return _from_instances(fam, "grid", insts, an, nominal)


def _from_instances(fam, kind_name, insts, an: Analysis, nominal) -> Family:
    rows = np.vstack([nominal[None]] + [an.psi_of(i)[None] for i in insts])
    labels = ["nominal"] + [i.label for i in insts]
    varied = tuple(j for j in range(rows.shape[1]) if np.unique(rows[:, j]).size > 1)
    return _finite(fam.name, kind_name, rows, labels, varied, an)


def _axis_sampler(dist: S.Distribution):
    """(draw(key, n) -> (value, cond), standardize(value)) for one `sample` axis."""
    kind, args = dist.kind, tuple(float(a) for a in dist.args)
    if kind in ("uniform", "loguniform"):
        lo, hi = (math.log(args[0]), math.log(args[1])) if kind == "loguniform" else args
        mid, scale = 0.5 * (lo + hi), _width(lo, hi)
        to_value = jnp.exp if kind == "loguniform" else (lambda z: z)
        to_space = np.log if kind == "loguniform" else (lambda z: z)

        def draw(key, n):
            x = jax.random.uniform(key, (n,), minval=lo, maxval=hi)
            return to_value(x), (x - mid) / scale

        return draw, lambda v: (to_space(v) - mid) / scale
    mu, sigma = args if len(args) == 2 else (0.0, args[0])
    to_value = jnp.exp if kind == "lognormal" else (lambda z: z)
    to_space = np.log if kind == "lognormal" else (lambda z: z)

    def draw(key, n):
        z = jax.random.normal(key, (n,))
        return to_value(mu + sigma * z), z

    return draw, lambda v: (to_space(v) - mu) / sigma


def _sample(fam: S.FamilyDef, an: Analysis, nominal: np.ndarray) -> Family:
    kind: S.SampleFamily = fam.kind
    base = an.psi_of(S.RewardInstance(kind.reward), fill_missing=True)
    slots = [_axis_slot(an, kind.reward, n) for n, _ in kind.axes]
    samplers = [_axis_sampler(d) for _, d in kind.axes]
    base_j, slots_j = jnp.asarray(base, jnp.float32), jnp.asarray(slots)
    same_reward = an.spec.nominal.reward == kind.reward
    reference = nominal if same_reward else base
    nominal_cond = np.asarray([std(reference[s]) for s, (_, std) in zip(slots, samplers)],
                              np.float32)

    def draw(key, n):
        keys = jax.random.split(key, len(samplers))
        drawn = [d(k, n) for k, (d, _) in zip(keys, samplers)]
        values = jnp.stack([v for v, _ in drawn], axis=1)
        cond = jnp.stack([c for _, c in drawn], axis=1).astype(jnp.float32)
        psi = jnp.broadcast_to(base_j, (n,) + base_j.shape).at[:, slots_j].set(values)
        return psi, cond

    def condition(psi):
        if not _varies_only(np.asarray(base, np.float64), slots, psi):
            return None
        for (name, dist), s in zip(kind.axes, slots):
            lo, hi = _support(dist)
            if not _within(float(psi[s]), lo, hi, open_low=dist.kind == "lognormal"):
                args = ", ".join(f"{float(a):g}" for a in dist.args)
                raise ValueError(f"{name}={psi[s]:.4g} is outside the support of family '{fam.name}' "
                                 f"({name} ~ {dist.kind}({args}))")
        return np.asarray([std(psi[s]) for s, (_, std) in zip(slots, samplers)], np.float32)

    return Family(fam.name, "sample", None, None, None, len(slots), nominal_cond, tuple(slots),
                  _continuous_rewards(an, kind.reward), draw, condition)


def _support(dist: S.Distribution) -> tuple[float, float]:
    """The closed range of a `sample` axis (lognormal: open at 0)."""
    if dist.kind in ("uniform", "loguniform"):
        return float(dist.args[0]), float(dist.args[1])
    return (0.0, math.inf) if dist.kind == "lognormal" else (-math.inf, math.inf)


def _continuous_rewards(an: Analysis, reward: str) -> tuple[str, ...]:
    return tuple(r for r in an.rewards if r in (reward, an.spec.nominal.reward))


def build_family(fam: S.FamilyDef, an: Analysis, nominal: np.ndarray, seed: int) -> Family:
    kind = fam.kind
    if isinstance(kind, S.PerturbFamily):
        return _perturb(fam, an, nominal, seed)
    if isinstance(kind, S.GridFamily):
        return _grid(fam, an, nominal)
    if isinstance(kind, S.SetFamily):
        return _from_instances(fam, "set", list(kind.members), an, nominal)
    return _sample(fam, an, nominal)
