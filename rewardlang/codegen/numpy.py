"""NumPy code generation: `store(signals)` for the collector, and the NumPy reward twin.

`store` runs at collection time, once per env step or per batch of vector envs, so it is one flat
generated function: load the signals, compute each stored slot, write it into a (..., k) array.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from rewardlang.codegen.emit import Emitter, build, function
from rewardlang.codegen.lower import Shapes
from rewardlang.codegen.reward import reward_source


def _quiet(fn):
    """NumPy warns on values that `where` discards (cos(inf), 0/0); those are expected."""
    @functools.wraps(fn)
    def wrapped(*args):
        with np.errstate(all="ignore"):
            return fn(*args)
    wrapped.source = fn.source
    return wrapped


def _signal_function(name: str, nodes: list[tuple], signal_shape, epilogue_for) -> callable:
    shapes = Shapes(signal_shape)
    loaded: dict[str, str] = {}
    prologue: list[str] = []

    def leaf(node: tuple) -> str:
        sig = node[1]
        if sig not in loaded:
            loaded[sig] = f"s{len(loaded)}"
            prologue.append(f"{loaded[sig]} = np.asarray(signals[{sig!r}], dtype=np.float64)")
        return loaded[sig]

    body = Emitter(shapes, leaf)
    values = [body.value(n) for n in nodes]
    epilogue = epilogue_for(values, [shapes(n) for n in nodes], loaded)
    source = function(name, "signals", prologue, body, epilogue)
    return _quiet(build(source, name, np))


def _batch_line(loaded: dict[str, str], signal_shape) -> str:
    if not loaded:
        return "batch = ()"
    sig, var = next(iter(loaded.items()))
    return f"batch = {var}.shape[:{var}.ndim - {len(signal_shape(sig))}]"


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
    return _signal_function("store", nodes, signal_shape, epilogue)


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
    return _quiet(build(source, "reward", np, {"_finish": _finish}))


def _finish(r, shape):
    return np.broadcast_to(r, shape).astype(np.float64)


def evaluate_constant(node: tuple) -> np.ndarray:
    """The value of a node without signals or psi (constant folding)."""
    return values_function([node], lambda s: ())({})[0]
