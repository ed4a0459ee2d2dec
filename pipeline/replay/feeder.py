"""Feeders: stream windows from the TFRecords into a Reverb table (G per item).

``feed_windows`` is one worker (usable as a separate process on another host:
it needs only the server address and the shard glob). ``FeederPool`` runs
``num_workers`` of them as threads; worker i reads the i-th of ``num_workers``
shards of the records (``readers.trajectory_dataset(shard=...)``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import reverb

from beam_jobs import readers

log = logging.getLogger(__name__)

_FLUSH_EVERY = 32
_FLUSH_TIMEOUT_MS = 500


class _ServerLost(Exception):
    """The feeder's server is gone or moved (the message says why)."""


def share(count: int, worker_index: int, num_workers: int) -> int:
    """Worker ``worker_index``'s part of ``count`` items split over ``num_workers``."""
    return count // num_workers + (1 if worker_index < count % num_workers else 0)


def missing_items(info, inserted: int, worker_index: int = 0, num_workers: int = 1) -> int:
    """Items one of ``num_workers`` bounded feeders should insert again into a restored table.

    ``info``: the restored table's ``TableInfo``; ``inserted``: what this worker
    had inserted. The estimate assumes the workers inserted alike: before the
    crash the table held ``min(max_size, num_workers * inserted)`` items, this
    worker's share of which minus its share of ``current_size`` is missing. A
    table whose items leave when sampled (``max_times_sampled`` > 0) is never
    refilled (it is smaller than what was inserted anyway).
    """
    if info.max_times_sampled:
        return 0
    held = min(int(info.max_size), num_workers * inserted)
    return max(
        0,
        share(held, worker_index, num_workers)
        - share(int(info.current_size), worker_index, num_workers),
    )


