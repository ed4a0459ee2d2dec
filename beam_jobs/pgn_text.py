"""Lean PGN text handling: game boundaries, tag pairs and mainline SAN tokens.

Faster than ``chess.pgn.read_game`` because it builds no ``GameNode`` tree:
comments, variations, NAGs, move numbers and ``%`` escape lines are dropped
while tokenising, and moves are resolved later against the legal-move list the
replay computes anyway (see ``beam_jobs.game_replay``).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator

RESULTS = ("1-0", "0-1", "1/2-1/2")
_TAG_RE = re.compile(r'^\[\s*([A-Za-z0-9_]+)\s+"((?:[^"\\]|\\.)*)"\s*\]')
_TOKEN_RE = re.compile(r"\{[^}]*\}?|;[^\n]*|\$\d+|[()]|[^\s{}();]+")
_MOVE_NUMBER_RE = re.compile(r"^\d+\.+")
_ANNOTATION_CHARS = "!?"
_NULL_MOVES = ("--", "Z0", "0000", "@@@@", "null")


class PgnSyntaxError(ValueError):
    """Movetext that cannot be tokenised into a mainline (reason in ``reason``)."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def split_games(lines: Iterable[bytes], start_offset: int = 0) -> Iterator[tuple[int, bytes]]:
    """Yields ``(byte_offset, game_bytes)`` for each game in a stream of lines.

    A game starts at a tag line (``[``) that follows a blank or movetext line (or
    the start of the stream) outside a brace comment. Offsets count bytes of the
    (decompressed) stream from ``start_offset``. Text before the first tag line
    is yielded as a game too if it contains movetext (a game without tags).
    """
    offset = start_offset
    game_start = start_offset
    buf: list[bytes] = []
    prev_is_tag = False
    in_comment = False
    for line in lines:
        first = line[:1]
        if first == b"[" and not in_comment:
            if not prev_is_tag and buf:
                text = b"".join(buf)
                if text.strip():
                    yield game_start, text
                buf = []
                game_start = offset
            prev_is_tag = True
        elif first == b"%":
            pass  # escape line: keep tag/movetext state
        else:
            prev_is_tag = False
            if b"{" in line or b"}" in line:
                close = line.rfind(b"}")
                opening = line.rfind(b"{")
                if opening > close:
                    in_comment = True
                elif close >= 0:
                    in_comment = False
        buf.append(line)
        offset += len(line)
    if buf:
        text = b"".join(buf)
        if text.strip():
            yield game_start, text


def decode_text(data: bytes) -> str:
    """UTF-8 (with BOM stripped), falling back to Latin-1 for legacy files."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    return text.lstrip("\ufeff")


def parse_game_text(text: str) -> tuple[dict[str, str], str]:
    """Splits one game into (tags, movetext). Escape lines are dropped."""
    tags: dict[str, str] = {}
    movetext_lines = []
    in_headers = True
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("%"):
            continue
        if in_headers and line.startswith("["):
            match = _TAG_RE.match(line)
            if match:
                value = match.group(2).replace('\\"', '"').replace("\\\\", "\\")
                tags.setdefault(match.group(1), value)
            continue
        if line:
            in_headers = False
            movetext_lines.append(line)
    return tags, "\n".join(movetext_lines)


def mainline_sans(movetext: str) -> tuple[list[str], str | None]:
    """SAN tokens of the mainline and the movetext result token (or None).

    Raises PgnSyntaxError for unbalanced variations or null moves.
    """
    sans: list[str] = []
    depth = 0
    result = None
    for token in _TOKEN_RE.findall(movetext):
        head = token[0]
        if head == "{" or head == ";" or head == "$":
            continue
        if head == "(":
            depth += 1
            continue
        if head == ")":
            depth -= 1
            if depth < 0:
                raise PgnSyntaxError("parse_error", "unbalanced ')' in movetext")
            continue
        if depth:
            continue
        if token in RESULTS or token == "*":
            result = token
            continue
        if head.isdigit():
            if token == "1/2" or token == "½-½":
                result = "1/2-1/2"
                continue
            if token.isdigit():
                continue  # a move number without its dot
            token = _MOVE_NUMBER_RE.sub("", token, count=1)
            if not token:
                continue
        token = token.rstrip(_ANNOTATION_CHARS)
        if not token:
            continue
        if token in _NULL_MOVES:
            raise PgnSyntaxError("null_move", f"null move {token!r}")
        sans.append(token)
    if depth:
        raise PgnSyntaxError("parse_error", "unclosed '(' in movetext")
    return sans, result
