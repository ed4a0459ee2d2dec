"""Learner run directories (layer 2, below the learners and the actors).

A run is ``RUN/config.json`` (the learner's full config) plus Orbax step folders
``RUN/checkpoints/<step>``. ``checkpoints`` saves and restores one pytree per
step; ``runs`` finds a run from any path into it and reads its config;
``restore`` restores a run's newest readable step, into a target structure or
as a subset of its fields (parameters without the optimiser state).
"""
