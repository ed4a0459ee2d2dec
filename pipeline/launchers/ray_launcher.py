"""Ray launcher: every node a Ray actor; Ray restarts crashed actors.

``ray.init(address=...)`` joins an existing cluster (``address="auto"`` or
``"ray://HOST:10001"``); without an address a local Ray instance is started.
Each node is an actor created with ``max_restarts=spec.max_restarts`` and
``max_task_retries=spec.max_restarts``: when its process dies, Ray starts a new
one and re-runs the node's ``run`` call, which resumes from its own
checkpoints. A named registry actor replaces the file registry (so nodes on
different machines find each other) and carries the stop flag.

Placement (``ray_placement``): a node spec's ``resources`` pin its actor to Ray
nodes offering them; its ``prefer_resources`` start it on such a node and let a
restart after that node is lost go to any node with room; the registry stays
on the driver's node. On a lost Ray node Ray restarts its actors elsewhere
(they count against ``max_restarts``) and they resume from their checkpoints
(the workdir must be shared by the machines).

Stopping (``pipeline.signals``): SIGTERM or Ctrl-C to the launcher raises the
stop flag; each node turns it into a SIGTERM to its own process, which it takes
as a request to stop (learners save a checkpoint, also while they wait for a
batch); nodes still running after ``stop_timeout_s`` are killed. A node that
gets SIGTERM from outside the program stops the same way and then exits, so
Ray restarts it like a crashed one; so does a node that raises (its error is
logged and published as ``error.NODE``; the launcher's error names the last).
"""

from __future__ import annotations

import logging
import os
import time

import ray

from pipeline import signals
from pipeline.launchers import ray_placement
from pipeline.program import JOB, NodeContext, NodeSpec, Program

log = logging.getLogger(__name__)


@ray.remote(num_cpus=0)
class RegistryActor:
    """Key/value registry and stop flag shared by all nodes of a program."""

    def __init__(self):
        self._values: dict = {}
        self._stop = False

    def publish(self, key, value):
        self._values[key] = value

    def get(self, key):
        return self._values.get(key)

    def stop(self):
        self._stop = True

    def stopped(self):
        return self._stop


class _RayRegistry:
    """Client side of RegistryActor with the FileRegistry interface."""

    def __init__(self, actor):
        self._actor = actor
        self._stop_checked = 0.0
        self._stopped = False

    def publish(self, key, value):
        ray.get(self._actor.publish.remote(key, value))

    def get(self, key):
        return ray.get(self._actor.get.remote(key))

    def stopped(self) -> bool:
        now = time.time()
        if not self._stopped and now - self._stop_checked > 0.5:
            self._stop_checked = now
            self._stopped = ray.get(self._actor.stopped.remote())
        return self._stopped


class NodeActor:
    """Hosts one node; ``run`` calls the node function with a NodeContext."""

    def __init__(self, spec: NodeSpec, workdir: str, registry_actor):
        self.spec = spec
        self.workdir = workdir
        self.registry = _RayRegistry(registry_actor)
        self.registry.publish(f"pid.{spec.name}", os.getpid())
        self.attempt = ray.get_runtime_context().was_current_actor_reconstructed
        logging.basicConfig(
            level=logging.INFO, format=f"%(asctime)s {spec.name} %(levelname)s: %(message)s"
        )

    def pid(self) -> int:
        return os.getpid()

    def run(self):
        # The program's stop becomes a SIGTERM to this process: one path for both.
        with signals.node_sigterm() as terminated:
            forwarding = signals.forward_stop(self.registry.stopped)
            ctx = NodeContext(
                self.spec.name, self.workdir, self.registry, terminated, attempt=int(self.attempt)
            )
            try:
                self.spec.resolve()(ctx, **dict(self.spec.kwargs))
            except BaseException as e:
                if not terminated():  # a crash, as on the local launcher: Ray restarts it
                    logging.exception("%s failed", self.spec.name)
                    self.registry.publish(f"error.{self.spec.name}", repr(e))
                    logging.shutdown()
                    os._exit(1)
                logging.warning("%s stopped by SIGTERM: %r", self.spec.name, e)
            finally:
                forwarding.set()
            if terminated() and not self.registry.stopped():
                logging.warning("%s: SIGTERM from outside the program; exiting", self.spec.name)
                logging.shutdown()
                os._exit(signals.EXIT_SIGTERM)  # Ray restarts the actor and reruns the node
        return self.spec.name


