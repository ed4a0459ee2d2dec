"""The step abstraction (``pipeline.steps``): done-checks, stage selection, dry runs,
``force``, how a step's output reaches its log and how failures are reported."""

from __future__ import annotations

import json
import logging
import os
import sys

import pytest

from pipeline import steps as st
from pipeline.program import JOB, SERVICE, NodeSpec, Program


def _track(calls: list, done: dict | None = None) -> list[st.Step]:
    """Three steps of stages a, b, c; ``done[name]`` is a step's done reason."""
    done = done or {}

    def make(stage, name):
        def call():
            calls.append(name)
            return f"{name} result"

        return st.Step(
            stage, name, f"does {name}", call=call, done=lambda: done.get(name), outputs=(name,)
        )

    return [make("a", "a"), make("b", "b-1"), make("b", "b-2"), make("c", "c")]


def test_done_steps_are_skipped_and_the_others_run_in_order(tmp_path):
    calls, lines = [], []
    track = _track(calls, {"b-1": "output complete"})
    ran = st.run_steps(track, str(tmp_path / "logs"), out=lines.append)
    assert ran == calls == ["a", "b-2", "c"]
    assert "[2/4] b-1: skipped (output complete)" in lines
    assert "[1/4] a: does a (log {}) ...".format(tmp_path / "logs" / "a.log") in lines
    assert any(line.startswith("[4/4] c: c result in ") for line in lines)


def test_stages_select_steps_in_track_order_and_unknown_names_are_an_error():
    track = _track([])
    chosen = st.select(track, ["c", "b"], ("a", "b", "c"))
    assert [s.name for s in chosen] == ["b-1", "b-2", "c"]
    assert st.select(track, None, ("a", "b", "c")) == track
    with pytest.raises(
        st.StepError, match=r"unknown stage\(s\) \['nope'\]; known: \['a', 'b', 'c'\]"
    ):
        st.select(track, ["a", "nope"], ("a", "b", "c"))
    assert st.parse_stages(" c, a ,") == ["c", "a"] and st.parse_stages("") is None


def test_dry_run_lists_every_step_runs_nothing_and_creates_nothing(tmp_path):
    calls, lines = [], []
    track = _track(calls, {"c": "has c"})
    track[0].command = [sys.executable, "-m", "some.module", "--flag=1 2"]
    logs = tmp_path / "logs"
    assert st.run_steps(track, str(logs), dry_run=True, out=lines.append) == []
    assert calls == [] and not logs.exists()
    assert lines[1:] == [
        "# [1/4] a: does a",
        f"{sys.executable} -m some.module '--flag=1 2'",
        "# [2/4] b-1: does b-1",
        "# [3/4] b-2: does b-2",
        "# [4/4] c: skipped (has c)",
    ]


def test_force_reruns_done_steps_but_not_steps_with_nothing_to_run(tmp_path):
    calls = []
    track = _track(calls, {name: "complete" for name in ("a", "b-1", "b-2", "c")})
    track.append(st.Step("d", "d", done=lambda: "given as input"))
    assert st.run_steps(track, str(tmp_path), out=lambda s: None) == []
    lines = []
    ran = st.run_steps(track, str(tmp_path), force=True, out=lines.append)
    assert ran == calls == ["a", "b-1", "b-2", "c"]
    assert "[5/5] d: skipped (given as input)" in lines


def test_before_require_and_prepare_run_in_order(tmp_path):
    events = []
    step = st.Step(
        "a",
        "a",
        call=lambda: events.append("call"),
        done=lambda: events.append("done"),
        require=lambda: events.append("require"),
        prepare=lambda: events.append("prepare"),
    )
    st.run_steps([step], str(tmp_path), out=lambda s: None, before=lambda s, d: events.append(d))
    assert events == [False, "done", "require", "prepare", "call"]

    def missing():
        raise st.StepError("stage a: no input x")

    step = st.Step("a", "a", call=lambda: events.append("ran"), require=missing)
    with pytest.raises(st.StepError, match="no input x"):
        st.run_steps([step], str(tmp_path), out=lambda s: None)
    assert "ran" not in events


def test_a_call_step_writes_its_output_and_logging_to_its_log(tmp_path, capsys):
    def call():
        print("printed line")
        print("error line", file=sys.stderr)
        logging.getLogger("some.module").info("info record")
        return "3 things"

    log = str(tmp_path / "a.log")
    step = st.Step("a", "a", "does a", call=call)
    assert st.execute(step, log) == "3 things"
    text = open(log).read()
    assert "printed line" in text and "error line" in text and "info record" in text
    assert "=== " in text and "does a" in text
    captured = capsys.readouterr()
    assert "printed line" not in captured.out and "error line" not in captured.err
    assert logging.getLogger().level == logging.WARNING  # restored (pytest's default)
    assert st.execute(step, log, echo=True) == "3 things"
    assert "printed line" in capsys.readouterr().out


def test_failures_name_the_step_and_its_log(tmp_path):
    def boom():
        raise ValueError("bad value 7")

    log = str(tmp_path / "x.log")
    with pytest.raises(st.StepFailed) as e:
        st.execute(st.Step("x", "x", call=boom), log)
    assert e.value.stage == "x" and e.value.log == log
    assert "stage 'x' failed with ValueError: bad value 7" in str(e.value)
    assert "Traceback" in open(log).read() and "Traceback" in str(e.value)  # the log's tail

    code = "import sys; print('about to fail'); sys.exit(5)"
    with pytest.raises(st.StepFailed) as e:
        st.execute(st.Step("y", "y", command=[sys.executable, "-c", code]), str(tmp_path / "y.log"))
    assert e.value.returncode == 5 and "exit code 5" in str(e.value)
    assert "about to fail" in str(e.value)

    def bad_input():
        raise st.StepError("--pgn 'x' matches no files")

    with pytest.raises(st.StepError) as e:  # bad input passes through unwrapped
        st.execute(st.Step("z", "z", call=bad_input), log)
    assert type(e.value) is st.StepError and str(e.value) == "--pgn 'x' matches no files"

    def interrupted():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        st.execute(st.Step("z", "z", call=interrupted), log)


def test_read_json_and_learner_done(tmp_path):
    assert st.read_json(str(tmp_path / "missing.json")) is None
    (tmp_path / "bad.json").write_text("{not json")
    assert st.read_json(str(tmp_path / "bad.json")) is None
    (tmp_path / "good.json").write_text(json.dumps({"a": 1}))
    assert st.read_json(str(tmp_path / "good.json")) == {"a": 1}
    run = tmp_path / "run"
    assert st.learner_done(str(run), 10) is None
    os.makedirs(run / "checkpoints" / "8")
    assert st.learner_done(str(run), 10) is None
    os.makedirs(run / "checkpoints" / "12")
    assert st.learner_done(str(run), 10) == "checkpoint at step 12 >= 10"


def test_program_call_fails_unless_every_job_node_is_done(tmp_path, monkeypatch):
    program = Program(
        "p",
        (
            NodeSpec("server", "m:f", role=SERVICE),
            NodeSpec("learner", "m:g", role=JOB),
        ),
        str(tmp_path),
    )
    status = {"server": {"status": "stopped"}, "learner": {"status": "done"}}
    monkeypatch.setattr("pipeline.launchers.launch", lambda prog, launcher, **kw: status)
    assert st.program_call(lambda: program)() == status
    status["learner"] = {"status": "failed", "restarts": 3}
    with pytest.raises(RuntimeError, match="job node.*learner.*failed.*logs in"):
        st.program_call(lambda: program)()
