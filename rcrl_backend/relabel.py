"""RCRL's relabelling as every backbone calls it: one `relabel(key, batch)` that turns the stored
values of replayed transitions into what an update needs (paper eq. 2 and 3.1, appendix D).

Built once per run from the conditioning source:

- no family, or no relabelling (alpha 1): every transition under the nominal reward;
- a family, RCRL's mixture (`rcrl.make_relabel`): each transition is nominal with probability
  alpha (a split batch: its first `nominal_batch` rows), else it takes a member drawn from the
  family, a row of a finite family (conditioned on its embedding) or a fresh psi of a continuous
  one (conditioned on its standardized vector);
- tasks (`tasks.make_relabel`, `arc=True`, a finite family): each transition keeps its own task
  (the row it was collected under, or the nominal on one task) or takes one of the other distinct
  rows (ARC), rows with identical rewards merged (`batch["member_rep"]`).

`relabel(key, batch) -> Relabelled`: `reward` (B,) the agent-step reward under each row's psi, summed
over its repeated env steps (`replay.agent_step_reward`) and not yet scaled; `scale_row` (B,) the
reward statistic it is divided by (a finite family's row, else 0); `cond` the conditioning input;
`is_nominal` (B,). A backbone divides by its own divisor (`reward_scale[scale_row]`, or BRC's
temperature-dependent one) and hands a plain batch to its step.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from rcrl_backend import rcrl, tasks


class Relabelled(NamedTuple):
    reward: jax.Array
    scale_row: jax.Array
    cond: jax.Array
    is_nominal: jax.Array


def relabeller(compiled, family, cfg, *, arc: bool = False):
    """The run's `relabel(key, batch) -> Relabelled` (see the module docstring); `arc` picks the
    tasks source for a finite family (a continuous one always mixes by alpha)."""
    if arc and (family is None or family.size is not None):
        return _tasks(compiled, family, cfg)
    mixture = rcrl.make_relabel(compiled, family, cfg)
    finite = family is not None and family.size is not None and rcrl.relabels(family, cfg)
    unit = jnp.ones((family.size + 1,) if finite else (1,), jnp.float32)  # rewards come back unscaled

    def relabel(key, batch) -> Relabelled:
        reward, cond, is_nominal = mixture(key, batch["stored"], unit, batch.get("mask"))
        return Relabelled(reward, cond if finite else jnp.zeros(reward.shape, jnp.int32), cond, is_nominal)

    return relabel


def _tasks(compiled, family, cfg):
    source = tasks.make_relabel(compiled, family, cfg)
    size = 1 if family is None else family.size + 1

    def relabel(key, batch) -> Relabelled:
        own = batch.get("task", jnp.zeros(batch["stored"].shape[:1], jnp.int32))
        rep = batch.get("member_rep", jnp.asarray(tasks.identity(size)))
        reward, row, is_own = source(key, batch["stored"], batch.get("mask"), own, rep)
        return Relabelled(reward, row, row, is_own)

    return relabel


def plain_update(step, compiled, family, cfg, *, donate: bool = True):
    """The jitted `update(state, batch, reward_scale, key) -> (state, metrics)` of a backbone whose
    `step(state, obs, action, reward, next_obs, terminated, cond, key) -> (state, metrics)` takes a
    plain batch: relabel, divide each reward by its statistic (`reward_scale[scale_row]`), step.
    `state.cfg` and `state.cond` must be what this run's config and family give."""
    relabel = relabeller(compiled, family, cfg)
    expected = rcrl.conditioning(family, cfg)

    def update(state, batch, reward_scale, key):
        if state.cfg != cfg or state.cond != expected:
            raise ValueError("the state was initialized with another config or conditioning")
        k_relabel, k_step = jax.random.split(key)
        r = relabel(k_relabel, batch)
        state, metrics = step(state, batch["obs"], batch["action"], r.reward / reward_scale[r.scale_row],
                              batch["next_obs"], batch["terminated"], r.cond, k_step)
        return state, {**metrics, "nominal_fraction": jnp.mean(r.is_nominal)}

    return jax.jit(update, donate_argnums=(0,) if donate else ())
