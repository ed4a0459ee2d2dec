"""Does a transition model's reward head see mates? A probe on mate-in-one positions.

    python -m evaluators.reward_probe --checkpoint RUN [--checkpoint ...] \
        --suite evaluators/suites/valid_tactics.epd [--theme mate1] [--limit N] --out DIR

For every position of ``--theme`` in the EPD suite (its ``bm`` moves are the
mates), the model unrolls one agent step for each legal move and reads the
reward head: the MuZero paths after the action, the VQ paths after the action
and the most probable code of the afterstate (the environment's reply). The
search can only find a mate whose reward stands out, so the probe reports, per
checkpoint, the median reward of the best mating move and of the best other
move, and how often a mating move has the highest reward of all (``top``).

Writes ``DIR/reward_probe.json``::

    {"suite": ..., "theme": "mate1", "positions": n,
     "models": {RUN: {"step": s, "mate_reward_median": x, "other_reward_median": y,
                      "mate_on_top": k, "mate_on_top_rate": k / n}}}
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

import chess
import jax
import jax.numpy as jnp
import numpy as np

from actors.agents.learned import bucket_size, pad_rows
from actors.agents.model_bundle import ModelBundle
from envs.chess import actions as chess_actions
from envs.chess import observation as chess_obs
from evaluators import tactics
from networks.transition_model import split_joint_code
from runstore.checkpoints import write_json


def step_rewards(bundle: ModelBundle):
    """jitted ``(obs int32 [N, 72], actions int32 [N]) -> reward float [N]`` of one agent step."""
    stochastic = bundle.stochastic

    def fn(params, obs, actions):
        def run(m):
            after = m.action_step(m.represent(obs), actions)
            if not stochastic:
                return m.predict(after)["reward"]
            logits = m.predict(after)["code_logits"]
            if logits.ndim == 2:  # joint code head: [N, K ** M]
                codes = split_joint_code(
                    jnp.argmax(logits, -1), m.spec.num_codebooks, m.spec.codebook_size
                )
            else:
                codes = jnp.argmax(logits, -1)  # [N, M]
            return m.predict(m.code_step(after, codes))["reward"]

        return bundle.network.apply({"params": params}, method=run)

    jitted = jax.jit(fn)

    def rewards(obs, actions):
        n = len(actions)  # padded to a power of two: one compile per size bucket
        size = bucket_size(n)
        obs, actions = pad_rows(np.asarray(obs), size), pad_rows(np.asarray(actions), size)
        out = jitted(bundle.params, jnp.asarray(obs, jnp.int32), jnp.asarray(actions, jnp.int32))
        return np.asarray(out)[:n]

    return rewards


def probe(bundle: ModelBundle, positions: Sequence[tuple[chess.Board, set[chess.Move]]]) -> dict:
    """Reward of the best mating move against the best other move, over ``positions``."""
    rewards = step_rewards(bundle)
    mate, other, on_top = [], [], 0
    for board, mates in positions:
        legal = chess_actions.legal_action_indices(board)
        is_mate = np.array([chess_actions.decode_move(board, a) in mates for a in legal])
        if not is_mate.any():
            moves = sorted(map(str, mates))
            raise ValueError(f"{board.fen()}: none of its bm moves {moves} is legal")
        obs = np.repeat(chess_obs.encode_observation(board)[None], len(legal), 0)
        r = rewards(obs, np.asarray(legal))
        best_other = float(r[~is_mate].max()) if (~is_mate).any() else -np.inf
        mate.append(float(r[is_mate].max()))
        other.append(best_other)
        on_top += mate[-1] > best_other
    n = len(positions)
    finite = [x for x in other if np.isfinite(x)]
    return {
        "step": bundle.step,
        "mate_reward_median": float(np.median(mate)) if mate else None,
        "other_reward_median": float(np.median(finite)) if finite else None,
        "mate_on_top": int(on_top),
        "mate_on_top_rate": on_top / n if n else None,
    }


def suite_positions(path: str, theme: str, limit: int | None) -> list[tuple[chess.Board, set]]:
    """(board, bm moves) of the ``theme`` positions of the EPD suite at ``path``."""
    rows = [(p.board, set(p.best_moves)) for p in tactics.load_suite(path) if p.theme == theme]
    if not rows:
        raise ValueError(f"{path}: no position with theme {theme!r}")
    return rows[:limit] if limit else rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", action="append", required=True, help="run dir (repeat)")
    parser.add_argument("--suite", required=True, help="EPD file with bm opcodes")
    parser.add_argument("--theme", default="mate1", help="the suite's c0 theme to probe")
    parser.add_argument("--limit", type=int, default=None, help="first N positions only")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    positions = suite_positions(args.suite, args.theme, args.limit)
    result = {"suite": args.suite, "theme": args.theme, "positions": len(positions), "models": {}}
    for path in args.checkpoint:
        row = probe(ModelBundle.load(path), positions)
        result["models"][path] = row
        print(
            f"{path} (step {row['step']}): mate reward median {row['mate_reward_median']:.3f}, "
            f"best other move {row['other_reward_median']:.3f}, mate on top "
            f"{row['mate_on_top']}/{len(positions)}",
            flush=True,
        )
    write_json(os.path.join(args.out, "reward_probe.json"), result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
