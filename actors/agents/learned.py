"""Agents built on a trained transition model: imitation, Q-value and MCTS.

All three implement ``select_move(board)`` and the batched
``select_moves(boards) -> moves``, which evaluates every position in one network
call (one search over B roots for MCTS); ``actors.batched_acting`` uses it to
play many games at once.

* ``ImitationAgent``: argmax of the policy head at the root over legal moves.
* ``QValueAgent``: unrolls one step for every legal action and picks the best
  value (VQ paths: the afterstate value; MuZero two-player: ``r - v(s')``).
* ``MCTSAgent``: ``actors.mcts.stochastic_muzero_policy`` for VQHybrid / VQPure
  (chance mode neutral, adversarial or cooperative; each chance node keeps the
  ``chance_top_k`` most probable joint codes, 0 = all K ** M; VQPure trees take
  one action at the root and only code steps below it, see
  ``actors.agents.model_bundle.StochasticFns``) and
  ``actors.mcts.muzero_policy`` for the MuZero paths. The final move is the most
  visited action; with ``sample_moves=N`` the agent's first N moves are sampled
  from the actions with N(a) > 0.01 N_max, proportionally to N(a) (the paper's
  stochastic policy for games between learned agents). The search is compiled
  by ``actors.mcts.cpu.compile_search`` (plain ``jax.jit`` off XLA:CPU).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import chess
import jax
import jax.numpy as jnp
import numpy as np

from actors import mcts
from actors.agents.base import BaseAgent, SearchLimit
from actors.agents.model_bundle import DEFAULT_CHANCE_TOP_K, ModelBundle
from actors.mcts.cpu import compile_search
from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs

_BUNDLES: dict[str, ModelBundle] = {}


def load_bundle(checkpoint: str) -> ModelBundle:
    """Loads (once per process) the transition model at ``checkpoint``."""
    if checkpoint not in _BUNDLES:
        _BUNDLES[checkpoint] = ModelBundle.load(checkpoint)
    return _BUNDLES[checkpoint]


def bucket_size(n: int) -> int:
    """The padded batch size for ``n`` rows: the next power of two (one compiled
    shape per bucket instead of one per batch size as games of a batch end)."""
    return 1 << max(0, int(n) - 1).bit_length()


def pad_rows(x: np.ndarray, size: int) -> np.ndarray:
    """``x`` [n, ...] padded to [size, ...] by repeating row 0."""
    if len(x) == size:
        return x
    return np.concatenate([x, np.repeat(x[:1], size - len(x), 0)])


def sticky_size(n: int, compiled: set[int], shrink_ratio: int) -> int:
    """The padded batch size for ``n`` rows when ``compiled`` sizes exist already: the
    smallest of them that holds ``n`` rows while ``n`` fills at least 1/``shrink_ratio``
    of it, else a new ``bucket_size(n)``. As the games of a batch end, a search keeps
    its compiled executable until a smaller one would be ``shrink_ratio`` times
    cheaper per call (a compile costs as much as tens of calls); 1: one size per
    power of two."""
    fits = [s for s in compiled if n <= s < n * shrink_ratio]
    return min(fits) if fits else bucket_size(n)


def _encode(
    boards: Sequence[chess.Board], size: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(obs int32 [P, 72], legal bool [P, 4672]) padded to P = ``size`` (default
    ``bucket_size(len)``)."""
    obs = np.stack([chess_obs.encode_observation(b) for b in boards])
    legal = np.stack([chess_actions.legal_mask(b) for b in boards])
    size = size or bucket_size(len(boards))
    return pad_rows(obs, size), pad_rows(legal, size)


class _LearnedAgent(BaseAgent):
    def __init__(self, bundle: ModelBundle, name: str):
        self.bundle = bundle
        self.name = name

    def select_move(
        self,
        board: chess.Board,
        limit: SearchLimit | None = None,
        stop: threading.Event | None = None,
    ) -> chess.Move:
        return self.select_moves([board])[0]

    def select_moves(self, boards: Sequence[chess.Board]) -> list[chess.Move]:
        raise NotImplementedError


class ImitationAgent(_LearnedAgent):
    def select_moves(self, boards):
        obs, legal = _encode(boards)
        logits = np.asarray(self.bundle.root(obs).prior_logits)
        best = np.where(legal, logits, -np.inf).argmax(axis=-1)[: len(boards)]
        return [chess_actions.decode_move(b, a) for b, a in zip(boards, best, strict=True)]


