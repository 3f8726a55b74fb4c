"""DrQ-v2 (Yarats et al., 2021) with RCRL conditioning, as pure functions.

From pixels (obs (..., 84, 84, 3 * frames) uint8) a conv encoder (`rcrl_backend.agents.drqv2.conv`) feeds both
networks; from states (obs (..., d)) there is no encoder. Each network has its own trunk
(Linear -> LayerNorm -> tanh, `feature_dim` wide) on [encoder features, conditioning]: the
conditioning (a family's standardized vector, or an embedding row for a finite family) is
concatenated right after the encoder, at the trunk's input. The critic is two Q heads on
[trunk, action] with an MSE loss on n-step targets; the actor is deterministic, tanh(mu), explored
with Gaussian noise whose std follows a linear schedule over updates.

One update does, in the reference's order: random-shift both observations (pixels), encode them
(next_obs without gradient), a critic step (target: clipped noise on the actor's next action, the
minimum of the two target heads), an actor step on the detached features of the same encoder pass
(the encoder is trained by the critic loss only), Polyak averaging of the target heads and trunk.

`DrQv2Config` holds the paper's DrQ-v2+RCRL table (UTD 1, action repeat 2, discount 0.99, 3-step
returns, actor and critic 2 x 256, batch 256 nominal + 256 conditioned, alpha 0.5) and the
reference's remaining values (`cfgs/config.yaml`: lr 1e-4, feature dim 50, tau 0.01, std clip
0.3, 4000 seed frames; `cfgs/task/medium.yaml`: std linear(1.0, 0.1, 500000)). The reference's
hidden width is 1024; the paper's table (and its JAX code base) use 256, which is what `drqv2` has.
"Actor update delay 2" is read as TD3's: the critic trains every update (UTD 1), the actor every
second one (the reference instead runs its whole update every second agent step, `update_every_steps
= 2`, which is UTD 0.5). Rewards are used as they are (no normalization).
"""

from functools import partial
from typing import Literal

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax
from pydantic import Field

from rcrl_backend import rcrl
from rcrl_backend.agents.protocol import Agent, AgentConfig, Spaces, register
from rcrl_backend.agents.drqv2.conv import Encoder, Impl as ConvImpl, random_shift
from rcrl_backend.policy import inputs


class DrQv2Config(AgentConfig):
    """DrQ-v2's hyperparameters; frozen so it can be a static argument of jitted functions."""

    name: Literal["drqv2"] = "drqv2"
    nstep: int = Field(3, ge=1, description="agent steps per return (n-step TD targets)")
    warmup_steps: int = Field(2000, description="transitions collected (random actions) before the "
                              "first update: the reference's 4000 seed frames at action repeat 2")
    feature_dim: int = 50
    hidden_dim: int = 256
    hidden_layers: int = 2
    lr: float = 1e-4
    tau: float = 0.01
    std_init: float = 1.0
    std_final: float = 0.1
    std_steps: int = Field(500_000, gt=0, description="updates over which the exploration std "
                           "falls linearly from std_init to std_final")
    std_clip: float = Field(0.3, description="bound on the noise of target and actor-loss actions")
    actor_update_every: int = Field(2, ge=1, description="the actor trains on every n-th update")
    conv: ConvImpl = Field("auto", description="how the encoder's convolutions run: `xla` "
                            "(lax.conv), `im2col` (cache-sized matrix products, faster on a CPU), `auto` "
                            "(im2col on the CPU backend, xla on any other); same parameters either way")


_RUN = {"action_repeat": 2}
PRESETS: dict[str, dict] = {  # `drqv2`: the paper's; `drqv2-cpu`: thousands of agent steps in minutes
    "drqv2": {**_RUN, "agent": {"nominal_batch": 256, "conditioned_batch": 256}},
    "drqv2-cpu": {**_RUN, "agent": {"nominal_batch": 64, "conditioned_batch": 64, "warmup_steps": 500,
                                    "std_steps": 20_000},
                  "eval_every": 5_000, "eval_episodes": 2, "log_every": 1_000, "checkpoint_every": 5_000,
                  "buffer_capacity": 100_000},
}


