"""The built-in functions and constants of the language, and how a call's arguments bind to them.

One table drives arity and keyword checking for every stage, so a call that passes the name check
can be read by later stages through `bind` without re-validating it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rewardlang import ast
from rewardlang.diagnostics import Diagnostic, did_you_mean, error

CONSTANTS = {"inf": math.inf, "pi": math.pi}

SIGMOIDS = (
    "gaussian",
    "hyperbolic",
    "long_tail",
    "reciprocal",
    "cosine",
    "linear",
    "quadratic",
    "tanh_squared",
)
"""dm_control.utils.rewards sigmoids; the last three accept value_at_margin = 0."""


@dataclass(frozen=True)
class Builtin:
    """A signature: named parameters in order, how many are required, and defaults for the rest.

    `variadic` functions (sum, prod, min, max) take one or more positional arguments: one argument
    is a reduction over its elements, several are combined elementwise.
    """

    params: tuple[str, ...]
    required: int
    defaults: dict = field(default_factory=dict)
    variadic: bool = False


_UNARY = Builtin(("x",), 1)
_VARIADIC = Builtin(("x",), 1, variadic=True)

BUILTINS: dict[str, Builtin] = {
    "tolerance": Builtin(
        ("x", "bounds", "margin", "sigmoid", "value_at_margin"),
        1,
        {
            "bounds": ast.Tuple((ast.Number(0.0), ast.Number(0.0))),
            "margin": ast.Number(0.0),
            "sigmoid": ast.String("gaussian"),
            "value_at_margin": ast.Number(0.1),
        },
    ),
    "abs": _UNARY,
    "sqrt": _UNARY,
    "exp": _UNARY,
    "log": _UNARY,
    "cos": _UNARY,
    "sin": _UNARY,
    "tanh": _UNARY,
    "mean": _UNARY,
    "norm": _UNARY,
    "clip": Builtin(("x", "lo", "hi"), 3),
    "where": Builtin(("cond", "a", "b"), 3),
    "sum": _VARIADIC,
    "prod": _VARIADIC,
    "min": _VARIADIC,
    "max": _VARIADIC,
}

RESERVED = frozenset(BUILTINS) | frozenset(CONSTANTS)


def check_call(call: ast.Call, fname: str) -> list[Diagnostic]:
    """Arity and keyword errors of a call to the built-in `fname`."""
    sig = BUILTINS[fname]
    out = []
    n = len(call.args)
    if sig.variadic:
        if call.kwargs:
            kw = call.kwargs[0]
            out.append(error("E304", f"{fname}() takes no keyword arguments", kw.span))
        if n == 0:
            out.append(error("E303", f"{fname}() needs at least one argument", call.span))
        return out
    if n > len(sig.params):
        out.append(
            error(
                "E303",
                f"{fname}() takes at most {len(sig.params)} argument(s), got {n}",
                call.args[len(sig.params)].span,
                f"signature: {_signature(fname)}",
            )
        )
    bound = set(sig.params[:n])
    for kw in call.kwargs:
        if kw.name not in sig.params:
            hint = did_you_mean(kw.name, sig.params) or f"signature: {_signature(fname)}"
            out.append(error("E304", f"{fname}() has no argument '{kw.name}'", kw.span, hint))
        elif kw.name in bound:
            out.append(error("E304", f"{fname}() got argument '{kw.name}' twice", kw.span))
        bound.add(kw.name)
    missing = [p for p in sig.params[: sig.required] if p not in bound]
    if missing:
        out.append(
            error(
                "E303",
                f"{fname}() is missing argument '{missing[0]}'",
                call.span,
                f"signature: {_signature(fname)}",
            )
        )
    return out


def bind(call: ast.Call, fname: str) -> dict[str, ast.Expr]:
    """Arguments by parameter name, defaults filled in (for a call `check_call` accepted)."""
    sig = BUILTINS[fname]
    bound = dict(sig.defaults)
    bound.update(zip(sig.params, call.args))
    bound.update((kw.name, kw.value) for kw in call.kwargs)
    return bound


def _signature(fname: str) -> str:
    sig = BUILTINS[fname]
    if sig.variadic:
        return f"{fname}(x, ...)"
    parts = [p if i < sig.required else f"{p}=..." for i, p in enumerate(sig.params)]
    return f"{fname}({', '.join(parts)})"
