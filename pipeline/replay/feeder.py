"""Feeders: stream windows from the TFRecords into a Reverb table (G per item).

``feed_windows`` is one worker (usable as a separate process on another host:
it needs only the server address and the shard glob). ``FeederPool`` runs
``num_workers`` of them as threads; worker i reads the i-th of ``num_workers``
shards of the records (``readers.trajectory_dataset(shard=...)``).
"""

from __future__ import annotations

import logging
import threading

import reverb

from beam_jobs import readers

_FLUSH_EVERY = 32
_FLUSH_TIMEOUT_MS = 500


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
) -> int:
    """Inserts items until ``stop`` is set or ``max_items``; returns the item count.

    Each item holds G windows, G taken from the table's signature; windows carry
    ``codes`` when the signature has them (records from the labelling job).
    """
    from pipeline.replay import item_format, tables

    stop = stop or threading.Event()
    client = reverb.Client(server_address)
    signature = tables.signature(server_address, table)
    group = item_format.windows_per_item(signature)
    num_codebooks = item_format.num_codebooks(signature)
    dataset = readers.window_dataset(
        pattern,
        length,
        seed=None if seed is None else seed + worker_index,
        packed=True,
        shard=(worker_index, num_workers),
        num_codebooks=num_codebooks,
    ).batch(group, drop_remainder=True)
    inserted = 0
    with client.trajectory_writer(num_keep_alive_refs=1) as writer:
        for windows in dataset.as_numpy_iterator():
            if stop.is_set() or (max_items is not None and inserted >= max_items):
                break
            step = item_format.encode_item(windows, signature)
            writer.append(step)
            writer.create_item(table, 1.0, {k: writer.history[k][-1] for k in step})
            inserted += 1
            if inserted % _FLUSH_EVERY == 0:
                while not stop.is_set():
                    try:
                        writer.flush(
                            block_until_num_items=_FLUSH_EVERY, timeout_ms=_FLUSH_TIMEOUT_MS
                        )
                        break
                    except reverb.errors.DeadlineExceededError:
                        continue  # the table's rate limiter holds inserts back
        if not stop.is_set():
            writer.flush()
    return inserted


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
