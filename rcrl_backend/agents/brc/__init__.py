"""BRC (Nauman et al., 2025, "Bigger, Regularized, Categorical") with RCRL conditioning, as pure functions.

BroNet actor and critic (`rcrl_backend.agents.brc.bronet`), an ensemble of categorical critics on
[-v_max, v_max] whose target is the mean of the members' distributions, SAC's actor and
temperature, AdamW on the networks. One update does, in the reference's order: a critic step
(next actions from the current actor and temperature), Polyak averaging of the target critic, an
actor step against the new critic (its mean Q over members), a temperature step. Tasks and reward
rows are one learned embedding table in the critic, rows scaled to unit norm; the actor reads the
same rows without training them.

Reward normalization is BRC's, one statistic per member (`normalize.ReturnRangeNormalizer`): the
reward of member m is divided by (max|G_m| + temperature * H * |target entropy| / 2) / v_max, with
H = 1 / (1 - discount), so that soft returns stay inside the critic's support.

Relabelling, multi-task batches and ARC are `rcrl_backend.tasks`. `BRCConfig` holds the values of
the reference's `BRC` class and the paper's BRC+RCRL table: UTD 2, action repeat 1, discount 0.99,
critic 2 x 4096 (two blocks), actor 1 x 256, batch 1024 nominal + 1024 conditioned, alpha 0.5.
"""

from functools import partial
from typing import Literal

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
from pydantic import Field

from rcrl_backend import distributional as dist
from rcrl_backend import ensemble, rcrl
from rcrl_backend.policy import squash
from rcrl_backend.agents.protocol import Agent, AgentConfig, Spaces, register
from rcrl_backend.ensemble import Mode as EnsembleMode
from rcrl_backend.agents.brc.bronet import Actor, Critic, task_embedding
from rcrl_backend.normalize import ReturnRangeNormalizer

EPS = 1e-8


class BRCConfig(AgentConfig):
    """BRC's hyperparameters; frozen so it can be a static argument of jitted functions."""

    name: Literal["brc"] = "brc"
    nstep: Literal[1] = Field(1, description="1-step TD targets (its update reads one agent step)")
    batch_size: int = 1024
    actor_width: int = 256
    actor_blocks: int = 1
    critic_width: int = 4096
    critic_blocks: int = 2
    num_critics: int = Field(2, ge=1)
    ensemble: EnsembleMode = Field("auto", description="critic members vmapped or one by one; "
                                    "auto: one by one on CPU, vmapped on GPU")
    num_atoms: int = 101
    v_max: float = 10.0
    log_std_min: float = -10.0
    log_std_max: float = 2.0

    lr: float = 3e-4
    weight_decay: float = Field(1e-4, description="AdamW's, on actor and critic")
    temp_lr: float = 3e-4
    temp_b1: float = 0.5
    temp_init: float = 0.1
    tau: float = 0.005
    target_entropy_coef: float = -0.5
    utd: int | None = Field(None, ge=1, description="updates per agent step; None = 2, BRC's (resolve)")


    def resolve(self, *, episodic: bool, action_repeat: int, max_episode_steps: int,
                agent_steps: int) -> "BRCConfig":
        fill = lambda value, default: default if value is None else value  # noqa: E731
        return self.model_copy(update={"utd": fill(self.utd, 2), "discount": fill(self.discount, 0.99)})


_RUN = {"action_repeat": 1}
PRESETS: dict[str, dict] = {  # `brc`: the paper's; `brc-cpu`: a few thousand env steps in minutes on 2 cores
    "brc": {**_RUN, "agent": {"nominal_batch": 1024, "conditioned_batch": 1024}},
    "brc-cpu": {**_RUN, "agent": {"critic_width": 256, "critic_blocks": 1, "actor_width": 64,
                                  "nominal_batch": 64, "conditioned_batch": 64, "warmup_steps": 1000},
                "eval_every": 5_000, "eval_episodes": 2, "log_every": 1_000, "checkpoint_every": 5_000,
                "buffer_capacity": 100_000},
    # `gpu`: the paper's table, the critic ensemble vmapped whatever the device
    "gpu": {**_RUN, "agent": {"nominal_batch": 1024, "conditioned_batch": 1024, "ensemble": "vmap"}},
}


@flax.struct.dataclass
class BRCState:
    """All learnable state; `critic` is {"members": [one param tree per Q], ["embed": table]}."""

    actor: dict
    critic: dict
    target_critic: dict
    log_temp: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    temp_opt: optax.OptState
    step: jax.Array
    cfg: BRCConfig = flax.struct.field(pytree_node=False)
    cond: rcrl.Conditioning = flax.struct.field(pytree_node=False)
    action_dim: int = flax.struct.field(pytree_node=False)


def _actor_net(cfg: BRCConfig, action_dim: int) -> Actor:
    return Actor(cfg.actor_width, cfg.actor_blocks, action_dim, cfg.log_std_min, cfg.log_std_max)


