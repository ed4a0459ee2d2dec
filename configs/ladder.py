"""The calibrated opponent ladder for ``python -m evaluators.ladder``.

    python -m evaluators.ladder calibrate --config configs/ladder.py[:NAME] --games N --out DIR

NAME:
  default  (no NAME) a uniform random mover; Stockfish 15.1 Skill Level 0 at 256 nodes
           playing a uniformly random move with probability 0.75, 0.5 and 0.25;
           Skill Level 0 at 1, 16,
           256, 4096 and 20,000 nodes a move, the anchor (``UCI_LimitStrength``
           at ``UCI_Elo`` 1350, the engine's lowest setting, 20,000 nodes) and
           Skill Levels 3 and 6 at 20,000 nodes; anchor: that rung = 1350 Elo.
  tiny     the test ladder: random and Skill Level 0 at 1 and 16 nodes, short
           games; anchored (arbitrarily) on ``random`` = 0 Elo, which every
           output states.

Fields:
  rungs: list of {name, spec}, weakest first (the order only decides which
    rungs play each other; ratings come from the games). ``name`` is what the
    PGN files and the ratings call the rung, ``spec`` an agent spec
    (``actors.agents.registry``; ``stockfish:0,elo=ELO`` is Stockfish at
    ``UCI_LimitStrength`` / ``UCI_Elo``).
  anchor: {rung, elo, note}: ``rung`` is rated exactly ``elo``; ``note`` says
    where the number comes from and is copied into every output.
  book: the opening book. ``path``: an EPD file (``evaluators.openings``);
    empty: built once into DIR/book.epd from ``pgn`` (first ``plies`` plies,
    ``count`` openings kept within +-``max_cp`` (None: all) at ``nodes`` Stockfish nodes,
    shuffled with ``seed``). Every game of the ladder and of ``rate`` starts
    from it (each opening once with each colour).
  calibration: ``games`` per pairing (``--games`` overrides), ``span`` (1:
    adjacent rungs only; 2: also rungs two apart, which ties the fit together
    across a weak step), ``batch`` (games of a pairing played in lock-step).
  rate: ``games`` per rated agent (``--games`` overrides), ``probe_games`` per
    bisection step, ``search_share`` (at most this share of an agent's games goes
    to the bisection), ``rounds`` (re-estimates while spending the rest),
    ``window`` (rungs whose expected score against the estimate lies inside are
    played), ``batch``.
  max_plies: game length cap (adjudicated a draw). max_restarts: a pairing
    whose agents crash more often is marked failed and the rest continue.
  bootstrap, seed: the 95% intervals of ``evaluators.ratings.fit_ratings``.

A note on the Skill-0 rungs: Stockfish picks a Skill Level L move from a
MultiPV-4 search when depth L + 1 is done, and the rest of the search does not
change it. Skill 0 picks at depth 1, which takes about 100-200 nodes, so the
256-, 4096- and 20,000-node Skill-0 rungs (and the UCI_Elo 1350 anchor, level
0.0097) are likely to calibrate within noise of each other: on three positions
here the four candidate moves and their frequencies looked alike at 256 and
20,000 nodes. They stay in the ladder as asked; the calibration will show
whether they are distinct steps. Budgets below depth 1 (1, 16 nodes) do change
the candidates.

Cost: at 20,000 nodes Stockfish takes ~45 ms a move on one loaded core, so a
200-game pairing of two 20,000-node rungs is roughly 200 x 120 plies x 45 ms
~ 18 min; the default ladder (8 adjacent + 7 two-apart pairings) is a few hours
on one core.
"""

from __future__ import annotations

import ml_collections

from configs.paths import chess_corpus

SF_LIMIT = "threads=1,hash=16"


def _rung(name: str, spec: str) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict(dict(name=name, spec=spec))


def _sf(level: int, nodes: int) -> ml_collections.ConfigDict:
    return _rung(f"sf{level}_n{nodes}", f"stockfish:{level},nodes={nodes},{SF_LIMIT}")


def get_config(arg: str = "") -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.name = arg or "default"
    c.book = ml_collections.ConfigDict(
        dict(
            path="",
            pgn=[chess_corpus("valid-000.pgn.xz")],
            plies=8,
            count=100,
            max_cp=60,
            nodes=100_000,
            seed=0,
        )
    )
    c.calibration = ml_collections.ConfigDict(dict(games=200, span=2, batch=50))
    c.rate = ml_collections.ConfigDict(
        dict(games=100, probe_games=4, search_share=0.5, rounds=2, window=[0.1, 0.9], batch=50)
    )
    c.max_plies = 400
    c.max_restarts = 2
    c.bootstrap = 200
    c.seed = 0
    if arg in ("", "default"):
        c.rungs = [
            _rung("random", "random"),
            # The gap between random and Skill 0 (~1,600 Elo, calibration of
            # 2026-12-22): Skill 0 at 256 nodes with a share of uniformly random moves.
            *(
                _rung(
                    f"sf0_n256_r{int(p * 100)}",
                    f"stockfish:0,nodes=256,random={p},seed=1,{SF_LIMIT}",
                )
                for p in (0.75, 0.5, 0.25)
            ),
            *(_sf(0, n) for n in (1, 16, 256, 4096, 20_000)),
            _rung("sf_elo1350", f"stockfish:0,elo=1350,nodes=20000,{SF_LIMIT}"),
            _sf(3, 20_000),
            _sf(6, 20_000),
        ]
        c.anchor = ml_collections.ConfigDict(
            dict(
                rung="sf_elo1350",
                elo=1350.0,
                note="Stockfish 15.1 UCI_LimitStrength at UCI_Elo 1350 (its lowest), "
                "nominal CCRL scale (Stockfish's fit at TC 60+0.6, goldfish 1.13 = 2000); "
                "played at 20,000 nodes a move",
            )
        )
    elif arg == "tiny":
        c.rungs = [
            _rung("random", "random"),
            _sf(0, 1),
            _sf(0, 16),
        ]
        c.anchor = ml_collections.ConfigDict(
            dict(
                rung="random",
                elo=0.0,
                note="test ladder: anchored on the named rung 'random' at a stated 0 Elo "
                "(an arbitrary offset, not a measured rating)",
            )
        )
        c.book.count = 8
        c.book.max_cp = None  # not balanced: no Stockfish evaluation of the openings
        c.book.pgn = ["fixtures/chess/games.pgn"]
        c.calibration.games = 4
        c.calibration.span = 1
        c.calibration.batch = 4
        c.rate.games = 6
        c.rate.probe_games = 2
        c.rate.batch = 4
        c.max_plies = 60
        c.bootstrap = 20
    else:
        raise ValueError(f"unknown ladder {arg!r}; known: default, tiny")
    return c
