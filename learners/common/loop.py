"""Train-loop helpers shared by learners: prefetching, timing, windowed usage.

* ``Prefetcher`` pulls batches from any iterator in a background thread into a
  bounded queue, so host-side data work overlaps the device step; ``close``
  (and ``close_iterator`` for any batch iterator) also closes the source.
* ``StepTimer`` splits wall time into "waiting for data" and the rest, giving
  steps/s and the data-wait fraction of a logging interval.
* ``WindowedUsage`` accumulates code-assignment counts over the last ``window``
  steps to report the fraction of codes used per codebook.
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

_END = object()
_JOIN_S = 2.0  # how long close waits for a producer thread inside its source


class Prefetcher:
    """Iterator wrapper with a background producer thread and a queue of ``size``."""

    def __init__(self, iterator: Iterator[Any], size: int = 4):
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, size))
        self._iterator = iterator
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        try:
            for item in self._iterator:
                while not self._stop.is_set():
                    try:
                        self._queue.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
        except BaseException as e:  # surfaced to the consumer
            self._error = e
        self._queue.put(_END)

    def __iter__(self):
        return self

    def __next__(self):
        item = self._queue.get()
        if item is _END:
            if self._error is not None:
                raise self._error
            raise StopIteration
        return item

    def close(self):
        """Stops the producer thread and closes the source iterator (if it has ``close``)."""
        self._stop.set()
        if not _try_close(self._iterator):  # a generator the producer is running now
            self._thread.join(timeout=_JOIN_S)
            _try_close(self._iterator)


def _try_close(iterator: Any) -> bool:
    """Calls ``iterator.close()`` if there is one; False if it is a generator that is
    executing (in another thread) and cannot be closed yet."""
    close = getattr(iterator, "close", None)
    if close is None:
        return True
    try:
        close()
    except ValueError:  # "generator already executing"
        return False
    return True


def close_iterator(iterator: Any) -> None:
    """Closes a batch iterator (a ``Prefetcher`` and its source, a generator, a Reverb
    iterator: its sampler threads stop); anything without ``close`` is left as is."""
    if iterator is not None:
        _try_close(iterator)


class StepTimer:
    """Accumulates data-wait and total wall time between ``reset`` calls."""

    def __init__(self):
        self.reset()

    def reset(self):
        self._start = time.perf_counter()
        self.data_wait = 0.0
        self.steps = 0

    def timed_next(self, iterator: Iterator[Any]) -> Any:
        t = time.perf_counter()
        item = next(iterator)
        self.data_wait += time.perf_counter() - t
        return item

    def exclude(self, seconds: float):
        """Removes ``seconds`` (e.g. a validation pass) from the elapsed time."""
        self._start += seconds

    def step_done(self, n: int = 1):
        self.steps += n

    def summary(self) -> dict[str, float]:
        """steps_per_sec and data_wait_fraction since the last reset."""
        elapsed = max(time.perf_counter() - self._start, 1e-9)
        return {
            "steps_per_sec": self.steps / elapsed,
            "data_wait_fraction": self.data_wait / elapsed,
        }


class WindowedUsage:
    """Sum of per-step code counts [M, K] over the last ``window`` steps."""

    def __init__(self, window: int):
        self._counts: collections.deque = collections.deque(maxlen=window)

    def add(self, counts: np.ndarray):
        self._counts.append(np.asarray(counts))

    def fraction_used(self) -> np.ndarray:
        """float [M]: fraction of codes assigned at least once in the window."""
        if not self._counts:
            return np.zeros(0)
        total = np.sum(np.stack(self._counts), axis=0)
        return np.mean(total > 0, axis=-1)


class MappedIterator:
    """``fn(item)`` for each item of ``source``; ``close`` closes ``source`` (a Reverb
    iterator's sampler threads stop), from any thread."""

    def __init__(self, source: Iterator[Any], fn):
        self._source = source
        self._fn = fn

    def __iter__(self):
        return self

    def __next__(self):
        return self._fn(next(self._source))

    def close(self) -> None:
        close_iterator(self._source)
