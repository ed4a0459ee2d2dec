"""Transition learner: path layouts by hand, learning on a fixed batch, exact resume."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from configs import transition as transition_configs
from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs
from learners.transition import paths
from learners.transition.learner import TransitionLearner
from tests.conftest import random_game_boards


def tiny_config(path: str, m: int = 3):
    c = transition_configs.make(path, "cpu_small")
    c.model.update(
        hidden=16,
        bottleneck=8,
        action_blocks=1,
        code_blocks=1,
        pred_blocks=1,
        head_hidden=16,
        codebook_size=4,
    )
    c.unroll_steps = m
    c.batch_size = 8
    c.log_every = 5
    c.checkpoint_every = 5
    c.eval_every = 1000
    c.optim.learning_rate = 3e-3
    return c


def real_windows(batch: int, m: int, seed: int = 0, num_codebooks: int = 2, k: int = 4):
    """Windows of consecutive positions from seeded random games (player view)."""
    rng = np.random.default_rng(seed)
    boards = [b.copy() for b in random_game_boards(4, seed=seed, max_plies=80)]
    obs = np.stack([chess_obs.encode_observation(b) for b in boards])
    acts = np.array([chess_actions.legal_action_indices(b)[0] for b in boards])
    starts = rng.integers(0, len(boards) - m, size=batch)
    idx = starts[:, None] + np.arange(m)[None, :]
    return {
        "observation": obs[idx],
        "action": acts[idx].astype(np.int32),
        "policy_mask": np.ones((batch, m), np.float32),
        "reward": np.zeros((batch, m), np.float32),
        "value_target": np.where(rng.random((batch, 1)) < 0.5, 1.0, -1.0)
        .repeat(m, 1)
        .astype(np.float32),
        "codes": rng.integers(0, k, size=(batch, m, num_codebooks)).astype(np.int32),
    }


def test_step_kinds():
    assert paths.step_kinds("vq_hybrid", 2) == ("action", "code", "action", "code")
    assert paths.step_kinds("vq_pure", 3) == ("action", "code", "code")
    assert paths.step_kinds("muzero_two_player", 2) == ("action", "action")
    with pytest.raises(ValueError, match="unknown planning path"):
        paths.step_kinds("alphazero", 2)


def test_hybrid_path_batch_layout_by_hand():
    w = real_windows(2, 2)
    w["reward"][:, -1] = [1.0, -1.0]
    p = paths.path_batch(w, "vq_hybrid", 2)
    np.testing.assert_array_equal(p["actions"][:, 0::2], w["action"])
    np.testing.assert_array_equal(p["actions"][:, 1::2], 0)
    np.testing.assert_array_equal(p["codes"][:, 1::2], w["codes"])
    np.testing.assert_array_equal(p["policy_mask"], [[1, 0, 1, 0]] * 2)
    np.testing.assert_array_equal(p["reward_targets"], [[0, 0, 0, 1], [0, 0, 0, -1]])
    np.testing.assert_array_equal(p["observation"], w["observation"][:, 0])
    pure = paths.path_batch(w, "vq_pure", 2)
    np.testing.assert_array_equal(pure["codes"][:, 1], w["codes"][:, 0])
    del w["codes"]
    with pytest.raises(ValueError, match="needs 'codes'"):
        paths.path_batch(w, "vq_hybrid", 2)


@pytest.mark.parametrize("path", paths.PATHS)
def test_each_variant_learns_a_fixed_batch(path):
    config = tiny_config(path)
    learner = TransitionLearner(config)
    window = real_windows(8, config.unroll_steps, num_codebooks=config.model.num_codebooks or 2)
    state = learner.init(window)
    batch = learner.to_path_batch(window)
    first = None
    for _ in range(40):
        state, metrics = learner.train_step(state, batch)
        first = float(metrics["loss"]) if first is None else first
    assert float(metrics["loss"]) < 0.6 * first
    assert float(metrics["policy_top1"]) >= 0.5  # chance is ~1/4672
    if paths.uses_codes(path):
        assert "code_accuracy" in metrics


def test_resume_matches_uninterrupted(tmp_path):
    config = tiny_config("vq_hybrid")
    windows = [real_windows(8, config.unroll_steps, seed=i % 3) for i in range(10)]

    def make_iterator(start):
        return iter(windows[start:])

    straight = TransitionLearner(config).train(
        make_iterator, str(tmp_path / "a"), 10, tensorboard=False
    )
    TransitionLearner(config).train(make_iterator, str(tmp_path / "b"), 5, tensorboard=False)
    resumed = TransitionLearner(config).train(
        make_iterator, str(tmp_path / "b"), 10, tensorboard=False
    )
    assert int(resumed.step) == 10
    for a, b in zip(
        jax.tree_util.tree_leaves(straight.params),
        jax.tree_util.tree_leaves(resumed.params),
        strict=True,
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    assert (tmp_path / "b" / "metrics.jsonl").exists()


def test_configs_parse():
    for name in (
        "vq_hybrid_cpu_small",
        "muzero_single_player_paper",
        "vq_pure_paper",
        "muzero_two_player_paper600k",
    ):
        c = transition_configs.get_config(name)
        assert c.path in paths.PATHS
    assert transition_configs.get_config("vq_pure_paper").num_steps == 400_000
    assert transition_configs.get_config("muzero_two_player_paper600k").num_steps == 600_000
    with pytest.raises(ValueError):
        transition_configs.get_config("vq_hybrid_huge")


def test_warmup_ramps_the_learning_rate_then_decays():
    c = tiny_config("muzero_two_player")
    c.optim.update(learning_rate=1e-3, warmup_steps=10, decay_steps=100, decay_rate=0.5)
    schedule = TransitionLearner(c).schedule
    assert float(schedule(0)) == 0.0
    np.testing.assert_allclose(float(schedule(5)), 5e-4, rtol=1e-6)
    np.testing.assert_allclose(float(schedule(10)), 1e-3, rtol=1e-6)
    np.testing.assert_allclose(float(schedule(110)), 5e-4, rtol=1e-5)  # decay after warm-up
    c.optim.warmup_steps = 0
    np.testing.assert_allclose(float(TransitionLearner(c).schedule(0)), 1e-3, rtol=1e-6)
    trunk = transition_configs.get_config("vq_hybrid_cpu_trunk")
    assert trunk.optim.warmup_steps > 0 and trunk.data.end_fraction > 0


def test_pretrained_modules_stay_frozen_then_train_slowly():
    c = tiny_config("muzero_two_player")
    c.optim.update(pretrained_modules="repr_in,heads", freeze_pretrained_steps=2)
    c.optim.pretrained_lr_scale = 0.1
    learner = TransitionLearner(c)
    window = real_windows(8, 3, num_codebooks=1)
    state = learner.init(window)
    batch = learner.to_path_batch(window)

    def moved(a, b):
        return {
            k: any(
                not np.allclose(x, y)
                for x, y in zip(
                    jax.tree_util.tree_leaves(a[k]), jax.tree_util.tree_leaves(b[k]), strict=True
                )
            )
            for k in a
        }

    start = state.params
    for _ in range(2):
        state, _ = learner.train_step(state, batch)
    changed = moved(start, state.params)
    assert not changed["repr_in"] and not changed["heads"]
    assert changed["action_stack"] and changed["action_in"]  # the new modules learn
    frozen_end = state.params
    state, _ = learner.train_step(state, batch)
    assert moved(frozen_end, state.params)["repr_in"]  # trains after the freeze
    assert float(learner.pretrained_schedule(2)) == pytest.approx(0.1 * c.optim.learning_rate)


def test_pretrained_modules_can_name_one_head():
    """``heads/value_out`` freezes that head alone: the reward head beside it, which
    a trunk never trains, learns from the first step."""
    c = tiny_config("muzero_two_player")
    c.optim.update(pretrained_modules="heads/value_out,repr_in", freeze_pretrained_steps=5)
    learner = TransitionLearner(c)
    window = real_windows(8, 3, num_codebooks=1)
    window["reward"][:, 0] = 1.0
    state = learner.init(window)
    start = state.params
    state, _ = learner.train_step(state, learner.to_path_batch(window))
    state, _ = learner.train_step(state, learner.to_path_batch(window))

    def same(a, b):
        return all(
            np.allclose(x, y)
            for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True)
        )

    assert same(start["heads"]["value_out"], state.params["heads"]["value_out"])
    assert same(start["repr_in"], state.params["repr_in"])
    assert not same(start["heads"]["reward_out"], state.params["heads"]["reward_out"])
    assert not same(start["heads"]["value_hidden"], state.params["heads"]["value_hidden"])


def test_sigterm_saves_and_stops_and_budget_counts_across_resumes(tmp_path):
    import json
    import os
    import signal

    from learners.common import budget as budget_lib

    config = tiny_config("muzero_single_player")
    config.checkpoint_every = 100  # only the final save can write step 3
    windows = [real_windows(8, 3, seed=i) for i in range(10)]
    for w in windows:
        w.pop("codes")

    def make_iterator(start):
        for i, w in enumerate(windows[start:], start):
            if i == 2 and start == 0:  # the scheduler preempts the learner
                os.kill(os.getpid(), signal.SIGTERM)
            yield w

    learner = TransitionLearner(config)
    state = learner.train(make_iterator, str(tmp_path), num_steps=8, tensorboard=False)
    stopped = int(state.step)  # the prefetch thread hit SIGTERM fetching batch 3
    assert 1 <= stopped <= 3
    assert sorted(os.listdir(tmp_path / "checkpoints")) == [str(stopped)]
    budget = json.loads((tmp_path / "budget.json").read_text())
    assert budget["clock"] == "wall" and 0.0 < budget["seconds_by_step"][str(stopped)] < 600
    # resumed: the budget continues from the restored step's count
    now = [1000.0]
    (tmp_path / "budget.json").write_text(
        json.dumps({"clock": "wall", "seconds_by_step": {str(stopped): 40.0}})
    )
    b = budget_lib.TrainingBudget(str(tmp_path), "wall", stopped, clock_fn=lambda: now[0])
    now[0] += 2.0
    assert b.used() == 42.0
    b.record(stopped + 1)
    saved = json.loads((tmp_path / "budget.json").read_text())["seconds_by_step"]
    assert saved == {str(stopped): 40.0, str(stopped + 1): 42.0}
    assert budget_lib.TrainingBudget(str(tmp_path), "wall", 0).used() < 1.0  # fresh run
    (tmp_path / "budget.json").write_text(
        json.dumps({"clock": "wall", "seconds_by_step": {str(stopped): 1e6}})
    )
    config.max_train_seconds = 1e5  # already spent: stops after one more step
    state = TransitionLearner(config).train(make_iterator, str(tmp_path), 8, tensorboard=False)
    assert int(state.step) == stopped + 1
    with pytest.raises(ValueError, match="budget_clock"):
        budget_lib.TrainingBudget(str(tmp_path), "cpu", 0)


def muzero_windows(n: int = 10) -> list[dict]:
    """``n`` window batches [8, 3] without codes (the MuZero paths' data)."""
    windows = [real_windows(8, 3, seed=i) for i in range(n)]
    for w in windows:
        w.pop("codes")
    return windows


class RecordingIterator:
    """Windows from ``start`` on; records whether it was closed."""

    def __init__(self, windows, start):
        self._it = iter(windows[start:])
        self.start = start
        self.closed = False

    def __iter__(self):
        return self

    def __next__(self):
        return next(self._it)

    def close(self):
        self.closed = True


def test_resume_asks_for_one_iterator_from_the_restored_step_and_closes_it(tmp_path):
    config = tiny_config("muzero_single_player")
    windows = muzero_windows()
    made = []

    def make_iterator(start):
        made.append(RecordingIterator(windows, start))
        return made[-1]

    learner = TransitionLearner(config)
    learner.train(make_iterator, str(tmp_path), 5, tensorboard=False)
    state = learner.train(make_iterator, str(tmp_path), 8, tensorboard=False)
    assert int(state.step) == 8
    assert [(it.start, it.closed) for it in made] == [(0, True), (5, True)]


def test_a_stop_request_saves_and_stops(tmp_path):
    config = tiny_config("muzero_single_player")
    config.checkpoint_every = 100
    windows = muzero_windows()
    steps = []

    def make_iterator(start):
        for i, w in enumerate(windows[start:], start):
            steps.append(i)
            yield w

    lines = []
    state = TransitionLearner(config).train(
        make_iterator,
        str(tmp_path),
        8,
        tensorboard=False,
        should_stop=lambda: len(steps) >= 3,
        log_fn=lines.append,
    )
    stopped = int(state.step)
    assert 1 <= stopped <= 3 and f"stop requested: saving step {stopped} and stopping" in lines
    assert os.listdir(tmp_path / "checkpoints") == [str(stopped)]


def test_a_corrupt_newest_step_falls_back_to_the_previous_one(tmp_path):
    from tests.checkpoint_damage import damage_step

    config = tiny_config("muzero_single_player")
    config.checkpoint_every = 2
    windows = muzero_windows()
    make = lambda start: iter(windows[start:])  # noqa: E731
    straight = TransitionLearner(config).train(make, str(tmp_path / "a"), 6, tensorboard=False)
    TransitionLearner(config).train(make, str(tmp_path / "b"), 4, tensorboard=False)
    damage_step(str(tmp_path / "b" / "checkpoints" / "4"), "garble")
    lines = []
    resumed = TransitionLearner(config).train(
        make, str(tmp_path / "b"), 6, tensorboard=False, log_fn=lines.append
    )
    assert any("checkpoint step 4" in ln and "falling back to step 2" in ln for ln in lines)
    assert "resumed from step 2" in lines and int(resumed.step) == 6
    for a, b in zip(
        jax.tree_util.tree_leaves(straight.params),
        jax.tree_util.tree_leaves(resumed.params),
        strict=True,
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_negative_moves_are_the_policys_best_other_moves_and_the_reward_step():
    from learners.transition import losses

    logits = jnp.array([[0.0, 5.0, 3.0, 4.0, -1.0], [9.0, 1.0, 2.0, 0.0, 8.0]])
    np.testing.assert_array_equal(
        losses._negative_actions(logits, jnp.array([1, 4]), 2), [[3, 2], [0, 2]]
    )
    assert losses._reward_index(paths.step_kinds("vq_hybrid", 3)) == 2  # after the code
    assert losses._reward_index(paths.step_kinds("vq_pure", 3)) == 1
    assert losses._reward_index(paths.step_kinds("muzero_two_player", 3)) == 1


@pytest.mark.parametrize("path", ["muzero_two_player"])
def test_negative_moves_teach_the_reward_head_which_move_pays(path):
    """Every window's first move pays 1 (as in a mate-in-one example). Without the
    negative-move term the head learns that the position pays, whatever is played;
    with it, the played move's reward stands above the other moves'."""
    from learners.transition import losses

    window = real_windows(8, 3, num_codebooks=2)
    window["reward"][:, 0] = 1.0
    gap, others = {}, {}
    for negatives in (0, 4):
        config = tiny_config(path)
        config.loss.negative_moves = negatives
        config.optim.learning_rate = 1e-2
        learner = TransitionLearner(config)
        state = learner.init(window)
        batch = learner.to_path_batch(window)
        for _ in range(200):
            state, metrics = learner.train_step(state, batch)
        outs = losses.unroll(learner.network, state.params, batch, learner.kinds, negatives=4)
        others[negatives] = float(np.mean(outs[0]["negative_rewards"]))
        played = float(np.mean(outs[losses._reward_index(learner.kinds)]["reward"]))
        gap[negatives] = played - others[negatives]
    assert others[0] > 0.5  # the failure: every move "pays"
    assert gap[4] > 0.4 and gap[4] > gap[0] + 0.3
    assert float(metrics["paying_move_reward_top"]) >= 0.75
    assert float(metrics["paying_windows"]) == 1.0
