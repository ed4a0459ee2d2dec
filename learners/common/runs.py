"""Reading learner run directories (``config.json`` + ``checkpoints/STEP``), generic.

Every learner's ``train`` writes ``RUN/config.json`` (its full config) and Orbax
step folders under ``RUN/checkpoints``; loaders of trained runs (MBRE samplers,
reports, exports) use these two helpers for their checks and messages.
"""

from __future__ import annotations

import json
import os

import numpy as np


def read_run_config(run_dir: str, what: str = "run") -> dict:
    """The ``config.json`` dict of a learner workdir; ValueError naming ``run_dir`` when the
    directory or config is missing, unreadable or not a JSON object."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.isdir(run_dir):
        raise ValueError(f"{what} {run_dir!r}: no such directory")
    if not os.path.isfile(path):
        raise ValueError(f"{what} {run_dir!r}: no config.json (not a learner workdir)")
    try:
        with open(path) as f:
            config = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{what} {path!r}: unreadable config.json ({e})") from e
    if not isinstance(config, dict):
        raise ValueError(f"{what} {path!r}: config.json is not an object")
    return config


def checkpoint_step(run_dir: str, step: int | None, what: str = "run") -> tuple[str, int]:
    """(Orbax manager dir ``run_dir/checkpoints``, the step to restore: ``step`` or the
    latest); ValueError naming the directory when there is none / not that step."""
    ckpt = os.path.join(os.path.abspath(run_dir), "checkpoints")
    steps = sorted(int(d) for d in os.listdir(ckpt) if d.isdigit()) if os.path.isdir(ckpt) else []
    if not steps:
        raise ValueError(f"{what} {run_dir!r}: no checkpoint in {ckpt!r}")
    if step is None:
        return ckpt, steps[-1]
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or int(step) not in steps:
        raise ValueError(f"{what} {run_dir!r}: no checkpoint step {step!r} (has {steps})")
    return ckpt, int(step)
