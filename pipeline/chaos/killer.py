"""The chaos runner's killer: SIGKILL to randomly chosen running nodes, one at a time.

Kill ``i`` picks a kind from a cycle over the program's node kinds (shuffled
anew every round, so ``kills >= len(kinds)`` kills every kind), then a random
running node of that kind, waits a random gap (``min_gap_s``..``max_gap_s``
seconds) and sends it SIGKILL (the pid it published, ``pid.NODE``). Before the
next kill it waits, up to ``recover_timeout_s``, until the program recovered:
the node runs again (a new pid), a killed replay server has published its
restored table, and the learners step again. A replay server is only killed
while a learner is stepping, so the time the learners took to recover from it
can be measured.

Each kill is one record (times in seconds since the killer started):
``{"index", "node", "kind", "pid", "at_s", "learners": {name: step reached},
"checkpoints": {name: latest checkpoint step}, "learners_stepping": whether
they stepped in the last 2 s, "back_s": node running again, ...}``; a learner's adds ``resumed_from``, ``lost_steps`` and
``allowed_lost_steps`` (its checkpoint interval, plus the steps since a save
that was still being written, ``saving``, and was lost with the kill); a replay
server's ``restored_s`` (its table restored and published), ``restore_s``
(Reverb loading the checkpoint) and ``client_timeout_s``; both add
``learners_resumed_s`` (the learners step again, ``progress.Monitor``) and
``learners_stall_s`` (their longest pause between two steps).
"""

from __future__ import annotations

import logging
import os
import random
import signal
import threading
import time

log = logging.getLogger(__name__)


def alive(pid: int | None) -> bool:
    """Whether process ``pid`` runs (a zombie does not)."""
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, IndexError):
        return os.path.exists(f"/proc/{pid}") or not os.path.isdir("/proc")


