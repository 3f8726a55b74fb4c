"""SimbaV2 (hyperspherical SAC with a categorical critic) with RCRL conditioning, as pure functions.

`init_agent` builds the state, `act` samples actions, `update(state, batch, reward_scale, key)`
-> (state, metrics) is one update on a relabelled batch. One update does, in SimbaV2's order: an
actor step against the current critic, a temperature step, a critic step whose target uses the new
actor and temperature, then Polyak averaging of the target critic. Both networks' hyperspherical
kernels are projected back onto the unit sphere after every optimizer step.

`SimbaV2Config` is SimbaV2's published configuration (its repository's `configs/agent/simbaV2.yaml`,
`configs/online_rl.yaml` and `configs/buffer/numpy_uniform.yaml`) plus the RCRL values of the paper's
"SimbaV2+RCRL" table. Three values depend on the run and are filled by `resolve`: clipped double-Q
(only for episodic envs), the discount (the episode-length heuristic) and the learning-rate decay
horizon (the run's total number of updates).
"""

from functools import partial
from typing import Literal

import flax.struct
import jax
import jax.numpy as jnp
import optax
from pydantic import Field

from rcrl_backend import distributional as dist
from rcrl_backend import ensemble, rcrl
from rcrl_backend.policy import inputs, squash
from rcrl_backend.agents.protocol import Agent, AgentConfig, Spaces, register
from rcrl_backend.ensemble import Mode as EnsembleMode
from rcrl_backend.agents.simbav2.networks import Actor, Critic, project_to_sphere


def heuristic_discount(effective_episode_length: float) -> float:
    """SimbaV2's discount heuristic (from TD-MPC2); length = max episode steps / action repeat."""
    horizon = effective_episode_length / 5.0
    return max(min((horizon - 1.0) / horizon, 0.995), 0.95)


class SimbaV2Config(AgentConfig):
    """Everything the agent needs; frozen so it can be a static argument of jitted functions."""

    name: Literal["simbav2"] = "simbav2"
    nstep: Literal[1] = Field(1, description="1-step TD targets (its update reads one agent step)")
    actor_width: int = 128
    actor_blocks: int = 1
    critic_width: int = 512
    critic_blocks: int = 2
    c_shift: float = 3.0
    num_atoms: int = 101
    v_min: float = -5.0
    v_max: float = 5.0
    log_std_min: float = -10.0
    log_std_max: float = 2.0

    lr_init: float = 1e-4
    lr_end: float = 5e-5
    lr_decay_steps: int | None = Field(None, description="total updates of the run (resolve)")
    tau: float = 0.005
    temp_init: float = 0.01
    target_entropy_coef: float = -0.5
    num_critics: Literal[1, 2] | None = Field(None, description="2 = clipped double-Q (resolve)")
    ensemble: EnsembleMode = Field("auto", description="critic members vmapped or one by one; "
                                    "auto: one by one on CPU, vmapped on GPU")
    discount: float | None = Field(None, description="None = heuristic (resolve)")
    utd: int | None = Field(None, ge=1, description="updates per agent step; None = the action "
                            "repeat, as SimbaV2 does (2 on dmc, 1 on gym) (resolve)")

    @property
    def resolved(self) -> bool:
        return None not in (self.lr_decay_steps, self.num_critics, self.discount, self.utd)


    def resolve(self, *, episodic: bool, action_repeat: int, max_episode_steps: int,
                agent_steps: int) -> "SimbaV2Config":
        """Fill the run-dependent values the user left unset; `agent_steps` counts the agent steps
        that run updates (the learning rate decays over all their updates)."""
        fill = lambda value, default: default if value is None else value  # noqa: E731
        utd = fill(self.utd, action_repeat)
        return self.model_copy(
            update={
                "utd": utd,
                "num_critics": fill(self.num_critics, 2 if episodic else 1),
                "discount": fill(self.discount, heuristic_discount(max_episode_steps / action_repeat)),
                "lr_decay_steps": fill(self.lr_decay_steps, max(int(agent_steps * utd), 1)),
            }
        )

    def rescheduled(self) -> "SimbaV2Config":
        return self.model_copy(update={"lr_decay_steps": None})


AGENT_PRESETS: dict[str, dict] = {
    "simbav2": {},
    "cpu-small": {"critic_width": 256, "critic_blocks": 1, "batch_size": 128, "warmup_steps": 1000},
    "simbav2-rcrl-split": {"nominal_batch": 256, "conditioned_batch": 256},
    # the paper's SimbaV2+RCRL table (a 256 nominal + 256 conditioned batch) with the critic
    # ensemble vmapped whatever the device
    "gpu": {"nominal_batch": 256, "conditioned_batch": 256, "ensemble": "vmap"},
}
PRESETS: dict[str, dict] = {  # whole-run presets: `simbav2` the paper's, `cpu-small` minutes on 2 cores
    "simbav2": {"agent": AGENT_PRESETS["simbav2"]},
    "cpu-small": {"agent": AGENT_PRESETS["cpu-small"], "eval_every": 10_000, "log_every": 1_000,
                  "checkpoint_every": 10_000, "buffer_capacity": 200_000},
    "simbav2-rcrl-split": {"agent": AGENT_PRESETS["simbav2-rcrl-split"]},
    "gpu": {"agent": AGENT_PRESETS["gpu"]},
}


