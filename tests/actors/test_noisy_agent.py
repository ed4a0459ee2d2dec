"""NoisyAgent: a random legal move with probability p, else the inner agent's."""

from __future__ import annotations

import chess
import pytest

from actors.agents import make_agent
from actors.agents.base import BaseAgent
from actors.agents.noisy_agent import NoisyAgent


class FirstMove(BaseAgent):
    """Plays the first legal move and counts how often it was asked."""

    def __init__(self):
        self.calls = 0
        self.games = 0
        self.closed = False
        self.name = "first"

    def select_move(self, board, limit=None, stop=None):
        self.calls += 1
        return next(iter(board.legal_moves))

    def new_game(self):
        self.games += 1

    def close(self):
        self.closed = True


@pytest.mark.parametrize("p, low, high", [(0.0, 400, 400), (1.0, 0, 0), (0.5, 160, 240)])
def test_the_inner_agent_is_asked_on_a_share_1_minus_p_of_moves(p, low, high):
    inner = FirstMove()
    agent = NoisyAgent(inner, p, seed=3)
    board = chess.Board()
    for _ in range(400):
        move = agent.select_move(board)
        assert board.is_legal(move)
    assert low <= inner.calls <= high
    agent.new_game()
    agent.close()
    assert inner.games == 1 and inner.closed


def test_same_seed_same_moves_and_bad_probability():
    boards = [chess.Board()] * 50
    a = [NoisyAgent(FirstMove(), 0.5, seed=9).select_move(b) for b in boards]
    b = [NoisyAgent(FirstMove(), 0.5, seed=9).select_move(b) for b in boards]
    assert a == b
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        NoisyAgent(FirstMove(), 1.5)


def test_stockfish_spec_with_random_builds_a_noisy_agent(stockfish_path):
    agent = make_agent("stockfish:0,nodes=1,random=0.5,seed=1")
    try:
        assert isinstance(agent, NoisyAgent) and agent.p == 0.5
        assert chess.Board().is_legal(agent.select_move(chess.Board()))
    finally:
        agent.close()
    with pytest.raises(ValueError, match="random=1.5 is not in"):
        make_agent("stockfish:0,nodes=1,random=1.5")
