"""The calibrated opponent ladder: calibrate its rungs, then place agents on it.

    python -m evaluators.ladder calibrate --config configs/ladder.py[:NAME] --games N \
        --out DIR [--book FILE.epd] [--set FIELD=VALUE ...]
    python -m evaluators.ladder rate --agent SPEC [--agent SPEC ...] [--name NAME ...] \
        --games N --ladder DIR --out DIR2 [--set FIELD=VALUE ...]

**calibrate** plays a round robin between rungs next to each other in the
config's order (``calibration.span`` 2: also rungs two apart), ``N`` games a
pairing from the opening book (game ``i`` from opening ``i // 2``, the weaker
rung White in even games), all games of a pairing in one process in lock-step
batches (``actors.batched_acting.play_games``, as ``evaluators.book_games``).
It writes:

  DIR/book.epd               the book every ladder and rating game starts from
  DIR/config.json            the ladder config as run (``rate`` reads it)
  DIR/games/<A>__<B>.pgn     each pairing's games, appended one by one
  DIR/ladder.json            each rung's Elo with its 95% interval: one
                             ``evaluators.ratings.fit_ratings`` over every game,
                             the anchor rung at its stated Elo; the pairings with
                             their status ("ok" or "failed" with the error)
  DIR/ladder.png             the rungs' ratings with their intervals

**rate** places each agent on a calibrated ladder. First a bisection over the
rungs sorted by their calibrated Elo: ``rate.probe_games`` games against the
middle rung, then the middle of the upper half if the agent scored over 1/2,
of the lower half if under, until the range is empty, the score is exactly
1/2, or ``rate.search_share`` of its games are spent. Then the rest of its games
go, in ``rate.rounds`` rounds, to the rungs where its expected score lies in
``rate.window`` (0.1..0.9: the games that carry information), expected from a fit
of the calibration games and its games so far (without bootstrap); each round
refits and spreads its games over those rungs two at a time (one with each
colour), nearest first. With no rung in the window (an agent far above or below
the ladder) the nearest rung gets them and the rating is only a bound
(``bounded`` false). Writes:

  DIR2/games/<AGENT>__<RUNG>.pgn   the agent's games against each rung
  DIR2/ratings.json   {"anchor", "agents": {NAME: {"elo", "ci95", "games",
                      "score", "bounded", "spec", "status", "opponents",
                      "placement"}}, "rungs": {...}, ...}: one fit over the
                      calibration games and every game in DIR2/games
  DIR2/ratings.png    every agent and rung with its 95% interval

Both are resumable: a finished game is never replayed. Each game is appended to
its pairing's PGN file (flushed and synced) as it finishes; a rerun counts the
finished games of every file and plays only the rest. A torn last record (an
interrupted write: no result token at its end) is cut off; an earlier
incomplete record, a game without a result (``*``), or a game whose players or
specs differ from the pairing's are refused with an error naming the file and
game. Placement is deterministic given the games: a rerun of ``rate`` replays
the same decisions from the stored games and continues where it stopped.

Crashes: an agent or engine that raises while playing (after
``envs.chess.stockfish``'s own per-move restarts) is closed and rebuilt, and the
batch is played again; after ``max_restarts`` such restarts the pairing is
marked failed in the JSON (its finished games still count) and the others
continue (exit status 1). A bad spec, config field, file or PGN stops at once
with an error naming it (exit status 2).

The anchor: ``anchor.rung`` is rated exactly ``anchor.elo``; ``anchor.note``
says where the number comes from (the default ladder's anchor is Stockfish
15.1 at ``UCI_LimitStrength``/``UCI_Elo`` 1350, ``stockfish:0,elo=1350``;
see ``configs/ladder.py``) and is printed with, and stored in, every output.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import io
import json
import logging
import math
import os
import re
import shutil
import sys
import time
from collections.abc import Iterable, Sequence

import chess
import chess.pgn
import ml_collections

from actors.agents.registry import available_agents, make_agent, parse_agent_spec
from configs.loading import apply_overrides, load_config
from evaluators import book_games, openings
from evaluators.ratings import PGN_SCORES, GameResult, fit_ratings

log = logging.getLogger(__name__)

RUNG_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")
NO_CHECKPOINT_AGENTS = ("random", "stockfish")
LADDER_EVENT = "VQM ladder calibration"
RATE_EVENT = "VQM ladder rating"


class SpecError(ValueError):
    """A bad agent spec, config field or input file: fatal, never retried."""


@dataclasses.dataclass(frozen=True)
class Player:
    """A player of the ladder: its name in the PGN headers and its agent spec."""

    name: str
    spec: str


# --------------------------------------------------------------------------- specs


def check_spec(text: str, where: str = "") -> None:
    """Refuses an unknown agent or a missing checkpoint before anything is built."""
    prefix = f"{where}: " if where else ""
    try:
        spec = parse_agent_spec(text)
    except ValueError as e:
        raise SpecError(f"{prefix}{e}") from None
    known = available_agents()
    if spec.name not in known:
        raise SpecError(
            f"{prefix}unknown agent {spec.name!r} in spec {text!r}; available: "
            f"{', '.join(sorted(known))}"
        )
    checkpoint = spec.options.get("checkpoint")
    if checkpoint is None and spec.name not in NO_CHECKPOINT_AGENTS:
        checkpoint = spec.arg
    if checkpoint is not None and not os.path.exists(checkpoint):
        raise SpecError(f"{prefix}agent spec {text!r}: checkpoint {checkpoint!r} does not exist")
    path = spec.options.get("path")
    if spec.name == "stockfish" and path and not os.path.isfile(path):
        raise SpecError(f"{prefix}agent spec {text!r}: engine binary {path!r} does not exist")


class Players:
    """Agents built on first use and kept for every pairing (closed by ``close``)."""

    def __init__(self):
        self._agents: dict[str, object] = {}

    def get(self, player: Player):
        if player.name not in self._agents:
            try:
                self._agents[player.name] = make_agent(player.spec)
            except (ValueError, FileNotFoundError) as e:
                raise SpecError(f"player {player.name!r} (spec {player.spec!r}): {e}") from None
        return self._agents[player.name]

    def drop(self, player: Player) -> None:
        agent = self._agents.pop(player.name, None)
        if agent is not None:
            try:
                agent.close()
            except Exception as e:  # noqa: BLE001 - a crashed agent may not close cleanly
                log.warning("closing %s failed: %s", player.name, e)

    def close(self) -> None:
        for name in list(self._agents):
            self.drop(Player(name, ""))


# ----------------------------------------------------------------------- game files


def slug(name: str) -> str:
    """File-name form of a player name (long names: shortened, with a hash)."""
    text = re.sub(r"[^A-Za-z0-9_.+=-]+", "_", name).strip("_") or "player"
    if len(text) > 60:
        text = f"{text[:48]}-{hashlib.sha1(name.encode()).hexdigest()[:10]}"
    return text


def pairing_file(games_dir: str, a: Player, b: Player) -> str:
    return os.path.join(games_dir, f"{slug(a.name)}__{slug(b.name)}.pgn")


# A record starts with a header line at the start of the file or after a blank line
# (header lines follow each other; movetext never starts a line with "["), so a torn
# write, a prefix of a record such as '[Ev', is a record of its own.
_RECORD_START = re.compile(r"(?:\A\s*|(?<=\n\n))\[")


def read_game_file(
    path: str, players: tuple[Player, Player] | None = None, cut_torn: bool = True
) -> list[GameResult]:
    """Finished games of a pairing file, in order.

    A torn last record (no result token at its end) is cut off the file when
    ``cut_torn`` (else ignored). With ``players`` (a, b), game ``k`` must be
    round ``k + 1`` with ``a`` White when ``k`` is even, and the recorded specs
    must be theirs. Raises SpecError naming the file and game otherwise, or for
    a game without a result.
    """
    if not os.path.exists(path):
        return []
    with open(path, "rb") as f:
        data = f.read()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SpecError(f"{path}: not UTF-8 text ({e})") from None
    starts = [m.start() for m in _RECORD_START.finditer(text)]
    if text[: starts[0] if starts else len(text)].strip():
        raise SpecError(f"{path}: not a PGN file of this ladder (does not start with a header)")
    out: list[GameResult] = []
    for k, start in enumerate(starts):
        end = starts[k + 1] if k + 1 < len(starts) else len(text)
        record = text[start:end].rstrip()
        headers = chess.pgn.read_headers(io.StringIO(record))
        result = headers.get("Result") if headers is not None else None
        if result == "*" and record.endswith("*"):
            raise SpecError(f"{path}: game {k + 1} has no result (Result '*')")
        if result not in PGN_SCORES or not record.endswith(result):
            if k < len(starts) - 1:
                raise SpecError(
                    f"{path}: game {k + 1} is incomplete (no result token at its end) but is "
                    "not the last record, so it is not an interrupted write"
                )
            if cut_torn:
                keep = len(text[:start].encode("utf-8"))
                log.warning("%s: cutting a torn last record of %d bytes", path, len(data) - keep)
                with open(path, "rb+") as f:
                    f.truncate(keep)
            else:
                log.warning("%s: ignoring a torn last record", path)
            break
        white, black = headers.get("White", ""), headers.get("Black", "")
        if players is not None:
            a, b = players
            want = (a, b) if k % 2 == 0 else (b, a)
            if (white, black) != (want[0].name, want[1].name) or headers.get("Round") != str(k + 1):
                raise SpecError(
                    f"{path}: game {k + 1} is {white!r} vs {black!r} round "
                    f"{headers.get('Round')!r}; expected {want[0].name!r} vs {want[1].name!r} "
                    f"round '{k + 1}'"
                )
            for colour, player in (("White", want[0]), ("Black", want[1])):
                recorded = headers.get(f"{colour}Spec")
                if recorded is not None and recorded != player.spec:
                    raise SpecError(
                        f"{path}: game {k + 1}: {player.name!r} played as {recorded!r}, but "
                        f"its spec is now {player.spec!r}; restore the spec or use a new --out"
                    )
        elif white in ("", "?") or black in ("", "?"):
            raise SpecError(f"{path}: game {k + 1} lacks a player name")
        out.append(GameResult(white, black, PGN_SCORES[result]))
    return out


def _append(path: str, game: chess.pgn.Game) -> None:
    """Appends one game (a record of its own, flushed and synced)."""
    with open(path, "ab+") as f:
        f.seek(0, os.SEEK_END)
        if f.tell():
            f.seek(-2, os.SEEK_END)
            tail = f.read(2)
            f.seek(0, os.SEEK_END)
            if tail != b"\n\n":
                f.write(b"\n" if tail.endswith(b"\n") else b"\n\n")
        f.write((str(game) + "\n\n").encode("utf-8"))
        f.flush()
        os.fsync(f.fileno())


# ------------------------------------------------------------------------ pairings


def play_pairing(
    players: Players,
    a: Player,
    b: Player,
    path: str,
    book: Sequence[openings.Opening],
    games: int,
    batch: int,
    max_plies: int,
    max_restarts: int,
    event: str,
) -> dict:
    """Plays the games ``a`` vs ``b`` that ``path`` lacks, up to ``games``.

    Returns {"a", "b", "file", "games" (finished), "planned", "status", "crashes",
    "error" (when failed), "results" (list of GameResult, not for JSON)}.
    """
    results = read_game_file(path, (a, b))
    pairs = openings.book_pairs(book, games)
    restarts, errors = 0, []
    played_now = 0
    t0 = time.perf_counter()
    while len(results) < games:
        start = len(results)
        chunk = pairs[start : min(games, start + batch)]
        try:
            agent, opponent = players.get(a), players.get(b)
            played = book_games.play_pairs(agent, opponent, chunk, max_plies)
        except SpecError:
            raise
        except Exception as e:  # noqa: BLE001 - a crash: restart the players, then give up
            restarts += 1
            errors.append(f"{type(e).__name__}: {e}")
            log.warning("%s vs %s crashed (%d): %s", a.name, b.name, restarts, errors[-1])
            players.drop(a)
            players.drop(b)
            if restarts > max_restarts:
                log.error("%s vs %s: marked failed after %d restarts", a.name, b.name, max_restarts)
                return _status(a, b, path, results, games, "failed", restarts, errors)
            continue
        for i, ((opening, white), g) in enumerate(zip(chunk, played, strict=True)):
            names = (a, b) if white else (b, a)
            pgn = book_games.game_pgn(g, opening, names[0].name, names[1].name, start + i)
            pgn.headers["Event"] = event
            pgn.headers["WhiteSpec"], pgn.headers["BlackSpec"] = names[0].spec, names[1].spec
            _append(path, pgn)
            results.append(
                GameResult(names[0].name, names[1].name, PGN_SCORES[pgn.headers["Result"]])
            )
            played_now += 1
    if played_now:
        s = score_of(a.name, results)
        log.info(
            "%s vs %s: %d games (%d new, %.1f s), score of %s %.3f",
            a.name,
            b.name,
            len(results),
            played_now,
            time.perf_counter() - t0,
            a.name,
            s,
        )
    return _status(a, b, path, results, games, "ok", restarts, errors)


def _status(a, b, path, results, planned, status, restarts, errors) -> dict:
    out = {
        "a": a.name,
        "b": b.name,
        "file": os.path.relpath(path, os.path.dirname(os.path.dirname(path))),
        "games": len(results),
        "planned": planned,
        "score_a": score_of(a.name, results) if results else None,
        "status": status,
        "crashes": restarts,
        "results": results,
    }
    if status == "failed":
        out["error"] = errors[-1] if errors else "unknown"
        out["errors"] = errors
    return out


def score_of(name: str, results: Iterable[GameResult]) -> float:
    """Points per game of ``name`` over ``results`` (nan without games)."""
    points = n = 0
    for r in results:
        if r.white == name:
            points, n = points + r.score, n + 1
        elif r.black == name:
            points, n = points + 1.0 - r.score, n + 1
    return points / n if n else math.nan


def _public(status: dict) -> dict:
    return {k: v for k, v in status.items() if k != "results"}


# ------------------------------------------------------------------------- fitting


def fit_connected(
    games: Sequence[GameResult], anchor: tuple[str, float], bootstrap: int, seed: int
) -> tuple[dict | None, list[str]]:
    """``fit_ratings`` over the players linked to the anchor by games.

    Returns (ratings or None when the anchor played no game, unrated names).
    """
    names = {g.white for g in games} | {g.black for g in games}
    if anchor[0] not in names:
        return None, sorted(names)
    neighbours: dict[str, set[str]] = {n: set() for n in names}
    for g in games:
        neighbours[g.white].add(g.black)
        neighbours[g.black].add(g.white)
    linked, todo = {anchor[0]}, [anchor[0]]
    while todo:
        for other in neighbours[todo.pop()] - linked:
            linked.add(other)
            todo.append(other)
    kept = [g for g in games if g.white in linked]
    return fit_ratings(kept, anchor, bootstrap=bootstrap, seed=seed), sorted(names - linked)


def expected_score(diff: float) -> float:
    """Logistic-Elo expected score of a player ``diff`` Elo above its opponent."""
    return 1.0 / (1.0 + 10.0 ** (-diff / 400.0))


# -------------------------------------------------------------------------- config


def _field(config, key: str):
    node = config
    for part in key.split("."):
        if part not in node:
            raise SpecError(f"config has no field {key!r}")
        node = node[part]
    return node


def ladder_players(config) -> tuple[list[Player], dict]:
    """The rungs and the anchor of a ladder config, checked (errors name the field)."""
    rungs = []
    for i, r in enumerate(_field(config, "rungs")):
        for key in ("name", "spec"):
            if not r.get(key):
                raise SpecError(f"config field rungs[{i}].{key} is missing or empty")
        if not RUNG_NAME.match(r.name):
            raise SpecError(
                f"config field rungs[{i}].name {r.name!r}: use letters, digits and _.+- only"
            )
        check_spec(r.spec, f"config field rungs[{i}].spec")
        rungs.append(Player(r.name, r.spec))
    names = [r.name for r in rungs]
    if len(rungs) < 2:
        raise SpecError(f"config field rungs: a ladder needs at least two rungs, got {names}")
    if len(set(names)) != len(names):
        raise SpecError(f"config field rungs: names must be distinct, got {names}")
    anchor = _field(config, "anchor")
    if anchor.get("rung") not in names:
        raise SpecError(f"config field anchor.rung: {anchor.get('rung')!r} is not a rung {names}")
    try:
        elo = float(anchor.get("elo"))
    except (TypeError, ValueError):
        raise SpecError(f"config field anchor.elo: {anchor.get('elo')!r} is not a number") from None
    if not math.isfinite(elo):
        raise SpecError(f"config field anchor.elo must be finite, got {elo}")
    return rungs, {"rung": anchor.rung, "elo": elo, "note": str(_field(config, "anchor.note"))}


def _positive(config, *keys: str) -> None:
    for key in keys:
        value = _field(config, key)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise SpecError(f"config field {key} must be an integer >= 1, got {value!r}")


def calibration_pairings(rungs: Sequence[Player], span: int) -> list[tuple[Player, Player]]:
    """Rung pairs ``span`` or fewer steps apart, nearest first (weaker rung first)."""
    return [(rungs[i], rungs[i + d]) for d in range(1, span + 1) for i in range(len(rungs) - d)]


def _prepare_book(config, out_dir: str, book_path: str | None) -> list[openings.Opening]:
    """DIR/book.epd: kept on a rerun, else copied from the given book or built."""
    dst = os.path.join(out_dir, "book.epd")
    src = book_path or _field(config, "book.path") or None
    if os.path.exists(dst):
        if book_path and os.path.abspath(book_path) != os.path.abspath(dst):
            with open(book_path, "rb") as f, open(dst, "rb") as g:
                if f.read() != g.read():
                    raise SpecError(
                        f"--book {book_path}: differs from {dst}, the book this ladder was "
                        "calibrated with; a resumed calibration keeps its book"
                    )
        return _read_book(dst)
    if src:
        book = _read_book(src)
        shutil.copyfile(src, dst)
        return book
    pgn = list(config.book.pgn)
    missing = [p for p in pgn if not os.path.isfile(p)]
    if missing:
        raise SpecError(f"config field book.pgn: no such file {missing}; or pass --book FILE.epd")
    book = openings.build_book(
        pgn,
        plies=config.book.plies,
        count=config.book.count,
        max_cp=config.book.max_cp,
        nodes=config.book.nodes,
        seed=config.book.seed,
    )
    if not book:
        raise SpecError(f"config field book: no opening qualified from {pgn}")
    openings.write_book(book, dst)
    return book


def _read_book(path: str) -> list[openings.Opening]:
    if not os.path.isfile(path):
        raise SpecError(f"opening book {path!r}: no such file")
    try:
        book = openings.read_book(path)
    except ValueError as e:
        raise SpecError(str(e)) from None
    if not book:
        raise SpecError(f"opening book {path!r} is empty")
    return book


def _write_json(path: str, data: dict) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=2)
    os.replace(tmp, path)


def _stockfish_id() -> dict | None:
    """Path and UCI id of the Stockfish binary the rungs use (None if absent)."""
    import chess.engine

    from envs.chess.stockfish import StockfishNotFoundError, find_stockfish

    try:
        path = find_stockfish()
        with chess.engine.SimpleEngine.popen_uci(path, timeout=30) as engine:
            return {"path": path, "id": engine.id.get("name")}
    except (StockfishNotFoundError, OSError, chess.engine.EngineError) as e:
        log.warning("could not identify Stockfish: %s", e)
        return None


# ----------------------------------------------------------------------- calibrate


def calibrate(config, out_dir: str, games: int | None = None, book_path: str | None = None) -> dict:
    """Plays (or resumes) the calibration round robin; writes and returns ladder.json."""
    rungs, anchor = ladder_players(config)
    if games is not None:
        config.calibration.games = games
    _positive(
        config,
        "calibration.games",
        "calibration.span",
        "calibration.batch",
        "max_plies",
    )
    max_restarts = int(_field(config, "max_restarts"))
    games_dir = os.path.join(out_dir, "games")
    os.makedirs(games_dir, exist_ok=True)
    book = _prepare_book(config, out_dir, book_path)
    _write_json(os.path.join(out_dir, "config.json"), json.loads(config.to_json()))
    players = Players()
    statuses = []
    try:
        for a, b in calibration_pairings(rungs, min(config.calibration.span, len(rungs) - 1)):
            statuses.append(
                play_pairing(
                    players,
                    a,
                    b,
                    pairing_file(games_dir, a, b),
                    book,
                    config.calibration.games,
                    config.calibration.batch,
                    config.max_plies,
                    max_restarts,
                    LADDER_EVENT,
                )
            )
    finally:
        players.close()
    results = [r for s in statuses for r in s["results"]]
    ratings, unrated = fit_connected(
        results, (anchor["rung"], anchor["elo"]), config.bootstrap, config.seed
    )
    rated = ratings["agents"] if ratings else {}
    ladder = {
        "anchor": anchor,
        "rungs": [
            {
                "name": r.name,
                "spec": r.spec,
                **(
                    rated[r.name]
                    if r.name in rated
                    else {"elo": None, "ci95": None, "reason": _unrated_reason(r, results)}
                ),
            }
            for r in rungs
        ],
        "pairings": [_public(s) for s in statuses],
        "failed_pairings": [f"{s['a']}__{s['b']}" for s in statuses if s["status"] != "ok"],
        "games": len(results),
        "book": "book.epd",
        "openings": len(book),
        "max_plies": config.max_plies,
        "bootstrap": config.bootstrap,
        "model": ratings["model"] if ratings else None,
        "stockfish": _stockfish_id()
        if any(parse_agent_spec(r.spec).name.startswith("stockfish") for r in rungs)
        else None,
        "plot": "ladder.png",
    }
    if ratings is None:
        ladder["error"] = f"anchor {anchor['rung']!r} has no finished game: nothing is rated"
    _write_json(os.path.join(out_dir, "ladder.json"), ladder)
    plot_ratings(
        [(r["name"], r, "rung") for r in ladder["rungs"] if r["elo"] is not None],
        anchor,
        os.path.join(out_dir, "ladder.png"),
        title="ladder",
    )
    return ladder


def _unrated_reason(rung: Player, results: Sequence[GameResult]) -> str:
    if not any(rung.name in (r.white, r.black) for r in results):
        return "no finished game"
    return "not linked to the anchor by finished games"


# ---------------------------------------------------------------------------- rate


@dataclasses.dataclass
class RateContext:
    """What placing one agent needs: the ladder, its games and the run's settings."""

    players: Players
    rungs: list[Player]  # rated rungs, weakest first by calibrated Elo
    calibration: list[GameResult]
    anchor: dict
    book: list[openings.Opening]
    games_dir: str
    config: ml_collections.ConfigDict


