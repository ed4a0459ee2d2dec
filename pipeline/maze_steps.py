"""The 3-D maze track from one config (``configs/maze_track.py``): a declared list of steps.

    python -m pipeline.run maze --config configs/maze_track.py:cpu_small --workdir W \\
        [--stages collect,dataset,frame,codes,state,prior,baselines,mbre] [--dry_run] \\
        [--set STAGE.FIELD=VALUE ...] [--force] [--echo]

``python -m pipeline.maze_track`` is the same command. Stages, in this order
(``--stages`` picks some; they still run in this order):

1. collect    ``learners.maze_a2c``: the A2C agent's episodes -> ``W/episodes``
              (skipped when ``episodes_dir`` names existing episodes).
2. dataset    ``beam_jobs.maze_to_tfrecord`` -> ``W/records`` (TFRecords +
              stats.json, split by ``test_seeds``).
3. frame      ``learners.frame_vqvae`` on the train split -> ``W/frame_vqvae``.
4. codes      ``learners.maze_vq.data.encode_episodes_to_codes``: train-split frame
              codes -> ``W/codes``.
5. state      ``learners.maze_vq --stage state`` -> ``W/maze_vq/state``.
6. prior      ``learners.maze_vq --stage prior`` -> ``W/maze_vq/prior``.
7. baselines  ``learners.maze_baselines`` for each model -> ``W/baselines/MODEL``.
8. mbre       ``evaluators.mbre`` on the test split -> ``W/mbre``.

The train / test split is ``W/episodes_split/{train,test}``: links (or copies,
see ``link``) to the episode files by env seed, refreshed before the first
chosen stage that reads episodes. dataset, codes and mbre are function calls in
this process; the learners, whose modules have only a command line, run as
``sys.executable -m ...`` in the repository root (``pipeline.steps``). A step's
output is appended to ``W/logs/STEP.log`` (``W/logs/baselines-MODEL.log``); a
failing step stops the run with a message naming it and its log. A stage whose
output is complete is skipped: a learner whose latest checkpoint reached its
step count, codes for every train episode, records whose stats.json covers the
current episodes, an mbre.json written with the same config after the models'
latest checkpoints; otherwise the stage is started and the learners resume from
their checkpoints. ``--force`` starts the chosen stages anyway. ``--dry_run``
prints each step's command and creates nothing.

``--set`` (repeatable): ``STAGE.FIELD=VALUE`` overrides a field of a stage's
config (JSON values): ``collect.``, ``frame.``, ``state.`` / ``prior.`` (the
``state`` / ``prior`` block of the maze_vq config), ``maze_vq.`` (the whole
maze_vq config, e.g. ``maze_vq.data.seq_len``), ``baselines.`` (every baseline)
or ``lstm.`` / ``geco25.`` / ``geco33.`` (one), ``mbre.``. ``STAGE.config=SPEC``
replaces that stage's config spec. Any other key is a field of the track config
itself (``episodes_dir=DIR``, ``test_seeds=[6,7]``, ``dataset.num_shards=2``).
Stage configs are loaded and overridden here first, so a bad field fails at
once, naming the stage. Exit code 1 for bad input or a failed step.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import shutil
import sys
import time
from collections.abc import Callable

from configs.loading import apply_overrides, load_config
from pipeline.steps import (
    REPO_ROOT,
    Step,
    StepError,
    learner_done,
    parse_stages,
    read_json,
    run_steps,
    select,
)
from runstore.runs import latest_step

STAGES = ("collect", "dataset", "frame", "codes", "state", "prior", "baselines", "mbre")
SPLITS = ("train", "test")
READS_SPLIT = ("dataset", "frame", "codes", "baselines", "mbre")
LINK_KINDS = ("symlink", "hardlink", "copy")
# ``envs.maze.episode_files`` names (copied: importing envs.maze loads dm_control).
_EPISODE_NAME = re.compile(r"^episode-(\d{10})-(\d{6})\.npz$")


class TrackError(StepError):
    """Bad input: one message, exit code 1."""


def parse_filename(name: str) -> tuple[int, int] | None:
    """(seed, episode_index) of an episode file name, or None."""
    match = _EPISODE_NAME.match(os.path.basename(name))
    return (int(match.group(1)), int(match.group(2))) if match else None


# ---------------------------------------------------------------- layout


def layout(workdir: str, track) -> dict[str, str]:
    """Absolute paths of every stage's inputs and outputs under ``workdir``."""
    w = os.path.abspath(workdir)
    episodes = os.path.abspath(track.episodes_dir) if track.episodes_dir else f"{w}/episodes"
    paths = {
        "workdir": w,
        "a2c": f"{w}/a2c",
        "episodes": episodes,
        "split": f"{w}/episodes_split",
        "train": f"{w}/episodes_split/train",
        "test": f"{w}/episodes_split/test",
        "records": f"{w}/records",
        "frame_vqvae": f"{w}/frame_vqvae",
        "codes": f"{w}/codes",
        "maze_vq": f"{w}/maze_vq",
        "mbre": f"{w}/mbre",
        "logs": f"{w}/logs",
    }
    for model in track.baselines.models:
        paths[f"baselines/{model}"] = f"{w}/baselines/{model}"
    return paths