def preset(name: str, **overrides) -> SimbaV2Config:
    """A named agent preset with optional field overrides; unknown names raise KeyError."""
    return SimbaV2Config(**{**AGENT_PRESETS[name], **overrides})


@flax.struct.dataclass
class AgentState:
    """All learnable state; `critic` is {"members": [one param tree per Q], ["embed": table]}."""

    actor: dict
    critic: dict
    target_critic: dict
    log_temp: jax.Array
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    temp_opt: optax.OptState
    step: jax.Array
    cfg: SimbaV2Config = flax.struct.field(pytree_node=False)
    cond: rcrl.Conditioning = flax.struct.field(pytree_node=False)
    action_dim: int = flax.struct.field(pytree_node=False)


def _actor_net(cfg: SimbaV2Config, action_dim: int) -> Actor:
    return Actor(cfg.actor_width, cfg.actor_blocks, action_dim, cfg.c_shift,
                 cfg.log_std_min, cfg.log_std_max)


def _critic_net(cfg: SimbaV2Config) -> Critic:
    return Critic(cfg.critic_width, cfg.critic_blocks, cfg.num_atoms, cfg.c_shift)


def _optimizer(cfg: SimbaV2Config) -> optax.GradientTransformation:
    """Adam with SimbaV2's linear learning-rate decay over the whole run."""
    return optax.adam(optax.linear_schedule(cfg.lr_init, cfg.lr_end, cfg.lr_decay_steps))


@partial(jax.jit, static_argnums=(0, 2))
def _init_params(net, key, input_dim: int):
    """One network's parameters, already on the sphere (jitted once per architecture)."""
    return project_to_sphere(net.init(key, jnp.zeros((1, input_dim)))["params"])


def init_agent(key, obs_dim: int, action_dim: int, cond: rcrl.Conditioning,
               cfg: SimbaV2Config) -> AgentState:
    """Initial state. Critic members are initialized one at a time (a jitted init of a vmapped
    orthogonal ensemble hangs XLA on CPU); the target critic starts as an exact copy."""
    if not cfg.resolved:
        raise ValueError("SimbaV2Config.resolve(...) must fill utd, num_critics, discount, lr_decay_steps")
    k_actor, k_critic, k_embed = jax.random.split(key, 3)
    actor = _init_params(_actor_net(cfg, action_dim), k_actor, obs_dim + cond.dim)
    members = [_init_params(_critic_net(cfg), k, obs_dim + action_dim + cond.dim)
               for k in jax.random.split(k_critic, cfg.num_critics)]
    critic = {"members": members}
    if cond.kind == "embedding":
        critic["embed"] = rcrl.init_embedding(k_embed, cond)
    log_temp = jnp.log(jnp.asarray(cfg.temp_init, jnp.float32))
    tx = _optimizer(cfg)
    return AgentState(
        actor=actor, critic=critic, target_critic=jax.tree.map(jnp.copy, critic),
        log_temp=log_temp, actor_opt=tx.init(actor), critic_opt=tx.init(critic),
        temp_opt=tx.init(log_temp), step=jnp.zeros((), jnp.int32),
        cfg=cfg, cond=cond, action_dim=action_dim,
    )


def _policy(state, actor_params, obs, cond_feat, key):
    """A sampled action of the tanh-Gaussian policy and its log-density."""
    net = _actor_net(state.cfg, state.action_dim)
    mean, log_std = net.apply({"params": actor_params}, inputs(obs, cond_feat))
    return squash(mean, log_std, key, False)


def _critic_log_probs(cfg, params, obs, action, cond_feat):
    """Categorical log-probabilities of every member, (E, B, num_atoms), vmapped or one by one
    (`cfg.ensemble`)."""
    return ensemble.apply(_critic_net(cfg), params["members"], inputs(obs, action, cond_feat),
                          mode=cfg.ensemble)


def act(state: AgentState, obs, cond, key, deterministic: bool = False):
    """Actions in [-1, 1] for normalized observations (..., obs_dim); `cond` broadcasts over them
    (an index or a standardized vector; ignored without conditioning). Only the actor's leaves
    (and the embedding table) enter the jitted call, which keeps per-step dispatch cheap."""
    return _act(state.actor, state.critic.get("embed"), obs, cond, key, state.cfg, state.cond,
                state.action_dim, deterministic)


@partial(jax.jit, static_argnums=(5, 6, 7, 8))
def _act(actor, table, obs, cond, key, cfg, conditioning, action_dim, deterministic):
    feat = rcrl.features(conditioning, table, cond, obs.shape[:-1])
    net = _actor_net(cfg, action_dim)
    mean, log_std = net.apply({"params": actor}, inputs(obs, feat))
    return squash(mean, log_std, key, deterministic)[0]


