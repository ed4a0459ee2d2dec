"""Replay clients that follow their server: probe it, look it up again, reconnect.

A replay server node that crashed comes back from its last checkpoint, usually
on a new port, and publishes its new address in the program registry
(``pipeline.nodes.replay_server_node``). A Reverb sampler or writer holding the
old address does not notice: a sampler's ``GetNextTrajectory`` blocks forever
and a writer's flushes time out forever. The clients of this package
(``iterators.ReverbBatchIterator``, ``feeder.feed_windows``) therefore watch for
signs of a lost server (an error from Reverb, or no progress for a while) and
then use a ``Follower``:

* ``Follower.check(address)`` asks the registry (the same lookup the nodes use
  at start) whether the server moved, and the server itself (``ServerInfo``
  with a deadline) whether it still answers; it returns why the client must
  reconnect, or None with the table's info;
* ``Follower.find(reason, stop)`` logs the reason, then looks the address up
  and probes it until a server with the table answers, and logs the new
  address and how long the client waited. With ``connect_timeout_s`` it gives
  up after that long without an answer and raises ``ReplayUnreachableError``
  naming the client (its node) and the addresses it tried: an address nothing
  listens on, or a registry entry of a dead server that is never replaced,
  ends the client with that error instead of a wait without end.

A same-port restart needs no reconnection: Reverb's samplers and writers carry
on with the new server by themselves (gRPC reconnects the channel).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)


class ReplayUnreachableError(TimeoutError):
    """No replay server answered within the client's ``connect_timeout_s``."""


def is_connection_error(error: BaseException) -> bool:
    """Whether ``error`` may come from a lost or unreachable server.

    Reverb reports gRPC failures as ``RuntimeError`` (e.g. ``Transport
    closed``, ``Socket closed``, ``Connection refused``) or as its own
    ``reverb.errors.ReverbError`` (``DeadlineExceededError``); TensorFlow ops as
    ``tf.errors.OpError`` (``UnavailableError``, ...). A ``ValueError`` or
    ``TypeError`` (a wrong table, signature or batch size) is not one, nor is a
    ``ReplayUnreachableError`` (the client's verdict after its connect timeout).
    """
    import reverb

    if isinstance(error, (ValueError, TypeError, InterruptedError, ReplayUnreachableError)):
        return False
    if isinstance(error, (RuntimeError, ConnectionError, TimeoutError, reverb.errors.ReverbError)):
        return True
    try:
        import tensorflow as tf
    except ImportError:  # pragma: no cover - reverb needs tensorflow
        return False
    return isinstance(error, tf.errors.OpError)


def missing_table_error(address: str, table: str, tables: list[str]) -> ValueError:
    return ValueError(
        f"table {table!r} is not on the Reverb server at {address}; it has {sorted(tables)}"
    )


def probe(address: str, table: str, timeout_s: float = 5.0):
    """``TableInfo`` of ``table`` at ``address``; None if the server does not answer.

    ``timeout_s`` is rounded up to whole seconds (Reverb's ``ServerInfo``
    deadline). Raises ``ValueError`` when a server answers without the table.
    """
    import reverb

    try:
        info = reverb.Client(address).server_info(timeout=max(1, math.ceil(timeout_s)))
    except Exception as e:  # noqa: BLE001 - sorted by is_connection_error
        if is_connection_error(e):
            return None
        raise
    if table not in info:
        raise missing_table_error(address, table, list(info))
    return info[table]


def table_counts(info) -> tuple[int, int]:
    """(items in the table, items it needs before it lets samplers sample)."""
    return int(info.current_size), int(info.rate_limiter_info.min_size_to_sample)


