"""A trained transition model, loaded from a learner's workdir, as jitted search functions.

``ModelBundle.load(path)`` accepts a learner workdir (``config.json`` +
``checkpoints/<step>``) or one step folder ``.../checkpoints/<step>``, of the
transition learner or of the trunk learner (``learners.trunk``; path "trunk":
``root`` only, no dynamics, so no search or one-step values). It reads the
step and parameters only (``runstore.restore.restore_fields``: no optimiser is
built and its state is not read; an unreadable newest step falls back to the
previous one, with a warning). It exposes the functions the agents need, all
batched over B positions:

* ``root(obs int32 [B, 72]) -> RootFnOutput`` (policy logits [B, 4672], value [B],
  embedding [B, 8, 8, H]);
* ``stochastic_fns(chance_top_k)`` for ``actors.mcts.stochastic_muzero_policy``
  (VQ paths): ``root_embedding``, ``decision_fn`` and ``chance_fn``
  (:class:`StochasticFns`). A chance node keeps only the ``chance_top_k`` most
  probable joint codes of the K ** M (its "candidates"); VQPure trees follow the
  VQPure path (one action at the root, then code steps only);
* ``recurrent_fn`` for ``actors.mcts.muzero_policy`` (MuZero paths);
* ``step_values(obs, actions)``: Q-value of one step per (position, action).
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import jax
import jax.numpy as jnp
import numpy as np

from actors.mcts import (
    ChanceRecurrentFnOutput,
    DecisionRecurrentFnOutput,
    RecurrentFnOutput,
    RootFnOutput,
    primitives,
)
from networks.chess_state import NUM_ACTIONS
from networks.planning_model import PlanningModel
from networks.transition_model import joint_code_logits, split_joint_code, top_joint_codes
from runstore.restore import restore_fields
from runstore.runs import find_run

DEFAULT_CHANCE_TOP_K = 32


@dataclasses.dataclass
class ModelBundle:
    """Model, parameters and jitted functions of one transition-model checkpoint.

    ``model``: anything with the run's ``config``, ``path``, ``spec`` and
    ``network`` (a ``networks.planning_model.PlanningModel``, or a learner).
    """

    model: PlanningModel
    params: dict
    step: int
    source: str
    _fns_cache: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def load(cls, path: str) -> ModelBundle:
        run = find_run(path)
        model = PlanningModel.from_config(run.config())
        saved, step = restore_fields(run.checkpoints, ("step", "params"), run.step)
        params = jax.tree_util.tree_map(jnp.asarray, saved["params"])
        return cls(model, params, int(saved["step"]), path)

    @property
    def path(self) -> str:
        return self.model.path

    @property
    def spec(self):
        return self.model.spec

    @property
    def network(self):
        return self.model.network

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


class StochasticFns:
    """Search functions of a VQ model for ``actors.mcts.stochastic_muzero_policy``.

    ``root_embedding(state [B, ...])`` turns ``ModelBundle.root``'s embedding into
    the search embedding (do it inside the jitted search);
    ``decision_fn(params, key, action [B], embedding)`` and
    ``chance_fn(params, key, slot [B], embedding)`` are the recurrent functions.

    Chance nodes. With ``chance_top_k = C`` a chance node has the ``C' = min(C,
    K ** M)`` most probable joint codes of the code head as its outcomes
    (``networks.transition_model.top_joint_codes``, never materialising the
    K ** M joint): ``chance_logits`` ``[B, C']`` are their log-probabilities
    renormalised over the candidates, and the chance outcome ``c`` is candidate
    ``c`` (slot index, not the code). With ``chance_top_k=None`` every joint code
    is an outcome and ``c`` is its joint index (dense, ``[B, K ** M]``).

    Embeddings are dicts with the same structure at decision and chance nodes,
    so the tree keeps a single embedding buffer:

    * ``state`` float ``[B, 8, 8, H]``: the model state (afterstate at a chance
      node);
    * ``codes`` int32 ``[B, C', M]``: the candidate table of a chance node (not
      in dense mode; zeros in VQHybrid decision-node embeddings).

    VQPure (path ``s, a^0, k^1, k^2, ...``) also carries

    * ``at_root`` bool ``[B]`` (True only in ``root_embedding``): ``decision_fn``
      calls ``action_step`` only where it is set. Below the root every decision
      node is a pass-through: ``chance_fn`` gives it the action logits 0 for
      action 0 and ``-inf`` otherwise (one child slot), and its afterstate is the
      state itself, with the chance candidates and value of the state's own heads
      (``logits`` ``[B, C']``, ``codes``, ``value`` ``[B]``, cached by
      ``chance_fn`` so that the pass-through costs no network call);
    * ``last`` int32 ``[B, M]``, ``run`` int32 ``[B]``, ``done`` bool ``[B]``:
      the code-repeat rule. A branch ends when the same joint code (all M
      codebooks) was taken ``code_repeat_terminal`` consecutive code steps: that
      state gets value 0 and discount 0 (its edge keeps its reward), and every
      node below it value 0, reward 0, discount 0, so nothing below it changes
      any value above it (the search may still expand them). This replaces
      ``pure_code_repeat_terminal`` of the search, which compares slot indices.
    """

    def __init__(self, bundle: ModelBundle, chance_top_k: int | None, code_repeat_terminal: int):
        spec = bundle.spec
        if chance_top_k is not None and chance_top_k < 1:
            raise ValueError(f"chance_top_k must be >= 1 or None, got {chance_top_k}")
        self.bundle = bundle
        self.spec = spec
        self.pure = bundle.path == "vq_pure"
        self.dense = chance_top_k is None
        total = spec.num_chance_outcomes
        self.num_chance = total if self.dense else min(chance_top_k, total)
        self.code_repeat_terminal = code_repeat_terminal

    def _candidates(self, code_logits):
        """(chance logits [B, C'], candidate codes [B, C', M] or None when dense)."""
        if self.dense:
            return joint_code_logits(code_logits, self.spec), None
        return top_joint_codes(code_logits, self.spec, self.num_chance)

    def _codes(self, slot, emb):
        """int32 [B, M] codes of chance outcome ``slot`` [B]."""
        if self.dense:
            return split_joint_code(slot, self.spec.num_codebooks, self.spec.codebook_size)
        return emb["codes"][jnp.arange(slot.shape[0]), slot]

    def root_embedding(self, state):
        batch = state.shape[0]
        m = self.spec.num_codebooks
        emb = {"state": state}
        if not self.dense:
            emb["codes"] = jnp.zeros((batch, self.num_chance, m), jnp.int32)
        if self.pure:
            emb.update(
                logits=jnp.zeros((batch, self.num_chance), state.dtype),
                value=jnp.zeros((batch,), state.dtype),
                at_root=jnp.ones((batch,), bool),
                last=jnp.full((batch, m), -1, jnp.int32),
                run=jnp.zeros((batch,), jnp.int32),
                done=jnp.zeros((batch,), bool),
            )
        return emb

    def decision_fn(self, params, rng_key, action, emb):
        advance = self.bundle._advance
        state = emb["state"]
        if not self.pure:
            after, out = advance(params, "action_step", state, action)
            logits, codes = self._candidates(out["code_logits"])
            new = dict(emb, state=after)
            if codes is not None:
                new["codes"] = codes
            value = out["value"]
        else:
            at_root = emb["at_root"]
            cached = (state, emb["logits"], emb.get("codes"), emb["value"])

            def from_root(_):
                after, out = advance(params, "action_step", state, action)
                logits, codes = self._candidates(out["code_logits"])
                fresh = (after, logits, codes, out["value"])

                def pick(x, y):
                    return jnp.where(at_root.reshape((-1,) + (1,) * (x.ndim - 1)), x, y)

                return jax.tree_util.tree_map(pick, fresh, cached)

            # action_step only runs when some row of this call is at the root.
            after, logits, codes, value = primitives.cond_update(
                jnp.any(at_root), from_root, cached
            )
            value = jnp.where(emb["done"], 0.0, value).astype(value.dtype)
            new = dict(
                emb, state=after, logits=logits, value=value, at_root=jnp.zeros_like(at_root)
            )
            if codes is not None:
                new["codes"] = codes
        return DecisionRecurrentFnOutput(chance_logits=logits, afterstate_value=value), new

    def chance_fn(self, params, rng_key, code, emb):
        codes = self._codes(code, emb)
        nxt, out = self.bundle._advance(params, "code_step", emb["state"], codes)
        value, reward = out["value"], out["reward"]
        if not self.pure:
            new = dict(emb, state=nxt)
            if not self.dense:
                new["codes"] = jnp.zeros_like(emb["codes"])
            return (
                ChanceRecurrentFnOutput(
                    action_logits=out["policy_logits"],
                    value=value,
                    reward=reward,
                    discount=jnp.ones_like(value),
                ),
                new,
            )
        done = emb["done"]
        run = jnp.where(jnp.all(codes == emb["last"], axis=-1), emb["run"] + 1, 1)
        ends = jnp.zeros_like(done)
        if self.code_repeat_terminal:
            ends = ~done & (run >= self.code_repeat_terminal)
        now_done = done | ends
        value = jnp.where(now_done, 0.0, value).astype(value.dtype)
        reward = jnp.where(done, 0.0, reward).astype(reward.dtype)
        discount = jnp.where(now_done, 0.0, 1.0).astype(value.dtype)
        logits, cand = self._candidates(out["code_logits"])
        batch = value.shape[0]
        action_logits = jnp.full((batch, NUM_ACTIONS), -jnp.inf, value.dtype).at[:, 0].set(0.0)
        new = dict(
            state=nxt,
            logits=logits,
            value=value,
            at_root=jnp.zeros_like(emb["at_root"]),
            last=codes,
            run=run,
            done=now_done,
        )
        if cand is not None:
            new["codes"] = cand
        return (
            ChanceRecurrentFnOutput(
                action_logits=action_logits, value=value, reward=reward, discount=discount
            ),
            new,
        )
