"""The chess track: the whole chess pipeline at small scale, a declared list of steps.

    python -m pipeline.run chess [--out runs/main] [--pgn GLOB ...] \\
        [--config configs/pipeline.py:cpu_trunk] [--train_steps 50] [--games 2] \\
        [--simulations 50] [--transition_checkpoint DIR] [--skip_training] \\
        [--stages dataset,labelling,transition,report,suite] [--dry_run] [--force] [--echo]

``python -m pipeline.main_job`` is the same command. Steps, named by their
stage (``pipeline.stages.STAGES``); each prints one line when it starts and one
with its elapsed time, its output goes to ``OUT/logs/STAGE.log``, and a step
whose output is already complete is skipped, so rerunning the command continues:

1. dataset     ``beam_jobs.pgn_to_tfrecord`` on ``--pgn`` (default: the project's
               240 fixture games) -> ``OUT/data/single`` (single-player view,
               validation split ``hash:0.1``).
2. labelling   ``pipeline.label_codes.label`` (the program's labelling node's
               function) with the state VQVAE (default: the config's, the committed
               ``pretrained/state_vqvae_cpu_small``) -> ``OUT/data/labelled``.
3. transition  the VQHybrid checkpoint (default: the committed
               ``pretrained/transition_<config's transition config>``) is copied to
               ``OUT/program/transition`` and the program's ``transition`` stage
               (Reverb replay server + feeder + transition learner, local
               launcher, node logs in ``OUT/program/logs``) resumes it for
               ``--train_steps`` more steps on the labelled records.
               ``--skip_training`` evaluates the checkpoint as it is.
4. report      ``evaluators.model_report`` on the labelled validation records ->
               ``OUT/report`` (model_report.json + plots).
5. suite       ``evaluators.suite``: the VQHybrid MCTS agent (adversarial chance
               nodes) against Stockfish level 0 and against the imitation agent of
               the same checkpoint, ``--games`` each -> ``OUT/suite`` (results.json,
               pgn/, plots/; finished games are never replayed).

Once every stage is complete it prints where everything is and the headline
numbers, and writes them to ``OUT/summary.json``. ``--stages`` runs some stages
(in this order), ``--force`` runs them even when complete, ``--dry_run`` prints
each step (and whether it would be skipped) and creates nothing.
``--config configs/pipeline.py:paper`` selects the paper-scale configs (state
VQVAE and transition checkpoint defaults follow it). Bad input (a ``--pgn`` glob
matching nothing, a missing checkpoint, an unknown stage) is one error line and
exit code 2; a failed step is one error naming it and its log, exit code 1.
SIGTERM (``timeout``, a batch scheduler, a container stop) stops it like Ctrl-C:
the program's nodes stop cleanly (the learner saves a checkpoint), and it exits
with 143 (Ctrl-C: 130); rerunning continues.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import logging
import math
import os
import shutil
import sys
import time

from configs.data import REPO_ROOT
from pipeline.stages import STAGES
from pipeline.steps import (
    Step,
    StepError,
    learner_done,
    parse_stages,
    program_call,
    read_json,
    run_steps,
    select,
)
from runstore.runs import RunError, checkpoint_steps, find_run, latest_step

DEFAULT_PGN = str(REPO_ROOT / "fixtures" / "chess" / "games.pgn")
DEFAULT_CONFIG = "configs/pipeline.py:cpu_trunk"
STOCKFISH = "stockfish:0,movetime=0.05,threads=1,hash=16"
TRACK_STAGES = ("dataset", "labelling", "transition", "report", "suite")
REPLAY_MIN_WINDOWS = 64  # windows in the table before the learner samples
REPLAY_MAX_WINDOWS = 2048

assert set(TRACK_STAGES) <= set(STAGES)


class UsageError(StepError):
    """Bad input: reported as one line, exit code 2."""


def _repo_path(path: str) -> str:
    """``path`` as given when it exists, else relative to the repository root."""
    if os.path.isabs(path) or os.path.exists(path):
        return path
    candidate = REPO_ROOT / path
    return str(candidate) if candidate.exists() else path


def parse_args(argv: list[str] | None, prog: str | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/main", help="output directory (default runs/main)")
    p.add_argument(
        "--pgn",
        action="append",
        default=None,
        metavar="GLOB",
        help="PGN files (plain, .gz, .bz2, .xz, .zst; repeatable); default: the fixture games",
    )
    p.add_argument("--config", default=DEFAULT_CONFIG, help="pipeline config FILE.py[:ARG]")
    p.add_argument("--validation", default="hash:0.1", help="validation split of the dataset")
    p.add_argument(
        "--state_vqvae", default=None, help="state VQVAE for labelling (default: the config's)"
    )
    p.add_argument(
        "--transition_checkpoint",
        default=None,
        help="VQHybrid learner workdir or step folder to resume "
        "(default: pretrained/transition_<config's transition config>)",
    )
    p.add_argument("--train_steps", type=int, default=50, help="learner steps through Reverb")
    p.add_argument("--skip_training", action="store_true", help="evaluate the checkpoint as is")
    p.add_argument("--report_windows", type=int, default=512, help="validation windows reported")
    p.add_argument("--games", type=int, default=2, help="games per pairing of the suite")
    p.add_argument("--simulations", type=int, default=50, help="MCTS simulations per move")
    p.add_argument("--max_plies", type=int, default=200, help="games longer are drawn")
    p.add_argument("--workers", type=int, default=1, help="suite worker processes")
    p.add_argument("--stages", default=None, help="comma-separated, of " + ",".join(TRACK_STAGES))
    p.add_argument("--dry_run", action="store_true", help="print the steps, run nothing")
    p.add_argument("--force", action="store_true", help="run the chosen stages even if complete")
    p.add_argument("--echo", action="store_true", help="also print the steps' output")
    args = p.parse_args(argv)
    if args.train_steps < 0 or args.games < 1 or args.simulations < 1:
        p.error("--train_steps must be >= 0, --games and --simulations >= 1")
    return args


# ---------------------------------------------------------------- checkpoints


def resolve_checkpoint(path: str) -> tuple[str, int]:
    """(learner workdir, step) of a workdir (latest step) or a ``checkpoints/<step>`` folder."""
    try:
        run = find_run(path, "--transition_checkpoint")
    except RunError as e:
        raise UsageError(str(e)) from None
    if run.step is not None:
        return run.root, run.step
    steps = checkpoint_steps(run.root)
    if not steps:
        raise UsageError(f"checkpoint {run.root!r} has no checkpoints/<step> folder")
    return run.root, steps[-1]


def step_dir(workdir: str, step: int) -> str:
    return os.path.join(workdir, "checkpoints", str(step))


def copy_checkpoint(src_workdir: str, step: int, dst: str) -> None:
    """Copies config.json and ``checkpoints/<step>`` into ``dst`` (atomically)."""
    tmp = dst + ".copying"
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(dst, ignore_errors=True)  # a workdir without checkpoints (a failed start)
    os.makedirs(os.path.join(tmp, "checkpoints"))
    shutil.copy2(os.path.join(src_workdir, "config.json"), os.path.join(tmp, "config.json"))
    shutil.copytree(step_dir(src_workdir, step), step_dir(tmp, step))
    os.replace(tmp, dst)


def _model_defaults() -> dict:
    """The ``TransitionModelSpec`` fields that have a default, with it."""
    from networks.transition_model import TransitionModelSpec

    return {
        f.name: f.default
        for f in dataclasses.fields(TransitionModelSpec)
        if f.default is not dataclasses.MISSING
    }


def transition_program_config(config, out: dict, ckpt_config: dict, num_steps: int):
    """The pipeline config of the ``transition`` stage: small replay, one feeder."""
    from beam_jobs import schema

    batch = int(ckpt_config["batch_size"])
    group = math.gcd(batch, 8)  # windows per Reverb item (batch % group == 0)
    config.workdir = out["program"]
    config.transition.records = schema.shard_pattern(out["labelled"], "train")
    config.train_records = schema.shard_pattern(out["single"], "train")
    config.valid_records = schema.shard_pattern(out["single"], "validation")
    config.transition.num_steps = num_steps
    config.transition.unroll_steps = int(ckpt_config["unroll_steps"])
    # The learner resumes the copied checkpoint: same network, optimiser and batch.
    config.transition.overrides = {
        key: ckpt_config[key]
        for key in ("model", "optim", "loss", "batch_size", "unroll_steps")
        if key in ckpt_config
    }
    if "model" in ckpt_config:
        # A stored model config without a later field (a cpu_small run has no
        # trunk_block) means the field's default, not the pipeline config's value.
        config.transition.overrides["model"] = {**_model_defaults(), **ckpt_config["model"]}
    config.num_feeders = 1
    config.windows_per_item = group
    config.replay_min_size = max(1, REPLAY_MIN_WINDOWS // group)
    config.replay_max_size = max(REPLAY_MAX_WINDOWS, 4 * batch) // group
    # One table's worth of windows (random starts in every trajectory) is plenty for
    # a short run; a feeder that kept going would take a core from the learner.
    config.feeder_max_items = config.replay_max_size
    config.replay_checkpoint_every_s = 600.0
    return config


# ---------------------------------------------------------------- the job


@dataclasses.dataclass
class ChessJob:
    """The checked inputs of one run: arguments, pipeline config, output paths and
    the source checkpoint ``(workdir, step)``."""

    args: argparse.Namespace
    config: object
    out: dict
    source: tuple[str, int]

    @property
    def workdir(self) -> str:
        """The transition learner's workdir of the ``transition`` stage."""
        return os.path.join(self.out["program"], "transition")

    @property
    def target(self) -> int:
        return self.source[1] + self.args.train_steps

    def checkpoint(self) -> tuple[str, int] | None:
        """(step folder, step) the report and suite evaluate; None before training."""
        if self.args.skip_training:
            return step_dir(*self.source), self.source[1]
        step = latest_step(self.workdir)
        if step is None or step < self.target:
            return None
        return step_dir(self.workdir, step), step

    def require_checkpoint(self, stage: str) -> tuple[str, int]:
        found = self.checkpoint()
        if found is None:
            raise UsageError(
                f"stage {stage}: {self.workdir} has no checkpoint at step >= {self.target}; "
                "run the transition stage first"
            )
        return found


