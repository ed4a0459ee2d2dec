"""Batched, jit-compiled rollouts of the maze sequence baselines.

Contract (x_t frames, a_t the action taken at x_t):

* inputs: prefix frames x_0..x_{T0-1} uint8 [B, T0, S, S, 3] and actions
  a_0..a_{T_max-1} int [B, T_max], 1 <= T0 <= T_max;
* output: uint8 [B, k, T_max, S, S, 3], ``out[:, :, t]`` is frame x_{t+1}.
  ``out[:, :, T0-1:]`` are the open-loop frames x_{T0}..x_{T_max}; earlier ones are
  conditioned on the observed frames (LSTM: one-step predictions from the
  teacher-forced prefix; GECO: reconstructions from posterior samples).

LSTM: deterministic, computed once and repeated k times (the key is ignored).
GECO VAE: k independent samples per prefix (posterior samples on the prefix,
prior samples after it).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from networks import maze_sequence_models as msm

KINDS = ("lstm", "geco_vae")


def to_uint8(frames: jax.Array) -> jax.Array:
    """Unbounded [0, 1]-scale frames -> uint8 (clipped, rounded)."""
    return jnp.round(jnp.clip(frames, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def check_rollout_inputs(prefix, actions, config: msm.SequenceModelConfig) -> None:
    """ValueError naming the input unless prefix is uint8 [B, T0, S, S, 3] and
    actions int [B, T_max] in [0, A) with T0 <= T_max."""
    s = config.frame_size
    shape, dtype = tuple(np.shape(prefix)), getattr(prefix, "dtype", None)
    if dtype != np.uint8 or len(shape) != 5 or shape[2:] != (s, s, 3) or shape[1] < 1:
        raise ValueError(
            f"prefix_frames: expected uint8 [B, T0>=1, {s}, {s}, 3], got {dtype} {shape}"
        )
    ashape, adtype = tuple(np.shape(actions)), getattr(actions, "dtype", None)
    if adtype is None or not np.issubdtype(adtype, np.integer) or len(ashape) != 2:
        raise ValueError(f"actions: expected int [B, T_max], got {adtype} {ashape}")
    if ashape[0] != shape[0]:
        raise ValueError(f"actions: batch {ashape[0]} differs from prefix_frames' {shape[0]}")
    if ashape[1] < shape[1]:
        raise ValueError(f"actions: T_max {ashape[1]} is shorter than the prefix T0 {shape[1]}")
    a = np.asarray(actions)
    if a.size and (a.min() < 0 or a.max() >= config.num_actions):
        raise ValueError(
            f"actions: values must be in [0, {config.num_actions}), got {a.min()}..{a.max()}"
        )


def _rollout_lstm(model, params, prefix, actions):
    t0 = prefix.shape[1]
    carry, observed = msm.lstm_teacher_forced(model, params, prefix, actions[:, :t0])
    if actions.shape[1] == t0:
        return observed
    imagined = msm.lstm_free_running(model, params, carry, observed[:, -1], actions[:, t0:])
    return jnp.concatenate([observed, imagined], axis=1)


def _rollout_geco(model, params, prefix, actions, key):
    t0 = prefix.shape[1]
    u = msm.previous_actions(actions, model.config.num_actions)  # [B, T_max+1, A]
    k_obs, k_prior = jax.random.split(key)
    obs = msm.geco_observe(model, params, prefix, u[:, :t0], k_obs)
    imagined = msm.geco_imagine(model, params, obs.carry, u[:, t0:], k_prior)
    return jnp.concatenate([obs.recon[:, 1:], imagined], axis=1)


def _sample(model, kind, params, prefix, actions, key, num_samples):
    b = prefix.shape[0]
    if kind == "lstm":
        out = to_uint8(_rollout_lstm(model, params, prefix, actions))
        return jnp.broadcast_to(out[:, None], (b, num_samples, *out.shape[1:]))
    rep = lambda x: jnp.repeat(x, num_samples, axis=0)  # noqa: E731  [B * k, ...], sample-minor
    out = to_uint8(_rollout_geco(model, params, rep(prefix), rep(actions), key))
    return out.reshape(b, num_samples, *out.shape[1:])


class Sampler:
    """``sampler(params, prefix_frames, actions, key, num_samples)`` -> uint8
    [B, k, T_max, S, S, 3] (see the module docstring)."""

    def __init__(self, network, kind: str):
        if kind not in KINDS:
            raise ValueError(f"model.kind {kind!r} not in {KINDS}")
        self.network, self.kind = network, kind
        self._sample = jax.jit(
            functools.partial(_sample, network, kind), static_argnames=("num_samples",)
        )

    def __call__(self, params, prefix_frames, actions, key=None, num_samples: int = 1):
        check_rollout_inputs(prefix_frames, actions, self.network.config)
        if num_samples < 1:
            raise ValueError(f"num_samples: must be >= 1, got {num_samples}")
        key = jax.random.PRNGKey(0) if key is None else key
        return self._sample(
            params,
            jnp.asarray(prefix_frames),
            jnp.asarray(actions, jnp.int32),
            key,
            num_samples=int(num_samples),
        )
