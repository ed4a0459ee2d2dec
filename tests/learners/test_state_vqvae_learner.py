"""State VQVAE learner: a few steps run, and an interrupted run resumes exactly."""

import json

import jax
import numpy as np
import pytest

from configs import state_vqvae as configs
from evaluators import vqvae_report
from learners.state_vqvae import data as data_lib
from learners.state_vqvae.learner import StateVQVAELearner, restore_state

PGN = """
[Event "t"]
[Result "*"]

1. e4 e5 2. Nf3 Nc6 3. Bb5 a6 4. Ba4 Nf6 5. O-O Be7 6. Re1 b5 7. Bb3 d6 8. c3 O-O
9. h3 Nb8 10. d4 Nbd7 11. c4 c6 12. cxb5 axb5 13. Nc3 Bb7 14. Bg5 b4 15. Nb1 h6
16. Bh4 c5 17. dxe5 Nxe4 18. Bxe7 Qxe7 19. exd6 Qf6 20. Nbd2 Nxd6 *

[Event "t2"]
[Result "*"]

1. d4 d5 2. c4 e6 3. Nc3 Nf6 4. cxd5 exd5 5. Bg5 c6 6. e3 Bf5 7. Qf3 Bg6 8. Bxf6 Qxf6
9. Qxf6 gxf6 10. Kd2 Nd7 11. Nf3 f5 12. Ne5 Nxe5 13. dxe5 O-O-O 14. f4 *
"""


def tiny_config():
    c = configs.get_config("cpu_small")
    c.batch_size = 16
    c.model.num_blocks = 1
    c.model.hidden = 16
    c.model.bottleneck = 8
    c.model.latent_channels = 4
    c.model.field_head_hidden = 16
    c.vq.num_codes = 8
    c.vq.code_dim = 8
    c.checkpoint_every = 3
    c.log_every = 2
    c.eval_every = 3
    c.usage_window = 4
    c.tensorboard = False
    c.prefetch = 2
    return c


@pytest.fixture(scope="module")
def transitions():
    return data_lib.pgn_string_transitions(PGN)


def test_transitions_single_player_view(transitions):
    # 40 + 27 plies -> 39 + 26 transitions; s_{t+1} has the same side to move.
    assert len(transitions) == 39 + 26
    np.testing.assert_array_equal(transitions.obs[:, 71], transitions.next_obs[:, 71])
    # After 1. e4 e5 White's e-pawn is on e4 and Black's on e5 (White frame).
    assert transitions.next_obs[0, 28] == 1 and transitions.next_obs[0, 36] == 7


def test_adapt_batch():
    batch = {"o": np.zeros((2, 72)), "a": np.ones(2), "n": np.zeros((2, 72)), "m": np.ones(2)}
    out = data_lib.adapt_batch(batch, {"obs": "o", "action": "a", "next_obs": "n", "mask": "m"})
    assert set(out) == {"obs", "action", "next_obs", "mask"}
    assert out["obs"].dtype == np.int32


def _run(learner, transitions, workdir, num_steps, validate=True):
    c = learner.config
    return learner.train(
        lambda start: data_lib.random_batches(transitions, c.batch_size, c.seed, start),
        workdir,
        num_steps=num_steps,
        make_valid_batches=(
            (lambda: data_lib.sequential_batches(transitions.slice(40), 32)) if validate else None
        ),
        log_fn=None,
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory, transitions):
    """A straight 6-step run and a 3 + restart + 3 run (one learner: one compile)."""
    root = tmp_path_factory.mktemp("runs")
    learner = StateVQVAELearner(tiny_config())
    straight = _run(learner, transitions, str(root / "a"), 6)
    _run(learner, transitions, str(root / "b"), 3, validate=False)  # "crash" after step 3
    resumed = _run(learner, transitions, str(root / "b"), 6, validate=False)
    return root, learner, straight, resumed


