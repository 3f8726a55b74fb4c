"""DrQ-v2's pixel encoder and random-shift augmentation (Yarats et al., 2021), in JAX, images HWC.

The encoder is four 3x3 convolutions of 32 channels (the first with stride 2, no padding), each
followed by ReLU, on x / 255 - 0.5: an 84 x 84 frame stack becomes 35 x 35 x 32 features.

Each convolution runs one of two ways, with the same parameters and results (to float rounding):
`xla` is `lax.conv_general_dilated`, what a GPU wants (cuDNN); `im2col` lays each output pixel's
3 x 3 receptive field out as a row and multiplies by the kernel as a matrix, a few samples at a
time so that the rows stay in cache, with its own backward pass of the same form (the kernel's
gradient as rows^T @ dy, the input's as the rows of the dilated, padded dy against the flipped
kernel). XLA on a CPU runs its own convolutions, above all their kernel gradients, on one core and
several times slower than its matrix products (benchmarks/README.md, "DrQ-v2 update throughput"),
so `auto` is `im2col` on the CPU backend and `xla` on any other.

The augmentation pads each image by 4 pixels replicating its border and crops it back at a random
offset, drawn per sample and per axis from 0..8. The reference does this with a bilinear
`grid_sample` whose grid points fall exactly on pixel centres of the padded image (its base grid is
the padded image's centres, its shifts whole pixels), so what it samples is this integer crop; here
it is a `dynamic_slice` per sample, on the uint8 image before it is scaled.
"""

from functools import partial
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

PAD = 4
RELU_GAIN = float(np.sqrt(2.0))  # torch's calculate_gain("relu"), the reference's conv init
CHUNK_BYTES = 6 << 20  # rows of receptive fields built at once by `im2col`: a few MiB, cache-sized

Impl = Literal["auto", "xla", "im2col"]


def resolve(impl: Impl) -> Literal["xla", "im2col"]:
    """The implementation `auto` stands for on the default backend (`jax.default_backend()`)."""
    if impl != "auto":
        return impl
    return "im2col" if jax.default_backend() == "cpu" else "xla"


def conv2d(x, kernel, stride: int, impl: Impl = "auto"):
    """VALID 2-d convolution of x (N, H, W, C) with kernel (kh, kw, C, F) at `stride`: (N, H', W', F)."""
    if resolve(impl) == "xla":
        return jax.lax.conv_general_dilated(x, kernel, (stride, stride), "VALID",
                                            dimension_numbers=("NHWC", "HWIO", "NHWC"))
    return _im2col_conv(x, kernel, stride)


def _rows(x, kh: int, kw: int, stride: int, out_h: int, out_w: int):
    """(n, H, W, C) -> (n, out_h, out_w, kh * kw * C): each output pixel's receptive field, in the
    kernel's (kh, kw, C) order."""
    n, _, _, c = x.shape
    taps = [jax.lax.slice(x, (0, i, j, 0), (n, i + stride * (out_h - 1) + 1, j + stride * (out_w - 1) + 1, c),
                          (1, stride, stride, 1))
            for i in range(kh) for j in range(kw)]
    return jnp.concatenate(taps, axis=-1)


