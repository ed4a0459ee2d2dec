"""Evaluation suites for ``python -m evaluators.suite --config configs/eval_suites.py:NAME``.

NAME:
  smoke               random against Stockfish levels 0 and 5, 2 games each (seconds).
  ladder:AGENT        AGENT against Stockfish levels {0, 5, 10, 15, 20}, 20 games each.
  paper_ladder:AGENT  the paper's protocol: 200 games per level (100 as White).
  budgets:AGENT       AGENT (an MCTS agent taking ``simulations=N``) at budgets
                      {1, 10, 100, 400, 800, 1200} against Stockfish level 0.
  reproduction[:N]    the paper's main comparison with the committed cpu_trunk
                      checkpoints (``pretrained/transition_*_cpu_trunk``): MuZeroChess two- and
                      single-player, VQHybrid and VQPure (adversarial, neutral), the
                      Q-value and imitation agents, each against Stockfish levels 0
                      and 5 at 100 simulations, and VQHybrid against MuZeroChess head
                      to head (stochastic first 30 moves); N games per pairing
                      (default 20).
  head_to_head[:N]    agent against agent with the committed checkpoints: VQHybrid and
                      VQPure (adversarial) against the Q-value, imitation and both
                      MuZeroChess agents, every MCTS side sampling its first 30
                      moves (the paper's stochastic policy); N games (default 20).

Stockfish's per-move limit is recorded in every pairing's opponent spec. The
paper gave Stockfish 10 15 s per move, 44 threads and a 32 GB hash; the CPU
configs here use 0.05 s, 1 thread and 16 MiB (``stockfish_limit``).
"""

from __future__ import annotations

import ml_collections

LEVELS = (0, 5, 10, 15, 20)
BUDGETS = (1, 10, 100, 400, 800, 1200)


def _pairing(agent, opponent, games, label="", **group):
    return ml_collections.ConfigDict(
        dict(agent=agent, opponent=opponent, games=games, label=label, group=group)
    )


def _stockfish(level: int, limit: str) -> str:
    return f"stockfish:{level},{limit}"


def get_config(arg: str = "smoke") -> ml_collections.ConfigDict:
    name, _, agent = arg.partition(":")
    c = ml_collections.ConfigDict()
    c.workers = 2
    c.max_plies = 512
    c.games_per_batch = 1  # games of a pairing searched together (batched searches)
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
    elif name == "reproduction":
        games = int(agent) if agent else 20
        # a node budget, not a time: the same opponent however loaded the machine is
        c.stockfish_limit = "nodes=20000,threads=1,hash=16"
        c.games_per_batch = min(games, 10)
        c.pairings = [
            _pairing(
                spec,
                _stockfish(lvl, c.stockfish_limit),
                games,
                f"{label} vs stockfish:{lvl}",
                agent_label=label,
                stockfish_level=lvl,
            )
            for label, spec in REPRODUCTION_AGENTS.items()
            for lvl in (0, 5)
        ]
        hybrid = REPRODUCTION_AGENTS["vq_hybrid_adversarial"]
        muzero = REPRODUCTION_AGENTS["muzero_two_player"]
        c.pairings.append(
            _pairing(
                f"{hybrid},sample_moves=30,seed=1",
                f"{muzero},sample_moves=30,seed=2",
                games,
                "vq_hybrid_adversarial vs muzero_two_player",
                agent_label="vq_hybrid_adversarial",
                opponent_agent="muzero_two_player",
            )
        )
    elif name == "head_to_head":
        games = int(agent) if agent else 20
        c.games_per_batch = min(games, 10)
        c.pairings = []
        for vq in ("vq_hybrid_adversarial", "vq_pure_adversarial"):
            for other in ("qvalue", "imitation", "muzero_two_player", "muzero_single_player"):
                c.pairings.append(
                    _pairing(
                        f"{REPRODUCTION_AGENTS[vq]},sample_moves=30,seed=1",
                        _stochastic(REPRODUCTION_AGENTS[other], seed=2),
                        games,
                        f"{vq} vs {other}",
                        agent_label=vq,
                        opponent_agent=other,
                    )
                )
    else:
        raise ValueError(
            f"unknown suite {name!r}; expected smoke, ladder:AGENT, "
            "paper_ladder:AGENT, budgets:AGENT, reproduction[:N] or head_to_head[:N]"
        )
    return c


def _stochastic(spec: str, seed: int) -> str:
    """MCTS agents sample their first 30 moves; the others are deterministic as given."""
    if "simulations=" in spec:
        return f"{spec},sample_moves=30,seed={seed}"
    return spec


def _checkpoint(path: str) -> str:
    return f"checkpoint=pretrained/transition_{path}_cpu_trunk"


# label -> agent spec of the paper's main comparison (100 simulations each).
REPRODUCTION_AGENTS = {
    "muzero_two_player": f"muzero,{_checkpoint('muzero_two_player')},simulations=100",
    "muzero_single_player": f"muzero,{_checkpoint('muzero_single_player')},simulations=100",
    "vq_hybrid_adversarial": (
        f"vq_hybrid,{_checkpoint('vq_hybrid')},simulations=100,chance_mode=adversarial"
    ),
    "vq_hybrid_neutral": f"vq_hybrid,{_checkpoint('vq_hybrid')},simulations=100,chance_mode=neutral",
    "vq_pure_adversarial": (
        f"vq_pure,{_checkpoint('vq_pure')},simulations=100,chance_mode=adversarial"
    ),
    "vq_pure_neutral": f"vq_pure,{_checkpoint('vq_pure')},simulations=100,chance_mode=neutral",
    "qvalue": f"qvalue,{_checkpoint('vq_hybrid')}",
    "imitation": f"imitation,{_checkpoint('vq_hybrid')}",
}
