"""The main job: the whole chess pipeline at small scale, end to end, resumable.

    python -m pipeline.main_job [--out runs/main] [--pgn GLOB ...] \\
        [--config configs/pipeline.py:cpu_small] [--train_steps 50] [--games 2] \\
        [--simulations 50] [--transition_checkpoint DIR] [--skip_training]

Stages (each prints one line with its elapsed time; a stage whose output is
already complete is skipped, so rerunning the command continues):

1. dataset     ``beam_jobs.pgn_to_tfrecord`` on ``--pgn`` (default: the project's
               240 fixture games) -> ``OUT/data/single`` (single-player view,
               validation split ``hash:0.1``).
2. labelling   ``pipeline.label_codes`` with the state VQVAE (default: the
               committed ``pretrained/state_vqvae_cpu_small``) -> ``OUT/data/labelled``.
3. training    the VQHybrid checkpoint (default: the committed
               ``pretrained/transition_vq_hybrid_cpu_small``) is copied to
               ``OUT/program/transition`` and the program's ``transition`` stage
               (Reverb replay server + feeder + transition learner, local
               launcher, logs in ``OUT/program/logs``) resumes it for
               ``--train_steps`` more steps on the labelled records.
               ``--skip_training`` evaluates the checkpoint as it is.
4. report      ``evaluators.model_report`` on the labelled validation records ->
               ``OUT/report`` (model_report.json + plots).
5. evaluation  a suite (``evaluators.suite``): the VQHybrid MCTS agent (adversarial
               chance nodes) against Stockfish level 0 and against the imitation
               agent of the same checkpoint, ``--games`` each -> ``OUT/suite``
               (results.json, pgn/, plots/; finished games are never replayed).

At the end it prints where everything is and the headline numbers, and writes
them to ``OUT/summary.json``. ``--config configs/pipeline.py:paper`` selects the
paper-scale configs (state VQVAE and transition checkpoint defaults follow it).
Bad input (a ``--pgn`` glob matching nothing, a missing checkpoint) is one
error line and exit code 2. SIGTERM (``timeout``, a batch scheduler, a container
stop) stops it like Ctrl-C: the program's nodes stop cleanly (the learner saves
a checkpoint), and it exits with 143; rerunning continues.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import math
import os
import shutil
import sys
import time

from configs.data import REPO_ROOT
from runstore.runs import RunError, checkpoint_steps, find_run

DEFAULT_PGN = str(REPO_ROOT / "fixtures" / "chess" / "games.pgn")
DEFAULT_CONFIG = "configs/pipeline.py:cpu_small"
STOCKFISH = "stockfish:0,movetime=0.05,threads=1,hash=16"
NUM_STAGES = 5
REPLAY_MIN_WINDOWS = 64  # windows in the table before the learner samples
REPLAY_MAX_WINDOWS = 2048


class UsageError(Exception):
    """Bad input: reported as one line, exit code 2."""


def _repo_path(path: str) -> str:
    """``path`` as given when it exists, else relative to the repository root."""
    if os.path.isabs(path) or os.path.exists(path):
        return path
    candidate = REPO_ROOT / path
    return str(candidate) if candidate.exists() else path


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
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
    args = p.parse_args(argv)
    if args.train_steps < 0 or args.games < 1 or args.simulations < 1:
        p.error("--train_steps must be >= 0, --games and --simulations >= 1")
    return args


class Progress:
    """One line per stage: ``[i/N] name: what (elapsed)``."""

    def __init__(self):
        self.began = time.time()
        self.index = 0

    def start(self, name: str, what: str) -> float:
        self.index += 1
        print(f"[{self.index}/{NUM_STAGES}] {name}: {what} ...", flush=True)
        return time.time()

    def done(self, name: str, t0: float, what: str = "done") -> None:
        print(f"[{self.index}/{NUM_STAGES}] {name}: {what} in {time.time() - t0:.1f} s", flush=True)

    def skip(self, name: str, why: str) -> None:
        self.index += 1
        print(f"[{self.index}/{NUM_STAGES}] {name}: skipped ({why})", flush=True)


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


def _read_json(path: str) -> dict | None:
    try:
        with open(path) as f:
            return json.load(f)
    except (FileNotFoundError, json.JSONDecodeError):
        return None


# ---------------------------------------------------------------- stages


def stage_dataset(args, out: dict, progress: Progress) -> dict:
    from beam_jobs import pgn_to_tfrecord, schema

    data_dir = out["single"]
    stats_path = os.path.join(data_dir, "stats.json")
    stats = _read_json(stats_path)
    if stats is not None:
        job = stats.get("job", {})
        if job.get("inputs") != args.pgn or job.get("validation") != args.validation:
            raise UsageError(
                f"{data_dir} was built from {job.get('inputs')} (validation "
                f"{job.get('validation')}), not {args.pgn} ({args.validation}); "
                "choose another --out or delete it"
            )
        progress.skip("dataset", f"{stats_path} exists")
    else:
        t0 = progress.start("dataset", f"Beam job on {', '.join(args.pgn)} -> {data_dir}")
        argv = [a for pattern in args.pgn for a in ("--input", pattern)]
        argv += ["--output_dir", data_dir, "--view", "single", "--validation", args.validation]
        pgn_to_tfrecord.run([*argv, "--overwrite"])
        stats = _read_json(stats_path)
        progress.done(
            "dataset",
            t0,
            f"{stats.get('games_kept')} games, {stats.get('positions', '?')} positions",
        )
    for split in schema.SPLITS:
        if not _matches(schema.shard_pattern(data_dir, split)):
            raise UsageError(
                f"the {split} split of {data_dir} is empty ({stats.get('games_kept')} games "
                f"kept from {args.pgn}); give more games or another --validation"
            )
    return stats


def _matches(pattern: str) -> list[str]:
    import glob

    return sorted(glob.glob(pattern))


def stage_labelling(args, out: dict, progress: Progress) -> None:
    from beam_jobs import schema
    from pipeline import label_codes

    summary = os.path.join(out["labelled"], "labelling.json")
    info = _read_json(summary)
    if info is not None:
        labeller = info.get("labeller", "").rpartition("@")[0]
        if labeller != os.path.abspath(args.state_vqvae):
            raise UsageError(
                f"{out['labelled']} holds codes of {labeller!r}, not of {args.state_vqvae!r}; "
                "choose another --out or delete it"
            )
        progress.skip("labelling", f"{summary} exists")
        return
    t0 = progress.start("labelling", f"codes of {args.state_vqvae} -> {out['labelled']}")
    argv = ["--checkpoint", args.state_vqvae, "--output_dir", out["labelled"], "--overwrite"]
    for split in schema.SPLITS:
        argv += ["--records", schema.shard_pattern(out["single"], split)]
    with contextlib.redirect_stdout(io.StringIO()):  # its one line would repeat ours
        label_codes.run(argv)
    info = _read_json(summary) or {}
    progress.done("labelling", t0, f"{sum(info.get('steps', {}).values())} steps labelled")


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
    config.num_feeders = 1
    config.windows_per_item = group
    config.replay_min_size = max(1, REPLAY_MIN_WINDOWS // group)
    config.replay_max_size = max(REPLAY_MAX_WINDOWS, 4 * batch) // group
    # One table's worth of windows (random starts in every trajectory) is plenty for
    # a short run; a feeder that kept going would take a core from the learner.
    config.feeder_max_items = config.replay_max_size
    config.replay_checkpoint_every_s = 600.0
    return config


def stage_training(args, config, out: dict, source: tuple[str, int], progress: Progress) -> str:
    """Resumes the copied checkpoint through Reverb; returns the checkpoint step folder."""
    src_workdir, src_step = source
    if args.skip_training:
        progress.skip("training", "--skip_training: the checkpoint is evaluated as it is")
        return step_dir(src_workdir, src_step)
    workdir = os.path.join(out["program"], "transition")
    target = src_step + args.train_steps
    if not checkpoint_steps(workdir):
        copy_checkpoint(src_workdir, src_step, workdir)
    steps = checkpoint_steps(workdir)
    if steps[-1] >= target:
        progress.skip("training", f"{workdir} is at step {steps[-1]}")
        return step_dir(workdir, steps[-1])
    from pipeline.launchers import launch
    from pipeline.stages import build_program

    t0 = progress.start(
        "training",
        f"transition learner from step {steps[-1]} to {target} via Reverb "
        f"(logs in {os.path.join(out['program'], 'logs')})",
    )
    ckpt_config = _read_json(os.path.join(workdir, "config.json"))
    config = transition_program_config(config, out, ckpt_config, target)
    program = build_program(config, ("transition",))
    status = launch(program, "local")
    learner = status.get("transition_learner", {})
    steps = checkpoint_steps(workdir)
    if learner.get("status") != "done" or not steps or steps[-1] < target:
        raise RuntimeError(
            f"transition learner ended {learner} at step {steps[-1] if steps else None}; "
            f"see {os.path.join(out['program'], 'logs', 'transition_learner.log')}"
        )
    progress.done("training", t0, f"trained to step {steps[-1]}")
    return step_dir(workdir, steps[-1])


def stage_report(args, out: dict, checkpoint: str, progress: Progress) -> dict:
    from beam_jobs import schema
    from evaluators import model_report

    path = os.path.join(out["report"], model_report.REPORT_FILE)
    report = _read_json(path)
    if (
        report is not None
        and report.get("checkpoint") == os.path.abspath(checkpoint)
        and report.get("windows_requested") == args.report_windows
    ):
        progress.skip("report", f"{path} exists for step {report.get('step')}")
        return report
    t0 = progress.start("report", f"model report on the labelled validation -> {out['report']}")
    with contextlib.redirect_stdout(io.StringIO()):  # the root metrics, summarised below
        report = model_report.main(
            [
                "--checkpoint",
                checkpoint,
                "--records",
                schema.shard_pattern(out["labelled"], "validation"),
                "--out",
                out["report"],
                "--windows",
                str(args.report_windows),
                "--batch_size",
                "64",
            ]
        )
    progress.done(
        "report",
        t0,
        f"{report['windows']} windows, root top-1 {_fmt(report['root'], 'policy_top1')}",
    )
    return report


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


def stage_suite(args, out: dict, checkpoint: str, step: int, progress: Progress) -> dict:
    """Plays the unfinished games of the suite; returns results.json plus ``pgn`` paths."""
    from evaluators.suite import load_finished, run_suite, write_reports

    pairings = suite_pairings(checkpoint, step, args)
    pgn = [os.path.join(out["suite"], "pgn", f"{p.slug}.pgn") for p in pairings]
    done = load_finished(os.path.join(out["suite"], "games.jsonl"))
    todo = sum(1 for p in pairings for i in range(p.games) if (p.name, i) not in done)
    if not todo:
        progress.skip("evaluation", f"all {len(pairings) * args.games} games played earlier")
        return {**write_reports(pairings, done, out["suite"]), "pgn": pgn}
    t0 = progress.start(
        "evaluation",
        f"{todo} games: vq_hybrid MCTS ({args.simulations} sims) vs stockfish:0 and vs "
        f"imitation -> {out['suite']}",
    )
    results = run_suite(
        pairings,
        out["suite"],
        workers=args.workers,
        max_plies=args.max_plies,
        progress=True,
        games_per_batch=args.games,
    )
    progress.done("evaluation", t0, f"{todo} games played")
    return {**results, "pgn": pgn}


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


# ---------------------------------------------------------------- main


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
    kind = (_read_json(os.path.join(workdir, "config.json")) or {}).get("path")
    if kind != "vq_hybrid":
        raise UsageError(
            f"transition checkpoint {ckpt!r} is a {kind!r} model; the main job needs a vq_hybrid one"
        )
    return workdir, step


def run(args) -> dict:
    from configs.loading import load_config

    began = time.time()
    config_spec = args.config
    path, colon, arg = config_spec.partition(":")
    try:
        config = load_config(_repo_path(path) + colon + arg)
    except (OSError, ValueError, KeyError, AttributeError) as e:
        raise UsageError(f"--config {config_spec}: {e}") from None
    args.pgn = args.pgn or [DEFAULT_PGN]
    source = _check_inputs(args, config)
    root = os.path.abspath(args.out)
    out = {
        "single": os.path.join(root, "data", "single"),
        "labelled": os.path.join(root, "data", "labelled"),
        "program": os.path.join(root, "program"),
        "report": os.path.join(root, "report"),
        "suite": os.path.join(root, "suite"),
    }
    os.makedirs(root, exist_ok=True)
    print(f"main job -> {root} (config {config_spec}, checkpoint {source[0]} step {source[1]})")
    progress = Progress()
    stage_dataset(args, out, progress)
    stage_labelling(args, out, progress)
    checkpoint = stage_training(args, config, out, source, progress)
    report = stage_report(args, out, checkpoint, progress)
    results = stage_suite(args, out, checkpoint, report["step"], progress)
    summary = summarize(out, checkpoint, report, results)
    with open(os.path.join(root, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print_summary(summary, time.time() - began)
    return summary


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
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
    except signals.Terminated:
        print("terminated (SIGTERM); rerun the same command to continue", file=sys.stderr)
        return signals.EXIT_SIGTERM
    except KeyboardInterrupt:
        print("interrupted; rerun the same command to continue", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
