"""Categorical (C51) value distributions on a fixed support, as used by SimbaV2's critic."""

import jax
import jax.numpy as jnp


def support(v_min: float, v_max: float, num_atoms: int) -> jax.Array:
    """The atoms z_0 = v_min < ... < z_{N-1} = v_max, evenly spaced."""
    return jnp.linspace(v_min, v_max, num_atoms)


def expected_value(log_probs: jax.Array, atoms: jax.Array) -> jax.Array:
    """Mean of the categorical distribution, (..., N) -> (...)."""
    return jnp.exp(log_probs) @ atoms


def project(probs: jax.Array, target_atoms: jax.Array, atoms: jax.Array) -> jax.Array:
    """C51 projection of mass `probs` sitting at `target_atoms` onto the fixed `atoms`.

    Targets are clipped to the support, then each source atom's mass is split between its two
    neighbouring atoms in proportion to proximity: the weight on atom i is max(0, 1 - |b - i|) with
    b the fractional atom index, which puts all the mass on i when b lands exactly on it. Total mass
    is conserved. probs, target_atoms: (..., N) -> (..., N).
    """
    last = atoms.shape[0] - 1
    b = (target_atoms - atoms[0]) * (last / (atoms[-1] - atoms[0]))
    b = jnp.clip(b, 0.0, last)  # clipping the index, not the value, keeps the ends exact
    index = jnp.arange(last + 1, dtype=b.dtype)
    weight = jnp.maximum(0.0, 1.0 - jnp.abs(b[..., :, None] - index))
    return jnp.einsum("...j,...ji->...i", probs, weight)


def td_target(next_log_probs, reward, discount, entropy_bonus, atoms):
    """Projected distributional soft-Bellman target r + discount * (Z' - entropy_bonus)."""
    shifted = reward[..., None] + discount[..., None] * (atoms - entropy_bonus[..., None])
    return jax.lax.stop_gradient(project(jnp.exp(next_log_probs), shifted, atoms))


def cross_entropy(target_probs: jax.Array, log_probs: jax.Array) -> jax.Array:
    """Mean over the batch of -sum_i target_i log p_i."""
    return -jnp.mean(jnp.sum(target_probs * log_probs, axis=-1))
