"""Evaluation suites for ``python -m evaluators.suite --config configs/eval_suites.py:NAME``.

NAME:
  smoke               random against Stockfish levels 0 and 5, 2 games each (seconds).
  ladder:AGENT        AGENT against Stockfish levels {0, 5, 10, 15, 20}, 20 games each.
  paper_ladder:AGENT  the paper's protocol: 200 games per level (100 as White).
  budgets:AGENT       AGENT (an MCTS agent taking ``simulations=N``) at budgets
                      {1, 10, 100, 400, 800, 1200} against Stockfish level 0.

Stockfish's per-move limit is recorded in every pairing's opponent spec. The
paper gave Stockfish 10 15 s per move, 44 threads and a 32 GB hash; the CPU
configs here use 0.05 s, 1 thread and 16 MiB (``stockfish_limit``).
"""

from __future__ import annotations

import ml_collections

LEVELS = (0, 5, 10, 15, 20)
BUDGETS = (1, 10, 100, 400, 800, 1200)


def _pairing(agent, opponent, games, **group):
    return ml_collections.ConfigDict(
        dict(agent=agent, opponent=opponent, games=games, label="", group=group)
    )


def _stockfish(level: int, limit: str) -> str:
    return f"stockfish:{level},{limit}"


def get_config(arg: str = "smoke") -> ml_collections.ConfigDict:
    name, _, agent = arg.partition(":")
    c = ml_collections.ConfigDict()
    c.workers = 2
    c.max_plies = 512
    c.stockfish_limit = "movetime=0.05,threads=1,hash=16"
    if name == "smoke":
        c.pairings = [
            _pairing("random", _stockfish(lvl, c.stockfish_limit), 2, stockfish_level=lvl)
            for lvl in (0, 5)
        ]
    elif name in ("ladder", "paper_ladder"):
        if not agent:
            raise ValueError(f"suite {name!r} needs an agent: {name}:AGENT_SPEC")
        games = 200 if name == "paper_ladder" else 20
        c.pairings = [
            _pairing(agent, _stockfish(lvl, c.stockfish_limit), games, stockfish_level=lvl)
            for lvl in LEVELS
        ]
    elif name == "budgets":
        if not agent:
            raise ValueError("suite 'budgets' needs an agent: budgets:AGENT_SPEC")
        c.pairings = [
            _pairing(
                f"{agent},simulations={n}", _stockfish(0, c.stockfish_limit), 20, simulations=n
            )
            for n in BUDGETS
        ]
    else:
        raise ValueError(
            f"unknown suite {name!r}; expected smoke, ladder:AGENT, "
            "paper_ladder:AGENT or budgets:AGENT"
        )
    return c
