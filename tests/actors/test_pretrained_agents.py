"""Every agent on the committed cpu_trunk checkpoints plays legal chess against
Stockfish level 0, through ``evaluators.match`` and through ``actors.uci``."""

from __future__ import annotations

import pathlib
import sys

import chess
import chess.engine
import pytest

from actors.agents import make_agent
from configs.eval_suites import REPRODUCTION_AGENTS
from evaluators.match import play_game
from tests.actors.test_agents_and_uci import play_uci_game
from tests.conftest import REPO_ROOT

PATHS = ("vq_hybrid", "vq_pure", "muzero_two_player", "muzero_single_player")


def _spec(label: str, simulations: int = 8) -> str:
    return REPRODUCTION_AGENTS[label].replace("simulations=100", f"simulations={simulations}")


def test_every_committed_checkpoint_exists():
    for path in PATHS:
        run = pathlib.Path(REPO_ROOT) / "pretrained" / f"transition_{path}_cpu_trunk"
        assert (run / "config.json").exists() and (run / "MODEL_CARD.md").exists(), run
        assert any((run / "checkpoints").iterdir()), run


@pytest.mark.parametrize("label", sorted(REPRODUCTION_AGENTS))
def test_agent_plays_legal_moves_against_stockfish_0(label, stockfish_path):
    agent = make_agent(_spec(label))
    sf = make_agent("stockfish:0,movetime=0.01,threads=1,hash=16")
    try:
        rec = play_game(agent, sf, max_plies=16)
    finally:
        sf.close()
    assert rec.pgn.headers["Termination"] != "forfeit", rec.pgn.headers.get("ForfeitReason")
    board = rec.pgn.board()
    for move in rec.pgn.mainline_moves():
        assert board.is_legal(move)
        board.push(move)
    assert board.ply() >= 2 or board.is_game_over()


@pytest.mark.parametrize(
    "label", ["vq_hybrid_adversarial", "vq_pure_neutral", "muzero_single_player"]
)
def test_uci_games_with_committed_checkpoints(label, stockfish_path):
    ours = chess.engine.SimpleEngine.popen_uci(
        [sys.executable, "-m", "actors.uci", "--agent", _spec(label, 4)],
        cwd=REPO_ROOT,
        timeout=120,
    )
    sf = chess.engine.SimpleEngine.popen_uci(stockfish_path, timeout=60)  # a loaded machine
    sf.configure({"Skill Level": 0})
    try:
        for white, black in ((ours, sf), (sf, ours)):
            board = play_uci_game(white, black, max_plies=12)
            assert board.ply() > 0
    finally:
        ours.quit()
        sf.quit()
