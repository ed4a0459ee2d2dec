"""Training budgets counted across resumes, and SIGTERM as a request to stop (generic).

* ``TrainingBudget``: seconds of training a run has used, on the wall clock or
  as CPU seconds of the learner process, stored per saved step in
  ``WORKDIR/budget.json`` so a resumed run continues the count from the
  checkpoint it restored.
* ``StopOnSigterm``: turns SIGTERM into ``requested = True`` so a loop can save
  and stop between steps; ``sigterm_received()`` tells whether any of them has
  seen SIGTERM in this process (so a data source can end a learner's wait).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time

from runstore.checkpoints import write_json

CLOCKS = {"wall": time.time, "process": time.process_time}
_RECEIVED = threading.Event()  # set by every StopOnSigterm handler of this process


def sigterm_received() -> bool:
    """Whether SIGTERM reached a ``StopOnSigterm`` handler of this process."""
    return _RECEIVED.is_set()


class TrainingBudget:
    """Training seconds used by a run across resumes (``WORKDIR/budget.json``).

    ``clock``: "wall" (time.time) or "process" (CPU seconds of this process, fair
    between variants trained on a shared machine). ``record(step)`` stores the
    seconds used up to a saved checkpoint, so a resumed run continues the count
    from the checkpoint it restored.
    """

    def __init__(self, workdir: str, clock: str, start_step: int, clock_fn=None):
        if clock not in CLOCKS:
            raise ValueError(f"budget_clock must be 'wall' or 'process', got {clock!r}")
        self.clock_name = clock
        self._clock = clock_fn or CLOCKS[clock]
        self._path = os.path.join(workdir, "budget.json")
        self._prior = 0.0
        if start_step and os.path.exists(self._path):
            with open(self._path) as f:
                saved = json.load(f)
            self._prior = float(saved.get("seconds_by_step", {}).get(str(start_step), 0.0))
        self._began = self._clock()

    def used(self) -> float:
        return self._prior + self._clock() - self._began

    def record(self, step: int) -> None:
        saved = {"clock": self.clock_name, "seconds_by_step": {}}
        if os.path.exists(self._path):
            with open(self._path) as f:
                saved = json.load(f)
        saved["clock"] = self.clock_name
        saved.setdefault("seconds_by_step", {})[str(step)] = round(self.used(), 3)
        write_json(self._path, saved)


class StopOnSigterm:
    """Turns SIGTERM into a request to save and stop (main thread only)."""

    def __init__(self):
        self.requested = False
        self._previous = None
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, signum, frame):
        self.requested = True
        _RECEIVED.set()

    def restore(self) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)
