"""The maze track (``pipeline.maze_steps``, run by ``pipeline.run maze`` and its alias
``pipeline.maze_track``): dry-run commands, ``--set`` routing, the split by seed,
skipping / resuming, stage failures, and a real run of the first stages of the
``tiny`` variant."""

from __future__ import annotations

import json
import os
import sys
import time

import pytest
from absl import flags
from ml_collections import config_flags as mlc_config_flags

from configs import maze_track as track_configs
from pipeline import maze_steps as ms
from pipeline import maze_track as mt
from pipeline import run as pipeline_run
from pipeline.steps import StepFailed, run_command
from runstore.runs import latest_step

PY = sys.executable


def _dry(workdir, *extra, config="configs/maze_track.py:cpu_small", capsys=None):
    rc = mt.main(["--config", config, "--workdir", str(workdir), "--dry_run", *extra])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _commands(out: str) -> list[str]:
    return [line for line in out.splitlines() if line and not line.startswith("#")]


def test_dry_run_prints_the_cpu_small_commands_in_order(tmp_path, capsys):
    w = str(tmp_path / "w")
    rc, out, _ = _dry(w, capsys=capsys)
    assert rc == 0
    train, test = f"{w}/episodes_split/train/*.npz", f"{w}/episodes_split/test/*.npz"
    samplers = json.dumps(
        [
            "repeat_last",
            f"maze_vq,run={w}/maze_vq,frame_vqvae={w}/frame_vqvae",
            f"maze_baseline,run={w}/baselines/lstm",
            f"maze_baseline,run={w}/baselines/geco25",
            f"maze_baseline,run={w}/baselines/geco33",
        ]
    )
    import shlex

    expected = [
        [PY, "-m", "learners.maze_a2c", "--config=configs/maze_a2c.py:cpu_small",
         f"--workdir={w}/a2c", f"--episodes_dir={w}/episodes"],
        [PY, "-m", "beam_jobs.maze_to_tfrecord", f"--input={w}/episodes/*.npz",
         f"--output_dir={w}/records", "--test_seeds=7", "--num_shards=4", "--overwrite"],
        [PY, "-m", "learners.frame_vqvae", "--config=configs/frame_vqvae.py:cpu_small",
         f"--workdir={w}/frame_vqvae", f"--frames={train}"],
        [PY, "-m", "learners.maze_vq", "--stage=codes", f"--frames={train}",
         f"--frame_checkpoint={w}/frame_vqvae", f"--codes_out={w}/codes"],
        [PY, "-m", "learners.maze_vq", "--stage=state", "--config=configs/maze_vq.py:cpu_small",
         f"--workdir={w}/maze_vq", f"--codes={w}/codes/*.npz"],
        [PY, "-m", "learners.maze_vq", "--stage=prior", "--config=configs/maze_vq.py:cpu_small",
         f"--workdir={w}/maze_vq", f"--codes={w}/codes/*.npz"],
    ] + [
        [PY, "-m", "learners.maze_baselines",
         f"--config=configs/maze_baselines.py:{m}_cpu_small",
         f"--workdir={w}/baselines/{m}", f"--episodes={train}"]
        for m in ("lstm", "geco25", "geco33")
    ] + [
        [PY, "-m", "evaluators.mbre", "--config=configs/mbre.py:cpu_small", f"--out={w}/mbre",
         "--set", f"episodes={test}", "--set", f"samplers={samplers}"],
    ]  # fmt: skip
    assert _commands(out) == [shlex.join(a) for a in expected]
    headers = [line for line in out.splitlines() if line.startswith("# [")]
    names = [h.split("] ")[1].split(":")[0] for h in headers]
    assert names == [
        "collect", "dataset", "frame", "codes", "state", "prior",
        "baselines-lstm", "baselines-geco25", "baselines-geco33", "mbre",
    ]  # fmt: skip
    assert "# split" in out and "test seeds [7]" in out
    assert not os.path.exists(w)  # a dry run creates nothing


def test_pipeline_run_maze_is_the_maze_track(tmp_path, capsys):
    argv = ["--config", "configs/maze_track.py:tiny", "--workdir", str(tmp_path / "w"), "--dry_run"]
    assert pipeline_run.main(["maze", *argv]) == 0
    via_run = capsys.readouterr().out
    assert mt.main(argv) == 0
    assert capsys.readouterr().out == via_run and "-m learners.maze_a2c" in via_run
    assert pipeline_run.main(["mazes", *argv]) == 2
    assert "'mazes'" in capsys.readouterr().err


