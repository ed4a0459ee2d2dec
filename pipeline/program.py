"""The program graph: named nodes (replay server, feeders, learners, evaluators).

A node is a picklable spec naming an importable function ``module:function``
that is called as ``fn(ctx, **kwargs)`` with a ``NodeContext``. Two kinds:

* ``service`` nodes (replay server, feeders, actors, evaluators that watch a
  directory) run until the program stops them (``ctx.should_stop()``);
* ``job`` nodes (learners, labelling) run to completion; the program is done
  when every job has finished.

Nodes find each other through a registry (``ctx.publish`` / ``ctx.lookup``):
the replay server publishes its address, feeders and learners look it up. The
launchers (``pipeline.launchers``) start the nodes as local processes or Ray
actors, restart crashed nodes up to ``max_restarts`` times, and stop every node
on Ctrl-C or SIGTERM (``pipeline.signals``), which a node sees as
``ctx.should_stop()``.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

SERVICE = "service"
JOB = "job"


_BUILTIN_RESOURCES = ("CPU", "GPU", "memory", "object_store_memory")


def _check_resources(node: str, field: str, resources: Mapping[str, float]) -> None:
    """Raises ValueError naming ``node`` unless ``resources`` maps custom names to amounts > 0."""
    for name, amount in dict(resources).items():
        if not isinstance(name, str) or not name or name in _BUILTIN_RESOURCES:
            raise ValueError(
                f"node {node!r}: {field} names {name!r}; custom resource names only "
                f"(not {', '.join(_BUILTIN_RESOURCES)}: num_cpus asks for CPUs)"
            )
        if isinstance(amount, bool) or not isinstance(amount, (int, float)) or amount <= 0:
            raise ValueError(f"node {node!r}: {field}[{name!r}] = {amount!r} is not an amount > 0")


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    """One node of the program.

    Attributes:
      name: unique node name (also its log prefix).
      target: ``"package.module:function"`` called as ``fn(ctx, **kwargs)``.
      kwargs: JSON-serialisable keyword arguments.
      role: SERVICE (runs until stopped) or JOB (runs to completion).
      max_restarts: restarts after a crash (non-zero exit / exception).
      after: names of JOB nodes that must finish before this node starts
        (stages: state VQVAE, then code labelling, then the transition model).
      num_cpus: CPUs the node asks for (Ray scheduling).
      resources: custom Ray resources the node needs, name -> amount (e.g.
        ``{"worker_node": 1}`` of a Ray node started with ``ray start
        --resources '{"worker_node": 1}'``): it runs only on a Ray node that
        offers them, and after that node is lost it waits for another one.
      prefer_resources: custom Ray resources of the Ray node the node prefers:
        it starts on a live Ray node that offers them (without taking them),
        and a restart after that Ray node is lost goes to any node with room.
        The local launcher ignores both.
    """

    name: str
    target: str
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    role: str = JOB
    max_restarts: int = 3
    after: tuple[str, ...] = ()
    num_cpus: float = 1.0
    resources: Mapping[str, float] = dataclasses.field(default_factory=dict)
    prefer_resources: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.role not in (SERVICE, JOB):
            raise ValueError(f"node {self.name!r}: role must be 'service' or 'job'")
        if ":" not in self.target:
            raise ValueError(f"node {self.name!r}: target {self.target!r} is not 'module:function'")
        for field in ("resources", "prefer_resources"):
            _check_resources(self.name, field, getattr(self, field))

    def resolve(self) -> Callable:
        module_name, _, fn_name = self.target.partition(":")
        try:
            return getattr(importlib.import_module(module_name), fn_name)
        except (ImportError, AttributeError) as e:
            raise ValueError(f"node {self.name!r}: cannot import {self.target!r}: {e}") from e


@dataclasses.dataclass(frozen=True)
class Program:
    """A named set of nodes with a working directory for logs and the registry."""

    name: str
    nodes: tuple[NodeSpec, ...]
    workdir: str

    def __post_init__(self):
        names = [n.name for n in self.nodes]
        if len(set(names)) != len(names):
            raise ValueError(f"program {self.name!r}: duplicate node names in {names}")
        jobs = {n.name for n in self.nodes if n.role == JOB}
        for node in self.nodes:
            for dep in node.after:
                if dep not in jobs:
                    raise ValueError(
                        f"node {node.name!r} waits for {dep!r}, which is not a "
                        "job node of this program"
                    )
        self.start_order()  # raises on cycles

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"no node {name!r} in program {self.name!r}")

    def start_order(self) -> list[NodeSpec]:
        """Nodes in an order compatible with ``after`` (services first)."""
        order, placed = [], set()
        pending = sorted(self.nodes, key=lambda n: n.role != SERVICE)
        while pending:
            ready = [n for n in pending if set(n.after) <= placed]
            if not ready:
                raise ValueError(f"program {self.name!r}: cycle among {[n.name for n in pending]}")
            for n in ready:
                order.append(n)
                placed.add(n.name)
                pending.remove(n)
        return order

    def only(self, names: set[str]) -> Program:
        """The sub-program of ``names`` plus all service nodes (for a single stage)."""
        unknown = names - {n.name for n in self.nodes}
        if unknown:
            raise ValueError(f"unknown node(s) {sorted(unknown)} in program {self.name!r}")
        keep = tuple(
            dataclasses.replace(n, after=tuple(a for a in n.after if a in names))
            for n in self.nodes
            if n.name in names or n.role == SERVICE
        )
        return Program(self.name, keep, self.workdir)


class FileRegistry:
    """Key/value registry in ``DIR/registry`` (one JSON file per key), for local runs."""

    def __init__(self, workdir: str):
        self.root = os.path.join(workdir, "registry")
        os.makedirs(self.root, exist_ok=True)

    def publish(self, key: str, value: Any) -> None:
        tmp = os.path.join(self.root, f".{key}.tmp{os.getpid()}")
        with open(tmp, "w") as f:
            json.dump(value, f)
        os.replace(tmp, os.path.join(self.root, key + ".json"))

    def get(self, key: str) -> Any | None:
        try:
            with open(os.path.join(self.root, key + ".json")) as f:
                return json.load(f)
        except FileNotFoundError:
            return None

    def clear(self) -> None:
        for name in os.listdir(self.root):
            os.remove(os.path.join(self.root, name))


class NodeContext:
    """What a running node sees: its name, workdir, registry and stop signal."""

    def __init__(
        self, name: str, workdir: str, registry, stop_flag: Callable[[], bool], attempt: int = 0
    ):
        self.name = name
        self.workdir = workdir
        self.registry = registry
        self._stop_flag = stop_flag
        self.attempt = attempt  # 0 on the first start, n after the n-th restart

    def should_stop(self) -> bool:
        return self._stop_flag()

    def publish(self, key: str, value: Any) -> None:
        self.registry.publish(key, value)

    def lookup(self, key: str, timeout_s: float = 120.0, poll_s: float = 0.1) -> Any:
        """Waits for ``key`` to be published; raises TimeoutError naming it."""
        deadline = time.time() + timeout_s
        while time.time() < deadline:
            value = self.registry.get(key)
            if value is not None:
                return value
            if self.should_stop():
                raise InterruptedError(f"node {self.name}: stopped while waiting for {key!r}")
            time.sleep(poll_s)
        raise TimeoutError(f"node {self.name}: {key!r} was not published within {timeout_s}s")

    def sleep(self, seconds: float) -> bool:
        """Sleeps up to ``seconds``; returns True if the node should stop."""
        deadline = time.time() + seconds
        while time.time() < deadline:
            if self.should_stop():
                return True
            time.sleep(min(0.1, max(0.0, deadline - time.time())))
        return self.should_stop()
