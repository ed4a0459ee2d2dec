"""The chess track (``pipeline.chess_steps``; ``pipeline.main_job`` and
``pipeline.run chess``): end to end on a few fixture games and a tiny VQHybrid
checkpoint, its dry run, stage selection and bad inputs."""

from __future__ import annotations

import json
import os

import pytest

from pipeline import main_job
from pipeline import run as pipeline_run
from tests.beam_jobs.conftest import FIXTURE_PGN


def tiny_hybrid_checkpoint(workdir: str) -> str:
    """A 2-step VQHybrid learner workdir with tiny stacks and the state VQVAE's codes."""
    from learners.transition.learner import TransitionLearner
    from tests.learners.test_transition import real_windows, tiny_config

    config = tiny_config("vq_hybrid", m=2)
    # The labelled records carry 2 codebooks of 64 codes (pretrained/state_vqvae_cpu_small).
    config.model.update(hidden=8, head_hidden=8, codebook_size=64, num_codebooks=2)
    config.batch_size = 4
    config.checkpoint_every = 2
    windows = [real_windows(4, 2, seed=i, num_codebooks=2, k=64) for i in range(3)]
    TransitionLearner(config).train(
        lambda start: iter(windows[start:]), workdir, 2, tensorboard=False
    )
    return workdir


@pytest.fixture(scope="module")
def tiny_hybrid(tmp_path_factory):
    return tiny_hybrid_checkpoint(str(tmp_path_factory.mktemp("tiny_hybrid")))


def write_games(path, count: int) -> str:
    """The first ``count`` fixture games (their validation split is not empty)."""
    games = FIXTURE_PGN.read_text().split("[Event ")[1 : count + 1]
    path.write_text("".join("[Event " + g.rstrip() + "\n\n" for g in games))
    return str(path)


STAGES = ("dataset", "labelling", "transition", "report", "suite")


def fake_hybrid(path) -> str:
    """A VQHybrid workdir as the input checks see it (a config and a step folder)."""
    (path / "checkpoints" / "3").mkdir(parents=True)
    (path / "config.json").write_text(json.dumps({"path": "vq_hybrid"}))
    return str(path)


def _lines(path) -> int:
    with open(path) as f:
        return sum(1 for _ in f)


