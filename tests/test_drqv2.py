"""DrQ-v2: encoder shapes, random shifts, n-step targets, continuous relabelling, acting, training."""

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rcrl_backend
import rewardlang
from rcrl_backend import agents, config, rcrl, relabel
from rcrl_backend.agents import drqv2
from rcrl_backend.agents.drqv2.conv import Encoder, batch_mesh, conv2d_relu, random_shift
from rcrl_backend.agents.drqv2.conv import resolve as conv_resolve

CARTPOLE = Path(__file__).parent.parent / "specs" / "dmc" / "cartpole_swingup.rew"
LINEAR = """
env gym("HalfCheetah-v5")
signal vx = info.x_velocity
term forward = vx
reward run = forward
nominal run
"""
TINY = {"hidden_dim": 32, "feature_dim": 8, "nominal_batch": 8, "conditioned_batch": 8}


@pytest.fixture(scope="module")
def cartpole():
    return rewardlang.compile(rewardlang.loads(CARTPOLE.read_text()), seed=0)


def tiny(**over):
    cfg = drqv2.DrQv2Config(**{**TINY, **over})
    return cfg.resolve(episodic=False, action_repeat=2, max_episode_steps=1000, agent_steps=100)


def random_batch(compiled, obs_shape, batch, n=3, repeat=2, seed=0):
    """A synthetic n-step batch following the replay's contract (every window complete)."""
    rng = np.random.default_rng(seed)
    if len(obs_shape) == 3:
        obs = rng.integers(0, 256, (2, batch) + obs_shape, dtype=np.uint8)
    else:
        obs = rng.normal(size=(2, batch) + obs_shape).astype(np.float32)
    return {"obs": obs[0], "next_obs": obs[1], "action": rng.uniform(-1, 1, (batch, 1)).astype(np.float32),
            "terminated": np.zeros(batch, np.float32),
            "stored": rng.uniform(0, 1, (batch, n, repeat, compiled.stored.size)).astype(np.float32),
            "mask": np.ones((batch, n, repeat), np.float32), "steps": np.full(batch, n, np.int32)}


def returns(compiled, family, cfg, key, batch):
    """(ret, bootstrap, cond, is_nominal) the relabeller gives a DrQ-v2 batch."""
    n = batch["stored"].shape[0]
    filler = {name: jnp.zeros((n, 1)) for name in ("obs", "action", "next_obs")}
    out = relabel.relabeller(compiled, family, cfg.layout, cfg.discount)(key, {**filler, **batch})
    return out["reward"], out["discount"], out["cond"], out["is_nominal"]


def update_of(compiled, family, cfg, **kw):
    return relabel.make_update(agents.get("drqv2"), compiled, family, cfg, **kw)


def test_drqv2_preset_is_the_papers_table():
    table = config.build("drqv2", "drqv2")
    cfg = table.agent.resolve(episodic=False, action_repeat=2, max_episode_steps=1000, agent_steps=10)
    assert table.action_repeat == 2 and cfg.utd == 1 and cfg.discount == 0.99 and cfg.nstep == 3
    assert (cfg.hidden_dim, cfg.hidden_layers, cfg.feature_dim) == (256, 2, 50)
    assert (cfg.nominal_batch, cfg.conditioned_batch, cfg.alpha) == (256, 256, 0.5)
    assert (cfg.lr, cfg.tau, cfg.std_clip, cfg.actor_update_every) == (1e-4, 0.01, 0.3, 2)
    assert (cfg.std_init, cfg.std_final, cfg.std_steps) == (1.0, 0.1, 500_000)
    assert cfg.model_copy(update={"alpha": 1.0}).layout.size == 256
    assert list(agents.get("drqv2").presets) == ["drqv2", "drqv2-cpu"]
    assert agents.get("drqv2").reward_statistics == "none"


def test_encoder_turns_an_84x84_frame_stack_into_35x35x32_features():
    frames = jnp.zeros((2, 84, 84, 9), jnp.uint8)
    params = Encoder().init(jax.random.key(0), frames)["params"]
    assert Encoder().apply({"params": params}, frames).shape == (2, 35 * 35 * 32)
    assert params["Conv_0"]["kernel"].shape == (3, 3, 9, 32)


