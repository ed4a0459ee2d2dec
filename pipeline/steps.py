"""Steps: the one way a stage of a track (chess, maze) runs.

A track is a declared list of ``Step``s (``pipeline.chess_steps``,
``pipeline.maze_steps``); ``run_steps`` runs the chosen ones in order. A step
names its stage, what it reads and writes, a done-check (a reason to skip, or
None) and how it runs, one of:

* ``call``: a Python function run in this process, its stdout, stderr and
  logging appended to ``LOGS/NAME.log``; a Reverb program (replay server,
  feeders, learner through ``pipeline.launchers``) is such a call
  (``program_call``);
* ``command`` alone: a module with no function entry, run as a subprocess in the
  repository root, its output appended to the log;
* neither: nothing to run (its done-check says why).

``command`` of a ``call`` step is the equivalent shell command, printed by
``--dry_run``. A step that is done is skipped (``force`` runs it anyway, unless
it has nothing to run). Bad input raises ``StepError`` (its message is the
error line); a failing step raises ``StepFailed`` naming the step and its log.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import shlex
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Sequence

from runstore.runs import latest_step

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LOG_TAIL_LINES = 20
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


class StepError(Exception):
    """Bad input of a step: one message."""


class StepFailed(StepError):
    """A step that ran and failed (non-zero exit status or an exception)."""

    def __init__(self, step: str, log: str, detail: str, returncode: int | None = None):
        self.stage, self.log, self.detail, self.returncode = step, log, detail, returncode
        tail = tail_lines(log, LOG_TAIL_LINES)
        super().__init__(
            f"stage {step!r} failed with {detail}; its output is in {log}"
            + (f"\n--- last lines of {log} ---\n{tail}" if tail else "")
        )


def read_json(path: str):
    """The JSON value in ``path``, or None when it is missing or unreadable."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def learner_done(workdir: str, num_steps: int) -> str | None:
    """The done-check of a learner stage: its latest checkpoint reached ``num_steps``."""
    step = latest_step(workdir)
    if step is not None and step >= num_steps:
        return f"checkpoint at step {step} >= {num_steps}"
    return None


def _never() -> None:
    return None


@dataclasses.dataclass
class Step:
    """One unit of a track: ``stage`` is its stage name (``baselines`` has one
    step per model); ``name`` names its log, ``LOGS/NAME.log``."""

    stage: str
    name: str
    what: str = ""  # one line: what it does (printed when it starts)
    call: Callable[[], str | None] | None = None  # returns a result line, or None
    command: Sequence[str] | None = None
    done: Callable[[], str | None] = _never
    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    require: Callable[[], None] | None = None  # raises StepError when inputs are missing
    prepare: Callable[[], None] | None = None  # run just before the step

    @property
    def runnable(self) -> bool:
        return self.call is not None or self.command is not None


def select(steps: Sequence[Step], stages: Sequence[str] | None, known: Sequence[str]) -> list:
    """The steps of ``stages`` (all when None), in track order; StepError naming
    any stage not in ``known``."""
    if stages is None:
        return list(steps)
    unknown = [s for s in stages if s not in known]
    if unknown:
        raise StepError(f"unknown stage(s) {unknown}; known: {list(known)}")
    return [s for s in steps if s.stage in stages]


def parse_stages(text: str | None) -> list[str] | None:
    """``a,b`` -> ["a", "b"]; None or empty -> None (every stage)."""
    stages = [s.strip() for s in (text or "").split(",") if s.strip()]
    return stages or None


# ---------------------------------------------------------------- output


def tail_lines(path: str, lines: int) -> str:
    try:
        with open(path, errors="replace") as f:
            return "".join(f.readlines()[-lines:]).rstrip("\n")
    except OSError:
        return ""


class _Tee:
    def __init__(self, *streams):
        self.streams = streams

    def write(self, text: str) -> int:
        for s in self.streams:
            s.write(text)
        return len(text)

    def flush(self) -> None:
        for s in self.streams:
            s.flush()

    def isatty(self) -> bool:
        return False


@contextlib.contextmanager
def output_to(log_path: str, echo: bool = False):
    """Within the block stdout, stderr and INFO+ logging go to ``log_path`` (also
    to the terminal with ``echo``); the terminal's log handlers keep their level."""
    root = logging.getLogger()
    with open(log_path, "a", buffering=1) as log:
        stream = _Tee(log, sys.stdout) if echo else log
        handler = logging.StreamHandler(stream)
        handler.setFormatter(logging.Formatter(LOG_FORMAT))
        level, levels = root.level, [(h, h.level) for h in root.handlers]
        for h, h_level in levels:
            h.setLevel(max(h_level, level))
        root.addHandler(handler)
        root.setLevel(min(level, logging.INFO) if level else logging.INFO)
        try:
            with contextlib.redirect_stdout(stream), contextlib.redirect_stderr(stream):
                yield
        finally:
            root.removeHandler(handler)
            root.setLevel(level)
            for h, h_level in levels:
                h.setLevel(h_level)


