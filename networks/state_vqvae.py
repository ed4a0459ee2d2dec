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

Factorised variant (``StateVQVAEConfig.agent_vq`` set; needed by the VQPure
planning path s, a^0, k^1, k^2, ...): two latent sets.

* environment set (as above): ``M_e`` codebooks, ``k^e_t = enc_e(s_t, a_t, s_{t+1})``;
* agent set: ``M_a`` codebooks, ``k^a_t = enc_a(s_t, a_t)`` (``AgentEncoder``);
* the decoder reconstructs s_{t+1} from (s_t, agent latent, env latent) and does
  NOT see a_t (no action planes, no after-state planes); ``ActionDecoder``
  reconstructs a_t from (s_t, agent latent) as logits [B, 4672].

Codes of a factorised model are laid out ``[env codes (M_e) | agent codes (M_a)]``
(``encode``/``decode``); ``label_trajectory_codes`` turns per-transition codes
into the per-step codes the VQPure path consumes.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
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
      vq: quantiser hyper-parameters (the environment set, ``M_e = vq.num_codebooks``).
      agent_vq: quantiser of the agent set (``M_a = agent_vq.num_codebooks``);
        None (default) is the non-factorised model (no agent set, the decoder
        sees a_t).
      agent_num_blocks: residual blocks of the agent encoder and of the action
        decoder (None: ``num_blocks``). Unused unless factorised.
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
    agent_vq: VQConfig | None = None
    agent_num_blocks: int | None = None

    @property
    def factorised(self) -> bool:
        """Whether the model has an agent latent set (and an action decoder)."""
        return self.agent_vq is not None

    @property
    def num_env_codebooks(self) -> int:
        return self.vq.num_codebooks

    @property
    def num_agent_codebooks(self) -> int:
        return 0 if self.agent_vq is None else self.agent_vq.num_codebooks

    @property
    def num_codebooks_total(self) -> int:
        """Width M of ``encode``'s codes: ``M_e + M_a``."""
        return self.num_env_codebooks + self.num_agent_codebooks

    @property
    def agent_blocks(self) -> int:
        return self.num_blocks if self.agent_num_blocks is None else self.agent_num_blocks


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
    """(s_t, a_t, quantised latent [B, M, D]) -> (square_logits, field_logits).

    For a factorised config the latent is the flat concatenation of the env and
    agent latents ([B, M_e * D_e + M_a * D_a]) and ``action`` is not used.
    """

    config: StateVQVAEConfig

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array, latent: jax.Array):
        c = self.config
        b = obs.shape[0]
        flat = latent.reshape(b, -1)
        if c.factorised:  # the action reaches the decoder only through the agent latent
            a_planes = a_global = None
        else:
            a_planes, a_global = _ActionFeatures(c.action_encoding, c.hidden, name="action")(action)
        latent_map = nn.Dense(cs.NUM_SQUARES * c.latent_channels, name="latent_map")(flat)
        latent_map = latent_map.reshape(b, cs.BOARD_SIZE, cs.BOARD_SIZE, c.latent_channels)
        planes = [cs.board_planes(obs), latent_map]
        if c.afterstate and not c.factorised:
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