class Placement:
    """One agent's games against the rungs, requested as prefixes (replayable)."""

    def __init__(self, agent: Player, ctx: RateContext):
        self.agent, self.ctx = agent, ctx
        self.counts: dict[str, int] = {}
        self.results: dict[str, list[GameResult]] = {}
        self.alive = list(ctx.rungs)
        self.failed: list[dict] = []
        self.trace: list[dict] = []

    @property
    def played(self) -> int:
        return sum(len(r) for r in self.results.values())

    def request(self, rung: Player, games: int, phase: str) -> bool:
        """Makes the first ``games`` games against ``rung`` available; False if it failed."""
        status = play_pairing(
            self.ctx.players,
            self.agent,
            rung,
            pairing_file(self.ctx.games_dir, self.agent, rung),
            self.ctx.book,
            games,
            self.ctx.config.rate.batch,
            self.ctx.config.max_plies,
            int(self.ctx.config.max_restarts),
            RATE_EVENT,
        )
        self.counts[rung.name] = games
        self.results[rung.name] = status["results"][:games]
        entry = {
            "phase": phase,
            "rung": rung.name,
            "games": len(self.results[rung.name]),
            "score": score_of(self.agent.name, self.results[rung.name])
            if self.results[rung.name]
            else None,
        }
        self.trace.append(entry)
        if status["status"] != "ok":
            entry["failed"] = status["error"]
            self.failed.append(_public(status))
            self.alive.remove(rung)
            return False
        return True

    def score(self, rung: Player) -> float:
        return score_of(self.agent.name, self.results.get(rung.name, []))

    def estimate(self) -> tuple[float, dict[str, float]] | None:
        """(agent Elo, rung Elo by name) from the calibration and its games so far."""
        mine = [r for rs in self.results.values() for r in rs]
        if not mine:
            return None
        ratings, _ = fit_connected(
            self.ctx.calibration + mine,
            (self.ctx.anchor["rung"], self.ctx.anchor["elo"]),
            bootstrap=0,
            seed=0,
        )
        agents = ratings["agents"]
        return agents[self.agent.name]["elo"], {n: v["elo"] for n, v in agents.items()}

    def run(self, budget: int) -> dict:
        cfg = self.ctx.config.rate
        probe = max(1, int(cfg.probe_games))
        search_budget = min(budget, max(probe, int(budget * float(cfg.search_share))))
        lo, hi = 0, len(self.alive) - 1
        while lo <= hi and self.alive and self.played + probe <= search_budget:
            mid = (lo + hi) // 2
            rung = self.alive[mid]
            if not self.request(rung, self.counts.get(rung.name, 0) + probe, "search"):
                hi -= 1
                if self._agent_broken():
                    break
                continue
            s = self.score(rung)
            if s > 0.5:
                lo = mid + 1
            elif s < 0.5:
                hi = mid - 1
            else:
                break
        rounds = max(1, int(cfg.rounds))
        low, high = (float(x) for x in cfg.window)
        for r in range(rounds):
            remaining = budget - self.played
            if remaining <= 0 or not self.alive or self._agent_broken():
                break
            share = math.ceil(remaining / (rounds - r))
            est = self.estimate()
            if est is None:  # no game yet (every probe failed): start in the middle
                order = [self.alive[len(self.alive) // 2]]
                window_note = None
            else:
                elo, rung_elo = est
                by_distance = sorted(self.alive, key=lambda p: abs(rung_elo[p.name] - elo))
                order = [
                    p for p in by_distance if low <= expected_score(elo - rung_elo[p.name]) <= high
                ] or by_distance[:1]
                window_note = round(elo, 1)
            extra = dict.fromkeys((p.name for p in order), 0)
            left, i = share, 0
            while left > 0:
                step = min(2, left)
                extra[order[i % len(order)].name] += step
                left -= step
                i += 1
            self.trace.append(
                {"phase": "window", "estimate": window_note, "rungs": [p.name for p in order]}
            )
            for p in order:
                if extra[p.name]:
                    self.request(p, self.counts.get(p.name, 0) + extra[p.name], "place")
        broken = self._agent_broken()
        out = {
            "spec": self.agent.spec,
            "status": "failed" if broken or not self.played else "ok",
            "opponents": {
                name: {"games": len(rs), "score": score_of(self.agent.name, rs)}
                for name, rs in self.results.items()
                if rs
            },
            "placement": self.trace,
        }
        if self.failed:
            out["failed_pairings"] = self.failed
        if broken:
            out["error"] = f"{len(self.failed)} pairings failed: " + "; ".join(
                f["error"] for f in self.failed
            )
        return out

    def _agent_broken(self) -> bool:
        """Two failed pairings: the agent, not a rung, is the likely culprit."""
        return len(self.failed) >= 2


def _load_ladder(ladder_dir: str) -> tuple[dict, ml_collections.ConfigDict]:
    path = os.path.join(ladder_dir, "ladder.json")
    if not os.path.isfile(path):
        raise SpecError(
            f"--ladder {ladder_dir}: no ladder.json (run `python -m evaluators.ladder "
            "calibrate` first)"
        )
    try:
        with open(path, encoding="utf-8") as f:
            ladder = json.load(f)
        with open(os.path.join(ladder_dir, "config.json"), encoding="utf-8") as f:
            config = ml_collections.ConfigDict(json.load(f))
    except (OSError, json.JSONDecodeError) as e:
        raise SpecError(f"--ladder {ladder_dir}: unreadable ladder: {e}") from None
    for key in ("anchor", "rungs", "pairings"):
        if key not in ladder:
            raise SpecError(f"{path}: missing field {key!r}")
    if ladder.get("error"):
        raise SpecError(f"{path}: the calibration rated nothing: {ladder['error']}")
    return ladder, config


def rate(
    agents: Sequence[Player],
    ladder_dir: str,
    out_dir: str,
    games: int | None = None,
    overrides: Sequence[str] = (),
) -> dict:
    """Places ``agents`` on the calibrated ladder; writes and returns ratings.json."""
    ladder, config = _load_ladder(ladder_dir)
    try:
        apply_overrides(config, list(overrides))
    except ValueError as e:
        raise SpecError(str(e)) from None
    if games is not None:
        config.rate.games = games
    _positive(config, "rate.games", "rate.probe_games", "rate.batch", "rate.rounds", "max_plies")
    window = list(_field(config, "rate.window"))
    if len(window) != 2 or not 0.0 <= window[0] < window[1] <= 1.0:
        raise SpecError(f"config field rate.window must be [low, high] in 0..1, got {window}")
    anchor = ladder["anchor"]
    rung_players = {r["name"]: Player(r["name"], r["spec"]) for r in ladder["rungs"]}
    rated = sorted((r for r in ladder["rungs"] if r.get("elo") is not None), key=lambda r: r["elo"])
    if not rated:
        raise SpecError(f"{ladder_dir}/ladder.json: no rated rung")
    names = [a.name for a in agents]
    for a in agents:
        check_spec(a.spec, f"--agent {a.spec}")
        if a.name in rung_players:
            raise SpecError(f"agent name {a.name!r} is also a rung's name; pass --name")
    if len(set(names)) != len(names) or len({slug(n) for n in names}) != len(names):
        raise SpecError(f"agent names (or their file names) must be distinct, got {names}")
    calibration = []
    for p in ladder["pairings"]:
        pair = (rung_players[p["a"]], rung_players[p["b"]])
        calibration += read_game_file(os.path.join(ladder_dir, p["file"]), pair, cut_torn=False)
    book = _read_book(os.path.join(ladder_dir, ladder.get("book", "book.epd")))
    games_dir = os.path.join(out_dir, "games")
    os.makedirs(games_dir, exist_ok=True)
    ctx = RateContext(
        Players(),
        [rung_players[r["name"]] for r in rated],
        calibration,
        anchor,
        book,
        games_dir,
        config,
    )
    ratings_path = os.path.join(out_dir, "ratings.json")
    previous = {}
    if os.path.isfile(ratings_path):
        with open(ratings_path, encoding="utf-8") as f:
            previous = json.load(f).get("agents", {})
    placed = {}
    try:
        for agent in agents:
            log.info("placing %s (%d games)", agent.name, config.rate.games)
            placed[agent.name] = Placement(agent, ctx).run(config.rate.games)
            ctx.players.drop(agent)
    finally:
        ctx.players.close()
    # one fit over the calibration and every game in DIR2/games (earlier agents too)
    mine: list[GameResult] = []
    for name in sorted(os.listdir(games_dir)):
        if name.endswith(".pgn"):
            mine += read_game_file(os.path.join(games_dir, name))
    ratings, unrated = fit_connected(
        calibration + mine, (anchor["rung"], anchor["elo"]), config.bootstrap, config.seed
    )
    fitted = ratings["agents"]
    agent_names = {g.white for g in mine} | {g.black for g in mine}
    agent_names -= set(rung_players)
    out_agents = {}
    for name in sorted(
        agent_names | set(placed), key=lambda n: -fitted.get(n, {}).get("elo", -1e9)
    ):
        info = dict(previous.get(name, {}))
        info.update(placed.get(name, {}))
        if name in fitted:
            info.update(fitted[name])
        else:
            info.update(elo=None, ci95=None, games=0, score=None)
        out_agents[name] = info
    result = {
        "anchor": anchor,
        "agents": out_agents,
        "rungs": {
            n: fitted[n] | {"spec": rung_players[n].spec} for n in rung_players if n in fitted
        },
        "unrated": unrated,
        "ladder": os.path.abspath(ladder_dir),
        "games": len(calibration) + len(mine),
        "calibration_games": len(calibration),
        "failed_pairings": [
            f"{f['a']}__{f['b']}" for p in placed.values() for f in p.get("failed_pairings", [])
        ],
        "bootstrap": config.bootstrap,
        "model": ratings["model"],
        "plot": "ratings.png",
    }
    _write_json(ratings_path, result)
    plot_ratings(
        [(n, v, "rung") for n, v in result["rungs"].items()]
        + [(n, v, "agent") for n, v in out_agents.items() if v.get("elo") is not None],
        anchor,
        os.path.join(out_dir, "ratings.png"),
        title="ratings",
    )
    return result


# ---------------------------------------------------------------------------- plot


def plot_ratings(entries: Sequence[tuple[str, dict, str]], anchor: dict, path: str, title: str):
    """Horizontal Elo chart: each (name, rating, "rung" | "agent") with its 95% interval.

    Open markers: unbounded ratings (a perfect score; the value is only a bound).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted(entries, key=lambda e: e[1]["elo"])
    fig, ax = plt.subplots(figsize=(8, 1.2 + 0.35 * max(len(rows), 1)))
    colours = {"rung": "tab:grey", "agent": "tab:red"}
    for y, (_, r, kind) in enumerate(rows):
        elo = r["elo"]
        ci = r.get("ci95") or [elo, elo]
        bounded = r.get("bounded", True)
        ax.errorbar(
            [elo],
            [y],
            xerr=[[max(0.0, elo - ci[0])], [max(0.0, ci[1] - elo)]],
            fmt="s" if kind == "rung" else "o",
            color=colours[kind],
            mfc=colours[kind] if bounded else "white",
            capsize=3,
        )
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels(
        [f"{n}{'' if r.get('bounded', True) else ' (bound)'}" for n, r, _ in rows], fontsize=7
    )
    ax.axvline(anchor["elo"], color="tab:blue", lw=0.8, ls="--", label="anchor")
    for kind, marker in (("rung", "s"), ("agent", "o")):
        if any(k == kind for _, _, k in rows):
            ax.plot([], [], marker, color=colours[kind], label=kind)
    ax.plot([], [], "o", color="black", mfc="white", label="bound (perfect score)")
    ax.legend(fontsize=7, loc="lower right")
    ax.set_xlabel("Elo (95% interval)")
    note = f": {anchor['note']}" if anchor.get("note") else ""
    ax.set_title(
        f"{title}; anchor {anchor['rung']} = {anchor['elo']:g}{note}", fontsize=7, wrap=True
    )
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- CLI


def _print_anchor(anchor: dict) -> None:
    print(f"anchor: {anchor['rung']} = {anchor['elo']:g} Elo ({anchor['note'] or 'no note'})")


def _print_rating(name: str, r: dict, extra: str = "") -> None:
    if r.get("elo") is None:
        print(f"    n/a             {name}  {r.get('reason', r.get('error', ''))}")
        return
    ci = r.get("ci95")
    ci_text = f"[{ci[0]:7.1f}, {ci[1]:7.1f}]" if ci else "[   n/a ]"
    flag = (
        ""
        if r.get("bounded", True)
        else "  (only a bound: a perfect score separates it from the anchor)"
    )
    print(
        f"{r['elo']:7.1f} {ci_text}  {name}  games {r['games']}  score {r['score']:.3f}"
        f"{extra}{flag}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    cal = sub.add_parser("calibrate", help="play the ladder's round robin and rate its rungs")
    cal.add_argument("--config", required=True, help="FILE.py[:NAME], e.g. configs/ladder.py")
    cal.add_argument("--games", type=int, help="games per pairing (calibration.games)")
    cal.add_argument("--book", help="EPD opening book (default: book.path or built)")
    cal.add_argument("--out", required=True)
    rat = sub.add_parser("rate", help="place agents on a calibrated ladder")
    rat.add_argument("--agent", action="append", required=True, help="agent spec (repeatable)")
    rat.add_argument(
        "--name", action="append", help="name of the i-th --agent, in order (default: its spec)"
    )
    rat.add_argument("--games", type=int, help="games per agent (rate.games)")
    rat.add_argument("--ladder", required=True, help="a calibrate --out directory")
    rat.add_argument("--out", required=True)
    for p in (cal, rat):
        p.add_argument("--set", action="append", default=[], help="FIELD=VALUE override")
        p.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.games is not None and args.games < 1:
        parser.error(f"--games must be >= 1, got {args.games}")
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        if args.command == "calibrate":
            try:
                config = load_config(args.config)
                apply_overrides(config, args.set)
            except (OSError, ValueError, AttributeError) as e:
                raise SpecError(f"--config {args.config}: {e}") from None
            ladder = calibrate(config, args.out, args.games, args.book)
            _print_anchor(ladder["anchor"])
            for r in sorted(
                ladder["rungs"], key=lambda r: -(r["elo"] if r["elo"] is not None else -1e9)
            ):
                _print_rating(r["name"], r)
            failed = ladder["failed_pairings"]
            print(f"ladder: {os.path.abspath(os.path.join(args.out, 'ladder.json'))}")
        else:
            names = args.name or []
            if len(names) > len(args.agent):
                parser.error("more --name than --agent")
            agents = [
                Player(names[i] if i < len(names) else spec, spec)
                for i, spec in enumerate(args.agent)
            ]
            result = rate(agents, args.ladder, args.out, args.games, args.set)
            _print_anchor(result["anchor"])
            for name, r in result["agents"].items():
                status = "" if r.get("status", "ok") == "ok" else f"  FAILED: {r.get('error')}"
                _print_rating(name, r, status)
            for name, r in result["rungs"].items():
                _print_rating(f"(rung) {name}", r)
            failed = result["failed_pairings"]
            print(f"ratings: {os.path.abspath(os.path.join(args.out, 'ratings.json'))}")
    except SpecError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if failed:
        print(f"failed pairings (see the JSON): {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
