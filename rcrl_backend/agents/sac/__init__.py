"""Plain SAC (Haarnoja et al., 2018) with RCRL conditioning, in the shape of CleanRL's
`sac_continuous_action.py`: twin MLP critics trained on a mean-squared TD error against a Polyak
target, a tanh-Gaussian actor, and a temperature learned toward an entropy of -|A|.

It is the smallest backbone behind the protocol, and the worked example of `docs/backbones.md`:
everything it needs from the rest of the backend is the protocol (`Agent`, `AgentConfig`), the
conditioning helpers of `rcrl_backend.rcrl` and the shared policy head (`rcrl_backend.policy`); the
loop relabels each batch (`rcrl_backend.relabel`) before its update sees it. One update, in
CleanRL's order: a critic step on the TD target of the current actor and the target critics, an
actor step against the new critics, a temperature step, then Polyak averaging.

CleanRL's values (`SACConfig`'s defaults): 2 x 256 ReLU networks, Adam at 3e-4 (actor, temperature)
and 1e-3 (critics), batch 256, 5000 random transitions first, discount 0.99, tau 0.005, log-std in
[-5, 2]. CleanRL delays its actor (two actor steps every other update, TD3-style); here the actor
and the temperature step once every update, the temperature on the entropy the actor's step saw.
Rewards are used as they are (no normalization), as in CleanRL.
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax
from pydantic import Field

from rcrl_backend import ensemble, rcrl
from rcrl_backend.agents.protocol import Agent, AgentConfig, Spaces, register
from rcrl_backend.ensemble import Mode as EnsembleMode
from rcrl_backend.policy import bounded_log_std, inputs, squash


class SACConfig(AgentConfig):
    """SAC's hyperparameters (CleanRL's defaults); frozen so it can be a static jit argument."""

    name: Literal["sac"] = "sac"
    nstep: Literal[1] = Field(1, description="1-step TD targets")
    warmup_steps: int = Field(5000, description="random transitions before the first update (CleanRL's learning_starts)")
    hidden: int = 256
    layers: int = 2
    actor_lr: float = 3e-4
    critic_lr: float = 1e-3
    tau: float = 0.005
    temp_init: float = 1.0
    log_std_min: float = -5.0
    log_std_max: float = 2.0
    ensemble: EnsembleMode = Field("auto", description="the twin critics vmapped or one by one (see rcrl_backend.ensemble)")


_RUN = {"action_repeat": 1}
PRESETS: dict[str, dict] = {  # `sac`: CleanRL's; `sac-cpu`: a smaller net and warm-up for 2 CPU cores
    "sac": {**_RUN, "agent": {}},
    "sac-cpu": {**_RUN, "agent": {"hidden": 128, "batch_size": 128, "warmup_steps": 1000},
                "eval_every": 5_000, "eval_episodes": 5, "log_every": 1_000, "checkpoint_every": 5_000,
                "buffer_capacity": 200_000},
}


class MLP(nn.Module):
    """`layers` ReLU layers of `hidden` units, then a linear head of `out` units."""

    hidden: int
    layers: int
    out: int

    @nn.compact
    def __call__(self, x):
        for _ in range(self.layers):
            x = nn.relu(nn.Dense(self.hidden)(x))
        return nn.Dense(self.out)(x)


@flax.struct.dataclass
class SACState:
    """All learnable state; `critic` is {"members": [Q1, Q2], ["embed": table]}."""

    actor: dict
    critic: dict
    target_critic: dict
    log_temp: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    temp_opt: optax.OptState
    step: jax.Array
    cfg: SACConfig = flax.struct.field(pytree_node=False)
    cond: rcrl.Conditioning = flax.struct.field(pytree_node=False)
    action_dim: int = flax.struct.field(pytree_node=False)


def _actor_net(cfg: SACConfig, action_dim: int) -> MLP:
    return MLP(cfg.hidden, cfg.layers, 2 * action_dim)  # mean and raw log-std


def _critic_net(cfg: SACConfig) -> MLP:
    return MLP(cfg.hidden, cfg.layers, 1)


@partial(jax.jit, static_argnums=(0, 2))
def _init_params(net, key, input_dim: int):
    return net.init(key, jnp.zeros((1, input_dim)))["params"]


def init_agent(key, obs_dim: int, action_dim: int, cond: rcrl.Conditioning, cfg: SACConfig) -> SACState:
    """Initial state: the twin critics initialized one at a time, the target an exact copy."""
    k_actor, k_critic, k_embed = jax.random.split(key, 3)
    actor = _init_params(_actor_net(cfg, action_dim), k_actor, obs_dim + cond.dim)
    critic = {"members": [_init_params(_critic_net(cfg), k, obs_dim + action_dim + cond.dim)
                          for k in jax.random.split(k_critic, 2)]}
    if cond.kind == "embedding":
        critic["embed"] = rcrl.init_embedding(k_embed, cond)
    log_temp = jnp.log(jnp.asarray(cfg.temp_init, jnp.float32))
    return SACState(actor=actor, critic=critic, target_critic=jax.tree.map(jnp.copy, critic), log_temp=log_temp,
                    actor_opt=optax.adam(cfg.actor_lr).init(actor), critic_opt=optax.adam(cfg.critic_lr).init(critic),
                    temp_opt=optax.adam(cfg.actor_lr).init(log_temp), step=jnp.zeros((), jnp.int32),
                    cfg=cfg, cond=cond, action_dim=action_dim)


def _policy(cfg, action_dim, actor_params, obs, feat, key, deterministic=False):
    """A tanh-Gaussian action and its log-density (None when deterministic)."""
    out = _actor_net(cfg, action_dim).apply({"params": actor_params}, inputs(obs, feat))
    mean, raw = jnp.split(out, 2, axis=-1)
    return squash(mean, bounded_log_std(raw, cfg.log_std_min, cfg.log_std_max), key, deterministic)


def _q(cfg, critic, obs, action, feat):
    """Both critics' values, (2, B)."""
    return ensemble.apply(_critic_net(cfg), critic["members"], inputs(obs, action, feat), mode=cfg.ensemble)[..., 0]