class AgentEncoder(nn.Module):
    """(s_t, a_t) -> pre-quantisation agent latent float32 [B, M_a, D_a].

    A residual stack over s_t's board (+ the after-state board, if configured)
    and the action planes, read out from the spatial mean AND the features at
    the move's from- and to-squares: a spatial mean alone dilutes the few
    squares the action touches, so different moves from one position would get
    almost the same latent (and collapse onto one code).
    """

    config: StateVQVAEConfig

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        c = self.config
        a_planes, a_global = _ActionFeatures(c.action_encoding, c.hidden, name="action")(action)
        planes = [cs.board_planes(obs)]
        if c.afterstate:
            planes.append(cs.square_planes(cs.afterstate_squares(obs[:, : cs.NUM_SQUARES], action)))
        if a_planes is not None:
            planes.append(a_planes)
        h = nn.Conv(c.hidden, (1, 1), name="input_proj")(jnp.concatenate(planes, -1))
        g = nn.Dense(c.hidden, name="fields_proj")(cs.field_features(obs))
        if a_global is not None:
            g = g + a_global
        h = h + g[:, None, None, :] + _pos_embedding(self, c.hidden)
        h = ResidualStack(c.agent_blocks, c.hidden, c.bottleneck, c.global_pooling, name="stack")(h)
        b = obs.shape[0]
        squares = h.reshape(b, cs.NUM_SQUARES, c.hidden)
        from_sq, to_sq = cs.action_squares(action)
        rows = jnp.arange(b)
        at_from = squares[rows, from_sq]
        at_to = jnp.where((to_sq >= 0)[:, None], squares[rows, jnp.maximum(to_sq, 0)], 0.0)
        feats = jnp.concatenate([jnp.mean(squares, axis=1), at_from, at_to], -1)
        m, d = c.agent_vq.num_codebooks, c.agent_vq.code_dim
        return nn.Dense(m * d, name="pre_quant")(feats).reshape(b, m, d)


class ActionDecoder(nn.Module):
    """(s_t, quantised agent latent [B, M_a, D_a]) -> action logits float32 [B, 4672].

    A residual stack over s_t's board and an 8x8 map of the latent, read out by a
    1x1 convolution to the 73 AlphaZero move-type planes: logit index
    ``from_square * 73 + plane`` (``envs.chess.actions`` layout).
    """

    config: StateVQVAEConfig

    @nn.compact
    def __call__(self, obs: jax.Array, agent_latent: jax.Array) -> jax.Array:
        c = self.config
        b = obs.shape[0]
        flat = agent_latent.reshape(b, -1)
        latent_map = nn.Dense(cs.NUM_SQUARES * c.latent_channels, name="latent_map")(flat)
        latent_map = latent_map.reshape(b, cs.BOARD_SIZE, cs.BOARD_SIZE, c.latent_channels)
        planes = [cs.board_planes(obs), latent_map]
        h = nn.Conv(c.hidden, (1, 1), name="input_proj")(jnp.concatenate(planes, -1))
        g = nn.Dense(c.hidden, name="fields_proj")(cs.field_features(obs))
        g = g + nn.Dense(c.hidden, name="latent_proj")(flat)
        h = h + g[:, None, None, :] + _pos_embedding(self, c.hidden)
        h = ResidualStack(c.agent_blocks, c.hidden, c.bottleneck, c.global_pooling, name="stack")(h)
        logits = nn.Conv(cs.NUM_ACTION_PLANES, (1, 1), name="policy_head")(nn.relu(h))
        return logits.reshape(b, cs.NUM_ACTIONS)


class StateVQVAEOutput(NamedTuple):
    """Outputs of ``StateVQVAE.__call__``.

    Attributes:
      square_logits: float32 [B, 64, 13] logits of s_{t+1}'s squares.
      field_logits: float32 [B, 123] concatenated logits of s_{t+1}'s fields.
      z: float32 [B, M, D] encoder output before quantisation.
      vq: the (env) quantiser's output (indices [B, M_e], commitment loss, counts, ...).
      action_logits: float32 [B, 4672] logits of a_t (factorised model; else None).
      agent_vq: the agent quantiser's output (factorised model; else None).
    """

    square_logits: jax.Array
    field_logits: jax.Array
    z: jax.Array
    vq: VQOutput
    action_logits: jax.Array | None = None
    agent_vq: VQOutput | None = None