def _critic_net(cfg: BRCConfig) -> Critic:
    return Critic(cfg.critic_width, cfg.critic_blocks, cfg.num_atoms)


def _net_optimizer(cfg: BRCConfig) -> optax.GradientTransformation:
    return optax.adamw(cfg.lr, weight_decay=cfg.weight_decay)


def _temp_optimizer(cfg: BRCConfig) -> optax.GradientTransformation:
    return optax.adam(cfg.temp_lr, b1=cfg.temp_b1)


@partial(jax.jit, static_argnums=(0, 2))
def _init_params(net, key, input_dim: int):
    """One network's parameters (jitted once per architecture, never vmapped: see NOTES.md)."""
    return net.init(key, jnp.zeros((1, input_dim)))["params"]


def init_agent(key, obs_dim: int, action_dim: int, cond: rcrl.Conditioning, cfg: BRCConfig) -> BRCState:
    """Initial state; critic members one at a time, the target critic an exact copy."""
    if not cfg.resolved:
        raise ValueError("BRCConfig.resolve(...) must fill utd and discount")
    k_actor, k_critic, k_embed = jax.random.split(key, 3)
    actor = _init_params(_actor_net(cfg, action_dim), k_actor, obs_dim + cond.dim)
    members = [_init_params(_critic_net(cfg), k, obs_dim + action_dim + cond.dim)
               for k in jax.random.split(k_critic, cfg.num_critics)]
    critic = {"members": members}
    if cond.kind == "embedding":
        critic["embed"] = rcrl.init_embedding(k_embed, cond)
    log_temp = jnp.log(jnp.asarray(cfg.temp_init, jnp.float32))
    tx = _net_optimizer(cfg)
    return BRCState(
        actor=actor, critic=critic, target_critic=jax.tree.map(jnp.copy, critic), log_temp=log_temp,
        actor_opt=tx.init(actor), critic_opt=tx.init(critic), temp_opt=_temp_optimizer(cfg).init(log_temp),
        step=jnp.zeros((), jnp.int32), cfg=cfg, cond=cond, action_dim=action_dim,
    )


def _features(conditioning: rcrl.Conditioning, table, value, batch_shape):
    """The conditioning input: unit-norm embedding rows (`bronet.task_embedding`: gathered, or a
    small table whole), a standardized vector, or nothing."""
    if conditioning.kind == "embedding":
        return task_embedding(table, jnp.broadcast_to(jnp.asarray(value, jnp.int32), batch_shape))
    return rcrl.features(conditioning, table, value, batch_shape)


def _policy(cfg, action_dim, actor_params, obs, feat, key, deterministic=False):
    mean, log_std = _actor_net(cfg, action_dim).apply({"params": actor_params}, obs, feat)
    return squash(mean, log_std, key, deterministic)


def _critic_probs(cfg, params, obs, action, feat):
    """Each member's log-probabilities (E, B, atoms), vmapped or one by one (`cfg.ensemble`); the
    input parts stay apart (`bronet.InputDense`)."""
    return ensemble.apply(_critic_net(cfg), params["members"], obs, action, feat, mode=cfg.ensemble)


def act(state: BRCState, obs, cond, key, deterministic: bool = False):
    """Actions in [-1, 1] for normalized observations (..., obs_dim); `cond` broadcasts over them."""
    return _act(state.actor, state.critic.get("embed"), obs, cond, key, state.cfg, state.cond,
                state.action_dim, deterministic)


@partial(jax.jit, static_argnums=(5, 6, 7, 8))
def _act(actor, table, obs, cond, key, cfg, conditioning, action_dim, deterministic):
    feat = _features(conditioning, table, cond, obs.shape[:-1])
    return _policy(cfg, action_dim, actor, obs, feat, key, deterministic)[0]


def reward_divisor(cfg: BRCConfig, reward_scale, temperature, action_dim: int):
    """BRC's per-member divisor from max|G| (`ReturnRangeNormalizer.scale`): the entropy bonus a
    return can collect at this temperature is added before mapping onto [-v_max, v_max]; a
    negative scale (normalization off) divides by 1."""
    horizon = 1.0 / (1.0 - cfg.discount)
    target_entropy = cfg.target_entropy_coef * action_dim
    divisor = (reward_scale - temperature * horizon * target_entropy / 2.0) / cfg.v_max
    return jnp.where(reward_scale < 0, 1.0, jnp.maximum(divisor, EPS))


