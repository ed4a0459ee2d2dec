"""Where the Ray launcher places its actors on a cluster of Ray nodes.

* A node spec's ``resources`` (custom Ray resources, e.g. ``{"worker_node": 1}``)
  become the actor's ``resources``: Ray runs it only on a Ray node started with
  them (``ray start --resources '{"worker_node": 1}'``), restarts included.
* Its ``prefer_resources`` pick a live Ray node offering them (``ray.nodes()``)
  at the start; the actor gets a soft node affinity to it
  (``NodeAffinitySchedulingStrategy(soft=True)``): it starts there, and when
  Ray restarts it after that node is lost it goes to any node with room. Of
  several such nodes, the one holding the fewest of this launcher's actors.
  (A node spec asking for no resources at all, ``num_cpus=0`` and no
  ``resources``, may be placed anywhere: Ray ignores a soft affinity then.)
* The registry actor is pinned to the driver's Ray node: it lives as long as
  the program (a lost worker node must not take it along).
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Mapping

log = logging.getLogger(__name__)


def offers(node: Mapping, wanted: Mapping[str, float]) -> bool:
    """Whether ``node`` (an entry of ``ray.nodes()``) is alive with ``wanted`` in its totals."""
    total = node.get("Resources", {})
    return bool(node.get("Alive")) and all(total.get(k, 0) >= v for k, v in wanted.items())


class Placer:
    """Ray actor options for the node specs of one launcher (see the module docstring)."""

    def __init__(self):
        self.placed: collections.Counter = collections.Counter()  # Ray node id -> actors

    def preferred_node(self, wanted: Mapping[str, float], nodes: list[Mapping]) -> str | None:
        """The id of the live node of ``nodes`` offering ``wanted`` with the fewest actors."""
        candidates = sorted(n["NodeID"] for n in nodes if offers(n, wanted))
        if not candidates:
            return None
        return min(candidates, key=lambda node_id: self.placed[node_id])

    def options(self, spec, nodes: list[Mapping] | None = None) -> dict:
        """``actor.options(...)`` keywords placing ``spec``; ``nodes`` default ``ray.nodes()``."""
        import ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        options = {}
        if spec.resources:
            options["resources"] = dict(spec.resources)
        if spec.prefer_resources:
            nodes = ray.nodes() if nodes is None else nodes
            node_id = self.preferred_node(spec.prefer_resources, nodes)
            if node_id is None:
                log.warning(
                    "node %s prefers a Ray node with %s; none of the %d live nodes offers "
                    "them, so Ray places it",
                    spec.name,
                    dict(spec.prefer_resources),
                    sum(1 for n in nodes if n.get("Alive")),
                )
            else:
                self.placed[node_id] += 1
                options["scheduling_strategy"] = NodeAffinitySchedulingStrategy(node_id, soft=True)
        return options


def driver_node():
    """A scheduling strategy pinning an actor to the driver's Ray node.

    Hard: Ray places an actor that asks for no resources (the registry,
    ``num_cpus=0``) on a random node despite a soft affinity.
    """
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    return NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
