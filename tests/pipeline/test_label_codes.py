"""Code labelling: the Beam job adds codes and keeps everything else; readers pass them."""

from __future__ import annotations

import glob
import json
import os

import apache_beam as beam
import numpy as np
import pytest
import tensorflow as tf

from beam_jobs import code_labelling, readers, schema
from configs.data import REPO_ROOT
from pipeline import label_codes
from pipeline.inspect import iter_records
from tests.pipeline.conftest import single_dataset  # noqa: F401

PRETRAINED = str(REPO_ROOT / "pretrained" / "state_vqvae_cpu_small")


class StepLabeller:
    """Deterministic fake encoder: code j of step t is (sum(s_t) + a_t + j * t) % 64."""

    num_codebooks = 2
    source = "step-labeller"

    def load(self):
        return self

    def label(self, trajectories):
        out = []
        for obs, act, _ in trajectories:
            t = np.arange(len(act))
            base = obs.astype(np.int64).sum(-1) + act
            out.append(np.stack([(base + j * t) % 64 for j in range(2)], -1).astype(np.int32))
        return out


def _run(inputs, out_dir, labeller):
    with beam.Pipeline() as p:
        code_labelling.build_pipeline(p, inputs, str(out_dir), labeller, labeller.source, 64)


def _by_id(pattern):
    return {(t.game_id, t.color): t for t in map(schema.deserialize, iter_records(pattern))}


def _small_shard(raw, directory, split: str, count: int):
    """The first ``count`` records of the fixture dataset's validation split as one shard."""
    shard = directory / split / f"trajectories-00000-of-00001{schema.RECORD_SUFFIX}"
    shard.parent.mkdir(parents=True)
    records = list(iter_records(schema.shard_pattern(str(raw), "validation")))[:count]
    options = tf.io.TFRecordOptions(compression_type=schema.COMPRESSION)
    with tf.io.TFRecordWriter(str(shard), options) as w:
        for r in records:
            w.write(r)
    return shard


@pytest.fixture(scope="module")
def labelled(single_dataset, tmp_path_factory):  # noqa: F811
    raw, _ = single_dataset
    out = tmp_path_factory.mktemp("labelled")
    _run([schema.shard_pattern(str(raw), s) for s in schema.SPLITS], out, StepLabeller())
    return raw, out


def test_labelling_adds_codes_and_keeps_the_rest(labelled):
    raw, out = labelled
    for split in schema.SPLITS:
        before = _by_id(schema.shard_pattern(str(raw), split))
        after = _by_id(schema.shard_pattern(str(out), split))
        assert set(before) == set(after) and before
        for key, a in after.items():
            b = before[key]
            assert b.codes is None
            (expected,) = StepLabeller().label([(b.observations, b.actions, b.final_observation)])
            np.testing.assert_array_equal(a.codes, expected)
            assert a.codes_source == "step-labeller"
            np.testing.assert_array_equal(a.observations, b.observations)
            np.testing.assert_array_equal(a.actions, b.actions)
            np.testing.assert_array_equal(a.value_targets, b.value_targets)
            np.testing.assert_array_equal(a.final_observation, b.final_observation)
            assert a.meta == b.meta


def test_labelling_summary_counts_every_step(labelled):
    raw, out = labelled
    summary = json.loads((out / "labelling.json").read_text())
    trajs = _by_id(schema.shard_pattern(str(raw), "train"))
    assert summary["trajectories"]["train"] == len(trajs)
    assert summary["steps"]["train"] == sum(t.num_steps for t in trajs.values())
    total_steps = sum(summary["steps"].values())
    assert [sum(c["counts"]) for c in summary["codebooks"]] == [total_steps] * 2
    assert all(1.0 < c["perplexity"] <= 64.0 for c in summary["codebooks"])