def test_dry_run_overrides_stages_and_existing_episodes(tmp_path, capsys):
    w, episodes = str(tmp_path / "w"), str(tmp_path / "eps")
    rc, out, _ = _dry(
        w,
        "--stages", "mbre,collect,dataset,frame,state,prior,baselines",
        "--set", f"episodes_dir={episodes}",
        "--set", "test_seeds=[6,7]",
        "--set", "frame.num_steps=10",
        "--set", "frame.model.hidden=32",
        "--set", "frame.num_steps=12",  # the last one of a key wins
        "--set", "state.batch_size=2",
        "--set", "maze_vq.data.seq_len=4",
        "--set", "baselines.num_steps=7",
        "--set", "lstm.num_steps=3",
        "--set", "mbre.k=4",
        "--set", "collect.model.channels=[8,16,16]",
        "--set", "collect.tensorboard=false",
        capsys=capsys,
    )  # fmt: skip
    assert rc == 0
    lines = out.splitlines()
    assert lines[1] == f"# [1/9] collect: skipped (episodes_dir {episodes} given)"
    cmds = _commands(out)
    assert "learners.maze_a2c" not in out and "learners.maze_vq --stage=codes" not in out
    assert f"'--input={episodes}/*.npz'" in cmds[0] and "--test_seeds=6,7" in cmds[0]
    assert cmds[1].endswith(
        f"--config.num_steps=12 --config.model.hidden=32 --workdir={w}/frame_vqvae '--frames={w}/episodes_split/train/*.npz'"
    )  # noqa: E501
    for cmd in cmds[2:4]:  # state and prior see every maze_vq override
        assert "--config.state.batch_size=2 --config.data.seq_len=4" in cmd
    assert "--config.num_steps=3 " in cmds[4]  # lstm: its own after the shared one
    assert "--config.num_steps=7 " in cmds[5] and "--config.num_steps=7 " in cmds[6]
    assert cmds[7].endswith("--set k=4")


def test_dry_run_collect_flags_round_trip_through_config_flags(tmp_path):
    track = track_configs.get_config("tiny")
    ms.apply_track_overrides(
        track, ["collect.model.channels=[8,16,16]", "collect.optim.name=adam", "frame.vq.beta=1"]
    )
    for name, sc in ms.stage_configs(track).items():
        argv = ["prog"] + [
            f.replace("--config=", f"--config={ms.REPO_ROOT}/", 1) for f in ms.config_flags(sc)
        ]
        fv = flags.FlagValues()
        mlc_config_flags.DEFINE_config_file("config", flag_values=fv, sys_argv=argv)
        fv(argv)
        assert fv.config.to_dict() == sc.config.to_dict(), name


def test_bad_override_names_the_stage(tmp_path, capsys):
    rc, _, err = _dry(tmp_path / "w", "--set", "frame.num_stpes=3", capsys=capsys)
    assert rc == 1
    assert "stage frame" in err and "num_stpes" in err
    rc, _, err = _dry(tmp_path / "w", "--stages", "collect,nope", capsys=capsys)
    assert rc == 1 and "nope" in err
    rc, _, err = _dry(tmp_path / "w", "--set", "no_such_field=1", capsys=capsys)
    assert rc == 1 and "no_such_field" in err


def _touch_episodes(directory, seeds, per_seed=2):
    os.makedirs(directory, exist_ok=True)
    for seed in seeds:
        for i in range(per_seed):
            with open(os.path.join(directory, f"episode-{seed:010d}-{i:06d}.npz"), "w") as f:
                f.write(f"{seed}/{i}")
    with open(os.path.join(directory, "notes.txt"), "w") as f:
        f.write("not an episode")


def _names(directory):
    return sorted(os.listdir(directory))


