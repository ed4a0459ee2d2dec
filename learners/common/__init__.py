"""Learner utilities shared by every stage: the learner interface (``interface``), the
resumable loop (``training``), validation means (``evaluation``), budgets, summaries,
warm starts and exports. Checkpoints and run directories are ``runstore`` (layer 2)."""