def test_resume_matches_uninterrupted(runs):
    root, learner, straight, resumed = runs
    assert int(straight.step) == int(resumed.step) == 6
    for a, b in zip(
        jax.tree_util.tree_leaves((straight.params, straight.vq_state, straight.opt_state)),
        jax.tree_util.tree_leaves((resumed.params, resumed.vq_state, resumed.opt_state)),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # The checkpoint restores into a fresh learner, and metrics were logged.
    _, restored = restore_state(learner.config, str(root / "a" / "checkpoints"))
    assert int(restored.step) == 6
    lines = (root / "a" / "metrics.jsonl").read_text().splitlines()
    assert any('"valid/exact_match"' in line for line in lines)
    assert any('"train/usage_0"' in line for line in lines)


def test_training_reduces_loss(runs, transitions):
    _, learner, _, _ = runs
    it = data_lib.random_batches(transitions, learner.config.batch_size, 0)
    state = learner.init(next(it))
    losses = []
    for _ in range(30):
        state, m = learner.train_step(state, next(it))
        losses.append(float(m["loss"]))
    assert np.mean(losses[-5:]) < np.mean(losses[:5])


def test_report_from_pgn(runs, transitions, tmp_path):
    root, learner, _, _ = runs
    pgn = tmp_path / "g.pgn"
    pgn.write_text(PGN)
    out = tmp_path / "report"
    vqvae_report.main(
        [
            "--checkpoint",
            str(root / "a"),
            "--pgn",
            str(pgn),
            "--out",
            str(out),
            "--reply-samples",
            "10",
            "--batch-size",
            "32",
        ]
    )
    report = json.loads((out / "report.json").read_text())
    assert report["num_transitions"] == len(transitions)
    assert report["step"] == 6
    assert 0.0 <= report["exact_match"] <= report["board_match"] <= 1.0
    assert len(report["codebooks"]) == learner.config.vq.num_codebooks
    assert report["reply_samples"] == 10
    assert 0.0 <= report["reply_determined"] <= report["decoded_is_legal_reply"] <= 1.0
    assert (out / "per_square_accuracy.png").exists() and (out / "code_usage.png").exists()


def test_learning_rate_drops_multiply_at_their_steps():
    from learners.state_vqvae.learner import learning_rate_schedule, parse_drops

    c = tiny_config()
    c.optim.learning_rate = 1e-3
    c.optim.decay_steps = 100_000
    c.optim.drops = "20:0.5,10:0.2"
    schedule = learning_rate_schedule(c)
    for step, expected in [(0, 1e-3), (9, 1e-3), (10, 2e-4), (19, 2e-4), (20, 1e-4), (500, 1e-4)]:
        assert float(schedule(step)) == pytest.approx(expected, rel=1e-5)
    c.optim.drops = ""
    assert float(learning_rate_schedule(c)(50)) == pytest.approx(1e-3)
    for bad in ("10", "x:0.5", "10:0", "-1:0.5"):
        with pytest.raises(ValueError, match="optim.drops"):
            parse_drops(bad)


def test_a_stop_request_saves_and_stops_and_closes_the_data(transitions, tmp_path):
    """What the program's learner node passes (``ctx.should_stop``): the loop saves the
    step it reached and stops; the batch source is closed (its threads end)."""
    import os

    from learners.common.loop import MappedIterator

    c = tiny_config()
    c.checkpoint_every = 100  # only the stop's save writes a checkpoint
    learner = StateVQVAELearner(c)
    trained, closed, lines = [], [], []

    class Source:
        def __init__(self, start):
            self._batches = data_lib.random_batches(transitions, c.batch_size, c.seed, start)

        def __iter__(self):
            return self

        def __next__(self):
            return next(self._batches)

        def close(self):
            closed.append(True)

    original = learner.train_step
    learner.train_step = lambda state, batch: (trained.append(1), original(state, batch))[1]
    state = learner.train(
        lambda start: MappedIterator(Source(start), lambda b: b),
        str(tmp_path),
        num_steps=50,
        log_fn=lines.append,
        should_stop=lambda: len(trained) >= 3,
    )
    assert int(state.step) == 3 and "stop requested: saving step 3 and stopping" in lines
    assert os.listdir(tmp_path / "checkpoints") == ["3"]
    assert closed == [True]
    _, restored = restore_state(c, str(tmp_path / "checkpoints"))
    assert int(restored.step) == 3
