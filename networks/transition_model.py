"""MuZero-style transition model over actions and VQ codes (the VQM stage two).

State: a float [B, 8, 8, hidden] board-shaped embedding.

* ``represent(obs)``: the symbolic board (int32 [B, 72]) -> state. As in the
  paper the board is embedded, with no deep torso (``repr_blocks`` residual
  blocks, 1 by default).
* ``action_step(state, action)``: g, int32 [B] AlphaZero actions -> next state.
* ``code_step(state, codes)``: g', int32 [B, num_codebooks] codes -> next state.
* ``predict(state)``: f then the heads:
    policy_logits float [B, 4672]   (1x1 conv to 73 planes, flattened)
    code_logits   float [B, num_codebooks, codebook_size] (``factorised``) or
                  [B, codebook_size ** num_codebooks] (``joint``)
    value         float [B] in [-1, 1] (tanh), from the player to move at the
                  last decision node's perspective
    reward        float [B] in [-1, 1], the reward of the transition that led to
                  this state

Every planning path (VQHybrid, VQPure, MuZero two- and single-player) is a
sequence of these calls; see ``learners/transition/paths.py``.
"""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp

from networks import chess_state
from networks.residual import ResidualStack, check_block_kind

CODE_HEADS = ("factorised", "joint")


@dataclasses.dataclass(frozen=True)
class TransitionModelSpec:
    """Sizes of the transition model (all widths in channels).

    Attributes:
      hidden: state channels.
      bottleneck: residual bottleneck channels.
      repr_blocks: residual blocks of the board embedding.
      action_blocks: blocks of g (action dynamics).
      code_blocks: blocks of g' (code dynamics); 0 when the path has no codes.
      pred_blocks: blocks of f, the prediction torso shared by the heads.
      head_hidden: width of the value / reward / code head MLPs.
      num_codebooks: M codebooks of the state VQVAE (0: no code head).
      codebook_size: K codes per codebook.
      code_head: "factorised" (one softmax per codebook) or "joint" (K**M).
      global_pooling: residual blocks also mix a pooled summary (see residual.py).
      trunk_block: block kind of the representation and prediction stacks (the
        trunk, ``networks.residual.BLOCK_KINDS``); g and g' stay "bottleneck".
    """

    hidden: int = 64
    bottleneck: int = 32
    repr_blocks: int = 1
    action_blocks: int = 2
    code_blocks: int = 2
    pred_blocks: int = 1
    head_hidden: int = 128
    num_codebooks: int = 2
    codebook_size: int = 64
    code_head: str = "factorised"
    global_pooling: bool = True
    trunk_block: str = "bottleneck"

    def __post_init__(self):
        check_block_kind(self.trunk_block)
        if self.code_head not in CODE_HEADS:
            raise ValueError(f"code_head must be one of {CODE_HEADS}, got {self.code_head!r}")
        if self.num_codebooks < 0 or (self.num_codebooks and self.codebook_size < 2):
            raise ValueError(
                f"need num_codebooks >= 0 and codebook_size >= 2, got "
                f"{self.num_codebooks} x {self.codebook_size}"
            )

    @property
    def num_chance_outcomes(self) -> int:
        """Branching of a chance node: the joint number of code combinations."""
        return self.codebook_size**self.num_codebooks if self.num_codebooks else 0


def joint_code_index(codes: jax.Array, codebook_size: int) -> jax.Array:
    """int [..., M] per-codebook codes -> int [...] joint index (codebook 0 most significant)."""
    index = jnp.zeros(codes.shape[:-1], jnp.int32)
    for m in range(codes.shape[-1]):
        index = index * codebook_size + codes[..., m].astype(jnp.int32)
    return index


def split_joint_code(index: jax.Array, num_codebooks: int, codebook_size: int) -> jax.Array:
    """Inverse of ``joint_code_index``: int [...] -> int [..., M]."""
    parts = []
    for _ in range(num_codebooks):
        parts.append(index % codebook_size)
        index = index // codebook_size
    return jnp.stack(parts[::-1], axis=-1).astype(jnp.int32)


