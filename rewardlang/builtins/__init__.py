"""The built-in functions and constants of the language: one registry entry per built-in.

An entry holds everything every stage needs to know about a built-in: its signature, its shape
rule, its interval rule (with the domain its argument must lie in), its value on Python floats
(for static expressions) and its lowering to the text the code generator emits over an array
module (`xp`, or `sx` where every operand is a single value). The checker, the code generator and
`docs/language.md` read this registry; adding a built-in is one entry here plus its tests.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from rewardlang.builtins import interval as iv
from rewardlang.codegen.nodes import children, meta, tag
from rewardlang.codegen.tolerance import (DEFAULT_SIGMOID, DEFAULT_VALUE_AT_MARGIN, SIGMOIDS,
                                          sigmoid_scale)

CONSTANTS: dict[str, float] = {"inf": math.inf, "pi": math.pi}


@dataclass(frozen=True)
class Domain:
    """Where a built-in's first argument must lie: `ok(interval)` or the error `code`."""

    code: str
    ok: Callable[[iv.Interval], bool]
    message: str  # formatted with the argument's interval
    hint: str


@dataclass(frozen=True)
class Builtin:
    """One built-in. Rules receive the arguments in parameter order (defaults filled in), or in
    call order for a `variadic` built-in, which takes one or more positional arguments.

    shape(shapes, broadcast) -> shape: `shapes` of the `shaped_by` parameters (all by default);
    `broadcast` combines shapes elementwise (and reports what does not broadcast).
    interval(intervals, sizes) -> interval: `sizes` are the arguments' element counts (None if
    unknown); a string or tuple argument has interval None.
    static(*floats) -> float: the value on NumPy float64 scalars, None where not meaningful.
    emit(site) -> str: the expression text (see `codegen.emit.Site`).
    slope(intervals, slopes) -> interval: encloses the derivative with respect to one parameter,
    given the arguments' intervals and their derivatives' enclosures; None where the built-in is
    not continuous (the checker then cannot use monotonicity through it).
    """

    name: str
    params: tuple[str, ...]
    doc: str
    shape: Callable
    interval: Callable
    emit: Callable
    static: Callable | None = None
    required: int | None = None  # None: every parameter
    defaults: Mapping[str, object] = field(default_factory=dict)
    variadic: bool = False
    domain: Domain | None = None
    shaped_by: tuple[str, ...] | None = None
    ordered: tuple[str, str] | None = None  # static arguments that must satisfy lo <= hi
    chooses: bool = False  # the first argument picks between the next two (`where`)
    slope: Callable | None = None

    @property
    def arity(self) -> int:
        return len(self.params) if self.required is None else self.required

    @property
    def signature(self) -> str:
        if self.variadic:
            return f"{self.name}(x, ...)"
        parts = [p if p not in self.defaults else f"{p}={_text(self.defaults[p])}" for p in self.params]
        return f"{self.name}({', '.join(parts)})"


def _text(value) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "(" + ", ".join(_text(v) for v in value) + ")"
    return f"{value:g}"


# --- rules shared by several built-ins ------------------------------------------------------


def _same(shapes, broadcast):
    return shapes[0]


def _scalar(shapes, broadcast):
    return ()


def _broadcast(shapes, broadcast):
    return broadcast(shapes)


def _reduce_or_combine(shapes, broadcast):
    return () if len(shapes) == 1 else broadcast(shapes)


def _elementwise(name: str, interval: Callable, static: Callable, doc: str,
                 derivative: Callable, fn: str | None = None, **kw) -> Builtin:
    """`derivative(a)` encloses f'(x) for x in a (chain rule: times the argument's slope); `fn` is
    the array libraries' name of the function where it is not `name` (`arctan` for `atan`)."""
    return Builtin(name, ("x",), doc, _same, lambda ivs, sizes: interval(ivs[0]),
                   lambda c: f"{c.lib}.{fn or name}({c.val(0)})", static,
                   slope=lambda ivs, ds: iv.mul(derivative(ivs[0]), ds[0]), **kw)


def _within_one(a: iv.Interval) -> iv.Interval:
    return (max(a[0], -1.0), min(a[1], 1.0))


