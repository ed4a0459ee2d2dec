"""Stage one of chess training: the state VQVAE learner.

Public API:

* ``learner.StateVQVAELearner(config)``: ``init(batch)``, jitted
  ``train_step(state, batch) -> (state, metrics)``, ``evaluate(state, batches)``
  and the resumable loop ``train(make_iterator, workdir, ...)``.
* ``learner.TrainState`` (step, params, vq_state, opt_state) and
  ``learner.restore_state(config, checkpoint_dir)``.
* ``data``: batch keys ``{"obs": int32 [B, 72], "action": int32 [B],
  "next_obs": int32 [B, 72]}`` (+ ``"mask"``), ``adapt_batch`` / ``adapt_iterator``
  for other producers, in-memory ``Transitions`` from PGN or trajectory TFRecords.

Entry point: ``python -m learners.state_vqvae --config configs/state_vqvae.py:cpu_small
--workdir DIR``.
"""
