"""Reward-conditioned RL (RCRL): per-transition reward parameterizations, relabelling, conditioning.

Each transition of an update batch gets psi ~ alpha * delta(psi*) + (1 - alpha) * p_Psi (or a fixed
nominal part followed by a conditioned part), its reward is recomputed from the stored values with the
compiled reward function, divided by that parameterization's running reward scale, and the networks
see a representation of psi: a learned embedding row (finite families) or the family's standardized
vector (continuous families). Without a family, with alpha = 1, or with `no_condition`, the networks
get no extra input, which is plain SimbaV2.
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
    """Whether updates draw alternative parameterizations at all."""
    return family is not None and (cfg.split_batch or cfg.alpha < 1.0)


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


def make_relabel(compiled, family, cfg):
    """Build `relabel(key, stored, reward_scale, mask=None) -> (reward, cond, is_nominal)`.

    stored: (B, R, k) values of each repeated env step; mask (B, R): 1 on real rows, 0 on padding
    after an episode that ended inside a repeat (None: all real); reward_scale: (M,) divisors, one
    per member of a finite family (row 0 the nominal) or (1,) otherwise. The reward of an agent
    step is the sum of the compiled reward over its real env steps, exact for any nonlinear reward.
    """
    nominal_psi = jnp.asarray(compiled.nominal_psi, jnp.float32)
    reward = reward_function(compiled, family)

    def reward_of(psi, stored, mask):
        return agent_step_reward(reward(psi[..., None, :], stored), mask)

    if not relabels(family, cfg):

        def nominal_only(key, stored, reward_scale, mask=None):
            batch = stored.shape[0]
            reward = reward_of(nominal_psi, stored, mask) / reward_scale[0]
            return reward, jnp.zeros((batch,), jnp.int32), jnp.ones((batch,), bool)

        return nominal_only

    finite = family.size is not None
    nominal_cond = jnp.asarray(family.nominal_cond, jnp.int32 if finite else jnp.float32)

    def draw(key, batch):
        """Which rows are nominal, and an alternative (psi, cond) for every row."""
        k_mix, k_alt = jax.random.split(key)
        if cfg.split_batch:
            is_nominal = jnp.arange(batch) < cfg.nominal_batch
        else:
            is_nominal = jax.random.uniform(k_mix, (batch,)) < cfg.alpha
        return is_nominal, family.sample(k_alt, batch)

    def relabel(key, stored, reward_scale, mask=None):
        is_nominal, (alt_psi, alt_cond) = draw(key, stored.shape[0])
        psi = jnp.where(is_nominal[:, None], nominal_psi, alt_psi)
        if finite:
            cond = jnp.where(is_nominal, nominal_cond, alt_cond.astype(jnp.int32))
            scale = reward_scale[cond]
        else:
            cond = jnp.where(is_nominal[:, None], nominal_cond, alt_cond)
            scale = reward_scale[0]
        return reward_of(psi, stored, mask) / scale, cond, is_nominal

    return relabel


def member_rewards(compiled, family, members: np.ndarray):
    """Jitted (stored (N, R, k), mask (N, R)) -> (M, N) agent-step rewards of every member, what
    the per-member reward statistics are updated with at collection time."""
    psi = jnp.asarray(members)[:, None, None, :]
    reward = reward_function(compiled, family)

    @jax.jit
    def rewards(stored, mask):
        return agent_step_reward(reward(psi, stored[None]), mask[None])

    return rewards
