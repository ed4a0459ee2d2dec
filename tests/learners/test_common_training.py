"""The shared resumable loop (learners.common.training) on a toy state and step."""

import json
import os

import flax.struct
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

import learners.common.budget as budget_lib
from learners.common.summary import read_jsonl
from learners.common.training import interval_usage, run_training, timing_note


@flax.struct.dataclass
class ToyState:
    step: jax.Array
    w: jax.Array  # float32 [3]


def toy_config(**kw):
    c = ml_collections.ConfigDict(
        dict(
            num_steps=7,
            log_every=3,
            eval_every=4,
            checkpoint_every=2,
            keep_checkpoints=10,
            tensorboard=False,
            prefetch=2,
            usage_window=6,
            max_train_seconds=0.0,
            budget_clock="wall",
            peak_flops=0.0,
        )
    )
    c.update(kw)
    return c


def batches(start):
    """Batch of step s (0-based): x float32 [2, 3] depending only on s."""
    s = start
    while True:
        rng = np.random.default_rng(s)
        yield {"x": rng.normal(size=(2, 3)).astype(np.float32)}
        s += 1


DUMMY = {"x": np.zeros((1, 3), np.float32)}  # what init builds the state from


def init(batch):
    return ToyState(step=jnp.array(0, jnp.int32), w=jnp.zeros(batch["x"].shape[1:], jnp.float32))


@jax.jit
def train_step(state, batch):
    x = batch["x"]
    w = 0.9 * state.w + 0.1 * jnp.mean(x, 0) + 0.01 * jnp.sin(state.step.astype(jnp.float32))
    metrics = {
        "loss": jnp.sum(w**2),
        "counts": (x > 0).astype(jnp.float32)[:1],  # [1, 3]
        "hits": jnp.sum(x > 0).astype(jnp.int32),
    }
    return ToyState(step=state.step + 1, w=w), metrics


def run(config, workdir, num_steps=None, lines=None, evaluate=True, **kw):
    usage = interval_usage(config)

    def interval_scalars(m, sums):
        usage.add(sums["counts"])
        return {"usage": float(usage.fraction_used()[0]), "hits_sum": float(sums["hits"])}

    return run_training(
        config,
        init,
        train_step,
        batches,
        workdir,
        num_steps,
        (lambda: [None]) if evaluate else None,
        None if lines is None else lines.append,
        prepare=lambda b: {"x": jnp.asarray(b["x"])},
        sum_keys=("counts", "hits", "absent"),
        interval_scalars=interval_scalars,
        format_log=lambda step, s, el: f"step {step} loss {s['loss']:.4f} {timing_note(s, el)}",
        evaluate=lambda st, valid: {"w0": float(st.w[0]), "passes": float(len(valid))},
        format_eval=lambda step, v: f"valid step {step}: w0 {v['w0']:.4f}",
        samples_per_step=2,
        dummy_batch=DUMMY,
        **kw,
    )


def test_resume_equals_uninterrupted(tmp_path):
    c = toy_config()
    straight = run(c, str(tmp_path / "a"))
    lines = []
    run(c, str(tmp_path / "b"), num_steps=3, evaluate=False)  # "crash" after step 3
    resumed = run(c, str(tmp_path / "b"), lines=lines)
    assert int(straight.step) == int(resumed.step) == 7
    np.testing.assert_array_equal(np.asarray(straight.w), np.asarray(resumed.w))
    assert lines[0] == "resumed from step 3"
    # No workdir: same result, nothing written.
    no_dir = run(c, None)
    np.testing.assert_array_equal(np.asarray(no_dir.w), np.asarray(straight.w))
    # Nothing left to train: the restored state comes back unchanged.
    again = run(c, str(tmp_path / "a"))
    np.testing.assert_array_equal(np.asarray(again.w), np.asarray(straight.w))


def test_checkpoint_steps_and_config_snapshot(tmp_path):
    c = toy_config(prefetch=0)
    run(c, str(tmp_path / "a"))
    steps = sorted(int(s) for s in os.listdir(tmp_path / "a" / "checkpoints"))
    assert steps == [2, 4, 6, 7]  # every checkpoint_every steps + the final one
    assert json.loads((tmp_path / "a" / "config.json").read_text())["log_every"] == 3
    run(c, str(tmp_path / "b"), config_snapshot={"full": True})
    assert json.loads((tmp_path / "b" / "config.json").read_text()) == {"full": True}


