"""The trained maze models as MBRE samplers (``evaluators.mbre.samplers`` protocol).

Importing this module registers two spec names with ``register_sampler``:

* ``maze_vq,run=DIR,frame_vqvae=DIR[,temperature=1.0][,context_steps=N][,step=N][,k=N]``:
  ``DIR`` a ``python -m learners.maze_vq`` workdir with ``state/`` and ``prior/``
  runs (``learners.maze_vq.sampling.load_maze_vq``; ``step`` picks the prior's
  checkpoint, default latest), ``frame_vqvae`` a frame VQVAE run dir
  (``learners.frame_vqvae.encoding.FrameCoder``). Prefix frames -> frame codes
  -> ``sampling.rollout`` (state-VQVAE encoder, the prior sampled in sliding
  windows of its training length, conditioned on ``context_steps`` steps,
  default half the window) -> argmax frame codes -> pixels. Stochastic; ``k``
  is the sampler's own k (default: the evaluation's); also ``state_step=N`` /
  ``frame_step=N`` (the state VQVAE's / frame VQVAE's checkpoint, default latest).
* ``maze_baseline,run=DIR[,step=N][,k=N]``: a ``python -m learners.maze_baselines``
  workdir (``learners.maze_baselines.learner.load_maze_baseline``; the kind is
  in its saved config): the LSTM is deterministic (k = 1), the GECO VAE
  stochastic.

Both return uint8 [k, t_max, S, S, 3] whose first t0 frames are the prefix.
Actions: MBRE's ``actions[t]`` is taken at frame t; the maze_vq models take the
action BEFORE each frame (``START`` before frame 0, the episode's first frame),
the baselines the MBRE convention. Bad runs or inputs raise ValueError naming
the path (``make_sampler`` adds the spec).
"""

from __future__ import annotations

import os

import numpy as np

from evaluators.mbre.reconstruction import Reconstruction
from evaluators.mbre.samplers import register_sampler


def _jax_key(rng: np.random.Generator):
    import jax

    return jax.random.PRNGKey(int(rng.integers(2**31)))


def _optional_int(value, name: str, low: int = 1) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    return int(value)


def _to_uint8(frames: np.ndarray) -> np.ndarray:
    return np.round(np.clip(frames, 0.0, 1.0) * 255.0).astype(np.uint8)


def _check_request(name, prefix, actions, k, t_max, frame_size: int) -> None:
    """ValueError naming the sampler unless prefix uint8 [t0, S, S, 3], t0 <= t_max,
    at least t_max actions and k >= 1."""
    s = frame_size
    if prefix.dtype != np.uint8 or prefix.ndim != 4 or prefix.shape[1:] != (s, s, 3):
        raise ValueError(
            f"{name}: prefix_frames must be uint8 [t0, {s}, {s}, 3] (the model's frames), "
            f"got {prefix.dtype} {prefix.shape}"
        )
    if not 1 <= len(prefix) <= t_max:
        raise ValueError(f"{name}: need 1 <= t0 = {len(prefix)} <= t_max = {t_max}")
    if (
        actions.ndim != 1
        or len(actions) < t_max - 1
        or not np.issubdtype(actions.dtype, np.integer)
    ):
        raise ValueError(f"{name}: actions must be int [t_max={t_max}], got {actions.shape}")
    if int(k) < 1:
        raise ValueError(f"{name}: k must be >= 1, got {k}")


def _check_actions(name, actions: np.ndarray, num_actions: int) -> None:
    """ValueError naming the sampler unless every action is in [0, num_actions)."""
    if actions.size and (actions.min() < 0 or actions.max() >= num_actions):
        raise ValueError(f"{name}: actions must be in [0, {num_actions})")


