"""Causal Transformer prior over the maze's hybrid planning path (VQM stage three).

The path of T steps is a flat token sequence of length ``P = T * (1 + M)``:
per step ``t`` the action token ``a_{t-1}`` (``START = num_actions`` at an
episode start; see ``networks.maze_state_vqvae``) then the ``M`` state-latent
codes ``z_t[0..M-1]``. Position ``p = t * (1 + M) + s`` has slot ``s`` (0: action,
``s >= 1``: latent ``s - 1``).

* ``tokens``: int32 [B, P] RAW values: an action in ``[0, num_actions]`` at slot
  0, a code in ``[0, K)`` at a latent slot. Each slot has its own embedding
  table (one table for actions, one per latent slot), plus learned time and
  slot position embeddings.
* outputs at every position (pre-LayerNorm causal Transformer):
  ``logits`` float32 [B, P, K]: next-token logits; used where the NEXT position
  is a latent slot (the head is shared by the M slots, the network knows the
  slot from the position embeddings); ``value`` and ``reward`` float32 [B, P]:
  read at the last latent slot of each step (``step_outputs``): the reward of
  the transition into frame ``t`` and the discounted return from frame ``t``.

``step(tokens_p, p, cache)`` runs ONE position with a key/value cache (fixed
size ``P_max``), giving the same outputs as the full forward: sampling is O(P)
steps of O(P) attention instead of O(P^2) full recomputes. ``prefill(tokens,
cache)`` runs a known prefix in one pass and fills the cache for ``step``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class MazeTransformerConfig:
    """Architecture of the prior.

    Attributes:
      num_actions: real actions; token ``num_actions`` is START.
      num_codebooks: M latents per step.
      num_codes: K codes per codebook.
      max_steps: T_max steps; positions up to ``T_max * (1 + M)``.
      d_model, num_layers, num_heads, mlp_dim: Transformer sizes.
      head_hidden: width of the value / reward MLPs.
    """

    num_actions: int = 6
    num_codebooks: int = 32
    num_codes: int = 512
    max_steps: int = 16
    d_model: int = 256
    num_layers: int = 4
    num_heads: int = 8
    mlp_dim: int = 1024
    head_hidden: int = 128

    def __post_init__(self):
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model {self.d_model} not divisible by num_heads {self.num_heads}")

    @property
    def step_len(self) -> int:
        """Tokens per step, ``1 + M``."""
        return 1 + self.num_codebooks

    @property
    def max_len(self) -> int:
        return self.max_steps * self.step_len


def interleave(actions: jax.Array, latents: jax.Array) -> jax.Array:
    """Tokens int32 [B, T * (1 + M)] of actions int [B, T] and latents int [B, T, M]."""
    b, t, m = latents.shape
    return (
        jnp.concatenate([actions[..., None], latents], -1).reshape(b, t * (1 + m)).astype(jnp.int32)
    )


def check_tokens(tokens, config: MazeTransformerConfig, name: str = "tokens") -> None:
    """Raises ValueError naming ``name`` unless tokens is int [B, P], P a multiple of 1 + M
    and at most ``max_len``."""
    shape, dtype = tuple(np.shape(tokens)), getattr(tokens, "dtype", None)
    ok = dtype is not None and np.issubdtype(dtype, np.integer) and len(shape) == 2
    if not ok or shape[1] % config.step_len or not 0 < shape[1] <= config.max_len:
        raise ValueError(
            f"{name}: expected int [B, T * {config.step_len}] with 0 < T <= "
            f"{config.max_steps}, got {dtype} {shape}"
        )


class PriorOutput(NamedTuple):
    """Per-position outputs: logits float32 [B, P, K], value / reward float32 [B, P]."""

    logits: jax.Array
    value: jax.Array
    reward: jax.Array


class Block(nn.Module):
    """Pre-LN attention + MLP block; full-sequence (``__call__``) or cached (``step``)."""

    config: MazeTransformerConfig

    def setup(self):
        c = self.config
        self.ln1, self.ln2 = nn.LayerNorm(), nn.LayerNorm()
        self.qkv = nn.Dense(3 * c.d_model)
        self.proj = nn.Dense(c.d_model)
        self.mlp_in, self.mlp_out = nn.Dense(c.mlp_dim), nn.Dense(c.d_model)

    def _heads(self, x):  # [B, L, d] -> 3 x [B, L, H, dh]
        c = self.config
        q, k, v = jnp.split(self.qkv(self.ln1(x)), 3, -1)
        shape = (*x.shape[:2], c.num_heads, c.d_model // c.num_heads)
        return q.reshape(shape), k.reshape(shape), v.reshape(shape)

    def _finish(self, x, q, k, v, mask):  # mask [Lq, Lk] bool
        scale = 1.0 / np.sqrt(q.shape[-1])
        att = jnp.einsum("bqhd,bkhd->bhqk", q, k) * scale
        att = jax.nn.softmax(jnp.where(mask[None, None], att, -1e30), -1)
        y = jnp.einsum("bhqk,bkhd->bqhd", att, v).reshape(x.shape)
        x = x + self.proj(y)
        return x + self.mlp_out(nn.gelu(self.mlp_in(self.ln2(x))))

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.prefill(x)[0]

    def prefill(self, x: jax.Array):
        """x [B, L, d] at positions 0..L-1 -> (x, (k, v) [B, L, H, dh]) for the cache."""
        q, k, v = self._heads(x)
        n = x.shape[1]
        return self._finish(x, q, k, v, jnp.tril(jnp.ones((n, n), bool))), (k, v)

    def step(self, x: jax.Array, pos: jax.Array, cache: tuple[jax.Array, jax.Array]):
        """x [B, 1, d] at position ``pos``; cache (k, v) [B, P_max, H, dh] -> (x, cache)."""
        q, k, v = self._heads(x)
        kc = jax.lax.dynamic_update_slice_in_dim(cache[0], k, pos, axis=1)
        vc = jax.lax.dynamic_update_slice_in_dim(cache[1], v, pos, axis=1)
        mask = (jnp.arange(kc.shape[1]) <= pos)[None]
        return self._finish(x, q, kc, vc, mask), (kc, vc)


class MazeTransformer(nn.Module):
    """Causal Transformer over interleaved action / latent tokens (see module docstring)."""

    config: MazeTransformerConfig

    def setup(self):
        c = self.config
        # One table: rows [0, A] actions (incl. START), then M blocks of K codes.
        self.token_embed = nn.Embed(c.num_actions + 1 + c.num_codebooks * c.num_codes, c.d_model)
        self.time_embed = nn.Embed(c.max_steps, c.d_model)
        self.slot_embed = nn.Embed(c.step_len, c.d_model)
        self.blocks = [Block(c, name=f"block_{i}") for i in range(c.num_layers)]
        self.ln_f = nn.LayerNorm()
        self.logits_head = nn.Dense(c.num_codes)
        self.value_hidden, self.value_out = nn.Dense(c.head_hidden), nn.Dense(1)
        self.reward_hidden, self.reward_out = nn.Dense(c.head_hidden), nn.Dense(1)

    def _embed(self, tokens: jax.Array, positions: jax.Array) -> jax.Array:
        """tokens int [B, L] at positions int [L] -> float32 [B, L, d]."""
        c = self.config
        slot = positions % c.step_len
        ids = jnp.where(
            slot == 0, tokens, c.num_actions + 1 + (slot - 1) * c.num_codes + tokens
        ).astype(jnp.int32)
        pos = self.time_embed(positions // c.step_len) + self.slot_embed(slot)
        return self.token_embed(ids) + pos[None]

    def _outputs(self, x: jax.Array) -> PriorOutput:
        x = self.ln_f(x)
        value = self.value_out(nn.relu(self.value_hidden(x)))[..., 0]
        reward = self.reward_out(nn.relu(self.reward_hidden(x)))[..., 0]
        return PriorOutput(self.logits_head(x), value, reward)

    def __call__(self, tokens: jax.Array) -> PriorOutput:
        """Full causal forward of tokens int [B, P]."""
        check_tokens(tokens, self.config)
        x = self._embed(tokens, jnp.arange(tokens.shape[1]))
        for block in self.blocks:
            x = block(x)
        return self._outputs(x)

    def prefill(self, tokens: jax.Array, cache: tuple) -> tuple[PriorOutput, tuple]:
        """Positions ``0..L-1`` in one causal pass: tokens int [B, L] -> (outputs
        ``[B, L, ...]`` as the full forward's, ``cache`` with its first L positions
        filled), so that :meth:`step` can continue at position L."""
        x = self._embed(tokens, jnp.arange(tokens.shape[1]))
        new = []
        for block, (kc, vc) in zip(self.blocks, cache, strict=True):
            x, (k, v) = block.prefill(x)
            kc = jax.lax.dynamic_update_slice_in_dim(kc, k.astype(kc.dtype), 0, axis=1)
            vc = jax.lax.dynamic_update_slice_in_dim(vc, v.astype(vc.dtype), 0, axis=1)
            new.append((kc, vc))
        return self._outputs(x), tuple(new)

    def step(self, token: jax.Array, pos: jax.Array, cache: tuple) -> tuple[PriorOutput, tuple]:
        """One position: token int [B] at scalar ``pos`` with ``cache`` (``init_cache``).

        Returns outputs ([B, K], [B], [B]) equal to the full forward's at ``pos``
        and the updated cache.
        """
        x = self._embed(token[:, None], jnp.reshape(pos, (1,)))
        new = []
        for block, layer_cache in zip(self.blocks, cache, strict=True):
            x, layer_cache = block.step(x, pos, layer_cache)
            new.append(layer_cache)
        out = self._outputs(x)
        return PriorOutput(out.logits[:, 0], out.value[:, 0], out.reward[:, 0]), tuple(new)


def init_cache(config: MazeTransformerConfig, batch: int, length: int | None = None) -> tuple:
    """Zero key/value cache: per layer (k, v) float32 [B, length, H, dh]."""
    length = config.max_len if length is None else length
    shape = (batch, length, config.num_heads, config.d_model // config.num_heads)
    return tuple((jnp.zeros(shape), jnp.zeros(shape)) for _ in range(config.num_layers))


def step_outputs(out: PriorOutput, config: MazeTransformerConfig) -> tuple[jax.Array, jax.Array]:
    """Per-step (value, reward) float32 [B, T], read at each step's last latent slot."""
    b, p = out.value.shape
    t = p // config.step_len
    pick = lambda x: x.reshape(b, t, config.step_len)[:, :, -1]  # noqa: E731
    return pick(out.value), pick(out.reward)


def latent_logits(out: PriorOutput, config: MazeTransformerConfig) -> jax.Array:
    """Logits float32 [B, T, M, K] predicting each latent token from the tokens before it."""
    b, p, k = out.logits.shape
    t, s = p // config.step_len, config.step_len
    # The prediction for position q comes from position q - 1: slots 0..M-1 of each step.
    return out.logits.reshape(b, t, s, k)[:, :, : s - 1]
