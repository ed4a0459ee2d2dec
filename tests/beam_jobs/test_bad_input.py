"""The torture file, compressed inputs, and truncated archives."""

import bz2
import gzip
import lzma

import pytest
import zstandard

from beam_jobs import pgn_io, schema
from pipeline import inspect
from tests.beam_jobs.conftest import FIXTURE_PGN, TORTURE_PGN, run_job


def test_torture_file_skips_with_reasons_and_keeps_good_games(torture_dataset):
    out, stats = torture_dataset
    assert stats["games_read"] == 10
    assert stats["skipped"] == {
        "illegal_move": 1,
        "no_moves": 1,
        "no_result": 1,
        "null_move": 1,
        "parse_error": 1,
        "variant": 1,
    }
    assert stats["games_kept"] == 4
    for example in stats["skipped_examples"]:
        assert example["source"].endswith("torture.pgn") and example["offset"] >= 0
    rows = [
        inspect.trajectory_to_json(schema.deserialize(r))
        for r in inspect.iter_records(schema.shard_pattern(str(out), "*"))
    ]
    plies = sorted({r["meta"]["plies"] for r in rows})
    assert plies == [4, 11, 14, 33]
    morphy = [r for r in rows if r["meta"]["plies"] == 33]
    assert morphy[0]["meta"]["black"].endswith("Ñandú 🐴")
    assert morphy[0]["meta"]["event"] == 'Paris Opera "Duke" game'
    white = next(r for r in morphy if r["color"] == "white")
    assert white["actions"][11] == "e1c1" and white["actions"][-1] == "d1d8"
    promo = next(r for r in rows if r["meta"]["plies"] == 11 and r["color"] == "white")
    assert promo["actions"][4] == "h7g8n"


def _write_compressed(src, dst, kind):
    data = src.read_bytes()
    if kind == "gz":
        dst.write_bytes(gzip.compress(data))
    elif kind == "bz2":
        dst.write_bytes(bz2.compress(data))
    elif kind == "xz":
        dst.write_bytes(lzma.compress(data))
    else:  # zst, two frames to exercise multi-frame streams
        half = len(data) // 2
        c = zstandard.ZstdCompressor()
        dst.write_bytes(c.compress(data[:half]) + c.compress(data[half:]))
    return data


@pytest.mark.parametrize("kind", ["gz", "bz2", "xz", "zst"])
def test_compressed_inputs_give_the_same_games(tmp_path, kind):
    path = tmp_path / f"games.pgn.{kind}"
    data = _write_compressed(FIXTURE_PGN, path, kind)
    plain = list(pgn_io.index_file(str(FIXTURE_PGN), games_per_chunk=64))
    packed = list(pgn_io.index_file(str(path), games_per_chunk=64))
    assert [(c.start, c.end, c.num_games) for c in plain] == [
        (c.start, c.end, c.num_games) for c in packed
    ]
    games_plain = [g for c in plain for g in pgn_io.read_chunk_games(c)]
    games_packed = [g for c in packed for g in pgn_io.read_chunk_games(c)]
    assert games_plain == games_packed and len(games_plain) == 240
    assert b"".join(g for _, g in games_plain) == data
    assert len(plain) == 4  # 240 games in chunks of 64: the file splits into work items


@pytest.mark.parametrize("kind", ["xz", "zst", "gz"])
def test_truncated_archive_error_names_the_file(tmp_path, kind):
    path = tmp_path / f"broken.pgn.{kind}"
    _write_compressed(FIXTURE_PGN, path, kind)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(pgn_io.CorruptInputError, match="broken.pgn"):
        list(pgn_io.index_file(str(path)))


def test_job_on_truncated_archive_fails_naming_file_and_keeps_old_shards(tmp_path):
    path = tmp_path / "cut.pgn.xz"
    _write_compressed(FIXTURE_PGN, path, "xz")
    path.write_bytes(path.read_bytes()[:20_000])
    out = tmp_path / "out"
    stats = run_job([TORTURE_PGN], out, "--view", "single", "--validation", "none")
    before = {p: p.read_bytes() for p in out.glob("*/trajectories-*")}
    assert len(before) == 1
    with pytest.raises(Exception, match="cut.pgn.xz"):
        run_job([FIXTURE_PGN, path], out, "--view", "single", "--overwrite")
    after = {p: p.read_bytes() for p in out.glob("*/trajectories-*")}
    assert after == before
    records = list(inspect.iter_records(schema.shard_pattern(str(out), "train")))
    assert len(records) == stats["trajectories"]
