"""The learners' progress as the chaos runner sees it: observed steps over time.

``Monitor`` polls every learner's ``Observer.progress`` every ``poll_s``
seconds on a daemon thread and keeps each change as (wall time, step): a
resumed learner's step goes down to its checkpoint, a stalled one stays put.
Times are ``time.time()`` seconds; steps are those the observer reports (a
learner that logs every k steps is seen every k steps).
"""

from __future__ import annotations

import threading
import time


class Monitor:
    """Step history of the learners ``{name: (observer, kwargs)}``."""

    def __init__(self, learners: dict, poll_s: float = 0.1):
        self._learners = learners
        self.poll_s = poll_s
        self._history: dict[str, list[tuple[float, int]]] = {n: [] for n in learners}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="chaos-monitor")

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def poll(self) -> None:
        """One observation of every learner (the thread calls it every ``poll_s``)."""
        now = time.time()
        for name, (observer, kwargs) in self._learners.items():
            step = observer.progress(kwargs)
            if step is None:
                continue
            with self._lock:
                history = self._history[name]
                if not history or history[-1][1] != step:
                    history.append((now, step))

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            self.poll()

    def history(self, name: str) -> list[tuple[float, int]]:
        with self._lock:
            return list(self._history[name])

    def step(self, name: str) -> int | None:
        """The latest step seen (None before the first)."""
        history = self.history(name)
        return history[-1][1] if history else None

    def stepping(self, names: list[str], within_s: float) -> bool:
        """Whether each of ``names`` changed its step in the last ``within_s`` seconds."""
        now = time.time()
        return all((h := self.history(n)) and now - h[-1][0] <= within_s for n in names)

    def count_after(self, name: str, t: float) -> int:
        """Step changes seen after time ``t``."""
        return sum(1 for when, _ in self.history(name) if when > t)

    def longest_stall(self, name: str, since: float) -> tuple[float, float]:
        """(when it ended, seconds) of the longest pause between step changes after ``since``.

        The pause before the first change after ``since`` counts from the last
        change before it (or from ``since`` when there is none).
        """
        history = self.history(name)
        before = [when for when, _ in history if when <= since]
        previous = before[-1] if before else since
        best = (previous, 0.0)
        for when, _ in history:
            if when <= since:
                continue
            if when - previous > best[1]:
                best = (when, when - previous)
            previous = when
        return best
