"""Conditions that must hold over a box of parameter ranges: proven for every value a parameter
can take, or a failing value, or an error that names the region where no proof was found.

psi is float32, so a parameter only takes float32 values. The box is split depth-first where
interval arithmetic cannot decide; pieces that hold only a handful of float32 values are
enumerated and tested exactly. Interval arithmetic is sharpened by monotonicity: where a
static expression's derivative (enclosed by forward-mode interval arithmetic, with each built-in's
`slope` rule) has one sign in a parameter, its extremes over the piece lie at that parameter's
ends, which proves conditions such as `v - v * v / 120 <= v` even where both sides touch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rewardlang import ast
from rewardlang.builtins import BUILTINS, CONSTANTS
from rewardlang.builtins.interval import (Interval, add, contains_zero, div, int_power, mul, neg,
                                          real_power)
from rewardlang.check.static import affine, corners, evaluate, names_in

BUDGET = 2000  # evaluations (of a piece or of a point) before giving up without a proof
FEW = 8  # float32 values per parameter below which a piece is enumerated
MAX_ENUMERATED = 64  # points in an enumerated piece (a product over its parameters)


@dataclass(frozen=True)
class Unproven:
    """No proof and no failing value was found in `region` (parameter -> interval)."""

    region: dict[str, Interval]

    def __str__(self) -> str:
        return ", ".join(f"{n} in [{lo:g}, {hi:g}]" for n, (lo, hi) in self.region.items())


def counterexample(exprs, ranges: dict[str, Interval], holds, proven, interval):
    """Where a condition on static expressions fails over the box of parameter ranges.

    `holds(*values)` tests one point; `proven(interval_of)` tests a whole box, `interval_of(expr)`
    giving an enclosure of an expression's values over it; `interval(expr, box)` is the plain interval
    arithmetic it sharpens (the checker's, passed in). Returns None (holds for every float32
    value in the ranges), the failing parameter values, or `Unproven`. Raises NotStatic.
    """
    def fails(point) -> bool:
        return not holds(*(evaluate(x, point) for x in exprs))

    for point in corners(ranges, exprs):
        if fails(point):
            return point
    params = [n for n in dict.fromkeys(n for x in exprs for n in names_in(x)) if n in ranges]
    if all(affine(x, set(params)) for x in exprs):
        return None  # extremes at the corners, which hold
    pieces, spent = [{n: ranges[n] for n in params}], 0
    while pieces:
        box = pieces.pop()
        spent += 1
        if proven(enclosure(box, interval)):
            continue
        values = {n: _float32_values(*box[n]) for n in params}
        if all(v is not None for v in values.values()) and \
                math.prod(len(v) for v in values.values()) <= MAX_ENUMERATED:
            points = [{}]
            for n in params:
                points = [p | {n: float(x)} for p in points for x in values[n]]
            spent += len(points)
            for point in points:
                if fails(point):
                    return point
            continue
        widest = max(params, key=lambda n: _count(*box[n]))
        lo, hi = box[widest]
        mid = _split(lo, hi)
        point = {n: min(max(float(np.float32(0.5 * (a + b))), a), b) for n, (a, b) in box.items()}
        spent += 1
        if fails(point | {widest: mid}):
            return point | {widest: mid}
        if spent > BUDGET:
            return Unproven(box)
        pieces += [box | {widest: (mid, hi)}, box | {widest: (lo, mid)}]
    return None


def _float32_values(lo: float, hi: float) -> list[float] | None:
    """Every float32 value in [lo, hi] if there are at most FEW, else None."""
    x = np.float32(lo)
    if x < lo:
        x = np.nextafter(x, np.float32(np.inf))
    out = []
    while x <= hi:
        if len(out) == FEW:
            return None
        out.append(float(x))
        x = np.nextafter(x, np.float32(np.inf))
    return out


def _ordinal(x: float) -> int:
    """float32 values in order as integers: consecutive floats are consecutive integers."""
    bits = int(np.float32(x).view(np.int32))
    return bits if bits >= 0 else -(bits & 0x7FFFFFFF)


def _count(lo: float, hi: float) -> int:
    return _ordinal(hi) - _ordinal(lo)


def _split(lo: float, hi: float) -> float:
    """A float32 strictly inside (lo, hi): the midpoint, or the middle float32 value where the
    piece spans several binades (so a descent towards 0 takes ~32 halvings, not ~150)."""
    mid = np.float32(0.5 * (lo + hi))
    if lo >= 0 or hi <= 0:
        a, b = sorted((abs(lo), abs(hi)))
        if a == 0 or b / a > 4:
            middle = (_ordinal(a) + _ordinal(b)) // 2
            mid = np.float32(math.copysign(float(np.int32(middle).view(np.float32)), hi if hi > 0 else lo))
    if not lo < mid < hi:
        mid = np.nextafter(np.float32(lo), np.float32(hi))
    return float(mid)


def enclosure(box: dict[str, Interval], interval):
    """`interval_of(expr)` over the box: interval arithmetic, sharpened where the expression is
    monotone in a parameter (then fixed at the end that gives each extreme)."""
    def interval_of(e) -> Interval:
        plain = interval(e, box)
        slopes = gradient(e, box, interval)
        fixed = {n: d for n, d in (slopes or {}).items() if d[0] >= 0 or d[1] <= 0}
        if not fixed:
            return plain
        low = box | {n: (box[n][0],) * 2 if d[0] >= 0 else (box[n][1],) * 2 for n, d in fixed.items()}
        high = box | {n: (box[n][1],) * 2 if d[0] >= 0 else (box[n][0],) * 2 for n, d in fixed.items()}
        return (max(plain[0], interval(e, low)[0]), min(plain[1], interval(e, high)[1]))
    return interval_of


class _NoSlope(Exception):
    """The expression is not continuous (a comparison, `where`) or has no slope rule."""


def gradient(e, box: dict[str, Interval], interval) -> dict[str, Interval] | None:
    """Enclosures of the partial derivatives of a static expression over the box (a parameter it
    does not read is absent), or None where one cannot be given."""
    try:
        return _slopes(e, box, interval)[1]
    except _NoSlope:
        return None


def _slopes(e, box, interval) -> tuple[Interval, dict[str, Interval]]:
    """(interval, {param: derivative enclosure}) of e over the box."""
    if isinstance(e, ast.Number):
        return (e.value, e.value), {}
    if isinstance(e, ast.Name):
        if e.id in box:
            return box[e.id], {e.id: (1.0, 1.0)}
        if e.id in CONSTANTS:
            return (CONSTANTS[e.id],) * 2, {}
        raise _NoSlope
    if isinstance(e, ast.UnaryOp):
        a, da = _slopes(e.operand, box, interval)
        return (neg(a), {n: neg(d) for n, d in da.items()}) if e.op == "-" else (a, da)
    if isinstance(e, ast.BinOp):
        return _bin_slopes(e, box, interval)
    if isinstance(e, ast.Call) and isinstance(e.func, ast.Name) and not e.kwargs:
        builtin = BUILTINS.get(e.func.id)
        if builtin is None or builtin.slope is None or builtin.chooses or (
                not builtin.variadic and len(e.args) != len(builtin.params)):
            raise _NoSlope
        parts = [_slopes(a, box, interval) for a in e.args]
        ivs = [p[0] for p in parts]
        names = {n for _, d in parts for n in d}
        return interval(e, box), {n: builtin.slope(ivs, [d.get(n, (0.0, 0.0)) for _, d in parts])
                                   for n in names}
    raise _NoSlope


def _bin_slopes(e: ast.BinOp, box, interval) -> tuple[Interval, dict[str, Interval]]:
    u, du = _slopes(e.left, box, interval)
    v, dv = _slopes(e.right, box, interval)
    zero = (0.0, 0.0)
    names = set(du) | set(dv)
    if e.op in ("+", "-"):
        sign = neg if e.op == "-" else (lambda d: d)
        out = {n: add(du.get(n, zero), sign(dv.get(n, zero))) for n in names}
    elif e.op == "*":
        out = {n: add(mul(du.get(n, zero), v), mul(u, dv.get(n, zero))) for n in names}
    elif e.op == "/":
        if contains_zero(v):
            raise _NoSlope
        inv = div((1.0, 1.0), v)
        out = {n: add(mul(du.get(n, zero), inv), neg(mul(mul(u, dv.get(n, zero)), mul(inv, inv))))
               for n in names}
    elif e.op == "^" and not dv and v[0] == v[1] and math.isfinite(v[0]):
        c = v[0]
        if c == int(c):
            k = int(c) - 1
            if k < 0 and contains_zero(u):
                raise _NoSlope
            power = int_power(u, k) if k >= 0 else div((1.0, 1.0), int_power(u, -k))
        elif u[0] >= 0 and (c > 1 or u[0] > 0):
            power = real_power(u, (c - 1, c - 1))
        else:
            raise _NoSlope
        out = {n: mul(mul((c, c), power), d) for n, d in du.items()}
    else:
        raise _NoSlope
    return interval(e, box), out
