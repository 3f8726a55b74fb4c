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

from rewardlang.codegen.lower import Shapes, bound
from rewardlang.codegen.nodes import children, left, meta, operand, right, tag
from rewardlang.codegen.tolerance import tolerance

COMPARISONS = ("==", "!=", "<", "<=", ">", ">=")
NONNEGATIVE_POWER = "^+"  # t ^ e where the checker proved t >= 0 (perturbed `prod` exponents)
_ARITH = {"+": "+", "-": "-", "*": "*", "/": "/"}
CHUNK = 32  # operands per generated line: wide calls become a few short lines, never one long one


def literal(x: float) -> str:
    if math.isnan(x):
        return "NAN"
    if math.isinf(x):
        return "INF" if x > 0 else "(-INF)"
    return repr(float(x))


class Emitter:
    """Accumulates assignment lines; `value(node)` returns the expression text of a node.

    A comparison's value is a boolean array; a product of booleans stays one (`*` is `and`);
    every other use reads it as a float (1.0 or 0.0), so `-(x > 0)` or a sum of comparisons
    computes numbers under NumPy and JAX alike. A left-nested chain (`a + b + c ...`) is emitted
    from its innermost link outwards, so recursion follows the tree's real nesting, not its length.
    """

    def __init__(self, shapes: Shapes, leaf: Callable[[tuple], str]):
        self.shapes, self.leaf = shapes, leaf
        self.lines: list[str] = []
        self._memo: dict[tuple, str] = {}
        self._fresh = 0
        self._boolean: dict[tuple, bool] = {}

    def value(self, node: tuple) -> str:
        kind = tag(node)
        if kind == "num":
            return literal(meta(node))
        if kind == "str":
            return repr(meta(node))
        if kind in ("sig", "psi", "stored"):
            return self.leaf(node)
        if node not in self._memo:
            for link in reversed(self._spine(node)):
                if link not in self._memo:
                    self._memo[link] = self.let(self._code(link))
        return self._memo[node]

    def _spine(self, node: tuple) -> list[tuple]:
        """The node and its chain of not yet emitted left operands (`bin` and `neg` links)."""
        spine = [node]
        while True:
            last = spine[-1]
            nxt = children(last)[0] if tag(last) in ("bin", "neg") else None
            if nxt is None or tag(nxt) not in ("bin", "neg") or nxt in self._memo:
                return spine
            spine.append(nxt)

    def let(self, code: str) -> str:
        """A fresh variable assigned `code`."""
        name = f"v{self._fresh}"
        self._fresh += 1
        self.lines.append(f"{name} = {code}")
        return name

    def expanded(self, node: tuple, shape: tuple) -> str:
        """The node's value with trailing axes added so it broadcasts against `shape`."""
        text = self._raw(node, shape)
        return f"(1.0 * {text})" if self.boolean(node) else text

    def _raw(self, node: tuple, shape: tuple) -> str:
        text = self.value(node)
        own = self.shapes(node)
        if own == shape or not shape or _literal(node):
            return text
        return f"{text}[..., {', '.join(['None'] * (len(shape) - len(own)))}]"

    def boolean(self, node: tuple) -> bool:
        """A comparison, or a product of booleans."""
        if tag(node) != "bin":
            return False
        if node not in self._boolean:
            self._boolean[node] = meta(node) in COMPARISONS or (
                meta(node) == "*" and self.boolean(left(node)) and self.boolean(right(node)))
        return self._boolean[node]

    def condition(self, node: tuple, shape: tuple) -> str:
        """A node as a boolean: a comparison itself, any other value compared with zero."""
        if tag(node) == "bin" and meta(node) in COMPARISONS:
            return f"({self.expanded(left(node), shape)} {meta(node)} {self.expanded(right(node), shape)})"
        if self.boolean(node):
            return self._raw(node, shape)
        return f"({self.expanded(node, shape)} != 0)"

    def _lib(self, nodes: Iterable[tuple]) -> str:
        """`sx` for an operation on single values (NumPy's scalar fast path), else `xp`."""
        return "sx" if self._joint(nodes) == () else "xp"

    def _joint(self, nodes: Iterable[tuple]) -> tuple:
        shape = ()
        for n in nodes:
            shape = max(shape, self.shapes(n), key=len)
        return shape

    def _code(self, node: tuple) -> str:
        kind = tag(node)
        if kind == "neg":
            return f"-{self.expanded(operand(node), self.shapes(operand(node)))}"
        if kind == "bin":
            return self._binary(meta(node), left(node), right(node))
        if kind == "vec":
            items = [self.expanded(c, ()) for c in children(node)]
            parts = [f"xp.stack(xp.broadcast_arrays({', '.join(items[i:i + CHUNK])}), axis=-1)"
                     for i in range(0, len(items), CHUNK)]
            return parts[0] if len(parts) == 1 else \
                f"xp.concatenate([{', '.join(self.let(p) for p in parts)}], axis=-1)"
        if kind == "index":
            return f"{self.value(operand(node))}[..., {meta(node)}]"
        if kind == "slice":
            lo, hi, st = ("" if b is None else str(b) for b in meta(node))
            return f"{self.value(operand(node))}[..., {lo}:{hi}:{st}]"
        if kind == "call":
            builtin, nodes = bound(node)
            return builtin.emit(Site(self, nodes))
        raise ValueError(f"cannot emit {kind}")

    def _binary(self, op: str, a_node: tuple, b_node: tuple) -> str:
        shape = self._joint((a_node, b_node))
        if op in COMPARISONS:
            return self.condition(("bin", op, a_node, b_node), shape)
        if op == "*" and self.boolean(a_node) and self.boolean(b_node):
            return f"({self._raw(a_node, shape)} * {self._raw(b_node, shape)})"
        a, b = self.expanded(a_node, shape), self.expanded(b_node, shape)
        if op in ("^", NONNEGATIVE_POWER):
            if tag(b_node) == "num" and float(meta(b_node)).is_integer() and abs(meta(b_node)) <= 64:
                return a if meta(b_node) == 1 else f"{a} ** {int(meta(b_node))}"
            x = self._lib((a_node, b_node))
            if op == NONNEGATIVE_POWER:  # exp(e log t): several times faster than XLA's pow
                return f"{x}.where({b} == 0, 1.0, {x}.exp({b} * {x}.log({a})))"
            return f"{x}.power({a}, {b})"
        if op in _ARITH:
            return f"({a} {op} {b})"
        raise ValueError(f"unknown operator {op}")

    def fold(self, vals: list[str], join: Callable[[list[str]], str]) -> str:
        """`join` of many operands, CHUNK at a time, each chunk on its own line."""
        while len(vals) > CHUNK:
            vals = [self.let(join(vals[i:i + CHUNK])) for i in range(0, len(vals), CHUNK)]
        return join(vals)

    def product(self, args: list[tuple], shape: tuple) -> str:
        """prod(t_i ^ e_i, ...) with psi exponents on nonnegative t_i as exp(sum e_i log t_i):
        one exp per evaluation instead of one pow per term (t ^ 0 stays 1, also at t = 0)."""
        times = lambda vals: "(" + " * ".join(vals) + ")"  # noqa: E731
        powers = [a for a in args if tag(a) == "bin" and meta(a) == NONNEGATIVE_POWER
                  and tag(right(a)) != "num"]
        if len(powers) < 2:
            return self.fold([self.expanded(a, shape) for a in args], times)
        x = "sx" if shape == () else "xp"
        logs = []
        for base, exponent in ((left(p), right(p)) for p in powers):
            t, e = self.expanded(base, shape), self.expanded(exponent, shape)
            logs.append(f"{x}.where({e} == 0, 0.0, {e} * {x}.log({t}))")
        total = self.fold(logs, lambda vals: " + ".join(vals) if len(vals) == len(logs)
                          else "(" + " + ".join(vals) + ")")
        rest = [self.expanded(a, shape) for a in args if a not in powers]
        return self.fold([f"{x}.exp({total})"] + rest, lambda vals: " * ".join(vals))