@pytest.mark.parametrize("link", ["symlink", "hardlink", "copy"])
def test_split_by_seed(tmp_path, link):
    eps, split = str(tmp_path / "eps"), str(tmp_path / "split")
    _touch_episodes(eps, [0, 1, 2, 3])
    counts = ms.split_by_seed(eps, split, (3,), link)
    assert counts == {"train": 6, "test": 2}
    assert _names(f"{split}/test") == [
        "episode-0000000003-000000.npz",
        "episode-0000000003-000001.npz",
    ]  # noqa: E501
    assert len(_names(f"{split}/train")) == 6
    for name in _names(f"{split}/train"):
        path = f"{split}/train/{name}"
        assert os.path.islink(path) == (link == "symlink")
        with open(path) as f:
            assert f.read().startswith(str(int(name[8:18])))
    if link == "symlink":
        assert not os.path.isabs(os.readlink(f"{split}/test/{_names(f'{split}/test')[0]}"))
    # re-split after a change of test seeds and a lost episode: entries move or go
    os.remove(f"{eps}/episode-0000000000-000001.npz")
    counts = ms.split_by_seed(eps, split, (0, 3), link)
    assert counts == {"train": 4, "test": 3}
    seeds = {s: sorted({int(n[8:18]) for n in _names(f"{split}/{s}")}) for s in ("train", "test")}
    assert seeds == {"train": [1, 2], "test": [0, 3]}


def test_split_falls_back_when_symlinks_fail(tmp_path, monkeypatch):
    eps, split = str(tmp_path / "eps"), str(tmp_path / "split")
    _touch_episodes(eps, [0, 1])

    def no_symlink(*args, **kwargs):
        raise OSError("symlinks not supported")

    monkeypatch.setattr(os, "symlink", no_symlink)
    assert ms.split_by_seed(eps, split, (1,)) == {"train": 2, "test": 2}
    path = f"{split}/test/episode-0000000001-000000.npz"
    assert not os.path.islink(path) and os.stat(path).st_nlink == 2  # a hard link


class FakeRunner:
    """Records the steps and writes the outputs a successful step would leave."""

    def __init__(self, track, workdir, fail=None):
        self.calls, self.fail = [], fail
        self.paths = ms.layout(workdir, track)
        self.configs = ms.stage_configs(track)
        self.track = track

    def _ckpt(self, d, step):
        os.makedirs(os.path.join(d, "checkpoints", str(step)), exist_ok=True)

    def __call__(self, step, log):
        name = step.name
        self.calls.append(name)
        with open(log, "a") as f:
            f.write(f"fake {name}\n")
            if name == self.fail:
                f.write("Traceback: boom\n")
        if name == self.fail:
            raise StepFailed(name, log, "exit code 3", 3)
        p, c = self.paths, self.configs
        if name == "collect":
            _touch_episodes(p["episodes"], [0, 1, 2])
            self._ckpt(p["a2c"], ms._a2c_updates(c["collect"].config))
        elif name == "dataset":
            os.makedirs(p["records"], exist_ok=True)
            stats = {"files_read": 6, "job": {"test_seeds": [2], "num_shards": 1}}
            with open(f"{p['records']}/stats.json", "w") as f:
                json.dump(stats, f)
        elif name == "frame":
            self._ckpt(p["frame_vqvae"], c["frame"].config.num_steps)
        elif name == "codes":
            os.makedirs(p["codes"], exist_ok=True)
            for n in os.listdir(p["train"]):
                open(os.path.join(p["codes"], n), "w").close()
        elif name in ("state", "prior"):
            self._ckpt(f"{p['maze_vq']}/{name}", c["maze_vq"].config[name].num_steps)
        elif name.startswith("baselines-"):
            model = name.split("-", 1)[1]
            self._ckpt(p[f"baselines/{model}"], c[f"baselines/{model}"].config.num_steps)
        elif name == "mbre":
            sc, _ = ms.mbre_config(self.track, p)
            os.makedirs(p["mbre"], exist_ok=True)
            with open(f"{p['mbre']}/mbre.json", "w") as f:
                json.dump({"config": sc.config.to_dict()}, f)


ALL_STEPS = [
    "collect", "dataset", "frame", "codes", "state", "prior",
    "baselines-lstm", "baselines-geco25", "baselines-geco33", "mbre",
]  # fmt: skip