class QValueAgent(_LearnedAgent):
    def select_moves(self, boards):
        obs_rows, action_rows, owners = [], [], []
        for i, board in enumerate(boards):
            legal = chess_actions.legal_action_indices(board)
            obs = chess_obs.encode_observation(board)
            obs_rows.append(np.repeat(obs[None], len(legal), 0))
            action_rows.append(legal)
            owners.append(np.full(len(legal), i))
        acts = np.concatenate(action_rows)
        size = bucket_size(len(acts))
        obs = pad_rows(np.concatenate(obs_rows), size)
        values = self.bundle.step_values(obs, pad_rows(acts, size))[: len(acts)]
        owners = np.concatenate(owners)
        moves = []
        for i, board in enumerate(boards):
            rows = np.flatnonzero(owners == i)
            moves.append(chess_actions.decode_move(board, acts[rows[np.argmax(values[rows])]]))
        return moves


class MCTSAgent(_LearnedAgent):
    """Search with the transition model (see module docstring)."""

    def __init__(
        self,
        bundle: ModelBundle,
        name: str,
        simulations: int = 100,
        chance_mode: str = "neutral",
        sample_moves: int = 0,
        seed: int = 0,
        top_k: int = 16,
        root_slots: int = 128,
        chance_top_k: int | None = DEFAULT_CHANCE_TOP_K,
        shrink_ratio: int = 4,
    ):
        super().__init__(bundle, name)
        if shrink_ratio < 1:
            raise ValueError(f"shrink_ratio must be >= 1, got {shrink_ratio}")
        self.shrink_ratio = shrink_ratio
        self._sizes: set[int] = set()  # padded batch sizes searched so far
        if simulations < 1:
            raise ValueError(f"simulations must be >= 1, got {simulations}")
        if chance_mode not in mcts.CHANCE_MODES:
            raise ValueError(f"chance_mode must be one of {mcts.CHANCE_MODES}, got {chance_mode!r}")
        self.simulations = simulations
        self.chance_mode = chance_mode
        self.sample_moves = sample_moves
        self._rng = np.random.default_rng(seed)
        self._key = jax.random.PRNGKey(seed)
        self._moves_played = 0
        b = bundle
        self.chance_top_k = chance_top_k or None  # 0 / None: all K ** M joint codes
        fns = b.stochastic_fns(self.chance_top_k) if b.stochastic else None

        def search(params, key, root, invalid):
            if b.stochastic:
                root = root.replace(embedding=fns.root_embedding(root.embedding))
                return mcts.stochastic_muzero_policy(
                    params,
                    key,
                    root,
                    fns.decision_fn,
                    fns.chance_fn,
                    simulations,
                    invalid_actions=invalid,
                    chance_mode=chance_mode,
                    dirichlet_fraction=0.0,
                    top_k=top_k,
                    root_slots=root_slots,
                    # VQPure's code-repeat rule (10 steps) lives in the bundle's
                    # functions: the search's own rule compares slot indices.
                    pure_code_repeat_terminal=None,
                )
            return mcts.muzero_policy(
                params,
                key,
                root,
                b.recurrent_fn,
                simulations,
                invalid_actions=invalid,
                two_player=b.two_player,
                dirichlet_fraction=0.0,
                top_k=top_k,
                root_slots=root_slots,
            )

        # One executable per padded batch size.
        self._search = compile_search(search, batch_of=lambda *args: args[-1].shape[0])

    def new_game(self) -> None:
        self._moves_played = 0

    def search(self, boards: Sequence[chess.Board]):
        """The PolicyOutput of one batched search over ``boards`` (rows beyond
        ``len(boards)`` are padding up to ``bucket_size``)."""
        size = sticky_size(len(boards), self._sizes, self.shrink_ratio)
        self._sizes.add(size)
        obs, legal = _encode(boards, size)
        root = self.bundle.root(obs)
        self._key, key = jax.random.split(self._key)
        return self._search(self.bundle.params, key, root, jnp.asarray(~legal))

    def select_moves(self, boards):
        out = self.search(boards)
        counts = np.asarray(out.visit_counts)[: len(boards)]
        moves = []
        for board, n in zip(boards, counts, strict=True):
            if self._moves_played < self.sample_moves and n.max() > 0:
                keep = n > 0.01 * n.max()
                p = np.where(keep, n, 0.0)
                action = self._rng.choice(len(p), p=p / p.sum())
            else:
                action = int(np.argmax(n))
            moves.append(chess_actions.decode_move(board, action))
        self._moves_played += 1
        return moves
