"""Actor-critic network of the maze A2C agent (first-person frames -> policy, value).

Shapes (B batch, S image side, A actions):

* input ``pixels``: uint8 [B, S, S, 3], scaled to [0, 1] inside the module;
* torso: ``len(channels)`` ``SAME``-padded strided convolutions with ReLU, then
  flatten and one ReLU layer of ``mlp_hidden`` units;
* outputs: policy ``logits`` float32 [B, A] and ``value`` float32 [B] (in
  discounted reward units).
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class MazeAgentConfig:
    """Architecture of ``MazeAgentNet``.

    Attributes:
      num_actions: A, size of the discrete action set.
      channels: output channels of each convolution.
      kernels: square kernel side of each convolution.
      strides: stride of each convolution.
      mlp_hidden: units of the dense layer after the torso.
    """

    num_actions: int
    channels: tuple[int, ...] = (16, 32, 32)
    kernels: tuple[int, ...] = (8, 4, 3)
    strides: tuple[int, ...] = (4, 2, 1)
    mlp_hidden: int = 256

    def __post_init__(self) -> None:
        if not len(self.channels) == len(self.kernels) == len(self.strides) >= 1:
            raise ValueError(
                "channels, kernels and strides must have the same non-zero length, got "
                f"{self.channels}, {self.kernels}, {self.strides}"
            )
        if self.num_actions < 1 or self.mlp_hidden < 1:
            raise ValueError("num_actions and mlp_hidden must be >= 1")


class MazeAgentNet(nn.Module):
    """Conv torso + MLP with a policy head and a value head (see module docstring)."""

    config: MazeAgentConfig

    @nn.compact
    def __call__(self, pixels: jax.Array) -> tuple[jax.Array, jax.Array]:
        """uint8 [B, S, S, 3] -> (logits float32 [B, A], value float32 [B])."""
        c = self.config
        x = pixels.astype(jnp.float32) / 255.0
        for features, kernel, stride in zip(c.channels, c.kernels, c.strides, strict=True):
            x = nn.relu(nn.Conv(features, (kernel, kernel), (stride, stride), padding="SAME")(x))
        x = x.reshape(x.shape[0], -1)
        x = nn.relu(nn.Dense(c.mlp_hidden)(x))
        logits = nn.Dense(c.num_actions, name="policy")(x)
        value = nn.Dense(1, name="value")(x)[:, 0]
        return logits, value
