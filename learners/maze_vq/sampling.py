"""Sampling imagined futures from the maze prior, decoded to frame codes / pixels.

``sample_latents``: given ``T0`` ground-truth steps' latents and the actions of all
``T`` steps, draws ``k`` continuations per prefix autoregressively. One jitted
``lax.fori_loop`` over the ``P = T * (1 + M)`` positions of a fixed-size token
buffer runs the Transformer one position at a time with a key/value cache
(``MazeTransformer.step``): O(P) steps of O(P) attention, no recompute. At each
position the next token is the given one (an action, or a latent of the
prefix) or a sample of ``softmax(logits / temperature)`` (argmax when
``temperature <= 0``). Prefix latents are returned unchanged.

``rollout`` chains: state-VQVAE encoder (prefix frame codes -> latents) ->
``sample_latents`` -> state-VQVAE decoder (latents -> argmax frame codes);
``codes_to_frames`` turns frame codes into pixels with anything that has the
``FrameCoder.decode`` method (int [N, h, w] -> float32 [N, S, S, 3] in [0, 1]).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from networks.maze_transformer import MazeTransformer, init_cache, interleave


def _check_int(x, ndim: int, name: str) -> tuple[int, ...]:
    shape, dtype = tuple(np.shape(x)), getattr(x, "dtype", None)
    if dtype is None or not np.issubdtype(dtype, np.integer) or len(shape) != ndim:
        raise ValueError(f"{name}: expected an int array of rank {ndim}, got {dtype} {shape}")
    return shape


@functools.partial(jax.jit, static_argnums=(0, 5, 6))
def _sample(network, params, prefix, actions, key, num_samples: int, temperature: float):
    c = network.config
    b, t0, m = prefix.shape
    t, s = actions.shape[1], c.step_len
    n, length = b * num_samples, t * s
    prefix = jnp.repeat(prefix.astype(jnp.int32), num_samples, 0)  # [B*k, T0, M], b-major
    actions = jnp.repeat(actions.astype(jnp.int32), num_samples, 0)
    latents = jnp.zeros((n, t, m), jnp.int32).at[:, :t0].set(prefix)
    tokens = interleave(actions, latents)  # [B*k, P]
    positions = jnp.arange(length)
    known = (positions < t0 * s) | (positions % s == 0)
    keys = jax.random.split(key, length)

    def body(p, carry):
        tokens, cache, values, rewards = carry
        out, cache = network.apply({"params": params}, tokens[:, p], p, cache, method="step")
        if temperature > 0:
            drawn = jax.random.categorical(keys[p], out.logits / temperature, axis=-1)
        else:
            drawn = jnp.argmax(out.logits, -1)
        nxt = jnp.minimum(p + 1, length - 1)
        write = (p + 1 < length) & ~known[nxt]
        tokens = tokens.at[:, nxt].set(jnp.where(write, drawn.astype(jnp.int32), tokens[:, nxt]))
        return tokens, cache, values.at[:, p].set(out.value), rewards.at[:, p].set(out.reward)

    zeros = jnp.zeros((n, length), jnp.float32)
    carry = (tokens, init_cache(c, n, length), zeros, zeros)
    tokens, _, values, rewards = jax.lax.fori_loop(0, length, body, carry)
    shape = (b, num_samples, t, s)
    return (
        tokens.reshape(shape)[..., 1:],
        values.reshape(shape)[..., -1],
        rewards.reshape(shape)[..., -1],
    )


def sample_latents(
    network: MazeTransformer,
    params,
    prefix_latents,
    actions,
    key: jax.Array,
    num_samples: int = 1,
    temperature: float = 1.0,
) -> dict[str, jax.Array]:
    """k continuations of each prefix.

    Args:
      network: the prior module; params: its parameters.
      prefix_latents: int [B, T0, M] ground-truth latents of the first T0 steps.
      actions: int [B, T] the action before each of the T steps (T0 <= T <= T_max).
      key: PRNG key; num_samples: k; temperature: <= 0 is greedy (k identical).

    Returns:
      ``latents`` int32 [B, k, T, M] (``[:, :, :T0]`` equals the prefix), and the
      prior's per-step ``values`` / ``rewards`` float32 [B, k, T].
    """
    c = network.config
    b, t0, m = _check_int(prefix_latents, 3, "prefix_latents")
    if m != c.num_codebooks:
        raise ValueError(f"prefix_latents: expected [B, T0, {c.num_codebooks}], got {(b, t0, m)}")
    ab, t = _check_int(actions, 2, "actions")
    if ab != b or not t0 <= t <= c.max_steps:
        raise ValueError(
            f"actions: expected [B={b}, T] with T0={t0} <= T <= {c.max_steps}, got {(ab, t)}"
        )
    if int(num_samples) < 1:
        raise ValueError(f"num_samples: must be >= 1, got {num_samples}")
    for name, x, high in (
        ("prefix_latents", prefix_latents, c.num_codes),
        ("actions", actions, c.num_actions + 1),
    ):
        x = np.asarray(x)
        if x.size and (x.min() < 0 or x.max() >= high):
            raise ValueError(f"{name}: values must be in [0, {high}), got [{x.min()}, {x.max()}]")
    latents, values, rewards = _sample(
        network,
        params,
        jnp.asarray(prefix_latents),
        jnp.asarray(actions),
        key,
        int(num_samples),
        float(temperature),
    )
    return {"latents": latents, "values": values, "rewards": rewards}


def decode_latents(state_learner, state, latents, actions) -> jax.Array:
    """Argmax frame codes int32 [..., T, h, w] of latents int [..., T, M] (leading dims
    flattened for the state VQVAE decoder) and the matching actions int [..., T]."""
    latents, actions = jnp.asarray(latents), jnp.asarray(actions)
    lead, (t, m) = latents.shape[:-2], latents.shape[-2:]
    flat_a = jnp.broadcast_to(actions, (*lead, t)).reshape(-1, t)
    logits = state_learner.decode_indices(state, latents.reshape(-1, t, m), flat_a)
    codes = jnp.argmax(logits, -1).astype(jnp.int32)
    return codes.reshape(*lead, *codes.shape[1:])


def rollout(
    state_learner,
    state_state,
    prior_learner,
    prior_state,
    codes,
    actions,
    key: jax.Array,
    num_samples: int = 1,
    temperature: float = 1.0,
) -> dict[str, jax.Array]:
    """Imagined futures from ground-truth frame codes.

    Args:
      codes: int [B, T0, h, w] frame codes of the first T0 steps.
      actions: int [B, T] the action before each step (see ``learners.maze_vq.data``).

    Returns: ``latents`` [B, k, T, M], ``codes`` int32 [B, k, T, h, w] (decoded),
    ``values`` / ``rewards`` [B, k, T].
    """
    shape = _check_int(codes, 4, "codes")
    actions = jnp.asarray(actions)
    t0 = shape[1]
    prefix = state_learner.encode(state_state, jnp.asarray(codes), actions[:, :t0])
    out = sample_latents(
        prior_learner.network, prior_state.params, prefix, actions, key, num_samples, temperature
    )
    actions_k = jnp.broadcast_to(actions[:, None], out["latents"].shape[:3])
    out["codes"] = decode_latents(state_learner, state_state, out["latents"], actions_k)
    return out


def codes_to_frames(frame_coder, codes) -> np.ndarray:
    """float32 [..., S, S, 3] pixels in [0, 1] of frame codes int [..., h, w], via
    ``frame_coder.decode`` (e.g. ``learners.frame_vqvae.encoding.FrameCoder``)."""
    codes = np.asarray(codes)
    if codes.ndim < 3:
        raise ValueError(f"codes: expected int [..., h, w], got {codes.shape}")
    frames = np.asarray(frame_coder.decode(codes.reshape(-1, *codes.shape[-2:])))
    return frames.reshape(*codes.shape[:-2], *frames.shape[1:])
