"""Stage one of the 3-D maze track: the frame VQVAE learner.

Public API:

* ``learner.FrameVQVAELearner(config)``: ``init(batch)``, jitted
  ``train_step(state, batch) -> (state, metrics)``, ``evaluate(state, batches)``
  and the resumable loop ``train(make_iterator, workdir, ...)``;
  ``learner.TrainState`` and ``learner.restore_state(config, checkpoint_dir)``.
* ``data``: batches ``{"frames": uint8 [B, S, S, 3]}`` (+ ``"mask"``),
  ``frames_from_npz(glob, max_frames)`` (maze episode npz files, key ``frames``
  uint8 [T+1, S, S, 3]), ``random_batches``, ``sequential_batches``.
* ``encoding.FrameCoder(checkpoint)``: frames <-> int32 code grids [N, h, h].

Entry point: ``python -m learners.frame_vqvae --config configs/frame_vqvae.py:cpu_small
--workdir DIR --frames 'EPISODES/*.npz'``.
"""

from learners.frame_vqvae.data import frames_from_npz

__all__ = ["frames_from_npz"]