class Site:
    """A call being emitted, as a built-in's `emit` rule sees it: its argument nodes in parameter
    order (defaults filled in), their joint shape, and the emitter's helpers."""

    literal = staticmethod(literal)

    def __init__(self, emitter: Emitter, nodes: list[tuple]):
        self.emitter, self.nodes = emitter, nodes
        self.shape = emitter._joint(nodes)
        self.lib = "sx" if self.shape == () else "xp"
        self._vals: dict[int, str] = {}

    @property
    def vals(self) -> list[str]:
        """Every argument's text, broadcast to the joint shape."""
        return [self.val(i) for i in range(len(self.nodes))]

    def val(self, i: int) -> str:
        """Argument i's text, broadcast to the joint shape (emitted only when asked for)."""
        if i not in self._vals:
            self._vals[i] = self.expand(self.nodes[i])
        return self._vals[i]

    @property
    def shapes(self) -> list[tuple]:
        return [self.emitter.shapes(n) for n in self.nodes]

    def expand(self, node: tuple, shape: tuple | None = None) -> str:
        return self.emitter.expanded(node, self.shape if shape is None else shape)

    def joint(self, nodes) -> tuple:
        return self.emitter._joint(nodes)

    def condition(self, i: int) -> str:
        return self.emitter.condition(self.nodes[i], self.shape)

    def fold(self, vals: list[str], join: Callable[[list[str]], str]) -> str:
        return self.emitter.fold(vals, join)

    def product(self) -> str:
        return self.emitter.product(self.nodes, self.shape)


def _literal(node: tuple) -> bool:
    """A number or arithmetic on numbers (`-1`): a Python float, broadcasting as it is."""
    stack = [node]
    while stack:
        n = stack.pop()
        if tag(n) in ("neg", "bin"):
            stack.extend(children(n))
        elif tag(n) != "num":
            return False
    return True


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