def test_log_and_eval_cadence_and_scalars(tmp_path):
    c = toy_config()
    lines = []
    run(c, str(tmp_path / "a"), lines=lines)
    train = [ln.split()[1] for ln in lines if ln.startswith("step ")]
    valid = [ln.split()[2] for ln in lines if ln.startswith("valid step ")]
    assert train == ["3", "6", "7"] and valid == ["4:", "7:"]
    assert all("steps/s" in ln and "wait" in ln for ln in lines if ln.startswith("step "))
    recs = read_jsonl(str(tmp_path / "a" / "metrics.jsonl"))
    tr = [r for r in recs if "train/loss" in r]
    va = [r for r in recs if "valid/w0" in r]
    assert [r["step"] for r in tr] == [3, 6, 7] and [r["step"] for r in va] == [4, 7]
    assert all(r["valid/passes"] == 1.0 for r in va)  # one make_valid_batches() per eval
    assert list(tr[0]) == [
        "step",
        "train/hits",  # the jitted step returns its dict with sorted keys
        "train/loss",
        "train/usage",
        "train/hits_sum",
        "train/steps_per_sec",
        "train/data_wait_fraction",
        "train/samples_per_sec",
    ]  # non-scalar metrics (counts) only through interval_scalars
    assert 0.0 <= tr[0]["train/data_wait_fraction"] <= 1.0
    np.testing.assert_allclose(tr[0]["train/samples_per_sec"], 2 * tr[0]["train/steps_per_sec"])
    # hits summed over each interval: steps 1-3, 4-6, 7.
    per_step = [int(np.sum(next(batches(s))["x"] > 0)) for s in range(7)]
    sums = [sum(per_step[0:3]), sum(per_step[3:6]), per_step[6]]
    assert [r["train/hits_sum"] for r in tr] == sums
    assert [r["train/hits"] for r in tr] == [per_step[2], per_step[5], per_step[6]]


def test_fresh_start_hook_and_silence(tmp_path):
    c = toy_config(num_steps=2, eval_every=100)

    def bump(state):
        return state.replace(w=state.w + 1.0)

    bumped = run(c, str(tmp_path / "a"), on_fresh_start=bump)
    plain = run(c, None)
    assert not np.array_equal(np.asarray(bumped.w), np.asarray(plain.w))
    # A resumed run does not call it again.
    c4 = toy_config(num_steps=4, eval_every=100)
    calls = []
    run(c4, str(tmp_path / "a"), on_fresh_start=lambda s: calls.append(1) or s)
    assert calls == []


def test_iterator_error_propagates_and_closes(tmp_path):
    c = toy_config(prefetch=2)

    def short(start):
        yield from (next(batches(s)) for s in range(start, start + 2))

    with pytest.raises(StopIteration):
        run_training(
            c, init, train_step, short, str(tmp_path / "a"), log_fn=None, dummy_batch=DUMMY
        )
    # The checkpointer was closed: a new run on the same workdir starts cleanly.
    assert int(run(c, str(tmp_path / "a")).step) == 7


def test_validation_batches_need_an_evaluate_hook():
    with pytest.raises(ValueError, match="evaluate"):
        run_training(
            toy_config(), init, train_step, batches, None, 2, lambda: [], None, dummy_batch=DUMMY
        )


def test_summary_writer_images_check_their_arrays(tmp_path):
    from learners.common.summary import SummaryWriter

    writer = SummaryWriter(str(tmp_path), tensorboard=False)
    writer.images(
        0, {"ok": np.zeros((4, 5, 3), np.uint8), "batch": np.zeros((2, 4, 5, 1), np.uint8)}
    )
    with pytest.raises(ValueError, match="'floaty'"):
        writer.images(0, {"floaty": np.zeros((4, 5, 3), np.float32)})
    with pytest.raises(ValueError, match="'flat'"):
        writer.images(0, {"flat": np.zeros((4, 5), np.uint8)})
    writer.close()


