"""Family samplers: support, stratification, signs, nominal row, conditioning, determinism."""

import math

import jax
import numpy as np
import pytest

import rewardlang
from rewardlang.loader import loads

SPEC = """
env gym("HalfCheetah-v5")
signal vx = info.x_velocity
signal a  = action
term forward = vx
term cost    = sum(a ^ 2)
param k = 0.1 in [0.01, 1.0]
reward run = sum(1.0 * forward, -0.1 * cost)
reward track(v: real in [0.0, 10.0] = 3.0) = -abs(forward - v) - k * cost
nominal run
family prc    = perturb(run, loguniform(0.25, 4.0), stratified)
family fixed  = perturb(run, loguniform(0.25, 4.0), stratified, size=64)
family plain  = perturb(run, loguniform(0.25, 4.0))
family lnorm  = perturb(run, lognormal(0.5))
family speeds = grid(track, v = 1.0 .. 3.0 step 1.0, k in [0.1, 0.5])
family tasks  = set(run, track(v=2.0))
family cont   = sample(track, v ~ uniform(0.0, 10.0), k ~ loguniform(0.01, 1.0))
"""


@pytest.fixture(scope="module")
def compiled():
    return rewardlang.compile(loads(SPEC), seed=0)


def _coef(c, name):
    return list(c.family(name).slots)


def test_perturb_support_signs_and_cond(compiled):
    fam = compiled.family("prc")
    assert fam.size is None and fam.members is None and fam.cond_dim == 2
    np.testing.assert_array_equal(fam.nominal_cond, np.zeros(2))
    psi, cond = jax.jit(fam.sample, static_argnums=1)(jax.random.PRNGKey(0), 4096)
    psi, cond = np.asarray(psi, np.float64), np.asarray(cond)
    slots = _coef(compiled, "prc")
    delta = psi[:, slots] / compiled.nominal_psi[slots]
    assert (delta >= 0.25 - 1e-6).all() and (delta <= 4.0 + 1e-6).all()
    assert (psi[:, slots[0]] > 0).all() and (psi[:, slots[1]] < 0).all()  # signs kept
    others = [i for i in range(compiled.psi_size) if i not in slots]
    np.testing.assert_array_equal(psi[:, others], np.broadcast_to(compiled.nominal_psi[others],
                                                                  (4096, len(others))))
    # cond is log(delta) standardized over the log-uniform range
    a, b = math.log(0.25), math.log(4.0)
    np.testing.assert_allclose(cond, (np.log(delta) - (a + b) / 2) / ((b - a) / math.sqrt(12)),
                               atol=1e-4)
    assert abs(cond.mean()) < 0.05 and abs(cond.std() - 1) < 0.05


def test_perturb_batches_are_stratified_in_log_space(compiled):
    fam = compiled.family("prc")
    n = 256
    psi, _ = fam.sample(jax.random.PRNGKey(1), n)
    slots = _coef(compiled, "prc")
    delta = np.asarray(psi, np.float64)[:, slots] / compiled.nominal_psi[slots]
    u = (np.log(delta) - math.log(0.25)) / (math.log(4.0) - math.log(0.25))
    for j in range(len(slots)):  # exactly one draw per 1/n stratum, per coefficient
        strata = np.floor(np.clip(u[:, j], 0, 1 - 1e-9) * n).astype(int)
        assert sorted(strata) == list(range(n))
    plain, _ = compiled.family("plain").sample(jax.random.PRNGKey(1), n)
    u_plain = np.log(np.asarray(plain)[:, slots[0]] / compiled.nominal_psi[slots[0]])
    strata = np.floor((u_plain - math.log(0.25)) / math.log(16) * n).astype(int)
    assert len(set(strata)) < n  # without stratification draws collide


def test_lognormal_and_spread(compiled):
    fam = compiled.family("lnorm")
    psi, cond = fam.sample(jax.random.PRNGKey(2), 2000)
    slots = _coef(compiled, "lnorm")
    log_delta = np.log(np.asarray(psi, np.float64)[:, slots] / compiled.nominal_psi[slots])
    np.testing.assert_allclose(np.asarray(cond), log_delta / 0.5, atol=1e-4)
    assert abs(log_delta.std() - 0.5) < 0.02 and abs(log_delta.mean()) < 0.02
    wide = compiled.family("prc", spread=8.0)
    psi, _ = wide.sample(jax.random.PRNGKey(3), 2000)
    delta = np.asarray(psi, np.float64)[:, slots] / compiled.nominal_psi[slots]
    assert delta.min() >= 1 / 8 - 1e-6 and delta.max() <= 8 + 1e-6 and delta.max() > 4.5


