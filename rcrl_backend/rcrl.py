"""Reward-conditioned RL (RCRL): what the networks are conditioned on, and the rewards a run selects.

Each transition of an update batch gets psi ~ alpha * delta(psi*) + (1 - alpha) * p_Psi (or a fixed
nominal part followed by a conditioned part; `rcrl_backend.relabel` draws it and recomputes the
reward), and the networks see a representation of psi: a learned embedding row (finite families)
or the family's standardized vector (continuous families). Without a family, with alpha = 1, or
with `no_condition`, the networks get no extra input, which is the plain backbone.
"""

from dataclasses import dataclass
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from rcrl_backend.replay import agent_step_reward


@dataclass(frozen=True)
class Conditioning:
    """What the networks are conditioned on: nothing, a row of an embedding table, or a vector."""

    kind: Literal["none", "embedding", "vector"] = "none"
    num: int = 0
    dim: int = 0


def relabels(family, cfg) -> bool:
    """Whether updates draw alternative parameterizations at all (`rcrl_backend.relabel`)."""
    return family is not None and cfg.layout.relabels


def conditioning(family, cfg) -> Conditioning:
    """The conditioning input implied by a family and the config."""
    if not relabels(family, cfg) or cfg.no_condition:
        return Conditioning()
    if family.size is not None:
        return Conditioning("embedding", num=family.size + 1, dim=cfg.embed_dim)
    return Conditioning("vector", dim=family.cond_dim)


def init_embedding(key: jax.Array, cond: Conditioning) -> jax.Array:
    """Embedding rows with unit expected norm, comparable to one standardized input feature."""
    return jax.random.normal(key, (cond.num, cond.dim)) / jnp.sqrt(cond.dim)


def features(cond: Conditioning, table, value, batch_shape) -> jax.Array | None:
    """Network input features for `value` (an index or a vector), broadcast over `batch_shape`."""
    if cond.kind == "none":
        return None
    if cond.kind == "embedding":
        return table[jnp.broadcast_to(jnp.asarray(value, jnp.int32), batch_shape)]
    return jnp.broadcast_to(jnp.asarray(value, jnp.float32), tuple(batch_shape) + (cond.dim,))


def selectable_rewards(compiled, family) -> tuple[str, ...]:
    """The rewards a run's psi can select: its nominal's (switched by finetuning, maybe outside
    the family) and those of the family's rows."""
    nominal = compiled.analysis.rewards[int(compiled.nominal_psi[0])]  # slot 0: the reward selector
    return tuple(dict.fromkeys((nominal, *(family.rewards if family is not None else ()))))


def reward_function(compiled, family):
    """`compiled.reward` evaluating only the `selectable_rewards`: equal on every psi the run uses,
    and cheaper when the spec defines rewards the run never selects."""
    return compiled.reward_for(selectable_rewards(compiled, family))


def member_rewards(compiled, family, members: np.ndarray):
    """Jitted (stored (N, R, k), mask (N, R)) -> (M, N) agent-step rewards of every member, what
    the per-member reward statistics are updated with at collection time."""
    psi = jnp.asarray(members)[:, None, None, :]
    reward = reward_function(compiled, family)

    @jax.jit
    def rewards(stored, mask):
        return agent_step_reward(reward(psi, stored[None]), mask[None])

    return rewards
