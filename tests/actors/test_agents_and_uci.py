"""Agent specs and the UCI front end, in process and as a real engine process."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import threading
import time

import chess
import chess.engine
import pytest

from actors import uci
from actors.agents import SearchLimit, make_agent, parse_agent_spec
from tests.conftest import REPO_ROOT


def test_parse_agent_spec():
    spec = parse_agent_spec("stockfish:5,movetime=0.1,threads=2")
    assert (spec.name, spec.arg, spec.options) == (
        "stockfish",
        "5",
        {"movetime": "0.1", "threads": "2"},
    )
    with pytest.raises(ValueError, match="not key=value"):
        parse_agent_spec("random,seed")
    with pytest.raises(ValueError, match="unknown option"):
        make_agent("random,depth=3")
    with pytest.raises(ValueError, match="not a valid int"):
        make_agent("random,seed=x")
    with pytest.raises(ValueError, match="skill level"):
        make_agent("stockfish:strong")


def test_search_limit_time_budget():
    limit = SearchLimit(white_clock=60.0, white_inc=1.0)
    assert limit.time_budget(chess.WHITE) == pytest.approx(60 / 30 + 0.75)
    assert SearchLimit(movetime=0.2).time_budget(chess.BLACK) == 0.2
    assert SearchLimit().time_budget(chess.WHITE) is None


def test_parse_go_and_position():
    limit = uci.parse_go("wtime 60000 btime 30000 winc 1000 movestogo 20".split())
    assert (limit.white_clock, limit.black_clock, limit.white_inc, limit.moves_to_go) == (
        60.0,
        30.0,
        1.0,
        20,
    )
    board = uci.parse_position("startpos moves e2e4 e7e5".split())
    assert board.fen().startswith("rnbqkbnr/pppp1ppp/8/4p3/4P3")
    fen = "8/8/8/8/8/8/k7/4K3 w - - 0 1"
    assert uci.parse_position(["fen", *fen.split()]).fen() == fen
    with pytest.raises(ValueError, match="illegal move e2e5"):
        uci.parse_position("startpos moves e2e5".split())
    with pytest.raises(ValueError, match="invalid FEN"):
        uci.parse_position("fen not a fen".split())


class Recorder(io.StringIO):
    def lines(self):
        return self.getvalue().splitlines()


def wait_for(out: Recorder, prefix: str, timeout=10.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if any(line.startswith(prefix) for line in out.lines()):
            return
        time.sleep(0.01)
    raise AssertionError(f"no {prefix!r} in {out.lines()}")


def test_uci_server_session_in_process():
    out = Recorder()
    server = uci.UciServer(make_agent("random,seed=0"), out)
    for line in ["uci", "isready", "ucinewgame", "position startpos moves e2e4", "go movetime 10"]:
        server.handle(line)
    wait_for(out, "bestmove")
    assert out.lines()[:4] == [
        "id name VQM (random,seed=0)",
        "id author VQM contributors",
        "uciok",
        "readyok",
    ]
    move = chess.Move.from_uci(out.lines()[-1].split()[1])
    board = chess.Board()
    board.push_uci("e2e4")
    assert board.is_legal(move)
    server.handle("position startpos moves e2e5")
    server.handle("frobnicate")
    assert "illegal move e2e5" in out.lines()[-2] and "unknown command" in out.lines()[-1]
    assert server.handle("quit") is False


def test_go_infinite_stops_on_stop(stockfish_path):
    out = Recorder()
    server = uci.UciServer(make_agent("stockfish:0"), out)
    server.handle("position startpos")
    server.handle("go infinite")
    time.sleep(0.3)
    assert not any(line.startswith("bestmove") for line in out.lines())
    server.handle("isready")
    assert out.lines()[-1] == "readyok"
    server.handle("stop")
    assert out.lines()[-1].startswith("bestmove")
    server.serve([])  # closes the agent


def test_game_over_position_answers_null_move():
    out = Recorder()
    server = uci.UciServer(make_agent("random"), out)
    server.handle("position startpos moves f2f3 e7e5 g2g4 d8h4")
    server.handle("go nodes 1")
    wait_for(out, "bestmove")
    assert out.lines()[-1] == "bestmove 0000"


def play_uci_game(engine_white, engine_black, max_plies=160):
    board = chess.Board()
    limit = chess.engine.Limit(time=0.01)
    while not board.is_game_over(claim_draw=True) and board.ply() < max_plies:
        engine = engine_white if board.turn == chess.WHITE else engine_black
        move = engine.play(board, limit).move
        assert move is not None and board.is_legal(move), f"{move} illegal in {board.fen()}"
        board.push(move)
    return board


@pytest.mark.parametrize("agent", ["random", "stockfish:0"])
def test_full_games_through_uci_against_stockfish(agent, stockfish_path):
    ours = chess.engine.SimpleEngine.popen_uci(
        [sys.executable, "-m", "actors.uci", "--agent", agent], cwd=REPO_ROOT, timeout=60
    )
    sf = chess.engine.SimpleEngine.popen_uci(stockfish_path)
    sf.configure({"Skill Level": 0})
    try:
        assert ours.id["name"].startswith("VQM")
        for white, black in ((ours, sf), (sf, ours)):
            board = play_uci_game(white, black)
            assert board.is_game_over(claim_draw=True) or board.ply() == 160
            assert board.ply() > 0
    finally:
        ours.quit()
        sf.quit()


def test_uci_cli_rejects_unknown_agent(capsys):
    assert uci.main(["--agent", "nosuch"]) == 2
    assert "unknown agent" in capsys.readouterr().err


def test_server_is_thread_safe_for_isready_during_search():
    out = Recorder()

    class SlowAgent:
        name = "slow"

        def select_move(self, board, limit=None, stop=None):
            stop.wait(5)
            return next(iter(board.legal_moves))

        def new_game(self):
            pass

        def close(self):
            pass

    server = uci.UciServer(SlowAgent(), out)
    server.handle("position startpos")
    server.handle("go infinite")
    t = threading.Thread(target=server.handle, args=("isready",))
    t.start()
    t.join(2)
    assert out.lines()[-1] == "readyok"
    server.handle("stop")
    assert out.lines()[-1].startswith("bestmove")


# Every line an engine may write to stdout in answer to uci / isready / position / go.
UCI_RESPONSE = re.compile(
    r"(id (name|author) \S.*|uciok|readyok|option name \S.*|info( \S+)+"
    r"|bestmove ([a-h][1-8][a-h][1-8][qrbn]?|0000)( ponder \S+)?)"
)
COMMITTED_AGENTS = [
    "imitation,checkpoint=pretrained/transition_vq_hybrid_cpu_trunk",
    "vq_hybrid,checkpoint=pretrained/transition_vq_hybrid_cpu_trunk,simulations=2",
]


def run_uci_process(agent: str, *flags: str) -> tuple[list[str], str]:
    """(stdout lines, stderr) of ``python -m actors.uci`` answering one search, with
    none of the log-level variables it would otherwise inherit from the caller."""
    env = {k: v for k, v in os.environ.items() if k not in uci.QUIET_ENVIRONMENT}
    proc = subprocess.run(
        [sys.executable, "-m", "actors.uci", "--agent", agent, *flags],
        input="uci\nisready\nposition startpos\ngo nodes 2\nquit\n",
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.splitlines(), proc.stderr


def assert_uci_answers(lines: list[str]) -> None:
    bad = [line for line in lines if not UCI_RESPONSE.fullmatch(line)]
    assert not bad, f"non-UCI lines on stdout: {bad}"
    assert lines.index("uciok") < lines.index("readyok"), lines
    best = [line for line in lines if line.startswith("bestmove")]
    assert len(best) == 1, lines
    assert chess.Move.from_uci(best[0].split()[1]) in chess.Board().legal_moves


@pytest.mark.parametrize("agent", COMMITTED_AGENTS)
def test_uci_process_writes_only_uci_and_nothing_on_stderr(agent):
    lines, err = run_uci_process(agent)
    assert_uci_answers(lines)
    assert err == ""


def test_uci_process_verbose_logs_on_stderr():
    lines, err = run_uci_process(COMMITTED_AGENTS[0], "--verbose")
    assert_uci_answers(lines)  # the logs never reach stdout
    assert "INFO" in err and "checkpoint" in err