def _matches(pattern: str) -> list[str]:
    import glob

    return sorted(glob.glob(pattern))


def _check_inputs(args, config) -> tuple[str, int]:
    from beam_jobs.pgn_to_tfrecord import match_paths

    for pattern in args.pgn:
        try:
            match_paths(pattern)
        except FileNotFoundError:
            raise UsageError(f"--pgn {pattern!r} matches no files") from None
    if "," in os.path.abspath(args.out):
        raise UsageError(f"--out {args.out!r}: agent specs cannot hold a path with a comma")
    args.state_vqvae = _repo_path(args.state_vqvae or config.labelling.checkpoint)
    if not os.path.isdir(args.state_vqvae):
        raise UsageError(
            f"state VQVAE checkpoint {args.state_vqvae!r} does not exist; pass --state_vqvae"
        )
    ckpt = args.transition_checkpoint or f"pretrained/transition_{config.transition.config_name}"
    ckpt = _repo_path(ckpt)
    if not os.path.exists(ckpt):
        raise UsageError(
            f"transition checkpoint {ckpt!r} does not exist; pass --transition_checkpoint"
        )
    workdir, step = resolve_checkpoint(ckpt)
    kind = (read_json(os.path.join(workdir, "config.json")) or {}).get("path")
    if kind != "vq_hybrid":
        raise UsageError(
            f"transition checkpoint {ckpt!r} is a {kind!r} model; the main job needs a vq_hybrid one"
        )
    return workdir, step


