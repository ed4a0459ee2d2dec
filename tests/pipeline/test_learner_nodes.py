"""The learner nodes honour the program's stop signal: they save the step they reached,
stop, and close their Reverb iterator (here a stand-in for it)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from pipeline import nodes
from tests.learners.test_transition import muzero_windows


class FakeContext:
    """A node context whose stop signal is set after ``stop_after`` batches."""

    name = "learner"

    def __init__(self, stop_after: int):
        self.stop_after = stop_after
        self.served = 0

    def should_stop(self) -> bool:
        return self.served >= self.stop_after


class FakeReverb:
    """Window batches [B, L, ...] as the replay iterator yields them; counts and closes."""

    def __init__(self, ctx: FakeContext, windows: list[dict]):
        self.ctx, self.windows, self.closed = ctx, windows, False

    def __iter__(self):
        return self

    def __next__(self):
        if self.closed:
            raise StopIteration
        self.ctx.served += 1
        return self.windows[self.ctx.served % len(self.windows)]

    def close(self):
        self.closed = True


@pytest.fixture()
def fake_reverb(monkeypatch):
    made = []

    def reverb_iterator(ctx, replay, batch_size, data=None):
        windows = muzero_windows(4)
        for w in windows:
            w["observation"] = np.asarray(w["observation"], np.int32)
        made.append(FakeReverb(ctx, windows))
        return made[-1]

    monkeypatch.setattr(nodes, "reverb_iterator", reverb_iterator)
    return made


TINY_VQVAE = {
    "batch_size": 16,
    "checkpoint_every": 1000,
    "log_every": 1,
    "eval_every": 1000,
    "tensorboard": False,
    "prefetch": 2,
    "model": {"num_blocks": 1, "hidden": 16, "bottleneck": 8},
    "vq": {"num_codes": 8, "code_dim": 8},
}


def test_state_vqvae_node_stops_on_the_stop_signal(tmp_path, fake_reverb):
    ctx = FakeContext(stop_after=3)
    nodes.state_vqvae_learner_node(
        ctx, str(tmp_path), "replay", overrides=TINY_VQVAE, num_steps=1000
    )
    steps = [int(s) for s in os.listdir(tmp_path / "checkpoints")]
    assert len(steps) == 1 and 1 <= steps[0] < 1000  # the stop's save, far before the end
    assert [it.closed for it in fake_reverb] == [True]


def test_transition_node_stops_on_the_stop_signal(tmp_path, fake_reverb):
    ctx = FakeContext(stop_after=3)
    overrides = {
        "unroll_steps": 3,
        "batch_size": 8,
        "checkpoint_every": 1000,
        "tensorboard": False,
        "model": {"hidden": 16, "bottleneck": 8, "action_blocks": 1, "head_hidden": 16},
    }
    nodes.transition_learner_node(ctx, str(tmp_path), "replay", overrides=overrides, num_steps=1000)
    steps = [int(s) for s in os.listdir(tmp_path / "checkpoints")]
    assert len(steps) == 1 and 1 <= steps[0] < 1000
    assert [it.closed for it in fake_reverb] == [True]
