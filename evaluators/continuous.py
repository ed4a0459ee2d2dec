"""Continuous evaluation: watch a learner's checkpoints, evaluate each new one.

    python -m evaluators.continuous --checkpoint_dir RUN/checkpoints --logdir RUN/eval \
        --agent "AGENT_SPEC_WITH_{checkpoint}" [--opponent stockfish:0 ...] [--games 4]

For every new checkpoint (Orbax step folders ``CHECKPOINT_DIR/<step>``) it plays a
small suite (the agent built from the checkpoint against each opponent, colours
alternating) and optionally runs a model report, then writes to TensorBoard,
which is the dashboard:

* scalars over training steps: ``eval/<opponent>/score``, win/draw/loss rates,
  Elo difference, plus every scalar the report returns;
* images: the suite's score plot (and report plots) at that step;
* text: the PGN of one game of that step.

Evaluated steps are remembered in ``LOGDIR/evaluated.json``, so a restarted
evaluator never evaluates a checkpoint twice. As a program node
(``continuous_evaluator_node``) it runs until the program stops it and then
makes a final pass, so the last checkpoint is always evaluated.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import json
import logging
import os
import re
import sys
import time

import numpy as np

from evaluators import suite

log = logging.getLogger(__name__)
_STEP_DIR = re.compile(r"^\d+$")


@dataclasses.dataclass(frozen=True)
class ContinuousEvalConfig:
    """What to evaluate and where to write it.

    Attributes:
      checkpoint_dir: directory of Orbax step folders to watch.
      logdir: TensorBoard log directory (the dashboard) and evaluator state.
      agent_template: agent spec with ``{checkpoint}`` (the step folder) and
        optionally ``{step}``, e.g. ``"imitation,checkpoint={checkpoint}"``.
      opponents: opponent specs of the small suite.
      games_per_opponent: games per opponent (colours alternate).
      max_plies: adjudication cap of the suite games.
      report: optional ``"module:function"`` called as ``fn(checkpoint, step)``
        returning ``{"scalars": {...}, "images": [png paths], "text": {...}}``.
      report_records: optional glob of validation trajectories: runs
        ``evaluators.model_report`` on each checkpoint (``report_windows``
        windows) and adds its scalars and plots to the dashboard.
      poll_s: seconds between directory scans.
      workers: suite worker processes.
    """

    checkpoint_dir: str
    logdir: str
    agent_template: str
    opponents: tuple[str, ...] = ("stockfish:0",)
    games_per_opponent: int = 2
    max_plies: int = 300
    report: str | None = None
    report_records: str | None = None
    report_windows: int = 512
    poll_s: float = 30.0
    workers: int = 1


def list_checkpoints(checkpoint_dir: str) -> list[int]:
    """Sorted steps of the finished checkpoints (numeric folders; temp folders skipped)."""
    if not os.path.isdir(checkpoint_dir):
        return []
    return sorted(
        int(d)
        for d in os.listdir(checkpoint_dir)
        if _STEP_DIR.match(d) and os.path.isdir(os.path.join(checkpoint_dir, d))
    )


class ContinuousEvaluator:
    """Evaluates new checkpoints and writes TensorBoard summaries."""

    def __init__(self, config: ContinuousEvalConfig):
        if "{checkpoint}" not in config.agent_template and "{step}" not in config.agent_template:
            log.warning(
                "agent template %r names no {checkpoint}: every step plays the same agent",
                config.agent_template,
            )
        self.config = config
        os.makedirs(config.logdir, exist_ok=True)
        self._state_path = os.path.join(config.logdir, "evaluated.json")
        self.evaluated: list[int] = []
        if os.path.exists(self._state_path):
            with open(self._state_path) as f:
                self.evaluated = json.load(f)["steps"]
        import tensorflow as tf  # lazy: heavy

        tf.config.set_visible_devices([], "GPU")
        self._tf = tf
        self._writer = tf.summary.create_file_writer(config.logdir)

    def pending(self) -> list[int]:
        done = set(self.evaluated)
        return [s for s in list_checkpoints(self.config.checkpoint_dir) if s not in done]

    def evaluate_step(self, step: int) -> dict:
        cfg = self.config
        checkpoint = os.path.join(cfg.checkpoint_dir, str(step))
        agent = cfg.agent_template.format(checkpoint=checkpoint, step=step)
        pairings = [
            suite.Pairing(agent, opp, cfg.games_per_opponent, label=f"vs {opp}")
            for opp in cfg.opponents
        ]
        out_dir = os.path.join(cfg.logdir, "suites", f"step_{step}")
        results = suite.run_suite(
            pairings, out_dir, workers=cfg.workers, max_plies=cfg.max_plies, progress=False
        )
        scalars, images, texts = {}, list(results["plots"]), {}
        for entry in results["pairings"]:
            t = entry["total"]
            key = re.sub(r"[^A-Za-z0-9_.:-]+", "_", entry["opponent"])
            if t["games"]:
                scalars[f"eval/{key}/score"] = t["score"]
                scalars[f"eval/{key}/win_rate"] = t["wins"] / t["games"]
                scalars[f"eval/{key}/draw_rate"] = t["draws"] / t["games"]
                scalars[f"eval/{key}/loss_rate"] = t["losses"] / t["games"]
                if t.get("elo_diff") is not None:
                    scalars[f"eval/{key}/elo_diff"] = t["elo_diff"]
        pgn_dir = os.path.join(out_dir, "pgn")
        first_pgn = sorted(os.listdir(pgn_dir))[0] if os.path.isdir(pgn_dir) else None
        if first_pgn:
            with open(os.path.join(pgn_dir, first_pgn), encoding="utf-8") as f:
                texts["eval/sample_game_pgn"] = f.read().split("\n\n\n")[0]
        if cfg.report:
            module, _, fn = cfg.report.partition(":")
            extra = getattr(importlib.import_module(module), fn)(checkpoint, step)
            scalars.update(extra.get("scalars", {}))
            images.extend(extra.get("images", []))
            texts.update(extra.get("text", {}))
        if cfg.report_records:
            from evaluators import model_report

            extra = model_report.dashboard_report(
                checkpoint, step, cfg.report_records, out_dir, cfg.report_windows
            )
            scalars.update(extra["scalars"])
            images.extend(extra["images"])
        self._write(step, scalars, images, texts)
        self.evaluated.append(step)
        tmp = self._state_path + ".tmp"
        with open(tmp, "w") as f:
            json.dump({"steps": self.evaluated}, f)
        os.replace(tmp, self._state_path)
        log.info("evaluated step %d: %s", step, {k: round(v, 3) for k, v in scalars.items()})
        return {"scalars": scalars, "images": images, "text": texts}

    def _write(self, step: int, scalars: dict, images: list[str], texts: dict) -> None:
        tf = self._tf
        with self._writer.as_default():
            for key, value in scalars.items():
                tf.summary.scalar(key, float(value), step=step)
            for path in images:
                png = tf.io.decode_png(tf.io.read_file(path), channels=3)
                name = "plots/" + os.path.splitext(os.path.basename(path))[0]
                tf.summary.image(name, png[None], step=step)
            for key, text in texts.items():
                # Markdown: indent PGN so TensorBoard shows it verbatim.
                tf.summary.text(key, "    " + text.replace("\n", "\n    "), step=step)
        self._writer.flush()

    def run_once(self) -> list[int]:
        """Evaluates the pending steps; returns them (a step its learner deleted first,
        ``keep_checkpoints``, is skipped with a warning)."""
        steps = self.pending()
        for step in steps:
            try:
                self.evaluate_step(step)
            except Exception as e:  # loading a deleted folder fails in many ways
                if os.path.isdir(os.path.join(self.config.checkpoint_dir, str(step))):
                    raise
                log.warning(
                    "checkpoint %d was deleted before it was evaluated (%r); skipped", step, e
                )
        return steps

    def close(self) -> None:
        self._writer.close()


def continuous_evaluator_node(ctx, **config) -> None:
    """Program node: evaluates new checkpoints until stopped, then a final pass."""
    if "opponents" in config:
        config["opponents"] = tuple(config["opponents"])
    evaluator = ContinuousEvaluator(ContinuousEvalConfig(**config))
    try:
        while not ctx.should_stop():
            evaluator.run_once()
            if ctx.sleep(evaluator.config.poll_s):
                break
        evaluator.run_once()
    finally:
        evaluator.close()


def image_is_blank(png_path: str) -> bool:
    """True if a PNG has (almost) one colour: used to check dashboard screenshots."""
    import matplotlib.image

    pixels = np.asarray(matplotlib.image.imread(png_path))
    return float(pixels[..., :3].std()) < 1e-3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Evaluate each new checkpoint of a run.")
    parser.add_argument("--checkpoint_dir", required=True)
    parser.add_argument("--logdir", required=True)
    parser.add_argument("--agent", required=True, help="agent spec template with {checkpoint}")
    parser.add_argument("--opponent", action="append", default=None)
    parser.add_argument("--games", type=int, default=2)
    parser.add_argument("--report", default=None)
    parser.add_argument("--poll_s", type=float, default=30.0)
    parser.add_argument("--once", action="store_true", help="evaluate what exists and exit")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    config = ContinuousEvalConfig(
        checkpoint_dir=args.checkpoint_dir,
        logdir=args.logdir,
        agent_template=args.agent,
        opponents=tuple(args.opponent or ["stockfish:0"]),
        games_per_opponent=args.games,
        report=args.report,
        poll_s=args.poll_s,
    )
    evaluator = ContinuousEvaluator(config)
    try:
        while True:
            evaluator.run_once()
            if args.once:
                break
            time.sleep(config.poll_s)
    except KeyboardInterrupt:
        pass
    finally:
        evaluator.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