def prepare(args) -> ChessJob:
    """The job of ``args`` (config loaded, inputs checked); UsageError naming a bad input."""
    from configs.loading import load_config

    path, colon, arg = args.config.partition(":")
    try:
        config = load_config(_repo_path(path) + colon + arg)
    except (OSError, ValueError, KeyError, AttributeError) as e:
        raise UsageError(f"--config {args.config}: {e}") from None
    args.pgn = args.pgn or [DEFAULT_PGN]
    source = _check_inputs(args, config)
    root = os.path.abspath(args.out)
    out = {
        "root": root,
        "single": os.path.join(root, "data", "single"),
        "labelled": os.path.join(root, "data", "labelled"),
        "program": os.path.join(root, "program"),
        "report": os.path.join(root, "report"),
        "suite": os.path.join(root, "suite"),
        "logs": os.path.join(root, "logs"),
    }
    return ChessJob(args, config, out, source)


# ---------------------------------------------------------------- steps


def _module(name: str, *argv: str) -> list[str]:
    return [sys.executable, "-m", name, *argv]


def dataset_step(job: ChessJob) -> Step:
    from beam_jobs import schema

    args, data_dir = job.args, job.out["single"]
    stats_path = os.path.join(data_dir, "stats.json")
    argv = [a for pattern in args.pgn for a in ("--input", pattern)]
    argv += ["--output_dir", data_dir, "--view", "single", "--validation", args.validation]
    argv.append("--overwrite")

    def check_splits(stats: dict) -> None:
        for split in schema.SPLITS:
            if not _matches(schema.shard_pattern(data_dir, split)):
                raise UsageError(
                    f"the {split} split of {data_dir} is empty ({stats.get('games_kept')} "
                    f"games kept from {args.pgn}); give more games or another --validation"
                )

    def done():
        stats = read_json(stats_path)
        if stats is None:
            return None
        job_info = stats.get("job", {})
        if job_info.get("inputs") != args.pgn or job_info.get("validation") != args.validation:
            raise UsageError(
                f"{data_dir} was built from {job_info.get('inputs')} (validation "
                f"{job_info.get('validation')}), not {args.pgn} ({args.validation}); "
                "choose another --out or delete it"
            )
        check_splits(stats)
        return f"{stats_path} exists"

    def call():
        from beam_jobs import pgn_to_tfrecord

        pgn_to_tfrecord.run(argv)
        stats = read_json(stats_path) or {}
        check_splits(stats)
        return f"{stats.get('games_kept')} games, {stats.get('positions', '?')} positions"

    return Step(
        "dataset",
        "dataset",
        f"Beam job on {', '.join(args.pgn)} -> {data_dir}",
        call=call,
        command=_module("beam_jobs.pgn_to_tfrecord", *argv),
        done=done,
        inputs=tuple(args.pgn),
        outputs=(data_dir,),
    )


