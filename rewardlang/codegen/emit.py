"""Emit lowered expressions as the body of a flat Python function over an array module `xp`.

Every inner node becomes one assignment (shared sub-trees once), so the generated function does
no tree walking when called; the same text runs under NumPy or `jax.numpy`. Values carry leading
batch dims; a scalar combined with a vector gets a trailing axis (`[..., None]`), so psi (..., p)
and stored (..., k) broadcast over any common leading dims.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable

import numpy as np

from rewardlang.codegen.lower import ELEMENTWISE, Shapes, call_parts
from rewardlang.codegen.tolerance import DEFAULT_VALUE_AT_MARGIN, sigmoid_scale, tolerance
from rewardlang.diagnostics import SpecError, error
from rewardlang.ast import Span

COMPARISONS = ("==", "!=", "<", "<=", ">", ">=")
NONNEGATIVE_POWER = "^+"  # t ^ e where the checker proved t >= 0 (perturbed `prod` exponents)
_ARITH = {"+": "+", "-": "-", "*": "*", "/": "/"}


def literal(x: float) -> str:
    if math.isnan(x):
        return "NAN"
    if math.isinf(x):
        return "INF" if x > 0 else "(-INF)"
    return repr(float(x))


class Emitter:
    """Accumulates assignment lines; `value(node)` returns the expression text of a node."""

    def __init__(self, shapes: Shapes, leaf: Callable[[tuple], str]):
        self.shapes, self.leaf = shapes, leaf
        self.lines: list[str] = []
        self._memo: dict[tuple, str] = {}

    def value(self, node: tuple) -> str:
        tag = node[0]
        if tag == "num":
            return literal(node[1])
        if tag == "str":
            return repr(node[1])
        if tag in ("sig", "psi", "stored"):
            return self.leaf(node)
        if node not in self._memo:
            code = self._code(node)
            name = f"v{len(self._memo)}"
            self.lines.append(f"{name} = {code}")
            self._memo[node] = name
        return self._memo[node]

    def expanded(self, node: tuple, shape: tuple) -> str:
        """The node's value with trailing axes added so it broadcasts against `shape`."""
        text = self.value(node)
        own = self.shapes(node)
        if own == shape or _literal(node) or not shape:
            return text
        return f"{text}[..., {', '.join(['None'] * (len(shape) - len(own)))}]"

    def _lib(self, nodes: Iterable[tuple]) -> str:
        """`sx` for an operation on single values (NumPy's scalar fast path), else `xp`."""
        return "sx" if self._joint(nodes) == () else "xp"

    def _joint(self, nodes: Iterable[tuple]) -> tuple:
        shape = ()
        for n in nodes:
            shape = max(shape, self.shapes(n), key=len)
        return shape

    def _code(self, node: tuple) -> str:
        tag = node[0]
        if tag == "neg":
            return f"-{self.value(node[2])}"
        if tag == "bin":
            return self._binary(node[1], node[2], node[3])
        if tag == "vec":
            items = ", ".join(self.value(c) for c in node[2:])
            return f"xp.stack(xp.broadcast_arrays({items}), axis=-1)"
        if tag == "index":
            return f"{self.value(node[2])}[..., {node[1]}]"
        if tag == "slice":
            lo, hi, st = ("" if b is None else str(b) for b in node[1])
            return f"{self.value(node[2])}[..., {lo}:{hi}:{st}]"
        if tag == "call":
            return self._call(node)
        raise ValueError(f"cannot emit {tag}")

    def _binary(self, op: str, left: tuple, right: tuple) -> str:
        shape = self._joint((left, right))
        a, b = self.expanded(left, shape), self.expanded(right, shape)
        if op in ("^", NONNEGATIVE_POWER):
            if right[0] == "num" and float(right[1]).is_integer() and abs(right[1]) <= 64:
                return a if right[1] == 1 else f"{a} ** {int(right[1])}"
            x = self._lib((left, right))
            if op == NONNEGATIVE_POWER:  # exp(e log t): several times faster than XLA's pow
                return f"{x}.where({b} == 0, 1.0, {x}.exp({b} * {x}.log({a})))"
            return f"{x}.power({a}, {b})"
        if op in COMPARISONS or op in _ARITH:
            return f"({a} {op} {b})"
        raise ValueError(f"unknown operator {op}")

    def _call(self, node: tuple) -> str:
        fname, args, kwargs = call_parts(node)
        if fname == "tolerance":
            return self._tolerance(args, kwargs)
        shape = self._joint(args)
        if fname == "prod" and len(args) > 1:
            return self._product(args, shape)
        vals = [self.expanded(a, shape) for a in args]
        x = self._lib(args)
        if fname in ELEMENTWISE:
            return f"{x}.{fname}({vals[0]})"
        if fname == "norm":
            own = self.shapes(args[0])
            if not own:
                return f"sx.abs({vals[0]})"
            return f"xp.sqrt(xp.sum({vals[0]} * {vals[0]}, axis={_axes(own)}))"
        if fname in ("sum", "mean", "prod", "min", "max") and len(args) == 1:
            own = self.shapes(args[0])
            return f"xp.{fname}({vals[0]}, axis={_axes(own)})" if own else vals[0]
        if fname == "sum":
            return "(" + " + ".join(vals) + ")"
        if fname == "mean":
            return f"(({' + '.join(vals)}) / {len(vals)})"
        if fname in ("min", "max"):
            out = vals[0]
            for v in vals[1:]:
                out = f"{x}.{fname}imum({out}, {v})"
            return out
        if fname == "clip":
            return f"{x}.minimum({x}.maximum({vals[0]}, {vals[1]}), {vals[2]})"
        if fname == "where":
            cond = args[0]
            c = vals[0] if cond[0] == "bin" and cond[1] in COMPARISONS else f"({vals[0]} != 0)"
            return f"{x}.where({c}, {vals[1]}, {vals[2]})"
        raise SpecError([error("E204", f"unknown function '{fname}'", Span.unknown())])

    def _product(self, args: tuple, shape: tuple) -> str:
        """prod(t_i ^ e_i, ...) with psi exponents on nonnegative t_i as exp(sum e_i log t_i):
        one exp per evaluation instead of one pow per term (t ^ 0 stays 1, also at t = 0)."""
        powers = [a for a in args if a[0] == "bin" and a[1] == NONNEGATIVE_POWER
                  and a[3][0] != "num"]
        if len(powers) < 2:
            return "(" + " * ".join(self.expanded(a, shape) for a in args) + ")"
        x = "sx" if shape == () else "xp"
        logs = []
        for _, _, base, exponent in powers:
            t, e = self.expanded(base, shape), self.expanded(exponent, shape)
            logs.append(f"{x}.where({e} == 0, 0.0, {e} * {x}.log({t}))")
        rest = [self.expanded(a, shape) for a in args if a not in powers]
        return " * ".join([f"{x}.exp({' + '.join(logs)})"] + rest)

    def _tolerance(self, args: tuple, kwargs: dict) -> str:
        names = ("x", "bounds", "margin", "sigmoid", "value_at_margin")
        bound = dict(zip(names, args)) | kwargs
        x = bound["x"]
        lo, hi = bound["bounds"][2:] if "bounds" in bound else (("num", 0.0), ("num", 0.0))
        shape = self._joint((x, lo, hi))
        margin = bound.get("margin", ("num", 0.0))
        vam = bound.get("value_at_margin", ("num", DEFAULT_VALUE_AT_MARGIN))
        sigmoid = bound["sigmoid"][1] if "sigmoid" in bound else "gaussian"
        parts = [self.expanded(n, shape) for n in (x, lo, hi, margin)]
        scale = ""
        if vam[0] == "num":
            scale = f", scale={literal(float(sigmoid_scale(np, np.float64(vam[1]), sigmoid)))}"
        return (f"tolerance({'sx' if shape == () else 'xp'}, {', '.join(parts)}, {sigmoid!r}, "
                f"{self.expanded(vam, shape)}{scale})")