@pytest.mark.parametrize("shape, kernel, stride", [
    ((5, 84, 84, 9), (3, 3, 9, 32), 2),   # the encoder's first layer
    ((6, 39, 39, 32), (3, 3, 32, 32), 1),  # its others
    ((7, 10, 11, 3), (3, 2, 3, 5), 2),     # odd sizes: a stride that skips the last row and column
    ((3, 6, 6, 2), (1, 1, 2, 4), 3),
])
def test_im2col_convolution_with_relu_and_its_gradients_equal_xlas(shape, kernel, stride):
    rng = np.random.default_rng(0)
    x, k, b = (jnp.asarray(rng.normal(size=s), jnp.float32) for s in (shape, kernel, kernel[-1:]))
    outs, pullbacks = zip(*(jax.vjp(lambda x, k, b: conv2d_relu(x, k, b, stride, impl), x, k, b)
                            for impl in ("xla", "im2col")))
    np.testing.assert_allclose(outs[1], outs[0], rtol=1e-5, atol=1e-4)
    assert 0.2 < float(jnp.mean(outs[0] > 0)) < 0.8  # both sides of the ReLU are exercised
    dy = jnp.asarray(rng.normal(size=outs[0].shape), jnp.float32)
    for want, got in zip(pullbacks[0](dy), pullbacks[1](dy)):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(want))))


def test_im2col_splits_the_batch_over_the_cpu_devices():
    """The tests run with at least two CPU devices (conftest.py), as the command line does on a
    multi-core machine: a batch of 6 is split, a single sample is not."""
    rng = np.random.default_rng(0)
    x, k, b = (jnp.asarray(rng.normal(size=s), jnp.float32) for s in ((6, 9, 9, 4), (3, 3, 4, 8), (8,)))
    out = conv2d_relu(x, k, b, 1, "im2col")
    assert len(out.sharding.device_set) == batch_mesh(6).size >= 2 and batch_mesh(1) is None
    np.testing.assert_allclose(out, conv2d_relu(x, k, b, 1, "xla"), rtol=1e-5, atol=1e-5)


def test_the_encoders_convolutions_run_either_way_on_the_same_parameters():
    frames = jnp.asarray(np.random.default_rng(0).integers(0, 256, (2, 3, 84, 84, 9)), jnp.uint8)
    params = Encoder(impl="xla").init(jax.random.key(0), frames[0])["params"]
    assert jax.tree.structure(params) == jax.tree.structure(Encoder(impl="im2col").init(jax.random.key(0), frames[0])["params"])
    loss = lambda impl: lambda p: jnp.sum(jnp.sin(Encoder(impl=impl).apply({"params": p}, frames)))  # noqa: E731
    (xla, g_xla), (ours, g_ours) = (jax.value_and_grad(loss(impl))(params) for impl in ("xla", "im2col"))
    np.testing.assert_allclose(ours, xla, rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g_ours), jax.tree.leaves(g_xla)):  # float rounding, amplified by ReLU kinks
        assert float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b)) < 1e-3
    assert conv_resolve("auto") == ("im2col" if jax.default_backend() == "cpu" else "xla")


@pytest.mark.parametrize("obs_shape", [(84, 84, 9), (5,)])
def test_the_trunk_reads_the_encoder_features_then_the_conditioning_vector(obs_shape):
    cond = rcrl.Conditioning("vector", dim=4)
    state = drqv2.init_agent(jax.random.key(0), obs_shape, 1, cond, tiny())
    repr_dim = 35 * 35 * 32 if len(obs_shape) == 3 else obs_shape[0]
    assert ("encoder" in state.critic) == (len(obs_shape) == 3) and "encoder" not in state.target_critic
    for params in (state.actor, state.critic["net"]):
        assert params["Trunk_0"]["Dense_0"]["kernel"].shape == (repr_dim + 4, 8)


def test_random_shift_is_a_crop_of_the_replicate_padded_image():
    images = np.random.default_rng(0).integers(0, 256, (32, 10, 10, 3), dtype=np.uint8)
    shifted = np.asarray(random_shift(jax.random.key(0), jnp.asarray(images)))
    assert shifted.shape == images.shape and shifted.dtype == np.uint8
    padded = np.pad(images, ((0, 0), (4, 4), (4, 4), (0, 0)), mode="edge")
    offsets = set()
    for i in range(len(images)):
        found = [(y, x) for y in range(9) for x in range(9)
                 if np.array_equal(shifted[i], padded[i, y:y + 10, x:x + 10])]
        assert found, f"sample {i} is no crop of its padded image"
        offsets.add(found[0])
    assert len(offsets) > 10  # every sample draws its own shift
    np.testing.assert_array_equal(random_shift(jax.random.key(1), jnp.asarray(images), pad=0), images)