def labelling_step(job: ChessJob) -> Step:
    from beam_jobs import schema
    from pipeline import label_codes

    args, labelled = job.args, job.out["labelled"]
    records = [schema.shard_pattern(job.out["single"], split) for split in schema.SPLITS]
    summary = os.path.join(labelled, "labelling.json")

    def done():
        labeller = label_codes.labelled_by(labelled)
        if labeller is None:
            return None
        if labeller.rpartition("@")[0] != os.path.abspath(args.state_vqvae):
            raise UsageError(
                f"{labelled} holds codes of {labeller.rpartition('@')[0]!r}, not of "
                f"{args.state_vqvae!r}; choose another --out or delete it"
            )
        return f"{summary} exists"

    def require():
        for pattern in records:
            if not _matches(pattern):
                raise UsageError(f"stage labelling: no records {pattern}; run the dataset stage")

    def call():
        label_codes.label(args.state_vqvae, records, labelled, overwrite=True)
        info = read_json(summary) or {}
        return f"{sum(info.get('steps', {}).values())} steps labelled"

    command = ["--checkpoint", args.state_vqvae, "--output_dir", labelled, "--overwrite"]
    command += [a for pattern in records for a in ("--records", pattern)]
    return Step(
        "labelling",
        "labelling",
        f"codes of {args.state_vqvae} -> {labelled}",
        call=call,
        command=_module("pipeline.label_codes", *command),
        done=done,
        require=require,
        inputs=(job.out["single"], args.state_vqvae),
        outputs=(labelled,),
    )


def transition_step(job: ChessJob) -> Step:
    """The program's ``transition`` stage resuming the copied checkpoint (a program step)."""
    from beam_jobs import schema

    if job.args.skip_training:
        return Step(
            "transition",
            "transition",
            done=lambda: "--skip_training: the checkpoint is evaluated as it is",
        )
    src_workdir, src_step = job.source
    workdir, target = job.workdir, job.target
    logs = os.path.join(job.out["program"], "logs")
    records = schema.shard_pattern(job.out["labelled"], "train")

    def require():
        if not _matches(records):
            raise UsageError(f"stage transition: no records {records}; run the labelling stage")

    def prepare_workdir():
        if not checkpoint_steps(workdir):
            copy_checkpoint(src_workdir, src_step, workdir)

    def build():
        from pipeline.stages import build_program

        ckpt_config = read_json(os.path.join(workdir, "config.json"))
        config = copy.deepcopy(job.config)
        config = transition_program_config(config, job.out, ckpt_config, target)
        return build_program(config, ("transition",))

    launch_program = program_call(build, "local")

    def call():
        launch_program()
        step = latest_step(workdir)
        if step is None or step < target:
            raise RuntimeError(
                f"transition learner ended at step {step}, not {target}; "
                f"see {os.path.join(logs, 'transition_learner.log')}"
            )
        return f"trained to step {step}"

    return Step(
        "transition",
        "transition",
        f"transition learner from step {latest_step(workdir) or src_step} to {target} via "
        f"Reverb (node logs in {logs})",
        call=call,
        done=lambda: learner_done(workdir, target),
        require=require,
        prepare=prepare_workdir,
        inputs=(job.out["labelled"], src_workdir),
        outputs=(workdir,),
    )


