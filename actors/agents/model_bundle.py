"""A trained transition model, loaded from a learner's workdir, as jitted search functions.

``ModelBundle.load(path)`` accepts a learner workdir (``config.json`` +
``checkpoints/<step>``) or one step folder ``.../checkpoints/<step>``. It exposes
the functions the agents need, all batched over B positions:

* ``root(obs int32 [B, 72]) -> RootFnOutput`` (policy logits [B, 4672], value [B],
  embedding [B, 8, 8, H]);
* ``decision_fn`` / ``chance_fn`` for ``actors.mcts.stochastic_muzero_policy``
  (VQ paths: chance outcomes are joint codes, K ** M of them);
* ``recurrent_fn`` for ``actors.mcts.muzero_policy`` (MuZero paths);
* ``step_values(obs, actions)``: Q-value of one step per (position, action).
"""

from __future__ import annotations

import dataclasses
import json
import os
from functools import cached_property

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from actors.mcts import (
    ChanceRecurrentFnOutput,
    DecisionRecurrentFnOutput,
    RecurrentFnOutput,
    RootFnOutput,
)
from learners.common.checkpointing import Checkpointer
from learners.transition.learner import TransitionLearner
from networks.transition_model import joint_code_logits, split_joint_code


def _find_run(path: str) -> tuple[str, int | None]:
    """(workdir, step or None for the latest) of a workdir or a step folder."""
    path = os.path.abspath(path)
    if os.path.isfile(os.path.join(path, "config.json")):
        return path, None
    parent = os.path.dirname(path)
    if os.path.basename(parent) == "checkpoints" and os.path.basename(path).isdigit():
        workdir = os.path.dirname(parent)
        if os.path.isfile(os.path.join(workdir, "config.json")):
            return workdir, int(os.path.basename(path))
    raise FileNotFoundError(
        f"checkpoint {path!r} is neither a learner workdir (with config.json) nor a "
        "step folder WORKDIR/checkpoints/<step>"
    )


def dummy_window(config: ml_collections.ConfigDict) -> dict:
    """A zero window batch of the learner's shapes (to build parameter structures)."""
    m = config.unroll_steps
    return {
        "observation": np.zeros((1, m, 72), np.int32),
        "action": np.zeros((1, m), np.int32),
        "policy_mask": np.ones((1, m), np.float32),
        "reward": np.zeros((1, m), np.float32),
        "value_target": np.zeros((1, m), np.float32),
        "codes": np.zeros((1, m, max(config.model.num_codebooks, 1)), np.int32),
    }


@dataclasses.dataclass
class ModelBundle:
    """Network, parameters and jitted functions of one transition-model checkpoint."""

    learner: TransitionLearner
    params: dict
    step: int
    source: str
    _fns_cache: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def load(cls, path: str) -> ModelBundle:
        workdir, step = _find_run(path)
        with open(os.path.join(workdir, "config.json")) as f:
            config = ml_collections.ConfigDict(json.load(f))
        learner = TransitionLearner(config)
        target = learner.init(dummy_window(config))
        checkpointer = Checkpointer(
            os.path.join(workdir, "checkpoints"), save_every=0, async_save=False
        )
        try:
            state = checkpointer.restore(target, step)
        finally:
            checkpointer.close()
        return cls(learner, state.params, int(state.step), path)

    @property
    def path(self) -> str:
        return self.learner.path

    @property
    def spec(self):
        return self.learner.spec

    @property
    def network(self):
        return self.learner.network

    @property
    def stochastic(self) -> bool:
        return self.path in ("vq_hybrid", "vq_pure")

    @property
    def two_player(self) -> bool:
        return self.path == "muzero_two_player"

    @cached_property
    def root(self):
        net = self.network

        def fn(params, obs):
            def run(m):
                state = m.represent(obs)
                return state, m.predict(state)

            state, out = net.apply({"params": params}, method=run)
            return RootFnOutput(
                prior_logits=out["policy_logits"], value=out["value"], embedding=state
            )

        jitted = jax.jit(fn)
        return lambda obs: jitted(self.params, jnp.asarray(obs, jnp.int32))

    def _advance(self, params, step: str, state, token):
        """(next state, head outputs) after ``step`` ("action_step"/"code_step")."""

        def run(m):
            nxt = getattr(m, step)(state, token)
            return nxt, m.predict(nxt)

        return self.network.apply({"params": params}, method=run)

    def _predict(self, params, state):
        return self.network.apply({"params": params}, state, method="predict")

    def stochastic_fns(
        self, chance_top_k: int | None = DEFAULT_CHANCE_TOP_K, code_repeat_terminal: int = 10
    ) -> StochasticFns:
        """Search functions of a VQ model (cached per setting); see :class:`StochasticFns`."""
        if not self.stochastic:
            raise ValueError(f"a {self.path!r} model has no chance nodes")
        key = (chance_top_k, code_repeat_terminal)
        if key not in self._fns_cache:
            self._fns_cache[key] = StochasticFns(self, chance_top_k, code_repeat_terminal)
        return self._fns_cache[key]

    def recurrent_fn(self, params, rng_key, action, state):
        nxt, out = self._advance(params, "action_step", state, action)
        return (
            RecurrentFnOutput(
                reward=out["reward"],
                discount=jnp.ones_like(out["value"]),
                prior_logits=out["policy_logits"],
                value=out["value"],
            ),
            nxt,
        )

    @cached_property
    def _step_values(self):
        two_player = self.two_player

        def fn(params, obs, actions):
            def run(m):
                after = m.action_step(m.represent(obs), actions)
                return m.predict(after)

            out = self.network.apply({"params": params}, method=run)
            if two_player:  # the next state is the opponent's: negamax
                return out["reward"] - out["value"]
            return out["value"]

        return jax.jit(fn)

    def step_values(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """float [N]: value of taking ``actions[i]`` in ``obs[i]`` (mover's view)."""
        return np.asarray(
            self._step_values(
                self.params, jnp.asarray(obs, jnp.int32), jnp.asarray(actions, jnp.int32)
            )
        )
