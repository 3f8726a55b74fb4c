"""BroNet (Nauman et al., 2024-2025): the residual LayerNorm MLP behind BRC's actor and critic.

An input layer (Dense, LayerNorm, ReLU) is followed by `blocks` residual blocks
x + LN(Dense(ReLU(LN(Dense(x))))); kernels start orthogonal with gain sqrt(2), as in BRC's
reference. The critic ends in a Dense layer over the categorical value atoms; the actor ends in
two Dense heads, the mean and a log-std squashed into [log_std_min, log_std_max].
"""

import math
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from rcrl_backend.policy import bounded_log_std

EPS = 1e-8


def _dense(features: int, gain: float = math.sqrt(2.0)) -> nn.Dense:
    return nn.Dense(features, kernel_init=nn.initializers.orthogonal(gain))


class BroNetBlock(nn.Module):
    width: int

    @nn.compact
    def __call__(self, x):
        h = nn.relu(nn.LayerNorm()(_dense(self.width)(x)))
        return x + nn.LayerNorm()(_dense(self.width)(h))


class TableRows(NamedTuple):
    """Rows `index` (...,) of `table` (M, d), not gathered yet (see `InputDense`)."""

    table: jax.Array
    index: jax.Array


class InputDense(nn.Module):
    """`nn.Dense` over the concatenation of the input parts, without building it: one kernel (the
    same parameters and initialization as `nn.Dense`'s) applied part by part, so that autodiff
    computes an input gradient only for the parts that need one (none in the critic's loss, the
    action's alone in the actor's) instead of for the whole concatenation. A `TableRows` part (a
    small table: a few tasks) is mapped once per table row and then gathered, instead of once per
    transition."""

    features: int

    @nn.compact
    def __call__(self, *parts):
        parts = [p for p in parts if p is not None]
        widths = [(p.table if isinstance(p, TableRows) else p).shape[-1] for p in parts]
        kernel = self.param("kernel", nn.initializers.orthogonal(math.sqrt(2.0)), (sum(widths), self.features))
        out = self.param("bias", nn.initializers.zeros, (self.features,))
        for part, start, width in zip(parts, np.cumsum([0] + widths), widths):
            block = kernel[start:start + width]
            if isinstance(part, TableRows):
                out = out + (part.table @ block)[part.index]
            else:
                out = out + part @ block
        return out


class BroNet(nn.Module):
    """Input layer and `blocks` residual blocks, all `width` wide; the input comes in parts
    (observation, action, conditioning; None where absent)."""

    width: int
    blocks: int

    @nn.compact
    def __call__(self, *parts):
        x = nn.relu(nn.LayerNorm()(InputDense(self.width, name="Dense_0")(*parts)))
        for _ in range(self.blocks):
            x = BroNetBlock(self.width)(x)
        return x


class Actor(nn.Module):
    """Tanh-Gaussian policy head: the pre-tanh mean and a bounded log-std."""

    width: int
    blocks: int
    action_dim: int
    log_std_min: float = -10.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, *parts):
        z = BroNet(self.width, self.blocks)(*parts)
        mean = _dense(self.action_dim)(z)
        raw = _dense(self.action_dim, gain=1.0)(z)
        return mean, bounded_log_std(raw, self.log_std_min, self.log_std_max)


class Critic(nn.Module):
    """One categorical Q-network: log-probabilities over the value atoms."""

    width: int
    blocks: int
    num_atoms: int

    @nn.compact
    def __call__(self, *parts):
        return jax.nn.log_softmax(_dense(self.num_atoms)(BroNet(self.width, self.blocks)(*parts)), axis=-1)


def task_embedding(table: jax.Array, rows) -> TableRows | jax.Array:
    """BRC's task embedding: learned table rows scaled to unit norm. A table with fewer rows than
    there are transitions comes whole (`TableRows`, gathered by the input layer after its map);
    otherwise (and for a batch of symbolic size) the rows are gathered first and only they are
    normalized."""
    rows = jnp.asarray(rows, jnp.int32)
    unit = lambda x: x / jnp.maximum(jnp.linalg.norm(x, axis=-1, keepdims=True), EPS)  # noqa: E731
    if isinstance(rows.size, int) and table.shape[0] < rows.size:  # (a symbolic batch, as exported: gather)
        return TableRows(unit(table), rows)
    return unit(table[rows])
