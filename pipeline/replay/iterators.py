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

import functools
import logging
import math
import queue
import threading
import time
from collections.abc import Callable

import numpy as np

from beam_jobs import readers

BATCH_KEYS = ("observation", "action", "legal_mask", "reward", "value_target", "policy_mask")
_END = object()

log = logging.getLogger(__name__)


def finalize_batch(packed: dict) -> dict:
    """Packed batch (``legal_bits`` uint8 [B, L, 584], uint8 observations) -> batch dict."""
    return readers.unpack_windows(packed)


class BatchIterator:
    """Yields finished batches that ``producers`` background threads put in a queue.

    Subclasses implement ``_producer_targets()``: one callable per thread, each
    looping until ``self._closed`` is set and handing batches to ``self._put``.
    The first producer error ends the iteration: ``__next__`` raises it (as the
    cause of a RuntimeError) and the other producers stop. ``close()`` (from
    any thread) ends it too: a consumer waiting in ``__next__`` gets
    StopIteration once the queue is empty.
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
            raise RuntimeError(f"batch producer failed: {self._error}") from self._error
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
        while True:
            try:
                item = self._queue.get(timeout=0.1)
                break
            except queue.Empty:
                if self._closed.is_set():  # closed with nothing left to hand out
                    self._raise_end()
        if item is _END:
            self._raise_end()
        return item

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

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

    Following the server (``pipeline.replay.follow``): each sampler has a
    watchdog thread. When a sampler has waited ``min(wait_log_s,
    sample_timeout_s)`` for an item, and then every so often while it waits, the
    watchdog asks the registry (``lookup_address``) and the server where the
    table is:

    * the registry names another address, or the server does not answer, or
      the sampler raised a Reverb/gRPC error: the watchdog logs it, looks the
      address up again until a server with the table answers, and starts a
      new sampler there (logging the new address and how long it waited);
    * the table holds fewer items than its rate limiter needs: it logs
      ``N items of the M it needs``, every ``wait_log_s``, and waits;
    * the server answers with enough items but no item came for
      ``sample_timeout_s``: it starts a new sampler on the same server and
      doubles that timeout until a batch arrives (a rate limiter may be what
      holds the samples back).

    A sampler blocked on a dead server cannot be cancelled (Reverb's sampler
    has no timeout); its thread is left behind (a daemon) and drops whatever it
    returns. The same sampler error ``max_errors`` times in a row without a
    batch in between ends the iteration with that error, and so does no server
    answering for ``connect_timeout_s`` (at the start or after losing it;
    None: no limit): ``follow.ReplayUnreachableError`` naming ``node`` (the
    program node, in log lines and errors) and the address.
    """

    def __init__(
        self,
        server_address: str,
        table: str,
        batch_size: int,
        prefetch: int = 4,
        max_in_flight_samples_per_worker: int | None = None,
        sampler_threads: int = 2,
        lookup_address: Callable[[], str] | None = None,
        sample_timeout_s: float = 30.0,
        wait_log_s: float = 10.0,
        probe_timeout_s: float = 5.0,
        max_errors: int = 5,
        connect_timeout_s: float | None = None,
        node: str | None = None,
    ):
        super().__init__(prefetch)
        if sampler_threads < 1:
            raise ValueError(f"sampler_threads must be >= 1, got {sampler_threads}")
        if sample_timeout_s <= 0 or wait_log_s <= 0:
            raise ValueError(
                f"sample_timeout_s ({sample_timeout_s}) and wait_log_s ({wait_log_s}) must be > 0"
            )
        self._address = server_address
        self._table = table
        self._batch_size = batch_size
        self._in_flight = max_in_flight_samples_per_worker
        self._sampler_threads = sampler_threads
        self._lookup = lookup_address
        self._sample_timeout_s = sample_timeout_s
        self._wait_log_s = wait_log_s
        self._probe_timeout_s = probe_timeout_s
        self._max_errors = max_errors
        self._connect_timeout_s = connect_timeout_s
        self._node = node
        self._poll_s = min(0.25, wait_log_s / 4)
        self.reconnects = 0  # new samplers started after a lost server or a stall

    def _layout(self, signature) -> tuple[tuple, int, int]:
        """(columns, items per batch, items in flight) for a table with ``signature``."""
        from pipeline.replay import item_format

        columns = item_format.layout(signature)
        group = item_format.windows_per_item(signature)
        if self._batch_size % group:
            raise ValueError(f"batch_size {self._batch_size} is not a multiple of G={group}")
        items = self._batch_size // group
        return columns, items, self._in_flight or max(4, 2 * items)

    def _producer_targets(self) -> list:
        from pipeline.replay import follow

        self._follower = follow.Follower(
            self._address,
            self._table,
            self._lookup,
            probe_timeout_s=self._probe_timeout_s,
            log_every_s=self._wait_log_s,
            who=f"sampler of {self._table}"
            if self._node is None
            else f"node {self._node} (sampler of {self._table})",
            poll_s=self._poll_s,
            connect_timeout_s=self._connect_timeout_s,
        )
        found = self._follower.find(None, self._closed)  # raises ValueError without the table
        if found is None:  # closed before the first batch
            self._queue.put(_END)
            return []
        address, info = found
        layout = self._layout(info.signature)
        size, need = follow.table_counts(info)
        log.info(
            "sampling table %s at %s (%d items, samples from %d), %d sampler threads",
            self._table,
            address,
            size,
            need,
            self._sampler_threads,
        )
        return [
            functools.partial(self._follow, index, address, layout)
            for index in range(self._sampler_threads)
        ]

    def _follow(self, index: int, address: str, layout: tuple) -> None:
        """One sampler and its watchdog: reconnects when the server is lost."""
        from pipeline.replay import follow

        follower = self._follower
        worker = _Sampler(self, address, layout, index)
        stall_limit = self._sample_timeout_s
        check_every = min(self._wait_log_s, self._sample_timeout_s)
        last_check = -math.inf
        errors: list[BaseException] = []
        while not self._closed.wait(self._poll_s):
            now = time.monotonic()
            if worker.batches:
                errors.clear()
                stall_limit = self._sample_timeout_s
            reason = stalled = None
            if worker.error is not None:
                error = worker.error
                if not follow.is_connection_error(error):
                    raise error
                errors.append(error)
                if len(errors) >= self._max_errors:
                    raise RuntimeError(
                        f"sampling from table {self._table!r} failed {len(errors)} times in a "
                        "row, reconnecting each time"
                    ) from error
                reason = f"sampling from {address} failed: {error!r} (sampler {index})"
            else:
                waited = worker.waiting_s(now)
                if waited < check_every or now - last_check < check_every:
                    continue
                last_check = now
                reason, info = follower.check(address)
                if reason is None:
                    size, need = follow.table_counts(info)
                    if size < need:
                        follower.log_waiting(
                            "waiting for table %s at %s: %d items of the %d it needs to "
                            "sample (waited %.0f s)",
                            self._table,
                            address,
                            size,
                            need,
                            waited,
                        )
                        continue
                    if waited < stall_limit:
                        follower.log_waiting(
                            "waiting for a sample from table %s at %s: it holds %d items "
                            "(samples from %d), the rate limiter may hold samples back "
                            "(waited %.0f s)",
                            self._table,
                            address,
                            size,
                            need,
                            waited,
                        )
                        continue
                    reason = stalled = (
                        f"no sample from table {self._table} at {address} for {waited:.1f} s "
                        f"though it holds {size} items (samples from {need})"
                    )
                else:
                    reason = f"{reason} (sampler {index})"
            worker.retire()
            found = follower.find(reason, self._closed, since=worker.progress, address=address)
            if found is None:
                return
            address, info = found
            if self._layout(info.signature) != layout:
                raise ValueError(
                    f"table {self._table!r} at {address} holds other items than before "
                    f"(signature {info.signature})"
                )
            if stalled:
                stall_limit *= 2
            self.reconnects += 1
            worker = _Sampler(self, address, layout, index)
            last_check = -math.inf