def _brc_step(state: BRCState, obs, action, reward, next_obs, discount, cond, key):
    """One BRC update on rewards already relabelled and normalized."""
    cfg, tx, ttx = state.cfg, _net_optimizer(state.cfg), _temp_optimizer(state.cfg)
    atoms = dist.support(-cfg.v_max, cfg.v_max, cfg.num_atoms)
    k_next, k_actor = jax.random.split(key)
    batch_shape = obs.shape[:-1]
    feat_of = lambda critic: _features(state.cond, critic.get("embed"), cond, batch_shape)  # noqa: E731
    temp = jnp.exp(state.log_temp)

    actor_feat = jax.lax.stop_gradient(feat_of(state.critic))
    next_action, next_log_prob = _policy(cfg, state.action_dim, state.actor, next_obs, actor_feat, k_next)
    next_probs = jnp.exp(_critic_probs(cfg, state.target_critic, next_obs, next_action,
                                       feat_of(state.target_critic))).mean(0)
    target = dist.td_target(jnp.log(jnp.maximum(next_probs, 1e-30)), reward, discount, temp * next_log_prob,
                            atoms)

    def critic_loss(critic_params):
        lp = _critic_probs(cfg, critic_params, obs, action, feat_of(critic_params))
        return jax.vmap(dist.cross_entropy, in_axes=(None, 0))(target, lp).sum()

    c_loss, grads = jax.value_and_grad(critic_loss)(state.critic)
    updates, critic_opt = tx.update(grads, state.critic_opt, state.critic)
    critic = optax.apply_updates(state.critic, updates)
    target_critic = optax.incremental_update(critic, state.target_critic, cfg.tau)

    actor_feat = jax.lax.stop_gradient(feat_of(critic))

    def actor_loss(actor_params):
        pi_action, log_prob = _policy(cfg, state.action_dim, actor_params, obs, actor_feat, k_actor)
        probs = jnp.exp(_critic_probs(cfg, critic, obs, pi_action, actor_feat)).mean(0)
        q = probs @ atoms
        return jnp.mean(temp * log_prob - q), (-jnp.mean(log_prob), jnp.mean(q))

    (a_loss, (entropy, q_mean)), grads = jax.value_and_grad(actor_loss, has_aux=True)(state.actor)
    updates, actor_opt = tx.update(grads, state.actor_opt, state.actor)
    actor = optax.apply_updates(state.actor, updates)

    target_entropy = cfg.target_entropy_coef * state.action_dim
    t_loss, grad = jax.value_and_grad(lambda lt: jnp.exp(lt) * (entropy - target_entropy))(state.log_temp)
    updates, temp_opt = ttx.update(grad, state.temp_opt, state.log_temp)
    log_temp = optax.apply_updates(state.log_temp, updates)

    new_state = state.replace(actor=actor, critic=critic, target_critic=target_critic, log_temp=log_temp,
                              actor_opt=actor_opt, critic_opt=critic_opt, temp_opt=temp_opt,
                              step=state.step + 1)
    metrics = {"actor_loss": a_loss, "critic_loss": c_loss, "temperature_loss": t_loss,
               "temperature": jnp.exp(log_temp), "entropy": entropy, "q_mean": q_mean,
               "reward_mean": reward.mean(), "reward_min": reward.min(), "reward_max": reward.max()}
    return new_state, metrics


def update(state: BRCState, batch, reward_scale, key):
    """One update on a plain batch (`relabel.Transitions`, rows ARC-relabelled), each reward
    divided by its row's temperature-dependent divisor (`reward_divisor` of the return ranges
    `ReturnRangeNormalizer.scale` gives)."""
    divisor = reward_divisor(state.cfg, reward_scale, jnp.exp(state.log_temp), state.action_dim)
    return _brc_step(state, batch["obs"], batch["action"], batch["reward"] / divisor[batch["scale_row"]],
                     batch["next_obs"], batch["discount"], batch["cond"], key)


@register("brc")
class BRC(Agent):
    """The registered backbone: BRC with one return-range statistic per family member."""

    config = BRCConfig
    presets = PRESETS
    reward_statistics = "per_member"
    multitask = True  # --tasks, and ARC over a finite family's rows

    def init(self, key, spaces: Spaces, cond: rcrl.Conditioning, cfg: BRCConfig) -> BRCState:
        return init_agent(key, spaces.obs_dim, spaces.action_dim, cond, cfg)

    def act(self, state: BRCState, obs, cond, key, deterministic: bool = False):
        return act(state, obs, cond, key, deterministic)

    def update(self, state: BRCState, batch, reward_scale, key):
        return update(state, batch, reward_scale, key)

    def reward_normalizer(self, setup) -> ReturnRangeNormalizer:
        """BRC's statistics; without relabelling a task's come from its own env only."""
        members, cfg = len(setup.members), setup.cfg
        pairs = None
        if setup.env_tasks is not None and not rcrl.relabels(setup.family, cfg.agent):
            pairs = np.arange(members)[:, None] == np.asarray(setup.env_tasks)[None, :]
            pairs[0] = True  # the nominal row: over every env
        rewards_of = rcrl.member_rewards(setup.compiled, setup.family, setup.members)
        return ReturnRangeNormalizer(members, cfg.num_envs, cfg.agent.discount, rewards_of,
                                     cfg.normalize_reward, pairs)