@flax.struct.dataclass
class DrQv2State:
    """All learnable state: `critic` is {["encoder"], "net", ["embed"]} (the encoder is trained by
    the critic's loss); `target_critic` is {"net", ["embed"]}, the encoder has no target copy."""

    actor: dict
    critic: dict
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array
    cfg: DrQv2Config = flax.struct.field(pytree_node=False)
    cond: rcrl.Conditioning = flax.struct.field(pytree_node=False)
    action_dim: int = flax.struct.field(pytree_node=False)
    pixels: bool = flax.struct.field(pytree_node=False)


def _dense(features: int) -> nn.Dense:
    """The reference's linear layer: orthogonal weights, zero bias."""
    return nn.Dense(features, kernel_init=nn.initializers.orthogonal(), bias_init=nn.initializers.zeros)


class Trunk(nn.Module):
    """Linear -> LayerNorm -> tanh: the reference's bottleneck from the encoder's features."""

    features: int

    @nn.compact
    def __call__(self, x):
        return jnp.tanh(nn.LayerNorm(epsilon=1e-5)(_dense(self.features)(x)))


class MLP(nn.Module):
    """`layers` ReLU layers of `width`, then a linear output."""

    width: int
    layers: int
    out: int

    @nn.compact
    def __call__(self, x):
        for _ in range(self.layers):
            x = nn.relu(_dense(self.width)(x))
        return _dense(self.out)(x)


class Actor(nn.Module):
    """Deterministic policy: the mean action tanh(mu) in (-1, 1)."""

    feature_dim: int
    width: int
    layers: int
    action_dim: int

    @nn.compact
    def __call__(self, x):
        return jnp.tanh(MLP(self.width, self.layers, self.action_dim)(Trunk(self.feature_dim)(x)))


class Critic(nn.Module):
    """Twin Q heads on one trunk: (q1, q2), each (...,)."""

    feature_dim: int
    width: int
    layers: int

    @nn.compact
    def __call__(self, x, action):
        h = inputs(Trunk(self.feature_dim)(x), action)
        return tuple(MLP(self.width, self.layers, 1)(h)[..., 0] for _ in range(2))


def _actor_net(cfg: DrQv2Config, action_dim: int) -> Actor:
    return Actor(cfg.feature_dim, cfg.hidden_dim, cfg.hidden_layers, action_dim)


def _critic_net(cfg: DrQv2Config) -> Critic:
    return Critic(cfg.feature_dim, cfg.hidden_dim, cfg.hidden_layers)


def _optimizer(cfg: DrQv2Config) -> optax.GradientTransformation:
    return optax.adam(cfg.lr)


def exploration_std(cfg: DrQv2Config, step) -> jax.Array:
    """The reference's `linear(std_init, std_final, std_steps)`, counted in updates."""
    mix = jnp.clip(jnp.asarray(step, jnp.float32) / cfg.std_steps, 0.0, 1.0)
    return (1.0 - mix) * cfg.std_init + mix * cfg.std_final


def encode(encoder, obs, cfg: DrQv2Config) -> jax.Array:
    """Conv features of pixel observations; state observations are their own features."""
    return obs if encoder is None else Encoder(impl=cfg.conv).apply({"params": encoder}, obs)


