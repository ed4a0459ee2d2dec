"""A trained state VQVAE as a code labeller: trajectories -> code sequences k_1..k_T.

``CodeLabeller(checkpoint)`` is small and picklable (it holds only the path);
``load()`` restores the model in the process that uses it (a Beam worker, an
evaluator). ``label(trajectories)`` encodes every step of each trajectory:
``k_t = f_enc(s_t, a_t, s_{t+1})`` with ``s_{T+1}`` the trajectory's final
observation, in fixed-size padded batches (one compilation per labeller).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import jax
import numpy as np

from learners.state_vqvae.learner import (  # noqa: F401 (SNAPSHOT_DEFAULTS: re-exported)
    SNAPSHOT_DEFAULTS,
    resolve_checkpoint,
    restore_state,
)
from networks.vector_quantizer import VQ_STATE


class CodeLabeller:
    """Encodes trajectories with the state VQVAE at ``checkpoint``.

    Attributes (after ``load``): num_codebooks M (env codebooks, plus agent
    codebooks for a factorised model), step (checkpoint step), source (a string
    naming the checkpoint, stored in every labelled record).
    """

    def __init__(self, checkpoint: str, batch_size: int = 1024):
        self.checkpoint = checkpoint
        self.batch_size = batch_size
        self._encode = None

    def load(self) -> CodeLabeller:
        config, manager_dir = resolve_checkpoint(self.checkpoint)
        learner, state = restore_state(config, manager_dir)
        self.step = int(state.step)
        self.source = f"{os.path.abspath(self.checkpoint)}@{self.step}"
        self.num_env_codebooks = int(config.vq.num_codebooks)
        agent = config.get("agent_vq")
        self.num_agent_codebooks = int(agent.num_codebooks) if agent else 0
        self.num_codebooks = self.num_env_codebooks + self.num_agent_codebooks
        variables = {"params": state.params, VQ_STATE: state.vq_state}
        network = learner.network

        @jax.jit
        def encode(obs, action, next_obs):
            return network.apply(variables, obs, action, next_obs, method=network.encode)

        self._encode = encode
        return self

    def encode(self, obs: np.ndarray, action: np.ndarray, next_obs: np.ndarray) -> np.ndarray:
        """int32 [N, M] codes of N transitions (uint8/int [N, 72], int [N], [N, 72])."""
        if self._encode is None:
            self.load()
        n = len(action)
        out = np.zeros((n, self.num_codebooks), np.int32)
        b = self.batch_size
        for start in range(0, n, b):
            chunk = slice(start, min(start + b, n))
            size = chunk.stop - chunk.start
            pad = b - size
            batch = [np.asarray(x[chunk], np.int32) for x in (obs, action, next_obs)]
            if pad:
                batch = [np.concatenate([x, np.zeros((pad, *x.shape[1:]), x.dtype)]) for x in batch]
            out[chunk] = np.asarray(self._encode(*batch))[:size]
        return out

    def label(
        self, trajectories: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]
    ) -> list[np.ndarray]:
        """Codes int32 [T_i, M] for each (observations [T, 72], actions [T], final [72])."""
        from networks.state_vqvae import label_trajectory_codes

        if self._encode is None:
            self.load()
        obs = np.concatenate([t[0] for t in trajectories])
        act = np.concatenate([t[1] for t in trajectories])
        nxt = np.concatenate([np.concatenate([t[0][1:], t[2][None]]) for t in trajectories])
        flat = self.encode(obs, act, nxt)
        out, start = [], 0
        for o, a, f in trajectories:
            rows = flat[start : start + len(a)]
            start += len(a)
            out.append(
                label_trajectory_codes(
                    lambda *_, rows=rows: rows, o, a, f, self.num_agent_codebooks
                )
            )
        return out
