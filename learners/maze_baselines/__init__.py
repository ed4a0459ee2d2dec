"""The two baselines of the 3-D maze track: a deterministic LSTM next-frame
predictor and a sequential continuous VAE trained with GECO.

Public API:

* ``learner.MazeBaselineLearner(config)`` (``config.model.kind`` "lstm" or
  "geco_vae"): ``init(batch)``, jitted ``train_step(state, batch)``,
  ``evaluate(state, batches)``, resumable ``train(make_iterator, workdir, ...)``,
  ``sampler``; ``learner.restore_state(config, checkpoint_dir)``.
* ``sampling.Sampler``: prefix uint8 [B, T0, S, S, 3] + actions [B, T_max] ->
  samples uint8 [B, k, T_max, S, S, 3].
* ``geco``: ``psnr_to_mse``, ``GecoSpec``, the multiplier ``update``.
* ``data``: window batches ``{"frames": uint8 [B, L+1, S, S, 3], "actions":
  int32 [B, L]}`` from maze episode npz files.

Entry point: ``python -m learners.maze_baselines --config
configs/maze_baselines.py:lstm_cpu_small --workdir W --episodes 'EPISODES/*.npz'``.
"""
