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

    ``sampler_threads`` threads each hold one Reverb sampler (Reverb's C++
    client, no tf.data graph) with ``max_in_flight_samples_per_worker`` items in
    flight, and assemble packed batches; the prefetch thread expands them.
    The sampler does its work outside the GIL, so the threads overlap with each
    other and with the expansion (BENCHMARKS.md, "Chess data pipeline").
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
        self._packed: queue.Queue = queue.Queue(maxsize=max(1, prefetch))
        self._sampler_errors: list[BaseException] = []

    def _produce(self):
        import reverb

        from pipeline.replay import item_format, tables

        client = reverb.Client(self._address)
        signature = tables.signature(self._address, self._table)
        columns = item_format.layout(signature)
        group = item_format.item_shape(signature, "observation")[0]
        if self._batch_size % group:
            raise ValueError(f"batch_size {self._batch_size} is not a multiple of G={group}")
        items = self._batch_size // group
        in_flight = self._in_flight or max(4, 2 * items)
        for index in range(self._sampler_threads):
            threading.Thread(
                target=self._sample_batches,
                args=(client, columns, items, in_flight),
                daemon=True,
                name=f"reverb-sampler-{index}",
            ).start()
        while not self._closed.is_set():
            try:
                packed = self._packed.get(timeout=0.1)
            except queue.Empty:
                continue
            if packed is _END:
                raise RuntimeError("Reverb sampling failed") from self._sampler_errors[0]
            yield packed

    def _sample_batches(self, client, columns: tuple, items: int, in_flight: int) -> None:
        """One sampler thread: packed batches of ``items`` items into ``self._packed``."""
        from reverb import pybind

        from pipeline.replay import item_format

        try:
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
                packed = item_format.decode_batch(parts, columns)
                while not self._closed.is_set():
                    try:
                        self._packed.put(packed, timeout=0.1)
                        break
                    except queue.Full:
                        continue
        except BaseException as e:  # noqa: BLE001 - re-raised by _produce
            self._sampler_errors.append(e)
            self._packed.put(_END)


def collect_windows(dataset, count: int) -> dict:
    """Stacks ``count`` packed windows of a tf.data window dataset into numpy arrays."""
    batches = [
        b for b in dataset.batch(min(count, 1024)).take(-(-count // 1024)).as_numpy_iterator()
    ]
    return {k: np.concatenate([b[k] for b in batches])[:count] for k in batches[0]}
