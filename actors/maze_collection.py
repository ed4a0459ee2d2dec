"""Lock-step maze actors for A2C that log every episode they play.

``MazeCollector`` holds E in-process ``MazeEnv``s; env i has seed
``base_seed + i`` and keeps its own seeded stream across episodes (the next
episode is that env's next ``reset``). ``rollout(params, learner_step, key)``
plays ``unroll_length`` steps in every env with actions sampled from the policy
logits and returns the n-step batch the learner needs:

  pixels:           uint8 [T, E, S, S, 3], observation each action was taken at.
  actions:          int32 [T, E].
  rewards:          float32 [T, E].
  dones:            float32 [T, E], 1 where the step ended an episode (the env
                    is reset before the next step, so no step is wasted).
  bootstrap_pixels: uint8 [E, S, S, 3], observation after the last step.

Every finished episode goes to the sink (``envs.maze.episode_files`` format) with
``learner_step`` = the update count of the parameters that chose its first action.
Sinks: ``DirectorySink`` (npz files directly) or
``actors.maze_reverb_sink.ReverbEpisodeSink`` (one Reverb item per episode, drained
to the same files by ``pipeline.replay.maze_episodes``); ``sink_from_config``
picks one from the config's ``sink`` field.

Resume: episode numbering continues from the sink's files per seed. With
``fast_forward`` an env is reset once per episode already on disk before it
plays, so its maze layouts (labmaze's own seeded generator, drawn once per reset)
continue where the earlier run left off instead of repeating; the task RNG
(textures, objects, spawns, goal teleports) is not reproduced exactly, since
the earlier run also drew from it at goal touches. Episodes in progress when a
run stopped are lost (not written), so indices stay consecutive.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from envs.maze import MazeConfig, MazeEnv
from envs.maze import episode_files as ef

PolicyFn = Callable[[Any, np.ndarray, jax.Array], np.ndarray]


class EpisodeSink(Protocol):
    def next_index(self, seed: int) -> int: ...

    def write(self, record: ef.EpisodeRecord) -> Any: ...


class DirectorySink:
    """Writes episode files under ``directory``; numbering continues from disk."""

    def __init__(self, directory: str):
        self.directory = directory
        self.written = 0

    def next_index(self, seed: int) -> int:
        indices = ef.episode_indices(self.directory).get(int(seed), [])
        return indices[-1] + 1 if indices else 0

    def write(self, record: ef.EpisodeRecord) -> str:
        path = ef.write_episode(self.directory, record)
        self.written += 1
        return path


def make_policy_fn(apply_fn: Callable[[Any, jax.Array], tuple[jax.Array, jax.Array]]) -> PolicyFn:
    """Jitted ``(params, pixels uint8 [E,S,S,3], key) -> actions int32 [E]`` that
    samples from ``apply_fn(params, pixels)[0]`` (logits [E, A])."""

    @jax.jit
    def sample(params, pixels, key):
        logits, _ = apply_fn(params, pixels)
        return jax.random.categorical(key, logits, axis=-1).astype(jnp.int32)

    return lambda params, pixels, key: np.asarray(sample(params, pixels, key))


@dataclasses.dataclass
class _EpisodeBuffer:
    seed: int
    index: int
    frames: list
    positions: list
    actions: list = dataclasses.field(default_factory=list)
    rewards: list = dataclasses.field(default_factory=list)
    learner_step: int | None = None


class MazeCollector:
    """E lock-step maze envs with episode logging (see module docstring).

    Args:
      env_config: the ``MazeConfig`` of every env.
      num_envs: E.
      base_seed: env i uses seed ``base_seed + i``.
      unroll_length: T, steps per env per ``rollout``.
      policy_fn: see ``make_policy_fn``.
      sink: where finished episodes go.
      policy_name: the ``policy`` field of the episode files.
      fast_forward: reset each env once per episode of its seed already in the sink.
    """

    def __init__(
        self,
        env_config: MazeConfig,
        num_envs: int,
        base_seed: int,
        unroll_length: int,
        policy_fn: PolicyFn,
        sink: EpisodeSink,
        policy_name: str = "a2c",
        fast_forward: bool = True,
    ):
        if num_envs < 1 or unroll_length < 1:
            raise ValueError("num_envs and unroll_length must be >= 1")
        self.num_envs = num_envs
        self.unroll_length = unroll_length
        self._policy_fn = policy_fn
        self._sink = sink
        self._policy_name = policy_name
        self.seeds = [int(base_seed) + i for i in range(num_envs)]
        self.start_indices = [sink.next_index(s) for s in self.seeds]
        self._envs = [MazeEnv(env_config, seed=s) for s in self.seeds]
        self._buffers = []
        for env, seed, index in zip(self._envs, self.seeds, self.start_indices, strict=True):
            for _ in range(index if fast_forward else 0):
                env.reset()
            self._buffers.append(self._new_buffer(env.reset(), seed, index))
        self.episodes_finished = 0

    @staticmethod
    def _new_buffer(timestep, seed: int, index: int) -> _EpisodeBuffer:
        obs = timestep.observation
        return _EpisodeBuffer(seed, index, [obs["pixels"]], [obs["position"]])

    def _pixels(self) -> np.ndarray:
        return np.stack([b.frames[-1] for b in self._buffers])

    def rollout(
        self, params: Any, learner_step: int, key: jax.Array
    ) -> tuple[dict[str, np.ndarray], list[float]]:
        """Plays T steps per env; returns (batch, returns of episodes finished)."""
        T, E = self.unroll_length, self.num_envs
        pixels = np.empty((T, E, *self._buffers[0].frames[-1].shape), np.uint8)
        actions = np.empty((T, E), np.int32)
        rewards = np.empty((T, E), np.float32)
        dones = np.zeros((T, E), np.float32)
        returns: list[float] = []
        for t in range(T):
            pixels[t] = self._pixels()
            actions[t] = self._policy_fn(params, pixels[t], jax.random.fold_in(key, t))
            for i, (env, buf) in enumerate(zip(self._envs, self._buffers, strict=True)):
                if buf.learner_step is None:
                    buf.learner_step = int(learner_step)
                timestep = env.step(int(actions[t, i]))
                rewards[t, i] = timestep.reward
                buf.actions.append(int(actions[t, i]))
                buf.rewards.append(float(timestep.reward))
                buf.frames.append(timestep.observation["pixels"])
                buf.positions.append(timestep.observation["position"])
                if timestep.last():
                    dones[t, i] = 1.0
                    returns.append(float(np.sum(buf.rewards, dtype=np.float32)))
                    self._finish(buf)
                    self._buffers[i] = self._new_buffer(env.reset(), buf.seed, buf.index + 1)
        batch = {
            "pixels": pixels,
            "actions": actions,
            "rewards": rewards,
            "dones": dones,
            "bootstrap_pixels": self._pixels(),
        }
        return batch, returns

    def _finish(self, buf: _EpisodeBuffer) -> None:
        self._sink.write(
            ef.EpisodeRecord(
                frames=np.stack(buf.frames),
                actions=np.array(buf.actions, np.int64),
                rewards=np.array(buf.rewards, np.float32),
                positions=np.stack(buf.positions).astype(np.float64),
                seed=buf.seed,
                episode_index=buf.index,
                learner_step=buf.learner_step,
                policy=self._policy_name,
            )
        )
        self.episodes_finished += 1

    def close(self) -> None:
        for env in self._envs:
            env.close()
        if hasattr(self._sink, "close"):
            self._sink.close()  # a Reverb sink waits for its pending episodes


def sink_from_config(config, episodes_dir: str, index_dir: str | None = None) -> EpisodeSink:
    """The sink named by ``config.sink`` (``"directory"`` or ``"reverb"``).

    ``"directory"``: ``DirectorySink(episodes_dir)``. ``"reverb"``: a
    ``ReverbEpisodeSink`` into ``config.reverb_table`` at ``config.reverb_address``
    that waits up to ``config.reverb_timeout_s`` (0: as long as it takes) while
    the table is full; ``episodes_dir`` is the drain's output directory (read for
    ``next_index`` when visible here) and ``index_dir`` its index ledger.
    """
    kind = config.sink
    if kind == "directory":
        return DirectorySink(episodes_dir)
    if kind == "reverb":
        from actors.maze_reverb_sink import ReverbEpisodeSink

        timeout_s = float(config.reverb_timeout_s)
        return ReverbEpisodeSink(
            config.reverb_address,
            config.reverb_table,
            episodes_dir=episodes_dir,
            index_dir=index_dir,
            timeout_s=timeout_s if timeout_s > 0 else None,
        )
    raise ValueError(f"unknown episode sink {kind!r}; expected 'directory' or 'reverb'")


def collector_from_config(
    config, episodes_dir: str, apply_fn, index_dir: str | None = None
) -> MazeCollector:
    """A ``MazeCollector`` from a ``configs/maze_a2c.py`` config (``env``,
    ``num_envs``, ``env_base_seed``, ``unroll_length``, ``fast_forward_on_resume``,
    sink fields as ``sink_from_config``) and the network's ``apply_fn(params, pixels)``;
    episodes end up in ``episodes_dir`` (directly or through the Reverb drain)."""
    sink = sink_from_config(config, episodes_dir, index_dir)
    return MazeCollector(
        env_config=MazeConfig.from_dict(config.env.to_dict()),
        num_envs=config.num_envs,
        base_seed=config.env_base_seed,
        unroll_length=config.unroll_length,
        policy_fn=make_policy_fn(apply_fn),
        sink=sink,
        fast_forward=config.fast_forward_on_resume,
    )
