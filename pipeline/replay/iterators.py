"""Numpy batch iterators with background prefetch (the learners' only data path).

Both iterators yield dicts of numpy arrays, B = batch size, L = window length:

============== ======== ============ ==============================================
key            dtype    shape        meaning (see ``beam_jobs.readers``)
============== ======== ============ ==============================================
observation    int32    [B, L, 72]   ``envs.chess.observation`` layout
action         int32    [B, L]       AlphaZero action index (random after the end)
legal_mask     bool     [B, L, 4672] legal actions (all True after the end)
reward         float32  [B, L]       reward after each action
value_target   float32  [B, L]       Monte Carlo return (final result after the end)
policy_mask    float32  [B, L]       1 real action, 0 padding after the game ended
============== ======== ============ ==============================================

The arrays can go to JAX with ``jax.device_put``. Items are stored packed
(legal masks as bits, observations uint8) and expanded by ``finalize_batch`` on
the prefetch thread, so the consumer only dequeues. (Expanding the bits inside
tf.data instead was 5x slower.)
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator

import numpy as np

from beam_jobs import readers

BATCH_KEYS = ("observation", "action", "legal_mask", "reward", "value_target", "policy_mask")
_END = object()


def finalize_batch(packed: dict) -> dict:
    """Packed batch (``legal_bits`` uint8 [B, L, 584], uint8 observations) -> batch dict."""
    return readers.unpack_windows(packed)


class BatchIterator:
    """Runs ``self._produce()`` (an iterator of packed batches) on a prefetch thread."""

    def __init__(self, prefetch: int = 4):
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, prefetch))
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    def _produce(self) -> Iterator[dict]:
        raise NotImplementedError

    def _run(self) -> None:
        try:
            for packed in self._produce():
                batch = finalize_batch(packed)
                while not self._closed.is_set():
                    try:
                        self._queue.put(batch, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._closed.is_set():
                    return
        except BaseException as e:  # noqa: BLE001 - re-raised in __next__
            self._error = e
        self._queue.put(_END)

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, daemon=True, name="batch-prefetch")
            self._thread.start()
        item = self._queue.get()
        if item is _END:
            self._queue.put(_END)
            if self._error is not None:
                raise RuntimeError("batch producer failed") from self._error
            raise StopIteration
        return item

    def close(self) -> None:
        self._closed.set()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class InMemoryBatchIterator(BatchIterator):
    """Uniform sampling with replacement from packed windows held in memory.

    ``windows``: dict key -> array [N, ...] as produced by
    ``beam_jobs.readers.window_dataset(..., packed=True)``; see ``collect_windows``.
    """

    def __init__(self, windows: dict, batch_size: int, seed: int = 0, prefetch: int = 4):
        super().__init__(prefetch)
        self._windows = windows
        self._size = len(next(iter(windows.values())))
        self._batch_size = batch_size
        self._rng = np.random.default_rng(seed)

    def _produce(self):
        while not self._closed.is_set():
            idx = np.sort(self._rng.integers(0, self._size, self._batch_size))
            yield {k: v[idx] for k, v in self._windows.items()}


class ReverbBatchIterator(BatchIterator):
    """Samples ``batch_size`` windows per batch from a Reverb window table.

    The table's items hold G windows each (its signature says G); a batch is
    ``batch_size // G`` items, so ``batch_size`` must be a multiple of G.
    """

    def __init__(
        self,
        server_address: str,
        table: str,
        batch_size: int,
        prefetch: int = 4,
        max_in_flight_samples_per_worker: int | None = None,
        num_workers_per_iterator: int = -1,
    ):
        super().__init__(prefetch)
        self._address = server_address
        self._table = table
        self._batch_size = batch_size
        self._in_flight = max_in_flight_samples_per_worker
        self._num_workers = num_workers_per_iterator
        self._tf_prefetch = prefetch

    def _produce(self):
        import reverb
        import tensorflow as tf

        from pipeline.replay import tables

        group = tables.windows_per_item(self._address, self._table)
        if self._batch_size % group:
            raise ValueError(f"batch_size {self._batch_size} is not a multiple of G={group}")
        items = self._batch_size // group

        def merge(data):
            return {k: tf.reshape(v, [self._batch_size, *v.shape[2:]]) for k, v in data.items()}

        dataset = reverb.TrajectoryDataset.from_table_signature(
            self._address,
            self._table,
            max_in_flight_samples_per_worker=self._in_flight or max(4, 2 * items),
            num_workers_per_iterator=self._num_workers,
        )
        dataset = (
            dataset.map(lambda sample: sample.data, num_parallel_calls=tf.data.AUTOTUNE)
            .batch(items, drop_remainder=True)
            .map(merge, num_parallel_calls=tf.data.AUTOTUNE)
            .prefetch(self._tf_prefetch)
        )
        yield from dataset.as_numpy_iterator()


def collect_windows(dataset, count: int) -> dict:
    """Stacks ``count`` packed windows of a tf.data window dataset into numpy arrays."""
    batches = [
        b for b in dataset.batch(min(count, 1024)).take(-(-count // 1024)).as_numpy_iterator()
    ]
    return {k: np.concatenate([b[k] for b in batches])[:count] for k in batches[0]}
