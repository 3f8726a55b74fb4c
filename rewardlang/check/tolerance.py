"""Static checks of `tolerance(...)` calls, mirroring what dm_control's `tolerance` would reject
at run time: bounds must be a `(lo, hi)` pair with lo <= hi, margin >= 0, a known sigmoid, and a
value_at_margin that sigmoid accepts. Options may depend on parameters; each condition is tested
at every corner of the parameters' ranges."""

from __future__ import annotations

import math

from rewardlang import ast
from rewardlang.check.builtins import SIGMOIDS
from rewardlang.check.static import NotStatic, corners, evaluate
from rewardlang.diagnostics import Diagnostic, did_you_mean, error

_ZERO_OK = {"cosine", "linear", "quadratic"}


def check_tolerance(call: ast.Call, args: dict, ranges: dict[str, tuple[float, float]]) -> list[Diagnostic]:
    out: list[Diagnostic] = []
    bounds = args["bounds"]
    if not (isinstance(bounds, ast.Tuple) and len(bounds.items) == 2):
        span = bounds.span if bounds.span.end else call.span
        out.append(error("E305", "tolerance bounds must be a pair (lo, hi)", span, "e.g. bounds=(0.6, 2.0)"))
        return out
    lo, hi = bounds.items
    points = corners(ranges, [lo, hi, args["margin"], args["value_at_margin"]])
    values = {}
    exprs = {
        "lower bound": lo,
        "upper bound": hi,
        "margin": args["margin"],
        "value_at_margin": args["value_at_margin"],
    }
    for key, expr in exprs.items():
        try:
            values[key] = [evaluate(expr, p) for p in points]
        except NotStatic as exc:
            out.append(
                error(
                    "E308",
                    f"tolerance {key} must be static",
                    exc.node.span,
                    "use numbers, constants and params; signals and terms belong in the first argument",
                )
            )
    if out:
        return out
    for p, a, b in zip(points, values["lower bound"], values["upper bound"]):
        if a > b:
            out.append(
                error(
                    "E306",
                    f"tolerance bounds are inverted: {a:g} > {b:g}{_at(p)}",
                    bounds.span,
                    "bounds are (lower, upper)",
                )
            )
            break
    if any(m < 0 or math.isnan(m) for m in values["margin"]):
        out.append(error("E307", "tolerance margin must be non-negative", args["margin"].span))
    sigmoid = args["sigmoid"]
    if not isinstance(sigmoid, ast.String):
        out.append(
            error("E307", "tolerance sigmoid must be a string", sigmoid.span, f"one of {', '.join(SIGMOIDS)}")
        )
        return out
    if sigmoid.value not in SIGMOIDS:
        hint = did_you_mean(sigmoid.value, SIGMOIDS) or f"one of {', '.join(SIGMOIDS)}"
        out.append(error("E307", f"unknown sigmoid '{sigmoid.value}'", sigmoid.span, hint))
        return out
    if any(m > 0 for m in values["margin"]):
        zero_ok = sigmoid.value in _ZERO_OK
        for p, v in zip(points, values["value_at_margin"]):
            if not ((0 <= v < 1) if zero_ok else (0 < v < 1)):
                interval = "[0, 1)" if zero_ok else "(0, 1)"
                out.append(
                    error(
                        "E307",
                        f"value_at_margin = {v:g}{_at(p)} must be in {interval} for sigmoid '{sigmoid.value}'",
                        args["value_at_margin"].span,
                    )
                )
                break
    return out


def _at(point: dict[str, float]) -> str:
    return (" with " + ", ".join(f"{k} = {v:g}" for k, v in point.items())) if point else ""
