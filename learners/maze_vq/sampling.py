"""Sampling imagined futures from the maze prior, decoded to frame codes / pixels.

``sample_latents``: given ``T0`` ground-truth steps' latents and the actions of all
``T`` steps, draws ``k`` continuations per prefix autoregressively. One jitted
``lax.fori_loop`` over the ``P = T * (1 + M)`` positions of a fixed-size token
buffer runs the Transformer one position at a time with a key/value cache
(``MazeTransformer.step``): O(P) steps of O(P) attention, no recompute. At each
position the next token is the given one (an action, or a latent of the
prefix) or a sample of ``softmax(logits / temperature)`` (argmax when
``temperature <= 0``). Prefix latents are returned unchanged.

Long rollouts (``T > max_steps``, the prior's training window ``W``) slide a
window: chunk after chunk, a fresh window of ``W`` steps holds the last
``context_steps`` known / sampled steps' latents at positions ``0..`` (with the
matching slice of the actions) and the rest of the window is sampled; the
prior never sees a position beyond ``W``. The first chunk is conditioned on the
whole prefix when ``T0 < W``, else on its last ``context_steps`` steps. One
jitted window function (fixed shapes; the last chunk pads its actions and drops
the extra steps). ``T <= W`` is the single-window sampler above, unchanged.

``rollout`` chains: state-VQVAE encoder (prefix frame codes -> latents) ->
``sample_latents`` -> state-VQVAE decoder (latents -> argmax frame codes). The
encoder and decoder are LSTMs over time and run on sequences of any length
(the windows they were trained on are not a limit, but longer sequences are
outside their training distribution). ``codes_to_frames`` turns frame codes into
pixels with anything that has the ``FrameCoder.decode`` method (int [N, h, w] ->
float32 [N, S, S, 3] in [0, 1]). ``load_maze_vq(run_dir)`` restores both stages
of a ``python -m learners.maze_vq`` workdir.
"""

from __future__ import annotations

import functools
import os
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from networks.maze_transformer import MazeTransformer, init_cache, interleave
from runstore.runs import checkpoint_step, read_config


def _check_int(x, ndim: int, name: str) -> tuple[int, ...]:
    shape, dtype = tuple(np.shape(x)), getattr(x, "dtype", None)
    if dtype is None or not np.issubdtype(dtype, np.integer) or len(shape) != ndim:
        raise ValueError(f"{name}: expected an int array of rank {ndim}, got {dtype} {shape}")
    return shape


def _draw(logits, key, temperature: float):
    if temperature > 0:
        return jax.random.categorical(key, logits / temperature, axis=-1)
    return jnp.argmax(logits, -1)


def _fill(network, params, tokens, known, keys, temperature: float, num_prefix: int = 0):
    """Runs the cached prior over every position of tokens int32 [N, P]; position
    ``p + 1`` becomes a draw from the outputs at ``p`` unless ``known[p + 1]``.
    The first ``num_prefix`` positions (static; all known) run in one causal pass
    (``MazeTransformer.prefill``) instead of position by position: same outputs.
    Returns (tokens, values, rewards) [N, P]."""
    n, length = tokens.shape
    num_prefix = min(int(num_prefix), length)

    def write(tokens, p, drawn):
        """Position ``p + 1`` becomes ``drawn`` unless it is known or past the end."""
        nxt = jnp.minimum(p + 1, length - 1)
        ok = (p + 1 < length) & ~known[nxt]
        return tokens.at[:, nxt].set(jnp.where(ok, drawn.astype(jnp.int32), tokens[:, nxt]))

    def body(p, carry):
        tokens, cache, values, rewards = carry
        out, cache = network.apply({"params": params}, tokens[:, p], p, cache, method="step")
        tokens = write(tokens, p, _draw(out.logits, keys[p], temperature))
        return tokens, cache, values.at[:, p].set(out.value), rewards.at[:, p].set(out.reward)

    zeros = jnp.zeros((n, length), jnp.float32)
    cache = init_cache(network.config, n, length)
    values, rewards = zeros, zeros
    if num_prefix:
        out, cache = network.apply(
            {"params": params}, tokens[:, :num_prefix], cache, method="prefill"
        )
        last = num_prefix - 1
        tokens = write(tokens, last, _draw(out.logits[:, last], keys[last], temperature))
        values = values.at[:, :num_prefix].set(out.value)
        rewards = rewards.at[:, :num_prefix].set(out.reward)
    carry = (tokens, cache, values, rewards)
    tokens, _, values, rewards = jax.lax.fori_loop(num_prefix, length, body, carry)
    return tokens, values, rewards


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
    tokens, values, rewards = _fill(network, params, tokens, known, keys, temperature, t0 * s)
    shape = (b, num_samples, t, s)
    return (
        tokens.reshape(shape)[..., 1:],
        values.reshape(shape)[..., -1],
        rewards.reshape(shape)[..., -1],
    )