def report_step(job: ChessJob) -> Step:
    from beam_jobs import schema
    from evaluators import model_report

    args, report_dir = job.args, job.out["report"]
    path = os.path.join(report_dir, model_report.REPORT_FILE)
    records = schema.shard_pattern(job.out["labelled"], "validation")

    def argv(checkpoint: str) -> list[str]:
        return [
            "--checkpoint", checkpoint,
            "--records", records,
            "--out", report_dir,
            "--windows", str(args.report_windows),
            "--batch_size", "64",
        ]  # fmt: skip

    def done():
        found = job.checkpoint()
        report = read_json(path)
        if (
            found is not None
            and report is not None
            and report.get("checkpoint") == os.path.abspath(found[0])
            and report.get("windows_requested") == args.report_windows
        ):
            return f"{path} exists for step {report.get('step')}"
        return None

    def call():
        report = model_report.main(argv(job.require_checkpoint("report")[0]))
        return f"{report['windows']} windows, root top-1 {_fmt(report['root'], 'policy_top1')}"

    found = job.checkpoint()
    return Step(
        "report",
        "report",
        f"model report on the labelled validation -> {report_dir}",
        call=call,
        command=_module("evaluators.model_report", *argv(found[0] if found else "CHECKPOINT")),
        done=done,
        require=lambda: job.require_checkpoint("report"),
        inputs=(records,),
        outputs=(path,),
    )


def suite_pairings(checkpoint: str, step: int, args) -> list:
    from evaluators.suite import Pairing

    agent = (
        f"vq_hybrid,checkpoint={checkpoint},simulations={args.simulations},chance_mode=adversarial"
    )
    who = f"vq_hybrid step {step} {args.simulations} sims adversarial"
    return [
        Pairing(
            agent,
            STOCKFISH,
            args.games,
            f"{who} vs stockfish:0",
            (("agent_label", "vq_hybrid"), ("stockfish_level", 0)),
        ),
        Pairing(
            agent,
            f"imitation,checkpoint={checkpoint}",
            args.games,
            f"{who} vs imitation step {step}",
            (("agent_label", "vq_hybrid"), ("opponent_agent", "imitation")),
        ),
    ]


def _unplayed(job: ChessJob) -> tuple[list, int] | None:
    """(pairings, games still to play) of the current checkpoint; None before training."""
    from evaluators.suite import load_finished

    found = job.checkpoint()
    if found is None:
        return None
    pairings = suite_pairings(*found, job.args)
    done = load_finished(os.path.join(job.out["suite"], "games.jsonl"))
    return pairings, sum(1 for p in pairings for i in range(p.games) if (p.name, i) not in done)


def suite_step(job: ChessJob) -> Step:
    args, suite_dir = job.args, job.out["suite"]
    results = os.path.join(suite_dir, "results.json")

    def done():
        state = _unplayed(job)
        if state is None or state[1] or not os.path.exists(results):
            return None
        return f"all {len(state[0]) * args.games} games played earlier"

    def call():
        from evaluators.suite import run_suite

        job.require_checkpoint("suite")
        pairings, todo = _unplayed(job)
        run_suite(
            pairings,
            suite_dir,
            workers=args.workers,
            max_plies=args.max_plies,
            progress=True,
            games_per_batch=args.games,
        )
        return f"{todo} games played"

    return Step(
        "suite",
        "suite",
        f"vq_hybrid MCTS ({args.simulations} sims) vs stockfish:0 and vs imitation, "
        f"{args.games} games each -> {suite_dir}",
        call=call,
        done=done,
        require=lambda: job.require_checkpoint("suite"),
        inputs=(job.workdir,),
        outputs=(results,),
    )


STEPS = (dataset_step, labelling_step, transition_step, report_step, suite_step)


def build_steps(job: ChessJob) -> list[Step]:
    """The chess track's steps, one per stage of ``TRACK_STAGES``."""
    return [make(job) for make in STEPS]


# ---------------------------------------------------------------- summary


def _fmt(section: dict, key: str) -> str:
    value = section.get(key)
    return "n/a" if value is None else f"{value:.3f}"