def _acos_interval(a: iv.Interval) -> iv.Interval:
    lo, hi = _within_one(a)
    return (math.acos(hi), math.acos(lo)) if lo <= hi else (0.0, math.pi)


def _asin_slope(a: iv.Interval) -> iv.Interval:
    """Encloses 1 / sqrt(1 - x^2) for x in a: smallest nearest 0, unbounded at +-1."""
    near, far = iv.magnitude(_within_one(a))
    return (1.0 / math.sqrt(1.0 - near * near) if near < 1 else math.inf,
            1.0 / math.sqrt(1.0 - far * far) if far < 1 else math.inf)


def _atan_slope(a: iv.Interval) -> iv.Interval:
    """Encloses 1 / (1 + x^2) for x in a."""
    near, far = iv.magnitude(a)
    return (1.0 / (1.0 + far * far) if math.isfinite(far) else 0.0, 1.0 / (1.0 + near * near))


def _atan2_interval(ivs, sizes) -> iv.Interval:
    """atan2(y, x): atan(y / x) where x > 0; the upper or lower half-turn where y keeps its sign
    (y >= 0 can be +0, whose angle at x < 0 is pi); else (-pi, pi]."""
    y, x = ivs
    if x[0] > 0:
        return iv.monotone(math.atan, iv.div(y, x))
    if y[0] >= 0:
        return (0.0, math.pi)
    if y[1] < 0:
        return (-math.pi, 0.0)
    return (-math.pi, math.pi)


def _mod_interval(ivs, sizes) -> iv.Interval:
    """x mod m, floored (the sign of m): in [0, m) for m > 0, x itself where x already is."""
    x, m = ivs
    if m[0] > 0:
        return x if x[0] >= 0 and x[1] < m[0] else (0.0, m[1])
    if m[1] < 0:
        return x if x[1] <= 0 and x[0] > m[1] else (m[0], 0.0)
    return iv.UNBOUNDED


def _sign(a: iv.Interval) -> iv.Interval:
    """Encloses d|x|/dx for x in a (|x| is continuous, so a kink at 0 is harmless)."""
    return (1.0, 1.0) if a[0] >= 0 else (-1.0, -1.0) if a[1] <= 0 else (-1.0, 1.0)


def _hull_slope(ivs, ds):
    """min, max, clip: continuous and piecewise one of their arguments."""
    return iv.hull(*ds)


def _product_slope(ivs, ds):
    terms = [iv.product([d] + [a for j, a in enumerate(ivs) if j != i]) for i, d in enumerate(ds)]
    return iv.sum_of(terms)


def _reduction(name: str):
    """Along every per-transition axis of one argument; a single value is returned as is."""
    def emit(c):
        own = c.shapes[0]
        return f"xp.{name}({c.val(0)}, axis={_axes(own)})" if own else c.val(0)
    return emit


def _axes(shape: tuple) -> str:
    return "-1" if len(shape) == 1 else repr(tuple(range(-len(shape), 0)))


def _variadic(name: str, several: Callable[[list], iv.Interval], one: Callable, join: Callable,
              static: Callable, doc: str, slope: Callable,
              combine: Callable | None = None) -> Builtin:
    def interval(ivs, sizes):
        return one(ivs[0], sizes[0]) if len(ivs) == 1 else several(ivs)

    def emit(c):
        if len(c.nodes) == 1:
            return _reduction(name)(c)
        return combine(c) if combine else c.fold(c.vals, join(c))

    return Builtin(name, ("x",), doc, _reduce_or_combine, interval, emit,
                   lambda *xs: functools.reduce(static, xs), variadic=True,
                   slope=lambda ivs, ds: ds[0] if len(ds) == 1 else slope(ivs, ds))


def _infix(op: str):
    return lambda c: lambda vals: "(" + f" {op} ".join(vals) + ")"


def _pairwise(fn: str):
    def join(c):
        return lambda vals: functools.reduce(lambda a, b: f"{c.lib}.{fn}({a}, {b})", vals)
    return join


def _min_max(pick):
    return lambda ivs: (pick(i[0] for i in ivs), pick(i[1] for i in ivs))


# --- the built-ins ---------------------------------------------------------------------------


