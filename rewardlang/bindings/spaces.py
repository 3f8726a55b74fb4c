"""gymnasium spaces as signals: which values read as numbers, their shapes and guaranteed bounds.

    Box (any dtype or shape)     flat float64, C order; a shape-() Box is a scalar
    Discrete                     a scalar: start .. start + n - 1
    MultiDiscrete, MultiBinary   flat, per element
    Tuple of scalars             a vector: entry i is `obs[i]` (Blackjack's (sum, card, ace))
    other Tuple, Dict            no flat form: select an entry, `obs[0]`, `obs["position"]`
    Text, Graph, Sequence, ...   not numbers: no signal reads them

Bounds are per element: what the space declares, narrowed by an integer dtype's own range, with a
float Box's largest floats (gymnasium's way of writing "unbounded") read as infinite. The checker
takes them as facts of the env, observations included (Pendulum's cos theta in [-1, 1]); an env
that returns an observation outside its own space breaks them, which `validate` reports (every
signal is checked there against the range the checker proved for it). Actions are checked against
them at each step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces


@dataclass(frozen=True)
class Flat:
    shape: tuple[int, ...]
    low: np.ndarray  # what the space declares, per element (float64, `shape`)
    high: np.ndarray

    def read(self, value) -> np.ndarray:
        return np.asarray(value, dtype=np.float64).reshape(self.shape)


def flat(space) -> Flat | None:
    """The flat form of `space`, or None if it has none (see the module docstring)."""
    if isinstance(space, spaces.Box):
        low, high = (np.asarray(b, dtype=np.float64).ravel() for b in (space.low, space.high))
        shape = (space.low.size,) if space.shape else ()
        if np.issubdtype(space.dtype, np.integer) or space.dtype == np.bool_:  # what the dtype can hold
            info = np.iinfo(space.dtype) if space.dtype != np.bool_ else np.iinfo(np.uint8)
            low, high = np.maximum(low, info.min), np.minimum(high, 1 if space.dtype == np.bool_ else info.max)
        else:  # gymnasium writes "unbounded" as a dtype's largest float; rewards are float32 anyway
            big = np.finfo(np.float32).max
            low, high = np.where(low <= -big, -np.inf, low), np.where(high >= big, np.inf, high)
        return Flat(shape, low.reshape(shape), high.reshape(shape))
    if isinstance(space, spaces.Discrete):
        return Flat((), np.float64(space.start), np.float64(space.start + space.n - 1))
    if isinstance(space, spaces.MultiDiscrete):
        start = np.broadcast_to(space.start, space.nvec.shape).astype(np.float64).ravel()
        return Flat((space.nvec.size,), start, start + space.nvec.ravel() - 1)
    if isinstance(space, spaces.MultiBinary):
        n = int(np.prod(space.shape))
        return Flat((n,), np.zeros(n), np.ones(n))
    if isinstance(space, spaces.Tuple) and space.spaces:
        parts = [flat(s) for s in space.spaces]
        if all(p is not None and p.shape == () for p in parts):
            low, high = (np.array([getattr(p, b) for p in parts], dtype=np.float64) for b in ("low", "high"))
            return Flat((len(parts),), low, high)
    return None


def entries(space) -> list | None:
    """The keys that select an entry of a Tuple (0, 1, ...) or Dict ("name", ...); else None."""
    if isinstance(space, spaces.Tuple):
        return list(range(len(space.spaces)))
    if isinstance(space, spaces.Dict):
        return list(space.spaces)
    return None


def describe(space) -> str:
    text = repr(space)
    return text if len(text) <= 80 else text[:77] + "..."


def selector_hint(name: str, space) -> str:
    keys = entries(space)
    if not keys:
        return f"{name} is {type(space).__name__}, which holds no numbers a reward can read"
    shown = ", ".join(f"{name}[{k!r}]" if isinstance(k, str) else f"{name}[{k}]" for k in keys[:6])
    return f"select an entry: {shown}" + (", ..." if len(keys) > 6 else "")


def sample(space, rng: np.random.Generator):
    """A uniform random value of `space` drawn from `rng` (so a rollout depends on its seed only)."""
    if isinstance(space, spaces.Discrete):
        return int(rng.integers(space.start, space.start + space.n))
    if isinstance(space, spaces.Box) and space.is_bounded():
        if np.issubdtype(space.dtype, np.integer):
            return rng.integers(space.low, space.high, endpoint=True).astype(space.dtype)
        if np.issubdtype(space.dtype, np.floating):
            return rng.uniform(space.low.astype(np.float64), space.high.astype(np.float64))
    space.seed(int(rng.integers(2**31)))
    return space.sample()


def middle(space):
    """A value of `space` to probe the env with: mid-range for a bounded float Box, else a sample."""
    if isinstance(space, spaces.Box) and space.is_bounded() and np.issubdtype(space.dtype, np.floating):
        return ((space.low.astype(np.float64) + space.high) / 2).astype(space.dtype)
    return sample(space, np.random.default_rng(0))
