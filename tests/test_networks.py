"""Hyperspherical SimbaV2 layers: unit norms everywhere, and after optimizer steps."""

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rcrl_backend.agents.simbav2.networks import (SPHERE_KERNEL, Actor, Critic, HyperEmbedder, HyperLERPBlock,
                                   Scaler, l2normalize, project_to_sphere)


def init(module, *args):
    """Jitted init: eager flax runs op by op and is slow on CPU."""
    return jax.jit(module.init)(jax.random.key(0), *args)


def init_with_output(module, *args):
    return jax.jit(module.init_with_output)(jax.random.key(0), *args)


def kernels(params):
    paths = jax.tree_util.tree_flatten_with_path(params)[0]
    return [leaf for path, leaf in paths if path[-1].key == SPHERE_KERNEL]


def assert_unit_columns(params):
    found = kernels(params)
    assert found
    for kernel in found:
        np.testing.assert_allclose(jnp.linalg.norm(kernel, axis=-2), 1.0, atol=1e-5)


def test_l2normalize_unit_norm_and_finite_at_zero():
    x = jax.random.normal(jax.random.key(0), (4, 7))
    np.testing.assert_allclose(jnp.linalg.norm(l2normalize(x), axis=-1), 1.0, atol=1e-6)
    assert jnp.all(l2normalize(jnp.zeros((2, 3))) == 0.0)


def test_scaler_starts_at_its_value_with_parameter_at_its_scale():
    module = Scaler(3, value=0.25, scale=0.5)
    params = init(module, jnp.ones(3))
    np.testing.assert_allclose(params["params"]["scaler"], 0.5)
    np.testing.assert_allclose(module.apply(params, jnp.ones(3)), 0.25)


def test_embedder_and_block_outputs_lie_on_the_sphere():
    x = jax.random.normal(jax.random.key(0), (5, 9)) * 10.0
    emb = HyperEmbedder(16, 0.3, 0.3, c_shift=3.0)
    y, _ = init_with_output(emb, x)
    np.testing.assert_allclose(jnp.linalg.norm(y, axis=-1), 1.0, atol=1e-5)
    block = HyperLERPBlock(16, 0.3, 0.3, alpha_init=0.5, alpha_scale=0.25)
    z, _ = init_with_output(block, y)
    np.testing.assert_allclose(jnp.linalg.norm(z, axis=-1), 1.0, atol=1e-5)


def test_shift_constant_keeps_input_scale_information():
    emb = HyperEmbedder(16, 0.3, 0.3, c_shift=3.0)
    x = jnp.ones((1, 4))
    params = init(emb, x)
    apply = jax.jit(emb.apply)
    assert not np.allclose(apply(params, x), apply(params, 5.0 * x), atol=1e-3)


def test_heads_critic_distribution_and_actor_log_std_bounds():
    x = jax.random.normal(jax.random.key(0), (6, 10))
    critic = Critic(width=16, blocks=2, num_atoms=11, c_shift=3.0)
    log_probs, _ = init_with_output(critic, x)
    np.testing.assert_allclose(jnp.exp(log_probs).sum(-1), 1.0, atol=1e-5)
    actor = Actor(width=16, blocks=1, action_dim=3, c_shift=3.0)
    (mean, log_std), _ = init_with_output(actor, x)
    assert mean.shape == log_std.shape == (6, 3)
    assert jnp.all((log_std >= -10.0) & (log_std <= 2.0))


def test_projection_restores_unit_norm_after_an_adam_step_and_leaves_the_rest():
    critic = Critic(width=16, blocks=1, num_atoms=11, c_shift=3.0)
    x = jax.random.normal(jax.random.key(0), (8, 10))
    params = project_to_sphere(init(critic, x)["params"])
    assert_unit_columns(params)
    tx = optax.adam(1e-1)

    @jax.jit
    def step(params):
        grads = jax.grad(lambda p: critic.apply({"params": p}, x)[:, 0].sum())(params)
        updates, _ = tx.update(grads, tx.init(params), params)
        return optax.apply_updates(params, updates)

    stepped = step(params)
    assert not np.allclose(jnp.linalg.norm(kernels(stepped)[0], axis=-2), 1.0, atol=1e-3)
    projected = project_to_sphere(stepped)
    assert_unit_columns(projected)
    for a, b in zip(jax.tree.leaves(stepped), jax.tree.leaves(projected)):
        if a.ndim < 2:
            np.testing.assert_array_equal(a, b)


def test_projection_handles_stacked_kernels():
    stacked = {"layer": {SPHERE_KERNEL: jax.random.normal(jax.random.key(0), (2, 5, 3))}}
    assert_unit_columns(project_to_sphere(stacked))