def test_budget_stops_saves_and_carries_across_resumes(tmp_path, monkeypatch):
    now = [0.0]

    @jax.jit
    def step(state, batch):
        return train_step(state, batch)

    def ticking(state, batch):
        now[0] += 10.0  # each step costs 10 "seconds" of the fake wall clock
        return step(state, batch)

    c = toy_config(num_steps=100, eval_every=1000, max_train_seconds=35.0, budget_clock="wall")
    lines = []
    monkeypatch.setitem(budget_lib.CLOCKS, "wall", lambda: now[0])
    state = run_training(
        c, init, ticking, batches, str(tmp_path), log_fn=lines.append, dummy_batch=DUMMY
    )
    assert int(state.step) == 4  # 40 s > 35 s after the 4th step
    assert any("budget of 35s reached at step 4" in ln for ln in lines)
    saved = json.loads((tmp_path / "budget.json").read_text())
    assert saved["seconds_by_step"]["4"] == 40.0
    assert 4 in [int(s) for s in os.listdir(tmp_path / "checkpoints")]
    # Resumed, the count goes on from 40 s: one more step and it stops again.
    c.max_train_seconds = 45.0
    again = run_training(c, init, ticking, batches, str(tmp_path), log_fn=None, dummy_batch=DUMMY)
    assert int(again.step) == 5


def test_sigterm_saves_and_stops(tmp_path):
    import signal

    def term_at_three(state, batch):
        new, metrics = train_step(state, batch)
        if int(new.step) == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return new, metrics

    c = toy_config(num_steps=100, eval_every=1000, checkpoint_every=50)
    lines = []
    before = signal.getsignal(signal.SIGTERM)
    state = run_training(
        c, init, term_at_three, batches, str(tmp_path), log_fn=lines.append, dummy_batch=DUMMY
    )
    assert int(state.step) == 3 and "SIGTERM: saving step 3 and stopping" in lines
    assert sorted(int(s) for s in os.listdir(tmp_path / "checkpoints")) == [3]
    assert signal.getsignal(signal.SIGTERM) is before  # the previous handler is given back


def test_flops_scalars(tmp_path):
    c = toy_config(num_steps=3, eval_every=1000, peak_flops=1e9)
    run(c, str(tmp_path), flops_per_step=5e8)
    rec = [r for r in read_jsonl(str(tmp_path / "metrics.jsonl")) if "train/loss" in r][0]
    np.testing.assert_allclose(rec["train/flops_per_sec"], 5e8 * rec["train/steps_per_sec"])
    np.testing.assert_allclose(rec["train/flop_utilisation"], rec["train/flops_per_sec"] / 1e9)


@pytest.mark.parametrize("how", ["truncate", "garble", "empty_metadata"])
def test_a_corrupt_newest_step_is_named_set_aside_and_the_previous_one_resumed(tmp_path, how):
    from tests.checkpoint_damage import damage_step

    c = toy_config(num_steps=4, eval_every=100, checkpoint_every=2)
    straight = run(c, str(tmp_path / "straight"), num_steps=6)
    work = tmp_path / "run"
    run(c, str(work))  # steps 2 and 4 saved
    damage_step(str(work / "checkpoints" / "4"), how)
    lines = []
    state = run(c, str(work), num_steps=6, lines=lines)
    bad = str(work / "checkpoints" / "4")
    named = [ln for ln in lines if f"checkpoint step 4 ({bad}) is unreadable" in ln]
    assert len(named) == 1 and named[0].endswith("falling back to step 2"), lines
    assert f"moved unreadable checkpoint step 4 to {work / 'unreadable_checkpoints' / '4'}" in lines
    assert "resumed from step 2" in lines
    # Steps 3..6 trained again from step 2: the same as a run never interrupted.
    assert int(state.step) == 6
    np.testing.assert_array_equal(np.asarray(state.w), np.asarray(straight.w))
    assert sorted(int(s) for s in os.listdir(work / "checkpoints")) == [2, 4, 6]
    assert os.listdir(work / "unreadable_checkpoints") == ["4"]


def test_no_readable_step_is_an_error_naming_the_step_and_moves_nothing(tmp_path):
    from runstore.checkpoints import UnreadableCheckpointError
    from tests.checkpoint_damage import damage_step

    c = toy_config(num_steps=2, eval_every=100, checkpoint_every=2)
    run(c, str(tmp_path))
    damage_step(str(tmp_path / "checkpoints" / "2"), "truncate")
    with pytest.raises(UnreadableCheckpointError, match=r"checkpoint step 2 \(.*/checkpoints/2\)"):
        run(c, str(tmp_path), num_steps=4)
    assert os.listdir(tmp_path / "checkpoints") == ["2"]  # not set aside: nothing older reads
    assert not (tmp_path / "unreadable_checkpoints").exists()