class Killer:
    """Runs the kills on a daemon thread (see the module docstring).

    Args:
      launcher: a local or Ray launcher (``running()`` names the live nodes).
      registry: ``get(key)`` of the program's registry.
      nodes: node name -> (kind, observer, kwargs) of every node.
      monitor: the learners' progress (``runner.Monitor``).
      kills: SIGKILLs to send.
      seed: seeds the kinds, nodes and gaps.
    """

    def __init__(
        self,
        launcher,
        registry,
        nodes: dict,
        monitor,
        kills: int,
        seed: int,
        min_gap_s: float = 1.0,
        max_gap_s: float = 4.0,
        recover_timeout_s: float = 300.0,
    ):
        if kills < 0:
            raise ValueError(f"kills must be >= 0, got {kills}")
        if not 0 <= min_gap_s <= max_gap_s:
            raise ValueError(f"need 0 <= min_gap_s ({min_gap_s}) <= max_gap_s ({max_gap_s})")
        self.launcher = launcher
        self.registry = registry
        self.nodes = nodes
        self.monitor = monitor
        self.kills = kills
        self.rng = random.Random(seed)
        self.min_gap_s, self.max_gap_s = min_gap_s, max_gap_s
        self.recover_timeout_s = recover_timeout_s
        self.records: list[dict] = []
        self.snapshots: dict[str, set[str]] = {}  # evaluator -> games finished before a kill
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._began = time.time()
        self._thread = threading.Thread(target=self._guarded, daemon=True, name="chaos-killer")

    def start(self) -> None:
        self._began = time.time()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)

    def _now(self) -> float:
        return round(time.time() - self._began, 3)

    def _guarded(self) -> None:
        try:
            self._run()
        except BaseException as e:  # noqa: BLE001 - reported in the summary
            log.exception("chaos killer failed")
            self.error = e

    def _wait(self, condition, timeout_s: float) -> bool:
        """Polls ``condition()`` until True (True) or the timeout / the stop (False)."""
        deadline = time.time() + timeout_s
        while not self._stop.is_set():
            if condition():
                return True
            if time.time() > deadline:
                return False
            self._stop.wait(0.1)
        return False

    def _pid(self, name: str) -> int | None:
        return self.registry.get(f"pid.{name}")

    def _kinds(self) -> list[str]:
        return sorted({kind for kind, _, _ in self.nodes.values()})

    def _learners(self) -> list[str]:
        return [n for n, (kind, _, _) in self.nodes.items() if kind == "learner"]

    def _run(self) -> None:
        cycle: list[str] = []
        killed_pids: set[int] = set()
        while len(self.records) < self.kills and not self._stop.is_set():
            if not cycle:
                cycle = self._kinds()
                self.rng.shuffle(cycle)
            kind = cycle.pop()
            if self._stop.wait(self.rng.uniform(self.min_gap_s, self.max_gap_s)):
                return

            def victims(kind=kind):
                live = set(self.launcher.running())
                return [
                    n
                    for n, (k, _, _) in self.nodes.items()
                    if k == kind
                    and n in live
                    and self._pid(n) not in killed_pids
                    and alive(self._pid(n))
                ]

            if not self._wait(victims, self.recover_timeout_s):
                if self._stop.is_set():
                    return
                log.warning("chaos: no running %s node to kill; skipping it", kind)
                continue
            name = self.rng.choice(sorted(victims()))
            if kind == "replay":  # measurable only while the learners step
                self._wait(self._stepping, self.recover_timeout_s)
            self._kill(len(self.records), name, kind, killed_pids)

    def _stepping(self) -> bool:
        """Whether every running learner stepped in the last 2 s."""
        return self.monitor.stepping(
            [n for n in self._learners() if n in self.launcher.running()], 2.0
        )

    def _kill(self, index: int, name: str, kind: str, killed_pids: set[int]) -> None:
        _, observer, kwargs = self.nodes[name]
        learners = self._learners()
        steps = {n: self.monitor.step(n) for n in learners}
        checkpoints = {n: self.nodes[n][1].checkpoint(self.nodes[n][2]) for n in learners}
        stepping = self._stepping()
        if kind == "evaluator":
            self.snapshots.setdefault(name, set()).update(observer.finished(kwargs))
        saving = observer.saving(kwargs) if kind == "learner" and observer.saving else None
        pid = self._pid(name)
        if pid is None or not alive(pid):
            return
        os.kill(pid, signal.SIGKILL)
        killed_at = time.time()
        killed_pids.add(pid)
        record = {
            "index": index,
            "node": name,
            "kind": kind,
            "pid": pid,
            "at_s": self._now(),
            "learners": steps,
            "checkpoints": checkpoints,
            "learners_stepping": stepping,
        }
        log.warning("chaos kill %d: SIGKILL %s (%s, pid %d)", index, name, kind, pid)
        if kind == "learner":
            resumed = observer.checkpoint(kwargs) or 0  # what a restart restores
            record["resumed_from"] = resumed
            record["lost_steps"] = max(0, (steps[name] or 0) - resumed)
            allowed = observer.interval(kwargs)
            if saving is not None and saving > resumed:  # the kill lost a save in flight
                record["saving"] = saving
                allowed += max(0, (steps[name] or 0) - saving)
            record["allowed_lost_steps"] = allowed
        self.records.append(record)
        back = self._wait(  # (a job that finished just before its kill stays down)
            lambda: (
                (self._pid(name) not in killed_pids and alive(self._pid(name)))
                or name not in self.launcher.running()
            ),
            self.recover_timeout_s,
        )
        record["back_s"] = round(time.time() - killed_at, 3) if back else None
        if kind == "replay":
            restored = None

            def published():
                nonlocal restored
                value = self.registry.get(f"{name}.restored")
                if value and value.get("time", 0) > killed_at:
                    restored = value
                return restored is not None

            if self._wait(published, self.recover_timeout_s):
                record["restored_s"] = round(restored["time"] - killed_at, 3)
                record["restore_s"] = restored.get("restore_s")
                record["restored_items"] = restored.get("size")
            record["client_timeout_s"] = observer.client_timeout_s(kwargs)
        if kind in ("replay", "learner"):
            self._learners_resumed(record, killed_at, restored_at=record.get("restored_s"))

    def _learners_resumed(self, record: dict, killed_at: float, restored_at: float | None) -> None:
        """When the learners stepped again: the end of their longest stall since the kill.

        The learners may go on for a few steps on prefetched batches after the
        kill, so the first step after it says nothing; the stall does. It is
        read once each learner has made ``3`` steps after the node came back.
        """
        back = killed_at + (restored_at if restored_at is not None else record["back_s"] or 0.0)
        waiting = [n for n in self._learners() if n in self.launcher.running()]
        if not waiting or not self._wait(
            lambda: all(
                self.monitor.count_after(n, back) >= 3 or n not in self.launcher.running()
                for n in waiting
            ),
            self.recover_timeout_s,
        ):
            record["learners_resumed_s"] = None
            return
        stalls = [self.monitor.longest_stall(n, killed_at) for n in waiting]
        record["learners_resumed_s"] = round(max(end for end, _ in stalls) - killed_at, 3)
        record["learners_stall_s"] = round(max(gap for _, gap in stalls), 3)
