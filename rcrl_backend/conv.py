"""DrQ-v2's pixel encoder and random-shift augmentation (Yarats et al., 2021), in JAX, images HWC.

The encoder is four 3x3 convolutions of 32 channels (the first with stride 2, no padding), each
followed by ReLU, on x / 255 - 0.5: an 84 x 84 frame stack becomes 35 x 35 x 32 features.

The augmentation pads each image by 4 pixels replicating its border and crops it back at a random
offset, drawn per sample and per axis from 0..8. The reference does this with a bilinear
`grid_sample` whose grid points fall exactly on pixel centres of the padded image (its base grid is
the padded image's centres, its shifts whole pixels), so what it samples is this integer crop; here
it is a `dynamic_slice` per sample, on the uint8 image before it is scaled.
"""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

PAD = 4
RELU_GAIN = float(np.sqrt(2.0))  # torch's calculate_gain("relu"), the reference's conv init


class Encoder(nn.Module):
    """Frame stack (..., H, W, C) uint8 -> flat conv features (..., 32 * H' * W')."""

    channels: int = 32
    layers: int = 4

    @nn.compact
    def __call__(self, obs):
        x = obs.astype(jnp.float32) / 255.0 - 0.5
        for i in range(self.layers):
            x = nn.Conv(self.channels, (3, 3), strides=2 if i == 0 else 1, padding="VALID",
                        kernel_init=nn.initializers.orthogonal(RELU_GAIN), bias_init=nn.initializers.zeros)(x)
            x = nn.relu(x)
        return x.reshape(x.shape[:-3] + (-1,))


def random_shift(key, images, pad: int = PAD):
    """Each image of (B, H, W, C) shifted by its own whole-pixel offset in [-pad, pad] per axis,
    the border replicated; the dtype is kept."""
    batch, height, width, channels = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (batch, 2), 0, 2 * pad + 1)
    crop = lambda image, at: jax.lax.dynamic_slice(image, (at[0], at[1], 0), (height, width, channels))  # noqa: E731
    return jax.vmap(crop)(padded, offsets)
