"""Models as MBRE samplers: a protocol, reference samplers and a registry.

A sampler continues a prefix of ground-truth frames under the episode's actions:

  sample(prefix uint8 [t0, H, W, 3], actions int [t_max], k, t_max, rng)
      -> uint8 or float in [0, 1], [k, t_max, H, W, 3]

``actions[t]`` is the action taken at frame t (``envs.maze.Action`` indices), so
frame t + 1 follows ``actions[t]``; the last one is passed for a uniform shape.
The first t0 frames of each sample may be the prefix itself (they are not
scored). ``rng`` is a ``numpy.random.Generator`` (JAX models derive a key from
``rng.integers(2**31)``). ``num_samples`` is the sampler's own k (None: the
evaluation's k); a ``deterministic`` sampler is always evaluated with k = 1.

Spec strings for ``make_sampler``: ``"name"`` or ``"name,key=value,..."`` (values
parsed as JSON, else kept as strings), e.g. ``"noisy_truth,sigma=0.1"``. The VQ
model, the VAEs and the LSTM register their factories with ``register_sampler``.
The oracle samplers (``oracle``, ``noisy_truth``) read the truth from the
episodes they are built with and are meant for tests and sanity checks.
"""

from __future__ import annotations

import inspect
import json
import os
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Sampler(Protocol):
    name: str
    num_samples: int | None
    deterministic: bool

    def sample(
        self,
        prefix_frames: np.ndarray,
        actions: np.ndarray,
        k: int,
        t_max: int,
        rng: np.random.Generator,
    ) -> np.ndarray: ...


class RepeatLastFrameSampler:
    """Deterministic baseline: every future frame is the last prefix frame."""

    deterministic = True
    num_samples = 1

    def __init__(self, name: str = "repeat_last"):
        self.name = name

    def sample(self, prefix_frames, actions, k, t_max, rng):
        prefix = np.asarray(prefix_frames)
        rollout = np.concatenate(
            [prefix, np.repeat(prefix[-1:], t_max - len(prefix), axis=0)], axis=0
        )
        return np.broadcast_to(rollout[None], (k, *rollout.shape))


class _TruthLookup:
    """Finds an episode's frames from (prefix, actions); for the oracle samplers."""

    def __init__(self, episodes: Sequence[Mapping[str, np.ndarray]] | None):
        if not episodes:
            raise ValueError(f"sampler {type(self).__name__} needs the test episodes")
        self._episodes = episodes

    def truth(self, prefix_frames: np.ndarray, actions: np.ndarray, t_max: int) -> np.ndarray:
        t0 = len(prefix_frames)
        for e in self._episodes:
            frames = np.asarray(e["frames"])
            if (
                len(frames) >= t_max
                and np.array_equal(frames[:t0], prefix_frames)
                and np.array_equal(np.asarray(e["actions"])[: len(actions)], actions)
            ):
                return frames[:t_max]
        raise ValueError(f"{self.name}: the prefix is not one of the sampler's episodes")


class OracleSampler(_TruthLookup):
    """Test-only: returns the ground truth (MBRE 0). Built with the test episodes."""

    deterministic = True
    num_samples = 1

    def __init__(self, episodes=None, name: str = "oracle"):
        self.name = name
        super().__init__(episodes)

    def sample(self, prefix_frames, actions, k, t_max, rng):
        truth = self.truth(prefix_frames, actions, t_max)
        return np.broadcast_to(truth[None], (k, *truth.shape))


GroundTruthSampler = OracleSampler


class NoisyTruthSampler(_TruthLookup):
    """Test-only: k copies of the truth plus N(0, sigma^2) noise, clipped to [0, 1]."""

    deterministic = False

    def __init__(self, episodes=None, sigma: float = 0.1, k: int | None = None, name=None):
        if sigma < 0:
            raise ValueError(f"noisy_truth: sigma must be >= 0, got {sigma}")
        self.sigma = float(sigma)
        self.num_samples = k
        self.name = name or f"noisy_truth,sigma={sigma:g}"
        super().__init__(episodes)

    def sample(self, prefix_frames, actions, k, t_max, rng):
        truth = self.truth(prefix_frames, actions, t_max).astype(np.float32) / 255.0
        noise = rng.normal(0.0, self.sigma, size=(k, *truth.shape)).astype(np.float32)
        out = np.clip(truth[None] + noise, 0.0, 1.0)
        out[:, : len(prefix_frames)] = truth[: len(prefix_frames)]
        return out


def short_name(spec: str) -> str:
    """A short label of a sampler spec for plots and TensorBoard: its name, plus the base
    name of its ``run=`` directory if any (``maze_baseline,run=W/baselines/lstm`` ->
    ``maze_baseline-lstm``); characters other than ``[A-Za-z0-9_.-]`` become ``_``."""
    name, params = parse_spec(spec)
    run_dir = params.get("run")
    label = f"{name}-{os.path.basename(os.path.normpath(str(run_dir)))}" if run_dir else name
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label)


_REGISTRY: dict[str, Callable[..., Sampler]] = {}


def register_sampler(name: str, factory: Callable[..., Sampler]) -> None:
    """Registers ``factory(**params)`` under ``name``.

    A factory with an ``episodes`` parameter also gets the test episodes.
    """
    if not name or "," in name or "=" in name:
        raise ValueError(f"sampler name {name!r} must be non-empty without ',' or '='")
    _REGISTRY[name] = factory


def registered() -> list[str]:
    return sorted(_REGISTRY)


def parse_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"name,key=value,..."`` -> (name, params); values parsed as JSON if they can be."""
    name, *items = [part.strip() for part in str(spec).split(",")]
    params: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"sampler spec {spec!r}: {item!r} is not key=value")
        try:
            params[key] = json.loads(raw)
        except json.JSONDecodeError:
            params[key] = raw
    return name, params


def make_sampler(spec: str, episodes: Sequence[Mapping] | None = None) -> Sampler:
    """The sampler of a spec string; ValueError naming the spec if unknown or bad."""
    name, params = parse_spec(spec)
    if name not in _REGISTRY:
        raise ValueError(f"sampler spec {spec!r}: unknown sampler {name!r}; known: {registered()}")
    factory = _REGISTRY[name]
    try:
        if "episodes" in inspect.signature(factory).parameters:
            params["episodes"] = episodes
        sampler = factory(**params)
    except (TypeError, ValueError) as e:
        raise ValueError(f"sampler spec {spec!r}: {e}") from e
    if not isinstance(sampler, Sampler):
        raise ValueError(f"sampler spec {spec!r}: factory did not return a Sampler")
    sampler.name = spec
    return sampler


register_sampler("repeat_last", RepeatLastFrameSampler)
register_sampler("oracle", OracleSampler)
register_sampler("noisy_truth", NoisyTruthSampler)