def _tolerance_emit(c) -> str:
    x, bounds, margin, sigmoid, vam = c.nodes
    lo, hi = children(bounds)
    shape = c.joint((x, lo, hi))
    parts = [c.expand(n, shape) for n in (x, lo, hi, margin)]
    scale = ""
    if tag(vam) == "num":
        scale = f", scale={c.literal(float(sigmoid_scale(np, np.float64(meta(vam)), meta(sigmoid))))}"
    lib = "sx" if shape == () else "xp"
    return f"tolerance({lib}, {', '.join(parts)}, {meta(sigmoid)!r}, {c.expand(vam, shape)}{scale})"


def _norm_interval(ivs, sizes):
    a, n = ivs[0], sizes[0]
    top = iv.times(max(abs(a[0]), abs(a[1])), math.sqrt(n) if n is not None else math.inf)
    low = 0.0 if iv.contains_zero(a) else iv.times(min(abs(a[0]), abs(a[1])), math.sqrt(n or 1))
    return (low, top)


def _norm_emit(c) -> str:
    own, v = c.shapes[0], c.val(0)
    return f"xp.sqrt(xp.sum({v} * {v}, axis={_axes(own)}))" if own else f"sx.abs({v})"


def _clip_interval(ivs, sizes):
    x, lo, hi = ivs
    m = (max(x[0], lo[0]), max(x[1], lo[1]))
    return (min(m[0], hi[0]), min(m[1], hi[1]))


def _where_emit(c) -> str:
    return f"{c.lib}.where({c.condition(0)}, {c.val(1)}, {c.val(2)})"


def _log(v: float) -> float:
    return math.log(v) if v > 0 else -math.inf