class StateVQVAE(nn.Module):
    """Encoder + M-codebook EMA quantiser + decoder (+ the agent set if factorised).

    Variables: ``params`` (encoder/decoder weights) and ``vq_state`` (codebooks:
    ``vq_state["quantizer"]`` for the env set and, if factorised,
    ``vq_state["agent_quantizer"]``). Training calls need
    ``mutable=["vq_state"]`` and ``rngs={"vq": key}``. A non-factorised config
    builds exactly the variables of the original model.
    """

    config: StateVQVAEConfig

    def setup(self):
        self.encoder = StateEncoder(self.config)
        self.quantizer = VectorQuantizer(self.config.vq)
        self.decoder = StateDecoder(self.config)
        if self.config.factorised:
            self.agent_encoder = AgentEncoder(self.config)
            self.agent_quantizer = VectorQuantizer(self.config.agent_vq)
            self.action_decoder = ActionDecoder(self.config)

    def __call__(self, obs, action, next_obs, train: bool = False) -> StateVQVAEOutput:
        z = self.encoder(obs, action, next_obs)
        vq = self.quantizer(z, train=train)
        if not self.config.factorised:
            square_logits, field_logits = self.decoder(obs, action, vq.quantized)
            return StateVQVAEOutput(square_logits, field_logits, z, vq)
        agent_vq = self.agent_quantizer(self.agent_encoder(obs, action), train=train)
        latent = _joint_latent(vq.quantized, agent_vq.quantized)
        square_logits, field_logits = self.decoder(obs, action, latent)
        action_logits = self.action_decoder(obs, agent_vq.quantized)
        return StateVQVAEOutput(square_logits, field_logits, z, vq, action_logits, agent_vq)

    def encode(self, obs, action, next_obs) -> jax.Array:
        """int32 [B, M_e (+ M_a)] codes of the transitions (no codebook update).

        Factorised: env codes first, then agent codes.
        """
        env = self.quantizer(self.encoder(obs, action, next_obs), train=False).indices
        if not self.config.factorised:
            return env
        agent = self.agent_quantizer(self.agent_encoder(obs, action), train=False).indices
        return jnp.concatenate([env, agent], axis=-1)

    def decode(self, obs, action, indices):
        """(square_logits [B, 64, 13], field_logits [B, 123]) from int32 [B, M] codes.

        ``indices`` has ``encode``'s layout; a factorised model ignores ``action``
        (pass anything of shape [B], e.g. zeros).
        """
        m_e = self.config.num_env_codebooks
        env = lookup(self._codebook(self.quantizer), indices[..., :m_e])
        if not self.config.factorised:
            return self.decoder(obs, action, env)
        agent = lookup(self._codebook(self.agent_quantizer), indices[..., m_e:])
        return self.decoder(obs, action, _joint_latent(env, agent))

    def decode_action(self, obs, agent_indices) -> jax.Array:
        """Action logits float32 [B, 4672] from int32 [B, M_a] agent codes (factorised)."""
        if not self.config.factorised:
            raise ValueError("decode_action needs a factorised StateVQVAE (config.agent_vq)")
        agent = lookup(self._codebook(self.agent_quantizer), agent_indices)
        return self.action_decoder(obs, agent)

    @staticmethod
    def _codebook(quantizer: VectorQuantizer) -> jax.Array:
        return quantizer.variables[VQ_STATE]["codebooks"].codebook


def _joint_latent(env: jax.Array, agent: jax.Array) -> jax.Array:
    """Flat decoder input [B, M_e * D_e + M_a * D_a] of the two quantised latents."""
    b = env.shape[0]
    return jnp.concatenate([env.reshape(b, -1), agent.reshape(b, -1)], axis=-1)


def action_loss(
    action_logits: jax.Array, action: jax.Array, weights: jax.Array | None = None
) -> jax.Array:
    """Cross entropy of a_t over the 4672 actions (weighted mean over the batch)."""
    ce = optax.softmax_cross_entropy_with_integer_labels(action_logits, action.astype(jnp.int32))
    if weights is None:
        return jnp.mean(ce)
    return jnp.sum(ce * weights) / jnp.maximum(jnp.sum(weights), 1.0)