def act(state: SACState, obs, cond, key, deterministic: bool = False):
    """Actions in [-1, 1] for normalized observations (..., obs_dim); `cond` broadcasts over them."""
    return _act(state.actor, state.critic.get("embed"), obs, cond, key, state.cfg, state.cond,
                state.action_dim, deterministic)


@partial(jax.jit, static_argnums=(5, 6, 7, 8))
def _act(actor, table, obs, cond, key, cfg, conditioning, action_dim, deterministic):
    feat = rcrl.features(conditioning, table, cond, obs.shape[:-1])
    return _policy(cfg, action_dim, actor, obs, feat, key, deterministic)[0]


def sac_step(state: SACState, obs, action, reward, next_obs, discount, cond, key):
    """One SAC update on a plain batch: rewards already relabelled, `cond` each row's conditioning."""
    cfg, adim = state.cfg, state.action_dim
    k_next, k_actor = jax.random.split(key)
    feat_of = lambda critic: rcrl.features(state.cond, critic.get("embed"), cond, obs.shape[:-1])  # noqa: E731
    temp = jnp.exp(state.log_temp)

    next_action, next_log_prob = _policy(cfg, adim, state.actor, next_obs, feat_of(state.critic), k_next)
    next_q = _q(cfg, state.target_critic, next_obs, next_action, feat_of(state.target_critic)).min(0)
    target = reward + discount * (next_q - temp * next_log_prob)

    def critic_loss(critic):
        q = _q(cfg, critic, obs, action, feat_of(critic))
        return jnp.mean((q - jax.lax.stop_gradient(target)) ** 2, axis=1).sum(), q.mean()

    (c_loss, q_mean), grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critic)
    updates, critic_opt = optax.adam(cfg.critic_lr).update(grads, state.critic_opt, state.critic)
    critic = optax.apply_updates(state.critic, updates)

    actor_feat = jax.lax.stop_gradient(feat_of(critic))  # the actor never trains the embedding

    def actor_loss(actor):
        pi_action, log_prob = _policy(cfg, adim, actor, obs, actor_feat, k_actor)
        q = _q(cfg, critic, obs, pi_action, actor_feat).min(0)
        return jnp.mean(temp * log_prob - q), -jnp.mean(log_prob)

    (a_loss, entropy), grads = jax.value_and_grad(actor_loss, has_aux=True)(state.actor)
    updates, actor_opt = optax.adam(cfg.actor_lr).update(grads, state.actor_opt, state.actor)
    actor = optax.apply_updates(state.actor, updates)

    target_entropy = -adim
    t_loss, grad = jax.value_and_grad(lambda log_temp: jnp.exp(log_temp) * (entropy - target_entropy))(state.log_temp)
    updates, temp_opt = optax.adam(cfg.actor_lr).update(grad, state.temp_opt, state.log_temp)
    log_temp = optax.apply_updates(state.log_temp, updates)

    new_state = state.replace(
        actor=actor, critic=critic, target_critic=optax.incremental_update(critic, state.target_critic, cfg.tau),
        log_temp=log_temp, actor_opt=actor_opt, critic_opt=critic_opt, temp_opt=temp_opt, step=state.step + 1)
    metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "temperature_loss": t_loss, "entropy": entropy,
               "temperature": jnp.exp(log_temp), "q_mean": q_mean, "reward_mean": reward.mean()}
    return new_state, metrics


def update(state: SACState, batch, reward_scale, key):
    """`sac_step` on a plain batch (`relabel.Transitions`); SAC keeps no reward statistics, so
    `reward_scale` is not read."""
    return sac_step(state, batch["obs"], batch["action"], batch["reward"], batch["next_obs"], batch["discount"],
                    batch["cond"], key)


@register("sac")
class SAC(Agent):
    """The registered backbone: SAC, rewards used as they are (no reward statistics)."""

    config = SACConfig
    presets = PRESETS
    reward_statistics = "none"

    def init(self, key, spaces: Spaces, cond: rcrl.Conditioning, cfg: SACConfig) -> SACState:
        return init_agent(key, spaces.obs_dim, spaces.action_dim, cond, cfg)

    def act(self, state: SACState, obs, cond, key, deterministic: bool = False):
        return act(state, obs, cond, key, deterministic)

    def update(self, state: SACState, batch, reward_scale, key):
        return update(state, batch, reward_scale, key)
