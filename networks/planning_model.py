"""A run's transition model as its config describes it: path, sizes and network.

``PlanningModel.from_config(config)`` builds what an agent needs to search with
a trained model (no optimiser): the planning ``path`` ("trunk" for a trunk run,
which has no planning path: ``root`` only), the ``TransitionModelSpec`` of the
config's ``model`` block and the ``TransitionModel`` network. The transition
and trunk learners build their networks with the same ``model_spec``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from networks.transition_model import TransitionModel, TransitionModelSpec

TRUNK = "trunk"


def model_spec(config) -> TransitionModelSpec:
    """The spec of a config's ``model`` block (a transition or trunk config)."""
    return TransitionModelSpec(**config.model.to_dict())


def is_trunk_config(config) -> bool:
    """Whether a run's config is the trunk learner's (it has no planning ``path``)."""
    return config.get("kind") == TRUNK or "path" not in config


@dataclasses.dataclass(frozen=True)
class PlanningModel:
    """config (the run's), path, spec and network of a transition or trunk model."""

    config: Any
    path: str
    spec: TransitionModelSpec
    network: TransitionModel

    @classmethod
    def from_config(cls, config) -> PlanningModel:
        spec = model_spec(config)
        path = TRUNK if is_trunk_config(config) else config.path
        return cls(config, path, spec, TransitionModel(spec))