class _Sampler:
    """One Reverb sampler turning items into batches on its own daemon thread.

    ``waiting_s`` tells how long its current ``GetNextTrajectory`` call has
    been waiting; ``error`` holds what ended it; ``retire()`` makes it drop what
    it gets from then on and stop.
    """

    def __init__(self, owner: ReverbBatchIterator, address: str, layout: tuple, index: int):
        self._owner = owner
        self.address = address
        self._layout = layout
        self.error: BaseException | None = None
        self.batches = 0
        self.progress = time.monotonic()  # when the last item arrived (or the start)
        self._waiting_since: float | None = None
        self._retired = threading.Event()
        self.thread = threading.Thread(
            target=self._run, daemon=True, name=f"reverb-sampler-{index}"
        )
        self.thread.start()

    def waiting_s(self, now: float) -> float:
        since = self._waiting_since
        return 0.0 if since is None else now - since

    def retire(self) -> None:
        self._retired.set()

    def _run(self) -> None:
        import reverb
        from reverb import pybind

        from pipeline.replay import item_format

        owner, (columns, items, in_flight) = self._owner, self._layout
        retired, closed = self._retired, owner._closed
        try:
            # Client.sample() would open a sampler per call with one item in flight;
            # the pybind sampler is the one it wraps (reverb 0.14, its last release).
            self._waiting_since = time.monotonic()
            sampler = reverb.Client(self.address)._client.NewSampler(owner._table, -1, in_flight)
            skip = pybind.Sampler.NUM_INFO_TENSORS  # key, probability, ... before the data
            while not (retired.is_set() or closed.is_set()):
                parts = []
                for _ in range(items):
                    self._waiting_since = time.monotonic()
                    trajectory = sampler.GetNextTrajectory()
                    self._waiting_since = None
                    if retired.is_set():
                        return
                    self.progress = time.monotonic()
                    parts.append(trajectory[skip:])
                if len(parts[0]) != len(columns):
                    raise ValueError(
                        f"table {owner._table!r} items have {len(parts[0])} columns, "
                        f"its signature names {[c.key for c in columns]}"
                    )
                batch = finalize_batch(item_format.decode_batch(parts, columns))
                if retired.is_set() or not owner._put(batch):
                    return
                self.batches += 1
        except BaseException as e:  # noqa: BLE001 - handed to the watchdog
            if not retired.is_set():
                self.error = e
        finally:
            self._waiting_since = None


def collect_windows(dataset, count: int) -> dict:
    """Stacks ``count`` packed windows of a tf.data window dataset into numpy arrays."""
    batches = [
        b for b in dataset.batch(min(count, 1024)).take(-(-count // 1024)).as_numpy_iterator()
    ]
    return {k: np.concatenate([b[k] for b in batches])[:count] for k in batches[0]}
