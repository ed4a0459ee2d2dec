"""Action-conditional sequence models over maze frames: the two baselines of the
maze experiment (Ozair et al. 2021, section 5.2).

Both share the frame VQVAE's conv torso (``networks.frame_vqvae.FrameEncoder`` /
``FrameDecoder``, same layers, own weights): a frame uint8 [N, S, S, 3] is
encoded to a grid [N, h, h, D] (h = S / 2**n), flattened and projected to an
embedding [N, E]; a feature vector [N, F] is projected to a grid [N, h, h, D]
and decoded to a frame float32 [N, S, S, 3] on the [0, 1] scale (unbounded;
callers clip).

Time indexing (x_t frames, a_t the action taken at frame x_t, so x_{t+1}
follows a_t):

* ``LSTMFramePredictor`` (deterministic): e_t = embed(x_t);
  (c_t, h_t) = LSTM((c_{t-1}, h_{t-1}), [e_t, onehot(a_t)]); x^_{t+1} = dec(h_t).
  ``lstm_teacher_forced`` feeds observed frames, ``lstm_free_running`` feeds
  back its own (clipped) predictions.
* ``GecoSequenceVAE`` (stochastic state-space model): with u_t = onehot(a_{t-1})
  (zeros at t = 0),
  prior p(z_t | h_{t-1}, u_t), posterior q(z_t | h_{t-1}, u_t, embed(x_t)), both
  diagonal Gaussians over ``latent_dim``; (c_t, h_t) = LSTM(., [z_t, u_t]);
  x^_t = dec([h_t, z_t]). ``geco_observe`` samples the posterior,
  ``geco_imagine`` the prior.

Flax's ``nn.scan`` does not trace under the pinned jax 0.4.34 + flax 0.10.4, so
the modules expose one-step methods and the pure functions below scan them over
time with ``jax.lax.scan`` (``model.apply(..., method=...)`` per step). Random
draws take explicit keys (no Flax RNG streams).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from networks.frame_vqvae import FrameDecoder, FrameEncoder, FrameVQVAEConfig
from networks.vector_quantizer import VQConfig

Carry = tuple[jax.Array, jax.Array]  # LSTM (c, h), each float32 [B, H]


@dataclasses.dataclass(frozen=True)
class SequenceModelConfig:
    """Architecture of both baselines.

    Attributes:
      frame_size: S, frames are [S, S, 3].
      num_downsamples: n stride-2 stages of the torso (grid h = S / 2**n).
      hidden, num_res_blocks, res_bottleneck: torso widths (as the frame VQVAE).
      grid_channels: D, channels of the torso's grid (encoder out, decoder in).
      embed_dim: E, frame embedding fed to the LSTM.
      lstm_size: H, LSTM state.
      num_actions: A (``envs.maze.NUM_ACTIONS`` = 6).
      latent_dim: Z, per-step Gaussian latent (GECO VAE only).
      dist_hidden: hidden units of the prior / posterior MLPs (GECO VAE only).
      min_std: floor of the Gaussian standard deviations.
    """

    frame_size: int = 64
    num_downsamples: int = 2
    hidden: int = 64
    num_res_blocks: int = 2
    res_bottleneck: int = 32
    grid_channels: int = 16
    embed_dim: int = 256
    lstm_size: int = 256
    num_actions: int = 6
    latent_dim: int = 32
    dist_hidden: int = 256
    min_std: float = 1e-3

    def torso(self) -> FrameVQVAEConfig:
        """The frame VQVAE config whose encoder / decoder layers are reused."""
        return FrameVQVAEConfig(
            frame_size=self.frame_size,
            num_downsamples=self.num_downsamples,
            hidden=self.hidden,
            num_res_blocks=self.num_res_blocks,
            res_bottleneck=self.res_bottleneck,
            vq=VQConfig(num_codebooks=1, num_codes=1, code_dim=self.grid_channels),
        )


class FrameEmbedding(nn.Module):
    """Frames [N, S, S, 3] (uint8, or float on the 0..255 scale) -> relu embedding [N, E]."""

    config: SequenceModelConfig

    @nn.compact
    def __call__(self, frames: jax.Array) -> jax.Array:
        z = FrameEncoder(self.config.torso(), name="torso")(frames)  # [N, h, h, D]
        return nn.relu(nn.Dense(self.config.embed_dim, name="proj")(z.reshape(z.shape[0], -1)))


class FrameHead(nn.Module):
    """Features [N, F] -> unbounded frame float32 [N, S, S, 3] ([0, 1] scale)."""

    config: SequenceModelConfig

    @nn.compact
    def __call__(self, features: jax.Array) -> jax.Array:
        c = self.config
        g = c.frame_size // 2**c.num_downsamples
        grid = nn.Dense(g * g * c.grid_channels, name="proj")(features)
        grid = nn.relu(grid.reshape(features.shape[0], g, g, c.grid_channels))
        return FrameDecoder(c.torso(), name="torso")(grid)


class GaussianHead(nn.Module):
    """MLP features [B, F] -> (mean, std) each float32 [B, Z], std >= min_std."""

    latent_dim: int
    hidden: int
    min_std: float

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = nn.relu(nn.Dense(self.hidden, name="hidden")(x))
        out = nn.Dense(2 * self.latent_dim, name="out")(x)
        mean, raw = jnp.split(out, 2, axis=-1)
        return mean, jax.nn.softplus(raw) + self.min_std


class LSTMFramePredictor(nn.Module):
    """Deterministic next-frame predictor (one-step methods; see module docstring)."""

    config: SequenceModelConfig

    def setup(self):
        self.encoder = FrameEmbedding(self.config)
        self.cell = nn.OptimizedLSTMCell(self.config.lstm_size)
        self.head = FrameHead(self.config)

    def embed(self, frames: jax.Array) -> jax.Array:
        """[N, S, S, 3] -> [N, E]."""
        return self.encoder(frames)

    def step(
        self, carry: Carry, embedding: jax.Array, action: jax.Array
    ) -> tuple[Carry, jax.Array]:
        """(carry, e_t [B, E], onehot(a_t) [B, A]) -> (carry, h_t [B, H])."""
        return self.cell(carry, jnp.concatenate([embedding, action], axis=-1))

    def decode(self, h: jax.Array) -> jax.Array:
        """h [N, H] -> x^ [N, S, S, 3]."""
        return self.head(h)

    def __call__(self, frames: jax.Array, actions: jax.Array) -> jax.Array:
        """One step from a zero state (used to create the parameters):
        frames [B, S, S, 3], onehot actions [B, A] -> next frame [B, S, S, 3]."""
        carry = initial_carry(frames.shape[0], self.config.lstm_size)
        _, h = self.step(carry, self.embed(frames), actions)
        return self.decode(h)


class GecoSequenceVAE(nn.Module):
    """Sequential Gaussian VAE (one-step methods; see module docstring)."""

    config: SequenceModelConfig

    def setup(self):
        c = self.config
        self.encoder = FrameEmbedding(c)
        self.cell = nn.OptimizedLSTMCell(c.lstm_size)
        self.prior_net = GaussianHead(c.latent_dim, c.dist_hidden, c.min_std)
        self.posterior_net = GaussianHead(c.latent_dim, c.dist_hidden, c.min_std)
        self.head = FrameHead(c)

    def embed(self, frames: jax.Array) -> jax.Array:
        """[N, S, S, 3] -> [N, E]."""
        return self.encoder(frames)

    def prior(self, h: jax.Array, prev_action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """p(z_t | h_{t-1} [B, H], u_t [B, A]) -> (mean, std) [B, Z]."""
        return self.prior_net(jnp.concatenate([h, prev_action], axis=-1))

    def posterior(self, h: jax.Array, prev_action: jax.Array, embedding: jax.Array):
        """q(z_t | h_{t-1} [B, H], u_t [B, A], e_t [B, E]) -> (mean, std) [B, Z]."""
        return self.posterior_net(jnp.concatenate([h, prev_action, embedding], axis=-1))

    def step(self, carry: Carry, z: jax.Array, prev_action: jax.Array) -> tuple[Carry, jax.Array]:
        """(carry, z_t [B, Z], u_t [B, A]) -> (carry, h_t [B, H])."""
        return self.cell(carry, jnp.concatenate([z, prev_action], axis=-1))

    def decode(self, h: jax.Array, z: jax.Array) -> jax.Array:
        """(h_t [N, H], z_t [N, Z]) -> x^_t [N, S, S, 3]."""
        return self.head(jnp.concatenate([h, z], axis=-1))

    def __call__(self, frames: jax.Array, prev_actions: jax.Array) -> jax.Array:
        """One posterior-mean step from a zero state (creates every parameter):
        frames [B, S, S, 3], u [B, A] -> x^ [B, S, S, 3]."""
        carry = initial_carry(frames.shape[0], self.config.lstm_size)
        h = carry[1]
        mean, _ = self.posterior(h, prev_actions, self.embed(frames))
        self.prior(h, prev_actions)
        _, h = self.step(carry, mean, prev_actions)
        return self.decode(h, mean)


# ------------------------------------------------------------------ helpers
def initial_carry(batch: int, size: int) -> Carry:
    """Zero LSTM state (c, h), each float32 [batch, size]."""
    return jnp.zeros((batch, size), jnp.float32), jnp.zeros((batch, size), jnp.float32)


def one_hot_actions(actions: jax.Array, num_actions: int) -> jax.Array:
    """int [..., T] -> float32 [..., T, A]."""
    return jax.nn.one_hot(actions, num_actions, dtype=jnp.float32)


def previous_actions(actions: jax.Array, num_actions: int) -> jax.Array:
    """u_t = onehot(a_{t-1}) for t = 0..T: int [B, T] -> float32 [B, T+1, A], row 0 zeros."""
    onehot = one_hot_actions(actions, num_actions)
    return jnp.concatenate([jnp.zeros_like(onehot[:, :1]), onehot], axis=1)


def feedback_frames(pred: jax.Array) -> jax.Array:
    """Unbounded prediction [..., S, S, 3] ([0, 1] scale) -> encoder input on the 0..255 scale."""
    return jnp.clip(pred, 0.0, 1.0) * 255.0


def _time_major(x: jax.Array) -> jax.Array:
    return jnp.swapaxes(x, 0, 1)


def _apply_flat(fn, x: jax.Array) -> jax.Array:
    """Applies fn to [B, T, ...] as [B * T, ...] and restores [B, T, ...]."""
    b, t = x.shape[:2]
    y = fn(x.reshape(b * t, *x.shape[2:]))
    return y.reshape(b, t, *y.shape[1:])


# ------------------------------------------------------------------ LSTM
def lstm_teacher_forced(
    model: LSTMFramePredictor, params, frames: jax.Array, actions: jax.Array
) -> tuple[Carry, jax.Array]:
    """Observed frames x_0..x_{T-1} [B, T, S, S, 3] and actions a_0..a_{T-1} int [B, T]
    -> (carry after step T-1, predictions x^_1..x^_T float32 [B, T, S, S, 3])."""
    v = {"params": params}
    emb = _apply_flat(lambda f: model.apply(v, f, method=model.embed), frames)
    acts = one_hot_actions(actions, model.config.num_actions)

    def body(carry, xs):
        e, a = xs
        return model.apply(v, carry, e, a, method=model.step)

    carry0 = initial_carry(frames.shape[0], model.config.lstm_size)
    carry, hs = jax.lax.scan(body, carry0, (_time_major(emb), _time_major(acts)))
    preds = _apply_flat(lambda h: model.apply(v, h, method=model.decode), _time_major(hs))
    return carry, preds


def lstm_free_running(
    model: LSTMFramePredictor, params, carry: Carry, frame: jax.Array, actions: jax.Array
) -> jax.Array:
    """Open loop from x^_t [B, S, S, 3] (unbounded, [0, 1] scale) with actions
    a_t..a_{t+N-1} int [B, N] -> x^_{t+1}..x^_{t+N} float32 [B, N, S, S, 3]."""
    v = {"params": params}
    acts = one_hot_actions(actions, model.config.num_actions)

    def body(state, a):
        carry, prev = state
        e = model.apply(v, feedback_frames(prev), method=model.embed)
        carry, h = model.apply(v, carry, e, a, method=model.step)
        pred = model.apply(v, h, method=model.decode)
        return (carry, pred), pred

    _, preds = jax.lax.scan(body, (carry, frame), _time_major(acts))
    return _time_major(preds)


# ------------------------------------------------------------------ GECO VAE
class ObserveOutput(NamedTuple):
    """``geco_observe`` outputs (T observed frames).

    Attributes:
      carry: LSTM state after the last frame.
      recon: float32 [B, T, S, S, 3] unbounded x^_t from posterior samples.
      prior_mean, prior_std, post_mean, post_std: float32 [B, T, Z].
    """

    carry: Carry
    recon: jax.Array
    prior_mean: jax.Array
    prior_std: jax.Array
    post_mean: jax.Array
    post_std: jax.Array


def geco_observe(
    model: GecoSequenceVAE, params, frames: jax.Array, prev_actions: jax.Array, key: jax.Array
) -> ObserveOutput:
    """Posterior pass over frames x_0..x_{T-1} [B, T, S, S, 3] with u_0..u_{T-1}
    float32 [B, T, A] (``previous_actions``); z_t ~ q by reparameterisation."""
    v = {"params": params}
    b, t = frames.shape[:2]
    emb = _apply_flat(lambda f: model.apply(v, f, method=model.embed), frames)
    noise = jax.random.normal(key, (t, b, model.config.latent_dim))

    def body(carry, xs):
        e, u, eps = xs
        h_prev = carry[1]
        pm, ps = model.apply(v, h_prev, u, method=model.prior)
        qm, qs = model.apply(v, h_prev, u, e, method=model.posterior)
        z = qm + qs * eps
        carry, h = model.apply(v, carry, z, u, method=model.step)
        return carry, (h, z, pm, ps, qm, qs)

    carry0 = initial_carry(b, model.config.lstm_size)
    carry, outs = jax.lax.scan(body, carry0, (_time_major(emb), _time_major(prev_actions), noise))
    h, z, pm, ps, qm, qs = (_time_major(o) for o in outs)
    recon = _decode_geco(model, v, h, z)
    return ObserveOutput(carry, recon, pm, ps, qm, qs)


def geco_imagine(
    model: GecoSequenceVAE, params, carry: Carry, prev_actions: jax.Array, key: jax.Array
) -> jax.Array:
    """Prior rollout with u float32 [B, N, A] -> x^ float32 [B, N, S, S, 3] (unbounded)."""
    v = {"params": params}
    b, n = prev_actions.shape[:2]
    noise = jax.random.normal(key, (n, b, model.config.latent_dim))

    def body(carry, xs):
        u, eps = xs
        pm, ps = model.apply(v, carry[1], u, method=model.prior)
        z = pm + ps * eps
        carry, h = model.apply(v, carry, z, u, method=model.step)
        return carry, (h, z)

    _, (h, z) = jax.lax.scan(body, carry, (_time_major(prev_actions), noise))
    return _decode_geco(model, v, _time_major(h), _time_major(z))


def _decode_geco(model: GecoSequenceVAE, v, h: jax.Array, z: jax.Array) -> jax.Array:
    b, t = h.shape[:2]
    out = model.apply(
        v, h.reshape(b * t, -1), z.reshape(b * t, -1), method=model.decode
    )  # [B * T, S, S, 3]
    return out.reshape(b, t, *out.shape[1:])


def gaussian_kl(qm: jax.Array, qs: jax.Array, pm: jax.Array, ps: jax.Array) -> jax.Array:
    """KL(N(qm, qs^2) || N(pm, ps^2)) in nats, summed over the last axis: [..., Z] -> [...]."""
    kl = jnp.log(ps / qs) + (qs**2 + (qm - pm) ** 2) / (2.0 * ps**2) - 0.5
    return jnp.sum(kl, axis=-1)
