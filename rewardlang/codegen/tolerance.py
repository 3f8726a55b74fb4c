"""`tolerance`, written once for NumPy and JAX, equal to `dm_control.utils.rewards.tolerance`.

The formulas are dm_control's, term for term, so float64 NumPy results are bit-identical. Two
changes make it safe under JAX, where `where` evaluates both branches: the distance is zeroed
inside the bounds before it is divided, and a zero margin is replaced by one before dividing (the
margin-zero result is then selected), so neither values nor gradients see 0/0 or inf-inf.
Bounds, margin and value_at_margin may be arrays (psi-dependent); `sigmoid` is static.
"""

from __future__ import annotations

import numpy as np

SIGMOIDS = ("gaussian", "hyperbolic", "long_tail", "reciprocal", "cosine", "linear", "quadratic",
            "tanh_squared")
DEFAULT_VALUE_AT_MARGIN = 0.1


def _sigmoid(xp, d, value_at_1, kind):
    """1 at d == 0, value_at_1 at d == 1; d >= 0 here."""
    if kind == "gaussian":
        scale = xp.sqrt(-2 * xp.log(value_at_1))
        return xp.exp(-0.5 * (d * scale) ** 2)
    if kind == "hyperbolic":
        scale = xp.arccosh(1 / value_at_1)
        return 1 / xp.cosh(d * scale)
    if kind == "long_tail":
        scale = xp.sqrt(1 / value_at_1 - 1)
        return 1 / ((d * scale) ** 2 + 1)
    if kind == "reciprocal":
        scale = 1 / value_at_1 - 1
        return 1 / (abs(d) * scale + 1)
    if kind == "cosine":
        scale = xp.arccos(2 * value_at_1 - 1) / np.pi
        scaled = d * scale
        return xp.where(abs(scaled) < 1, (1 + xp.cos(np.pi * scaled)) / 2, 0.0)
    if kind == "linear":
        scaled = d * (1 - value_at_1)
        return xp.where(abs(scaled) < 1, 1 - scaled, 0.0)
    if kind == "quadratic":
        scaled = d * xp.sqrt(1 - value_at_1)
        return xp.where(abs(scaled) < 1, 1 - scaled ** 2, 0.0)
    if kind == "tanh_squared":
        scale = xp.arctanh(xp.sqrt(1 - value_at_1))
        return 1 - xp.tanh(d * scale) ** 2
    raise ValueError(f"unknown sigmoid {kind!r}")


def tolerance(xp, x, lower, upper, margin=0.0, sigmoid="gaussian",
              value_at_margin=DEFAULT_VALUE_AT_MARGIN):
    """1 inside [lower, upper], decaying by `sigmoid` outside to `value_at_margin` at `margin`."""
    in_bounds = (lower <= x) & (x <= upper)
    if isinstance(margin, (int, float)) and margin == 0:
        return xp.where(in_bounds, 1.0, 0.0)
    distance = xp.where(in_bounds, 0.0, xp.where(x < lower, lower - x, x - upper))
    positive = margin > 0
    soft = _sigmoid(xp, distance / xp.where(positive, margin, 1.0), value_at_margin, sigmoid)
    return xp.where(in_bounds, 1.0, xp.where(positive, soft, 0.0))
