"""Configs: the data root (``configs/paths.py``) and the defaults every learner reads."""

from __future__ import annotations

import os

import pytest

from configs import data, ladder, maze_vq, paths, pipeline, state_vqvae, transition, trunk
from configs.loading import load_config


def _strings(tree, prefix=""):
    """``(dotted key, value)`` of every string (also inside lists) of a config dict."""
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            yield from _strings(value, name + ".")
        elif isinstance(value, str):
            yield name, value
        elif isinstance(value, list):
            yield from ((f"{name}[{i}]", v) for i, v in enumerate(value) if isinstance(v, str))


def test_data_root_default_is_data_in_the_checkout(monkeypatch):
    monkeypatch.delenv(paths.ENV_VAR, raising=False)
    assert paths.data_root() == str(paths.REPO_ROOT / "data")
    monkeypatch.setenv(paths.ENV_VAR, "")
    assert paths.data_root() == str(paths.REPO_ROOT / "data")
    assert paths.chess_corpus("valid-000.pgn.xz") == os.path.join(
        paths.REPO_ROOT, "data", "chess", "valid-000.pgn.xz"
    )
    assert "default" in paths.describe()


def test_data_root_from_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path))
    assert paths.data_root() == str(tmp_path)
    assert paths.data_path("cache", "x") == str(tmp_path / "cache" / "x")
    assert str(tmp_path) in paths.describe() and paths.ENV_VAR in paths.describe()
    # relative: from the checkout's root, whatever the working directory
    monkeypatch.setenv(paths.ENV_VAR, "../shared/data")
    monkeypatch.chdir(tmp_path)
    assert paths.data_root() == os.path.normpath(paths.REPO_ROOT / ".." / "shared" / "data")


def test_data_root_that_is_a_file_is_an_error_naming_the_variable(monkeypatch, tmp_path):
    (tmp_path / "f").write_text("")
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path / "f"))
    with pytest.raises(ValueError, match=f"{paths.ENV_VAR}=.*not a directory"):
        paths.data_root()
    with pytest.raises(ValueError, match=paths.ENV_VAR):
        trunk.get_config("cpu_6x64")


def test_every_data_path_of_the_configs_is_under_the_data_root(monkeypatch, tmp_path):
    monkeypatch.setenv(paths.ENV_VAR, str(tmp_path))
    configs = {
        "trunk": trunk.get_config("cpu_6x64"),
        "transition": transition.get_config("vq_hybrid_cpu_small"),
        "transition_two": transition.get_config("muzero_two_player_paper"),
        "pipeline": pipeline.get_config("cpu_small"),
        "state_vqvae": state_vqvae.get_config("cpu_small"),
        "data": data.get_config(),
        "ladder": ladder.get_config(),
    }
    fields = {
        "trunk": ["data.train_pgn", "data.valid_pgn", "data.valid_fics_pgn"],
        "transition": ["data.train_records", "data.valid_records"],
        "transition_two": ["data.train_records", "data.valid_records"],
        "pipeline": ["train_records", "valid_records"],
        "state_vqvae": ["data.train_pgn", "data.valid_pgn", "data.cache_dir"],
        "data": ["job.output_dir", "windows.train_records", "windows.validation_records"],
        "ladder": ["book.pgn[0]"],
    }
    for name, config in configs.items():
        values = dict(_strings(config.to_dict()))
        for field in fields[name]:
            for path in values[field].split(","):
                assert path.startswith(str(tmp_path) + os.sep), (name, field, path)
        for field, value in values.items():  # absolute paths: the checkout or the root
            if os.path.isabs(value):
                assert value.startswith((str(paths.REPO_ROOT) + os.sep, str(tmp_path))), (
                    name,
                    field,
                    value,
                )
            assert not value.startswith(".."), (name, field, value)
    assert configs["trunk"].data.train_pgn.split(",") == [
        str(tmp_path / "chess" / f"train-00{i}.pgn.xz") for i in range(4)
    ]
    assert configs["transition_two"].data.train_records == str(
        tmp_path / "chess" / "two" / "train" / "trajectories-*.tfrecord.gz"
    )


LOOP_FIELDS = ("prefetch", "max_train_seconds", "budget_clock", "usage_window", "log_every")
NO_CODES = ("prefetch", "max_train_seconds", "budget_clock", "log_every")  # no usage window


@pytest.mark.parametrize(
    "spec, fields",
    [
        ("configs/trunk.py:tiny", NO_CODES + ("peak_flops", "log_flops")),
        ("configs/state_vqvae.py:cpu_small", LOOP_FIELDS + ("init_from",)),
        ("configs/state_vqvae.py:paper_factorised", LOOP_FIELDS + ("action_loss_weight",)),
        ("configs/frame_vqvae.py:paper", LOOP_FIELDS),
        ("configs/maze_baselines.py:geco25_cpu_small", NO_CODES),
        ("configs/transition.py:vq_pure_cpu_small", ("max_train_seconds", "budget_clock")),
    ],
)
def test_learner_configs_define_the_fields_their_loops_read(spec, fields):
    config = load_config(spec)
    missing = [f for f in fields if f not in config]
    assert not missing, (spec, missing)
    assert config.budget_clock in ("wall", "process")
    assert "grad_clip" in config.optim


def test_maze_vq_blocks_define_the_training_loop_fields():
    for variant in maze_vq.VARIANTS:
        config = maze_vq.get_config(variant)
        for block in (config.state, config.prior):
            for field in LOOP_FIELDS:
                assert field in block, (variant, field)


def test_old_state_vqvae_snapshots_get_the_fields_they_lack():
    from learners.state_vqvae.encoding import SNAPSHOT_DEFAULTS, resolve_checkpoint

    run = os.path.join(paths.REPO_ROOT, "pretrained", "state_vqvae_cpu_small_step10500")
    config, ckpt = resolve_checkpoint(run)
    assert config.optim.drops == SNAPSHOT_DEFAULTS["optim.drops"] == ""
    assert config.variant == "cpu_small"  # present in the snapshot: kept as saved
    assert ckpt == os.path.join(run, "checkpoints")
