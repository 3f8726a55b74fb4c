"""Categorical projection (C51), TD target and cross-entropy of the SimbaV2 critic."""

import jax
import jax.numpy as jnp
import numpy as np

from rcrl_backend import distributional as dist


def c51_loop(probs, targets, atoms):
    """The textbook floor/ceil projection, one atom at a time, in float64."""
    out = np.zeros(probs.shape)
    atoms = np.asarray(atoms, np.float64)
    delta = (atoms[-1] - atoms[0]) / (len(atoms) - 1)
    for row in range(probs.shape[0]):
        for p, t in zip(probs[row], np.clip(targets[row], atoms[0], atoms[-1])):
            b = min(max((t - atoms[0]) / delta, 0.0), len(atoms) - 1.0)
            lo, hi = int(np.floor(b)), int(np.ceil(b))
            if lo == hi:
                out[row, lo] += p
            else:
                out[row, lo] += p * (hi - b)
                out[row, hi] += p * (b - lo)
    return out


def test_hand_computed_projection():
    atoms = jnp.array([-1.0, 0.0, 1.0])
    probs = jnp.array([0.2, 0.5, 0.3])
    targets = jnp.array([-0.5, 0.25, 3.0])  # halfway, a quarter past 0, beyond v_max
    np.testing.assert_allclose(dist.project(probs, targets, atoms), [0.1, 0.475, 0.425], atol=1e-6)


def test_matches_floor_ceil_projection_and_conserves_mass():
    atoms = dist.support(-5.0, 5.0, 101)
    rng = np.random.default_rng(0)
    probs = rng.dirichlet(np.ones(101), size=16).astype(np.float32)
    targets = rng.uniform(-7, 7, size=(16, 101)).astype(np.float32)
    targets[:, :5] = np.asarray(atoms[:5])  # some targets exactly on atoms
    out = np.asarray(dist.project(probs, targets, atoms))
    np.testing.assert_allclose(out, c51_loop(probs, targets, np.asarray(atoms)), atol=1e-5)
    np.testing.assert_allclose(out.sum(-1), 1.0, atol=1e-5)


def test_atoms_at_and_beyond_the_bounds_keep_their_mass_at_the_ends():
    atoms = dist.support(-5.0, 5.0, 101)
    onehot = jax.nn.one_hot(0, 101)
    for target, end in [(-5.0, 0), (-9.0, 0), (5.0, 100), (12.0, 100)]:
        out = dist.project(onehot, jnp.full((101,), target), atoms)
        np.testing.assert_allclose(out, jax.nn.one_hot(end, 101), atol=1e-6)


def test_td_target_terminal_transition_is_the_reward():
    atoms = dist.support(-5.0, 5.0, 101)
    next_log_probs = jax.nn.log_softmax(jax.random.normal(jax.random.key(0), (3, 101)))
    reward = jnp.array([0.3, -1.0, 2.0])  # 0.3 = atom 53; -1.0 = atom 40; 2.0 = atom 70
    target = dist.td_target(next_log_probs, reward, jnp.zeros(3), jnp.ones(3), atoms)
    np.testing.assert_allclose(target, jax.nn.one_hot(jnp.array([53, 40, 70]), 101), atol=1e-4)


def test_td_target_shifts_by_discounted_support_minus_entropy_bonus():
    atoms = dist.support(-5.0, 5.0, 101)
    next_log_probs = jnp.log(jax.nn.one_hot(jnp.array([60]), 101) + 1e-30)  # all mass at 1.0
    target = dist.td_target(next_log_probs, jnp.array([0.5]), jnp.array([0.5]),
                            jnp.array([0.2]), atoms)  # 0.5 + 0.5 * (1.0 - 0.2) = 0.9 = atom 59
    assert int(jnp.argmax(target)) == 59 and float(target.max()) > 0.999


def test_cross_entropy_is_smallest_at_the_target():
    target = jnp.array([[0.1, 0.6, 0.3]])
    at_target = dist.cross_entropy(target, jnp.log(target))
    elsewhere = dist.cross_entropy(target, jnp.log(jnp.array([[0.3, 0.4, 0.3]])))
    assert float(at_target) < float(elsewhere)
    np.testing.assert_allclose(dist.expected_value(jnp.log(target), jnp.array([-1.0, 0.0, 1.0])),
                               [0.2], atol=1e-6)