def test_driver_runs_all_stages_then_skips_them(tmp_path):
    track, w = track_configs.get_config("tiny"), str(tmp_path / "w")
    runner = FakeRunner(track, w)
    lines = []
    assert ms.run(track, w, runner=runner, out=lines.append) == ALL_STEPS
    assert runner.calls == ALL_STEPS
    assert any("4 train / 2 test episodes" in line for line in lines)
    for name in ALL_STEPS:
        with open(f"{w}/logs/{name}.log") as f:
            assert f"fake {name}" in f.read()
    assert json.load(open(f"{w}/maze_track.json"))["variant"] == "tiny"
    # everything is complete: a rerun skips every stage
    runner.calls, lines = [], []
    assert ms.run(track, w, runner=runner, out=lines.append) == []
    assert runner.calls == [] and sum("skipped" in line for line in lines) == len(ALL_STEPS)
    # more steps for one learner, a changed MBRE config: those two run again
    ms.apply_track_overrides(track, ["state.num_steps=5", "mbre.k=3"])
    assert ms.run(track, w, runner=runner, out=lines.append) == ["state", "mbre"]
    # a model checkpointed after mbre.json: MBRE runs again
    later = f"{runner.paths['baselines/lstm']}/checkpoints/99"
    os.makedirs(later)
    os.utime(later, (time.time() + 60, time.time() + 60))
    assert ms.run(track, w, ["mbre"], runner=runner, out=lines.append) == ["mbre"]
    # --force runs the chosen stages anyway; a new episode reruns the dataset
    assert ms.run(track, w, ["frame"], force=True, runner=runner, out=lines.append) == ["frame"]
    _touch_episodes(runner.paths["episodes"], [0], per_seed=3)
    assert ms.run(track, w, ["dataset", "codes"], runner=runner, out=lines.append) == [
        "dataset",
        "codes",
    ]


def test_stage_failure_names_stage_and_log(tmp_path, capsys):
    track, w = track_configs.get_config("tiny"), str(tmp_path / "w")
    runner = FakeRunner(track, w, fail="frame")
    with pytest.raises(StepFailed) as e:
        ms.run(track, w, runner=runner, out=lambda s: None)
    assert runner.calls == ["collect", "dataset", "frame"]
    log = f"{w}/logs/frame.log"
    assert e.value.stage == "frame" and e.value.log == log and e.value.returncode == 3
    assert "'frame'" in str(e.value) and log in str(e.value) and "boom" in str(e.value)
    # through the CLI: exit code 1 and the message on stderr
    rc = ms.main(["--config", "configs/maze_track.py:tiny", "--workdir", w], runner=runner)
    err = capsys.readouterr().err
    assert rc == 1 and "stage 'frame' failed with exit code 3" in err and log in err


def test_missing_inputs_fail_with_a_message(tmp_path):
    track, w = track_configs.get_config("tiny"), str(tmp_path / "w")
    with pytest.raises(ms.TrackError, match="episodes directory .* does not exist"):
        ms.run(track, w, ["frame"], runner=FakeRunner(track, w), out=lambda s: None)
    _touch_episodes(f"{w}/episodes", [0, 1])  # no episode of test seed 2
    with pytest.raises(ms.TrackError, match=r"stage mbre: the test split .* is empty"):
        ms.run(track, w, ["mbre"], runner=FakeRunner(track, w), out=lambda s: None)


def test_run_command_streams_to_the_log(tmp_path):
    log = str(tmp_path / "x.log")
    code = "import sys; print('out line'); print('err line', file=sys.stderr); sys.exit(4)"
    assert run_command("x", [PY, "-c", code], log) == 4
    text = open(log).read()
    assert "out line" in text and "err line" in text and text.startswith("\n=== ")


@pytest.mark.slow
def test_tiny_first_stages_end_to_end(tmp_path):
    """Real steps (subprocesses and calls) for collect, dataset, frame, codes, state of ``tiny``
    (~50 s on the shared 2-core machine); the full tiny track (~170 s there,
    prior, baselines and MBRE too) is too slow for the suite."""
    track, w = track_configs.get_config("tiny"), str(tmp_path / "w")
    stages = ["collect", "dataset", "frame", "codes", "state"]
    t0 = time.time()
    ran = ms.run(track, w, stages, out=lambda s: None)
    assert ran == stages, time.time() - t0
    assert len(os.listdir(f"{w}/episodes_split/train")) == 4
    assert len(os.listdir(f"{w}/episodes_split/test")) == 2
    stats = json.load(open(f"{w}/records/stats.json"))
    assert stats["splits"]["test"]["seeds"] == [2] and stats["splits"]["train"]["episodes"] == 4
    assert sorted(os.listdir(f"{w}/codes")) == sorted(os.listdir(f"{w}/episodes_split/train"))
    assert latest_step(f"{w}/maze_vq/state") == 2
    assert ms.run(track, w, stages, out=lambda s: None) == []  # all complete now