def run_command(name: str, argv: Sequence[str], log_path: str, echo: bool = False) -> int:
    """Runs ``argv`` in the repository root, appending its output to ``log_path``
    (and to stdout with ``echo``); returns the exit status."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(log_path, "a", buffering=1) as log:
        log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(argv)}\n")
        proc = subprocess.Popen(
            list(argv),
            cwd=REPO_ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            errors="replace",
        )
        try:
            for line in proc.stdout:
                log.write(line)
                if echo:
                    print(f"[{name}] {line}", end="", flush=True)
            return proc.wait()
        except BaseException:
            proc.terminate()
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
            raise


def execute(step: Step, log_path: str, echo: bool = False) -> str | None:
    """Runs one step (``call`` in process, else ``command`` as a subprocess);
    returns its result line. StepError passes through; any other failure is
    ``StepFailed``. Ctrl-C and SIGTERM (``KeyboardInterrupt``) pass through."""
    if step.call is None:
        rc = run_command(step.name, step.command, log_path, echo)
        if rc != 0:
            raise StepFailed(step.name, log_path, f"exit code {rc}", rc)
        return None
    with open(log_path, "a") as log:
        header = shlex.join(step.command) if step.command else step.what
        log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {header}\n")
    try:
        with output_to(log_path, echo):
            try:
                return step.call()
            except Exception:
                traceback.print_exc()
                raise
    except StepError:
        raise
    except Exception as e:
        raise StepFailed(step.name, log_path, f"{type(e).__name__}: {e}") from e


# ---------------------------------------------------------------- programs


def program_call(build: Callable[[], object], launcher: str = "local", **kwargs) -> Callable:
    """A step's ``call`` that launches the program ``build()`` returns (a
    ``pipeline.program.Program``) and raises RuntimeError unless every job node
    ended ``done``; returns the per-node status."""

    def call():
        from pipeline.launchers import launch
        from pipeline.program import JOB

        program = build()
        status = launch(program, launcher, **kwargs)
        jobs = {n.name: status.get(n.name) for n in program.nodes if n.role == JOB}
        failed = {k: v for k, v in jobs.items() if (v or {}).get("status") != "done"}
        if failed:
            logs = os.path.join(program.workdir, "logs")
            raise RuntimeError(
                f"program {program.name}: job node(s) {failed} did not finish; logs in {logs}"
            )
        return status

    return call


# ---------------------------------------------------------------- running

Execute = Callable[[Step, str], object]


def _print(line: str) -> None:
    print(line, flush=True)


def run_steps(
    steps: Sequence[Step],
    logs: str,
    *,
    dry_run: bool = False,
    force: bool = False,
    echo: bool = False,
    out: Callable[[str], None] = _print,
    before: Callable[[Step, bool], None] | None = None,
    runner: Execute | None = None,
) -> list[str]:
    """Runs ``steps`` in order, skipping those that are done (unless ``force``);
    returns the names of the steps that ran. ``dry_run`` prints each step (its
    command, or whether it would be skipped) and creates nothing. ``before(step,
    dry_run)`` runs ahead of each step's done-check; ``runner(step, log_path)``
    replaces ``execute`` (tests)."""
    runner = runner or (lambda step, log: execute(step, log, echo))
    if dry_run:
        out(f"# commands run in {REPO_ROOT}; logs in {logs}/STEP.log")
    else:
        os.makedirs(logs, exist_ok=True)
    ran = []
    for i, step in enumerate(steps, 1):
        label = f"[{i}/{len(steps)}] {step.name}"
        if before:
            before(step, dry_run)
        done = None if (force and step.runnable) else step.done()
        if dry_run:
            out(f"# {label}: " + (f"skipped ({done})" if done else step.what))
            if step.command:
                out(shlex.join(step.command))
            continue
        if done:
            out(f"{label}: skipped ({done})")
            continue
        if step.require:
            step.require()
        if step.prepare:
            step.prepare()
        log = os.path.join(logs, f"{step.name}.log")
        out(f"{label}: {step.what} (log {log}) ...")
        t0 = time.time()
        result = runner(step, log)
        what = result if isinstance(result, str) else "done"
        out(f"{label}: {what} in {time.time() - t0:.1f} s")
        ran.append(step.name)
    return ran