def test_nstep_return_and_bootstrap_match_a_hand_computation():
    """A spec without families stores its nominal reward itself: one value per env step.
    Transition 0: three full steps; 1: terminated in its second step, after one env step of it;
    2: truncated after one step (its last window rows are padding)."""
    compiled = rewardlang.compile(rewardlang.loads(LINEAR), seed=0)
    g = 0.9
    cfg = drqv2.DrQv2Config(discount=g, utd=1)
    rows = np.array([[[1, 1], [2, 2], [3, 3]],
                        [[1, 2], [4, 9], [7, 7]],
                        [[5, 5], [8, 8], [8, 8]]], np.float32)
    assert compiled.stored.size == 1
    mask = np.array([[[1, 1], [1, 1], [1, 1]],
                     [[1, 1], [1, 0], [0, 0]],
                     [[1, 1], [0, 0], [0, 0]]], np.float32)
    batch = {"stored": rows[..., None], "mask": mask, "steps": np.array([3, 2, 1], np.int32),
             "terminated": np.array([0, 1, 0], np.float32)}
    ret, bootstrap, _, is_nominal = returns(compiled, None, cfg, jax.random.key(0), batch)
    expected = [(1 + 1) + g * (2 + 2) + g**2 * (3 + 3), (1 + 2) + g * 4, 5 + 5]
    np.testing.assert_allclose(ret, expected, rtol=1e-6)
    np.testing.assert_allclose(bootstrap, [g**3, 0.0, g], rtol=1e-6)
    assert bool(is_nominal.all())


def test_one_step_batches_are_the_one_step_target(cartpole):
    batch = random_batch(cartpole, (5,), 16, n=1)
    one = {**batch, "stored": batch["stored"][:, 0], "mask": batch["mask"][:, 0]}
    del one["steps"]
    cfg = tiny()
    ret, bootstrap, _, _ = returns(cartpole, None, cfg, jax.random.key(0), one)
    expected = cartpole.reward_np(cartpole.nominal_psi, one["stored"]).sum(-1)
    np.testing.assert_allclose(ret, expected, rtol=1e-5)
    np.testing.assert_allclose(bootstrap, 0.99, rtol=1e-6)


def test_relabelled_return_is_the_compiled_reward_at_each_transitions_psi(cartpole):
    """One psi per transition for its whole window, recovered from its conditioning vector: the
    perturb family's standardized log-perturbation (log 0.25 .. log 4 -> width log 16 / sqrt 12)."""
    family = cartpole.family("cont")
    cfg = tiny(nominal_batch=32, conditioned_batch=32)
    batch = random_batch(cartpole, (5,), 64, seed=3)
    batch["mask"][:5, 2] = 0.0
    batch["steps"][:5] = 2
    ret, _, cond, is_nominal = returns(cartpole, family, cfg, jax.random.key(7), batch)
    cond, is_nominal = np.asarray(cond), np.asarray(is_nominal)
    assert cond.shape == (64, family.cond_dim) and is_nominal[:32].all() and not is_nominal[32:].any()
    np.testing.assert_array_equal(cond[:32], np.broadcast_to(family.nominal_cond, (32, family.cond_dim)))
    psi = np.tile(np.asarray(cartpole.nominal_psi, np.float64), (64, 1))
    psi[:, list(family.slots)] *= np.exp(cond * math.log(16.0) / math.sqrt(12.0))
    rows = cartpole.reward_np(psi[:, None, None, :], batch["stored"].astype(np.float64))
    per_step = (rows * batch["mask"]).sum(-1)
    expected = (per_step * 0.99 ** np.arange(3)).sum(-1)
    np.testing.assert_allclose(ret, expected, rtol=1e-4, atol=1e-6)
    nominal = (cartpole.reward_np(cartpole.nominal_psi, batch["stored"]) * batch["mask"]).sum(-1)
    assert not np.allclose(ret[32:], (nominal[32:] * 0.99 ** np.arange(3)).sum(-1))


def test_updates_lower_the_critic_loss_on_a_fixed_batch(cartpole):
    family = cartpole.family("cont")
    cfg = tiny(lr=1e-3)
    state = drqv2.init_agent(jax.random.key(0), (5,), 1, rcrl.conditioning(family, cfg), cfg)
    update = update_of(cartpole, family, cfg)
    batch = random_batch(cartpole, (5,), cfg.layout.size)
    losses = []
    for i in range(40):
        state, metrics = update(state, batch, jnp.ones(1), jax.random.key(0))
        losses.append(float(metrics["critic_loss"]))
    assert int(state.step) == 40 and float(metrics["nominal_fraction"]) == 0.5
    assert np.mean(losses[-5:]) < 0.5 * losses[0]


