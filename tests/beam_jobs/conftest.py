"""Shared fixtures: the shipped fixture corpus, the torture file, and job runs on them."""

from __future__ import annotations

import json
import pathlib

import pytest

from configs.paths import chess_corpus

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
FIXTURE_PGN = REPO_ROOT / "fixtures" / "chess" / "games.pgn"
FIXTURE_XZ = REPO_ROOT / "fixtures" / "chess" / "games.pgn.xz"
TORTURE_PGN = REPO_ROOT / "tests" / "fixtures" / "pgn" / "torture.pgn"
SHARED_CHESS = pathlib.Path(chess_corpus())  # the corpus under the data root


def run_job(inputs, output_dir, *extra) -> dict:
    """Runs the Beam job in-process (DirectRunner) and returns its stats.json."""
    from beam_jobs import pgn_to_tfrecord

    argv = [a for p in inputs for a in ("--input", str(p))]
    argv += ["--output_dir", str(output_dir), *extra]
    pgn_to_tfrecord.run(argv)
    return json.loads((pathlib.Path(output_dir) / "stats.json").read_text())


@pytest.fixture(scope="session")
def single_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("single")
    stats = run_job([FIXTURE_PGN], out, "--view", "single", "--validation", "hash:0.2")
    return out, stats


@pytest.fixture(scope="session")
def two_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("two")
    stats = run_job(
        [FIXTURE_XZ], out, "--view", "two", "--validation", "none", "--legal_actions", "omit"
    )
    return out, stats


@pytest.fixture(scope="session")
def torture_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("torture")
    stats = run_job([TORTURE_PGN], out, "--view", "single", "--validation", "none")
    return out, stats
