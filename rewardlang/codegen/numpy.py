"""NumPy code generation: `store(signals)` for the collector, and the NumPy reward twin.

`store` runs at collection time, once per env step or per batch of vector envs, so it is one flat
generated function: load the signals, compute each stored slot, write it into a (..., k) array.
A single transition (no batch dims) runs a second generated function over NumPy scalars, where a
0-d array per operation would cost ten times more; both compute the same IEEE values.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from rewardlang.codegen.emit import Emitter, build, function
from rewardlang.codegen.lower import Shapes
from rewardlang.codegen.nodes import children, meta, tag
from rewardlang.codegen.reward import reward_source


def _quiet(fn):
    """NumPy warns on values that `where` discards (cos(inf), 0/0); those are expected."""
    @functools.wraps(fn)
    def wrapped(*args):
        with np.errstate(all="ignore"):
            return fn(*args)
    wrapped.source = fn.source
    return wrapped


class _Scalars:
    """NumPy for single values: `where` picks a branch instead of building a 0-d array."""

    @staticmethod
    def where(cond, a, b):
        return np.float64(a if cond else b)

    def __getattr__(self, name):
        return getattr(np, name)


SCALARS = _Scalars()


def _signal_function(name: str, nodes: list[tuple], signal_shape, epilogue_for,
                     single: bool = False) -> callable:
    shapes = Shapes(signal_shape)
    loaded: dict[str, str] = {}
    prologue: list[str] = []

    def leaf(node: tuple) -> str:
        sig = meta(node)
        if sig not in loaded:
            loaded[sig] = f"s{len(loaded)}"
            load = "np.float64({})" if single and not signal_shape(sig) else \
                "np.asarray({}, dtype=np.float64)"
            prologue.append(f"{loaded[sig]} = {load.format(f'signals[{sig!r}]')}")
        return loaded[sig]

    body = Emitter(shapes, leaf)
    values = [body.value(n) for n in nodes]
    epilogue = epilogue_for(values, [shapes(n) for n in nodes], loaded)
    source = function(name, "signals", prologue, body, epilogue)
    batch = functools.partial(_batch, signal_shape)
    return _quiet(build(source, name, np, {"_batch": batch}, sx=SCALARS if single else None))


def _batch_line(loaded: dict[str, str], signal_shape) -> str:
    if not loaded:
        return "batch = _batch(signals)"
    sig, var = next(iter(loaded.items()))
    return f"batch = {var}.shape[:{var}.ndim - {len(signal_shape(sig))}]"


def _batch(signal_shape, signals) -> tuple:
    """The leading dims of the signals given, for a function that reads none of them (a reward
    of constants and params still has one value per transition)."""
    for name, value in signals.items():
        try:
            own = signal_shape(name)
        except KeyError:
            continue  # not a signal of the spec
        return np.shape(value)[:np.ndim(value) - len(own)]
    return ()


def store_function(nodes: list[tuple], signal_shape) -> callable:
    """`store(signals) -> (..., k) float32`: the stored slots, flattened, in order."""
    def epilogue(values, shapes, loaded):
        size = sum(math.prod(s) for s in shapes)
        lines = [_batch_line(loaded, signal_shape),
                 f"out = np.empty(batch + ({size},), dtype=np.float32)"]
        offset = 0
        for v, s in zip(values, shapes):
            n = math.prod(s)
            if not s:
                lines.append(f"out[..., {offset}] = {v}")
            else:
                flat = v if len(s) == 1 else f"np.reshape({v}, batch + ({n},))"
                lines.append(f"out[..., {offset}:{offset + n}] = {flat}")
            offset += n
        return lines + ["return out"]

    batched = _signal_function("store", nodes, signal_shape, epilogue)
    single = _signal_function("store", nodes, signal_shape, epilogue, single=True)
    used = _signals_of(nodes)
    if not used:
        return batched
    probe = used[0]
    ndim = len(signal_shape(probe))

    def store(signals):
        return single(signals) if np.ndim(signals[probe]) == ndim else batched(signals)

    store.source, store.single = batched.source, single
    return store


def _signals_of(nodes: list[tuple]) -> list[str]:
    """Signal names in first-use order."""
    seen: list[str] = []
    stack, visited = list(reversed(nodes)), set()
    while stack:
        node = stack.pop()
        if tag(node) == "sig" and meta(node) not in seen:
            seen.append(meta(node))
        if id(node) not in visited:
            visited.add(id(node))
            stack.extend(reversed(children(node)))
    return seen


def values_function(nodes: list[tuple], signal_shape) -> callable:
    """`evaluate(signals) -> tuple of float64 arrays`, one per node (term values, contributions)."""
    def epilogue(values, shapes, loaded):
        lines = [_batch_line(loaded, signal_shape)]
        outs = [f"np.broadcast_to({v}, batch + {s!r}).astype(np.float64)"
                for v, s in zip(values, shapes)]
        return lines + [f"return ({', '.join(outs)},)"]
    return _signal_function("evaluate", nodes, signal_shape, epilogue)


def reward_function(branches, selector, slots, signal_shape) -> callable:
    """The NumPy twin of the JAX reward, computed in float64."""
    source = reward_source(branches, selector, slots, signal_shape, "np.float64", "_finish")
    batched = _quiet(build(source, "reward", np, {"_finish": _finish}))
    single = _quiet(build(reward_source(branches, selector, slots, signal_shape, "np.float64",
                                        "_finish", single=True),
                          "reward", np, {"_finish": _finish}, sx=SCALARS))

    def reward(psi, stored):
        return single(psi, stored) if np.ndim(psi) == 1 and np.ndim(stored) == 1 \
            else batched(psi, stored)

    reward.source, reward.single = source, single
    return reward


def _finish(r, shape):
    if shape == ():
        return np.asarray(r, dtype=np.float64)
    return np.broadcast_to(r, shape).astype(np.float64)


def evaluate_constant(node: tuple) -> np.ndarray:
    """The value of a node without signals or psi (constant folding)."""
    return values_function([node], lambda s: ())({})[0]