@functools.partial(jax.jit, static_argnames=("network", "num_known", "temperature"))
def _sample_window(network, params, latents, actions, num_known: int, key, temperature: float):
    """One window of W steps: latents int32 [N, W, M] (the first ``num_known`` steps
    given; static, so the known steps run as one prefill: at most two values, the
    first window's and the context), actions int32 [N, W] -> (latents, values,
    rewards)."""
    n, w, m = latents.shape
    s = network.config.step_len
    positions = jnp.arange(w * s)
    known = (positions < num_known * s) | (positions % s == 0)
    keys = jax.random.split(key, w * s)
    tokens, values, rewards = _fill(
        network, params, interleave(actions, latents), known, keys, temperature, num_known * s
    )
    shape = (n, w, s)
    return (
        tokens.reshape(shape)[..., 1:],
        values.reshape(shape)[..., -1],
        rewards.reshape(shape)[..., -1],
    )


def default_context_steps(max_steps: int) -> int:
    """``max_steps // 2``, at least 1."""
    return max(1, int(max_steps) // 2)


def check_context_steps(context_steps: int | None, max_steps: int) -> int:
    """The context of the sliding window (default ``max_steps // 2``); ValueError
    unless in ``[1, max_steps - 1]``."""
    if context_steps is None:
        context_steps = default_context_steps(max_steps)
    if isinstance(context_steps, bool) or not isinstance(context_steps, (int, np.integer)):
        raise ValueError(f"context_steps: expected an int, got {context_steps!r}")
    if not 1 <= int(context_steps) <= max_steps - 1:
        raise ValueError(
            f"context_steps: must be in [1, max_steps - 1 = {max_steps - 1}], got {context_steps}"
        )
    return int(context_steps)


def _sample_sliding(network, params, prefix, actions, key, num_samples, temperature, context):
    """Windowed sampling of T > max_steps steps (see the module docstring)."""
    w = network.config.max_steps
    (b, t0, m), t = prefix.shape, actions.shape[1]
    n = b * num_samples
    latents = np.zeros((n, t, m), np.int32)
    latents[:, :t0] = np.repeat(prefix.astype(np.int32), num_samples, 0)  # b-major
    actions = np.repeat(actions.astype(np.int32), num_samples, 0)
    values = np.full((n, t), np.nan, np.float32)
    rewards = np.full((n, t), np.nan, np.float32)
    known = t0 if t0 < w else context
    start, done, chunk = t0 - known, t0, 0  # window [start, start + w); start + known == done
    while done < t:
        stop = min(start + w, t)
        win_latents = np.zeros((n, w, m), np.int32)
        win_latents[:, :known] = latents[:, start:done]
        win_actions = np.zeros((n, w), np.int32)  # padding past T: sampled, then dropped
        win_actions[:, : stop - start] = actions[:, start:stop]
        out = _sample_window(
            network,
            params,
            win_latents,
            win_actions,
            int(known),
            jax.random.fold_in(key, chunk),
            temperature=temperature,
        )
        out_latents, out_values, out_rewards = (np.asarray(x) for x in jax.device_get(out))
        latents[:, done:stop] = out_latents[:, known : stop - start]
        first = start if chunk == 0 else done  # prefix steps in the first window get outputs
        values[:, first:stop] = out_values[:, first - start : stop - start]
        rewards[:, first:stop] = out_rewards[:, first - start : stop - start]
        done, chunk = stop, chunk + 1
        known, start = context, stop - context
    return (
        jnp.asarray(latents.reshape(b, num_samples, t, m)),
        jnp.asarray(values.reshape(b, num_samples, t)),
        jnp.asarray(rewards.reshape(b, num_samples, t)),
    )


def sample_latents(
    network: MazeTransformer,
    params,
    prefix_latents,
    actions,
    key: jax.Array,
    num_samples: int = 1,
    temperature: float = 1.0,
    context_steps: int | None = None,
) -> dict[str, jax.Array]:
    """k continuations of each prefix.

    Args:
      network: the prior module; params: its parameters.
      prefix_latents: int [B, T0, M] ground-truth latents of the first T0 steps.
      actions: int [B, T] the action before each of the T steps (T >= T0).
      key: PRNG key; num_samples: k; temperature: <= 0 is greedy (k identical).
      context_steps: for ``T > max_steps``, the known / sampled steps each window
        is conditioned on (default ``max_steps // 2``, in ``[1, max_steps - 1]``);
        unused when ``T <= max_steps`` (one window, as trained).

    Returns:
      ``latents`` int32 [B, k, T, M] (``[:, :, :T0]`` equals the prefix), and the
      prior's per-step ``values`` / ``rewards`` float32 [B, k, T] (sliding
      windows: NaN at prefix steps before the first window).
    """
    c = network.config
    b, t0, m = _check_int(prefix_latents, 3, "prefix_latents")
    if m != c.num_codebooks:
        raise ValueError(f"prefix_latents: expected [B, T0, {c.num_codebooks}], got {(b, t0, m)}")
    ab, t = _check_int(actions, 2, "actions")
    if ab != b or not 1 <= t0 <= t:
        raise ValueError(f"actions: expected [B={b}, T] with 1 <= T0={t0} <= T, got {(ab, t)}")
    if int(num_samples) < 1:
        raise ValueError(f"num_samples: must be >= 1, got {num_samples}")
    if context_steps is not None or t > c.max_steps:
        context = check_context_steps(context_steps, c.max_steps)
    for name, x, high in (
        ("prefix_latents", prefix_latents, c.num_codes),
        ("actions", actions, c.num_actions + 1),
    ):
        x = np.asarray(x)
        if x.size and (x.min() < 0 or x.max() >= high):
            raise ValueError(f"{name}: values must be in [0, {high}), got [{x.min()}, {x.max()}]")
    if t > c.max_steps:
        latents, values, rewards = _sample_sliding(
            network,
            params,
            np.asarray(prefix_latents),
            np.asarray(actions),
            key,
            int(num_samples),
            float(temperature),
            context,
        )
    else:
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


def decode_latents(state_learner, state, latents, actions, max_logits: int = 2**26) -> jax.Array:
    """Argmax frame codes int32 [..., T, h, w] of latents int [..., T, M] (leading dims
    flattened for the state VQVAE decoder) and the matching actions int [..., T].

    Rows are decoded in equal, zero-padded chunks of at most ``max_logits`` logits
    (one compile; long rollouts of many samples would otherwise hold every
    ``[N, T, h, w, K_frame]`` logit at once)."""
    latents, actions = jnp.asarray(latents), jnp.asarray(actions)
    lead, (t, m) = latents.shape[:-2], latents.shape[-2:]
    flat_l = latents.reshape(-1, t, m)
    flat_a = jnp.broadcast_to(actions, (*lead, t)).reshape(-1, t)
    n = flat_l.shape[0]
    mc = state_learner.model_config
    rows = max(1, min(n, int(max_logits) // max(1, t * mc.grid_size**2 * mc.num_frame_codes)))
    out = []
    for s in range(0, n, rows):
        chunk_l, chunk_a = flat_l[s : s + rows], flat_a[s : s + rows]
        real = chunk_l.shape[0]
        if real < rows:
            chunk_l = jnp.pad(chunk_l, ((0, rows - real), (0, 0), (0, 0)))
            chunk_a = jnp.pad(chunk_a, ((0, rows - real), (0, 0)))
        logits = state_learner.decode_indices(state, chunk_l, chunk_a)
        out.append(jnp.argmax(logits, -1).astype(jnp.int32)[:real])
    codes = out[0] if len(out) == 1 else jnp.concatenate(out)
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
    context_steps: int | None = None,
) -> dict[str, jax.Array]:
    """Imagined futures from ground-truth frame codes.

    Args:
      codes: int [B, T0, h, w] frame codes of the first T0 steps.
      actions: int [B, T] the action before each step (see ``learners.maze_vq.data``);
        T may exceed the prior's ``max_steps`` (sliding windows, ``context_steps``).

    Returns: ``latents`` [B, k, T, M], ``codes`` int32 [B, k, T, h, w] (decoded),
    ``values`` / ``rewards`` [B, k, T].
    """
    shape = _check_int(codes, 4, "codes")
    actions = jnp.asarray(actions)
    t0 = shape[1]
    prefix = state_learner.encode(state_state, jnp.asarray(codes), actions[:, :t0])
    out = sample_latents(
        prior_learner.network,
        prior_state.params,
        prefix,
        actions,
        key,
        num_samples,
        temperature,
        context_steps,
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


# ------------------------------------------------------------------ loading runs


class MazeVQModel(NamedTuple):
    """Both stages of a maze_vq workdir, restored (``load_maze_vq``)."""

    state_learner: Any
    state_state: Any
    prior_learner: Any
    prior_state: Any
    state_dir: str
    prior_dir: str


def load_maze_vq(run_dir: str, step: int | None = None, state_step: int | None = None):
    """Restores a ``python -m learners.maze_vq`` workdir: ``run_dir/prior`` (at ``step``,
    default the newest readable) and its state VQVAE (``prior.state_checkpoint`` of
    the prior's saved config, default ``run_dir/state``; at ``state_step``, default
    the newest readable),
    each from its own ``config.json`` and Orbax checkpoints, as the learners save
    them. Returns a ``MazeVQModel``; ValueError naming the path for a missing
    directory, config or checkpoint, a run of another kind or mismatched stages."""
    from learners.maze_vq.prior_learner import restore_state as restore_prior
    from learners.maze_vq.state_learner import restore_state as restore_state_vqvae

    run_dir = str(run_dir)
    if not os.path.isdir(run_dir):
        raise ValueError(f"maze_vq run {run_dir!r}: no such directory")
    prior_dir = os.path.join(run_dir, "prior")
    if not os.path.isdir(prior_dir) and os.path.isfile(os.path.join(run_dir, "config.json")):
        raise ValueError(
            f"maze_vq run {run_dir!r} is a single learner run, not a maze_vq workdir "
            "with state/ and prior/ runs"
        )
    prior_cfg = read_config(prior_dir, "maze_vq prior run")
    if not {"data", "state", "prior"} <= set(prior_cfg) or "model" not in prior_cfg["prior"]:
        raise ValueError(
            f"maze_vq prior run {prior_dir!r}: config.json is not a maze_vq config "
            f"(keys {sorted(prior_cfg)})"
        )
    state_dir = prior_cfg["prior"].get("state_checkpoint") or os.path.join(run_dir, "state")
    state_cfg = read_config(state_dir, "maze_vq state run")
    if not {"data", "state"} <= set(state_cfg) or "model" not in state_cfg["state"]:
        raise ValueError(
            f"maze_vq state run {state_dir!r}: config.json is not a maze_vq config "
            f"(keys {sorted(state_cfg)})"
        )
    pairs = (
        ("state.vq.num_codebooks", lambda c: c["state"]["vq"]["num_codebooks"]),
        ("state.vq.num_codes", lambda c: c["state"]["vq"]["num_codes"]),
        ("data.num_actions", lambda c: c["data"]["num_actions"]),
    )
    for key, get in pairs:
        if get(prior_cfg) != get(state_cfg):
            raise ValueError(
                f"maze_vq run {run_dir!r}: {key} is {get(prior_cfg)} in {prior_dir!r} "
                f"but {get(state_cfg)} in {state_dir!r}"
            )
    prior_ckpt, _ = checkpoint_step(prior_dir, step, "maze_vq prior run")  # names what
    state_ckpt, _ = checkpoint_step(state_dir, state_step, "maze_vq state run")  # is missing
    state_learner, state_state = restore_state_vqvae(
        ml_collections.ConfigDict(state_cfg), state_ckpt, state_step
    )
    prior_learner, prior_state = restore_prior(
        ml_collections.ConfigDict(prior_cfg), prior_ckpt, step
    )
    return MazeVQModel(
        state_learner,
        state_state,
        prior_learner,
        prior_state,
        os.path.abspath(state_dir),
        os.path.abspath(prior_dir),
    )
