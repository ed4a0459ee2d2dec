"""Maze state VQVAE: sequences of frame-code grids -> M latents per step -> frame codes.

Stage two of the 3-D maze track (Ozair et al. 2021, DeepMind Lab section): the
frame VQVAE has turned each 64x64 frame into an ``h x w`` grid of codes in
``[0, K_frame)``; this model compresses a sequence of such grids (and the actions
between them) into ``M`` discrete latents per timestep, each from its OWN
codebook (paper: M = 32 codebooks of 512 codes x 64 dims).

Conventions (B batch, T steps, h x w grid, M codebooks):

* ``codes``: int32 [B, T, h, w], frame codes of frames ``x_0 .. x_{T-1}``.
* ``actions``: int32 [B, T], ``actions[:, t]`` is the action taken BEFORE frame
  ``t`` (``a_{t-1}``); ``START = num_actions`` marks "no previous action" (the
  first frame of an episode). Values in ``[0, num_actions]``.

Architecture:

* torso (per step): embed codes -> 3x3 conv -> ``num_downsamples`` stride-2 4x4
  convs -> residual stack -> flatten -> dense ``torso_dim``;
* encoder LSTM over time on ``[torso_t, embed(actions_t)]``. CAUSAL by default:
  latent ``z_t`` sees frames ``x_0..x_t`` (including the step it encodes) and
  actions ``a_{-1}..a_{t-1}``. With ``bidirectional=True`` a backward LSTM also
  lets ``z_t`` see the future frames ``x_{t+1}..x_{T-1}`` of the window;
* dense to ``M * D`` and ``VectorQuantizer`` (``num_codebooks = M``) on the
  ``B * T`` vectors;
* decoder LSTM (always causal) on ``[dense(quantised z_t), embed(actions_t)]``;
* head: dense to a ``h' x w' x hidden`` grid, residual stack, stride-2 4x4
  transposed convs back to ``h x w``, 1x1 conv to ``K_frame`` logits:
  float32 [B, T, h, w, K_frame].

So frame ``x_t`` is reconstructed from ``z_0..z_t`` and ``a_{-1}..a_{t-1}``: the
transition prior (``networks.maze_transformer``) predicts ``z_t`` from the same
past, and sampled latents decode with ``decode_indices``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from networks.residual import ResidualStack
from networks.vector_quantizer import VQ_STATE, VectorQuantizer, VQConfig, VQOutput, lookup


@dataclasses.dataclass(frozen=True)
class MazeStateVQVAEConfig:
    """Architecture of the maze state VQVAE.

    Attributes:
      grid_size: h = w, frame codes per side.
      num_frame_codes: K_frame, the frame VQVAE's codebook size.
      num_actions: real actions; index ``num_actions`` is the START token.
      embed_dim: embedding width of a frame code.
      hidden: channels of the conv torso / head.
      num_res_blocks: residual blocks in the torso and in the head.
      res_bottleneck: 3x3 channels inside a residual block.
      num_downsamples: stride-2 stages (grid ``h / 2**n`` inside the torso).
      torso_dim: per-step feature width after the torso.
      lstm_hidden: width of the encoder and decoder LSTMs.
      bidirectional: encoder also runs backwards in time (sees the future).
      vq: quantiser, ``num_codebooks = M`` latents per step.
    """

    grid_size: int = 16
    num_frame_codes: int = 512
    num_actions: int = 6
    embed_dim: int = 32
    hidden: int = 64
    num_res_blocks: int = 2
    res_bottleneck: int = 32
    num_downsamples: int = 2
    torso_dim: int = 256
    lstm_hidden: int = 256
    bidirectional: bool = False
    vq: VQConfig = VQConfig(num_codebooks=32, num_codes=512, code_dim=64)

    def __post_init__(self):
        if self.num_downsamples < 0 or self.grid_size % (2**self.num_downsamples):
            raise ValueError(
                f"grid_size {self.grid_size} is not divisible by 2**num_downsamples "
                f"(num_downsamples={self.num_downsamples})"
            )

    @property
    def inner_size(self) -> int:
        """Grid side inside the torso / head."""
        return self.grid_size // (2**self.num_downsamples)


def check_code_sequences(codes, grid_size: int, name: str = "codes") -> None:
    """Raises ValueError naming ``name`` unless codes is integer [B, T, h, h]."""
    shape, dtype = tuple(np.shape(codes)), getattr(codes, "dtype", None)
    ok = dtype is not None and np.issubdtype(dtype, np.integer) and len(shape) == 4
    if not ok or shape[2:] != (grid_size, grid_size):
        raise ValueError(
            f"{name}: expected int [B, T, {grid_size}, {grid_size}], got {dtype} {shape}"
        )


def check_actions(actions, batch_steps: tuple[int, int], name: str = "actions") -> None:
    """Raises ValueError naming ``name`` unless actions is integer [B, T] = batch_steps."""
    shape, dtype = tuple(np.shape(actions)), getattr(actions, "dtype", None)
    if dtype is None or not np.issubdtype(dtype, np.integer) or shape != tuple(batch_steps):
        raise ValueError(f"{name}: expected int {list(batch_steps)}, got {dtype} {shape}")


class Torso(nn.Module):
    """Frame codes int [N, h, w] -> features float32 [N, torso_dim]."""

    config: MazeStateVQVAEConfig

    @nn.compact
    def __call__(self, codes: jax.Array) -> jax.Array:
        c = self.config
        x = nn.Embed(c.num_frame_codes, c.embed_dim, name="code_embed")(codes)
        x = nn.relu(nn.Conv(c.hidden, (3, 3), name="conv_in")(x))
        for i in range(c.num_downsamples):
            x = nn.relu(nn.Conv(c.hidden, (4, 4), strides=(2, 2), name=f"down_{i}")(x))
        x = ResidualStack(c.num_res_blocks, c.hidden, c.res_bottleneck, name="stack")(x)
        return nn.relu(nn.Dense(c.torso_dim, name="out")(x.reshape(x.shape[0], -1)))


class Head(nn.Module):
    """Features float32 [N, F] -> frame-code logits float32 [N, h, w, K_frame]."""

    config: MazeStateVQVAEConfig

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = self.config
        s = c.inner_size
        x = nn.Dense(s * s * c.hidden, name="in")(x).reshape(x.shape[0], s, s, c.hidden)
        x = ResidualStack(c.num_res_blocks, c.hidden, c.res_bottleneck, name="stack")(x)
        for i in range(c.num_downsamples):
            x = nn.relu(nn.ConvTranspose(c.hidden, (4, 4), strides=(2, 2), name=f"up_{i}")(x))
        return nn.Conv(c.num_frame_codes, (1, 1), name="logits")(x)


class MazeStateVQVAEOutput(NamedTuple):
    """Outputs of ``MazeStateVQVAE.__call__``.

    Attributes:
      logits: float32 [B, T, h, w, K_frame] frame-code logits.
      indices: int32 [B, T, M] latent codes.
      vq: quantiser output over the ``B * T`` steps (counts [M, K], perplexity
        [M], restarts [M], commitment loss).
    """

    logits: jax.Array
    indices: jax.Array
    vq: VQOutput


class LSTM(nn.Module):
    """LSTM over time: float32 [B, T, F] -> hidden states [B, T, features].

    Explicit parameters and a ``jax.lax.scan`` (``nn.RNN`` needs a newer JAX than
    the pinned one). Gates ``i, f, g, o``; forget-gate bias starts at 1.
    ``reverse=True`` runs from the last step to the first (outputs in time order).
    """

    features: int
    reverse: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        h = self.features
        w_x = self.param("w_x", nn.initializers.lecun_normal(), (x.shape[-1], 4 * h))
        w_h = self.param("w_h", nn.initializers.orthogonal(), (h, 4 * h))
        bias = self.param("bias", lambda _, s: jnp.zeros(s).at[h : 2 * h].set(1.0), (4 * h,))
        gates_x = jnp.swapaxes(x @ w_x + bias, 0, 1)  # [T, B, 4H]

        def cell(carry, gx):
            c, hid = carry
            i, f, g, o = jnp.split(gx + hid @ w_h, 4, -1)
            c = nn.sigmoid(f) * c + nn.sigmoid(i) * jnp.tanh(g)
            hid = nn.sigmoid(o) * jnp.tanh(c)
            return (c, hid), hid

        zeros = jnp.zeros((x.shape[0], h), x.dtype)
        _, hs = jax.lax.scan(cell, (zeros, zeros), gates_x, reverse=self.reverse)
        return jnp.swapaxes(hs, 0, 1)


class MazeStateVQVAE(nn.Module):
    """Torso + encoder LSTM + M-codebook EMA quantiser + decoder LSTM + head.

    Variables: ``params`` and ``vq_state``; training calls need
    ``mutable=["vq_state"]`` and ``rngs={"vq": key}``.
    """

    config: MazeStateVQVAEConfig

    def setup(self):
        c = self.config
        self.torso = Torso(c)
        self.action_embed = nn.Embed(c.num_actions + 1, c.embed_dim)
        self.enc_fwd = LSTM(c.lstm_hidden)
        if c.bidirectional:
            self.enc_bwd = LSTM(c.lstm_hidden, reverse=True)
        self.pre_quant = nn.Dense(c.vq.num_codebooks * c.vq.code_dim)
        self.quantizer = VectorQuantizer(c.vq)
        self.dec_in = nn.Dense(c.lstm_hidden)
        self.dec_lstm = LSTM(c.lstm_hidden)
        self.head = Head(c)

    def _check(self, codes, actions) -> None:
        check_code_sequences(codes, self.config.grid_size)
        check_actions(actions, codes.shape[:2])

    def _encode_z(self, codes: jax.Array, actions: jax.Array) -> jax.Array:
        """Pre-quantisation latents float32 [B, T, M * D]."""
        b, t = codes.shape[:2]
        feats = self.torso(codes.reshape(b * t, *codes.shape[2:])).reshape(b, t, -1)
        x = jnp.concatenate([feats, self.action_embed(actions)], -1)
        h = self.enc_fwd(x)
        if self.config.bidirectional:
            h = jnp.concatenate([h, self.enc_bwd(x)], -1)
        return self.pre_quant(h)

    def _decode(self, quantized: jax.Array, actions: jax.Array) -> jax.Array:
        """Quantised latents float32 [B, T, M, D] -> logits [B, T, h, w, K_frame]."""
        b, t = quantized.shape[:2]
        x = jnp.concatenate(
            [self.dec_in(quantized.reshape(b, t, -1)), self.action_embed(actions)], -1
        )
        h = self.dec_lstm(x)
        logits = self.head(h.reshape(b * t, -1))
        return logits.reshape(b, t, *logits.shape[1:])

    def __call__(
        self, codes: jax.Array, actions: jax.Array, train: bool = False
    ) -> MazeStateVQVAEOutput:
        """Training / evaluation forward of codes [B, T, h, w] and actions [B, T]."""
        self._check(codes, actions)
        b, t = codes.shape[:2]
        m, d = self.config.vq.num_codebooks, self.config.vq.code_dim
        z = self._encode_z(codes, actions)
        vq = self.quantizer(z.reshape(b * t, m, d), train=train)
        logits = self._decode(vq.quantized.reshape(b, t, m, d), actions)
        return MazeStateVQVAEOutput(logits, vq.indices.reshape(b, t, m), vq)

    def encode(self, codes: jax.Array, actions: jax.Array) -> jax.Array:
        """int32 [B, T, M] latents of codes [B, T, h, w] and actions [B, T] (no update)."""
        self._check(codes, actions)
        b, t = codes.shape[:2]
        m, d = self.config.vq.num_codebooks, self.config.vq.code_dim
        z = self._encode_z(codes, actions).reshape(b * t, m, d)
        return self.quantizer(z, train=False).indices.reshape(b, t, m)

    def decode_indices(self, indices: jax.Array, actions: jax.Array) -> jax.Array:
        """Frame-code logits float32 [B, T, h, w, K_frame] of latents int [B, T, M]."""
        m = self.config.vq.num_codebooks
        shape = tuple(np.shape(indices))
        if len(shape) != 3 or shape[2] != m:
            raise ValueError(f"indices: expected int [B, T, {m}], got {shape}")
        check_actions(actions, shape[:2])
        b, t = shape[:2]
        codebook = self.quantizer.variables[VQ_STATE]["codebooks"].codebook  # [M, K, D]
        e = lookup(codebook, indices.reshape(b * t, m).astype(jnp.int32))
        return self._decode(e.reshape(b, t, m, -1), actions)


def code_cross_entropy(logits: jax.Array, codes: jax.Array) -> jax.Array:
    """Mean cross entropy (nats) of logits [..., K] against int codes [...]."""
    logp = jax.nn.log_softmax(logits.astype(jnp.float32), -1)
    return -jnp.mean(jnp.take_along_axis(logp, codes[..., None].astype(jnp.int32), -1))


def code_accuracy(logits: jax.Array, codes: jax.Array) -> jax.Array:
    """Fraction of positions whose argmax logit is the code."""
    return jnp.mean((jnp.argmax(logits, -1) == codes).astype(jnp.float32))
