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
"""dm_control's sigmoids; `cosine`, `linear` and `quadratic` also accept value_at_margin = 0."""
ZERO_AT_MARGIN = ("cosine", "linear", "quadratic")
DEFAULT_SIGMOID, DEFAULT_VALUE_AT_MARGIN = "gaussian", 0.1


def sigmoid_scale(xp, value_at_1, kind: str):
    """The factor that puts `value_at_1` at distance 1 (dm_control's `scale`, same formulas)."""
    if kind == "gaussian":
        return xp.sqrt(-2 * xp.log(value_at_1))
    if kind == "hyperbolic":
        return xp.arccosh(1 / value_at_1)
    if kind == "long_tail":
        return xp.sqrt(1 / value_at_1 - 1)
    if kind == "reciprocal":
        return 1 / value_at_1 - 1
    if kind == "cosine":
        return xp.arccos(2 * value_at_1 - 1) / np.pi
    if kind == "linear":
        return 1 - value_at_1
    if kind == "quadratic":
        return xp.sqrt(1 - value_at_1)
    if kind == "tanh_squared":
        return xp.arctanh(xp.sqrt(1 - value_at_1))
    raise ValueError(f"unknown sigmoid {kind!r}")


def _sigmoid(xp, d, scale, kind):
    """1 at d == 0, value_at_1 at d == 1; d >= 0 here."""
    scaled = d * scale
    if kind == "gaussian":
        return xp.exp(-0.5 * scaled ** 2)
    if kind == "hyperbolic":
        return 1 / xp.cosh(scaled)
    if kind == "long_tail":
        return 1 / (scaled ** 2 + 1)
    if kind == "reciprocal":
        return 1 / (abs(d) * scale + 1)
    if kind == "cosine":
        return xp.where(abs(scaled) < 1, (1 + xp.cos(np.pi * scaled)) / 2, 0.0)
    if kind == "linear":
        return xp.where(abs(scaled) < 1, 1 - scaled, 0.0)
    if kind == "quadratic":
        return xp.where(abs(scaled) < 1, 1 - scaled ** 2, 0.0)
    return 1 - xp.tanh(scaled) ** 2  # tanh_squared


def tolerance(xp, x, lower, upper, margin=0.0, sigmoid=DEFAULT_SIGMOID,
              value_at_margin=DEFAULT_VALUE_AT_MARGIN, scale=None):
    """1 inside [lower, upper], decaying by `sigmoid` outside to `value_at_margin` at `margin`.

    `scale` may be precomputed (code generation does, for a constant value_at_margin).
    """
    in_bounds = (lower <= x) & (x <= upper)
    static_margin = isinstance(margin, (int, float))
    if static_margin and margin == 0:
        return xp.where(in_bounds, 1.0, 0.0)
    if scale is None:
        scale = sigmoid_scale(xp, value_at_margin, sigmoid)
    distance = xp.where(in_bounds, 0.0, xp.where(x < lower, lower - x, x - upper))
    if static_margin:
        return xp.where(in_bounds, 1.0, _sigmoid(xp, distance / margin, scale, sigmoid))
    positive = margin > 0
    soft = _sigmoid(xp, distance / xp.where(positive, margin, 1.0), scale, sigmoid)
    return xp.where(in_bounds, 1.0, xp.where(positive, soft, 0.0))