def init_agent(key, obs_shape: tuple[int, ...], action_dim: int, cond: rcrl.Conditioning,
               cfg: DrQv2Config) -> DrQv2State:
    """Initial state: a conv encoder for (H, W, C) observations, none for flat ones; the target
    critic starts as an exact copy. Networks are initialized one by one and eagerly (no vmapped
    ensemble, see NOTES.md; compiling each init costs more than running it once)."""
    if not cfg.resolved:
        raise ValueError("DrQv2Config.resolve(...) must fill utd and discount")
    if len(obs_shape) not in (1, 3):
        raise ValueError(f"DrQ-v2 reads flat (d,) or image (H, W, C) observations, not {obs_shape}")
    pixels = len(obs_shape) == 3
    k_enc, k_actor, k_critic, k_embed = jax.random.split(key, 4)
    critic = {}
    if pixels:
        critic["encoder"] = Encoder().init(k_enc, jnp.zeros((1,) + tuple(obs_shape), jnp.uint8))["params"]
    repr_dim = jax.eval_shape(lambda o: encode(critic.get("encoder"), o, cfg),
                              jax.ShapeDtypeStruct((1,) + tuple(obs_shape), jnp.uint8 if pixels else jnp.float32))
    x = jnp.zeros((1, repr_dim.shape[-1] + cond.dim))
    actor = _actor_net(cfg, action_dim).init(k_actor, x)["params"]
    critic["net"] = _critic_net(cfg).init(k_critic, x, jnp.zeros((1, action_dim)))["params"]
    if cond.kind == "embedding":
        critic["embed"] = rcrl.init_embedding(k_embed, cond)
    tx = _optimizer(cfg)
    return DrQv2State(
        actor=actor, critic=critic, target_critic=jax.tree.map(jnp.copy, _target_part(critic)),
        actor_opt=tx.init(actor), critic_opt=tx.init(critic), step=jnp.zeros((), jnp.int32),
        cfg=cfg, cond=cond, action_dim=action_dim, pixels=pixels,
    )


def _target_part(critic: dict) -> dict:
    """What the target critic holds: everything but the encoder."""
    return {k: v for k, v in critic.items() if k != "encoder"}


def act(state: DrQv2State, obs, cond, key, deterministic: bool = False):
    """Actions in [-1, 1] for observations (..., *obs_shape); `cond` broadcasts over them. Exploring
    adds N(0, std^2) noise at the scheduled std (unclipped, then the action is clipped to [-1, 1]);
    deterministic acting is the mean action."""
    return _act(state.actor, state.critic.get("encoder"), state.critic.get("embed"), state.step, obs,
                cond, key, state.cfg, state.cond, state.action_dim, deterministic)


@partial(jax.jit, static_argnums=(7, 8, 9, 10))
def _act(actor, encoder, table, step, obs, cond, key, cfg, conditioning, action_dim, deterministic):
    batch_shape = obs.shape[:-1] if encoder is None else obs.shape[:-3]
    feat = rcrl.features(conditioning, table, cond, batch_shape)
    mu = _actor_net(cfg, action_dim).apply({"params": actor}, inputs(encode(encoder, obs, cfg), feat))
    if deterministic:
        return mu
    return jnp.clip(mu + exploration_std(cfg, step) * jax.random.normal(key, mu.shape), -1.0, 1.0)


def _clip_straight_through(x):
    """x clipped to [-1, 1] with the gradient of the identity, the reference's TruncatedNormal clamp."""
    return x + jax.lax.stop_gradient(jnp.clip(x, -1.0, 1.0) - x)


