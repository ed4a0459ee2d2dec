"""Multi-codebook vector quantiser with EMA codebooks (VQ-VAE, van den Oord 2017).

The latent is made of ``M`` codebooks of ``K`` codes of dimension ``D`` each
("M-hot"): an encoder output ``z`` of shape ``[B, M, D]`` is quantised per
codebook to its nearest code in Euclidean distance. Gradients pass straight
through the quantisation; the encoder is pulled towards its codes by the
commitment loss ``beta * ||z - sg(e)||^2`` (squared L2 norm over ``D``, mean over
batch and codebooks); the codebooks are not trained by gradients but follow an
exponential moving average (EMA) of the encoder outputs assigned to them, with
Laplace-smoothed counts.

Codebook health: codes whose EMA usage count falls below ``dead_threshold`` are
restarted from random encoder outputs of the current batch. Before the first
update the codebooks are uninitialised: the first training batch initialises
them, either by k-means (``kmeans_iters > 0``) or by restarting every code (all
counts are zero) from random batch elements.

The maths are pure functions (``nearest_codes``, ``ema_update``, ...), tested
against hand-computed cases; ``VectorQuantizer`` is the Flax module that keeps a
``CodebookState`` in the ``"vq_state"`` variable collection (updated only when
called with ``train=True`` and the collection mutable) and draws restart
randomness from the ``"vq"`` RNG stream.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp

VQ_STATE = "vq_state"
VQ_RNG = "vq"


@flax.struct.dataclass
class CodebookState:
    """EMA state of ``M`` codebooks.

    Attributes:
      codebook: float32 [M, K, D] current codes.
      ema_count: float32 [M, K] EMA of the number of assignments per step.
      ema_sum: float32 [M, K, D] EMA of the sum of assigned encoder outputs.
      initialized: bool [] whether a training batch has initialised the codes.
    """

    codebook: jax.Array
    ema_count: jax.Array
    ema_sum: jax.Array
    initialized: jax.Array


def empty_state(num_codebooks: int, num_codes: int, code_dim: int) -> CodebookState:
    """An uninitialised state (all zeros, ``initialized=False``)."""
    m, k, d = num_codebooks, num_codes, code_dim
    return CodebookState(
        codebook=jnp.zeros((m, k, d), jnp.float32),
        ema_count=jnp.zeros((m, k), jnp.float32),
        ema_sum=jnp.zeros((m, k, d), jnp.float32),
        initialized=jnp.array(False),
    )


def squared_distances(z: jax.Array, codebook: jax.Array) -> jax.Array:
    """Squared Euclidean distances ``[B, M, K]`` from z [B, M, D] to codebook [M, K, D]."""
    z_sq = jnp.sum(z**2, axis=-1, keepdims=True)  # [B, M, 1]
    e_sq = jnp.sum(codebook**2, axis=-1)[None]  # [1, M, K]
    cross = jnp.einsum("bmd,mkd->bmk", z, codebook)
    return jnp.maximum(z_sq - 2.0 * cross + e_sq, 0.0)


def nearest_codes(z: jax.Array, codebook: jax.Array) -> jax.Array:
    """int32 [B, M] index of the nearest code (ties: lowest index)."""
    return jnp.argmin(squared_distances(z, codebook), axis=-1).astype(jnp.int32)


def lookup(codebook: jax.Array, indices: jax.Array) -> jax.Array:
    """Codes ``[B, M, D]`` of int indices [B, M] in codebook [M, K, D]."""
    m = jnp.arange(codebook.shape[0])[None, :]
    return codebook[m, indices]


def straight_through(z: jax.Array, e: jax.Array) -> jax.Array:
    """Forward value ``e``, gradient identity with respect to ``z``."""
    return z + jax.lax.stop_gradient(e - z)


def commitment_loss(z: jax.Array, e: jax.Array, beta: float) -> jax.Array:
    """``beta * mean_{B,M} ||z - sg(e)||^2`` (squared L2 over the code dimension)."""
    return beta * jnp.mean(jnp.sum((z - jax.lax.stop_gradient(e)) ** 2, axis=-1))


def assignment_counts(indices: jax.Array, num_codes: int) -> jax.Array:
    """float32 [M, K] number of batch elements assigned to each code."""
    return jnp.sum(jax.nn.one_hot(indices, num_codes, dtype=jnp.float32), axis=0)


def perplexity(counts: jax.Array) -> jax.Array:
    """Perplexity ``exp(H(p))`` per codebook of counts [M, K] -> [M]."""
    p = counts / jnp.maximum(jnp.sum(counts, axis=-1, keepdims=True), 1e-12)
    entropy = -jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0), -1)
    return jnp.exp(entropy)


def smoothed_codebook(ema_count: jax.Array, ema_sum: jax.Array, epsilon: float) -> jax.Array:
    """Codes ``ema_sum / n_smoothed`` with Laplace-smoothed counts.

    ``n_smoothed_k = (c_k + eps) / (n + K * eps) * n`` with ``n = sum_k c_k``,
    which keeps a code with zero count finite and preserves the total count.
    """
    k = ema_count.shape[-1]
    n = jnp.sum(ema_count, axis=-1, keepdims=True)
    smoothed = (ema_count + epsilon) / (n + k * epsilon) * n
    return ema_sum / jnp.maximum(smoothed, 1e-12)[..., None]


def ema_update(
    state: CodebookState, z: jax.Array, indices: jax.Array, decay: float, epsilon: float
) -> CodebookState:
    """One EMA step of counts and sums towards the batch assignments.

    Args:
      state: current codebooks.
      z: float32 [B, M, D] encoder outputs.
      indices: int32 [B, M] their assigned codes.
      decay: EMA decay ``gamma``: ``new = gamma * old + (1 - gamma) * batch``.
      epsilon: Laplace smoothing constant of the counts.
    """
    k = state.ema_count.shape[-1]
    onehot = jax.nn.one_hot(indices, k, dtype=z.dtype)  # [B, M, K]
    counts = jnp.sum(onehot, axis=0)
    sums = jnp.einsum("bmk,bmd->mkd", onehot, z)
    ema_count = decay * state.ema_count + (1.0 - decay) * counts
    ema_sum = decay * state.ema_sum + (1.0 - decay) * sums
    codebook = smoothed_codebook(ema_count, ema_sum, epsilon)
    return state.replace(codebook=codebook, ema_count=ema_count, ema_sum=ema_sum)


def _sample_rows(key: jax.Array, z: jax.Array, num: int) -> jax.Array:
    """``num`` rows of z [B, M, D] per codebook, without replacement if B >= num."""
    b, m, _ = z.shape
    keys = jax.random.split(key, m)

    def one(key, zm):  # zm [B, D]
        idx = jax.random.choice(key, b, (num,), replace=b < num)
        return zm[idx]

    return jax.vmap(one, in_axes=(0, 1))(keys, z)  # [M, num, D]


def restart_dead_codes(
    state: CodebookState,
    z: jax.Array,
    key: jax.Array,
    dead_threshold: float,
    restart_count: float = 1.0,
) -> tuple[CodebookState, jax.Array]:
    """Replaces codes with ``ema_count < dead_threshold`` by random batch outputs.

    A restarted code ``k`` gets ``codebook_k = ema_sum_k / restart_count = z_r`` and
    ``ema_count_k = restart_count`` for a random batch element ``z_r`` (sampled
    without replacement within a codebook when the batch is large enough).
    ``restart_count`` should exceed ``dead_threshold`` so a fresh code survives a
    while before it can be declared dead again.

    Returns:
      (new state, int32 [M] number of restarted codes per codebook).
    """
    k = state.ema_count.shape[-1]
    dead = state.ema_count < dead_threshold  # [M, K]
    candidates = _sample_rows(key, jax.lax.stop_gradient(z), k)  # [M, K, D]
    codebook = jnp.where(dead[..., None], candidates, state.codebook)
    ema_sum = jnp.where(dead[..., None], candidates * restart_count, state.ema_sum)
    ema_count = jnp.where(dead, restart_count, state.ema_count)
    new = state.replace(codebook=codebook, ema_sum=ema_sum, ema_count=ema_count)
    return new, jnp.sum(dead, axis=-1).astype(jnp.int32)


def kmeans_init(
    state: CodebookState, z: jax.Array, key: jax.Array, num_iters: int, restart_count: float
) -> CodebookState:
    """Per-codebook k-means (Lloyd, ``num_iters`` steps) on the batch z [B, M, D].

    Starts from random batch rows; an empty cluster keeps its previous centre.
    Counts are set to ``max(cluster size, restart_count)`` so that no code starts dead.
    """
    k = state.ema_count.shape[-1]
    z = jax.lax.stop_gradient(z)
    centres = _sample_rows(key, z, k)  # [M, K, D]

    def lloyd(centres, _):
        idx = nearest_codes(z, centres)
        onehot = jax.nn.one_hot(idx, k, dtype=z.dtype)
        counts = jnp.sum(onehot, axis=0)  # [M, K]
        sums = jnp.einsum("bmk,bmd->mkd", onehot, z)
        new = jnp.where(counts[..., None] > 0, sums / jnp.maximum(counts, 1.0)[..., None], centres)
        return new, None

    centres, _ = jax.lax.scan(lloyd, centres, None, length=num_iters)
    counts = jnp.maximum(assignment_counts(nearest_codes(z, centres), k), restart_count)
    return state.replace(codebook=centres, ema_count=counts, ema_sum=centres * counts[..., None])


class VQOutput(NamedTuple):
    """What the quantiser returns.

    Attributes:
      quantized: float32 [B, M, D] codes, straight-through w.r.t. the input.
      indices: int32 [B, M] code indices.
      commitment_loss: scalar ``beta * ||z - sg(e)||^2``.
      counts: float32 [M, K] batch assignment counts.
      perplexity: float32 [M] batch code perplexity per codebook.
      restarts: int32 [M] codes restarted by this call (zeros unless updating).
    """

    quantized: jax.Array
    indices: jax.Array
    commitment_loss: jax.Array
    counts: jax.Array
    perplexity: jax.Array
    restarts: jax.Array


@dataclasses.dataclass(frozen=True)
class VQConfig:
    """Hyper-parameters of ``VectorQuantizer`` (see the module docstring)."""

    num_codebooks: int = 2
    num_codes: int = 64
    code_dim: int = 64
    beta: float = 0.25
    decay: float = 0.99
    epsilon: float = 1e-5
    dead_threshold: float = 0.01
    restart_count: float = 1.0
    kmeans_iters: int = 0


class VectorQuantizer(nn.Module):
    """M-codebook EMA vector quantiser. State lives in the ``"vq_state"`` collection."""

    config: VQConfig

    @nn.compact
    def __call__(self, z: jax.Array, train: bool = False) -> VQOutput:
        """Quantises z [B, M * D] or [B, M, D].

        With ``train=True`` (and ``"vq_state"`` mutable, and an ``"vq"`` RNG) the
        codebooks are initialised on the first batch, then the EMA update and
        dead-code restarts are applied *after* quantising with the current codes.
        """
        c = self.config
        m, k, d = c.num_codebooks, c.num_codes, c.code_dim
        z = z.reshape(z.shape[0], m, d).astype(jnp.float32)
        var = self.variable(VQ_STATE, "codebooks", empty_state, m, k, d)
        state = var.value
        update = train and not self.is_initializing()
        restarts = jnp.zeros((m,), jnp.int32)
        if update:
            key_init, key_restart = jax.random.split(self.make_rng(VQ_RNG))
            if c.kmeans_iters > 0:
                state = jax.lax.cond(
                    state.initialized,
                    lambda s: s,
                    lambda s: kmeans_init(s, z, key_init, c.kmeans_iters, c.restart_count).replace(
                        initialized=jnp.array(True)
                    ),
                    state,
                )
        indices = nearest_codes(z, state.codebook)
        e = lookup(state.codebook, indices)
        counts = assignment_counts(indices, k)
        loss = commitment_loss(z, e, c.beta)
        quantized = straight_through(z, e)
        if update:
            # Uninitialised codebooks (no k-means) have zero counts: every code is
            # restarted from the batch, and the EMA step is skipped for that batch.
            fresh = jnp.logical_not(state.initialized)
            updated = ema_update(state, jax.lax.stop_gradient(z), indices, c.decay, c.epsilon)
            state = jax.tree_util.tree_map(lambda a, b: jnp.where(fresh, a, b), state, updated)
            state, restarts = restart_dead_codes(
                state, z, key_restart, c.dead_threshold, c.restart_count
            )
            var.value = state.replace(initialized=jnp.array(True))
        return VQOutput(
            quantized=quantized,
            indices=indices,
            commitment_loss=loss,
            counts=counts,
            perplexity=perplexity(counts),
            restarts=restarts,
        )
