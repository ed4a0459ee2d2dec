import numpy as np
import pytest
import tensorflow as tf

from beam_jobs import readers, schema


def _parsed(out, view_index=0):
    ds = readers.trajectory_dataset(schema.shard_pattern(str(out), "*"))
    return next(iter(ds.skip(view_index).take(1)))


@pytest.mark.parametrize("dataset", ["single_dataset", "two_dataset"])
def test_window_padding_rules(dataset, request):
    out, _ = request.getfixturevalue(dataset)
    traj = _parsed(out)
    t = int(traj["num_steps"])
    w = {k: v.numpy() for k, v in readers.make_window(traj, 10, tf.constant(t - 3)).items()}
    np.testing.assert_array_equal(w["policy_mask"], [1, 1, 1] + [0] * 7)
    np.testing.assert_array_equal(w["action"][:3], traj["actions"].numpy()[-3:])
    assert ((w["action"] >= 0) & (w["action"] < readers.NUM_ACTIONS)).all()
    np.testing.assert_array_equal(
        w["observation"][3:], np.repeat(traj["final_observation"].numpy()[None], 7, 0)
    )
    assert w["reward"][2] == traj["rewards"].numpy()[-1] and (w["reward"][3:] == 0).all()
    final = traj["value_targets"].numpy()[-1]
    if int(traj["color"]) >= 0:
        assert (w["value_target"][2:] == final).all()
    else:
        np.testing.assert_array_equal(w["value_target"][2:], final * np.array([1, -1] * 4))
    assert w["legal_mask"][3:].all()
    counts = traj["legal_counts"].numpy()
    if not traj["legal_stored"]:  # the two-player fixture dataset omits them
        counts = schema.rebuild_legal_actions(traj["observations"].numpy())[0]
    for i in range(3):
        assert w["legal_mask"][i].sum() == counts[t - 3 + i]
        assert w["legal_mask"][i][w["action"][i]]


def test_window_dataset_shapes_and_packing(single_dataset):
    out, _ = single_dataset
    pattern = schema.shard_pattern(str(out), "train")
    dense = readers.window_dataset(pattern, 10, seed=3)
    element = next(iter(dense))
    spec = readers.window_signature(10, packed=False)
    assert set(element) == set(spec)
    for key, value in element.items():
        assert value.shape == spec[key].shape and value.dtype == spec[key].dtype
    traj = next(iter(readers.trajectory_dataset(pattern)))
    start = tf.constant(int(traj["num_steps"]) - 4)
    a = readers.make_window(traj, 10, start, packed=True)
    b = readers.make_window(traj, 10, start, packed=False)
    assert a["legal_bits"].shape == (10, readers.PACKED_ACTIONS)
    unpacked = np.unpackbits(a["legal_bits"].numpy(), axis=-1).astype(bool)
    np.testing.assert_array_equal(unpacked, b["legal_mask"].numpy())


def test_windows_start_anywhere(single_dataset):
    out, _ = single_dataset
    ds = readers.window_dataset(schema.shard_pattern(str(out), "train"), 10, seed=1)
    padded = [float(w["policy_mask"].numpy().sum()) for w in ds.take(300)]
    assert min(padded) < 10 and max(padded) == 10  # some windows run past the end


def test_end_fraction_oversamples_game_ends(single_dataset):
    out, _ = single_dataset
    pattern = schema.shard_pattern(str(out), "train")

    def share_with_end(end_fraction):
        ds = readers.window_dataset(pattern, 10, seed=2, end_fraction=end_fraction)
        # A window holds the game's last step iff it is padded past the end, or
        # (start = T - 10) ends on it; padding is what the window shows.
        return np.mean([w["policy_mask"].numpy()[-1] == 0 for w in ds.take(400)])

    uniform, half, ends = share_with_end(0.0), share_with_end(0.5), share_with_end(1.0)
    assert ends > 0.8  # start ~ U[T - 10, T): padded unless start = T - 10
    assert uniform + 0.2 < half < ends
    with pytest.raises(ValueError, match="end_fraction"):
        readers.window_dataset(pattern, 10, end_fraction=1.5)


def test_mix_weights_give_each_glob_its_share(single_dataset, two_dataset):
    single = schema.shard_pattern(str(single_dataset[0]), "train")
    two = schema.shard_pattern(str(two_dataset[0]), "train")
    mixed = readers._mixed_trajectories(f"{single},{two}", [0.8, 0.2], 5, None, True, None)
    colors = np.array([int(t["color"]) for t in mixed.take(600)])
    assert abs(np.mean(colors == -1) - 0.2) < 0.06  # two-view trajectories have color -1
    ds = readers.window_dataset(f"{single},{two}", 10, seed=1, mix_weights=[0.5, 0.5])
    assert next(iter(ds))["observation"].shape == (10, schema.OBSERVATION_SIZE)
    with pytest.raises(ValueError, match="one weight per glob"):
        readers.window_dataset(f"{single},{two}", 10, mix_weights=[1.0])
    with pytest.raises(ValueError, match="repeat"):
        readers.window_dataset(f"{single},{two}", 10, repeat=False, mix_weights=[1.0, 1.0])


def test_seeded_window_streams_repeat_exactly(single_dataset):
    out, _ = single_dataset
    pattern = schema.shard_pattern(str(out), "*")  # every shard: a parallel interleave

    def draw(seed):
        ds = readers.window_dataset(pattern, 10, seed=seed, repeat=False, shuffle_buffer=64)
        return [(w["observation"].tobytes(), w["action"].tobytes()) for w in ds.as_numpy_iterator()]

    first, again, other = draw(4), draw(4), draw(5)
    assert len(first) > 10 and first == again  # same files, records and window starts
    assert sorted(first) != sorted(other)  # another seed draws other starts


def test_transitions(single_dataset):
    out, _ = single_dataset
    pattern = schema.shard_pattern(str(out), "train")
    traj = next(iter(readers.trajectory_dataset(pattern)))
    t = int(traj["num_steps"])
    rows = list(readers.transition_dataset(pattern, shuffle_buffer=0, repeat=False).take(t))
    obs = traj["observations"].numpy()
    for i, row in enumerate(rows):
        np.testing.assert_array_equal(row["observation"].numpy(), obs[i])
        expected_next = obs[i + 1] if i + 1 < t else traj["final_observation"].numpy()
        np.testing.assert_array_equal(row["next_observation"].numpy(), expected_next)
        assert bool(row["next_is_terminal"]) == (i == t - 1)


def test_comma_separated_globs_match_like_a_list(single_dataset):
    out, _ = single_dataset
    train, valid = (schema.shard_pattern(str(out), s) for s in ("train", "validation"))
    both = readers.matching_files(f"{train},{valid}")
    assert both == readers.matching_files([train, valid])
    assert len(both) == len(readers.matching_files(train)) + len(readers.matching_files(valid))
    with pytest.raises(FileNotFoundError, match="nowhere"):
        readers.matching_files(f"{out}/nowhere-*,{out}/none-*")