def action_accuracy(
    action_logits: jax.Array, action: jax.Array, weights: jax.Array | None = None
) -> jax.Array:
    """Fraction of rows whose arg-max action is a_t (weighted mean)."""
    ok = (jnp.argmax(action_logits, -1) == action).astype(jnp.float32)
    w = jnp.ones(ok.shape[0]) if weights is None else weights
    return jnp.sum(ok * w) / jnp.maximum(jnp.sum(w), 1.0)


def label_trajectory_codes(
    encode_fn,
    observations: np.ndarray,
    actions: np.ndarray,
    final_observation: np.ndarray,
    num_agent_codebooks: int = 0,
    batch_size: int | None = None,
) -> np.ndarray:
    """Per-step codes of one trajectory, in the layout the planning paths consume.

    A trajectory of T steps has observations s_0..s_{T-1}, actions a_0..a_{T-1}
    and the final observation s_T; transition t is (s_t, a_t, s_{t+1}).

    * Non-factorised (``num_agent_codebooks == 0``): ``codes[t] = k_t =
      enc(s_t, a_t, s_{t+1})``, int32 [T, M_e] (what the VQHybrid path uses).
    * Factorised: the VQPure path s, a^0, k^1, k^2, ... needs each latent step to
      carry what the environment did AND the agent's next action, so
      ``codes[t] = (k^e_t, k^a_{t+1})``: env codes of transition t and agent codes
      of transition t + 1, with ``k^a_T := 0`` (there is no next action);
      int32 [T, M_e + M_a], env columns first. (Step t's own action a_t is
      carried by ``codes[t-1]``'s agent part, a_0 by the path's explicit a^0.)

    Args:
      encode_fn: ``(obs [N, 72], action [N], next_obs [N, 72]) -> int32 [N, M]``
        with ``encode``'s column layout (env first), e.g. a jitted
        ``StateVQVAE.encode`` apply.
      observations: int [T, 72] s_0..s_{T-1}.
      actions: int [T] a_0..a_{T-1}.
      final_observation: int [72] s_T.
      num_agent_codebooks: ``M_a`` (0: non-factorised model, no shift).
      batch_size: if given, ``encode_fn`` is called on zero-padded chunks of
        exactly this many rows (one compiled shape for every trajectory length).

    Returns:
      int32 numpy [T, M].
    """
    obs = np.asarray(observations, np.int32)
    act = np.asarray(actions, np.int32)
    final = np.asarray(final_observation, np.int32).reshape(1, -1)
    t = obs.shape[0]
    if act.shape != (t,):
        raise ValueError(f"actions shape {act.shape} != ({t},)")
    next_obs = np.concatenate([obs[1:], final], axis=0)
    if batch_size is None:
        codes = np.asarray(encode_fn(obs, act, next_obs), np.int32)
    else:
        chunks = []
        for start in range(0, t, batch_size):
            n = min(batch_size, t - start)
            pad = batch_size - n

            def _pad(x, pad=pad, start=start, n=n):
                x = x[start : start + n]
                return np.concatenate([x, np.zeros((pad,) + x.shape[1:], x.dtype)]) if pad else x

            out = encode_fn(_pad(obs), _pad(act), _pad(next_obs))
            chunks.append(np.asarray(out, np.int32)[:n])
        codes = np.concatenate(chunks) if chunks else np.zeros((0, 0), np.int32)
    if codes.shape[0] != t:
        raise ValueError(f"encode_fn returned {codes.shape[0]} rows for {t} steps")
    if not num_agent_codebooks or t == 0:
        return codes
    m_a = int(num_agent_codebooks)
    env, agent = codes[:, :-m_a], codes[:, -m_a:]
    next_agent = np.concatenate([agent[1:], np.zeros((1, m_a), np.int32)], axis=0)
    return np.concatenate([env, next_agent], axis=1).astype(np.int32)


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
