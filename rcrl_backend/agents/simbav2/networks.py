"""SimbaV2 hyperspherical networks (Lee et al., 2025) as flax modules.

Every hidden representation lives on the unit sphere: inputs get a constant shift coordinate and are
l2-normalized, weights are unit-norm along their input axis (re-projected after each optimizer step
by `project_to_sphere`), and learnable `Scaler`s carry the magnitudes that normalization removes.
"""

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from rcrl_backend.policy import bounded_log_std

EPS = 1e-8
SPHERE_KERNEL = "hyper_kernel"


def l2normalize(x: jax.Array, axis: int = -1) -> jax.Array:
    """Project onto the unit sphere along `axis`; the floor keeps zero vectors finite."""
    return x / jnp.maximum(jnp.linalg.norm(x, axis=axis, keepdims=True), EPS)


def project_to_sphere(params):
    """Re-normalize every hyperspherical kernel along its input axis (-2, so stacked ensembles work)."""

    def project(path, leaf):
        is_kernel = getattr(path[-1], "key", None) == SPHERE_KERNEL
        return l2normalize(leaf, axis=-2) if is_kernel else leaf

    return jax.tree_util.tree_map_with_path(project, params)


class Scaler(nn.Module):
    """Per-feature gain starting at `value`, stored as `scale` times a fixed factor so that the
    parameter's magnitude (and with it Adam's relative step) is set by `scale`, not by `value`."""

    dim: int
    value: float
    scale: float

    @nn.compact
    def __call__(self, x):
        gain = self.param("scaler", nn.initializers.constant(self.scale), (self.dim,))
        return gain * (self.value / self.scale) * x


class HyperDense(nn.Module):
    """Bias-free linear map whose columns stay on the unit sphere (orthogonal init, projected)."""

    features: int

    @nn.compact
    def __call__(self, x):
        init = nn.initializers.orthogonal(scale=1.0, column_axis=0)
        kernel = self.param(SPHERE_KERNEL, init, (x.shape[-1], self.features))
        return x @ kernel


class HyperEmbedder(nn.Module):
    """Input layer: append the shift constant so the input's norm survives l2-normalization."""

    width: int
    scaler_init: float
    scaler_scale: float
    c_shift: float

    @nn.compact
    def __call__(self, x):
        shift = jnp.ones_like(x[..., :1]) * self.c_shift  # (no constant shape: exports with a symbolic batch)
        x = l2normalize(jnp.concatenate([x, shift], axis=-1))
        x = Scaler(self.width, self.scaler_init, self.scaler_scale)(HyperDense(self.width)(x))
        return l2normalize(x)


class HyperLERPBlock(nn.Module):
    """Residual block: a 4x-expanded MLP, then a learnable interpolation back onto the sphere."""

    width: int
    scaler_init: float
    scaler_scale: float
    alpha_init: float
    alpha_scale: float
    expansion: int = 4

    @nn.compact
    def __call__(self, x):
        root = math.sqrt(self.expansion)
        h = HyperDense(self.width * self.expansion)(x)
        h = Scaler(self.width * self.expansion, self.scaler_init / root, self.scaler_scale / root)(h)
        h = l2normalize(HyperDense(self.width)(nn.relu(h) + EPS))
        x = x + Scaler(self.width, self.alpha_init, self.alpha_scale)(h - x)
        return l2normalize(x)


class HyperHead(nn.Module):
    """Two hyperspherical linear maps with a unit scaler between them and a free output bias."""

    width: int
    out: int

    @nn.compact
    def __call__(self, x):
        x = Scaler(self.width, 1.0, 1.0)(HyperDense(self.width)(x))
        return HyperDense(self.out)(x) + self.param("bias", nn.initializers.zeros, (self.out,))


class Trunk(nn.Module):
    """Embedder followed by `blocks` LERP blocks, with the reference's scaler/alpha settings."""

    width: int
    blocks: int
    c_shift: float

    @nn.compact
    def __call__(self, x):
        scaler = math.sqrt(2.0 / self.width)
        x = HyperEmbedder(self.width, scaler, scaler, self.c_shift)(x)
        for _ in range(self.blocks):
            x = HyperLERPBlock(
                self.width, scaler, scaler, 1.0 / (self.blocks + 1), 1.0 / math.sqrt(self.width)
            )(x)
        return x


class Actor(nn.Module):
    """Tanh-Gaussian policy: returns the pre-tanh mean and a log-std squashed into its bounds."""

    width: int
    blocks: int
    action_dim: int
    c_shift: float
    log_std_min: float = -10.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, x):
        z = Trunk(self.width, self.blocks, self.c_shift)(x)
        mean = HyperHead(self.width, self.action_dim, name="mean")(z)
        raw = HyperHead(self.width, self.action_dim, name="log_std")(z)
        return mean, bounded_log_std(raw, self.log_std_min, self.log_std_max)


class Critic(nn.Module):
    """Categorical Q-network: log-probabilities over the fixed value atoms."""

    width: int
    blocks: int
    num_atoms: int
    c_shift: float

    @nn.compact
    def __call__(self, x):
        z = Trunk(self.width, self.blocks, self.c_shift)(x)
        return jax.nn.log_softmax(HyperHead(self.width, self.num_atoms)(z), axis=-1)