def test_windows_carry_the_labelled_codes(labelled):
    _, out = labelled
    pattern = schema.shard_pattern(str(out), "train")
    trajs = {t.game_id + str(t.color): t for t in map(schema.deserialize, iter_records(pattern))}
    parsed = readers.trajectory_dataset(pattern, shuffle_files=False, repeat=False)
    checked = 0
    for traj in parsed.take(20).as_numpy_iterator():
        record = trajs[traj["game_id"].decode() + str(traj["color"])]
        start = max(0, int(traj["num_steps"]) - 4)  # windows run past the end
        window = readers.make_window(
            {k: tf.constant(v) for k, v in traj.items()}, 10, tf.constant(start), True, 2
        )
        codes = window["codes"].numpy()
        valid = window["policy_mask"].numpy() > 0
        np.testing.assert_array_equal(codes[valid], record.codes[start:])
        assert (codes[~valid] == 0).all() and (~valid).sum() == 6
        checked += 1
    assert checked == 20


def test_unlabelled_records_are_refused_by_code_windows(single_dataset):  # noqa: F811
    raw, _ = single_dataset
    dataset = readers.window_dataset(
        schema.shard_pattern(str(raw), "train"), 10, seed=0, repeat=False, num_codebooks=2
    )
    with pytest.raises(tf.errors.InvalidArgumentError, match="code-labelling"):
        next(iter(dataset))


def test_real_labeller_codes_equal_direct_encoding(single_dataset, tmp_path):  # noqa: F811
    from learners.state_vqvae.encoding import CodeLabeller

    raw, _ = single_dataset
    shard = _small_shard(raw, tmp_path / "in", "train", 6)
    label_codes.run(
        ["--checkpoint", PRETRAINED, "--records", str(shard), "--output_dir", str(tmp_path / "out")]
    )
    labeller = CodeLabeller(PRETRAINED, batch_size=256).load()
    out = _by_id(schema.shard_pattern(str(tmp_path / "out"), "validation"))
    assert len(out) == 6
    for traj in out.values():
        nxt = np.concatenate([traj.observations[1:], traj.final_observation[None]])
        direct = labeller.encode(traj.observations, traj.actions, nxt)
        np.testing.assert_array_equal(traj.codes, direct)
        assert traj.codes.shape == (traj.num_steps, 2) and traj.codes.max() < 64
        assert traj.codes_source.endswith(f"@{labeller.step}")
    # the same command again refuses to overwrite, naming the directory
    with pytest.raises(FileExistsError, match="out"):
        label_codes.run(
            [
                "--checkpoint",
                PRETRAINED,
                "--records",
                str(shard),
                "--output_dir",
                str(tmp_path / "out"),
            ]
        )


def test_bad_inputs_name_the_input(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing-here"):
        code_labelling.match_record_paths([str(tmp_path / "nothing-here-*.tfrecord.gz")])
    with pytest.raises(FileNotFoundError, match="no-model"):
        from learners.state_vqvae.encoding import CodeLabeller

        CodeLabeller(str(tmp_path / "no-model")).load()
    assert not glob.glob(os.path.join(tmp_path, "*"))


def test_program_labelling_node_labels_once_then_skips(single_dataset, tmp_path, caplog):  # noqa: F811
    import logging

    from configs import pipeline as pipeline_configs
    from pipeline import nodes
    from pipeline.stages import build_program

    raw, _ = single_dataset
    shard = _small_shard(raw, tmp_path / "in", "validation", 3)
    # the program puts the labeller between the stages and feeds its output onward
    config = pipeline_configs.get_config("cpu_small")
    config.workdir = str(tmp_path / "prog")
    program = build_program(config, ("labelling", "transition"))
    labeller = program.node("code_labeller")
    assert "code_labeller" in program.node("transition_learner").after
    assert labeller.kwargs["checkpoint"] == config.labelling.checkpoint
    out = str(tmp_path / "prog" / "labelled")
    kwargs = dict(checkpoint=PRETRAINED, records=[str(shard)], output_dir=out)
    nodes.code_labelling_node(None, **kwargs)
    first = (tmp_path / "prog" / "labelled" / "labelling.json").stat().st_mtime_ns
    assert len(_by_id(schema.shard_pattern(out, "validation"))) == 3
    with caplog.at_level(logging.INFO, logger="pipeline.nodes"):
        nodes.code_labelling_node(None, **kwargs)  # a restarted node: nothing to redo
    assert "nothing to do" in caplog.text
    assert (tmp_path / "prog" / "labelled" / "labelling.json").stat().st_mtime_ns == first
