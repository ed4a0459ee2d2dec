"""Small tabular models with known values, for the search tests.

Embeddings are int32 ids ``[B]`` into numpy tables, so expected search values
can be computed by hand (or by exact expectimax / minimax on the table).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from actors.mcts import base


def table_root(action_logits, value, state_ids) -> base.RootFnOutput:
    """Root output of a tabular toy model: rows ``state_ids`` of its tables."""
    ids = jnp.asarray(state_ids, jnp.int32)
    return base.RootFnOutput(
        prior_logits=jnp.asarray(action_logits, jnp.float32)[ids],
        value=jnp.asarray(value, jnp.float32)[ids],
        embedding=ids,
    )


@dataclasses.dataclass(frozen=True)
class TabularStochasticModel:
    """A finite stochastic MDP: ``S`` states, ``A`` actions, ``C`` chance outcomes.

    action_logits ``[S, A]``, value ``[S]``, chance_logits ``[S, A, C]``,
    afterstate_value ``[S, A]``, next_state ``[S, A, C]`` int, reward ``[S, A, C]``.
    Afterstate ``(s, a)`` has embedding id ``s * A + a``.
    """

    action_logits: np.ndarray
    value: np.ndarray
    chance_logits: np.ndarray
    afterstate_value: np.ndarray
    next_state: np.ndarray
    reward: np.ndarray

    @property
    def num_actions(self) -> int:
        return self.action_logits.shape[1]

    def root(self, state_ids) -> base.RootFnOutput:
        return table_root(self.action_logits, self.value, state_ids)

    def decision_fn(self, params, rng_key, action, state):
        del params, rng_key
        a = self.num_actions
        out = base.DecisionRecurrentFnOutput(
            chance_logits=jnp.asarray(self.chance_logits, jnp.float32)[state, action],
            afterstate_value=jnp.asarray(self.afterstate_value, jnp.float32)[state, action],
        )
        return out, (state * a + action).astype(jnp.int32)

    def chance_fn(self, params, rng_key, code, afterstate):
        del params, rng_key
        s, a = afterstate // self.num_actions, afterstate % self.num_actions
        nxt = jnp.asarray(self.next_state, jnp.int32)[s, a, code]
        out = base.ChanceRecurrentFnOutput(
            action_logits=jnp.asarray(self.action_logits, jnp.float32)[nxt],
            value=jnp.asarray(self.value, jnp.float32)[nxt],
            reward=jnp.asarray(self.reward, jnp.float32)[s, a, code],
            discount=jnp.ones(code.shape, jnp.float32),
        )
        return out, nxt


def random_stochastic_model(seed: int, num_states=6, num_actions=4, num_chance=3, absorbing=True):
    """A random tabular model; state 0 is the root, the last state is absorbing (value 0)."""
    rng = np.random.default_rng(seed)
    s, a, c = num_states, num_actions, num_chance
    value = rng.uniform(-1, 1, s).astype(np.float32)
    next_state = rng.integers(1, s, (s, a, c))
    reward = rng.uniform(-0.3, 0.3, (s, a, c)).astype(np.float32)
    if absorbing:
        value[-1] = 0.0
        next_state[-1] = s - 1
        reward[-1] = 0.0
    return TabularStochasticModel(
        action_logits=rng.normal(size=(s, a)).astype(np.float32),
        value=value,
        chance_logits=rng.normal(size=(s, a, c)).astype(np.float32),
        afterstate_value=rng.uniform(-1, 1, (s, a)).astype(np.float32),
        next_state=next_state,
        reward=reward,
    )


def two_buffer_fns(model: TabularStochasticModel, extra_width: int = 2):
    """``model``'s ``(decision_fn, chance_fn)`` with afterstates ``{"id": [B] int32,
    "extra": [B, extra_width] ones}``: a structure unlike the state's, so a search
    keeps two embedding buffers (and ``extra_width`` sets the second one's size)."""

    def decision_fn(params, key, action, state):
        out, after = model.decision_fn(params, key, action, state)
        return out, {"id": after, "extra": jnp.ones((after.shape[0], extra_width))}

    def chance_fn(params, key, code, after):
        return model.chance_fn(params, key, code, after["id"])

    return decision_fn, chance_fn


def one_step_chance_model(probs: np.ndarray, leaf_values: np.ndarray) -> TabularStochasticModel:
    """Root -> action a -> code k -> absorbing state with value ``leaf_values[a, k]``.

    probs ``[A, C]`` code probabilities per action. State 0 is the root; state
    ``1 + a * C + k`` is the leaf of ``(a, k)``: it keeps its value forever
    (every action leads back to itself with reward 0, and its afterstates have
    the same value), so every backed-up value below it equals
    ``leaf_values[a, k]`` exactly. Root prior and root value are uniform / 0;
    the afterstate values of the root actions are 0.
    """
    a, c = probs.shape
    s = 1 + a * c
    leaf = 1 + np.arange(a * c).reshape(a, c)
    next_state = np.zeros((s, a, c), np.int64)
    next_state[0] = leaf
    value = np.zeros(s, np.float32)
    afterstate_value = np.zeros((s, a), np.float32)
    chance_logits = np.zeros((s, a, c), np.float32)
    chance_logits[0] = np.log(np.maximum(probs, 1e-30))
    for i in range(a):
        for k in range(c):
            st = leaf[i, k]
            value[st] = leaf_values[i, k]
            next_state[st] = st
            afterstate_value[st] = leaf_values[i, k]
    return TabularStochasticModel(
        action_logits=np.zeros((s, a), np.float32),
        value=value,
        chance_logits=chance_logits,
        afterstate_value=afterstate_value,
        next_state=next_state,
        reward=np.zeros((s, a, c), np.float32),
    )


@dataclasses.dataclass(frozen=True)
class TabularGame:
    """A deterministic two-player (or one-player) game tree over ``S`` states.

    action_logits ``[S, A]``, value ``[S]`` (player to move), next_state
    ``[S, A]``, reward ``[S, A]`` (for the player who moved).
    """

    action_logits: np.ndarray
    value: np.ndarray
    next_state: np.ndarray
    reward: np.ndarray

    def root(self, state_ids) -> base.RootFnOutput:
        return table_root(self.action_logits, self.value, state_ids)

    def recurrent_fn(self, params, rng_key, action, state):
        del params, rng_key
        nxt = jnp.asarray(self.next_state, jnp.int32)[state, action]
        out = base.RecurrentFnOutput(
            reward=jnp.asarray(self.reward, jnp.float32)[state, action],
            discount=jnp.ones(action.shape, jnp.float32),
            prior_logits=jnp.asarray(self.action_logits, jnp.float32)[nxt],
            value=jnp.asarray(self.value, jnp.float32)[nxt],
        )
        return out, nxt


def two_ply_game(leaf_values: np.ndarray) -> TabularGame:
    """Root player picks ``a``, opponent picks ``b``, game ends: ``leaf_values[a, b]``.

    ``leaf_values`` ``[A, A]`` are from the root player's point of view and paid
    as the reward of the opponent's move (negated, as it is the opponent's
    reward). Terminal states are absorbing with value 0 and reward 0. The
    minimax value of the root is ``max_a min_b leaf_values[a, b]``.
    """
    a = leaf_values.shape[0]
    s = 1 + a + 1  # root, a opponent nodes, one terminal
    term = s - 1
    next_state = np.full((s, a), term, np.int64)
    next_state[0] = 1 + np.arange(a)
    reward = np.zeros((s, a), np.float32)
    for i in range(a):
        reward[1 + i] = -leaf_values[i]
    return TabularGame(
        action_logits=np.zeros((s, a), np.float32),
        value=np.zeros(s, np.float32),
        next_state=next_state,
        reward=reward,
    )


def batched(fn):
    """jit helper used by tests: ``jax.jit`` with static python settings closed over."""
    return jax.jit(fn)
