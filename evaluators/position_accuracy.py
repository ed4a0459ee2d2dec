"""Root move accuracy and value error of any checkpoint on fixed positions of PGN games.

    python -m evaluators.position_accuracy --checkpoint pretrained/trunk_cpu_6x64 \
        --checkpoint pretrained/transition_vq_hybrid_cpu_small \
        --pgn data/chess/valid-000.pgn.xz --positions 20000 --out DIR

Every checkpoint (a trunk run or a transition run: whatever
``actors.agents.model_bundle.ModelBundle`` loads) is scored on the same
positions: ``--positions`` rows drawn (seeded) from every ``--game_stride``-th
game of each ``--pgn`` file (``learners.trunk.positions.fixed_positions``).
Per checkpoint and file: ``top1`` / ``top5`` (argmax over all 4,672 actions),
``top1_legal`` (over the legal moves only), ``value_mse`` against the game's
result for the side to move. Writes ``DIR/position_accuracy.json`` and prints
one line each.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import chess
import numpy as np

from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs
from learners.trunk import positions

BATCH = 512


def legal_masks(observations: np.ndarray) -> np.ndarray:
    """bool [P, 4672] legal actions of each observation (uint8/int [P, 72])."""
    out = np.zeros((len(observations), chess_actions.NUM_ACTIONS), bool)
    for i, obs in enumerate(observations):
        board = chess.Board(chess_obs.decode_observation(np.asarray(obs, np.int32)))
        out[i] = chess_actions.legal_mask(board)
    return out


def score(bundle, rows: dict[str, np.ndarray], legal: np.ndarray) -> dict[str, float]:
    """Accuracy and value error of ``bundle.root`` over position ``rows``."""
    hits = {"top1": 0, "top5": 0, "top1_legal": 0}
    sq_err = 0.0
    n = len(rows["action"])
    for i in range(0, n, BATCH):
        obs = np.asarray(rows["observation"][i : i + BATCH], np.int32)
        target = rows["action"][i : i + BATCH]
        out = bundle.root(obs)
        logits = np.asarray(out.prior_logits)
        target_logit = logits[np.arange(len(target)), target]
        rank = np.sum(logits > target_logit[:, None], axis=-1)
        hits["top1"] += int(np.sum(rank == 0))
        hits["top5"] += int(np.sum(rank < 5))
        masked = np.where(legal[i : i + BATCH], logits, -np.inf)
        hits["top1_legal"] += int(np.sum(masked.argmax(-1) == target))
        sq_err += float(np.sum((np.asarray(out.value) - rows["value"][i : i + BATCH]) ** 2))
    return {**{k: v / n for k, v in hits.items()}, "value_mse": sq_err / n, "positions": n}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", action="append", required=True, help="run dir (repeat)")
    p.add_argument("--pgn", action="append", required=True, help="PGN file (repeat)")
    p.add_argument("--positions", type=int, default=20_000)
    p.add_argument("--game_stride", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    from actors.agents.model_bundle import ModelBundle

    for path in args.pgn:
        if not os.path.isfile(path):
            p.error(f"--pgn {path!r}: no such file")
    sets = {}
    for path in args.pgn:
        rows = positions.fixed_positions([path], args.positions, args.game_stride, args.seed)
        sets[os.path.basename(path)] = (rows, legal_masks(rows["observation"]))
    report = {"positions": args.positions, "game_stride": args.game_stride, "results": {}}
    for ckpt in args.checkpoint:
        try:
            bundle = ModelBundle.load(ckpt)
        except (FileNotFoundError, ValueError) as e:
            print(f"error: --checkpoint {ckpt!r}: {e}", file=sys.stderr)
            return 2
        entry = {"step": bundle.step, "path": bundle.path}
        for name, (rows, legal) in sets.items():
            entry[name] = score(bundle, rows, legal)
            r = entry[name]
            print(
                f"{ckpt} (step {bundle.step}) on {name}: top1 {r['top1']:.4f} "
                f"top1_legal {r['top1_legal']:.4f} top5 {r['top5']:.4f} "
                f"value_mse {r['value_mse']:.4f} ({r['positions']} positions)",
                flush=True,
            )
        report["results"][ckpt] = entry
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "position_accuracy.json"), "w") as f:
        json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
