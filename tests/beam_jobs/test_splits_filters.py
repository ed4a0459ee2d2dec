import pytest

from beam_jobs import game_filter, splits


def test_hash_split_is_deterministic_and_near_fraction():
    rule = splits.SplitRule.parse("hash:0.1")
    ids = [f"{i:016x}" for i in range(5000)]
    first = [rule.split_of(g, "", "") for g in ids]
    assert first == [rule.split_of(g, "", "") for g in ids]
    assert 400 < first.count("validation") < 600


def test_date_and_glob_splits():
    rule = splits.SplitRule.parse("date:2020.01.01")
    assert rule.split_of("x", "2020.03.??", "") == "validation"
    assert rule.split_of("x", "2019.12.31", "") == "train"
    assert rule.split_of("x", "????.??.??", "") == "train"
    rule = splits.SplitRule.parse("glob:valid-*")
    assert rule.split_of("x", "", "/data/valid-000.pgn.xz") == "validation"
    assert rule.split_of("x", "", "/data/train-000.pgn.xz") == "train"
    with pytest.raises(ValueError):
        splits.SplitRule.parse("bogus")


@pytest.mark.parametrize(
    "tags, rules, reason",
    [
        (
            {"Result": "1-0", "WhiteElo": "2500", "BlackElo": "1900"},
            game_filter.GameFilter(min_elo=2000),
            "low_elo",
        ),
        (
            {"Result": "1-0", "WhiteElo": "2500"},
            game_filter.GameFilter(min_elo=2000),
            "missing_elo",
        ),
        (
            {"Result": "1-0", "WhiteElo": "2500", "BlackElo": "2100"},
            game_filter.GameFilter(min_elo=2000),
            None,
        ),
        (
            {"Result": "1-0", "Date": "2001.05.??"},
            game_filter.GameFilter(min_date="2001.06.01"),
            "out_of_date_range",
        ),
        (
            {"Result": "1-0", "Date": "2001.06.03"},
            game_filter.GameFilter(min_date="2001.06.01", max_date="2002"),
            None,
        ),
        ({"Result": "1-0"}, game_filter.GameFilter(max_date="2002.01.01"), "missing_date"),
        ({"Result": "*"}, game_filter.GameFilter(), "no_result"),
        ({"Result": "1-0", "Variant": "Atomic"}, game_filter.GameFilter(), "variant"),
        (
            {"Result": "1-0", "SetUp": "1", "FEN": "8/8/8/8/8/8/8/K6k w - - 0 1"},
            game_filter.GameFilter(),
            "variant",
        ),
    ],
)
def test_header_filters(tags, rules, reason):
    assert game_filter.header_skip_reason(tags, None, rules) == reason
