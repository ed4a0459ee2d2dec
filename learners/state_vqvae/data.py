"""Transitions (s_t, a_t, s_{t+1}) for the state VQVAE, and batch iterators.

The learner consumes batch dicts (``BATCH_KEYS``)::

    {"obs": int32 [B, 72], "action": int32 [B], "next_obs": int32 [B, 72],
     "mask": float32 [B] (optional, 1 for real rows)}

``adapt_batch`` maps any other key naming (e.g. the Reverb-fed iterator of
``pipeline/replay``) onto these keys. For tests and early training this module
also builds in-memory transitions straight from PGN games with python-chess:
for every ply t that has an opponent reply, ``s_t`` is the mover's observation,
``a_t`` the mover's move and ``s_{t+1}`` the mover's observation after the
opponent's reply (the single-player view). Plies without a reply (the game's
last move) are dropped. ``reply`` holds the opponent's reply as an action index
in the opponent's frame (used by the report).
"""

from __future__ import annotations

import collections
import dataclasses
import glob
import hashlib
import io
import lzma
import os
from collections.abc import Callable, Iterable, Iterator, Mapping

import chess
import chess.pgn
import numpy as np

from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs

BATCH_KEYS = ("obs", "action", "next_obs")
# Observations are stored as uint8 (the halfmove clock is clipped to 255, far
# beyond the 100 the model distinguishes).
_STORE_DTYPE = np.uint8


