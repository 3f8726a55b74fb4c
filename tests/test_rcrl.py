"""RCRL relabelling and conditioning against the real compiler: mixture, rewards, input shapes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rewardlang
from rcrl_backend import rcrl
from rcrl_backend.agents.simbav2 import SimbaV2Config
from rcrl_backend.relabel import relabeller

SPEC = """
env gym("HalfCheetah-v5")
signal vx = info.x_velocity
signal a  = action
term forward      = vx
term control_cost = sum(a ^ 2)
reward run = sum(1.0 * forward, -0.1 * control_cost)
reward track(v: real in [0.0, 10.0]) = -abs(forward - v) - 0.1 * control_cost
nominal run
family prc   = perturb(run, loguniform(0.25, 4.0), stratified, size=8)
family cont  = perturb(run, loguniform(0.25, 4.0))
family speed = sample(track, v ~ uniform(0.0, 10.0))
"""


@pytest.fixture(scope="module")
def compiled():
    return rewardlang.compile(rewardlang.loads(SPEC), seed=0)


def stored_batch(compiled, batch, repeat=2, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.normal(size=(batch, repeat, compiled.stored.size)), jnp.float32)


def mixture(compiled, family, cfg):
    """`relabel(key, stored, mask=None) -> (reward, cond, is_nominal)` of a one-step batch."""
    relabel = relabeller(compiled, family, cfg.layout, 0.99)

    def run(key, stored, mask=None):
        n = stored.shape[0]
        batch = {"stored": stored, "obs": jnp.zeros((n, 1)), "action": jnp.zeros((n, 1)),
                 "next_obs": jnp.zeros((n, 1)), "terminated": jnp.zeros(n)}
        if mask is not None:
            batch["mask"] = mask
        out = relabel(key, batch)
        return out["reward"], out["cond"], out["is_nominal"]

    return run


@pytest.mark.parametrize("alpha", [0.25, 0.5, 0.75])
def test_nominal_fraction_is_about_alpha(compiled, alpha):
    relabel = jax.jit(mixture(compiled, compiled.family("prc"), SimbaV2Config(alpha=alpha)))
    _, cond, is_nominal = relabel(jax.random.key(1), stored_batch(compiled, 8192))
    assert abs(float(is_nominal.mean()) - alpha) < 0.02
    np.testing.assert_array_equal(np.asarray(cond == 0), np.asarray(is_nominal))


def test_split_batch_is_a_nominal_part_then_a_conditioned_part(compiled):
    cfg = SimbaV2Config(nominal_batch=32, conditioned_batch=64)
    relabel = mixture(compiled, compiled.family("prc"), cfg)
    _, cond, is_nominal = relabel(jax.random.key(0), stored_batch(compiled, 96))
    assert bool(is_nominal[:32].all()) and not bool(is_nominal[32:].any())
    assert bool((cond[32:] >= 1).all())


def test_recomputed_reward_equals_compiled_reward_per_member(compiled):
    family = compiled.family("prc")
    stored = stored_batch(compiled, 256, repeat=3)
    relabel = mixture(compiled, family, SimbaV2Config(alpha=0.5))
    reward, cond, _ = relabel(jax.random.key(2), stored)
    members = family.members[np.asarray(cond)]  # (B, p), row 0 the nominal
    expected = compiled.reward_np(members[:, None, :], np.asarray(stored)).sum(-1)
    np.testing.assert_allclose(reward, expected, rtol=1e-5, atol=1e-6)


def test_nominal_reward_on_known_inputs(compiled):
    # forward 2.0 and cost 3.0 in each of two repeated steps: 2 * (1.0 * 2.0 - 0.1 * 3.0) = 3.4
    stored = jnp.tile(jnp.array([2.0, 3.0]), (4, 2, 1))
    relabel = mixture(compiled, None, SimbaV2Config())
    reward, cond, is_nominal = relabel(jax.random.key(0), stored)
    np.testing.assert_allclose(reward, 3.4, rtol=1e-6)
    assert bool(is_nominal.all()) and bool((cond == 0).all())


def test_alpha_one_is_the_nominal_reward(compiled):
    stored = stored_batch(compiled, 64)
    base = mixture(compiled, None, SimbaV2Config())
    one = mixture(compiled, compiled.family("prc"), SimbaV2Config(alpha=1.0))
    np.testing.assert_array_equal(base(jax.random.key(0), stored)[0], one(jax.random.key(5), stored)[0])


def test_continuous_family_nominal_rows_use_the_nominal_reward_and_vector(compiled):
    family = compiled.family("speed")
    relabel = mixture(compiled, family, SimbaV2Config(alpha=0.5))
    stored = stored_batch(compiled, 128)
    reward, cond, is_nominal = relabel(jax.random.key(3), stored)
    assert cond.shape == (128, family.cond_dim)
    nominal = compiled.reward_np(compiled.nominal_psi, np.asarray(stored)).sum(-1)
    mask = np.asarray(is_nominal)
    np.testing.assert_allclose(np.asarray(reward)[mask], nominal[mask], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(cond)[mask], np.broadcast_to(family.nominal_cond,
                                                                       (mask.sum(), 1)))
    assert not np.allclose(np.asarray(reward)[~mask], nominal[~mask])


def test_conditioning_kinds(compiled):
    cfg = SimbaV2Config()
    assert rcrl.conditioning(None, cfg) == rcrl.Conditioning()
    assert rcrl.conditioning(compiled.family("prc"), SimbaV2Config(alpha=1.0)).kind == "none"
    assert rcrl.conditioning(compiled.family("prc"), SimbaV2Config(no_condition=True)).kind == "none"
    assert rcrl.conditioning(compiled.family("prc"), cfg) == rcrl.Conditioning("embedding", 9, 32)
    cont = compiled.family("cont")
    assert rcrl.conditioning(cont, cfg) == rcrl.Conditioning("vector", dim=cont.cond_dim)


def test_conditioning_features_shapes_and_broadcast(compiled):
    emb = rcrl.Conditioning("embedding", num=9, dim=4)
    table = rcrl.init_embedding(jax.random.key(0), emb)
    assert table.shape == (9, 4)
    assert rcrl.features(emb, table, jnp.arange(5) % 9, (5,)).shape == (5, 4)
    np.testing.assert_array_equal(rcrl.features(emb, table, 0, (3,)), jnp.tile(table[0], (3, 1)))
    vec = rcrl.Conditioning("vector", dim=2)
    assert rcrl.features(vec, None, jnp.zeros((5, 2)), (5,)).shape == (5, 2)
    assert rcrl.features(vec, None, jnp.zeros(2), (3,)).shape == (3, 2)
    assert rcrl.features(rcrl.Conditioning(), None, 0, (5,)) is None


def test_no_condition_still_relabels(compiled):
    cfg = SimbaV2Config(no_condition=True)
    assert rcrl.conditioning(compiled.family("prc"), cfg).kind == "none"
    relabel = mixture(compiled, compiled.family("prc"), cfg)
    _, cond, is_nominal = relabel(jax.random.key(0), stored_batch(compiled, 2048))
    assert abs(float(is_nominal.mean()) - 0.5) < 0.05 and int(cond.max()) > 0


def test_padding_rows_of_a_cut_repeat_add_no_reward(compiled):
    stored = jnp.tile(jnp.array([2.0, 3.0]), (4, 2, 1))
    mask = jnp.array([[1, 1], [1, 0], [1, 0], [1, 1]], jnp.float32)
    relabel = mixture(compiled, None, SimbaV2Config())
    reward, _, _ = relabel(jax.random.key(0), stored, mask)
    np.testing.assert_allclose(reward, [3.4, 1.7, 1.7, 3.4], rtol=1e-6)


def test_relabelling_evaluates_only_the_rewards_the_run_can_select():
    """hopper_hop compiles three rewards; its prc rows select `hop` only, so the trainer's reward
    function is `reward_for(("hop",))`, with the same values on those rows. A finetuning target
    outside the family is selectable too."""
    from rcrl_backend.run import switch_nominal

    hop = rewardlang.compile(rewardlang.load("specs/dmc/hopper_hop.rew"), seed=0)
    family = hop.family("prc")
    assert rcrl.selectable_rewards(hop, family) == ("hop",)
    assert rcrl.reward_function(hop, family) is hop.reward_for(("hop",))
    assert rcrl.selectable_rewards(hop, hop.family("tasks")) == ("hop", "stand")
    target = switch_nominal(hop, "stand_at(h=0.5)")
    assert rcrl.selectable_rewards(target, family) == ("stand_at", "hop")
    stored = np.abs(np.asarray(stored_batch(hop, 64, repeat=1)))
    rows = family.members[np.arange(64) % len(family.members)][:, None, :]
    np.testing.assert_allclose(rcrl.reward_function(hop, family)(jnp.asarray(rows), jnp.asarray(stored)),
                               hop.reward_np(rows, stored), rtol=1e-5)