class RayLauncher:
    """Runs a program as Ray actors (see module docstring)."""

    def __init__(
        self,
        program: Program,
        address: str | None = None,
        num_cpus: int | None = None,
        poll_s: float = 0.5,
        stop_timeout_s: float = 20.0,
    ):
        self.program = program
        self.poll_s = poll_s
        self.stop_timeout_s = stop_timeout_s
        if not ray.is_initialized():
            if address:
                ray.init(address=address)
            else:
                ray.init(num_cpus=num_cpus, include_dashboard=False)
        os.makedirs(program.workdir, exist_ok=True)
        self.registry = RegistryActor.options(
            scheduling_strategy=ray_placement.driver_node()
        ).remote()
        self._placer = ray_placement.Placer()
        self.actors: dict[str, object] = {}
        self.refs: dict[str, object] = {}
        self.done: set[str] = set()

    def _start(self, spec: NodeSpec) -> None:
        actor_cls = ray.remote(NodeActor).options(
            name=f"{self.program.name}.{spec.name}.{time.time_ns()}",
            max_restarts=spec.max_restarts,
            max_task_retries=spec.max_restarts,
            num_cpus=spec.num_cpus,
            **self._placer.options(spec),
        )
        actor = actor_cls.remote(spec, self.program.workdir, self.registry)
        self.actors[spec.name] = actor
        self.refs[spec.name] = actor.run.remote()
        log.info("node %s started as a Ray actor", spec.name)

    def running(self) -> list[str]:
        """Names of the nodes started and not finished."""
        return [n for n in self.actors if n not in self.done]

    def run(self) -> dict:
        order = self.program.start_order()
        failures = {}
        try:
            with signals.raise_on_sigterm():
                self._supervise(order, failures)
        except KeyboardInterrupt as e:  # Ctrl-C or SIGTERM (signals.Terminated)
            log.warning("%s: stopping all nodes", e or "interrupted")
            raise
        finally:
            with signals.sigterm_ignored():  # a later SIGTERM cannot cut the stop short
                self.stop_all()
        return {
            s.name: {
                "status": "done" if s.name in self.done else "stopped",
                "error": failures.get(s.name),
            }
            for s in order
        }

    def _supervise(self, order: list[NodeSpec], failures: dict) -> None:
        """Starts nodes as their jobs finish; returns when every job is done."""
        while True:
            for spec in order:
                if spec.name not in self.actors and set(spec.after) <= self.done:
                    self._start(spec)
            pending = {n: r for n, r in self.refs.items() if n not in self.done}
            if pending:
                ready, _ = ray.wait(list(pending.values()), timeout=self.poll_s)
                for name, ref in pending.items():
                    if ref in ready:
                        try:
                            ray.get(ref)
                        except Exception as e:  # noqa: BLE001 - reported below
                            last = ray.get(self.registry.get.remote(f"error.{name}"))
                            failures[name] = last or repr(e)
                            raise RuntimeError(
                                f"node {name} failed after its restarts: {last or e}"
                            ) from e
                        self.done.add(name)
            jobs = {s.name for s in order if s.role == JOB}
            if jobs <= self.done:
                break

    def stop_all(self) -> None:
        ray.get(self.registry.stop.remote())
        pending = [r for n, r in self.refs.items() if n not in self.done]
        if pending:
            ray.wait(pending, num_returns=len(pending), timeout=self.stop_timeout_s)
        for actor in self.actors.values():
            ray.kill(actor, no_restart=True)