def joint_code_logits(code_logits: jax.Array, spec: TransitionModelSpec) -> jax.Array:
    """Code-head output -> log-probabilities over joint outcomes [B, K**M].

    For a factorised head the joint log-probability is the sum of the
    per-codebook log-softmaxes (independent codebooks).
    """
    if spec.code_head == "joint":
        return jax.nn.log_softmax(code_logits, axis=-1)
    logp = jax.nn.log_softmax(code_logits, axis=-1)  # [B, M, K]
    joint = logp[:, 0]
    for m in range(1, spec.num_codebooks):
        joint = (joint[:, :, None] + logp[:, m][:, None, :]).reshape(joint.shape[0], -1)
    return joint


def top_joint_codes(
    code_logits: jax.Array, spec: TransitionModelSpec, num_candidates: int
) -> tuple[jax.Array, jax.Array]:
    """The ``C`` most probable joint codes, without materialising all ``K ** M``.

    Args:
      code_logits: code-head output, ``[B, M, K]`` (factorised) or ``[B, K**M]``
        (joint).
      spec: the model spec (``num_codebooks`` M, ``codebook_size`` K, ``code_head``).
      num_candidates: ``C``; at most ``K ** M`` are returned.

    Returns:
      ``(logp [B, C'], codes [B, C', M] int32)`` with ``C' = min(C, K ** M)``,
      most probable first: the candidates' joint log-probabilities renormalised
      over the ``C'`` candidates (``logsumexp(logp) == 0``) and their
      per-codebook codes.

    Factorised head: a beam over codebooks. Codebook 0's top ``t = min(K, C)``
    codes start the beam; each further codebook's top ``t`` codes extend every
    partial combination and only the ``C`` best partial sums are kept. This is
    the exact top ``C`` of the sum of independent log-probabilities (up to
    ties): a combination in the overall top ``C`` has each prefix in the top
    ``C`` prefixes (otherwise ``C`` better prefixes with the same suffix would
    beat it) and each component in its codebook's top ``C``.
    """
    m, k = spec.num_codebooks, spec.codebook_size
    c = min(num_candidates, spec.num_chance_outcomes)
    if c < 1:
        raise ValueError(f"need at least one chance candidate, got {num_candidates}")
    if spec.code_head == "joint":
        logp, index = jax.lax.top_k(jax.nn.log_softmax(code_logits, axis=-1), c)
        codes = split_joint_code(index, m, k)
    else:
        logp_all = jax.nn.log_softmax(code_logits, axis=-1)  # [B, M, K]
        t = min(k, c)
        logp, codes = jax.lax.top_k(logp_all[:, 0], t)
        codes = codes[..., None].astype(jnp.int32)  # [B, P, 1]
        for j in range(1, m):
            top, idx = jax.lax.top_k(logp_all[:, j], t)  # [B, t]
            batch, p = logp.shape
            sums = (logp[:, :, None] + top[:, None, :]).reshape(batch, p * t)
            logp, flat = jax.lax.top_k(sums, min(c, p * t))
            prefix = flat // t
            codes = jnp.concatenate(
                [
                    jnp.take_along_axis(codes, prefix[..., None], axis=1),
                    jnp.take_along_axis(idx, flat % t, axis=1)[..., None].astype(jnp.int32),
                ],
                axis=-1,
            )
    logp = logp - jax.nn.logsumexp(logp, axis=-1, keepdims=True)
    return logp, codes.astype(jnp.int32)


class _Heads(nn.Module):
    spec: TransitionModelSpec

    @nn.compact
    def __call__(self, x: jax.Array) -> dict[str, jax.Array]:
        spec = self.spec
        policy = nn.Conv(chess_state.NUM_ACTION_PLANES, (1, 1), name="policy_conv")(x)
        out = {"policy_logits": policy.reshape(x.shape[0], chess_state.NUM_ACTIONS)}
        pooled = jnp.mean(x, axis=(1, 2))
        for name in ("value", "reward"):
            h = nn.relu(nn.Dense(spec.head_hidden, name=f"{name}_hidden")(pooled))
            out[name] = jnp.tanh(nn.Dense(1, name=f"{name}_out")(h))[:, 0]
        if spec.num_codebooks:
            h = nn.relu(nn.Dense(spec.head_hidden, name="code_hidden")(pooled))
            if spec.code_head == "joint":
                out["code_logits"] = nn.Dense(spec.num_chance_outcomes, name="code_out")(h)
            else:
                logits = nn.Dense(spec.num_codebooks * spec.codebook_size, name="code_out")(h)
                out["code_logits"] = logits.reshape(-1, spec.num_codebooks, spec.codebook_size)
        return out


