"""Scalar and image logging to TensorBoard and to a JSON-lines file (generic).

``SummaryWriter.scalars(step, {...})`` writes TensorBoard event files (through
``tf.summary``, imported lazily so tests that disable TensorBoard stay light)
and appends one JSON line per call to ``metrics.jsonl``, which scripts and
reports can read without TensorFlow. ``SummaryWriter.images(step, {...})``
writes uint8 images (TensorBoard only; a no-op without it).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping

import numpy as np


class SummaryWriter:
    """Writes scalars under ``logdir`` (TensorBoard events + ``metrics.jsonl``)."""

    def __init__(self, logdir: str, tensorboard: bool = True, jsonl_name: str = "metrics.jsonl"):
        os.makedirs(logdir, exist_ok=True)
        self.logdir = logdir
        self._jsonl = open(os.path.join(logdir, jsonl_name), "a")
        self._tf = None
        self._writer = None
        if tensorboard:
            import tensorflow as tf  # lazy: heavy import

            tf.config.set_visible_devices([], "GPU")  # leave accelerators to JAX
            self._tf = tf
            self._writer = tf.summary.create_file_writer(logdir)

    def scalars(self, step: int, values: Mapping[str, float], prefix: str = "") -> None:
        clean = {}
        for k, v in values.items():
            v = float(v)
            clean[prefix + k] = v if math.isfinite(v) else str(v)
        self._jsonl.write(json.dumps({"step": int(step), **clean}) + "\n")
        self._jsonl.flush()
        if self._writer is not None:
            with self._writer.as_default():
                for k, v in values.items():
                    self._tf.summary.scalar(prefix + k, float(v), step=int(step))
            self._writer.flush()

    def images(self, step: int, images: Mapping[str, np.ndarray], max_outputs: int = 8) -> None:
        """Writes each image, uint8 [H, W, C] or [N, H, W, C] (C = 1, 3 or 4), as an image
        summary; ValueError naming the key of a bad array."""
        batches = {}
        for k, img in images.items():
            a = np.asarray(img)
            if a.ndim == 3:
                a = a[None]
            if a.ndim != 4 or a.shape[-1] not in (1, 3, 4) or a.dtype != np.uint8:
                raise ValueError(
                    f"image {k!r}: expected uint8 [H, W, C] or [N, H, W, C] with C in 1/3/4, "
                    f"got {a.dtype} {a.shape}"
                )
            batches[k] = a
        if self._writer is None:
            return
        with self._writer.as_default():
            for k, a in batches.items():
                self._tf.summary.image(k, a, step=int(step), max_outputs=max_outputs)
        self._writer.flush()

    def close(self) -> None:
        self._jsonl.close()
        if self._writer is not None:
            self._writer.close()


def read_jsonl(path: str) -> list[dict]:
    """All records of a ``metrics.jsonl`` file."""
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]