class Follower:
    """Finds the replay server of a client again (see the module docstring).

    Args:
      address: the address the client starts with.
      table: the client's table (a server without it is refused).
      lookup_address: returns the address the registry holds now (a node passes
        ``lambda: ctx.lookup(replay_key(replay))``); None: the server is looked
        for at ``address`` only.
      probe_timeout_s: deadline of one ``ServerInfo`` probe.
      log_every_s: the interval of the waiting lines (shared by every thread of
        the client, see ``log_waiting``).
      who: the client's name in its log lines and errors (e.g. ``node feeder_0
        (feeder 0)``).
      poll_s: pause between the probes of ``find``.
      connect_timeout_s: how long ``find`` waits for a server to answer before
        it raises ``ReplayUnreachableError``; None: until stopped.
    """

    def __init__(
        self,
        address: str,
        table: str,
        lookup_address: Callable[[], str] | None = None,
        probe_timeout_s: float = 5.0,
        log_every_s: float = 10.0,
        who: str = "replay client",
        poll_s: float = 0.25,
        connect_timeout_s: float | None = None,
    ):
        if connect_timeout_s is not None and connect_timeout_s <= 0:
            raise ValueError(f"{who}: connect_timeout_s must be > 0, got {connect_timeout_s}")
        self.address = address
        self.table = table
        self._lookup = lookup_address
        self.probe_timeout_s = probe_timeout_s
        self.log_every_s = log_every_s
        self.who = who
        self.poll_s = poll_s
        self.connect_timeout_s = connect_timeout_s
        self._lock = threading.Lock()
        self._last_wait_log = -math.inf

    def registry_address(self) -> str | None:
        """The address the registry holds now; None without a registry or if it fails."""
        if self._lookup is None:
            return None
        try:
            return self._lookup()
        except InterruptedError:  # the node is being stopped
            raise
        except Exception as e:  # noqa: BLE001 - a failed lookup is retried by the caller
            log.warning("%s: looking up the replay server's address failed: %r", self.who, e)
            return None

    def log_waiting(self, message: str, *args) -> None:
        """Logs a waiting line at most every ``log_every_s`` (across threads)."""
        now = time.monotonic()
        with self._lock:
            if now - self._last_wait_log < 0.9 * self.log_every_s:
                return
            self._last_wait_log = now
        log.info("%s: " + message, self.who, *args)

    def check(self, address: str) -> tuple[str | None, object | None]:
        """(why the client must reconnect, or None; the table's info when it answered)."""
        moved = self.registry_address()
        if moved is not None and moved != address:
            return f"the registry names the replay server {moved} now, not {address}", None
        info = probe(address, self.table, self.probe_timeout_s)
        if info is None:
            return (
                f"the replay server at {address} does not answer "
                f"(ServerInfo within {self.probe_timeout_s:.0f} s)"
            ), None
        return None, info

    def find(
        self,
        reason: str | None,
        stop: threading.Event,
        since: float | None = None,
        address: str | None = None,
    ) -> tuple[str, object] | None:
        """Waits for a server holding the table at the registry's address.

        Returns (address, table info), or None once ``stop`` is set. ``reason``:
        why the client lost its server (logged); None at the first connection,
        which logs only if no server answers at once. ``since``: when the client
        last made progress (``time.monotonic()``), for the waiting time logged.
        ``address``: the client's address so far (default: the last one found);
        it is probed while the registry names none.
        Raises ``ValueError`` if a server answers without the table, and
        ``ReplayUnreachableError`` when none answered for ``connect_timeout_s``.
        """
        previous = address or self.address
        start = time.monotonic()
        since = start if since is None else since
        if reason is not None:
            log.warning(
                "%s: %s; no progress for %.1f s; looking up the replay server's address again",
                self.who,
                reason,
                start - since,
            )
        last_log = start
        tried = None
        tries = 0
        addresses: list[str] = []  # the addresses probed, in the order first tried
        while not stop.is_set():
            address = self.registry_address() or previous
            if address not in addresses:
                addresses.append(address)
            # The lost address is probed briefly (it is likely dead and the registry
            # may name a new one any moment), with the full deadline every 4th try.
            brief = reason is not None and address == previous and tries % 4 != 3
            timeout_s = min(1.0, self.probe_timeout_s) if brief else self.probe_timeout_s
            if self.connect_timeout_s is not None:  # not far past the connect timeout
                left = self.connect_timeout_s - (time.monotonic() - start)
                timeout_s = max(min(timeout_s, left), 1.0)
            tries += 1
            info = probe(address, self.table, timeout_s)
            now = time.monotonic()
            if info is not None:
                size, need = table_counts(info)
                if reason is None and tried is not None:
                    log.info(
                        "%s: the replay server answers at %s after %.1f s; table %s holds %d "
                        "items, samples from %d",
                        self.who,
                        address,
                        now - start,
                        self.table,
                        size,
                        need,
                    )
                elif reason is not None:
                    log.warning(
                        "%s: reconnected to the replay server at %s (was %s) after %.1f s "
                        "without progress (%.1f s looking for it); table %s holds %d items, "
                        "samples from %d",
                        self.who,
                        address,
                        previous,
                        now - since,
                        now - start,
                        self.table,
                        size,
                        need,
                    )
                self.address = address
                return address, info
            if self.connect_timeout_s is not None and now - start >= self.connect_timeout_s:
                raise self._unreachable(reason, addresses, now - start)
            if now - last_log >= self.log_every_s or tried is None:
                log.warning(
                    "%s: no replay server answers at %s yet (looking for %.1f s)",
                    self.who,
                    address,
                    now - start,
                )
                last_log = now
            tried = address
            stop.wait(self.poll_s)
        return None

    def _unreachable(
        self, reason: str | None, addresses: list[str], waited_s: float
    ) -> ReplayUnreachableError:
        where = " or ".join(addresses)
        looked_up = " (the address the registry holds)" if self._lookup is not None else ""
        lost = "" if reason is None else f"; it was lost when {reason}"
        return ReplayUnreachableError(
            f"{self.who}: no replay server with table {self.table!r} answered at {where}"
            f"{looked_up} for {waited_s:.1f} s (connect timeout "
            f"{self.connect_timeout_s:g} s: replay.connect_timeout_s){lost}"
        )