def test_finite_perturb_is_drawn_once_per_seed(compiled):
    fam = compiled.family("fixed")
    assert fam.size == 64 and fam.members.shape == (65, compiled.psi_size) and fam.cond_dim == 0
    np.testing.assert_array_equal(fam.members[0], compiled.nominal_psi)
    again = rewardlang.compile(loads(SPEC), seed=0).family("fixed")
    np.testing.assert_array_equal(again.members, fam.members)
    other = compiled.family("fixed", seed=1)
    assert not np.allclose(other.members[1:], fam.members[1:])
    psi, cond = fam.sample(jax.random.PRNGKey(4), 5000)
    cond = np.asarray(cond)
    assert cond.dtype == np.int32 and cond.min() == 1 and cond.max() == 64
    np.testing.assert_array_equal(np.asarray(psi), fam.members[cond])
    slots = _coef(compiled, "fixed")
    delta = fam.members[1:, slots] / compiled.nominal_psi[slots]
    assert (delta > 0).all()


def test_grid_is_a_cartesian_product_in_declared_order(compiled):
    fam = compiled.family("speeds")
    assert fam.size == 6 and fam.kind == "grid"
    assert fam.labels[1:] == [f"track(v={v:g}, k={k:g})" for v in (1, 2, 3) for k in (0.1, 0.5)]
    slot = {s.label: s.index for s in compiled.psi_slots}
    assert list(fam.members[1:, slot["track.v"]]) == [1, 1, 2, 2, 3, 3]
    np.testing.assert_allclose(fam.members[1:, slot["k"]], [0.1, 0.5] * 3, rtol=1e-6)
    assert (fam.members[1:, 0] == 1).all() and fam.members[0, 0] == 0


def test_set_members_and_their_rewards(compiled):
    fam = compiled.family("tasks")
    assert fam.size == 2 and fam.labels == ["nominal", "run", "track(v=2)"]
    rng = np.random.default_rng(0)
    sig = {"vx": rng.normal(size=10), "a": rng.normal(size=(10, 6))}
    stored = compiled.store(sig)
    cost = (sig["a"] ** 2).sum(-1)
    np.testing.assert_allclose(compiled.reward_np(fam.members[2], stored),
                               -abs(sig["vx"] - 2.0) - 0.1 * cost, rtol=1e-5)
    np.testing.assert_allclose(compiled.reward_np(fam.members[1], stored), sig["vx"] - 0.1 * cost,
                               rtol=1e-5)


def test_continuous_sample_support_and_cond(compiled):
    fam = compiled.family("cont")
    assert fam.size is None and fam.cond_dim == 2
    psi, cond = jax.jit(fam.sample, static_argnums=1)(jax.random.PRNGKey(5), 4000)
    psi, cond = np.asarray(psi, np.float64), np.asarray(cond, np.float64)
    slot = {s.label: s.index for s in compiled.psi_slots}
    v, k = psi[:, slot["track.v"]], psi[:, slot["k"]]
    assert v.min() >= 0 and v.max() <= 10 and k.min() >= 0.01 - 1e-7 and k.max() <= 1 + 1e-6
    np.testing.assert_allclose(cond[:, 0], (v - 5) / (10 / math.sqrt(12)), atol=1e-4)
    lo, hi = math.log(0.01), math.log(1.0)
    np.testing.assert_allclose(cond[:, 1], (np.log(k) - (lo + hi) / 2) / ((hi - lo) / math.sqrt(12)),
                               atol=1e-3)
    assert (psi[:, 0] == 1).all()


def test_identical_members_warn_at_check_and_once():
    spec = loads(SPEC.split("family prc")[0] + "family dup = set(track(v=2.0), track(v=2.0))\n")
    assert [w.code for w in spec.warnings] == ["W701"]
    compiled = rewardlang.compile(spec)
    assert [w.code for w in compiled.warnings] == []  # not repeated by compile
    assert compiled.family("dup").size == 2  # a warning keeps the family


@pytest.mark.parametrize("name", ["prc", "fixed", "plain", "lnorm", "speeds", "tasks", "cont"])
def test_every_family_that_checks_samples_finite_psi_and_cond(compiled, name):
    fam = compiled.family(name)
    psi, cond = fam.sample(jax.random.PRNGKey(3), 256)
    assert np.isfinite(np.asarray(psi)).all() and np.isfinite(np.asarray(cond)).all()
    assert np.isfinite(np.asarray(fam.nominal_cond, np.float64)).all()


def test_a_zero_width_perturbation_conditions_on_zero_not_nan(compiled):
    fam = compiled.family("prc", spread=1.0)  # loguniform(1, 1): every Delta is 1
    psi, cond = fam.sample(jax.random.PRNGKey(0), 16)
    assert (np.asarray(cond) == 0).all() and np.isfinite(np.asarray(fam.nominal_cond)).all()
    np.testing.assert_allclose(np.asarray(psi), np.broadcast_to(compiled.nominal_psi, psi.shape), rtol=1e-6)
