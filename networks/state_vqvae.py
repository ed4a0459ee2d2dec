"""Conditional state VQVAE for chess: codes for "what the environment did".

``k_{t+1} = f_enc(s_t, a_t, s_{t+1})`` and ``s_{t+1} ~ f_dec(s_t, a_t, k_{t+1})``,
where ``s`` are 72-int observations (``envs.chess.observation``), ``a`` AlphaZero
action indices and ``k`` an M-hot code (one code per codebook). In single-player
chess ``s_{t+1}`` is the player's next observation, after the opponent's reply,
so the code has to capture that reply.

Shapes (B batch):

* inputs: ``obs`` int32 [B, 72], ``action`` int32 [B], ``next_obs`` int32 [B, 72];
* encoder output ``z``: float32 [B, M, D] (spatial mean of a residual stack);
* decoder output: ``square_logits`` float32 [B, 64, 13] and ``field_logits``
  float32 [B, 123] (concatenated per-field logits, ``chess_state.FIELD_SPECS``).

Both stacks add a learned per-square embedding to their input projection: the
encoder pools spatially before quantisation, and without absolute position its
features (and so the code) could not say *where* the reply happened.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from networks import chess_state as cs
from networks.residual import ResidualStack
from networks.vector_quantizer import VQ_STATE, VectorQuantizer, VQConfig, VQOutput, lookup


@dataclasses.dataclass(frozen=True)
class StateVQVAEConfig:
    """Architecture of the state VQVAE.

    Attributes:
      num_blocks: residual blocks per stack (encoder and decoder each).
      hidden: channels of the residual stacks.
      bottleneck: channels of the 3x3 convolution inside each block.
      global_pooling: add the mean-pooled-feature path to each block.
      action_encoding: "plane" (8x8x73 AlphaZero one-hot plus from/to-square
        indicator planes) or "embedding" (a learned vector broadcast over the board).
      latent_channels: channels of the decoder's learned 8x8 map of the latent.
      field_head_hidden: hidden width of the MLP predicting the non-square fields.
      afterstate: also feed the board after the mover's own move
        (``chess_state.afterstate_squares``, a fixed function of s_t and a_t): to
        the decoder, and to the encoder together with s_{t+1} minus it, which is
        non-zero only where the opponent's reply changed the board.
      vq: quantiser hyper-parameters.
    """

    num_blocks: int = 6
    hidden: int = 64
    bottleneck: int = 32
    global_pooling: bool = True
    action_encoding: str = "plane"
    latent_channels: int = 16
    field_head_hidden: int = 128
    afterstate: bool = False
    vq: VQConfig = VQConfig()


def _pos_embedding(module: nn.Module, channels: int) -> jax.Array:
    return module.param(
        "pos_embedding", nn.initializers.normal(0.02), (cs.BOARD_SIZE, cs.BOARD_SIZE, channels)
    )


class _ActionFeatures(nn.Module):
    """action int32 [B] -> (planes [B, 8, 8, C] or None, global [B, hidden] or None)."""

    encoding: str
    hidden: int

    @nn.compact
    def __call__(self, action: jax.Array):
        if self.encoding == "plane":
            return cs.action_planes(action), None
        if self.encoding == "embedding":
            return None, nn.Embed(cs.NUM_ACTIONS, self.hidden, name="embed")(action)
        raise ValueError(f"unknown action_encoding {self.encoding!r}")


class StateEncoder(nn.Module):
    """(s_t, a_t, s_{t+1}) -> pre-quantisation latent z float32 [B, M, D]."""

    config: StateVQVAEConfig

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
        c = self.config
        a_planes, a_global = _ActionFeatures(c.action_encoding, c.hidden, name="action")(action)
        planes = [cs.board_planes(obs), cs.board_planes(next_obs)]
        if c.afterstate:
            after = cs.square_planes(cs.afterstate_squares(obs[:, : cs.NUM_SQUARES], action))
            planes += [after, planes[1] - after]
        if a_planes is not None:
            planes.append(a_planes)
        h = nn.Conv(c.hidden, (1, 1), name="input_proj")(jnp.concatenate(planes, -1))
        fields = jnp.concatenate([cs.field_features(obs), cs.field_features(next_obs)], -1)
        g = nn.Dense(c.hidden, name="fields_proj")(fields)
        if a_global is not None:
            g = g + a_global
        h = h + g[:, None, None, :] + _pos_embedding(self, c.hidden)
        h = ResidualStack(c.num_blocks, c.hidden, c.bottleneck, c.global_pooling, name="stack")(h)
        m, d = c.vq.num_codebooks, c.vq.code_dim
        h = nn.Conv(m * d, (1, 1), name="pre_quant")(h)
        return jnp.mean(h, axis=(1, 2)).reshape(-1, m, d)


class StateDecoder(nn.Module):
    """(s_t, a_t, quantised latent [B, M, D]) -> (square_logits, field_logits)."""

    config: StateVQVAEConfig

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array, latent: jax.Array):
        c = self.config
        b = obs.shape[0]
        flat = latent.reshape(b, -1)
        a_planes, a_global = _ActionFeatures(c.action_encoding, c.hidden, name="action")(action)
        latent_map = nn.Dense(cs.NUM_SQUARES * c.latent_channels, name="latent_map")(flat)
        latent_map = latent_map.reshape(b, cs.BOARD_SIZE, cs.BOARD_SIZE, c.latent_channels)
        planes = [cs.board_planes(obs), latent_map]
        if c.afterstate:
            planes.append(cs.square_planes(cs.afterstate_squares(obs[:, : cs.NUM_SQUARES], action)))
        if a_planes is not None:
            planes.append(a_planes)
        h = nn.Conv(c.hidden, (1, 1), name="input_proj")(jnp.concatenate(planes, -1))
        in_fields = cs.field_features(obs)
        g = nn.Dense(c.hidden, name="fields_proj")(in_fields)
        g = g + nn.Dense(c.hidden, name="latent_proj")(flat)
        if a_global is not None:
            g = g + a_global
        h = h + g[:, None, None, :] + _pos_embedding(self, c.hidden)
        h = ResidualStack(c.num_blocks, c.hidden, c.bottleneck, c.global_pooling, name="stack")(h)
        square_logits = nn.Conv(cs.NUM_PIECE_CLASSES, (1, 1), name="square_head")(h)
        square_logits = square_logits.reshape(b, cs.NUM_SQUARES, cs.NUM_PIECE_CLASSES)
        head_in = jnp.concatenate([jnp.mean(h, axis=(1, 2)), in_fields, flat], -1)
        f = nn.relu(nn.Dense(c.field_head_hidden, name="field_hidden")(head_in))
        field_logits = nn.Dense(cs.FIELD_LOGITS_SIZE, name="field_head")(f)
        return square_logits, field_logits


class StateVQVAEOutput(NamedTuple):
    """Outputs of ``StateVQVAE.__call__``.

    Attributes:
      square_logits: float32 [B, 64, 13] logits of s_{t+1}'s squares.
      field_logits: float32 [B, 123] concatenated logits of s_{t+1}'s fields.
      z: float32 [B, M, D] encoder output before quantisation.
      vq: the quantiser's output (indices [B, M], commitment loss, counts, ...).
    """

    square_logits: jax.Array
    field_logits: jax.Array
    z: jax.Array
    vq: VQOutput


class StateVQVAE(nn.Module):
    """Encoder + M-codebook EMA quantiser + decoder.

    Variables: ``params`` (encoder/decoder weights) and ``vq_state`` (codebooks).
    Training calls need ``mutable=["vq_state"]`` and ``rngs={"vq": key}``.
    """

    config: StateVQVAEConfig

    def setup(self):
        self.encoder = StateEncoder(self.config)
        self.quantizer = VectorQuantizer(self.config.vq)
        self.decoder = StateDecoder(self.config)

    def __call__(self, obs, action, next_obs, train: bool = False) -> StateVQVAEOutput:
        z = self.encoder(obs, action, next_obs)
        vq = self.quantizer(z, train=train)
        square_logits, field_logits = self.decoder(obs, action, vq.quantized)
        return StateVQVAEOutput(square_logits, field_logits, z, vq)

    def encode(self, obs, action, next_obs) -> jax.Array:
        """int32 [B, M] codes of the transitions (no codebook update)."""
        return self.quantizer(self.encoder(obs, action, next_obs), train=False).indices

    def decode(self, obs, action, indices):
        """(square_logits [B, 64, 13], field_logits [B, 123]) from int32 [B, M] codes."""
        codebook = self.quantizer.variables[VQ_STATE]["codebooks"].codebook
        return self.decoder(obs, action, lookup(codebook, indices))


def reconstruction_loss(
    square_logits: jax.Array,
    field_logits: jax.Array,
    next_obs: jax.Array,
    weights: jax.Array | None = None,
) -> jax.Array:
    """Cross entropy of s_{t+1}: summed over 64 squares and 8 fields, mean over batch.

    ``weights`` (float [B], optional) masks padded batch rows.
    """
    sq = optax.softmax_cross_entropy_with_integer_labels(
        square_logits, cs.square_targets(next_obs)
    ).sum(-1)
    targets = cs.field_targets(next_obs)
    fl = sum(
        optax.softmax_cross_entropy_with_integer_labels(logits, targets[:, i])
        for i, logits in enumerate(cs.split_field_logits(field_logits))
    )
    per_example = sq + fl
    if weights is None:
        return jnp.mean(per_example)
    return jnp.sum(per_example * weights) / jnp.maximum(jnp.sum(weights), 1.0)


def reconstruction_metrics(
    square_logits: jax.Array,
    field_logits: jax.Array,
    next_obs: jax.Array,
    weights: jax.Array | None = None,
) -> dict[str, jax.Array]:
    """Accuracies of the arg-max reconstruction (weighted means over the batch).

    Returns scalars ``square_accuracy`` (mean over squares), ``field_accuracy``,
    ``board_match`` (all 64 squares right) and ``exact_match`` (squares and fields).
    """
    sq_ok = jnp.argmax(square_logits, -1) == cs.square_targets(next_obs)  # [B, 64]
    fl_ok = cs.predicted_fields(field_logits) == cs.field_targets(next_obs)  # [B, 8]
    per = {
        "square_accuracy": jnp.mean(sq_ok, -1),
        "field_accuracy": jnp.mean(fl_ok, -1),
        "board_match": jnp.all(sq_ok, -1),
        "exact_match": jnp.all(sq_ok, -1) & jnp.all(fl_ok, -1),
    }
    w = jnp.ones(next_obs.shape[0]) if weights is None else weights
    denom = jnp.maximum(jnp.sum(w), 1.0)
    return {k: jnp.sum(v.astype(jnp.float32) * w) / denom for k, v in per.items()}