@pytest.mark.slow
def test_main_job_runs_every_stage_then_skips_them(tmp_path, tiny_hybrid, stockfish_path, capsys):
    out = tmp_path / "main"
    argv = [
        "--out", str(out),
        "--pgn", write_games(tmp_path / "games.pgn", 12),
        "--transition_checkpoint", tiny_hybrid,
        "--train_steps", "2",
        "--games", "1",
        "--simulations", "4",
        "--max_plies", "16",
        "--report_windows", "64",
    ]  # fmt: skip
    assert main_job.main(argv) == 0
    first = capsys.readouterr().out
    for stage in STAGES:
        assert f"{stage}: " in first and f"{stage}: skipped" not in first
        assert (out / "logs" / f"{stage}.log").exists()
    assert "labelled records" not in first  # the steps' own output is in their logs
    stats = json.loads((out / "data" / "single" / "stats.json").read_text())
    assert stats["games_kept"] == 12
    labelling = json.loads((out / "data" / "labelled" / "labelling.json").read_text())
    assert "state_vqvae_cpu_small" in labelling["labeller"]
    # The learner resumed the copied step-2 checkpoint and trained 2 steps from Reverb.
    workdir = out / "program" / "transition"
    assert main_job.checkpoint_steps(str(workdir))[-1] == 4
    logs = out / "program" / "logs"
    assert "resumed from step 2" in (logs / "transition_learner.log").read_text()
    assert "replay server at" in (logs / "transition_replay.log").read_text()
    assert "inserted" in (logs / "transition_feeder_0.log").read_text()
    report = json.loads((out / "report" / "model_report.json").read_text())
    assert report["step"] == 4 and report["path"] == "vq_hybrid"
    assert all((out / "report" / p).exists() for p in report["plots"])
    results = json.loads((out / "suite" / "results.json").read_text())
    assert len(results["pairings"]) == 2
    assert {p["opponent"].split(",")[0] for p in results["pairings"]} == {
        "stockfish:0",
        "imitation",
    }
    assert all(p["total"]["games"] == 1 for p in results["pairings"])
    assert len(os.listdir(out / "suite" / "pgn")) == 2 and results["plots"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["step"] == 4 and len(summary["pairings"]) == 2
    assert "root top-1 move accuracy" in first

    games = out / "suite" / "games.jsonl"
    assert _lines(games) == 2
    assert main_job.main(argv) == 0
    second = capsys.readouterr().out
    for stage in STAGES:
        assert f"{stage}: skipped" in second
    assert "root top-1 move accuracy" in second  # the summary again
    assert _lines(games) == 2  # no game replayed
    assert main_job.checkpoint_steps(str(workdir))[-1] == 4

    # --force with --stages: only the report runs again, through pipeline.run
    report_time = os.path.getmtime(out / "report" / "model_report.json")
    rest = argv[argv.index("--pgn") :]
    assert (
        pipeline_run.main(["chess", "--out", str(out), *rest, "--stages", "report", "--force"]) == 0
    )
    third = capsys.readouterr().out
    assert "report: skipped" not in third and "[1/1] report" in third
    assert os.path.getmtime(out / "report" / "model_report.json") > report_time
    assert _lines(games) == 2


def test_bad_inputs_are_one_error_and_exit_code_2(tmp_path, capsys):
    missing = str(tmp_path / "nothing-*.pgn")
    assert main_job.main(["--out", str(tmp_path / "o"), "--pgn", missing]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"error: --pgn {missing!r} matches no files"
    assert not (tmp_path / "o").exists()

    muzero = tmp_path / "muzero"
    (muzero / "checkpoints" / "3").mkdir(parents=True)
    (muzero / "config.json").write_text(json.dumps({"path": "muzero_two_player"}))
    argv = ["--out", str(tmp_path / "o"), "--transition_checkpoint", str(muzero)]
    assert main_job.main(argv) == 2
    assert "needs a vq_hybrid one" in capsys.readouterr().err
    argv = ["--out", str(tmp_path / "o"), "--transition_checkpoint", str(tmp_path / "nope")]
    assert main_job.main(argv) == 2
    assert "does not exist" in capsys.readouterr().err


def test_dry_run_lists_the_stages_and_creates_nothing(tmp_path, capsys):
    out = tmp_path / "o"
    argv = ["--out", str(out), "--transition_checkpoint", fake_hybrid(tmp_path / "ckpt")]
    assert pipeline_run.main(["chess", *argv, "--dry_run"]) == 0
    text = capsys.readouterr().out
    headers = [line for line in text.splitlines() if line.startswith("# [")]
    assert [h.split("] ")[1].split(":")[0] for h in headers] == list(STAGES)
    assert "-m beam_jobs.pgn_to_tfrecord --input" in text and "-m pipeline.label_codes" in text
    assert "transition learner from step 3 to 53 via Reverb" in text
    assert not out.exists()
    assert main_job.main([*argv, "--dry_run", "--stages", "suite,dataset"]) == 0
    headers = [line for line in capsys.readouterr().out.splitlines() if line.startswith("# [")]
    assert [h.split("] ")[1].split(":")[0] for h in headers] == ["dataset", "suite"]


def test_unknown_stage_is_an_error_naming_it(tmp_path, capsys):
    argv = ["--out", str(tmp_path / "o"), "--transition_checkpoint", fake_hybrid(tmp_path / "c")]
    assert pipeline_run.main(["chess", *argv, "--stages", "dataset,training"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --stages: unknown stage(s) ['training']; known: ['dataset'")
    assert not (tmp_path / "o").exists()


def test_a_stage_without_its_input_says_which_stage_to_run(tmp_path, capsys):
    argv = ["--out", str(tmp_path / "o"), "--transition_checkpoint", fake_hybrid(tmp_path / "c")]
    assert main_job.main([*argv, "--stages", "report"]) == 2
    err = capsys.readouterr().err
    assert "stage report:" in err and "run the transition stage first" in err