def _literal(node: tuple) -> bool:
    """A number or arithmetic on numbers (`-1`): a Python float, broadcasting as it is."""
    if node[0] == "num":
        return True
    if node[0] == "neg":
        return _literal(node[2])
    return node[0] == "bin" and _literal(node[2]) and _literal(node[3])


def _axes(shape: tuple) -> str:
    return "-1" if len(shape) == 1 else repr(tuple(range(-len(shape), 0)))


def namespace(xp, sx=None) -> dict:
    """`xp` runs array operations, `sx` operations whose operands are single values (it defaults
    to `xp`; a single-transition NumPy function binds a cheaper scalar library)."""
    return {"xp": xp, "sx": sx or xp, "tolerance": tolerance, "INF": math.inf, "NAN": math.nan,
            "np": np}


def build(source: str, name: str, xp, extra: dict | None = None, sx=None) -> Callable:
    """Execute generated source and return the function `name` it defines (source attached)."""
    ns = namespace(xp, sx) | (extra or {})
    exec(compile(source, f"<rewardlang:{name}>", "exec"), ns)  # noqa: S102 - our own generated code
    fn = ns[name]
    fn.source = source
    return fn


def function(name: str, params: str, prologue: list[str], body: Emitter, epilogue: list[str]) -> str:
    lines = [f"def {name}({params}):"] + [f"    {line}" for line in prologue + body.lines + epilogue]
    return "\n".join(lines) + "\n"
