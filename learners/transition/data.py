"""Window batches for the transition learner, read from trajectory TFRecords.

The learner consumes any iterator of window batches (``learners.transition.paths``);
in production that is the Reverb-fed iterator of ``pipeline.replay``. This module
is the direct tf.data path for single-process runs (``python -m
learners.transition``) and reports. Batches are numpy dicts::

    observation int32 [B, L, 72], action int32 [B, L], legal_mask bool [B, L, 4672],
    reward / value_target / policy_mask float32 [B, L],
    codes int32 [B, L, M]   (only when ``num_codebooks`` = M > 0)
"""

from __future__ import annotations

from collections.abc import Iterator

from beam_jobs import readers


def record_batches(
    pattern: str,
    batch_size: int,
    length: int,
    num_codebooks: int = 0,
    seed: int = 0,
    shuffle_buffer: int = 2048,
    repeat: bool = True,
    end_fraction: float = 0.0,
    mix_weights: list[float] | None = None,
) -> Iterator[dict]:
    """Endless (or one-pass) batches of random windows of the records ``pattern``
    (``end_fraction``: share of windows that hold the game's end; see
    ``beam_jobs.readers.window_dataset``; ``mix_weights``: one weight per
    comma-separated glob of ``pattern``, see there)."""
    dataset = readers.window_dataset(
        pattern,
        length,
        seed=seed,
        shuffle_buffer=shuffle_buffer,
        repeat=repeat,
        packed=True,
        num_codebooks=num_codebooks,
        end_fraction=end_fraction,
        mix_weights=mix_weights,
    )
    dataset = dataset.batch(batch_size, drop_remainder=repeat).prefetch(2)
    for packed in dataset.as_numpy_iterator():
        yield readers.unpack_windows(packed)


def fixed_windows(
    pattern: str, count: int, batch_size: int, length: int, num_codebooks: int = 0, seed: int = 0
) -> list[dict]:
    """``count`` windows of ``pattern`` (sampled once, deterministic for a seed), batched."""
    batches = []
    for batch in record_batches(
        pattern, batch_size, length, num_codebooks, seed, shuffle_buffer=4096, repeat=True
    ):
        batches.append(batch)
        if len(batches) * batch_size >= count:
            break
    return batches
