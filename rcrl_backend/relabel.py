"""RCRL's relabelling (paper eq. 2, 3.1 and appendix D), the one place it happens: replayed
transitions with their stored values in, the plain batch every backbone's update reads out.

`relabeller(compiled, family, layout, discount, arc=...)` is built once per run from the batch
layout (`agents.BatchLayout`: which rows keep the nominal reward) and the conditioning source:

- no family, or a layout that relabels nothing: every transition under the nominal reward;
- a family (RCRL's mixture): a row that is not nominal takes a member drawn from the family, a
  row of a finite family (conditioned on its embedding row) or a fresh psi of a continuous one
  (conditioned on its standardized vector);
- ARC (`arc=True`, a multi-task backbone, a finite family): the rows are tasks; a transition keeps
  its own (the row it was collected under, `batch["task"]`, or the nominal on one task) or takes
  one of the other distinct rows, rows with identical rewards merged (`batch["member_rep"]`).

Each transition's reward is then recomputed exactly from the stored values of its repeated env
steps (`replay.agent_step_reward`, the masked sum evaluation uses too), under its psi for every
agent step of an n-step window. `make_update` is what the loop runs: relabel, then the backbone's
`update`, in one jitted call.
"""

from __future__ import annotations

from typing import TypedDict

import jax
import jax.numpy as jnp

from rcrl_backend import rcrl, tasks
from rcrl_backend.agents.protocol import BatchLayout
from rcrl_backend.replay import agent_step_reward


class Transitions(TypedDict):
    """The plain batch a backbone's update receives (B transitions)."""

    obs: jax.Array  # (B, ...) as the replay's `Batch` has it
    action: jax.Array  # (B, A) in [-1, 1]
    next_obs: jax.Array  # after the agent step (n-step: after the window)
    reward: jax.Array  # (B,) the agent-step reward (n-step: the discounted return), not yet scaled
    discount: jax.Array  # (B,) the bootstrap weight: g (1 - terminated); n-step g^steps (1 - terminated)
    cond: jax.Array  # the conditioning input: (B,) int32 rows, or (B, d) standardized psi
    scale_row: jax.Array  # (B,) int32: the reward statistic each reward is divided by
    is_nominal: jax.Array  # (B,) bool: the row kept its own (nominal) reward


def nominal_rows(layout: BatchLayout, key, size: int) -> jax.Array:
    """(size,) bool: which rows of a batch of `size` keep the nominal reward (see `BatchLayout`)."""
    rows = jnp.arange(size) < layout.nominal
    if layout.alpha > 0.0 and layout.nominal < size:
        rows = rows | (jax.random.uniform(key, (size,)) < layout.alpha)
    return rows


def relabeller(compiled, family, layout: BatchLayout, discount: float, *, arc: bool = False):
    """The run's `relabel(key, batch: replay.Batch) -> Transitions` (see the module docstring)."""
    choose = _arc(compiled, family, layout) if arc and family is not None and family.size is not None \
        else _mixture(compiled, family, layout)
    reward_fn = rcrl.reward_function(compiled, family)

    def relabel(key, batch) -> Transitions:
        psi, cond, scale_row, is_nominal = choose(key, batch)
        stored, mask = batch["stored"], batch.get("mask")
        if stored.ndim == 4:  # n-step windows (B, n, R, k): one psi for every agent step of one
            if mask is None:
                mask = jnp.ones(stored.shape[:-1], jnp.float32)
            rewards = agent_step_reward(reward_fn(psi[:, None, None, :], stored), mask)
            steps = jnp.asarray(batch["steps"])
            i = jnp.arange(stored.shape[1])
            reward = jnp.sum(jnp.where(i < steps[:, None], discount ** i * rewards, 0.0), axis=1)
            bootstrap = (1.0 - batch["terminated"]) * discount ** steps
        else:
            reward = agent_step_reward(reward_fn(psi[:, None, :], stored), mask)
            bootstrap = discount * (1.0 - batch["terminated"])
        return Transitions(obs=batch["obs"], action=batch["action"], next_obs=batch["next_obs"], reward=reward,
                           discount=bootstrap, cond=cond, scale_row=scale_row, is_nominal=is_nominal)

    return relabel


def _mixture(compiled, family, layout: BatchLayout):
    """`choose(key, batch) -> (psi, cond, scale_row, is_nominal)`: the nominal, or a family draw."""
    nominal_psi = jnp.asarray(compiled.nominal_psi, jnp.float32)
    if family is None or not layout.relabels:

        def nominal(key, batch):
            size = batch["stored"].shape[0]
            zeros = jnp.zeros((size,), jnp.int32)
            return nominal_psi[None], zeros, zeros, jnp.ones((size,), bool)  # psi broadcasts over rows

        return nominal

    finite = family.size is not None
    nominal_cond = jnp.asarray(family.nominal_cond, jnp.int32 if finite else jnp.float32)

    def mixture(key, batch):
        size = batch["stored"].shape[0]
        k_mix, k_alt = jax.random.split(key)
        is_nominal = nominal_rows(layout, k_mix, size)
        alt_psi, alt_cond = family.sample(k_alt, size)
        psi = jnp.where(is_nominal[:, None], nominal_psi, alt_psi)
        if finite:
            cond = jnp.where(is_nominal, nominal_cond, alt_cond.astype(jnp.int32))
            return psi, cond, cond, is_nominal
        cond = jnp.where(is_nominal[:, None], nominal_cond, alt_cond)
        return psi, cond, jnp.zeros((size,), jnp.int32), is_nominal

    return mixture


def _arc(compiled, family, layout: BatchLayout):
    """`choose` for ARC over a finite family's rows: the own row, or another representative."""
    members = jnp.asarray(family.members, jnp.float32)

    def arc(key, batch):
        size = batch["stored"].shape[0]
        own = batch.get("task", jnp.zeros((size,), jnp.int32))
        rep = batch.get("member_rep", jnp.asarray(tasks.identity(family.size + 1)))
        own_row = rep[own]
        if layout.relabels:
            k_mix, k_alt = jax.random.split(key)
            is_own = nominal_rows(layout, k_mix, size)
            row = jnp.where(is_own, own_row, tasks.draw_other(k_alt, rep, own_row)).astype(jnp.int32)
        else:
            is_own, row = jnp.ones((size,), bool), own_row.astype(jnp.int32)
        return members[row], row, row, is_own

    return arc


def make_update(backbone, compiled, family, cfg, *, donate: bool = True):
    """The jitted `update(state, batch: replay.Batch, reward_scale, key) -> (state, metrics)` the
    loop runs: relabel (`relabeller` of this run's layout and source), then `backbone.update` on
    the plain batch; metrics gain `nominal_fraction`. With `donate`, the input state's buffers are
    reused for the output, so the old state is consumed."""
    relabel = relabeller(compiled, family, cfg.layout, cfg.discount, arc=backbone.multitask)

    def update(state, batch, reward_scale, key):
        if state.cfg != cfg:  # the relabelling above was built for this config's layout and discount
            raise ValueError("the state was initialized with another config")
        k_relabel, k_step = jax.random.split(key)
        plain = relabel(k_relabel, batch)
        state, metrics = backbone.update(state, plain, reward_scale, k_step)
        return state, {**metrics, "nominal_fraction": jnp.mean(plain["is_nominal"])}

    return jax.jit(update, donate_argnums=(0,) if donate else ())