def _drq_step(state: DrQv2State, obs, action, ret, bootstrap, next_obs, cond, key):
    """One DrQ-v2 update on n-step returns `ret` and bootstrap weights (1 - terminated) * g^steps."""
    cfg, tx = state.cfg, _optimizer(state.cfg)
    k_aug, k_aug_next, k_target, k_actor = jax.random.split(key, 4)
    if state.pixels:
        obs, next_obs = random_shift(k_aug, obs), random_shift(k_aug_next, next_obs)
    std = exploration_std(cfg, state.step)
    actor_net, critic_net = _actor_net(cfg, state.action_dim), _critic_net(cfg)
    feat_of = lambda critic: rcrl.features(state.cond, critic.get("embed"), cond, obs.shape[:1])  # noqa: E731
    noisy = lambda mu, k: mu + jnp.clip(std * jax.random.normal(k, mu.shape), -cfg.std_clip, cfg.std_clip)  # noqa: E731

    next_h = jax.lax.stop_gradient(encode(state.critic.get("encoder"), next_obs, cfg))
    next_mu = actor_net.apply({"params": state.actor},
                              inputs(next_h, jax.lax.stop_gradient(feat_of(state.critic))))
    next_action = jnp.clip(noisy(next_mu, k_target), -1.0, 1.0)
    target_q = jnp.minimum(*critic_net.apply({"params": state.target_critic["net"]},
                                             inputs(next_h, feat_of(state.target_critic)), next_action))
    target = ret + bootstrap * target_q

    def critic_loss(params):
        h = encode(params.get("encoder"), obs, cfg)
        q1, q2 = critic_net.apply({"params": params["net"]}, inputs(h, feat_of(params)), action)
        return jnp.mean((q1 - target) ** 2) + jnp.mean((q2 - target) ** 2), (h, q1)

    (c_loss, (h, q1)), grads = jax.value_and_grad(critic_loss, has_aux=True)(state.critic)
    updates, critic_opt = tx.update(grads, state.critic_opt, state.critic)
    critic = optax.apply_updates(state.critic, updates)

    h = jax.lax.stop_gradient(h)  # the actor never trains the encoder (nor the embedding)
    actor_feat = jax.lax.stop_gradient(feat_of(critic))

    def actor_loss(actor_params):
        mu = actor_net.apply({"params": actor_params}, inputs(h, actor_feat))
        pi_action = _clip_straight_through(noisy(mu, k_actor))
        return -jnp.mean(jnp.minimum(*critic_net.apply({"params": critic["net"]}, inputs(h, actor_feat),
                                                       pi_action)))

    def actor_step(_):
        loss, grads = jax.value_and_grad(actor_loss)(state.actor)
        updates, actor_opt = tx.update(grads, state.actor_opt, state.actor)
        return optax.apply_updates(state.actor, updates), actor_opt, loss

    def actor_held(_):
        return state.actor, state.actor_opt, actor_loss(state.actor)

    actor, actor_opt, a_loss = jax.lax.cond(state.step % cfg.actor_update_every == 0, actor_step,
                                            actor_held, None)
    target_critic = optax.incremental_update(_target_part(critic), state.target_critic, cfg.tau)

    new_state = state.replace(actor=actor, critic=critic, target_critic=target_critic, actor_opt=actor_opt,
                              critic_opt=critic_opt, step=state.step + 1)
    metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": q1.mean(), "target_q": target.mean(),
               "exploration_std": std, "return_mean": ret.mean(), "return_min": ret.min(),
               "return_max": ret.max()}
    return new_state, metrics


def update(state: DrQv2State, batch, reward_scale, key):
    """One update on a plain batch (`relabel.Transitions`: n-step returns and their bootstrap
    weights; obs and next_obs uint8 images or normalized state vectors). DrQ-v2 uses rewards as
    they are, so `reward_scale` is not read."""
    return _drq_step(state, batch["obs"], batch["action"], batch["reward"], batch["discount"], batch["next_obs"],
                     batch["cond"], key)


@register("drqv2")
class DrQv2(Agent):
    """The registered backbone: DrQ-v2, rewards used as they are."""

    config = DrQv2Config
    presets = PRESETS
    reward_statistics = "none"
    observations = ("state", "pixels")

    def init(self, key, spaces: Spaces, cond: rcrl.Conditioning, cfg: DrQv2Config) -> DrQv2State:
        return init_agent(key, spaces.obs_shape, spaces.action_dim, cond, cfg)

    def act(self, state: DrQv2State, obs, cond, key, deterministic: bool = False):
        return act(state, obs, cond, key, deterministic)

    def update(self, state: DrQv2State, batch, reward_scale, key):
        return update(state, batch, reward_scale, key)

    def exported(self, state: DrQv2State) -> DrQv2State:
        """The encoder through XLA's convolution: the im2col path splits batches by their size."""
        return state.replace(cfg=state.cfg.model_copy(update={"conv": "xla"}))
