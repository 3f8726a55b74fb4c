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
so `auto` is `im2col` on the CPU backend and `xla` on any other. `im2col` applies the bias and ReLU
to each chunk while it is in cache, and splits the batch over the CPU devices (`shard_map`): each
runs its share as a program of its own, side by side, where one program's row copies and narrow
products spread over the cores poorly.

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
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from rcrl_backend.devices import cores

PAD = 4
RELU_GAIN = float(np.sqrt(2.0))  # torch's calculate_gain("relu"), the reference's conv init

BATCH = "batch"  # the mesh axis a batch is split along

Impl = Literal["auto", "xla", "im2col"]


def resolve(impl: Impl) -> Literal["xla", "im2col"]:
    """The implementation `auto` stands for on the default backend (`jax.default_backend()`)."""
    if impl != "auto":
        return impl
    return "im2col" if jax.default_backend() == "cpu" else "xla"


def batch_mesh(batch: int) -> Mesh | None:
    """The CPU devices that a batch of `batch` samples is split over (the command line makes one
    per core, `rcrl_backend.cli.configure_jax`): the most that divide it; None for one, or off the CPU."""
    if jax.default_backend() != "cpu":
        return None
    devices = jax.local_devices()
    n = max(d for d in range(1, len(devices) + 1) if batch % d == 0)
    return Mesh(np.array(devices[:n]), (BATCH,)) if n > 1 else None


def conv2d_relu(x, kernel, bias, stride: int, impl: Impl = "auto"):
    """relu(VALID 2-d convolution of x (N, H, W, C) with kernel (kh, kw, C, F) at `stride`, + bias (F,)):
    (N, H', W', F). `im2col` splits the batch over the CPU devices, each running its share."""
    if resolve(impl) == "xla":
        return jax.nn.relu(jax.lax.conv_general_dilated(x, kernel, (stride, stride), "VALID",
                                                        dimension_numbers=("NHWC", "HWIO", "NHWC")) + bias)
    mesh = batch_mesh(x.shape[0])
    if mesh is None:
        return _im2col_conv_relu(x, kernel, bias, stride)

    def share(x, kernel, bias):
        # the parameters made per-device values, so that their gradients are summed over the devices
        kernel, bias = jax.lax.pcast((kernel, bias), BATCH, to="varying")
        return _im2col_conv_relu(x, kernel, bias, stride)

    return jax.shard_map(share, mesh=mesh, in_specs=(PartitionSpec(BATCH), PartitionSpec(), PartitionSpec()),
                         out_specs=PartitionSpec(BATCH))(x, kernel, bias)


def _rows(x, kh: int, kw: int, stride: int, out_h: int, out_w: int):
    """(n, H, W, C) -> (n, out_h, out_w, kh * kw * C): each output pixel's receptive field, in the
    kernel's (kh, kw, C) order."""
    n, _, _, c = x.shape
    taps = [jax.lax.slice(x, (0, i, j, 0), (n, i + stride * (out_h - 1) + 1, j + stride * (out_w - 1) + 1, c),
                          (1, stride, stride, 1))
            for i in range(kh) for j in range(kw)]
    return jnp.concatenate(taps, axis=-1)


def _chunk_bytes() -> int:
    """The rows built at once: 1.5 MiB (within a core's L2) where each CPU device has a core of its
    own, 6 MiB where one device's operations are spread over several cores (the best of 0.75 to 24
    MiB either way on this machine's 2 cores)."""
    return (3 << 19) if jax.local_device_count() >= cores() else (6 << 20)