class _WindowFeeder:
    """The insert loop of ``feed_windows`` with the server it follows."""

    def __init__(
        self,
        follower,
        address: str,
        info,
        signature: dict,
        stop: threading.Event,
        max_items: int | None,
        keep_filled: bool,
        worker_index: int,
        num_workers: int,
        check_s: float,
    ):
        self.follower = follower
        self.signature = signature
        self.stop = stop
        self.max_items = max_items
        self.keep_filled = keep_filled
        self.worker_index = worker_index
        self.num_workers = num_workers
        self.check_s = check_s
        self.counted = 0  # items toward max_items (lowered by what a restored table lacks)
        self.total = 0  # items handed to the writers
        self.progress = time.monotonic()  # the last confirmed flush
        self.writer = None
        self.address = address
        try:
            self._connect(address, info)
        except Exception as e:  # noqa: BLE001 - sorted by is_connection_error
            from pipeline.replay import follow

            if not follow.is_connection_error(e):
                raise
            self._reconnect(f"connecting to {address} failed: {e!r}")

    def _connect(self, address, info) -> None:
        from pipeline.replay import item_format

        if item_format.layout(info.signature) != item_format.layout(self.signature):
            raise ValueError(
                f"table {self.follower.table!r} at {address} holds other items than before "
                f"(signature {info.signature})"
            )
        self.address = address
        client = reverb.Client(address)
        # Caches the signature in this client: a writer of a client without it asks
        # the server at its first item, with no deadline.
        client.server_info(timeout=max(1, math.ceil(self.follower.probe_timeout_s)))
        self.writer = client.trajectory_writer(num_keep_alive_refs=1)

    def _close_writer(self) -> None:
        if self.writer is None:
            return
        try:
            self.writer.close()
        except Exception:  # noqa: BLE001 - a writer of a lost server may fail to close
            log.debug("closing the writer of %s failed", self.address, exc_info=True)

    def _reconnect(self, reason: str) -> None:
        from pipeline.replay import follow

        self._close_writer()
        while True:
            found = self.follower.find(reason, self.stop, since=self.progress, address=self.address)
            if found is None:
                return
            address, info = found
            try:
                self._connect(address, info)
                break
            except Exception as e:  # noqa: BLE001 - sorted by is_connection_error
                if not follow.is_connection_error(e):
                    raise
                reason = f"connecting to {address} failed: {e!r}"
        if self.max_items is not None:
            missing = missing_items(info, self.counted, self.worker_index, self.num_workers)
            if missing:
                log.warning(
                    "feeder %d: table %s at %s holds %d items after the restart; about %d "
                    "of the %d this worker inserted are missing; inserting them again",
                    self.worker_index,
                    self.follower.table,
                    address,
                    info.current_size,
                    missing,
                    self.counted,
                )
                self.counted -= missing
        self.progress = time.monotonic()

    def _flush(self, pending: int) -> None:
        """Flushes down to ``pending`` unconfirmed items; raises ``_ServerLost``."""
        blocked = time.monotonic()
        last_check = blocked
        while not self.stop.is_set():
            try:
                self.writer.flush(block_until_num_items=pending, timeout_ms=_FLUSH_TIMEOUT_MS)
                self.progress = time.monotonic()
                return
            except reverb.errors.DeadlineExceededError:
                now = time.monotonic()
                if now - last_check < self.check_s:
                    continue  # the table's rate limiter holds inserts back, or the server is gone
                last_check = now
                reason, info = self.follower.check(self.address)
                if reason is not None:
                    raise _ServerLost(reason) from None
                self.follower.log_waiting(
                    "the rate limiter of table %s at %s holds inserts back for %.0f s "
                    "(the table holds %d items)",
                    self.follower.table,
                    self.address,
                    now - blocked,
                    info.current_size,
                )

    def _watch(self) -> None:
        """A finished bounded pass: returns once a restart left items missing (or at stop)."""
        last_inserts = None
        while not self.stop.is_set():
            reason, info = self.follower.check(self.address)
            if reason is not None:
                raise _ServerLost(reason)
            inserts = info.rate_limiter_info.insert_stats.completed
            if last_inserts is not None and inserts < last_inserts:
                # A server restarted at the same address counts its inserts from 0.
                self._reconnect(f"the replay server at {self.address} restarted")
                if self.counted < self.max_items:
                    return
            last_inserts = inserts
            self.stop.wait(self.check_s)

    def run(self, windows) -> int:
        from pipeline.replay import follow, item_format

        table = self.follower.table
        try:
            while not self.stop.is_set():
                if self.max_items is not None and self.counted >= self.max_items:
                    try:
                        self._flush(0)
                        if not self.keep_filled:
                            break
                        self._watch()
                    except _ServerLost as lost:
                        self._reconnect(str(lost))
                    continue
                window = next(windows, None)
                if window is None:  # the records ran out (a dataset without repeat)
                    try:
                        self._flush(0)
                    except _ServerLost as lost:
                        log.warning(
                            "feeder %d: %s at the end of the records", self.worker_index, lost
                        )
                    break
                step = item_format.encode_item(window, self.signature)
                try:
                    self.writer.append(step)
                    refs = {k: self.writer.history[k][-1] for k in step}
                    self.writer.create_item(table, 1.0, refs)
                    self.counted += 1
                    self.total += 1
                    if self.counted % _FLUSH_EVERY == 0:
                        self._flush(_FLUSH_EVERY)
                except _ServerLost as lost:
                    self._reconnect(str(lost))
                except Exception as e:  # noqa: BLE001 - sorted by is_connection_error
                    if not follow.is_connection_error(e):
                        raise
                    self._reconnect(f"inserting into {self.address} failed: {e!r}")
        finally:
            if self.writer is not None:
                try:  # what is still pending, without waiting on a lost server
                    self.writer.flush(timeout_ms=_FLUSH_TIMEOUT_MS)
                except Exception:  # noqa: BLE001 - lost with the server
                    log.debug("final flush to %s failed", self.address, exc_info=True)
                self._close_writer()
        return self.total