class MazeVQSampler:
    """Frame VQVAE + state VQVAE + Transformer prior (see the module docstring)."""

    deterministic = False

    def __init__(
        self,
        run: str,
        frame_vqvae: str,
        temperature: float = 1.0,
        context_steps: int | None = None,
        step: int | None = None,
        k: int | None = None,
        state_step: int | None = None,
        frame_step: int | None = None,
        name: str | None = None,
    ):
        from learners.frame_vqvae.encoding import FrameCoder, resolve_checkpoint
        from learners.maze_vq import sampling
        from runstore.runs import checkpoint_step

        self._sampling = sampling
        self.num_samples = _optional_int(k, "k")
        self.temperature = float(temperature)
        self.model = sampling.load_maze_vq(
            str(run), _optional_int(step, "step", 0), _optional_int(state_step, "state_step", 0)
        )
        prior = self.model.prior_learner.model_config
        self.context_steps = sampling.check_context_steps(
            _optional_int(context_steps, "context_steps"), prior.max_steps
        )
        frame_dir = str(frame_vqvae)
        try:
            config, manager_dir = resolve_checkpoint(frame_dir)
        except FileNotFoundError as e:
            raise ValueError(f"frame_vqvae {frame_dir!r}: {e}") from e
        if not {"model", "vq"} <= set(config) or "frame_size" not in config.model:
            raise ValueError(f"frame_vqvae {frame_dir!r}: config.json is not a frame VQVAE config")
        frame_at = _optional_int(frame_step, "frame_step", 0)  # None: the newest readable
        checkpoint_step(os.path.dirname(manager_dir), frame_at, "frame_vqvae")  # or names it
        self.coder = FrameCoder(frame_dir, step=frame_at).load()
        state_mc = self.model.state_learner.model_config
        if (self.coder.grid_size, self.coder.num_codes) != (
            state_mc.grid_size,
            state_mc.num_frame_codes,
        ):
            raise ValueError(
                f"frame_vqvae {frame_dir!r}: {self.coder.grid_size}x{self.coder.grid_size} "
                f"grid of {self.coder.num_codes} codes, but the maze_vq run {run!r} wants "
                f"{state_mc.grid_size}x{state_mc.grid_size} of {state_mc.num_frame_codes}"
            )
        self.num_actions = prior.num_actions
        self.name = name or f"maze_vq,run={run}"

    def sample(self, prefix_frames, actions, k, t_max, rng):
        prefix, actions = np.asarray(prefix_frames), np.asarray(actions)
        _check_request(self.name, prefix, actions, k, t_max, self.coder.frame_size)
        t0 = len(prefix)
        _check_actions(self.name, actions, self.num_actions)
        codes = self.coder.encode(prefix)  # [t0, h, w]
        before = np.concatenate([[self.num_actions], actions[: t_max - 1]]).astype(np.int32)
        m = self.model
        out = self._sampling.rollout(
            m.state_learner,
            m.state_state,
            m.prior_learner,
            m.prior_state,
            codes[None].astype(np.int32),
            before[None],
            _jax_key(rng),
            num_samples=int(k),
            temperature=self.temperature,
            context_steps=self.context_steps,
        )
        frames = _to_uint8(self._sampling.codes_to_frames(self.coder, np.asarray(out["codes"][0])))
        frames[:, :t0] = prefix
        return frames

    def reconstruct(self, frames, actions, rng=None) -> dict[str, Reconstruction]:
        """The whole episode seen (``evaluators.mbre.reconstruction``): ``frame_vqvae``
        (its codes decoded) and ``state_vqvae_posterior`` (the codes through the state
        VQVAE's encoder, quantiser and decoder, argmax codes decoded); uint8 frames."""
        frames, actions = np.asarray(frames), np.asarray(actions)
        t = len(frames)
        _check_request(self.name, frames, actions, 1, t, self.coder.frame_size)
        _check_actions(self.name, actions, self.num_actions)
        codes = self.coder.encode(frames).astype(np.int32)
        before = np.concatenate([[self.num_actions], actions[: t - 1]]).astype(np.int32)
        m = self.model
        latents = m.state_learner.encode(m.state_state, codes[None], before[None])
        decoded = self._sampling.decode_latents(
            m.state_learner, m.state_state, latents, before[None]
        )
        posterior = self._sampling.codes_to_frames(self.coder, np.asarray(decoded)[0])
        return {
            "frame_vqvae": Reconstruction(_to_uint8(self.coder.decode(codes))),
            "state_vqvae_posterior": Reconstruction(_to_uint8(posterior)),
        }


