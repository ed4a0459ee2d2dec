"""Residual convolution stacks over a small 2-D board.

Two block kinds (``BLOCK_KINDS``):

* ``"bottleneck"`` (VQ-VAE style, van den Oord et al. 2017):
  ``x + conv1x1(relu(conv3x3(relu(x))))`` with a ``bottleneck``-wide 3x3
  convolution and a ``hidden``-wide 1x1 convolution. The VQM paper uses 16
  blocks, 256 hiddens, 64 bottleneck hiddens. Cheap: about
  ``64 * hidden * bottleneck * 10`` multiply-adds per block on an 8x8 board.
* ``"basic"`` (AlphaZero / Leela style): ``x + conv3x3(relu(conv3x3(relu(x))))``
  with both convolutions ``hidden`` wide (``bottleneck`` unused): about
  ``64 * hidden**2 * 18`` multiply-adds per block, the capacity a policy trunk
  needs.

With ``global_pooling`` each block also adds a dense projection of the
spatially mean-pooled block input, broadcast over the board, to the first
convolution's output, so that information crosses the board in one block
(useful for shallow stacks whose receptive field would not cover the board).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

BLOCK_KINDS = ("bottleneck", "basic")


def check_block_kind(kind: str) -> None:
    if kind not in BLOCK_KINDS:
        raise ValueError(f"block kind must be one of {BLOCK_KINDS}, got {kind!r}")


class ResidualBlock(nn.Module):
    """One residual block on [B, H, W, hidden] features (``kind``: see module docstring)."""

    hidden: int
    bottleneck: int
    global_pooling: bool = False
    kind: str = "bottleneck"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        check_block_kind(self.kind)
        inner = self.bottleneck if self.kind == "bottleneck" else self.hidden
        h = nn.relu(x)
        y = nn.Conv(inner, (3, 3), padding="SAME", name="conv3x3")(h)
        if self.global_pooling:
            pooled = jnp.mean(h, axis=(1, 2))  # [B, hidden]
            y = y + nn.Dense(inner, name="global")(pooled)[:, None, None, :]
        y = nn.relu(y)
        if self.kind == "bottleneck":
            y = nn.Conv(self.hidden, (1, 1), name="conv1x1")(y)
        else:
            y = nn.Conv(self.hidden, (3, 3), padding="SAME", name="conv3x3_out")(y)
        return x + y


class ResidualStack(nn.Module):
    """``num_blocks`` residual blocks followed by a ReLU: [B, H, W, hidden] -> same."""

    num_blocks: int
    hidden: int
    bottleneck: int
    global_pooling: bool = False
    kind: str = "bottleneck"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i in range(self.num_blocks):
            x = ResidualBlock(
                self.hidden, self.bottleneck, self.global_pooling, self.kind, name=f"block_{i}"
            )(x)
        return nn.relu(x)
