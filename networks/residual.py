"""Residual convolution stacks over a small 2-D board (VQ-VAE style).

Each block is ``x + conv1x1(relu(conv3x3(relu(x))))`` with a ``bottleneck``-wide
3x3 convolution and a ``hidden``-wide 1x1 convolution (the VQ-VAE residual
stack of van den Oord et al. 2017; the VQM paper uses 16 blocks, 256 hiddens,
64 bottleneck hiddens). With ``global_pooling`` each block also adds a dense
projection of the spatially mean-pooled block input, broadcast over the board,
so that information crosses the board in one block (useful for shallow stacks
where the receptive field would not cover the 8x8 board).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp


class ResidualBlock(nn.Module):
    """One residual block on [B, H, W, hidden] features."""

    hidden: int
    bottleneck: int
    global_pooling: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        h = nn.relu(x)
        y = nn.Conv(self.bottleneck, (3, 3), padding="SAME", name="conv3x3")(h)
        if self.global_pooling:
            pooled = jnp.mean(h, axis=(1, 2))  # [B, hidden]
            y = y + nn.Dense(self.bottleneck, name="global")(pooled)[:, None, None, :]
        y = nn.relu(y)
        y = nn.Conv(self.hidden, (1, 1), name="conv1x1")(y)
        return x + y


class ResidualStack(nn.Module):
    """``num_blocks`` residual blocks followed by a ReLU: [B, H, W, hidden] -> same."""

    num_blocks: int
    hidden: int
    bottleneck: int
    global_pooling: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i in range(self.num_blocks):
            x = ResidualBlock(self.hidden, self.bottleneck, self.global_pooling, name=f"block_{i}")(
                x
            )
        return nn.relu(x)