class MazeBaselineSampler:
    """The LSTM predictor or the GECO VAE of ``learners.maze_baselines``."""

    def __init__(
        self, run: str, step: int | None = None, k: int | None = None, name: str | None = None
    ):
        from learners.maze_baselines.learner import load_maze_baseline

        self.learner, self.state = load_maze_baseline(str(run), _optional_int(step, "step", 0))
        self.kind = self.learner.kind
        self.deterministic = self.kind == "lstm"
        self.num_samples = 1 if self.deterministic else _optional_int(k, "k")
        self.run = os.path.abspath(str(run))
        self.name = name or f"maze_baseline,run={run}"
        self._reconstruct_fn = None

    def sample(self, prefix_frames, actions, k, t_max, rng):
        prefix, actions = np.asarray(prefix_frames), np.asarray(actions)
        mc = self.learner.model_config
        _check_request(self.name, prefix, actions, k, t_max, mc.frame_size)
        t0, k = len(prefix), int(k)
        if t0 == t_max:
            return np.broadcast_to(prefix[None], (k, *prefix.shape)).copy()
        _check_actions(self.name, actions, mc.num_actions)
        n = 1 if self.deterministic else k
        # the sampler's out[:, :, t] is frame t + 1: actions a_0 .. a_{t_max-2} give x_1 .. x_{t_max-1}
        out = self.learner.sampler(
            self.state.params,
            prefix[None],
            actions[None, : t_max - 1].astype(np.int32),
            _jax_key(rng),
            num_samples=n,
        )
        out = np.asarray(out)[0]  # [n, t_max - 1, S, S, 3]
        frames = np.concatenate(
            [np.broadcast_to(prefix[None, :1], (n, 1, *prefix.shape[1:])), out], 1
        )
        frames[:, :t0] = prefix
        if n != k:
            frames = np.broadcast_to(frames, (k, *frames.shape[1:])).copy()
        return frames

    def reconstruct(self, frames, actions, rng) -> dict[str, Reconstruction]:
        """The whole episode seen (``evaluators.mbre.reconstruction``): the GECO VAE's
        ``posterior`` pass (z ~ q, drawn from ``rng``), or the LSTM's
        ``teacher_forced`` next-frame predictions (frames 1 .., ``first = 1``)."""
        frames, actions = np.asarray(frames), np.asarray(actions)
        mc = self.learner.model_config
        t = len(frames)
        _check_request(self.name, frames, actions, 1, t, mc.frame_size)
        _check_actions(self.name, actions, mc.num_actions)
        if self._reconstruct_fn is None:
            self._reconstruct_fn = _baseline_reconstruction(self.learner)
        out = np.asarray(
            self._reconstruct_fn(
                self.state.params,
                frames[None],
                actions[None, : t - 1].astype(np.int32),
                _jax_key(rng),
            )
        )[0]
        if self.deterministic:  # out[i] predicts frame i + 1
            out = np.concatenate([frames[:1], _to_uint8(out)])
            return {"teacher_forced": Reconstruction(out, first=1)}
        return {"posterior": Reconstruction(_to_uint8(out))}


def _baseline_reconstruction(learner):
    """jitted (params, frames uint8 [1, T, S, S, 3], actions int32 [1, T - 1], key) ->
    LSTM predictions of frames 1 .. T - 1 [1, T - 1, ...] or the GECO posterior
    reconstruction of frames 0 .. T - 1 [1, T, ...] (floats, [0, 1] scale)."""
    import jax

    from networks import maze_sequence_models as msm

    net, kind = learner.network, learner.kind

    def fn(params, frames, actions, key):
        if kind == "lstm":
            return msm.lstm_teacher_forced(net, params, frames[:, :-1], actions)[1]
        u = msm.previous_actions(actions, net.config.num_actions)
        return msm.geco_observe(net, params, frames, u, key).recon

    return jax.jit(fn)


register_sampler("maze_vq", MazeVQSampler)
register_sampler("maze_baseline", MazeBaselineSampler)
