"""Tactics suite runner: the share of EPD ``bm`` positions an agent solves, per search budget.

    python -m evaluators.tactics --agent SPEC --suite FILE.epd \
        [--simulations 1 10 100 400] [--batch 64] [--limit N] --out DIR

A position is solved when the agent's move is one of its ``bm`` moves. Any EPD
file with ``bm`` works (WAC-style suites too); the theme of a position is its
``c0`` opcode (``evaluators.tactics_suite`` writes mate1 / mate2 / material),
or "all" without one. Searching agents (``mcts``, ``vq_hybrid``, ``vq_pure``,
``muzero``) are built once per ``--simulations`` budget (the budget replaces
any ``simulations=`` of the spec); other agents (imitation, random, stockfish)
are run once, reported with ``simulations: null``. Positions are asked in
batches of ``--batch`` through ``select_moves`` where the agent has it.

Writes ``DIR/tactics.json``:

    {"agent": SPEC, "suite": FILE, "positions": n, "themes": {theme: n},
     "results": [{"simulations": N or null, "solved": k, "rate": k / n,
                  "ci95": [lo, hi], "seconds": s,
                  "by_theme": {theme: {"solved", "total", "rate", "ci95"}},
                  "moves": [uci, ...]}]}

(intervals: Wilson 95%) and ``DIR/tactics.png``, the solved rate against the
budget per theme.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Sequence

import chess

from actors.agents import make_agent, parse_agent_spec
from evaluators.statistics import score_interval

SEARCH_AGENTS = ("mcts", "vq_hybrid", "vq_pure", "muzero")
DEFAULT_THEME = "all"


@dataclasses.dataclass(frozen=True)
class TacticsPosition:
    """One EPD position: the board, its best moves, id and theme."""

    board: chess.Board
    best_moves: tuple[chess.Move, ...]
    id: str
    theme: str


def parse_epd_line(line: str, where: str) -> TacticsPosition:
    """One EPD line with a ``bm`` opcode; ValueError naming ``where`` otherwise."""
    try:
        board, ops = chess.Board.from_epd(line)
    except ValueError as e:
        raise ValueError(f"{where}: not a valid EPD line ({e}): {line.strip()!r}") from None
    best = ops.get("bm")
    if not best:
        raise ValueError(f"{where}: no bm opcode: {line.strip()!r}")
    if not isinstance(best, list) or not all(isinstance(m, chess.Move) for m in best):
        raise ValueError(f"{where}: bm is not a list of moves: {line.strip()!r}")
    theme = ops.get("c0")
    return TacticsPosition(
        board=board,
        best_moves=tuple(best),
        id=str(ops.get("id", where)),
        theme=str(theme) if theme else DEFAULT_THEME,
    )


def load_suite(path: str) -> list[TacticsPosition]:
    """Every position of an EPD file (blank and ``#`` lines skipped)."""
    if not os.path.isfile(path):
        raise ValueError(f"suite {path!r}: no such file")
    out = []
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if line.strip() and not line.lstrip().startswith("#"):
                out.append(parse_epd_line(line, f"{path} line {number}"))
    if not out:
        raise ValueError(f"suite {path!r}: no positions")
    return out


def agent_specs(spec: str, simulations: Sequence[int]) -> list[tuple[int | None, str]]:
    """``(budget, spec)`` per budget for searching agents; ``[(None, spec)]`` otherwise."""
    parsed = parse_agent_spec(spec)
    if parsed.name not in SEARCH_AGENTS:
        return [(None, spec)]
    bad = [n for n in simulations if n < 1]
    if bad or not simulations:
        raise ValueError(f"--simulations must be >= 1, got {list(simulations)}")
    head = parsed.name + (f":{parsed.arg}" if parsed.arg else "")
    options = [f"{k}={v}" for k, v in parsed.options.items() if k != "simulations"]
    return [(n, ",".join([head, *options, f"simulations={n}"])) for n in simulations]


def choose_moves(agent, boards: Sequence[chess.Board], batch: int) -> list[chess.Move]:
    """The agent's move for each board, ``batch`` boards per call where it batches."""
    moves: list[chess.Move] = []
    for i in range(0, len(boards), batch):
        chunk = [b.copy() for b in boards[i : i + batch]]
        if hasattr(agent, "select_moves"):
            moves.extend(agent.select_moves(chunk))
        else:
            for b in chunk:
                agent.new_game()
                moves.append(agent.select_move(b))
    return moves


def _rate(solved: int, total: int) -> dict:
    lo, hi = score_interval(solved, 0, total - solved)
    return {"solved": solved, "total": total, "rate": solved / total, "ci95": [lo, hi]}


def score_moves(positions: Sequence[TacticsPosition], moves: Sequence[chess.Move]) -> dict:
    """Solved counts overall and per theme for one list of moves."""
    hits = [m in p.best_moves for p, m in zip(positions, moves, strict=True)]
    themes = sorted({p.theme for p in positions})
    by_theme = {
        t: _rate(
            sum(h for h, p in zip(hits, positions, strict=True) if p.theme == t),
            sum(p.theme == t for p in positions),
        )
        for t in themes
    }
    overall = _rate(sum(hits), len(hits))
    return {
        "solved": overall["solved"],
        "rate": overall["rate"],
        "ci95": overall["ci95"],
        "by_theme": by_theme,
    }


def run(agent_spec: str, suite: str, simulations: Sequence[int], batch: int, limit: int | None):
    positions = load_suite(suite)
    if limit is not None:
        positions = positions[:limit]
    boards = [p.board for p in positions]
    results = []
    for budget, spec in agent_specs(agent_spec, simulations):
        agent = make_agent(spec)
        try:
            t0 = time.perf_counter()
            moves = choose_moves(agent, boards, batch)
            seconds = time.perf_counter() - t0
        finally:
            agent.close()
        entry = {"simulations": budget, **score_moves(positions, moves), "seconds": seconds}
        entry["moves"] = [m.uci() for m in moves]
        results.append(entry)
        print(
            f"{spec}: solved {entry['solved']}/{len(positions)} ({entry['rate']:.3f}) "
            + " ".join(f"{t} {r['rate']:.3f}" for t, r in entry["by_theme"].items())
            + f" in {seconds:.0f}s",
            flush=True,
        )
    themes: dict[str, int] = {}
    for p in positions:
        themes[p.theme] = themes.get(p.theme, 0) + 1
    return {
        "agent": agent_spec,
        "suite": os.path.abspath(suite),
        "positions": len(positions),
        "themes": themes,
        "results": results,
    }


def plot(report: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    results = report["results"]
    xs = [r["simulations"] or 0 for r in results]
    for theme in sorted(report["themes"]):
        ys = [r["by_theme"][theme]["rate"] for r in results]
        lo = [
            max(0.0, y - r["by_theme"][theme]["ci95"][0]) for y, r in zip(ys, results, strict=True)
        ]
        hi = [
            max(0.0, r["by_theme"][theme]["ci95"][1] - y) for y, r in zip(ys, results, strict=True)
        ]
        ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=theme)
    if len(xs) > 1 and min(xs) > 0:
        ax.set_xscale("log")
    ax.set_xlabel("simulations" if any(xs) else "(no search)")
    ax.set_ylabel("solved rate")
    ax.set_ylim(0, 1)
    ax.set_title(f"{report['agent']}\n{os.path.basename(report['suite'])}", fontsize=8)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--agent", required=True, help="agent spec (see actors.agents)")
    p.add_argument("--suite", required=True, help="EPD file with bm opcodes")
    p.add_argument("--simulations", type=int, nargs="+", default=[1, 10, 100, 400])
    p.add_argument("--batch", type=int, default=64, help="positions per select_moves call")
    p.add_argument("--limit", type=int, default=None, help="first N positions only")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.batch < 1:
        p.error(f"--batch must be >= 1, got {args.batch}")
    if args.limit is not None and args.limit < 1:
        p.error(f"--limit must be >= 1, got {args.limit}")
    try:
        report = run(args.agent, args.suite, args.simulations, args.batch, args.limit)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    tmp = os.path.join(args.out, "tactics.json.tmp")
    with open(tmp, "w") as f:
        json.dump(report, f, indent=1)
    os.replace(tmp, os.path.join(args.out, "tactics.json"))
    plot(report, os.path.join(args.out, "tactics.png"))
    print(f"wrote {os.path.join(args.out, 'tactics.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