# ---------------------------------------------------------------- configs


def _config_spec(spec: str) -> str:
    """``spec`` as the stage subprocesses (run in the repo root) will find it."""
    path, sep, arg = spec.partition(":")
    if os.path.isabs(path) or os.path.isfile(os.path.join(REPO_ROOT, path)):
        return spec
    if os.path.isfile(path):
        return os.path.abspath(path) + sep + arg
    raise TrackError(f"config file {path!r} (of spec {spec!r}) not found")


def _dedup(overrides) -> list[str]:
    """Overrides with only the last of each key, in first-seen order."""
    last: dict[str, str] = {}
    for item in overrides:
        last[item.partition("=")[0]] = item
    return list(last.values())


@dataclasses.dataclass
class StageConfig:
    """A loaded stage config and the override keys that changed it."""

    spec: str
    config: object
    keys: list[str]


def _load(stage: str, spec: str, overrides) -> StageConfig:
    overrides = _dedup(overrides)
    spec = _config_spec(spec)
    path, sep, arg = spec.partition(":")
    full = path if os.path.isabs(path) else os.path.join(REPO_ROOT, path)
    try:
        config = load_config(full + sep + arg)
        apply_overrides(config, overrides)
    except (ValueError, FileNotFoundError, TypeError, KeyError) as e:
        raise TrackError(f"stage {stage}: config {spec}: {e}") from e
    return StageConfig(spec, config, [o.partition("=")[0] for o in overrides])


def stage_configs(track) -> dict[str, StageConfig]:
    """The loaded config of every stage that has one (``baselines/MODEL`` per model)."""
    out = {
        "collect": _load("collect", track.collect.config, track.collect.overrides),
        "frame": _load("frame", track.frame.config, track.frame.overrides),
        "maze_vq": _load("maze_vq", track.maze_vq.config, track.maze_vq.overrides),
    }
    for model in track.baselines.models:
        extra = track.baselines.model_overrides.get(model, ())
        spec = track.baselines.config.replace("{model}", model)
        out[f"baselines/{model}"] = _load(
            f"baselines/{model}", spec, list(track.baselines.overrides) + list(extra)
        )
    return out


def _get(config, key: str):
    for name in key.split("."):
        config = config[name]
    return config


