import io

import pytest

from beam_jobs import pgn_text


def test_mainline_skips_comments_variations_nags_and_numbers():
    movetext = "1. e4 {c [%clk 0:01]} e5 (1... c5 2. Nf3 (2. c3)) 2. Nf3 $1 Nc6?! ; x (y\n3.Bb5 1-0"
    sans, result = pgn_text.mainline_sans(movetext)
    assert sans == ["e4", "e5", "Nf3", "Nc6", "Bb5"]
    assert result == "1-0"


def test_black_move_numbers_and_glued_tokens():
    sans, result = pgn_text.mainline_sans("12...Nf6 13.O-O-O+ Qxd8# 1/2-1/2")
    assert sans == ["Nf6", "O-O-O+", "Qxd8#"]
    assert result == "1/2-1/2"


@pytest.mark.parametrize(
    "movetext, reason",
    [("1. e4 ) e5", "parse_error"), ("1. e4 (e5", "parse_error"), ("1. e4 --", "null_move")],
)
def test_syntax_errors(movetext, reason):
    with pytest.raises(pgn_text.PgnSyntaxError) as err:
        pgn_text.mainline_sans(movetext)
    assert err.value.reason == reason


def test_split_games_offsets_and_crlf():
    text = b'[Event "a"]\r\n[Result "1-0"]\r\n\r\n1. e4 1-0\r\n\r\n[Event "b"]\r\n\r\n1. d4 *\r\n'
    games = list(pgn_text.split_games(io.BytesIO(text)))
    assert [o for o, _ in games] == [0, text.index(b'[Event "b"]')]
    assert b"".join(g for _, g in games) == text
    tags, movetext = pgn_text.parse_game_text(games[0][1].decode())
    assert tags == {"Event": "a", "Result": "1-0"} and movetext == "1. e4 1-0"


def test_tag_line_inside_brace_comment_is_not_a_game_start():
    text = b'[Event "a"]\n\n1. e4 {see\n[this] line} e5 1-0\n[Event "b"]\n\n1. d4 *\n'
    assert len(list(pgn_text.split_games(io.BytesIO(text)))) == 2


def test_escaped_quotes_in_tags():
    tags, _ = pgn_text.parse_game_text('[Event "say \\"hi\\""]\n\n*')
    assert tags["Event"] == 'say "hi"'