@jax.jit
def is_finite(state: AgentState) -> jax.Array:
    """True when every parameter and optimizer moment is finite (the divergence guard)."""
    leaves = jax.tree.leaves((state.actor, state.critic, state.target_critic, state.log_temp,
                              state.actor_opt, state.critic_opt))
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves if x.dtype.kind == "f"]))


def _sac_step(state: AgentState, obs, action, reward, next_obs, discount, cond, key):
    """One SimbaV2 update on rewards already relabelled and normalized."""
    cfg, tx = state.cfg, _optimizer(state.cfg)
    atoms = dist.support(cfg.v_min, cfg.v_max, cfg.num_atoms)
    k_actor, k_next = jax.random.split(key)
    batch_shape = obs.shape[:-1]
    feat_of = lambda critic: rcrl.features(state.cond, critic.get("embed"), cond, batch_shape)
    actor_feat = jax.lax.stop_gradient(feat_of(state.critic))  # the actor never trains the table
    temp = jnp.exp(state.log_temp)

    def actor_loss(actor_params):
        pi_action, log_prob = _policy(state, actor_params, obs, actor_feat, k_actor)
        q = dist.expected_value(
            _critic_log_probs(cfg, state.critic, obs, pi_action, actor_feat), atoms).min(0)
        return jnp.mean(temp * log_prob - q), (-jnp.mean(log_prob), jnp.mean(q))

    (a_loss, (entropy, q_mean)), grads = jax.value_and_grad(actor_loss, has_aux=True)(state.actor)
    updates, actor_opt = tx.update(grads, state.actor_opt, state.actor)
    actor = project_to_sphere(optax.apply_updates(state.actor, updates))

    target_entropy = cfg.target_entropy_coef * state.action_dim
    temp_loss = lambda log_temp: jnp.exp(log_temp) * (entropy - target_entropy)
    t_loss, grad = jax.value_and_grad(temp_loss)(state.log_temp)
    updates, temp_opt = tx.update(grad, state.temp_opt, state.log_temp)
    log_temp = optax.apply_updates(state.log_temp, updates)

    next_action, next_log_prob = _policy(state, actor, next_obs, actor_feat, k_next)
    next_lp = _critic_log_probs(cfg, state.target_critic, next_obs, next_action,
                                feat_of(state.target_critic))
    pick = jnp.argmin(dist.expected_value(next_lp, atoms), axis=0)  # clipped double-Q
    next_lp = jnp.take_along_axis(next_lp, pick[None, :, None], axis=0)[0]
    target = dist.td_target(next_lp, reward, discount,
                            jnp.exp(log_temp) * next_log_prob, atoms)

    def critic_loss(critic_params):
        lp = _critic_log_probs(cfg, critic_params, obs, action, feat_of(critic_params))
        return jax.vmap(dist.cross_entropy, in_axes=(None, 0))(target, lp).sum()

    c_loss, grads = jax.value_and_grad(critic_loss)(state.critic)
    updates, critic_opt = tx.update(grads, state.critic_opt, state.critic)
    critic = project_to_sphere(optax.apply_updates(state.critic, updates))
    target_critic = optax.incremental_update(critic, state.target_critic, cfg.tau)

    new_state = state.replace(
        actor=actor, critic=critic, target_critic=target_critic, log_temp=log_temp,
        actor_opt=actor_opt, critic_opt=critic_opt, temp_opt=temp_opt, step=state.step + 1)
    metrics = {"actor_loss": a_loss, "critic_loss": c_loss, "temperature_loss": t_loss,
               "temperature": jnp.exp(log_temp), "entropy": entropy, "q_mean": q_mean,
               "reward_mean": reward.mean(), "reward_min": reward.min(),
               "reward_max": reward.max()}
    return new_state, metrics


def update(state: AgentState, batch, reward_scale, key):
    """One update on a plain batch (`relabel.Transitions`: obs and next_obs (B, obs_dim) normalized
    float32, rewards relabelled), each reward divided by its member's statistic."""
    reward = batch["reward"] / reward_scale[batch["scale_row"]]
    return _sac_step(state, batch["obs"], batch["action"], reward, batch["next_obs"], batch["discount"],
                     batch["cond"], key)


@register("simbav2")
class SimbaV2(Agent):
    """The registered backbone: SimbaV2 with one reward statistic per family member."""

    config = SimbaV2Config
    presets = PRESETS
    reward_statistics = "per_member"

    def init(self, key, spaces: Spaces, cond: rcrl.Conditioning, cfg: SimbaV2Config) -> AgentState:
        return init_agent(key, spaces.obs_dim, spaces.action_dim, cond, cfg)

    def act(self, state: AgentState, obs, cond, key, deterministic: bool = False):
        return act(state, obs, cond, key, deterministic)

    def update(self, state: AgentState, batch, reward_scale, key):
        return update(state, batch, reward_scale, key)
