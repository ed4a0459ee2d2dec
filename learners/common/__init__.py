"""Learner utilities shared by every stage: checkpointing, summaries, loop helpers."""
