"""Which games the job keeps, and why it skips the others.

Skip reasons (the keys of ``stats.json``'s ``skipped``): ``parse_error``,
``null_move``, ``illegal_move``, ``ambiguous_move``, ``variant`` (a Variant
tag other than standard, or a FEN/SetUp start position unless ``fen_starts``),
``bad_fen`` (a FEN start python-chess rejects), ``no_result``,
``no_moves``, ``too_short`` (fewer than ``min_plies``), ``missing_elo`` /
``low_elo`` (only with ``min_elo``), ``missing_date`` / ``out_of_date_range``
(only with a date range) and ``decode_error``.
"""

from __future__ import annotations

import dataclasses
import re

from beam_jobs import pgn_text

STANDARD_VARIANTS = ("", "standard", "chess", "normal", "classical")
_DATE_RE = re.compile(r"^(\d{4})(?:[./-](\d{2}|\?\?))?(?:[./-](\d{2}|\?\?))?")


@dataclasses.dataclass(frozen=True)
class GameFilter:
    """Keep rules. Dates are ``YYYY.MM.DD`` strings (inclusive), None = open."""

    min_elo: int | None = None
    min_date: str | None = None
    max_date: str | None = None
    min_plies: int = 2
    fen_starts: bool = False  # keep games from a FEN (SetUp 1): puzzles, book games


def parse_elo(value: str | None) -> int:
    """Integer Elo, or -1 when absent or not a number."""
    if value is None:
        return -1
    value = value.strip()
    return int(value) if value.isdigit() else -1


def date_key(value: str | None) -> tuple[int, int, int] | None:
    """(year, month, day) with unknown month/day as 0; None when no year."""
    if not value:
        return None
    match = _DATE_RE.match(value.strip())
    if not match:
        return None
    year, month, day = match.groups()
    month = int(month) if month and month.isdigit() else 0
    day = int(day) if day and day.isdigit() else 0
    return int(year), month, day


def header_skip_reason(tags: dict[str, str], movetext_result: str | None, rules: GameFilter):
    """Skip reason from the tags alone, or None to go on and replay the game."""
    if tags.get("Variant", "").strip().lower() not in STANDARD_VARIANTS:
        return "variant"
    if ("FEN" in tags or tags.get("SetUp", "0").strip() == "1") and not rules.fen_starts:
        return "variant"
    result = tags.get("Result", movetext_result or "*").strip()
    if result not in pgn_text.RESULTS:
        return "no_result"
    if rules.min_elo is not None:
        white, black = parse_elo(tags.get("WhiteElo")), parse_elo(tags.get("BlackElo"))
        if white < 0 or black < 0:
            return "missing_elo"
        if min(white, black) < rules.min_elo:
            return "low_elo"
    if rules.min_date is not None or rules.max_date is not None:
        key = date_key(tags.get("Date"))
        if key is None:
            return "missing_date"
        if rules.min_date is not None and key < date_key(rules.min_date):
            return "out_of_date_range"
        if rules.max_date is not None and key > date_key(rules.max_date):
            return "out_of_date_range"
    return None
