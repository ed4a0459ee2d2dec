"""One game text in, serialized trajectories and a summary record out.

Never raises on bad games: every failure becomes a ``Skipped`` summary with
its reason and location (file, byte offset).
"""

from __future__ import annotations

import dataclasses

from beam_jobs import game_filter, game_replay, pgn_text, schema, splits


@dataclasses.dataclass(frozen=True)
class Kept:
    split: str
    plies: int
    positions: int  # steps over all trajectories of the game
    trajectories: int
    white_elo: int
    black_elo: int


@dataclasses.dataclass(frozen=True)
class Skipped:
    reason: str
    source: str
    offset: int
    detail: str


@dataclasses.dataclass(frozen=True)
class JobSettings:
    view: str = "single"
    rules: game_filter.GameFilter = game_filter.GameFilter()
    split_rule: splits.SplitRule = splits.SplitRule("hash", "0.05")
    store_legal: bool = True  # False: legal actions omitted, rebuilt from observations
    terminal_reward: str = "checkmate"  # game_replay.TERMINAL_REWARDS


def process_game(
    source: str, offset: int, data: bytes, settings: JobSettings
) -> tuple[list[tuple[str, bytes]], Kept | Skipped]:
    """Returns ``([(split, serialized_record), ...], summary)`` for one game."""

    def skip(reason: str, detail: str = ""):
        return [], Skipped(reason, source, offset, detail[:300])

    try:
        text = pgn_text.decode_text(data)
        tags, movetext = pgn_text.parse_game_text(text)
        sans, movetext_result = pgn_text.mainline_sans(movetext)
    except pgn_text.PgnSyntaxError as e:
        return skip(e.reason, str(e))
    except Exception as e:  # noqa: BLE001 - a bad game must never kill the job
        return skip("parse_error", repr(e))
    reason = game_filter.header_skip_reason(tags, movetext_result, settings.rules)
    if reason is not None:
        return skip(reason, f"Result={tags.get('Result')!r} Variant={tags.get('Variant')!r}")
    if not sans:
        return skip("no_moves")
    if len(sans) < settings.rules.min_plies:
        return skip("too_short", f"{len(sans)} plies")
    try:
        start_fen = None
        if settings.rules.fen_starts:
            start_fen = tags.get("FEN", "").strip() or None
        game = game_replay.replay_game(sans, store_legal=settings.store_legal, start_fen=start_fen)
    except game_replay.IllegalMoveError as e:
        return skip(e.reason, str(e))
    except Exception as e:  # noqa: BLE001
        return skip("parse_error", repr(e))
    result = tags.get("Result", movetext_result or "").strip()
    gid = game_replay.game_id(tags, game.uci)
    date = tags.get("Date", "")
    split = settings.split_rule.split_of(gid, date, source)
    white_elo = game_filter.parse_elo(tags.get("WhiteElo"))
    black_elo = game_filter.parse_elo(tags.get("BlackElo"))
    termination = tags.get("Termination", "").strip() or game_replay.derive_termination(
        game.final_board
    )
    meta = schema.GameMeta(
        source=source,
        offset=offset,
        white=tags.get("White", ""),
        black=tags.get("Black", ""),
        white_elo=white_elo,
        black_elo=black_elo,
        date=date,
        event=tags.get("Event", ""),
        result=result,
        termination=termination,
        plies=len(sans),
        split=split,
    )
    trajectories = game_replay.build_trajectories(
        game, gid, settings.view, meta, settings.terminal_reward
    )
    records = [(split, schema.serialize(t)) for t in trajectories]
    positions = sum(t.num_steps for t in trajectories)
    return records, Kept(split, len(sans), positions, len(trajectories), white_elo, black_elo)
