"""Any agent of this project as a UCI engine.

    python -m actors.uci --agent random
    python -m actors.uci --agent stockfish:3 --option movetime=0.1

Supports: uci, isready, ucinewgame, position startpos|fen ... [moves ...],
go [movetime|nodes|depth|wtime|btime|winc|binc|movestogo|infinite], stop, quit.
The search runs on a worker thread so ``isready`` and ``stop`` are answered
while it thinks. Malformed commands are answered with ``info string`` and
ignored, as the UCI protocol asks.

Stdout carries nothing but UCI. Stderr stays quiet (a GUI shows it in its
engine log): only errors are logged, and the native libraries' own logging
(TensorFlow / XLA, gRPC) is turned down unless the environment already sets it.
``--verbose`` brings back the INFO logs of this project, JAX, absl and Orbax;
``--log FILE`` writes them to FILE instead.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
from typing import TextIO

import chess

from actors.agents import SearchLimit, available_agents, make_agent

ENGINE_NAME = "VQM"
ENGINE_AUTHOR = "VQM contributors"

_GO_INT_ARGS = {"nodes": "nodes", "depth": "depth", "movestogo": "moves_to_go"}
_GO_MS_ARGS = {
    "movetime": "movetime",
    "wtime": "white_clock",
    "btime": "black_clock",
    "winc": "white_inc",
    "binc": "black_inc",
}


def parse_go(tokens: list[str]) -> SearchLimit:
    """UCI ``go`` arguments -> SearchLimit (milliseconds become seconds)."""
    kwargs: dict = {}
    i = 0
    while i < len(tokens):
        tok = tokens[i]
        if tok == "infinite":
            kwargs["infinite"] = True
            i += 1
        elif tok in _GO_INT_ARGS or tok in _GO_MS_ARGS:
            if i + 1 >= len(tokens):
                raise ValueError(f"go: {tok} needs a value")
            try:
                value = int(tokens[i + 1])
            except ValueError:
                raise ValueError(f"go: {tok} value {tokens[i + 1]!r} is not an integer") from None
            if tok in _GO_INT_ARGS:
                kwargs[_GO_INT_ARGS[tok]] = value
            else:
                kwargs[_GO_MS_ARGS[tok]] = value / 1000.0
            i += 2
        else:  # ponder, searchmoves, mate: accepted and ignored
            i += 1
    return SearchLimit(**kwargs)


def parse_position(tokens: list[str]) -> chess.Board:
    """UCI ``position`` arguments -> board with the move stack applied."""
    if not tokens:
        raise ValueError("position: expected 'startpos' or 'fen ...'")
    if tokens[0] == "startpos":
        board, rest = chess.Board(), tokens[1:]
    elif tokens[0] == "fen":
        if "moves" in tokens:
            cut = tokens.index("moves")
            fen, rest = " ".join(tokens[1:cut]), tokens[cut:]
        else:
            fen, rest = " ".join(tokens[1:]), []
        try:
            board = chess.Board(fen)
        except ValueError as e:
            raise ValueError(f"position: invalid FEN {fen!r}: {e}") from None
    else:
        raise ValueError(f"position: expected 'startpos' or 'fen', got {tokens[0]!r}")
    if rest:
        if rest[0] != "moves":
            raise ValueError(f"position: expected 'moves', got {rest[0]!r}")
        for uci in rest[1:]:
            try:
                move = chess.Move.from_uci(uci)
            except ValueError:
                raise ValueError(f"position: {uci!r} is not a UCI move") from None
            if not board.is_legal(move):
                raise ValueError(f"position: illegal move {uci} in {board.fen()}")
            board.push(move)
    return board


class UciServer:
    """Speaks UCI on a pair of text streams for one agent."""

    def __init__(self, agent, out: TextIO = sys.stdout):
        self.agent = agent
        self.out = out
        self.board = chess.Board()
        self._search: threading.Thread | None = None
        self._stop = threading.Event()
        self._write_lock = threading.Lock()

    def send(self, line: str) -> None:
        with self._write_lock:
            self.out.write(line + "\n")
            self.out.flush()

    def _think(self, board: chess.Board, limit: SearchLimit) -> None:
        try:
            if board.is_game_over():
                self.send("bestmove 0000")
                return
            move = self.agent.select_move(board, limit, self._stop)
            self.send(f"bestmove {move.uci()}")
        except Exception as e:  # noqa: BLE001 - a GUI must always get an answer
            logging.exception("search failed")
            self.send(f"info string error: {type(e).__name__}: {e}")
            fallback = next(iter(board.legal_moves), None)
            self.send(f"bestmove {fallback.uci() if fallback else '0000'}")

    def _wait_search(self) -> None:
        if self._search is not None:
            self._search.join()
            self._search = None

    def handle(self, line: str) -> bool:
        """Handles one command line; returns False on ``quit``."""
        tokens = line.strip().split()
        if not tokens:
            return True
        cmd, args = tokens[0], tokens[1:]
        try:
            if cmd == "uci":
                self.send(f"id name {ENGINE_NAME} ({self.agent.name})")
                self.send(f"id author {ENGINE_AUTHOR}")
                self.send("uciok")
            elif cmd == "isready":
                self.send("readyok")
            elif cmd == "ucinewgame":
                self._stop.set()
                self._wait_search()
                self.agent.new_game()
                self.board = chess.Board()
            elif cmd == "position":
                self._wait_search()
                self.board = parse_position(args)
            elif cmd == "go":
                self._wait_search()
                limit = parse_go(args)
                self._stop = threading.Event()
                self._search = threading.Thread(
                    target=self._think, args=(self.board.copy(), limit), daemon=True
                )
                self._search.start()
            elif cmd == "stop":
                self._stop.set()
                self._wait_search()
            elif cmd == "quit":
                self._stop.set()
                self._wait_search()
                return False
            elif cmd in ("setoption", "register", "ponderhit", "debug"):
                pass
            else:
                self.send(f"info string unknown command {cmd!r}")
        except ValueError as e:
            self.send(f"info string error: {e}")
        return True

    def serve(self, lines) -> None:
        try:
            for line in lines:
                if not self.handle(line):
                    break
        finally:
            self._stop.set()
            self._wait_search()
            self.agent.close()


# Native libraries' log thresholds (read when they are first imported, i.e. when
# the agent is built); a value already in the environment wins.
QUIET_ENVIRONMENT = {"TF_CPP_MIN_LOG_LEVEL": "3", "GRPC_VERBOSITY": "ERROR"}
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure_logging(verbose: bool, log_file: str | None) -> None:
    """INFO logs (to ``log_file``, else stderr) when ``verbose`` or ``log_file``;
    otherwise errors only, Python warnings included, and quiet native libraries."""
    logging.captureWarnings(True)  # warnings.warn goes through logging (WARNING)
    if verbose or log_file:
        logging.basicConfig(filename=log_file, level=logging.INFO, format=LOG_FORMAT)
        return
    for name, value in QUIET_ENVIRONMENT.items():
        os.environ.setdefault(name, value)
    logging.basicConfig(level=logging.ERROR, format=LOG_FORMAT)


def build_spec(agent: str, options: list[str]) -> str:
    """Joins ``--agent`` and ``--option key=value`` flags into one agent spec."""
    return ",".join([agent, *options])


def main(argv: list[str] | None = None) -> int:
    agents_help = "; ".join(f"{k}: {v}" for k, v in available_agents().items())
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--agent", required=True, help=f"agent spec. {agents_help}")
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="agent option (repeatable), same as ',key=value' in the spec",
    )
    parser.add_argument(
        "--verbose", action="store_true", help="INFO logs on stderr (default: errors only)"
    )
    parser.add_argument("--log", default=None, help="INFO logs into this file instead of stderr")
    args = parser.parse_args(argv)
    configure_logging(args.verbose, args.log)
    try:
        agent = make_agent(build_spec(args.agent, args.option))
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    UciServer(agent).serve(sys.stdin)
    return 0


if __name__ == "__main__":
    sys.exit(main())
