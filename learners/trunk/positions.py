"""Single positions from PGN files, shuffled, for trunk pre-training.

Games are read straight from PGN files (plain, .gz, .bz2, .xz, .zst) with the
Beam job's lean tokeniser and replay (``beam_jobs.pgn_text``,
``beam_jobs.game_replay``); no TFRecords are needed, so the whole corpus is
available at the learner's own pace. Files are read round-robin, one game from
each in turn (``game_sequence``), so a batch mixes the eras of date-sorted
files.

A position row (one ply of one game), host numpy:

    observation  uint8 [72]   side to move (``envs.chess.observation``)
    action       int32        the move played (AlphaZero index, mover's frame)
    value        float32      the game's result for the side to move (+1/0/-1)
    plies_left   int32        plies from this position to the game's end (>= 1)

``PositionStream`` yields batches of ``batch_size`` rows drawn from a
``shuffle_buffer``-row buffer with random replacement. ``skip_positions``
passes over that many rows of the game sequence without replaying them
(tokenising only), so a resumed run continues on positions it has not seen.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator, Sequence

import numpy as np

from beam_jobs import game_replay, pgn_io, pgn_text

log = logging.getLogger(__name__)

ROW_KEYS = ("observation", "action", "value", "plies_left")
_RESULT_VALUE = game_replay.RESULT_VALUE  # "1-0" -> +1 for White


@dataclasses.dataclass
class GameCounts:
    """Games seen by a sequence: ``read`` (all), ``bad`` (unreadable / no result)."""

    read: int = 0
    bad: int = 0


def file_games(path: str) -> Iterator[tuple[list[str], str]]:
    """``(SAN tokens, result)`` of each game of ``path`` with a decisive or drawn result.

    Games whose text does not tokenise, whose result is not 1-0 / 0-1 / 1/2-1/2
    or that have no moves are skipped (``game_sequence`` counts them).
    """
    with pgn_io.open_decompressed(path) as stream:
        for _, raw in pgn_text.split_games(pgn_io._lines(stream, path)):
            tags, movetext = pgn_text.parse_game_text(pgn_text.decode_text(raw))
            try:
                sans, token = pgn_text.mainline_sans(movetext)
            except pgn_text.PgnSyntaxError:
                yield [], ""
                continue
            result = tags.get("Result", token or "")
            yield sans, (result if result in _RESULT_VALUE and sans else "")


def round_robin(paths: Sequence[str]) -> Iterator[tuple[int, int, list[str], str]]:
    """One pass over ``paths``, one game from each file in turn:
    ``(file index, game ordinal in that file (1-based, every game counted),
    SAN tokens, result or "" for a game ``file_games`` rejects)``."""
    readers = [[i, file_games(p), 0] for i, p in enumerate(paths)]
    while readers:
        alive = []
        for entry in readers:
            game = next(entry[1], None)
            if game is None:
                continue
            alive.append(entry)
            entry[2] += 1
            yield entry[0], entry[2], game[0], game[1]
        readers = alive


def game_sequence(
    paths: Sequence[str], counts: GameCounts | None = None, repeat: bool = True
) -> Iterator[tuple[list[str], str]]:
    """Games of ``paths`` round-robin (one from each file in turn); good games only.

    With ``repeat`` the sequence starts over when every file is exhausted
    (a new epoch); otherwise it ends.
    """
    if not paths:
        raise ValueError("no PGN files given")
    counts = counts if counts is not None else GameCounts()
    while True:
        yielded = False
        for _, _, sans, result in round_robin(paths):
            counts.read += 1
            if not result:
                counts.bad += 1
                continue
            yielded = True
            yield sans, result
        if not repeat:
            return
        if not yielded:
            raise ValueError(f"no readable game with a result in {list(paths)}")


def encode_game(sans: list[str], result: str) -> dict[str, np.ndarray] | None:
    """Position rows (``ROW_KEYS``, leading dim = plies) of one game; None if illegal."""
    try:
        game = game_replay.replay_game(sans, store_legal=False)
    except game_replay.IllegalMoveError:
        return None
    plies = len(game.actions)
    z_white = _RESULT_VALUE[result]
    signs = np.where(np.arange(plies) % 2 == 0, 1.0, -1.0)
    return {
        "observation": game.observations,
        "action": np.asarray(game.actions, np.int32),
        "value": (z_white * signs).astype(np.float32),
        "plies_left": np.arange(plies, 0, -1, dtype=np.int32),
    }


class PositionStream:
    """Shuffled batches of position rows from PGN files (an endless iterator).

    Args:
      paths: PGN files, read round-robin, over and over.
      batch_size: rows per batch.
      shuffle_buffer: rows held; each batch takes ``batch_size`` random rows
        out and refills their slots with the next rows of the sequence.
      seed: seeds the draw.
      skip_positions: rows of the sequence passed over first (resume).
    """

    def __init__(
        self,
        paths: Sequence[str],
        batch_size: int,
        shuffle_buffer: int = 100_000,
        seed: int = 0,
        skip_positions: int = 0,
    ):
        if batch_size < 1 or shuffle_buffer < batch_size:
            raise ValueError(
                f"need 1 <= batch_size <= shuffle_buffer, got {batch_size} and {shuffle_buffer}"
            )
        self.batch_size = batch_size
        self.counts = GameCounts()
        self.illegal_games = 0
        self.positions_read = 0
        self._games = game_sequence(list(paths), self.counts)
        self._rng = np.random.default_rng(seed)
        self._pending: list[dict[str, np.ndarray]] = []
        self._pending_rows = 0
        self._skip(skip_positions)
        self._buffer = self._take(shuffle_buffer)

    def _skip(self, rows: int) -> None:
        skipped = 0
        while skipped < rows:
            sans, _ = next(self._games)
            skipped += len(sans)
        self.positions_read += skipped

    def _fill(self, rows: int) -> None:
        while self._pending_rows < rows:
            sans, result = next(self._games)
            encoded = encode_game(sans, result)
            if encoded is None:
                self.illegal_games += 1
                continue
            self._pending.append(encoded)
            self._pending_rows += len(encoded["action"])

    def _take(self, rows: int) -> dict[str, np.ndarray]:
        self._fill(rows)
        joined = {k: np.concatenate([g[k] for g in self._pending]) for k in ROW_KEYS}
        out = {k: v[:rows] for k, v in joined.items()}
        rest = {k: v[rows:] for k, v in joined.items()}
        self._pending = [rest] if len(rest["action"]) else []
        self._pending_rows = len(rest["action"])
        self.positions_read += rows
        return out

    def __iter__(self):
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        size = len(self._buffer["action"])
        slots = self._rng.choice(size, self.batch_size, replace=False)
        batch = {k: v[slots] for k, v in self._buffer.items()}
        fresh = self._take(self.batch_size)
        for k in ROW_KEYS:
            self._buffer[k][slots] = fresh[k]
        return batch


def fixed_positions(
    paths: Sequence[str], num_positions: int, game_stride: int = 1, seed: int = 0
) -> dict[str, np.ndarray]:
    """A fixed validation sample: ``num_positions`` rows drawn (seeded, without
    replacement) from every ``game_stride``-th good game of ``paths``, read once.

    Raises ValueError naming the files when they hold fewer rows than asked.
    """
    if num_positions < 1 or game_stride < 1:
        raise ValueError(
            f"need num_positions, game_stride >= 1, got {num_positions}, {game_stride}"
        )
    games = []
    for i, (sans, result) in enumerate(game_sequence(list(paths), repeat=False)):
        if i % game_stride:
            continue
        encoded = encode_game(sans, result)
        if encoded is not None:
            games.append(encoded)
    rows = {k: np.concatenate([g[k] for g in games]) if games else np.zeros(0) for k in ROW_KEYS}
    total = len(rows["action"])
    if total < num_positions:
        raise ValueError(
            f"{list(paths)} hold {total} positions (every {game_stride}th game), "
            f"fewer than the {num_positions} asked"
        )
    pick = np.sort(np.random.default_rng(seed).choice(total, num_positions, replace=False))
    return {k: v[pick] for k, v in rows.items()}


def batches_of(rows: dict[str, np.ndarray], batch_size: int) -> list[dict[str, np.ndarray]]:
    """Rows split into consecutive batches (the last one may be smaller)."""
    n = len(rows["action"])
    return [{k: v[i : i + batch_size] for k, v in rows.items()} for i in range(0, n, batch_size)]