class TransitionModel(nn.Module):
    """Representation, action dynamics g, code dynamics g', prediction f + heads."""

    spec: TransitionModelSpec

    def setup(self):
        s = self.spec
        self.repr_in = nn.Conv(s.hidden, (3, 3), padding="SAME", name="repr_in")
        self.repr_fields = nn.Dense(s.hidden, name="repr_fields")
        self.repr_stack = ResidualStack(
            s.repr_blocks, s.hidden, s.bottleneck, s.global_pooling, s.trunk_block
        )
        self.action_in = nn.Conv(s.hidden, (3, 3), padding="SAME", name="action_in")
        self.action_stack = ResidualStack(s.action_blocks, s.hidden, s.bottleneck, s.global_pooling)
        self.action_norm = nn.LayerNorm(name="action_norm")
        if s.num_codebooks:
            self.code_embed = [
                nn.Embed(s.codebook_size, s.hidden, name=f"code_embed_{m}")
                for m in range(s.num_codebooks)
            ]
            self.code_in = nn.Conv(s.hidden, (3, 3), padding="SAME", name="code_in")
            self.code_stack = ResidualStack(s.code_blocks, s.hidden, s.bottleneck, s.global_pooling)
            self.code_norm = nn.LayerNorm(name="code_norm")
        self.pred_stack = ResidualStack(
            s.pred_blocks, s.hidden, s.bottleneck, s.global_pooling, s.trunk_block
        )
        self.heads = _Heads(s)
        self.repr_norm = nn.LayerNorm(name="repr_norm")

    def represent(self, obs: jax.Array) -> jax.Array:
        """int32 [B, 72] -> state float [B, 8, 8, hidden]."""
        planes = chess_state.board_planes(obs)
        fields = self.repr_fields(chess_state.field_features(obs))[:, None, None, :]
        x = self.repr_in(planes) + fields
        return self.repr_norm(self.repr_stack(x))

    def action_step(self, state: jax.Array, action: jax.Array) -> jax.Array:
        """g: state [B, 8, 8, H], int32 [B] action -> next state."""
        x = jnp.concatenate([state, chess_state.action_planes(action)], axis=-1)
        return self.action_norm(state + self.action_stack(self.action_in(x)))

    def code_step(self, state: jax.Array, codes: jax.Array) -> jax.Array:
        """g': state [B, 8, 8, H], int32 [B, M] codes -> next state."""
        if not self.spec.num_codebooks:
            raise ValueError("this transition model has no codebooks (num_codebooks=0)")
        emb = sum(self.code_embed[m](codes[:, m]) for m in range(self.spec.num_codebooks))
        x = state + emb[:, None, None, :]
        return self.code_norm(state + self.code_stack(self.code_in(x)))

    def predict(self, state: jax.Array) -> dict[str, jax.Array]:
        """f + heads: state -> dict of head outputs (see module docstring)."""
        return self.heads(self.pred_stack(state))

    def evaluate_position(self, obs: jax.Array) -> dict[str, jax.Array]:
        """The trunk alone, ``predict(represent(obs))``: int32 [B, 72] -> head outputs.

        ``init`` with ``method="evaluate_position"`` creates only the trunk's
        parameters (representation, prediction stack, heads)."""
        return self.predict(self.represent(obs))

    def __call__(self, obs: jax.Array, action: jax.Array, codes: jax.Array | None = None):
        """Touches every parameter once (for ``init``): one action and one code step."""
        state = self.action_step(self.represent(obs), action)
        out = self.predict(state)
        if self.spec.num_codebooks:
            out = self.predict(self.code_step(state, codes))
        return out
