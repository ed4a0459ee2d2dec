"""The producer-thread contract of ``pipeline.replay.iterators.BatchIterator``."""

from __future__ import annotations

import threading

import pytest

from pipeline.replay import iterators


class _Producers(iterators.BatchIterator):
    """Producer 0 yields batches forever; producer 1 fails after ``fail_after``."""

    def __init__(self, fail_after: int):
        super().__init__(prefetch=2)
        self.fail_after = fail_after
        self.stopped = threading.Event()

    def _producer_targets(self):
        def steady():
            while self._put({"source": 0}):
                pass
            self.stopped.set()

        def failing():
            for _ in range(self.fail_after):
                if not self._put({"source": 1}):
                    return
            raise OSError("disk went away")

        return [steady, failing]


def test_a_producer_error_ends_the_iteration_and_stops_the_others():
    it = _Producers(fail_after=3)
    seen = []
    with pytest.raises(RuntimeError, match="batch producer failed") as info:
        for batch in it:
            seen.append(batch["source"])
    assert isinstance(info.value.__cause__, OSError)
    assert seen.count(1) == 3  # what was queued before the error still arrives
    assert it.stopped.wait(5), "the healthy producer kept running after the error"
    with pytest.raises(RuntimeError):  # and the error stays
        next(it)


def test_close_stops_every_producer():
    it = _Producers(fail_after=10**9)
    next(it)
    it.close()
    assert it.stopped.wait(5)