@dataclasses.dataclass(frozen=True)
class Transitions:
    """N transitions held in memory.

    Attributes:
      obs: uint8 [N, 72] s_t.
      action: int32 [N] a_t.
      next_obs: uint8 [N, 72] s_{t+1}.
      reply: int32 [N] the opponent's reply, an action index in its own frame.
    """

    obs: np.ndarray
    action: np.ndarray
    next_obs: np.ndarray
    reply: np.ndarray

    def __len__(self) -> int:
        return int(self.action.shape[0])

    def take(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """A batch dict (int32) of the rows ``idx``."""
        return {
            "obs": self.obs[idx].astype(np.int32),
            "action": self.action[idx],
            "next_obs": self.next_obs[idx].astype(np.int32),
        }

    def slice(self, n: int) -> Transitions:
        return Transitions(self.obs[:n], self.action[:n], self.next_obs[:n], self.reply[:n])


def _open_text(path: str):
    if path.endswith(".xz"):
        return lzma.open(path, "rt", encoding="utf-8")
    return open(path, encoding="utf-8")


def game_transitions(moves: Iterable[chess.Move]) -> tuple[list, list, list, list]:
    """Transitions of one game given its mainline moves from the start position."""
    board = chess.Board()
    seen = collections.Counter()
    observations, acts = [], []
    key = board._transposition_key()
    seen[key] += 1
    observations.append(chess_obs.encode_observation(board, repetitions=0))
    for move in moves:
        acts.append(chess_actions.encode_move(board, move))
        board.push(move)
        key = board._transposition_key()
        observations.append(chess_obs.encode_observation(board, repetitions=seen[key]))
        seen[key] += 1
    obs, act, nxt, rep = [], [], [], []
    for t in range(len(acts) - 1):
        obs.append(observations[t])
        act.append(acts[t])
        nxt.append(observations[t + 2])
        rep.append(acts[t + 1])
    return obs, act, nxt, rep


def read_pgn_transitions(
    patterns: str | Iterable[str], max_games: int | None = None, skip_games: int = 0
) -> Transitions:
    """Parses PGN files (``.pgn`` or ``.pgn.xz``, glob patterns) into ``Transitions``.

    Games are read in file order; the first ``skip_games`` are skipped.
    """
    if isinstance(patterns, str):
        patterns = [patterns]
    paths = sorted(p for pat in patterns for p in glob.glob(pat))
    if not paths:
        raise FileNotFoundError(f"no PGN files match {patterns}")
    obs, act, nxt, rep = [], [], [], []
    games = 0
    for path in paths:
        with _open_text(path) as f:
            while max_games is None or games < skip_games + max_games:
                game = chess.pgn.read_game(f)
                if game is None:
                    break
                games += 1
                if games <= skip_games:
                    continue
                o, a, n, r = game_transitions(game.mainline_moves())
                obs += o
                act += a
                nxt += n
                rep += r
        if max_games is not None and games >= skip_games + max_games:
            break
    return Transitions(
        obs=np.clip(np.asarray(obs, np.int32), 0, 255).astype(_STORE_DTYPE).reshape(-1, 72),
        action=np.asarray(act, np.int32),
        next_obs=np.clip(np.asarray(nxt, np.int32), 0, 255).astype(_STORE_DTYPE).reshape(-1, 72),
        reply=np.asarray(rep, np.int32),
    )


def pgn_string_transitions(text: str) -> Transitions:
    """Transitions of all games in a PGN string (tests)."""
    f = io.StringIO(text)
    obs, act, nxt, rep = [], [], [], []
    while (game := chess.pgn.read_game(f)) is not None:
        o, a, n, r = game_transitions(game.mainline_moves())
        obs += o
        act += a
        nxt += n
        rep += r
    return Transitions(
        np.asarray(obs, _STORE_DTYPE).reshape(-1, 72),
        np.asarray(act, np.int32),
        np.asarray(nxt, _STORE_DTYPE).reshape(-1, 72),
        np.asarray(rep, np.int32),
    )


def cached_pgn_transitions(
    patterns: str | Iterable[str],
    max_games: int | None,
    cache_path: str | None,
    skip_games: int = 0,
) -> Transitions:
    """``read_pgn_transitions`` with an ``.npz`` cache (written on first use)."""
    if cache_path and os.path.exists(cache_path):
        with np.load(cache_path) as z:
            return Transitions(z["obs"], z["action"], z["next_obs"], z["reply"])
    t = read_pgn_transitions(patterns, max_games, skip_games)
    if cache_path:
        os.makedirs(os.path.dirname(cache_path) or ".", exist_ok=True)
        tmp = cache_path + ".tmp.npz"
        np.savez(tmp, **dataclasses.asdict(t))
        os.replace(tmp, cache_path)
    return t


def random_batches(
    data: Transitions, batch_size: int, seed: int, start_step: int = 0
) -> Iterator[dict[str, np.ndarray]]:
    """Infinite uniform-with-replacement batches; batch i depends only on (seed, i).

    Starting at ``start_step`` yields exactly the batches a run from 0 would have
    yielded from that step on, which makes restarts reproducible.
    """
    step = start_step
    while True:
        rng = np.random.default_rng([seed, step])
        yield data.take(rng.integers(0, len(data), batch_size))
        step += 1


def sequential_batches(data: Transitions, batch_size: int) -> Iterator[dict[str, np.ndarray]]:
    """One pass in order; the last batch is padded and carries a ``mask``."""
    n = len(data)
    for start in range(0, n, batch_size):
        idx = np.arange(start, start + batch_size)
        mask = (idx < n).astype(np.float32)
        batch = data.take(np.minimum(idx, n - 1))
        batch["mask"] = mask
        yield batch


def adapt_batch(
    batch: Mapping[str, np.ndarray], key_map: Mapping[str, str] | None = None
) -> dict[str, np.ndarray]:
    """Renames a batch of another producer to ``BATCH_KEYS`` (+ ``mask``) as int32.

    ``key_map`` maps our key -> theirs, e.g. ``{"obs": "observation",
    "action": "action", "next_obs": "next_observation"}``.
    """
    key_map = dict(key_map or {})
    out = {k: np.asarray(batch[key_map.get(k, k)], np.int32) for k in BATCH_KEYS}
    mask_key = key_map.get("mask", "mask")
    if mask_key in batch:
        out["mask"] = np.asarray(batch[mask_key], np.float32)
    return out


def adapt_iterator(
    iterator: Iterable[Mapping[str, np.ndarray]],
    key_map: Mapping[str, str] | None = None,
    fn: Callable[[Mapping[str, np.ndarray]], dict[str, np.ndarray]] | None = None,
) -> Iterator[dict[str, np.ndarray]]:
    """Wraps any iterator of batches with ``adapt_batch`` (or a custom ``fn``)."""
    for batch in iterator:
        yield fn(batch) if fn is not None else adapt_batch(batch, key_map)


def records_transitions(pattern: str, max_trajectories: int | None = None) -> Transitions:
    """Transitions from trajectory TFRecords (``beam_jobs.schema``, single view).

    Step t of a single-view trajectory gives (observations[t], actions[t],
    observations[t + 1]); the last step is dropped (no reply is recorded).
    ``reply`` is unknown here and set to -1 (the report recovers it by matching).
    """
    import tensorflow as tf

    from beam_jobs import schema

    files = sorted(glob.glob(pattern))
    if not files:
        raise FileNotFoundError(f"no TFRecord files match {pattern}")
    obs, act, nxt = [], [], []
    n = 0
    for record in tf.data.TFRecordDataset(files, compression_type=schema.COMPRESSION):
        traj = schema.deserialize(record.numpy())
        if traj.view != "single" or traj.num_steps < 2:
            continue
        obs.append(traj.observations[:-1])
        act.append(traj.actions[:-1].astype(np.int32))
        nxt.append(traj.observations[1:])
        n += 1
        if max_trajectories is not None and n >= max_trajectories:
            break
    if not obs:
        raise ValueError(f"no single-view trajectories in {pattern}")
    action = np.concatenate(act)
    return Transitions(
        obs=np.concatenate(obs).astype(_STORE_DTYPE),
        action=action,
        next_obs=np.concatenate(nxt).astype(_STORE_DTYPE),
        reply=np.full_like(action, -1),
    )


def cache_path(cache_dir: str, pattern: str, max_games: int) -> str | None:
    """``.npz`` cache file of the transitions of ``max_games`` games of ``pattern``."""
    if not cache_dir:
        return None
    tag = hashlib.sha1(f"{pattern}|{max_games}".encode()).hexdigest()[:10]
    return os.path.join(cache_dir, f"transitions_{tag}.npz")


def load_pgn_data(config):
    """(train Transitions, valid Transitions) for ``data.source == "pgn"``."""
    d = config.data
    train = cached_pgn_transitions(
        d.train_pgn,
        d.train_max_games or None,
        cache_path(d.cache_dir, d.train_pgn, d.train_max_games),
    )
    valid = cached_pgn_transitions(
        d.valid_pgn,
        d.valid_max_games or None,
        cache_path(d.cache_dir, d.valid_pgn, d.valid_max_games),
    )
    if d.valid_max_samples:
        valid = valid.slice(d.valid_max_samples)
    return train, valid