def test_a_pixel_update_trains_the_encoder_by_the_critic_and_the_actor_every_second_update(cartpole):
    family = cartpole.family("cont")
    cfg = tiny(nominal_batch=2, conditioned_batch=2)
    state = drqv2.init_agent(jax.random.key(0), (84, 84, 9), 1, rcrl.conditioning(family, cfg), cfg)
    update = update_of(cartpole, family, cfg, donate=False)
    batch = random_batch(cartpole, (84, 84, 9), 4)
    one, _ = update(state, batch, jnp.ones(1), jax.random.key(0))
    two, metrics = update(one, batch, jnp.ones(1), jax.random.key(1))
    changed = lambda a, b: any(not np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))  # noqa: E731
    assert changed(state.critic["encoder"], one.critic["encoder"])
    assert changed(state.actor, one.actor) and not changed(one.actor, two.actor)  # updates 0 and 1
    assert all(np.isfinite(float(v)) for v in metrics.values())


def test_a_finite_family_conditions_through_an_embedding_the_critic_trains(cartpole):
    family = cartpole.family("prc")
    cfg = tiny(embed_dim=4)
    cond = rcrl.conditioning(family, cfg)
    assert cond == rcrl.Conditioning("embedding", num=family.size + 1, dim=4)
    state = drqv2.init_agent(jax.random.key(0), (5,), 1, cond, cfg)
    assert state.actor["Trunk_0"]["Dense_0"]["kernel"].shape == (5 + 4, 8)
    table = np.asarray(state.critic["embed"])
    update = update_of(cartpole, family, cfg)
    state, metrics = update(state, random_batch(cartpole, (5,), cfg.layout.size), jnp.ones(1),
                            jax.random.key(0))
    assert float(metrics["nominal_fraction"]) == 0.5 and "embed" in state.target_critic
    assert not np.array_equal(np.asarray(state.critic["embed"])[0], table[0])  # the nominal's row
    action = drqv2.act(state, jnp.zeros((3, 5)), jnp.array([0, 1, 2]), jax.random.key(1), True)
    assert action.shape == (3, 1)


def test_acting_is_the_mean_action_or_noise_at_the_scheduled_std():
    cfg = tiny(std_init=0.2, std_final=0.1, std_steps=100)
    state = drqv2.init_agent(jax.random.key(0), (5,), 1, rcrl.Conditioning(), cfg)
    obs = jnp.tile(jnp.linspace(-1.0, 1.0, 5), (4000, 1))
    mean = np.asarray(drqv2.act(state, obs, 0, jax.random.key(1), True))
    np.testing.assert_array_equal(mean, drqv2.act(state, obs, 0, jax.random.key(2), True))
    assert np.all(np.abs(mean) < 0.6)  # noise is rarely clipped
    for step, std in ((0, 0.2), (50, 0.15), (100, 0.1), (10_000, 0.1)):
        at = state.replace(step=jnp.asarray(step, jnp.int32))
        noise = np.asarray(drqv2.act(at, obs, 0, jax.random.key(step), False)) - mean
        assert abs(noise.std() - std) < 0.05 * std and abs(noise.mean()) < 0.05 * std


def test_state_drqv2_trains_on_cartpole_swingup_checkpoints_and_resumes(tmp_path):
    spec = CARTPOLE  # ships the continuous family `cont`
    over = {"agent": {**TINY, "warmup_steps": 100}, "max_episode_steps": 200, "eval_episodes": 1,
            "eval_every": 300, "checkpoint_every": 300}
    run = rcrl_backend.train(spec, family="cont", agent="drqv2", preset="drqv2-cpu", steps=300,
                             out=tmp_path / "run", config=over, progress=False)
    assert run.state["env_steps"] == 300 and run.state["updates"] == 150 - 100 + 1
    assert run.config.agent.name == "drqv2" and not run.config.normalize_reward
    train = run.metrics("train")[-1]
    assert train["nominal_fraction"] == 0.5 and np.isfinite(train["critic_loss"])
    assert np.isfinite(run.metrics("eval")[0]["return"])
    run.resume(400, progress=False)
    assert run.state["env_steps"] == 400 and run.state["updates"] == 200 - 100 + 1
