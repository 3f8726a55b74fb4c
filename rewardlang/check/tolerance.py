"""Static checks of `tolerance(...)` calls, mirroring what dm_control's `tolerance` would reject
at run time, and what would make it leave [0, 1] or return nan: bounds must be a `(lo, hi)` pair
of numbers with lo <= hi, lo < inf and hi > -inf; margin a finite number >= 0; a known sigmoid; a
value_at_margin that sigmoid accepts; each within float32, in which the reward computes. Options
may depend on parameters; each condition must hold for every parameter value in the ranges (see
`boxes.counterexample`), not only at the corners.
"""

from __future__ import annotations

import math

from rewardlang import ast
from rewardlang.builtins import SIGMOIDS
from rewardlang.check.intervals import at, counterexample, float32_overflow
from rewardlang.check.static import NotStatic, evaluate, first_nonfinite, nonfinite_error
from rewardlang.codegen.tolerance import ZERO_AT_MARGIN
from rewardlang.diagnostics import Diagnostic, did_you_mean, error


def check_tolerance(call: ast.Call, args: dict, ranges: dict[str, tuple[float, float]]) -> list[Diagnostic]:
    out: list[Diagnostic] = []
    bounds = args["bounds"]
    if not (isinstance(bounds, ast.Tuple) and len(bounds.items) == 2):
        span = bounds.span if bounds.span.end else call.span
        out.append(error("E305", "tolerance bounds must be a pair (lo, hi)", span, "e.g. bounds=(0.6, 2.0)"))
        return out
    lo, hi = bounds.items
    margin, vam = args["margin"], args["value_at_margin"]
    exprs = {"lower bound": lo, "upper bound": hi, "margin": margin, "value_at_margin": vam}
    for key, expr in exprs.items():
        try:
            if isinstance(expr, (ast.String, ast.Tuple, ast.Vector)):
                raise NotStatic(expr)
            evaluate(expr, {n: r[0] for n, r in ranges.items()})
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
    out += [d for d in (float32_overflow(e, ranges) for e in exprs.values()) if d is not None]
    if out:
        return out
    gap = ast.BinOp("-", lo, hi, bounds.span)
    found = counterexample([lo, hi], ranges, lambda a, b: a <= b and a < math.inf and b > -math.inf,
                           lambda I: (I(lo)[1] <= I(hi)[0] or I(gap)[1] <= 0)
                           and I(lo)[1] < math.inf and I(hi)[0] > -math.inf)
    if found is not None:
        out.append(_undefined(bounds, found, [lo, hi]) or _inverted(bounds, found, lo, hi))
    found = counterexample([margin], ranges, lambda m: 0 <= m < math.inf,
                           lambda I: 0 <= I(margin)[0] and I(margin)[1] < math.inf)
    if found is not None:
        out.append(_undefined(margin, found, [margin]) or error(
            "E307", f"tolerance margin must be a finite number >= 0{at(found, [margin])}", margin.span))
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
    if _always_zero(margin):
        return out  # a zero margin never reads value_at_margin
    zero_ok = sigmoid.value in ZERO_AT_MARGIN
    low_ok = (lambda v: 0 <= v) if zero_ok else (lambda v: 0 < v)
    found = counterexample([vam], ranges, lambda v: low_ok(v) and v < 1,
                           lambda I: low_ok(I(vam)[0]) and I(vam)[1] < 1)
    if found is not None:
        value = "" if not isinstance(found, dict) else f" = {evaluate(vam, found):g}"
        out.append(_undefined(vam, found, [vam]) or error(
            "E307",
            f"value_at_margin{value}{at(found, [vam])} must be in {'[0, 1)' if zero_ok else '(0, 1)'} "
            f"for sigmoid '{sigmoid.value}'",
            vam.span,
        ))
    return out


def _undefined(where, found, exprs) -> Diagnostic | None:
    """E504 at the sub-expression that makes an option nan or overflow, at the failing point."""
    if not isinstance(found, dict):
        return None
    for e in exprs:
        bad = first_nonfinite(e, found)
        if bad is not None:
            code, message, hint = nonfinite_error(*bad, what="this tolerance option")
            return error(code, message + at(found), bad[0].span, hint)
    return None


def _inverted(bounds, found, lo, hi) -> Diagnostic:
    if isinstance(found, dict):
        a, b = evaluate(lo, found), evaluate(hi, found)
        if math.isnan(a) or math.isnan(b):
            problem = f"({a:g}, {b:g})"
        elif a > b:
            problem = f"inverted: {a:g} > {b:g}"
        else:
            problem = f"({a:g}, {b:g}), which no value can meet"
    else:
        problem = "inverted"
    return error("E306", f"tolerance bounds are {problem}{at(found, [lo, hi])}", bounds.span,
                 "bounds are (lower, upper) with lower <= upper, lower < inf and upper > -inf")


def _always_zero(margin) -> bool:
    try:
        return evaluate(margin) == 0
    except NotStatic:
        return False
