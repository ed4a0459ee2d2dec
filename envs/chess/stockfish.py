"""A supervised Stockfish process over python-chess's UCI client.

``StockfishEngine`` finds the binary (Debian puts it in ``/usr/games``, which is
often not on PATH), applies skill level, threads and hash, and plays moves under
a time, node or depth limit. If the process dies or stops answering, it is
killed, restarted and asked again about the same position; each incident is
counted in ``incidents`` and logged.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import signal
import threading

import chess
import chess.engine

log = logging.getLogger(__name__)

STOCKFISH_ENV_VAR = "VQM_STOCKFISH"
SEARCH_PATHS = ("/usr/games/stockfish", "/usr/bin/stockfish", "/usr/local/bin/stockfish")
INSTALL_HINT = "sudo apt-get install -y stockfish  (Debian installs it as /usr/games/stockfish)"


class StockfishNotFoundError(FileNotFoundError):
    """No Stockfish binary at the configured path, $VQM_STOCKFISH, PATH or /usr/games."""


class StockfishFailedError(RuntimeError):
    """Stockfish kept failing after the allowed number of restarts."""


def find_stockfish(path: str | None = None) -> str:
    """Path of the Stockfish binary.

    Order: ``path`` argument, ``$VQM_STOCKFISH``, ``stockfish`` on PATH, then the
    usual Debian/local locations. Raises StockfishNotFoundError naming the
    install command when none exists.
    """
    candidates = []
    if path:
        candidates.append(path)
    elif os.environ.get(STOCKFISH_ENV_VAR):
        candidates.append(os.environ[STOCKFISH_ENV_VAR])
    else:
        on_path = shutil.which("stockfish")
        if on_path:
            candidates.append(on_path)
        candidates.extend(SEARCH_PATHS)
    for candidate in candidates:
        if os.path.isfile(candidate) and os.access(candidate, os.X_OK):
            return candidate
    raise StockfishNotFoundError(
        f"Stockfish binary not found (looked at {', '.join(candidates)}). Install it with: "
        f"{INSTALL_HINT}, or point ${STOCKFISH_ENV_VAR} at the binary."
    )


@dataclasses.dataclass(frozen=True)
class StockfishConfig:
    """How to run Stockfish.

    Attributes:
      path: binary; found with ``find_stockfish`` when None.
      skill_level: UCI "Skill Level", 0 (weakest) .. 20 (full strength).
      move_time_s: seconds per move (used when nodes and depth are None, or
        together with them as an extra cap).
      nodes: node limit per move.
      depth: depth limit per move.
      threads: UCI "Threads".
      hash_mb: UCI "Hash" in MiB.
      answer_timeout_s: seconds beyond the search limit after which a silent
        engine counts as hung and is restarted.
      max_restarts_per_move: restarts allowed for one position before giving up.
      start_timeout_s: seconds a (re)started process may take to answer the UCI
        handshake and option commands (generous: a loaded machine is slow).
      uci_elo: when set, ``UCI_LimitStrength`` with this ``UCI_Elo`` (it replaces
        the skill level; Stockfish 15.1 accepts 1350..2850, checked when the
        engine starts). Stockfish 15.1 maps it to a fractional skill level
        ``((elo - 1346.6) / 143.4) ** (1 / 0.806)``, anchored to CCRL Elo at
        60+0.6 (``src/search.cpp``): 1350 is level 0.0097, Skill Level 0 in all
        but name, whose move is fixed once depth 1 is done, so the 1350 holds at
        any node budget that finishes depth 1 (a few hundred nodes).
    """

    path: str | None = None
    skill_level: int = 20
    move_time_s: float | None = 0.05
    nodes: int | None = None
    depth: int | None = None
    threads: int = 1
    hash_mb: int = 16
    answer_timeout_s: float = 10.0
    max_restarts_per_move: int = 3
    start_timeout_s: float = 30.0
    uci_elo: int | None = None

    def __post_init__(self):
        if not 0 <= self.skill_level <= 20:
            raise ValueError(f"skill_level must be in 0..20, got {self.skill_level}")
        if self.move_time_s is None and self.nodes is None and self.depth is None:
            raise ValueError("Stockfish needs a limit: set move_time_s, nodes or depth")
        if self.threads < 1 or self.hash_mb < 1:
            raise ValueError(
                f"threads and hash_mb must be >= 1, got {self.threads}, {self.hash_mb}"
            )

    def limit(self) -> chess.engine.Limit:
        return chess.engine.Limit(time=self.move_time_s, nodes=self.nodes, depth=self.depth)


class StockfishEngine:
    """A Stockfish process that restarts itself when it dies or hangs."""

    def __init__(self, config: StockfishConfig | None = None):
        self.config = config = config or StockfishConfig()
        self.path = find_stockfish(config.path)
        self.incidents = 0
        self._engine: chess.engine.SimpleEngine | None = None
        self._lock = threading.Lock()
        self._start()

    def _start(self) -> None:
        self._engine = chess.engine.SimpleEngine.popen_uci(
            self.path, timeout=self.config.start_timeout_s
        )
        self._engine.configure(
            {
                "Skill Level": self.config.skill_level,
                "Threads": self.config.threads,
                "Hash": self.config.hash_mb,
            }
        )
        if self.config.uci_elo is not None:
            option = self._engine.options.get("UCI_Elo")
            if option is None or "UCI_LimitStrength" not in self._engine.options:
                self._kill()
                raise ValueError(f"{self.path} has no UCI_LimitStrength / UCI_Elo options")
            if option.min is not None and option.max is not None:
                if not option.min <= self.config.uci_elo <= option.max:
                    self._kill()
                    raise ValueError(
                        f"UCI_Elo {self.config.uci_elo} is outside {self.path}'s range "
                        f"{option.min}..{option.max}"
                    )
            self._engine.configure({"UCI_LimitStrength": True, "UCI_Elo": self.config.uci_elo})

    @property
    def pid(self) -> int | None:
        """PID of the current engine process (for tests and monitoring)."""
        if self._engine is None:
            return None
        return self._engine.transport.get_pid()

    def _kill(self) -> None:
        engine, self._engine = self._engine, None
        if engine is None:
            return
        pid = engine.transport.get_pid()
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, TypeError):
            pass
        try:
            engine.close()
        except Exception:  # noqa: BLE001 - the process is gone; nothing else to do
            pass

    def _watchdog(self, limit: chess.engine.Limit) -> threading.Timer:
        """Kills the process if it has not answered ``answer_timeout_s`` past the limit.

        python-chess applies its own timeout only to time-limited searches; this
        covers node and depth limits too. A killed process surfaces as
        EngineTerminatedError, which ``play`` turns into a restart.
        """
        pid = self.pid
        deadline = self.config.answer_timeout_s + (limit.time or 0.0)

        def kill():
            log.warning("Stockfish (pid %s) silent for %.1fs; killing it", pid, deadline)
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, TypeError):
                pass

        timer = threading.Timer(deadline, kill)
        timer.daemon = True
        timer.start()
        return timer

    def play(self, board: chess.Board, limit: chess.engine.Limit | None = None) -> chess.Move:
        """Best move for ``board`` (its move stack is sent, so repetitions count).

        Restarts the engine on a crash or a hang and retries the same position,
        up to ``max_restarts_per_move`` times.
        """
        limit = limit or self.config.limit()
        with self._lock:
            for attempt in range(self.config.max_restarts_per_move + 1):
                watchdog = None
                try:
                    if self._engine is None:
                        self._start()
                    watchdog = self._watchdog(limit)
                    result = self._engine.play(board, limit)
                    if result.move is None or not board.is_legal(result.move):
                        raise chess.engine.EngineError(f"engine returned {result.move}")
                    return result.move
                except (
                    chess.engine.EngineError,
                    chess.engine.EngineTerminatedError,
                    TimeoutError,
                ) as e:
                    self.incidents += 1
                    log.warning(
                        "Stockfish failed on %s (attempt %d, %s: %s); restarting",
                        board.fen(),
                        attempt + 1,
                        type(e).__name__,
                        e,
                    )
                    self._kill()
                finally:
                    if watchdog is not None:
                        watchdog.cancel()
            raise StockfishFailedError(
                f"Stockfish failed {self.config.max_restarts_per_move + 1} times on {board.fen()}"
            )

    def analysis(self, board: chess.Board, limit: chess.engine.Limit | None = None):
        """A python-chess analysis handle (for infinite searches stopped by the caller)."""
        if self._engine is None:
            self._start()
        return self._engine.analysis(board, limit)

    def close(self) -> None:
        with self._lock:
            if self._engine is not None:
                try:
                    self._engine.quit()
                except Exception:  # noqa: BLE001 - fall back to killing it
                    self._kill()
                self._engine = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
