"""A2C agent of the 3-D maze track; its actors log every episode they play.

Public API (``learner``): pure ``n_step_returns``, ``a2c_loss``, jitted
``make_update_fn``, ``TrainState`` and the resumable ``train(config,
make_collector, workdir)``. Actors and the episode files are
``actors.maze_collection`` and ``envs.maze.episode_files``; with
``--config.sink=reverb`` the episodes go through a Reverb queue
(``actors.maze_reverb_sink``, drained by ``pipeline.replay.maze_episodes``).

Entry point: ``python -m learners.maze_a2c --config configs/maze_a2c.py:cpu_small
--workdir W --episodes_dir D``.
"""
