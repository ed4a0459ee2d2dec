"""The state-VQVAE stage end to end on fixture records, with a killed Reverb server."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from configs import pipeline as pipeline_configs
from pipeline.launchers.local import LocalLauncher
from pipeline.stages import build_program
from tests.beam_jobs.conftest import single_dataset  # noqa: F401 - pytest fixture


@pytest.mark.slow
def test_vqvae_stage_survives_replay_server_kill(tmp_path, single_dataset):  # noqa: F811
    records_dir, _ = single_dataset
    config = pipeline_configs.get_config("cpu_small")
    config.workdir = str(tmp_path / "run")
    config.train_records = str(records_dir / "train" / "*.tfrecord.gz")
    config.valid_records = None
    config.num_feeders = 1
    config.replay_min_size = 10  # items of 4 windows
    config.windows_per_item = 4
    config.replay_checkpoint_every_s = 1.0
    config.state_vqvae.num_steps = 40
    config.state_vqvae.overrides = {
        "batch_size": 16,
        "checkpoint_every": 10,
        "log_every": 5,
        "eval_every": 1000,
        "tensorboard": False,
        "model": {"num_blocks": 1, "hidden": 16, "bottleneck": 8},
        "vq": {"num_codes": 8, "code_dim": 8},
    }
    program = build_program(config, ("state_vqvae",))
    launcher = LocalLauncher(program, poll_s=0.1)
    replay_ckpt = os.path.join(config.workdir, "vqvae", "replay_ckpt")
    learner_ckpt = os.path.join(config.workdir, "state_vqvae", "checkpoints")
    killed = {}

    def kill_replay_after_first_checkpoints():
        deadline = time.time() + 300
        while time.time() < deadline:
            pid = launcher.registry.get("pid.vqvae_replay")
            has_replay_ckpt = os.path.isdir(replay_ckpt) and os.listdir(replay_ckpt)
            has_learner_ckpt = os.path.isdir(learner_ckpt) and any(
                d.isdigit() for d in os.listdir(learner_ckpt)
            )
            if pid and has_replay_ckpt and has_learner_ckpt:
                time.sleep(1.5)  # let one more table checkpoint land
                os.kill(pid, signal.SIGKILL)
                killed["pid"] = pid
                return
            time.sleep(0.1)

    killer = threading.Thread(target=kill_replay_after_first_checkpoints, daemon=True)
    killer.start()
    status = launcher.run()
    killer.join(1)
    assert killed, "the replay server was never killed"
    assert status["vqvae_replay"]["restarts"] >= 1
    assert status["state_vqvae_learner"]["status"] == "done"
    assert launcher.registry.get("vqvae_replay.restored_size") > 0  # tables came back
    steps = sorted(int(d) for d in os.listdir(learner_ckpt) if d.isdigit())
    assert steps[-1] == 40
    log_text = open(os.path.join(config.workdir, "logs", "vqvae_replay.log")).read()
    assert "restored with 0 items" in log_text and "starting (attempt 1)" in log_text
