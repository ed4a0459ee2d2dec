"""Ray launcher: every node a Ray actor; Ray restarts crashed actors.

``ray.init(address=...)`` joins an existing cluster (``address="auto"`` or
``"ray://HOST:10001"``); without an address a local Ray instance is started.
Each node is an actor created with ``max_restarts=spec.max_restarts`` and
``max_task_retries=spec.max_restarts``: when its process dies, Ray starts a new
one and re-runs the node's ``run`` call, which resumes from its own
checkpoints. A named registry actor replaces the file registry (so nodes on
different machines find each other) and carries the stop flag.
"""

from __future__ import annotations

import logging
import os
import time

import ray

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
        ctx = NodeContext(
            self.spec.name,
            self.workdir,
            self.registry,
            self.registry.stopped,
            attempt=int(self.attempt),
        )
        self.spec.resolve()(ctx, **dict(self.spec.kwargs))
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
        self.registry = RegistryActor.remote()
        self.actors: dict[str, object] = {}
        self.refs: dict[str, object] = {}
        self.done: set[str] = set()

    def _start(self, spec: NodeSpec) -> None:
        actor_cls = ray.remote(NodeActor).options(
            name=f"{self.program.name}.{spec.name}.{time.time_ns()}",
            max_restarts=spec.max_restarts,
            max_task_retries=spec.max_restarts,
            num_cpus=spec.num_cpus,
        )
        actor = actor_cls.remote(spec, self.program.workdir, self.registry)
        self.actors[spec.name] = actor
        self.refs[spec.name] = actor.run.remote()
        log.info("node %s started as a Ray actor", spec.name)

    def run(self) -> dict:
        order = self.program.start_order()
        failures = {}
        try:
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
                                failures[name] = repr(e)
                                raise RuntimeError(
                                    f"node {name} failed after its restarts: {e}"
                                ) from e
                            self.done.add(name)
                jobs = {s.name for s in order if s.role == JOB}
                if jobs <= self.done:
                    break
        finally:
            self.stop_all()
        return {
            s.name: {
                "status": "done" if s.name in self.done else "stopped",
                "error": failures.get(s.name),
            }
            for s in order
        }

    def stop_all(self) -> None:
        ray.get(self.registry.stop.remote())
        pending = [r for n, r in self.refs.items() if n not in self.done]
        if pending:
            ray.wait(pending, num_returns=len(pending), timeout=self.stop_timeout_s)
        for actor in self.actors.values():
            ray.kill(actor, no_restart=True)
