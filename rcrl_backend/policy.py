"""The tanh-squashed Gaussian policy that the SAC-style backbones share.

An action is tanh(u) with u ~ N(mean, std); its log-density follows from the change of variables,
with log(1 - tanh(u)^2) written stably as 2 (log 2 - u - softplus(-2u)). A few lines of JAX, so no
distribution library is needed (see NOTES.md on distrax).
"""

import jax
import jax.numpy as jnp
import numpy as np

LOG_2 = float(np.log(2.0))


def squash(mean, log_std, key, deterministic: bool):
    """(action in (-1, 1), its log-density); deterministic mode returns tanh(mean) and None, what
    the references' temperature 0 gives."""
    if deterministic:
        return jnp.tanh(mean), None
    noise = jax.random.normal(key, mean.shape)
    u = mean + jnp.exp(log_std) * noise
    log_normal = -0.5 * noise**2 - log_std - 0.5 * np.log(2.0 * np.pi)
    log_det = 2.0 * (LOG_2 - u - jax.nn.softplus(-2.0 * u))
    return jnp.tanh(u), jnp.sum(log_normal - log_det, axis=-1)


def bounded_log_std(raw, log_std_min: float, log_std_max: float):
    """A network's raw output mapped smoothly into [log_std_min, log_std_max] (both references)."""
    return log_std_min + (log_std_max - log_std_min) * 0.5 * (1.0 + jnp.tanh(raw))


def inputs(*parts):
    """The network input: the parts that are present (conditioning may be None), concatenated."""
    return jnp.concatenate([p for p in parts if p is not None], axis=-1)
