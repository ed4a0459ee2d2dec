"""Local launcher: every node a process on this machine, under a supervisor.

Each node runs in a ``spawn`` process with its output in ``WORKDIR/logs/NODE.log``.
The supervisor starts nodes when the jobs they wait for have finished,
restarts a node that crashed (non-zero exit, including being killed) up to its
``max_restarts``, stops the services once every job is done, and on Ctrl-C,
SIGTERM (``pipeline.signals``) or any failure stops every node: SIGTERM and the
shared stop flag, then SIGKILL for what still runs after ``stop_timeout_s``.
A node takes SIGTERM as a request to stop (learners save a checkpoint, also
while they wait for a batch) and then exits with 143, so a node stopped from
outside the program is restarted like a crashed one. Nodes get SIGTERM too when
the launcher process dies (even by SIGKILL). Node PIDs are published in the
registry as ``pid.NODE``.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import os
import sys
import time

from pipeline import signals
from pipeline.program import JOB, SERVICE, FileRegistry, NodeContext, NodeSpec, Program

log = logging.getLogger(__name__)


def _node_main(spec: NodeSpec, workdir: str, attempt: int, stop_event) -> None:
    log_path = os.path.join(workdir, "logs", f"{spec.name}.log")
    os.makedirs(os.path.dirname(log_path), exist_ok=True)
    with open(log_path, "a", buffering=1) as log_file:
        os.dup2(log_file.fileno(), 1)
        os.dup2(log_file.fileno(), 2)
        sys.stdout = sys.stderr = log_file
        logging.basicConfig(
            level=logging.INFO,
            force=True,
            stream=log_file,
            format=f"%(asctime)s {spec.name} %(levelname)s %(name)s: %(message)s",
        )
        logging.info("starting (attempt %d)", attempt)
        signals.die_with_parent()
        with signals.node_sigterm() as terminated:
            ctx = NodeContext(
                spec.name,
                workdir,
                FileRegistry(workdir),
                lambda: terminated() or stop_event.is_set(),
                attempt,
            )
            try:
                spec.resolve()(ctx, **dict(spec.kwargs))
            except KeyboardInterrupt:
                logging.warning("interrupted")
                raise SystemExit(130) from None
            except BaseException as e:
                if terminated():  # e.g. a lookup or a data wait ended by the stop
                    logging.warning("stopped by SIGTERM: %r", e)
                    raise SystemExit(signals.EXIT_SIGTERM) from None
                logging.exception("node failed")
                raise SystemExit(1) from None
            if terminated():
                logging.warning("stopped by SIGTERM")
                raise SystemExit(signals.EXIT_SIGTERM)
        logging.info("finished")


@dataclasses.dataclass
class _NodeState:
    spec: NodeSpec
    process: multiprocessing.Process | None = None
    restarts: int = 0
    status: str = "pending"  # pending, running, done, failed, stopped
    exitcode: int | None = None


class NodeFailedError(RuntimeError):
    """A node crashed more often than its ``max_restarts`` allows."""


class LocalLauncher:
    """Runs a program as supervised local processes (see module docstring)."""

    def __init__(self, program: Program, poll_s: float = 0.2, stop_timeout_s: float = 20.0):
        self.program = program
        self.poll_s = poll_s
        self.stop_timeout_s = stop_timeout_s
        self._ctx = multiprocessing.get_context("spawn")
        self._stop = self._ctx.Event()
        os.makedirs(program.workdir, exist_ok=True)
        self.registry = FileRegistry(program.workdir)
        # Addresses and pids of an earlier run in this workdir are stale: a feeder
        # would find the old replay address before the new server publishes its own.
        self.registry.clear()
        self.nodes = {n.name: _NodeState(n) for n in program.start_order()}

    def _start(self, state: _NodeState) -> None:
        proc = self._ctx.Process(
            target=_node_main,
            args=(state.spec, self.program.workdir, state.restarts, self._stop),
            name=state.spec.name,
        )
        proc.start()
        state.process, state.status = proc, "running"
        self.registry.publish(f"pid.{state.spec.name}", proc.pid)
        log.info("node %s started (pid %d, attempt %d)", state.spec.name, proc.pid, state.restarts)

    def _jobs_done(self) -> bool:
        return all(s.status == "done" for s in self.nodes.values() if s.spec.role == JOB)

    def _poll(self) -> None:
        for state in self.nodes.values():
            if state.status == "pending":
                deps = [self.nodes[d] for d in state.spec.after]
                if all(d.status == "done" for d in deps):
                    self._start(state)
            elif state.status == "running" and not state.process.is_alive():
                code = state.process.exitcode
                state.exitcode = code
                if code == 0:
                    state.status = "done"
                    log.info("node %s finished", state.spec.name)
                elif state.restarts < state.spec.max_restarts:
                    state.restarts += 1
                    log.warning(
                        "node %s exited with %s; restart %d of %d",
                        state.spec.name,
                        code,
                        state.restarts,
                        state.spec.max_restarts,
                    )
                    self._start(state)
                else:
                    state.status = "failed"
                    raise NodeFailedError(
                        f"node {state.spec.name} failed with exit code {code} after "
                        f"{state.restarts} restarts; see "
                        f"{os.path.join(self.program.workdir, 'logs', state.spec.name + '.log')}"
                    )

    def running(self) -> list[str]:
        """Names of the nodes started and not finished (crashed ones included)."""
        return [n for n, s in self.nodes.items() if s.status == "running"]

    def stop_all(self) -> None:
        """SIGTERM and the stop flag, then SIGKILL for whatever runs after ``stop_timeout_s``."""
        running = [s for s in self.nodes.values() if s.process is not None and s.process.is_alive()]
        for s in running:  # SIGTERM first: a learner that sees the flag first saves nothing
            s.process.terminate()
        self._stop.set()
        deadline = time.time() + self.stop_timeout_s
        for s in running:
            s.process.join(max(0.0, deadline - time.time()))
        for s in running:
            if s.process.is_alive():
                log.warning(
                    "node %s ignored SIGTERM for %.0f s: SIGKILL", s.spec.name, self.stop_timeout_s
                )
                s.process.kill()
                s.process.join()
            if s.status == "running":
                s.status = "stopped" if s.spec.role == SERVICE else "interrupted"
                s.exitcode = s.process.exitcode

    def run(self) -> dict:
        """Runs until every job is done; returns {node: {status, restarts, exitcode}}."""
        log.info(
            "program %s: %d nodes, workdir %s",
            self.program.name,
            len(self.nodes),
            self.program.workdir,
        )
        try:
            with signals.raise_on_sigterm():
                while not self._jobs_done():
                    self._poll()
                    time.sleep(self.poll_s)
        except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM (signals.Terminated)
            log.warning("%s: stopping all nodes", e or "interrupted")
            raise
        finally:
            with signals.sigterm_ignored():  # a later SIGTERM cannot cut the stop short
                self.stop_all()
        return self.status()

    def status(self) -> dict:
        return {
            name: {"status": s.status, "restarts": s.restarts, "exitcode": s.exitcode}
            for name, s in self.nodes.items()
        }