def summarize(out: dict, checkpoint: str, report: dict, results: dict) -> dict:
    pairings = {}
    for e in results["pairings"]:
        t = e["total"]
        pairings[e["name"]] = {
            "opponent": e["opponent"],
            "games": t["games"],
            "wins": t["wins"],
            "draws": t["draws"],
            "losses": t["losses"],
            "score": t["score"],
        }
    suite_dir = out["suite"]
    summary = {
        "checkpoint": os.path.abspath(checkpoint),
        "step": report.get("step"),
        "dataset": out["single"],
        "labelled": out["labelled"],
        "report": os.path.join(out["report"], "model_report.json"),
        "report_plots": [os.path.join(out["report"], p) for p in report.get("plots", [])],
        "root_policy_top1": report["root"].get("policy_top1"),
        "root_policy_top1_legal": report["root"].get("policy_top1_legal"),
        "suite_results": os.path.join(suite_dir, "results.json"),
        "suite_plots": results.get("plots", []),
        "pgn": results["pgn"],
        "pairings": pairings,
    }
    return summary


def print_summary(summary: dict, elapsed: float) -> None:
    lines = [
        f"main job finished in {elapsed:.0f} s",
        f"  checkpoint        {summary['checkpoint']} (step {summary['step']})",
        f"  dataset           {summary['dataset']} (labelled: {summary['labelled']})",
        f"  model report      {summary['report']}",
        *(f"    plot            {p}" for p in summary["report_plots"]),
        "  root top-1 move accuracy "
        f"{_fmt(summary, 'root_policy_top1')} (legal moves only: "
        f"{_fmt(summary, 'root_policy_top1_legal')})",
        f"  suite results     {summary['suite_results']}",
        *(f"    plot            {p}" for p in summary["suite_plots"]),
        *(f"    games           {p}" for p in summary["pgn"]),
    ]
    for name, p in summary["pairings"].items():
        lines.append(
            f"  {name}: score {p['score']:.3f} over {p['games']} games "
            f"(+{p['wins']} ={p['draws']} -{p['losses']})"
        )
    print("\n".join(lines), flush=True)


def write_summary(job: ChessJob) -> dict:
    """``OUT/summary.json`` from the report and suite outputs of the current checkpoint."""
    from evaluators import model_report

    checkpoint, _ = job.require_checkpoint("summary")
    report = read_json(os.path.join(job.out["report"], model_report.REPORT_FILE))
    results = read_json(os.path.join(job.out["suite"], "results.json"))
    pairings = suite_pairings(checkpoint, report["step"], job.args)
    results["pgn"] = [os.path.join(job.out["suite"], "pgn", f"{p.slug}.pgn") for p in pairings]
    summary = summarize(job.out, checkpoint, report, results)
    with open(os.path.join(job.out["root"], "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    return summary


# ---------------------------------------------------------------- main


def run(args) -> dict | None:
    """Runs (or with ``--dry_run`` prints) the chosen steps; returns the summary once
    every stage is complete, else None."""
    began = time.time()
    job = prepare(args)
    steps = build_steps(job)
    try:
        chosen = select(steps, parse_stages(args.stages), TRACK_STAGES)
    except StepError as e:
        raise UsageError(f"--stages: {e}") from None
    root = job.out["root"]
    print(
        f"main job -> {root} (config {args.config}, checkpoint {job.source[0]} step {job.source[1]})",
        flush=True,
    )
    if not args.dry_run:
        os.makedirs(root, exist_ok=True)
    run_steps(chosen, job.out["logs"], dry_run=args.dry_run, force=args.force, echo=args.echo)
    if args.dry_run:
        return None
    if not all(step.done() for step in steps):
        print(
            f"main job: stages {','.join(s.name for s in chosen)} done in "
            f"{time.time() - began:.0f} s; {root}/summary.json follows once every stage is",
            flush=True,
        )
        return None
    summary = write_summary(job)
    print_summary(summary, time.time() - began)
    return summary


def main(argv: list[str] | None = None, run=run, prog: str | None = None) -> int:
    """The command line; exit codes 0, 1 (a failed step), 2 (bad input), 130, 143."""
    args = parse_args(argv, prog)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    for handler in logging.getLogger().handlers:  # Beam's import-time note on GCP clients
        handler.addFilter(lambda record: "apitools not found" not in record.getMessage())
    from pipeline import signals

    try:
        with signals.raise_on_sigterm():
            run(args)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except StepError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except signals.Terminated:
        print("terminated (SIGTERM); rerun the same command to continue", file=sys.stderr)
        return signals.EXIT_SIGTERM
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to continue", file=sys.stderr)
        return 130
    return 0
