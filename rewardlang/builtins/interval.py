"""Interval arithmetic on closed [lo, hi] pairs of floats, the vocabulary of the built-ins' interval
rules. An infinite end of a wide interval is a bound, not a value; a point interval such as
[inf, inf] is the value itself (the constant `inf`)."""

from __future__ import annotations

import math

Interval = tuple[float, float]
UNBOUNDED: Interval = (-math.inf, math.inf)
UNIT: Interval = (0.0, 1.0)


def fmt(iv: Interval) -> str:
    return f"[{iv[0]:g}, {iv[1]:g}]"


def clean(lo: float, hi: float) -> Interval:
    return (-math.inf if math.isnan(lo) else lo, math.inf if math.isnan(hi) else hi)


def is_point(a: Interval) -> bool:
    return a[0] == a[1]


def hull(*ivs: Interval) -> Interval:
    return (min(i[0] for i in ivs), max(i[1] for i in ivs))


def add(a: Interval, b: Interval) -> Interval:
    return clean(a[0] + b[0], a[1] + b[1])


def neg(a: Interval) -> Interval:
    return (-a[1], -a[0])


def times(x: float, y: float) -> float:
    return 0.0 if x == 0 or y == 0 else x * y


def mul(a: Interval, b: Interval) -> Interval:
    products = [times(x, y) for x in a for y in b]
    return (min(products), max(products))


def contains_zero(a: Interval) -> bool:
    return a[0] <= 0 <= a[1]


def div(a: Interval, b: Interval) -> Interval:
    if contains_zero(b):
        return UNBOUNDED  # even 0 / b: 0 / 0 is nan
    return mul(a, (1 / b[1], 1 / b[0]))


def _pow(x: float, e: float) -> float:
    try:
        return math.pow(x, e)
    except OverflowError:
        return math.inf
    except (ZeroDivisionError, ValueError):
        return math.inf if x == 0 else math.nan


def int_power(a: Interval, n: int) -> Interval:
    """a ^ n for an integer n >= 0."""
    if n == 0:
        return (1.0, 1.0)
    ends = (_pow(a[0], n), _pow(a[1], n))
    if n % 2 == 1:
        return ends
    if contains_zero(a):
        return (0.0, max(ends))
    return (min(ends), max(ends))


def real_power(a: Interval, e: Interval) -> Interval:
    """a ^ e for a >= 0 and any exponent range: x^e is monotone in each argument."""
    vals = [_pow(x, y) for x in a for y in e]
    vals = [v for v in vals if not math.isnan(v)] or [0.0, math.inf]
    return (min(vals), max(vals))


def sum_of(ivs: list[Interval]) -> Interval:
    out = ivs[0]
    for iv in ivs[1:]:
        out = add(out, iv)
    return out


def product(ivs: list[Interval]) -> Interval:
    out = ivs[0]
    for iv in ivs[1:]:
        out = mul(out, iv)
    return out


def scale_sum(a: Interval, n: int | None) -> Interval:
    """The sum of n elements each in a (n unknown: any n >= 1)."""
    if n is not None:
        return mul(a, (float(n), float(n)))
    return (a[0] if a[0] >= 0 else -math.inf, a[1] if a[1] <= 0 else math.inf)


def product_of(a: Interval, n: int | None) -> Interval:
    """The product of n elements each in a (n unknown: any n >= 1)."""
    if n is not None and n <= 64:
        return product([a] * n)
    if a[0] >= 0:
        return (0.0 if a[0] < 1 else a[0], a[1] if a[1] <= 1 else math.inf)
    return UNBOUNDED


def monotone(f, a: Interval) -> Interval:
    """f over a, for a nondecreasing f (domain errors at an end give that end's limit)."""
    def safe(x):
        try:
            return f(x)
        except OverflowError:
            return math.inf
        except ValueError:
            return -math.inf

    return clean(safe(a[0]), safe(a[1]))


def magnitude(a: Interval) -> Interval:
    """|x| for x in a."""
    if a[0] >= 0:
        return a
    if a[1] <= 0:
        return neg(a)
    return (0.0, max(-a[0], a[1]))
