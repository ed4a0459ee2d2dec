"""Slim copies of learner runs for ``pretrained/``: the optimiser state zeroed.

A run's checkpoint holds the whole training state (params, EMA codebooks, step,
Adam moments); the moments are about two thirds of it. ``export_run`` copies one
checkpoint step of a run directory (``config.json`` + ``checkpoints/STEP``) with
every array under the top-level ``opt_state`` field set to zeros, which Orbax
stores compressed to almost nothing. The tree keeps its structure, shapes and
dtypes, so every loader that restores the run (``restore_state`` of each learner,
``load_maze_vq``, ``load_maze_baseline``, ``FrameCoder``) reads the copy
unchanged. Resuming training from a copy restarts Adam's moment estimates (from
zero, as at step 0); params, codebooks and the step are exact.

    python -m learners.common.export --run RUN_DIR --out OUT_DIR [--step N]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys

import jax
import numpy as np

from runstore.checkpoints import Checkpointer

OPT_STATE_KEY = "opt_state"


def zero_opt_state(tree: dict) -> dict:
    """``tree`` (a restored state as nested dicts) with every ``opt_state`` array zeroed."""
    if not isinstance(tree, dict) or OPT_STATE_KEY not in tree:
        raise ValueError(f"checkpoint tree has no top-level {OPT_STATE_KEY!r} field")
    out = dict(tree)
    out[OPT_STATE_KEY] = jax.tree_util.tree_map(
        lambda x: np.zeros_like(x) if hasattr(x, "shape") else x, tree[OPT_STATE_KEY]
    )
    return out


def export_run(run_dir: str, out_dir: str, step: int | None = None) -> int:
    """Writes ``out_dir/config.json`` and ``out_dir/checkpoints/STEP`` (optimiser state
    zeroed) of ``run_dir``'s step ``step`` (default the newest readable); returns the step.

    ValueError naming the path if ``run_dir`` is not a learner run or ``out_dir``
    already holds a checkpoint (nothing is overwritten).
    """
    config = os.path.join(run_dir, "config.json")
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    if not os.path.isfile(config) or not os.path.isdir(ckpt_dir):
        raise ValueError(f"run {run_dir!r}: expected config.json and checkpoints/ (a learner run)")
    out_ckpt = os.path.join(out_dir, "checkpoints")
    if os.path.isdir(out_ckpt) and os.listdir(out_ckpt):
        raise ValueError(f"out {out_dir!r}: already has checkpoints; not overwriting")
    source = Checkpointer(ckpt_dir, save_every=0)
    try:  # the newest readable step unless one is named
        tree, step = source.restore_newest(source.restore_raw, None if step is None else int(step))
    finally:
        source.close()
    slim = zero_opt_state(tree)
    os.makedirs(out_dir, exist_ok=True)
    shutil.copyfile(config, os.path.join(out_dir, "config.json"))
    target = Checkpointer(out_ckpt, save_every=0, async_save=False)
    try:
        target.save(step, slim)
    finally:
        target.close()
    return step


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m learners.common.export", description=__doc__)
    p.add_argument("--run", required=True, help="learner run directory")
    p.add_argument("--out", required=True, help="output run directory (new)")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default latest)")
    args = p.parse_args(argv)
    try:
        step = export_run(args.run, args.out, args.step)
    except (ValueError, FileNotFoundError) as e:
        sys.exit(f"export: {e}")
    print(f"wrote {args.out} (step {step}, optimiser state zeroed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
