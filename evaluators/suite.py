"""Evaluation suites: many pairings, games in parallel, resumable, with plots.

    python -m evaluators.suite --config configs/eval_suites.py:smoke --out runs/suite

A suite is a list of pairings (agent spec against opponent spec), each with a
number of games split evenly between colours. Games run in worker processes
(each keeps its agents alive between games). Every finished game is appended at
once to ``DIR/games.jsonl`` (pairing, index, colours, result, termination, PGN),
so an interrupted suite continues where it stopped and never replays a finished
game. At the end it writes:

  DIR/results.json         per pairing: W/D/L of the agent with 95% intervals,
                           Elo difference with its interval, by colour
  DIR/pgn/<pairing>.pgn    all games of a pairing
  DIR/plots/*.png          win/draw rate per Stockfish level, against the
                           simulation budget, and agent against agent
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import multiprocessing
import os
import queue
import re
import sys
from collections.abc import Sequence

import chess
from tqdm import tqdm

from actors.agents import make_agent
from configs.loading import load_config
from evaluators import statistics
from evaluators.match import play_game

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Pairing:
    """``agent`` against ``opponent`` for ``games`` games (half with each colour).

    Attributes:
      agent: agent spec (results are reported from its side).
      opponent: opponent spec.
      games: number of games; colours alternate, agent White in even games.
      label: display name; defaults to "agent vs opponent".
      group: free-form tags for plots, e.g. {"stockfish_level": 5, "simulations": 100}.
    """

    agent: str
    opponent: str
    games: int
    label: str = ""
    group: tuple = ()

    @property
    def name(self) -> str:
        return self.label or f"{self.agent} vs {self.opponent}"

    @property
    def slug(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name).strip("_")

    def tags(self) -> dict:
        return dict(self.group)


@dataclasses.dataclass(frozen=True)
class GameTask:
    pairing: Pairing
    index: int

    @property
    def agent_is_white(self) -> bool:
        return self.index % 2 == 0


@dataclasses.dataclass(frozen=True)
class BatchTask:
    """Games ``indices`` of one pairing, played together (``actors.batched_acting``)."""

    pairing: Pairing
    indices: tuple[int, ...]


def batch_tasks(tasks: Sequence[GameTask], games_per_batch: int) -> list[BatchTask]:
    """Groups the unfinished games of each pairing into batches of ``games_per_batch``."""
    if games_per_batch < 1:
        raise ValueError(f"games_per_batch must be >= 1, got {games_per_batch}")
    by_pairing: dict[str, list[GameTask]] = {}
    for t in tasks:
        by_pairing.setdefault(t.pairing.name, []).append(t)
    out = []
    for group in by_pairing.values():
        for i in range(0, len(group), games_per_batch):
            chunk = group[i : i + games_per_batch]
            out.append(BatchTask(chunk[0].pairing, tuple(t.index for t in chunk)))
    return out


def pairings_from_config(config) -> list[Pairing]:
    """Pairings of an ml_collections suite config (``configs/eval_suites.py``)."""
    out = []
    for p in config.pairings:
        group = tuple(sorted(dict(p.group).items()))
        out.append(Pairing(p.agent, p.opponent, int(p.games), p.label, group))
    names = [p.name for p in out]
    if len(set(names)) != len(names):
        raise ValueError(f"suite pairings must have distinct names, got {names}")
    return out


# Worker-process state: agents are built once per worker and reused.
_AGENTS: dict = {}


def _agent(spec: str):
    if spec not in _AGENTS:
        _AGENTS[spec] = make_agent(spec)
    return _AGENTS[spec]


def _play(task: GameTask, max_plies: int) -> dict:
    p = task.pairing
    agent, opponent = _agent(p.agent), _agent(p.opponent)
    if p.agent == p.opponent:  # self-play needs two independent instances
        opponent = make_agent(p.opponent)
    white, black = (agent, opponent) if task.agent_is_white else (opponent, agent)
    rec = play_game(
        white, black, max_plies=max_plies, event=p.name, round_label=str(task.index + 1)
    )
    rec.pgn.headers["White"] = p.agent if task.agent_is_white else p.opponent
    rec.pgn.headers["Black"] = p.opponent if task.agent_is_white else p.agent
    if p.agent == p.opponent:
        opponent.close()
    score = rec.outcome.score_for(chess.WHITE if task.agent_is_white else chess.BLACK)
    return {
        "pairing": p.name,
        "index": task.index,
        "agent_color": "white" if task.agent_is_white else "black",
        "agent_score": score,
        "result": rec.outcome.result,
        "termination": rec.outcome.termination.value,
        "plies": int(rec.pgn.headers["PlyCount"]),
        "pgn": str(rec.pgn),
    }


def _play_batch(task: BatchTask, max_plies: int) -> list[dict]:
    """Plays the games of ``task`` in lock-step: one batched agent call per round."""
    import chess.pgn

    from actors.batched_acting import play_games

    p = task.pairing
    agent, opponent = _agent(p.agent), _agent(p.opponent)
    if p.agent == p.opponent:
        opponent = make_agent(p.opponent)
    colors = [GameTask(p, i).agent_is_white for i in task.indices]
    games = play_games(agent, opponent, len(colors), colors, max_plies=max_plies)
    if p.agent == p.opponent:
        opponent.close()
    records = []
    for index, white, g in zip(task.indices, colors, games, strict=True):
        outcome = g.outcome
        pgn = chess.pgn.Game.from_board(g.game.board)
        pgn.headers.update(
            Event=p.name,
            Site=os.uname().nodename,
            Round=str(index + 1),
            White=p.agent if white else p.opponent,
            Black=p.opponent if white else p.agent,
            Result=outcome.result,
            Termination=outcome.termination.value,
            PlyCount=str(g.game.plies),
        )
        records.append(
            {
                "pairing": p.name,
                "index": index,
                "agent_color": "white" if white else "black",
                "agent_score": outcome.score_for(chess.WHITE if white else chess.BLACK),
                "result": outcome.result,
                "termination": outcome.termination.value,
                "plies": g.game.plies,
                "pgn": str(pgn),
            }
        )
    return records


def _run_task(task, max_plies: int) -> list[dict]:
    if isinstance(task, BatchTask):
        return _play_batch(task, max_plies)
    return [_play(task, max_plies)]


def _close_agents() -> None:
    for agent in _AGENTS.values():
        agent.close()
    _AGENTS.clear()


def load_finished(path: str) -> dict[tuple[str, int], dict]:
    """Finished games of an earlier (interrupted) run.

    A torn last line (an interrupted write) is cut off the file, so that new
    records start on a line of their own; complete records are never touched.
    """
    done: dict[tuple[str, int], dict] = {}
    if not os.path.exists(path):
        return done
    with open(path, "rb+") as f:
        data = f.read()
        if data and not data.endswith(b"\n"):
            keep = data.rfind(b"\n") + 1
            log.warning("%s: cutting a torn last record of %d bytes", path, len(data) - keep)
            f.truncate(keep)
    with open(path, encoding="utf-8") as f:
        for line_no, line in enumerate(f, 1):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                log.warning("%s:%d: ignoring a torn record", path, line_no)
                continue
            done[(rec["pairing"], rec["index"])] = rec
    return done


def summarize_pairing(records: Sequence[dict]) -> dict:
    def counts(rs):
        w = sum(r["agent_score"] > 0 for r in rs)
        d = sum(r["agent_score"] == 0 for r in rs)
        return w, d, len(rs) - w - d

    return {
        "total": statistics.summarize(*counts(records)),
        "as_white": statistics.summarize(
            *counts([r for r in records if r["agent_color"] == "white"])
        ),
        "as_black": statistics.summarize(
            *counts([r for r in records if r["agent_color"] == "black"])
        ),
    }


def run_suite(
    pairings: Sequence[Pairing],
    out_dir: str,
    workers: int = 2,
    max_plies: int = 512,
    progress: bool = True,
    games_per_batch: int = 1,
) -> dict:
    """Plays every unfinished game, then writes results, PGNs and plots.

    With ``games_per_batch > 1`` each worker plays that many games of a pairing
    at once (batched network calls / searches over all of them).
    """
    os.makedirs(out_dir, exist_ok=True)
    games_path = os.path.join(out_dir, "games.jsonl")
    done = load_finished(games_path)
    tasks = [GameTask(p, i) for p in pairings for i in range(p.games) if (p.name, i) not in done]
    log.info("%d games finished earlier, %d to play", len(done), len(tasks))
    units = tasks if games_per_batch == 1 else batch_tasks(tasks, games_per_batch)
    with (
        open(games_path, "a", encoding="utf-8") as sink,
        tqdm(
            total=len(tasks), unit="game", desc="suite", disable=not progress, file=sys.stderr
        ) as bar,
    ):
        if workers <= 1:
            try:
                for unit in units:
                    for rec in _run_task(unit, max_plies):
                        _record(sink, done, rec)
                        bar.update()
            finally:
                _close_agents()
        else:
            for recs in _play_in_workers(units, workers, max_plies):
                for rec in recs:
                    _record(sink, done, rec)
                    bar.update()
    return write_reports(pairings, done, out_dir)


def _worker_loop(task_queue, result_queue, max_plies: int) -> None:
    """Plays tasks until the sentinel None, then closes its agents (engines) cleanly."""
    try:
        while (task := task_queue.get()) is not None:
            try:
                result_queue.put(_run_task(task, max_plies))
            except Exception as e:  # noqa: BLE001 - reported to the parent, which stops
                where = getattr(task, "index", getattr(task, "indices", None))
                result_queue.put(
                    {"error": f"{task.pairing.name} #{where}: {type(e).__name__}: {e}"}
                )
    finally:
        _close_agents()


def _play_in_workers(tasks: Sequence, workers: int, max_plies: int):
    """Yields lists of game records as worker processes finish tasks.

    Each worker keeps its agents (and their engine processes) for all its games
    and closes them before exiting, so no engine outlives the suite.
    """
    ctx = multiprocessing.get_context("spawn")
    task_queue, result_queue = ctx.Queue(), ctx.Queue()
    for task in tasks:
        task_queue.put(task)
    procs = [
        ctx.Process(target=_worker_loop, args=(task_queue, result_queue, max_plies), daemon=True)
        for _ in range(min(workers, max(len(tasks), 1)))
    ]
    for proc in procs:
        task_queue.put(None)
        proc.start()
    try:
        for _ in range(len(tasks)):
            while True:
                try:
                    rec = result_queue.get(timeout=1.0)
                    break
                except queue.Empty:
                    if not any(p.is_alive() for p in procs):
                        raise RuntimeError(
                            "all suite workers died; finished games are kept, rerun to continue"
                        ) from None
            if "error" in rec:
                raise RuntimeError(f"game failed: {rec['error']}")
            yield rec
    finally:
        for proc in procs:
            proc.join(timeout=30)
            if proc.is_alive():
                proc.terminate()


def _record(sink, done: dict, rec: dict) -> None:
    sink.write(json.dumps(rec) + "\n")
    sink.flush()
    done[(rec["pairing"], rec["index"])] = rec


def write_reports(pairings: Sequence[Pairing], done: dict, out_dir: str) -> dict:
    pgn_dir = os.path.join(out_dir, "pgn")
    os.makedirs(pgn_dir, exist_ok=True)
    results = {"pairings": []}
    for p in pairings:
        recs = sorted(
            (r for (name, _), r in done.items() if name == p.name), key=lambda r: r["index"]
        )
        with open(os.path.join(pgn_dir, f"{p.slug}.pgn"), "w", encoding="utf-8") as f:
            for r in recs:
                f.write(r["pgn"] + "\n\n")
        entry = {
            "name": p.name,
            "agent": p.agent,
            "opponent": p.opponent,
            "games_planned": p.games,
            "tags": p.tags(),
            **summarize_pairing(recs),
        }
        results["pairings"].append(entry)
    results["plots"] = _plots(results["pairings"], os.path.join(out_dir, "plots"))
    with open(os.path.join(out_dir, "results.json"), "w", encoding="utf-8") as f:
        json.dump(results, f, indent=2)
    return results


def _plots(entries: list[dict], plot_dir: str) -> list[str]:
    """Paper-style figures for the tags present; returns the written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(plot_dir, exist_ok=True)
    written = []
    for tag, xlabel, fname in (
        ("stockfish_level", "Stockfish skill level", "vs_stockfish_level.png"),
        ("simulations", "simulations per move", "vs_simulations.png"),
    ):
        rows = [e for e in entries if tag in e["tags"] and e["total"]["games"]]
        if not rows:
            continue
        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)

        def who(e):
            return e["tags"].get("agent_label", e["agent"])

        for agent in sorted({who(e) for e in rows}):
            pts = sorted((e["tags"][tag], e["total"]) for e in rows if who(e) == agent)
            xs = [x for x, _ in pts]
            axes[0].plot(xs, [t["wins"] / t["games"] for _, t in pts], "o-", label=agent)
            axes[1].plot(xs, [t["draws"] / t["games"] for _, t in pts], "o-", label=agent)
        for ax, what in zip(axes, ("win rate", "draw rate"), strict=True):
            ax.set_xlabel(xlabel)
            ax.set_ylabel(what)
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        path = os.path.join(plot_dir, fname)
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    rows = [e for e in entries if e["total"]["games"]]
    if rows:
        fig, ax = plt.subplots(figsize=(8, 0.5 + 0.4 * len(rows)))
        names = [e["name"] for e in rows]
        scores = [e["total"]["score"] for e in rows]
        lo = [max(0.0, e["total"]["score"] - e["total"]["score_ci95"][0]) for e in rows]
        hi = [max(0.0, e["total"]["score_ci95"][1] - e["total"]["score"]) for e in rows]
        ax.barh(names, scores, xerr=[lo, hi], color="tab:blue", alpha=0.7)
        ax.axvline(0.5, color="grey", lw=0.8)
        ax.set_xlim(0, 1)
        ax.set_xlabel("score of the agent (95% interval)")
        fig.tight_layout()
        path = os.path.join(plot_dir, "scores.png")
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run an evaluation suite.")
    parser.add_argument(
        "--config",
        required=True,
        help="FILE.py[:ARG], a module with get_config(arg) returning a suite",
    )
    parser.add_argument("--out", required=True)
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument(
        "--games_per_batch",
        type=int,
        default=None,
        help="games of a pairing each worker plays at once (batched searches)",
    )
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        config = load_config(args.config)
        pairings = pairings_from_config(config)
    except (OSError, ValueError, KeyError, AttributeError) as e:
        print(f"error: bad suite config {args.config}: {e}", file=sys.stderr)
        return 2
    workers = args.workers if args.workers is not None else config.workers
    results = run_suite(
        pairings,
        args.out,
        workers=workers,
        max_plies=config.max_plies,
        progress=not args.quiet,
        games_per_batch=args.games_per_batch or config.games_per_batch,
    )
    for e in results["pairings"]:
        t = e["total"]
        if t["games"]:
            print(
                f"{e['name']}: +{t['wins']} ={t['draws']} -{t['losses']} score "
                f"{t['score']:.3f} [{t['score_ci95'][0]:.3f}, {t['score_ci95'][1]:.3f}]"
            )
    print(f"results: {os.path.abspath(os.path.join(args.out, 'results.json'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
