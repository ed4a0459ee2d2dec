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
the producer threads, so the consumer only dequeues. (Expanding the bits inside
tf.data instead was 5x slower.)
"""

from __future__ import annotations

import queue
import threading

import numpy as np

from beam_jobs import readers

BATCH_KEYS = ("observation", "action", "legal_mask", "reward", "value_target", "policy_mask")
_END = object()


def finalize_batch(packed: dict) -> dict:
    """Packed batch (``legal_bits`` uint8 [B, L, 584], uint8 observations) -> batch dict."""
    return readers.unpack_windows(packed)


class BatchIterator:
    """Yields finished batches that ``producers`` background threads put in a queue.

    Subclasses implement ``_producer_targets()``: one callable per thread, each
    looping until ``self._closed`` is set and handing batches to ``self._put``.
    The first producer error ends the iteration: ``__next__`` raises it (as the
    cause of a RuntimeError) and the other producers stop.
    """

    def __init__(self, prefetch: int = 4):
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, prefetch))
        self._closed = threading.Event()
        self._threads: list[threading.Thread] | None = None
        self._error: BaseException | None = None
        self._ended = False

    def _producer_targets(self) -> list:
        raise NotImplementedError

    def _put(self, batch: dict) -> bool:
        """Enqueues ``batch``, waiting while the queue is full; False once closed."""
        while not self._closed.is_set():
            try:
                self._queue.put(batch, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _guarded(self, target) -> None:
        try:
            target()
        except BaseException as e:  # noqa: BLE001 - re-raised in __next__
            if self._error is None:
                self._error = e
            self._closed.set()
            self._queue.put(_END)  # the consumer drains what is queued, then sees the error

    def __iter__(self):
        return self

    def _raise_end(self):
        self._ended = True
        if self._error is not None:
            raise RuntimeError("batch producer failed") from self._error
        raise StopIteration

    def __next__(self) -> dict:
        if self._ended:
            self._raise_end()
        if self._threads is None:
            self._threads = [
                threading.Thread(
                    target=self._guarded, args=(target,), daemon=True, name=f"batches-{index}"
                )
                for index, target in enumerate(self._producer_targets())
            ]
            for thread in self._threads:
                thread.start()
        item = self._queue.get()
        if item is _END:
            self._raise_end()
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
    One prefetch thread gathers and expands the batches (the reference the
    Reverb path is benchmarked against).
    """

    def __init__(self, windows: dict, batch_size: int, seed: int = 0, prefetch: int = 4):
        super().__init__(prefetch)
        self._windows = windows
        self._size = len(next(iter(windows.values())))
        self._batch_size = batch_size
        self._rng = np.random.default_rng(seed)

    def _producer_targets(self) -> list:
        return [self._gather_batches]

    def _gather_batches(self) -> None:
        while not self._closed.is_set():
            idx = np.sort(self._rng.integers(0, self._size, self._batch_size))
            if not self._put(finalize_batch({k: v[idx] for k, v in self._windows.items()})):
                return


class ReverbBatchIterator(BatchIterator):
    """Samples ``batch_size`` windows per batch from a Reverb window table.

    The table's items hold G windows each (its signature says G); a batch is
    ``batch_size // G`` items, so ``batch_size`` must be a multiple of G.

    ``sampler_threads`` threads each hold one Reverb sampler (Reverb's C++
    client, no tf.data graph) with ``max_in_flight_samples_per_worker`` items in
    flight, and each turns its samples into finished batches (decode, expand).
    Sampling and the bit expansion run outside the GIL, so the threads use the
    cores side by side (BENCHMARKS.md, "Chess data pipeline").
    """

    def __init__(
        self,
        server_address: str,
        table: str,
        batch_size: int,
        prefetch: int = 4,
        max_in_flight_samples_per_worker: int | None = None,
        sampler_threads: int = 2,
    ):
        super().__init__(prefetch)
        if sampler_threads < 1:
            raise ValueError(f"sampler_threads must be >= 1, got {sampler_threads}")
        self._address = server_address
        self._table = table
        self._batch_size = batch_size
        self._in_flight = max_in_flight_samples_per_worker
        self._sampler_threads = sampler_threads

    def _producer_targets(self) -> list:
        import reverb

        from pipeline.replay import item_format, tables

        client = reverb.Client(self._address)
        signature = tables.signature(self._address, self._table)
        columns = item_format.layout(signature)
        group = item_format.windows_per_item(signature)
        if self._batch_size % group:
            raise ValueError(f"batch_size {self._batch_size} is not a multiple of G={group}")
        items = self._batch_size // group
        in_flight = self._in_flight or max(4, 2 * items)

        def target():
            self._sample_batches(client, columns, items, in_flight)

        return [target] * self._sampler_threads

    def _sample_batches(self, client, columns: tuple, items: int, in_flight: int) -> None:
        """One sampler thread: finished batches of ``items`` items into the queue."""
        from reverb import pybind

        from pipeline.replay import item_format

        # Client.sample() would open a sampler per call with one item in flight;
        # the pybind sampler is the one it wraps (reverb 0.14, its last release).
        sampler = client._client.NewSampler(self._table, -1, in_flight)
        skip = pybind.Sampler.NUM_INFO_TENSORS  # key, probability, ... before the data
        while not self._closed.is_set():
            parts = [sampler.GetNextTrajectory()[skip:] for _ in range(items)]
            if len(parts[0]) != len(columns):
                raise ValueError(
                    f"table {self._table!r} items have {len(parts[0])} columns, "
                    f"its signature names {[c.key for c in columns]}"
                )
            if not self._put(finalize_batch(item_format.decode_batch(parts, columns))):
                return


def collect_windows(dataset, count: int) -> dict:
    """Stacks ``count`` packed windows of a tf.data window dataset into numpy arrays."""
    batches = [
        b for b in dataset.batch(min(count, 1024)).take(-(-count // 1024)).as_numpy_iterator()
    ]
    return {k: np.concatenate([b[k] for b in batches])[:count] for k in batches[0]}