def _chunk(batch: int, row_bytes: int) -> int:
    """The largest divisor of `batch` whose samples' rows fit in `_chunk_bytes()` (at least 1)."""
    n = max(1, min(batch, _chunk_bytes() // max(row_bytes, 1)))
    while batch % n:
        n -= 1
    return n


def _chunked(x, row_bytes: int):
    """x (B, ...) as (B / n, n, ...) chunks of n samples, and a function restoring (B, ...)."""
    n = _chunk(x.shape[0], row_bytes)
    return x.reshape((x.shape[0] // n, n) + x.shape[1:]), lambda y: y.reshape((x.shape[0],) + y.shape[2:])


def _row_bytes(out_h: int, out_w: int, kernel_shape, itemsize: int) -> int:
    """The size of one sample's rows: out_h x out_w receptive fields of a (kh, kw, C, _) kernel."""
    kh, kw, c, _ = kernel_shape
    return out_h * out_w * kh * kw * c * itemsize


def _correlate(x, kernel, stride: int, epilogue=lambda y: y):
    """The VALID correlation as chunked rows @ kernel matrix, `epilogue` applied to each chunk's
    product while it is in cache."""
    kh, kw, c, f = kernel.shape
    out_h, out_w = (x.shape[1] - kh) // stride + 1, (x.shape[2] - kw) // stride + 1
    chunks, unchunk = _chunked(x, _row_bytes(out_h, out_w, kernel.shape, x.dtype.itemsize))
    matrix = kernel.reshape(kh * kw * c, f)
    return unchunk(jax.lax.map(lambda xc: epilogue(_rows(xc, kh, kw, stride, out_h, out_w) @ matrix), chunks))


@partial(jax.custom_vjp, nondiff_argnums=(3,))
def _im2col_conv_relu(x, kernel, bias, stride: int):
    return _correlate(x, kernel, stride, lambda y: jax.nn.relu(y + bias))


def _im2col_fwd(x, kernel, bias, stride):
    y = _im2col_conv_relu(x, kernel, bias, stride)
    return y, (x, kernel, y)


def _im2col_bwd(stride, residuals, dy):
    """With dz = dy where the output is positive, in one pass over chunks of samples: the kernel's
    gradient sum_n rows(x)^T dz, the bias's sum_n dz, and the input's gradient as the rows of dz
    (dilated by the stride, padded by kernel - 1) against the flipped kernel. An unused input
    gradient (the encoder's first layer) is removed by XLA as dead code."""
    x, kernel, y = residuals
    kh, kw, c, f = kernel.shape
    (_, h, w, _), (out_h, out_w) = x.shape, dy.shape[1:3]
    # rows a stride skipped at the far edge get no gradient: pad dz up to the input's extent
    extra_h, extra_w = h - ((out_h - 1) * stride + kh), w - ((out_w - 1) * stride + kw)
    spread = ((0, 0, 0), (kh - 1, kh - 1 + extra_h, stride - 1), (kw - 1, kw - 1 + extra_w, stride - 1), (0, 0, 0))
    flipped = jnp.flip(kernel, (0, 1)).transpose(0, 1, 3, 2)  # (kh, kw, F, C)

    def chunk_grads(chunk):
        xc, dyc, yc = chunk
        dz = jnp.where(yc > 0, dyc, jnp.zeros((), dy.dtype))
        rows = _rows(xc, kh, kw, stride, out_h, out_w).reshape(-1, kh * kw * c)
        # dz^T rows: the long axis contracted as the leading axis of both, the fast form for XLA's CPU dot
        d_kernel = jax.lax.dot_general(dz.reshape(-1, f), rows, (((0,), (0,)), ((), ())))
        d_x = _rows(jax.lax.pad(dz, jnp.zeros((), dy.dtype), spread), kh, kw, 1, h, w) @ flipped.reshape(-1, c)
        return d_kernel, dz.sum((0, 1, 2)), d_x

    # each chunk builds the rows of x and those of dz (h x w fields of the flipped kernel)
    row_bytes = max(_row_bytes(out_h, out_w, kernel.shape, x.dtype.itemsize),
                    _row_bytes(h, w, flipped.shape, dy.dtype.itemsize))
    (x_chunks, unchunk), (dy_chunks, _), (y_chunks, _) = (_chunked(a, row_bytes) for a in (x, dy, y))
    d_kernel, d_bias, d_x = jax.lax.map(chunk_grads, (x_chunks, dy_chunks, y_chunks))
    return unchunk(d_x), d_kernel.sum(0).T.reshape(kernel.shape), d_bias.sum(0)


_im2col_conv_relu.defvjp(_im2col_fwd, _im2col_bwd)


class Conv(nn.Module):
    """A VALID 3 x 3-style convolution with bias and ReLU; its parameters are named as `nn.Conv`'s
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
        return conv2d_relu(x, kernel, bias, self.stride, self.impl)


class Encoder(nn.Module):
    """Frame stack (..., H, W, C) uint8 -> flat conv features (..., 32 * H' * W')."""

    channels: int = 32
    layers: int = 4
    impl: Impl = "auto"

    @nn.compact
    def __call__(self, obs):
        batch_shape = obs.shape[:-3]
        x = obs.reshape((-1,) + obs.shape[-3:])
        mesh = batch_mesh(x.shape[0]) if resolve(self.impl) == "im2col" else None
        if mesh is not None:  # each device scales its own share of the frames
            x = jax.lax.with_sharding_constraint(x, NamedSharding(mesh, PartitionSpec(BATCH)))
        x = x.astype(jnp.float32) / 255.0 - 0.5
        for i in range(self.layers):
            x = Conv(self.channels, stride=2 if i == 0 else 1, impl=self.impl, name=f"Conv_{i}")(x)
        return x.reshape(batch_shape + (-1,))


def random_shift(key, images, pad: int = PAD):
    """Each image of (B, H, W, C) shifted by its own whole-pixel offset in [-pad, pad] per axis,
    the border replicated; the dtype is kept."""
    batch, height, width, channels = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (batch, 2), 0, 2 * pad + 1)
    crop = lambda image, at: jax.lax.dynamic_slice(image, (at[0], at[1], 0), (height, width, channels))  # noqa: E731
    return jax.vmap(crop)(padded, offsets)
