"""SIGTERM as a clean stop, for the launchers and for the nodes they run.

A batch scheduler, ``timeout`` or a container stop sends SIGTERM, to the main
process only. Python's default ends that process at once: no ``finally`` runs,
so a launcher's nodes would be left running. Here:

* ``raise_on_sigterm()`` (launchers, the main job): inside the block SIGTERM
  raises ``Terminated`` in the main thread, a ``KeyboardInterrupt``, so every
  Ctrl-C path (stop all nodes, the "interrupted" messages) handles it; a
  second SIGTERM is ignored, and so is any inside ``sigterm_ignored()`` (the
  stop itself).
* ``node_sigterm()`` (a node process): SIGTERM sets a flag instead of ending
  the process (a learner's own handler, ``learners.common.budget.StopOnSigterm``,
  counts too), so the node sees ``ctx.should_stop()`` and stops cleanly:
  services leave their loops, a learner's data wait ends and it saves a
  checkpoint (``pipeline.nodes.close_when_stopped``).
* ``forward_stop(should_stop)`` (Ray nodes): turns the program's stop flag into
  a SIGTERM to the node's own process, so a program stop and a container stop
  take the same path.
* ``die_with_parent()`` (local nodes): the kernel sends the node SIGTERM when
  the launcher process dies, even by SIGKILL (Linux only; elsewhere a no-op).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator

EXIT_SIGTERM = 128 + signal.SIGTERM  # 143: the exit status of a process stopped by SIGTERM


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived inside ``raise_on_sigterm`` (handled like Ctrl-C)."""


@contextlib.contextmanager
def raise_on_sigterm() -> Iterator[None]:
    """Within the block, the first SIGTERM raises ``Terminated`` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised = []

    def handle(signum, frame):
        if not raised:  # later ones: the stop is under way
            raised.append(signum)
            raise Terminated(f"SIGTERM (signal {signum})")

    previous = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    except KeyboardInterrupt as e:
        if raised and not isinstance(e, Terminated):  # e.g. Ray's wait re-raises it as such
            raise Terminated(f"SIGTERM (signal {raised[0]})") from e
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def sigterm_ignored() -> Iterator[None]:
    """Within the block SIGTERM is ignored (main thread only): a stop under way."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: None)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def node_sigterm() -> Iterator[Callable[[], bool]]:
    """Within the block SIGTERM only sets a flag; yields ``received() -> bool``.

    ``received()`` is also True once a learner's ``StopOnSigterm`` (which
    replaces this handler while the learner trains) has seen SIGTERM.
    """
    flag = threading.Event()

    def received() -> bool:
        budget = sys.modules.get("learners.common.budget")  # imported by any learner
        return flag.is_set() or (budget is not None and budget.sigterm_received())

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda signum, frame: flag.set())
    try:
        yield received
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def forward_stop(should_stop: Callable[[], bool], poll_s: float = 0.25) -> threading.Event:
    """Sends this process SIGTERM once ``should_stop()``; set the returned event to cancel."""
    cancel = threading.Event()

    def watch():
        while not cancel.wait(poll_s):
            if should_stop():
                os.kill(os.getpid(), signal.SIGTERM)
                return

    threading.Thread(target=watch, daemon=True, name="forward-stop").start()
    return cancel


def die_with_parent() -> None:
    """Asks the kernel for SIGTERM when the parent process dies (PR_SET_PDEATHSIG)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before the request
        os.kill(os.getpid(), signal.SIGTERM)