_ENTRIES = (
    Builtin(
        "tolerance", ("x", "bounds", "margin", "sigmoid", "value_at_margin"),
        "exactly `dm_control.utils.rewards.tolerance`: 1 inside the bounds, decaying by the sigmoid "
        f"outside to value_at_margin at distance margin; sigmoids {', '.join(f'`{s}`' for s in SIGMOIDS)}",
        _same, lambda ivs, sizes: iv.UNIT, _tolerance_emit, required=1,
        defaults={"bounds": (0.0, 0.0), "margin": 0.0, "sigmoid": DEFAULT_SIGMOID,
                  "value_at_margin": DEFAULT_VALUE_AT_MARGIN},
        shaped_by=("x",)),
    _elementwise("abs", iv.magnitude, np.abs, "absolute value, elementwise", _sign),
    _elementwise("sqrt", lambda a: iv.monotone(math.sqrt, (max(a[0], 0.0), max(a[1], 0.0))),
                 np.sqrt, "square root, elementwise; its argument must be >= 0",
                 lambda a: iv.div((0.5, 0.5), iv.monotone(math.sqrt, (max(a[0], 0.0), max(a[1], 0.0)))),
                 domain=Domain("E501", lambda a: a[0] >= 0,
                               "sqrt of a value that can be negative (argument in {})",
                               "take abs(...) or clip(..., 0, inf) first")),
    _elementwise("exp", lambda a: iv.monotone(math.exp, a), np.exp, "exponential, elementwise",
                 lambda a: iv.monotone(math.exp, a)),
    _elementwise("log", lambda a: iv.monotone(_log, a), np.log,
                 "natural logarithm, elementwise; its argument must be > 0",
                 lambda a: iv.div((1.0, 1.0), a),
                 domain=Domain("E502", lambda a: a[0] > 0,
                               "log of a value that can be zero or negative (argument in {})",
                               "add a positive offset or clip it, e.g. log(clip(x, 1e-6, inf))")),
    _elementwise("cos", lambda a: (-1.0, 1.0), np.cos, "cosine (radians), elementwise",
                 lambda a: (-1.0, 1.0)),
    _elementwise("sin", lambda a: (-1.0, 1.0), np.sin, "sine (radians), elementwise",
                 lambda a: (-1.0, 1.0)),
    _elementwise("tanh", lambda a: iv.monotone(math.tanh, a), np.tanh,
                 "hyperbolic tangent, elementwise", lambda a: (0.0, 1.0)),
    _elementwise("atan", lambda a: iv.monotone(math.atan, a), np.arctan,
                 "arctangent (radians, in [-pi/2, pi/2]), elementwise", _atan_slope, fn="arctan"),
    _elementwise("asin", lambda a: iv.monotone(math.asin, _within_one(a)), np.arcsin,
                 "arcsine (radians, in [-pi/2, pi/2]), elementwise; its argument must be in [-1, 1]",
                 _asin_slope, fn="arcsin",
                 domain=Domain("E506", lambda a: -1.0 <= a[0] and a[1] <= 1.0,
                               "asin of a value that can lie outside [-1, 1] (argument in {})",
                               "clip(x, -1, 1) first")),
    _elementwise("acos", _acos_interval, np.arccos,
                 "arccosine (radians, in [0, pi]), elementwise; its argument must be in [-1, 1]",
                 lambda a: iv.neg(_asin_slope(a)), fn="arccos",
                 domain=Domain("E506", lambda a: -1.0 <= a[0] and a[1] <= 1.0,
                               "acos of a value that can lie outside [-1, 1] (argument in {})",
                               "clip(x, -1, 1) first")),
    Builtin("atan2", ("y", "x"), "the angle of the point (x, y) (radians, in (-pi, pi]), as NumPy's "
            "arctan2: atan2(sin t, cos t) recovers t up to whole turns", _broadcast, _atan2_interval,
            lambda c: f"{c.lib}.arctan2({c.vals[0]}, {c.vals[1]})", np.arctan2),
    Builtin("mod", ("x", "m"), "x modulo m, floored (the result has the sign of m, as NumPy's mod): "
            "mod(t + pi, 2 * pi) - pi wraps an angle into [-pi, pi)", _broadcast, _mod_interval,
            lambda c: f"{c.lib}.mod({c.vals[0]}, {c.vals[1]})", np.mod),
    Builtin("mean", ("x",), "the mean of a vector's elements (a single value is its own mean)",
            _scalar, lambda ivs, sizes: ivs[0], _reduction("mean"), lambda x: x,
            slope=lambda ivs, ds: ds[0]),
    Builtin("norm", ("x",), "the Euclidean norm of a vector (`abs` of a single value)",
            _scalar, _norm_interval, _norm_emit, np.abs,
            slope=lambda ivs, ds: iv.mul(_sign(ivs[0]), ds[0])),
    Builtin("clip", ("x", "lo", "hi"), "x limited to [lo, hi], elementwise; lo <= hi",
            _broadcast, _clip_interval,
            lambda c: f"{c.lib}.minimum({c.lib}.maximum({c.vals[0]}, {c.vals[1]}), {c.vals[2]})",
            lambda x, lo, hi: np.minimum(np.maximum(x, lo), hi), ordered=("lo", "hi"),
            slope=_hull_slope),
    Builtin("where", ("cond", "a", "b"), "a where cond is true (nonzero), else b, elementwise",
            _broadcast, lambda ivs, sizes: iv.hull(ivs[1], ivs[2]), _where_emit,
            lambda cond, a, b: a if cond != 0 else b, chooses=True),
    _variadic("sum", iv.sum_of, iv.scale_sum, _infix("+"), lambda a, b: a + b,
              "one argument: the sum of its elements; several: their sum",
              lambda ivs, ds: iv.sum_of(ds)),
    _variadic("prod", iv.product, iv.product_of, _infix("*"), lambda a, b: a * b,
              "one argument: the product of its elements; several: their product",
              _product_slope, combine=lambda c: c.product()),
    _variadic("min", _min_max(min), lambda a, n: a, _pairwise("minimum"), np.minimum,
              "one argument: its smallest element; several: the elementwise minimum", _hull_slope),
    _variadic("max", _min_max(max), lambda a, n: a, _pairwise("maximum"), np.maximum,
              "one argument: its largest element; several: the elementwise maximum", _hull_slope),
)

BUILTINS: dict[str, Builtin] = {b.name: b for b in _ENTRIES}
RESERVED = frozenset(BUILTINS) | frozenset(CONSTANTS)

__all__ = ["BUILTINS", "CONSTANTS", "RESERVED", "SIGMOIDS", "Builtin", "Domain"]
