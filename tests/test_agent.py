"""SimbaV2 agent: config resolution, init, acting, and the update (learning, determinism, guards)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rewardlang
from rcrl_backend import agents, rcrl, relabel
from rcrl_backend.agents.simbav2 import SimbaV2Config, heuristic_discount, preset
from rcrl_backend.agents.simbav2 import act, init_agent, is_finite
from rcrl_backend.agents.simbav2.networks import SPHERE_KERNEL

SPEC = """
env gym("HalfCheetah-v5")
signal vx = info.x_velocity
signal a  = action
term forward      = vx
term control_cost = sum(a ^ 2)
reward run = sum(1.0 * forward, -0.1 * control_cost)
nominal run
family prc  = perturb(run, loguniform(0.25, 4.0), stratified, size=8)
family cont = perturb(run, loguniform(0.25, 4.0))
"""
OBS, ACT = 5, 2


@pytest.fixture(scope="module")
def compiled():
    return rewardlang.compile(rewardlang.loads(SPEC), seed=0)


def tiny(episodic=False, **overrides):
    cfg = preset("cpu-small", actor_width=16, critic_width=32, batch_size=32, embed_dim=4,
                 **overrides)
    return cfg.resolve(episodic=episodic, action_repeat=2, max_episode_steps=1000, agent_steps=500)


def make_batch(compiled, size, seed=0):
    rng = np.random.default_rng(seed)
    arr = lambda *shape: jnp.asarray(rng.normal(size=shape), jnp.float32)
    return {"obs": arr(size, OBS), "next_obs": arr(size, OBS),
            "action": jnp.tanh(arr(size, ACT)), "terminated": jnp.zeros(size),
            "stored": arr(size, 2, compiled.stored.size)}


class Agent:
    """A config with its jitted update, compiled once per module and shared by tests."""

    def __init__(self, compiled, family=None, **overrides):
        self.family, self.cfg = family, tiny(**overrides)
        self.cond = rcrl.conditioning(family, self.cfg)
        self.update = relabel.make_update(agents.get("simbav2"), compiled, family, self.cfg)
        self.batch = make_batch(compiled, self.cfg.layout.size)
        self.scale = jnp.ones((family.size + 1,) if family and family.size else (1,))

    def init(self, seed=0):
        return init_agent(jax.random.key(seed), OBS, ACT, self.cond, self.cfg)

    def run(self, state, steps, seed=0):
        losses = []
        for i in range(steps):
            state, metrics = self.update(state, self.batch, self.scale, jax.random.key(seed + i))
            losses.append(float(metrics["critic_loss"]))
        return state, metrics, losses


@pytest.fixture(scope="module")
def baseline(compiled):
    return Agent(compiled)


@pytest.fixture(scope="module")
def finite(compiled):
    return Agent(compiled, compiled.family("prc"))


def assert_on_sphere(*trees):
    for path, leaf in jax.tree_util.tree_flatten_with_path(trees)[0]:
        if path[-1].key == SPHERE_KERNEL:
            np.testing.assert_allclose(jnp.linalg.norm(leaf, axis=-2), 1.0, atol=1e-5)


def test_heuristic_discount_and_resolve():
    assert heuristic_discount(500) == pytest.approx(0.99)    # dmc: 1000 steps, repeat 2
    assert heuristic_discount(1000) == pytest.approx(0.995)  # gym: 1000 steps, repeat 1
    assert heuristic_discount(10) == pytest.approx(0.95)
    cfg = preset("simbav2")
    assert not cfg.resolved
    gym = cfg.resolve(episodic=True, action_repeat=1, max_episode_steps=1000, agent_steps=10)
    dmc = cfg.resolve(episodic=False, action_repeat=2, max_episode_steps=1000, agent_steps=10)
    assert (gym.num_critics, gym.utd, gym.discount) == (2, 1, pytest.approx(0.995))
    assert (dmc.num_critics, dmc.utd, dmc.discount) == (1, 2, pytest.approx(0.99))
    assert dmc.lr_decay_steps == 20  # every update of the run
    assert preset("simbav2", utd=3).resolve(episodic=False, action_repeat=2, max_episode_steps=1000,
                                            agent_steps=10).utd == 3
    with pytest.raises(ValueError):
        init_agent(jax.random.key(0), OBS, ACT, rcrl.Conditioning(), cfg)


def test_simbav2_preset_is_the_published_configuration():
    cfg = preset("simbav2")
    assert (cfg.actor_blocks, cfg.actor_width, cfg.critic_blocks, cfg.critic_width) == (1, 128, 2, 512)
    assert (cfg.num_atoms, cfg.v_min, cfg.v_max, cfg.c_shift) == (101, -5.0, 5.0, 3.0)
    assert (cfg.lr_init, cfg.lr_end, cfg.batch_size, cfg.utd, cfg.alpha) == (1e-4, 5e-5, 256, None, 0.5)
    assert preset("simbav2-rcrl-split").layout.size == 512
    assert preset("simbav2-rcrl-split", alpha=1.0).layout.size == 256  # a baseline: SimbaV2's 256
    with pytest.raises(ValueError):
        SimbaV2Config(nominal_batch=256)


def test_the_gpu_preset_is_the_papers_simbav2_rcrl_table():
    from rcrl_backend import config

    cfg = config.build("simbav2", "gpu")
    agent = cfg.agent.resolve(episodic=False, action_repeat=2, max_episode_steps=1000, agent_steps=10)
    assert (agent.nominal_batch, agent.conditioned_batch, agent.alpha, agent.utd) == (256, 256, 0.5, 2)
    assert (agent.critic_width, agent.critic_blocks, agent.actor_width, agent.actor_blocks) == (512, 2, 128, 1)
    assert (agent.num_atoms, agent.v_min, agent.v_max, agent.c_shift) == (101, -5.0, 5.0, 3.0)
    from rcrl_backend.run import STATE_CAPACITY

    assert (cfg.buffer_capacity or STATE_CAPACITY) == 1_000_000 and agent.ensemble == "vmap"


def test_init_target_equals_critic_and_kernels_are_unit_norm(finite):
    state = finite.init()
    assert len(state.critic["members"]) == 1 and state.critic["embed"].shape == (9, 4)
    for a, b in zip(jax.tree.leaves(state.critic), jax.tree.leaves(state.target_critic)):
        np.testing.assert_array_equal(a, b)
    assert_on_sphere(state.actor, state.critic)


def test_act_shapes_bounds_and_deterministic_mode(finite):
    state = finite.init()
    obs = jax.random.normal(jax.random.key(0), (7, OBS))
    sampled = act(state, obs, finite.family.nominal_cond, jax.random.key(1), False)
    assert sampled.shape == (7, ACT) and bool(jnp.all(jnp.abs(sampled) <= 1.0))
    d1 = act(state, obs, 0, jax.random.key(1), True)
    d2 = act(state, obs, jnp.zeros(7, jnp.int32), jax.random.key(2), True)
    np.testing.assert_array_equal(d1, d2)
    assert not np.allclose(d1, act(state, obs, 3, jax.random.key(1), True))
    assert not np.allclose(sampled, d1)


def test_update_reduces_critic_loss_on_a_fixed_batch(baseline):
    state, metrics, losses = baseline.run(baseline.init(), 40)
    assert np.mean(losses[-5:]) < np.mean(losses[:5])
    assert bool(is_finite(state)) and all(np.isfinite(float(v)) for v in metrics.values())
    assert int(state.step) == 40 and float(metrics["nominal_fraction"]) == 1.0


def test_same_seed_gives_identical_results_and_kernels_stay_on_the_sphere(finite):
    outs = [finite.run(finite.init(seed=3), 4, seed=11) for _ in range(2)]
    leaves = [jax.tree.leaves((s.actor, s.critic, s.target_critic, s.log_temp)) for s, _, _ in outs]
    for a, b in zip(*leaves):
        np.testing.assert_array_equal(a, b)
    assert {k: float(v) for k, v in outs[0][1].items()} == {k: float(v) for k, v in outs[1][1].items()}
    assert_on_sphere(outs[0][0].actor, outs[0][0].critic)


def test_embedding_trains_through_the_critic_and_donation_consumes_the_state(finite):
    state = finite.init()
    before = np.asarray(state.critic["embed"])
    after, _, _ = finite.run(state, 1)
    assert not np.allclose(after.critic["embed"], before)
    assert jax.tree.leaves(state.actor)[0].is_deleted()


@pytest.mark.parametrize("family_name,overrides", [
    ("prc", {"episodic": True, "nominal_batch": 16, "conditioned_batch": 16}),
    ("cont", {}),
])
def test_rcrl_variants_update_without_nans(compiled, family_name, overrides):
    agent = Agent(compiled, compiled.family(family_name), **overrides)
    state = agent.init()
    assert len(state.critic["members"]) == agent.cfg.num_critics
    state, metrics, _ = agent.run(state, 2)
    assert bool(is_finite(state)) and all(np.isfinite(float(v)) for v in metrics.values())
    assert 0.0 < float(metrics["nominal_fraction"]) < 1.0


def test_is_finite_flags_a_nan_and_a_foreign_state_is_refused(baseline):
    state = baseline.init()
    assert bool(is_finite(state)) and not bool(is_finite(state.replace(log_temp=jnp.nan)))
    other = init_agent(jax.random.key(0), OBS, ACT, rcrl.Conditioning(), tiny(episodic=True))
    with pytest.raises(ValueError):
        baseline.update(other, baseline.batch, baseline.scale, jax.random.key(0))


def test_tanh_gaussian_log_density_matches_the_change_of_variables():
    from jax.scipy.stats import norm

    from rcrl_backend.policy import squash

    mean, log_std = jnp.array([[0.3, -1.2]]), jnp.array([[-0.5, 0.2]])
    action, log_prob = squash(mean, log_std, jax.random.key(0), False)
    u = jnp.arctanh(action)
    naive = norm.logpdf(u, mean, jnp.exp(log_std)) - jnp.log(1.0 - action**2)
    np.testing.assert_allclose(log_prob, naive.sum(-1), rtol=1e-4)
    np.testing.assert_array_equal(squash(mean, log_std, None, True)[0], jnp.tanh(mean))


def test_a_vmapped_critic_ensemble_trains_like_the_member_by_member_one(compiled):
    """Both modes read and write the same state (a list of members), so a run resumes in either."""
    family = compiled.family("prc")
    loop, vmap = (Agent(compiled, family, episodic=True, ensemble=mode) for mode in ("loop", "vmap"))
    states = [agent.run(agent.init(seed=5), 3, seed=2)[0] for agent in (loop, vmap)]
    assert len(states[1].critic["members"]) == 2
    for a, b in zip(*(jax.tree.leaves((s.actor, s.critic, s.target_critic, s.log_temp)) for s in states)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_the_ensemble_mode_follows_the_device_unless_the_config_names_one():
    from rcrl_backend import ensemble

    assert ensemble.resolve("auto") == ("loop" if jax.default_backend() == "cpu" else "vmap")
    assert (ensemble.resolve("vmap"), ensemble.resolve("loop")) == ("vmap", "loop")
    assert SimbaV2Config().ensemble == "auto" and preset("gpu").ensemble == "vmap"
    with pytest.raises(ValueError):
        SimbaV2Config(ensemble="threads")
