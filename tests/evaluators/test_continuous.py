"""Continuous evaluation writes a TensorBoard dashboard; a real browser shows it."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from evaluators.continuous import (
    ContinuousEvalConfig,
    ContinuousEvaluator,
    image_is_blank,
    list_checkpoints,
)


def fake_run(tmp_path):
    ckpt = tmp_path / "checkpoints"
    for step in (100, 200):
        (ckpt / str(step)).mkdir(parents=True)
    (ckpt / "300.orbax-checkpoint-tmp-1").mkdir()  # unfinished: ignored
    return ckpt


def make_evaluator(tmp_path, ckpt):
    config = ContinuousEvalConfig(
        checkpoint_dir=str(ckpt),
        logdir=str(tmp_path / "eval"),
        agent_template="random,seed={step}",
        opponents=("random,seed=9",),
        games_per_opponent=2,
        max_plies=30,
    )
    return ContinuousEvaluator(config)


def scalars_in(logdir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(logdir, size_guidance={"tensors": 0})
    acc.Reload()
    return acc


def test_evaluates_each_checkpoint_once_and_writes_summaries(tmp_path):
    ckpt = fake_run(tmp_path)
    assert list_checkpoints(str(ckpt)) == [100, 200]
    evaluator = make_evaluator(tmp_path, ckpt)
    assert evaluator.run_once() == [100, 200]
    evaluator.close()
    again = make_evaluator(tmp_path, ckpt)  # restarted evaluator: nothing to redo
    assert again.run_once() == []
    (ckpt / "300").mkdir()
    assert again.run_once() == [300]
    again.close()
    acc = scalars_in(str(tmp_path / "eval"))
    tags = acc.Tags()["tensors"]
    assert "eval/random_seed_9/score" in tags and "eval/sample_game_pgn" in tags
    assert "plots/scores" in tags
    steps = [e.step for e in acc.Tensors("eval/random_seed_9/draw_rate")]
    assert steps == [100, 200, 300]
    # Every game hits the 30-ply cap or ends earlier: rates add up to 1.
    for step in (100, 200, 300):
        rates = [
            acc.Tensors(f"eval/random_seed_9/{k}_rate")[[100, 200, 300].index(step)]
            for k in ("win", "draw", "loss")
        ]
        import tensorflow as tf

        assert sum(float(tf.make_ndarray(r.tensor_proto)) for r in rates) == pytest.approx(1.0)


def test_a_checkpoint_deleted_before_its_evaluation_is_skipped(tmp_path, monkeypatch):
    ckpt = fake_run(tmp_path)
    config = ContinuousEvalConfig(
        checkpoint_dir=str(ckpt),
        logdir=str(tmp_path / "eval"),
        agent_template="imitation,checkpoint={checkpoint}",
        opponents=("random",),
        games_per_opponent=1,
        max_plies=4,
    )
    evaluator = ContinuousEvaluator(config)
    monkeypatch.setattr(evaluator, "pending", lambda: [150])  # listed, then deleted
    assert evaluator.run_once() == [150] and evaluator.evaluated == []
    monkeypatch.setattr(evaluator, "pending", lambda: [100])  # there, but no checkpoint
    with pytest.raises(Exception):  # noqa: B017 - whatever loading a bad folder raises
        evaluator.run_once()
    evaluator.close()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (make setup installs it)")
        pytest.skip("chromium not installed")
    return path


@pytest.mark.slow
def test_dashboard_renders_in_headless_chromium(tmp_path):
    browser = chromium()
    ckpt = fake_run(tmp_path)
    evaluator = make_evaluator(tmp_path, ckpt)
    evaluator.run_once()
    evaluator.close()
    port = free_port()
    tb = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tensorboard.main",
            "--logdir",
            str(tmp_path / "eval"),
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.time() + 90
        while True:
            try:
                tags = urllib.request.urlopen(f"{url}/data/plugin/scalars/tags", timeout=2).read()
                break
            except OSError:
                if time.time() > deadline or tb.poll() is not None:
                    raise AssertionError("TensorBoard did not come up") from None
                time.sleep(0.5)
        assert b"eval/random_seed_9/score" in tags
        shot = tmp_path / "dashboard.png"
        flags = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'chrome-profile'}",
            "--window-size=1280,900",
            "--virtual-time-budget=20000",
            "--hide-scrollbars",
        ]
        subprocess.run(
            [browser, *flags, f"--screenshot={shot}", f"{url}/#timeseries"],
            check=True,
            timeout=120,
            capture_output=True,
        )
        assert shot.exists() and not image_is_blank(str(shot))
        dom = subprocess.run(
            [browser, *flags, "--dump-dom", f"{url}/#timeseries"],
            check=True,
            timeout=120,
            capture_output=True,
            text=True,
        ).stdout
        assert "TensorBoard" in dom and "draw_rate" in dom  # the scalar cards rendered
    finally:
        tb.terminate()
        tb.wait(10)