def _chunk(batch: int, row_bytes: int) -> int:
    """The largest divisor of `batch` whose samples' rows fit in CHUNK_BYTES (at least 1)."""
    n = max(1, min(batch, CHUNK_BYTES // max(row_bytes, 1)))
    while batch % n:
        n -= 1
    return n


def _chunked(x, row_bytes: int):
    """x (B, ...) as (B / n, n, ...) chunks of n samples, and a function restoring (B, ...)."""
    n = _chunk(x.shape[0], row_bytes)
    return x.reshape((x.shape[0] // n, n) + x.shape[1:]), lambda y: y.reshape((x.shape[0],) + y.shape[2:])


def _correlate(x, kernel, stride: int):
    """The VALID correlation as chunked rows @ kernel matrix."""
    kh, kw, c, f = kernel.shape
    out_h, out_w = (x.shape[1] - kh) // stride + 1, (x.shape[2] - kw) // stride + 1
    chunks, unchunk = _chunked(x, out_h * out_w * kh * kw * c * x.dtype.itemsize)
    matrix = kernel.reshape(kh * kw * c, f)
    return unchunk(jax.lax.map(lambda xc: _rows(xc, kh, kw, stride, out_h, out_w) @ matrix, chunks))


@partial(jax.custom_vjp, nondiff_argnums=(2,))
def _im2col_conv(x, kernel, stride: int):
    return _correlate(x, kernel, stride)


def _im2col_fwd(x, kernel, stride):
    return _correlate(x, kernel, stride), (x, kernel)


def _im2col_bwd(stride, residuals, dy):
    """The kernel's gradient sum_n rows(x)^T dy, accumulated chunk by chunk; the input's gradient
    as the correlation of dy (dilated by the stride, padded by kernel - 1) with the flipped kernel.
    An unused input gradient (the encoder's first layer) is removed by XLA as dead code."""
    x, kernel = residuals
    kh, kw, c, f = kernel.shape
    (_, h, w, _), (out_h, out_w) = x.shape, dy.shape[1:3]
    x_chunks, _ = _chunked(x, out_h * out_w * kh * kw * c * x.dtype.itemsize)
    dy_chunks = dy.reshape(x_chunks.shape[:2] + dy.shape[1:])
    accumulate = lambda acc, xd: (acc + jnp.einsum("nhwk,nhwf->kf", _rows(xd[0], kh, kw, stride, out_h, out_w), xd[1]), None)  # noqa: E731
    d_kernel = jax.lax.scan(accumulate, jnp.zeros((kh * kw * c, f), dy.dtype), (x_chunks, dy_chunks))[0]
    # rows a stride skipped at the far edge get no gradient: pad dy up to the input's extent
    extra_h, extra_w = h - ((out_h - 1) * stride + kh), w - ((out_w - 1) * stride + kw)
    spread = jax.lax.pad(dy, jnp.zeros((), dy.dtype), ((0, 0, 0), (kh - 1, kh - 1 + extra_h, stride - 1),
                                                       (kw - 1, kw - 1 + extra_w, stride - 1), (0, 0, 0)))
    d_x = _correlate(spread, jnp.flip(kernel, (0, 1)).transpose(0, 1, 3, 2), 1)
    return d_x, d_kernel.reshape(kernel.shape)


_im2col_conv.defvjp(_im2col_fwd, _im2col_bwd)


class Conv(nn.Module):
    """A VALID 3 x 3-style convolution with bias; its parameters are named as `nn.Conv`'s
    ("kernel" (kh, kw, C, F), "bias" (F,)), with the same initializers."""

    features: int
    kernel_size: tuple[int, int] = (3, 3)
    stride: int = 1
    impl: Impl = "auto"

    @nn.compact
    def __call__(self, x):
        kernel = self.param("kernel", nn.initializers.orthogonal(RELU_GAIN),
                            self.kernel_size + (x.shape[-1], self.features))
        bias = self.param("bias", nn.initializers.zeros, (self.features,))
        return conv2d(x, kernel, self.stride, self.impl) + bias


class Encoder(nn.Module):
    """Frame stack (..., H, W, C) uint8 -> flat conv features (..., 32 * H' * W')."""

    channels: int = 32
    layers: int = 4
    impl: Impl = "auto"

    @nn.compact
    def __call__(self, obs):
        batch_shape = obs.shape[:-3]
        x = obs.reshape((-1,) + obs.shape[-3:]).astype(jnp.float32) / 255.0 - 0.5
        for i in range(self.layers):
            x = nn.relu(Conv(self.channels, stride=2 if i == 0 else 1, impl=self.impl, name=f"Conv_{i}")(x))
        return x.reshape(batch_shape + (-1,))


def random_shift(key, images, pad: int = PAD):
    """Each image of (B, H, W, C) shifted by its own whole-pixel offset in [-pad, pad] per axis,
    the border replicated; the dtype is kept."""
    batch, height, width, channels = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (batch, 2), 0, 2 * pad + 1)
    crop = lambda image, at: jax.lax.dynamic_slice(image, (at[0], at[1], 0), (height, width, channels))  # noqa: E731
    return jax.vmap(crop)(padded, offsets)
