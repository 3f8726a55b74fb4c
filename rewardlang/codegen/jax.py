"""JAX code generation: the pure `reward(psi, stored)` the trainer jits, vmaps and batches."""

from __future__ import annotations

import jax.numpy as jnp

from rewardlang.codegen.emit import build
from rewardlang.codegen.reward import reward_source


def _finish(r, shape):
    return jnp.broadcast_to(r, shape).astype(jnp.float32)


def reward_function(branches, selector, slots, signal_shape) -> callable:
    """float32 JAX reward; psi (..., p) and stored (..., k) broadcast over leading dims."""
    source = reward_source(branches, selector, slots, signal_shape, "xp.float32", "_finish")
    return build(source, "reward", jnp, {"_finish": _finish})