def feed_windows(
    server_address: str,
    table: str,
    pattern: str | list[str],
    length: int = readers.DEFAULT_WINDOW,
    worker_index: int = 0,
    num_workers: int = 1,
    seed: int | None = None,
    stop: threading.Event | None = None,
    max_items: int | None = None,
    lookup_address: Callable[[], str] | None = None,
    keep_filled: bool = False,
    wait_log_s: float = 10.0,
    probe_timeout_s: float = 5.0,
    connect_timeout_s: float | None = None,
    node: str | None = None,
) -> int:
    """Inserts items until ``stop`` is set or ``max_items``; returns the item count.

    Each item holds G windows, G taken from the table's signature; windows carry
    ``codes`` when the signature has them (records from the labelling job).

    Following the server (``pipeline.replay.follow``): when an insert fails
    with a Reverb/gRPC error, or no insert is confirmed for ``wait_log_s``, the
    feeder asks the registry (``lookup_address``) and the server; a server that
    moved or does not answer is looked up again until one answers, and the
    feeder goes on inserting there (the unconfirmed items of the lost writer
    are gone). A server that answers but whose rate limiter holds the inserts
    back is logged every ``wait_log_s``.

    A bounded feeder (``max_items``) that reconnects to a restored table which
    holds fewer items than the feeders inserted (``missing_items``) inserts
    its share of the missing ones. With ``keep_filled`` it does not return
    after its pass but watches the server (every ``wait_log_s``) until
    ``stop``, and refills the table after a restart the same way; the count
    returned includes those items.

    No server answering for ``connect_timeout_s`` (at the start or after losing
    it; None: no limit) raises ``follow.ReplayUnreachableError`` naming
    ``node`` (the program node, in log lines and errors) and the address.
    A truncated or corrupt shard is skipped from its first bad record on (a
    warning names the file and the records read before it;
    ``beam_jobs.shard_records``); the other shards go on.
    """
    from beam_jobs import shard_records
    from pipeline.replay import follow, item_format

    stop = stop or threading.Event()
    who = f"feeder {worker_index}" if node is None else f"node {node} (feeder {worker_index})"
    follower = follow.Follower(
        server_address,
        table,
        lookup_address,
        probe_timeout_s=probe_timeout_s,
        log_every_s=wait_log_s,
        who=who,
        connect_timeout_s=connect_timeout_s,
    )
    found = follower.find(None, stop)  # raises ValueError when the table is missing
    if found is None:
        return 0
    address, info = found
    signature = info.signature
    group = item_format.windows_per_item(signature)
    num_codebooks = item_format.num_codebooks(signature)
    dataset = readers.window_dataset(
        pattern,
        length,
        seed=None if seed is None else seed + worker_index,
        packed=True,
        shard=(worker_index, num_workers),
        num_codebooks=num_codebooks,
        corrupt=shard_records.CorruptShards(who),
    ).batch(group, drop_remainder=True)
    feeder = _WindowFeeder(
        follower,
        address,
        info,
        signature,
        stop,
        max_items,
        keep_filled,
        worker_index,
        num_workers,
        wait_log_s,
    )
    return feeder.run(dataset.as_numpy_iterator())


class FeederPool:
    """``num_workers`` feeder threads filling one table; ``stop()`` joins them."""

    def __init__(
        self,
        server_address: str,
        table: str,
        pattern: str | list[str],
        num_workers: int = 2,
        length: int = readers.DEFAULT_WINDOW,
        seed: int | None = 0,
        max_items_per_worker: int | None = None,
    ):
        self._stop = threading.Event()
        self.inserted = [0] * num_workers
        self.errors: list[BaseException] = []

        def work(i: int) -> None:
            try:
                self.inserted[i] = feed_windows(
                    server_address, table, pattern, length, i, num_workers, seed, self._stop,
                    max_items_per_worker,
                )  # fmt: skip
            except BaseException as e:  # noqa: BLE001 - reported by stop()
                logging.exception("feeder %d failed", i)
                self.errors.append(e)

        self._threads = [
            threading.Thread(target=work, args=(i,), name=f"feeder-{i}", daemon=True)
            for i in range(num_workers)
        ]

    def start(self) -> FeederPool:
        for thread in self._threads:
            thread.start()
        return self

    def join(self, timeout: float | None = None) -> None:
        for thread in self._threads:
            thread.join(timeout)

    def stop(self, timeout: float = 30.0) -> None:
        """Stops and joins the workers; re-raises the first worker error."""
        self._stop.set()
        self.join(timeout)
        if self.errors:
            raise RuntimeError("a feeder worker failed") from self.errors[0]