def _flag_value(value) -> str:
    """A config value as ``ml_collections.config_flags`` parses it back."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        inner = ", ".join(repr(v) for v in value)
        return f"({inner},)" if len(value) == 1 else f"({inner})"
    return str(value)


def config_flags(sc: StageConfig) -> list[str]:
    """``--config=SPEC --config.KEY=VALUE ...`` for an absl / config_flags CLI."""
    flags = [f"--config={sc.spec}"]
    for key in sc.keys:
        flags.append(f"--config.{key}={_flag_value(_get(sc.config, key))}")
    return flags


def _set_value(value) -> str:
    """A value for ``configs.loading.apply_overrides`` (JSON, strings bare when safe)."""
    if isinstance(value, str):
        try:
            json.loads(value)
        except json.JSONDecodeError:
            return value
        return json.dumps(value)
    if isinstance(value, tuple):
        value = list(value)
    return json.dumps(value)


def mbre_samplers(track, paths: dict[str, str]) -> list[str]:
    """Sampler spec strings of ``track.mbre.models``."""
    specs = []
    for model in track.mbre.models:
        if model == "maze_vq":
            specs.append(f"maze_vq,run={paths['maze_vq']},frame_vqvae={paths['frame_vqvae']}")
        elif f"baselines/{model}" in paths:
            specs.append(f"maze_baseline,run={paths[f'baselines/{model}']}")
        else:
            specs.append(model)
    return specs


def mbre_config(track, paths: dict[str, str]) -> tuple[StageConfig, list[str]]:
    """The MBRE config and its ``--set`` items (test split and samplers first)."""
    items = [
        f"episodes={paths['test']}/*.npz",
        "samplers=" + json.dumps(mbre_samplers(track, paths)),
    ] + list(track.mbre.overrides)
    sc = _load("mbre", track.mbre.config, items)
    return sc, [f"{k}={_set_value(_get(sc.config, k))}" for k in sc.keys]


# ---------------------------------------------------------------- --set

_MAZE_VQ_BLOCKS = ("state", "prior")


def apply_track_overrides(track, items: list[str]) -> None:
    """``--set`` items of the driver: stage config overrides or track fields."""
    models = tuple(track.baselines.models)
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise TrackError(f"--set {item!r}: expected key=value")
        head, dot, rest = key.partition(".")
        targets = ("collect", "frame", "maze_vq", "baselines", "mbre") + _MAZE_VQ_BLOCKS + models
        if not dot or head not in targets:
            try:
                apply_overrides(track, [item])
            except ValueError as e:
                raise TrackError(str(e)) from e
            continue
        if rest == "config":
            block = "maze_vq" if head in _MAZE_VQ_BLOCKS else head
            if head in models:
                raise TrackError(f"--set {item!r}: set baselines.config (with {{model}})")
            track[block].config = raw
            continue
        if head in _MAZE_VQ_BLOCKS:
            track.maze_vq.overrides = tuple(track.maze_vq.overrides) + (f"{head}.{rest}={raw}",)
        elif head in models:
            mo = track.baselines.model_overrides
            mo[head] = tuple(mo.get(head, ())) + (f"{rest}={raw}",)
        else:
            track[head].overrides = tuple(track[head].overrides) + (f"{rest}={raw}",)


# ---------------------------------------------------------------- split


def split_by_seed(
    episodes_dir: str, split_dir: str, test_seeds, link: str = "symlink"
) -> dict[str, int]:
    """Fills ``split_dir/{train,test}`` with links to the episode files of
    ``episodes_dir`` by env seed (``test_seeds`` -> test); entries of other
    names (stale, or of the other split) are removed. Returns counts per split.
    ``link``: ``symlink`` (relative), ``hardlink`` or ``copy``; a kind the
    filesystem refuses falls back to the next one."""
    if link not in LINK_KINDS:
        raise TrackError(f"link must be one of {LINK_KINDS}, got {link!r}")
    if not os.path.isdir(episodes_dir):
        raise TrackError(f"episodes directory {episodes_dir} does not exist")
    test = {int(s) for s in test_seeds}
    wanted: dict[str, dict[str, str]] = {s: {} for s in SPLITS}
    for name in sorted(os.listdir(episodes_dir)):
        parsed = parse_filename(name)
        if parsed is None:
            continue
        wanted["test" if parsed[0] in test else "train"][name] = os.path.join(episodes_dir, name)
    kinds = LINK_KINDS[LINK_KINDS.index(link) :]
    for split, files in wanted.items():
        folder = os.path.join(split_dir, split)
        os.makedirs(folder, exist_ok=True)
        for name in os.listdir(folder):
            path = os.path.join(folder, name)
            if name not in files or (os.path.islink(path) and not os.path.exists(path)):
                os.remove(path)
        for name, source in files.items():
            target = os.path.join(folder, name)
            if os.path.lexists(target):
                continue
            _link(source, target, kinds)
    return {split: len(files) for split, files in wanted.items()}


def _link(source: str, target: str, kinds) -> None:
    for kind in kinds:
        try:
            if kind == "symlink":
                os.symlink(os.path.relpath(source, os.path.dirname(target)), target)
            elif kind == "hardlink":
                os.link(source, target)
            else:
                tmp = target + ".tmp"
                shutil.copy2(source, tmp)
                os.replace(tmp, target)
            return
        except OSError:
            if kind == kinds[-1]:
                raise


def seeds_on_disk(directory: str) -> list[int]:
    if not os.path.isdir(directory):
        return []
    return sorted({p[0] for p in map(parse_filename, os.listdir(directory)) if p is not None})


def _episode_names(directory: str) -> list[str]:
    if not os.path.isdir(directory):
        return []
    return sorted(n for n in os.listdir(directory) if parse_filename(n) is not None)


# ---------------------------------------------------------------- completeness


def _a2c_updates(config) -> int:
    """``learners.maze_a2c.learner.total_updates`` (without importing JAX)."""
    return math.ceil(config.total_env_steps / (config.num_envs * config.unroll_length))


def _dataset_done(paths, track) -> str | None:
    stats = read_json(os.path.join(paths["records"], "stats.json"))
    if not stats:
        return None
    job = stats.get("job", {})
    d = paths["episodes"]
    names = os.listdir(d) if os.path.isdir(d) else []
    n = len([f for f in names if f.endswith(".npz") and not f.startswith(".")])
    if (
        stats.get("files_read") == n
        and job.get("test_seeds") == sorted(int(s) for s in track.test_seeds)
        and job.get("num_shards") == track.dataset.num_shards
    ):
        return f"stats.json covers the {n} episodes"
    return None


def _codes_done(paths) -> str | None:
    train = _episode_names(paths["train"])
    have = set(os.listdir(paths["codes"])) if os.path.isdir(paths["codes"]) else set()
    if train and all(name in have for name in train):
        return f"codes of all {len(train)} train episodes"
    return None


def _mbre_done(paths, sc: StageConfig, runs: list[str]) -> str | None:
    """mbre.json written with this config after the latest checkpoint of every
    run in ``runs`` (the learners its samplers load)."""
    path = os.path.join(paths["mbre"], "mbre.json")
    summary = read_json(path)
    if not summary or summary.get("config") != json.loads(json.dumps(sc.config.to_dict())):
        return None
    written = os.path.getmtime(path)
    for run_dir in runs:
        step = latest_step(run_dir)
        if step is not None:
            ckpt = os.path.join(run_dir, "checkpoints", str(step))
            if os.path.getmtime(ckpt) > written:
                return None
    return "mbre.json with the same config, newer than the models' checkpoints"


# ---------------------------------------------------------------- steps


def _module(name: str, *args: str) -> list[str]:
    return [sys.executable, "-m", name, *args]


@dataclasses.dataclass
class MazeJob:
    """What the steps of one run read: the track config, its paths and stage configs."""

    track: object
    paths: dict[str, str]
    configs: dict[str, StageConfig]
    mbre: StageConfig
    mbre_sets: list[str]

    @property
    def train_glob(self) -> str:
        return f"{self.paths['train']}/*.npz"

    def require_split(self, split: str, stage: str) -> Callable[[], None]:
        paths, track = self.paths, self.track

        def check():
            if not _episode_names(paths[split]):
                raise TrackError(
                    f"stage {stage}: the {split} split {paths[split]} is empty (test_seeds "
                    f"{list(track.test_seeds)}; seeds in {paths['episodes']}: "
                    f"{seeds_on_disk(paths['episodes'])})"
                )

        return check


def collect_steps(job: MazeJob) -> list[Step]:
    p, sc = job.paths, job.configs["collect"]
    if job.track.episodes_dir:
        reason = f"episodes_dir {p['episodes']} given"
        return [Step("collect", "collect", done=lambda: reason)]
    argv = [*config_flags(sc), f"--workdir={p['a2c']}", f"--episodes_dir={p['episodes']}"]
    return [
        Step(
            "collect",
            "collect",
            "A2C agent, every episode logged",
            command=_module("learners.maze_a2c", *argv),
            done=lambda: learner_done(p["a2c"], _a2c_updates(sc.config)),
            outputs=(p["episodes"], p["a2c"]),
        )
    ]


def dataset_steps(job: MazeJob) -> list[Step]:
    p, track = job.paths, job.track
    argv = [
        f"--input={p['episodes']}/*.npz",
        f"--output_dir={p['records']}",
        "--test_seeds=" + ",".join(str(int(s)) for s in sorted(track.test_seeds)),
        f"--num_shards={track.dataset.num_shards}",
        "--overwrite",
    ]

    def call():
        from beam_jobs import maze_to_tfrecord

        maze_to_tfrecord.run(argv)

    return [
        Step(
            "dataset",
            "dataset",
            f"episodes -> TFRecords {p['records']}",
            call=call,
            command=_module("beam_jobs.maze_to_tfrecord", *argv),
            done=lambda: _dataset_done(p, track),
            require=_require_episodes(p),
            inputs=(p["episodes"],),
            outputs=(p["records"],),
        )
    ]


def frame_steps(job: MazeJob) -> list[Step]:
    p, sc = job.paths, job.configs["frame"]
    argv = [*config_flags(sc), f"--workdir={p['frame_vqvae']}", f"--frames={job.train_glob}"]
    return [
        Step(
            "frame",
            "frame",
            "frame VQVAE on the train split",
            command=_module("learners.frame_vqvae", *argv),
            done=lambda: learner_done(p["frame_vqvae"], sc.config.num_steps),
            require=job.require_split("train", "frame"),
            inputs=(p["train"],),
            outputs=(p["frame_vqvae"],),
        )
    ]


def codes_steps(job: MazeJob) -> list[Step]:
    p, frames = job.paths, job.train_glob

    def call():
        from learners.frame_vqvae.encoding import FrameCoder
        from learners.maze_vq.data import encode_episodes_to_codes

        coder = FrameCoder(p["frame_vqvae"]).load()
        written = encode_episodes_to_codes(coder, frames, p["codes"])
        return f"{len(written)} code episodes in {p['codes']}"

    argv = [
        "--stage=codes",
        f"--frames={frames}",
        f"--frame_checkpoint={p['frame_vqvae']}",
        f"--codes_out={p['codes']}",
    ]
    return [
        Step(
            "codes",
            "codes",
            "frame codes of the train split",
            call=call,
            command=_module("learners.maze_vq", *argv),
            done=lambda: _codes_done(p),
            prepare=lambda: _remove_partial_codes(p["codes"]),
            require=job.require_split("train", "codes"),
            inputs=(p["train"], p["frame_vqvae"]),
            outputs=(p["codes"],),
        )
    ]


def _maze_vq_step(job: MazeJob, stage: str) -> Step:
    p, sc = job.paths, job.configs["maze_vq"]
    argv = [
        f"--stage={stage}",
        *config_flags(sc),
        f"--workdir={p['maze_vq']}",
        f"--codes={p['codes']}/*.npz",
    ]
    run_dir = os.path.join(p["maze_vq"], stage)
    return Step(
        stage,
        stage,
        f"maze_vq {stage} learner",
        command=_module("learners.maze_vq", *argv),
        done=lambda: learner_done(run_dir, sc.config[stage].num_steps),
        inputs=(p["codes"],),
        outputs=(run_dir,),
    )


def state_steps(job: MazeJob) -> list[Step]:
    return [_maze_vq_step(job, "state")]


def prior_steps(job: MazeJob) -> list[Step]:
    return [_maze_vq_step(job, "prior")]


def baselines_steps(job: MazeJob) -> list[Step]:
    steps = []
    for model in job.track.baselines.models:
        sc = job.configs[f"baselines/{model}"]
        run_dir = job.paths[f"baselines/{model}"]
        argv = [*config_flags(sc), f"--workdir={run_dir}", f"--episodes={job.train_glob}"]
        steps.append(
            Step(
                "baselines",
                f"baselines-{model}",
                f"baseline {model}",
                command=_module("learners.maze_baselines", *argv),
                done=lambda d=run_dir, n=sc.config.num_steps: learner_done(d, n),
                require=job.require_split("train", "baselines"),
                inputs=(job.paths["train"],),
                outputs=(run_dir,),
            )
        )
    return steps


def mbre_steps(job: MazeJob) -> list[Step]:
    p, sc = job.paths, job.mbre

    def call():
        import importlib

        mbre_main = importlib.import_module("evaluators.mbre.__main__")
        mbre_main.run(sc.config, p["mbre"])
        return f"wrote {os.path.join(p['mbre'], 'mbre.json')}"

    sets = [a for item in job.mbre_sets for a in ("--set", item)]
    return [
        Step(
            "mbre",
            "mbre",
            "MBRE of the models on the test split",
            call=call,
            command=_module("evaluators.mbre", f"--config={sc.spec}", f"--out={p['mbre']}", *sets),
            done=lambda: _mbre_done(p, sc, _mbre_runs(job.track, p)),
            require=job.require_split("test", "mbre"),
            inputs=(p["test"], *_mbre_runs(job.track, p)),
            outputs=(p["mbre"],),
        )
    ]


# The track: each stage and the function that declares its steps, in order.
TRACK = (
    ("collect", collect_steps),
    ("dataset", dataset_steps),
    ("frame", frame_steps),
    ("codes", codes_steps),
    ("state", state_steps),
    ("prior", prior_steps),
    ("baselines", baselines_steps),
    ("mbre", mbre_steps),
)
assert tuple(stage for stage, _ in TRACK) == STAGES


def make_job(track, workdir: str) -> MazeJob:
    """The paths and loaded stage configs of ``track`` under ``workdir``."""
    paths = layout(workdir, track)
    for key in ("workdir", "frame_vqvae", "maze_vq") + tuple(
        f"baselines/{m}" for m in track.baselines.models
    ):
        if "," in paths[key]:
            raise TrackError(f"{paths[key]} contains ',' (not allowed in MBRE sampler specs)")
    mbre_sc, mbre_sets = mbre_config(track, paths)
    return MazeJob(track, paths, stage_configs(track), mbre_sc, mbre_sets)


def build_steps(track, workdir: str, stages=STAGES) -> list[Step]:
    """The steps of ``stages`` (in track order) for ``track`` under ``workdir``."""
    job = make_job(track, workdir)
    steps = [step for _, make in TRACK for step in make(job)]
    try:
        return select(steps, list(stages), STAGES)
    except StepError as e:
        raise TrackError(str(e)) from None


def _mbre_runs(track, paths) -> list[str]:
    """Run folders whose checkpoints the MBRE samplers of ``track`` load."""
    runs = []
    for model in track.mbre.models:
        if model == "maze_vq":
            runs += [paths["frame_vqvae"], f"{paths['maze_vq']}/state", f"{paths['maze_vq']}/prior"]
        elif f"baselines/{model}" in paths:
            runs.append(paths[f"baselines/{model}"])
    return runs


def _require_episodes(paths) -> Callable[[], None]:
    def check():
        if not _episode_names(paths["episodes"]):
            raise TrackError(f"no episode files in {paths['episodes']} (run the collect stage)")

    return check


def _remove_partial_codes(codes_dir: str) -> None:
    """Drops ``*.tmp.npz`` left by an interrupted encoder (they would match ``*.npz``)."""
    if os.path.isdir(codes_dir):
        for name in os.listdir(codes_dir):
            if name.endswith(".tmp.npz"):
                os.remove(os.path.join(codes_dir, name))


# ---------------------------------------------------------------- running


def run(
    track,
    workdir: str,
    stages=STAGES,
    dry_run: bool = False,
    force: bool = False,
    runner=None,
    out: Callable[[str], None] = print,
    echo: bool = False,
) -> list[str]:
    """Runs (or with ``dry_run`` prints) the chosen stages; returns the names of
    the steps that ran. ``runner(step, log_path)`` replaces ``pipeline.steps.execute``
    (tests). Raises ``TrackError`` / ``StepFailed``."""
    steps = build_steps(track, workdir, stages)
    paths = layout(workdir, track)
    split_pending = [any(s.stage in READS_SPLIT for s in steps)]

    def refresh_split(step: Step, dry: bool) -> None:
        """Before the first step that reads episodes: the split by seed."""
        if not (split_pending[0] and step.stage in READS_SPLIT):
            return
        split_pending[0] = False
        what = (
            f"split {paths['episodes']} -> {paths['split']}/{{train,test}} by seed "
            f"(test seeds {list(track.test_seeds)}, {track.link})"
        )
        if dry:
            out(f"# {what}")
            return
        counts = split_by_seed(paths["episodes"], paths["split"], track.test_seeds, track.link)
        out(f"{what}: {counts['train']} train / {counts['test']} test episodes")

    if not dry_run:
        os.makedirs(paths["workdir"], exist_ok=True)
        with open(os.path.join(paths["workdir"], "maze_track.json"), "w") as f:
            json.dump(track.to_dict(), f, indent=1)
    return run_steps(
        steps,
        paths["logs"],
        dry_run=dry_run,
        force=force,
        echo=echo,
        out=out,
        before=refresh_split,
        runner=runner,
    )


def parse_args(argv: list[str] | None, prog: str | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog=prog or "python -m pipeline.run maze",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", default="configs/maze_track.py:cpu_small")
    p.add_argument("--workdir", required=True)
    p.add_argument(
        "--stages", default=",".join(STAGES), help="comma-separated, of " + ",".join(STAGES)
    )
    p.add_argument("--set", action="append", default=[], help="STAGE.FIELD=VALUE or FIELD=VALUE")
    p.add_argument("--dry_run", action="store_true", help="print the commands, run nothing")
    p.add_argument("--force", action="store_true", help="run the chosen stages even if complete")
    p.add_argument("--echo", action="store_true", help="also print the stages' output")
    return p.parse_args(argv)


def load_track(spec: str, overrides: list[str]):
    """The track config of ``spec`` (a path relative to here or the repository root)
    with the ``--set`` items applied."""
    path, sep, arg = spec.partition(":")
    if not os.path.isfile(path) and os.path.isfile(os.path.join(REPO_ROOT, path)):
        spec = os.path.join(REPO_ROOT, path) + sep + arg
    try:
        track = load_config(spec)
    except (ValueError, FileNotFoundError) as e:
        raise TrackError(f"--config {spec}: {e}") from e
    apply_track_overrides(track, overrides)
    return track


def main(argv: list[str] | None = None, prog: str | None = None, runner=None) -> int:
    """The command line; exit code 1 for bad input or a failed step."""
    args = parse_args(argv, prog)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")  # the in-process Beam job's TensorFlow
    try:
        track = load_track(args.config, args.set)
        stages = parse_stages(args.stages) or list(STAGES)
        t0 = time.time()
        run(
            track,
            args.workdir,
            stages,
            dry_run=args.dry_run,
            force=args.force,
            runner=runner,
            echo=args.echo,
        )
    except StepError as e:
        print(f"maze_track: {e}", file=sys.stderr)
        return 1
    if not args.dry_run:
        print(f"maze_track: stages {','.join(stages)} complete in {time.time() - t0:.1f} s")
    return 0
