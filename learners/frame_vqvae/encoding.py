"""A trained frame VQVAE as a frame coder: frames <-> code grids.

``FrameCoder(checkpoint)`` is small and picklable (it holds only the path);
``load()`` restores the checkpoint once in the process that uses it (the next
stage's data job, a report) and jits encode / decode on fixed-size, zero-padded
batches (one compilation each per coder).
"""

from __future__ import annotations

import os

import jax
import ml_collections
import numpy as np

from learners.frame_vqvae.learner import restore_state
from networks.frame_vqvae import check_codes, check_frames
from networks.vector_quantizer import VQ_STATE
from runstore.runs import find_run_dir


def resolve_checkpoint(path: str) -> tuple[ml_collections.ConfigDict, str]:
    """(config, Orbax manager directory) of a run workdir or its ``checkpoints`` dir
    (``runstore.runs.find_run_dir``); RunError, a FileNotFoundError, naming ``path``
    otherwise."""
    return find_run_dir(path, "frame VQVAE checkpoint")


def _padded_chunks(x: np.ndarray, size: int):
    """Yields (chunk padded with zeros to ``size`` rows, number of real rows)."""
    for start in range(0, len(x), size):
        chunk = x[start : start + size]
        n = len(chunk)
        if n < size:
            chunk = np.concatenate([chunk, np.zeros((size - n, *chunk.shape[1:]), chunk.dtype)])
        yield chunk, n


class FrameCoder:
    """Encodes / decodes frames with the frame VQVAE at ``checkpoint``.

    Attributes (after ``load``): frame_size S, grid_size h (codes per side),
    num_codes K, step (checkpoint step), source (``path@step``).
    """

    def __init__(self, checkpoint: str, batch_size: int = 256, step: int | None = None):
        self.checkpoint = checkpoint
        self.batch_size = int(batch_size)
        self.requested_step = step
        self._encode = None

    def load(self) -> FrameCoder:
        config, manager_dir = resolve_checkpoint(self.checkpoint)
        learner, state = restore_state(config, manager_dir, self.requested_step)
        mc = learner.model_config
        self.frame_size, self.grid_size, self.num_codes = (
            mc.frame_size,
            mc.grid_size,
            mc.vq.num_codes,
        )
        self.step = int(state.step)
        self.source = f"{os.path.abspath(self.checkpoint)}@{self.step}"
        variables = {"params": state.params, VQ_STATE: state.vq_state}
        net = learner.network
        self._encode = jax.jit(lambda f: net.apply(variables, f, method=net.encode))
        self._decode = jax.jit(lambda k: net.apply(variables, k, method=net.decode_codes))
        return self

    def _loaded(self) -> None:
        if self._encode is None:
            self.load()

    def encode(self, frames: np.ndarray) -> np.ndarray:
        """int32 [N, h, h] codes of uint8 frames [N, S, S, 3]."""
        self._loaded()
        check_frames(frames, self.frame_size, "frames")
        h = self.grid_size
        out = [np.asarray(self._encode(c))[:n] for c, n in _padded_chunks(frames, self.batch_size)]
        return np.concatenate(out) if out else np.zeros((0, h, h), np.int32)

    def decode(self, codes: np.ndarray) -> np.ndarray:
        """float32 [N, S, S, 3] frames in [0, 1] from int codes [N, h, h] in [0, K)."""
        self._loaded()
        check_codes(codes, self.grid_size, "codes")
        codes = np.asarray(codes)
        if codes.size and (codes.min() < 0 or codes.max() >= self.num_codes):
            raise ValueError(
                f"codes: values must be in [0, {self.num_codes}), got [{codes.min()}, {codes.max()}]"
            )
        codes = codes.astype(np.int32)
        s = self.frame_size
        out = [np.asarray(self._decode(c))[:n] for c, n in _padded_chunks(codes, self.batch_size)]
        return np.concatenate(out) if out else np.zeros((0, s, s, 3), np.float32)

    def reconstruct(self, frames: np.ndarray) -> np.ndarray:
        """float32 [N, S, S, 3] in [0, 1]: ``decode(encode(frames))``."""
        return self.decode(self.encode(frames))
