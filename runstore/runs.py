"""Finding learner run directories and reading their configs (generic).

Every learner writes ``RUN/config.json`` (its full config) and Orbax step
folders ``RUN/checkpoints/<step>``. ``find_run`` accepts any of the paths a
user may name (the run, its ``checkpoints`` folder or one step folder);
``read_config`` and ``checkpoint_step`` check a run for loaders that want a
message naming what is missing. Errors are ``RunError``, both a ValueError and
a FileNotFoundError, naming the path.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from typing import Any

import ml_collections
import numpy as np

CONFIG = "config.json"
CHECKPOINTS = "checkpoints"


class RunError(FileNotFoundError, ValueError):
    """A path that is not (or not yet) a usable learner run; the message names it."""


@dataclasses.dataclass(frozen=True)
class Run:
    """A learner run: ``root/config.json`` + ``root/checkpoints/<step>``.

    ``step``: the step a step-folder path named (None: the caller's choice, e.g.
    the newest readable one).
    """

    root: str
    step: int | None = None

    @property
    def checkpoints(self) -> str:
        return os.path.join(self.root, CHECKPOINTS)

    def steps(self) -> list[int]:
        return checkpoint_steps(self.root)

    def config(
        self, what: str = "run", defaults: Mapping[str, Any] | None = None
    ) -> ml_collections.ConfigDict:
        """The run's config; ``defaults`` (``{"block.field": value}``) fills the
        fields an older snapshot lacks (kept as saved where present)."""
        raw = read_config(self.root, what)
        for dotted, value in (defaults or {}).items():
            *blocks, key = dotted.split(".")
            node = raw
            for block in blocks:
                node = node.setdefault(block, {})
            node.setdefault(key, value)
        return ml_collections.ConfigDict(raw)


def _has_config(path: str) -> bool:
    return os.path.isfile(os.path.join(path, CONFIG))


def find_run(path: str, what: str = "checkpoint") -> Run:
    """The run of a workdir, its ``checkpoints`` folder or a step folder
    ``WORKDIR/checkpoints/<step>``; RunError naming ``path`` otherwise."""
    path = os.path.abspath(path)
    parent, name = os.path.dirname(path), os.path.basename(path)
    if _has_config(path):
        return Run(path)
    if name == CHECKPOINTS and _has_config(parent):
        return Run(parent)
    if os.path.basename(parent) == CHECKPOINTS and name.isdigit():
        if _has_config(os.path.dirname(parent)):
            return Run(os.path.dirname(parent), int(name))
    raise RunError(
        f"{what} {path!r} is neither a learner workdir (with {CONFIG}) nor a "
        f"step folder WORKDIR/{CHECKPOINTS}/<step>"
    )


def find_run_dir(
    path: str, what: str = "checkpoint", defaults: Mapping[str, Any] | None = None
) -> tuple[ml_collections.ConfigDict, str]:
    """(config, Orbax manager dir) of a workdir or its ``checkpoints`` folder (not a
    step folder: RunError naming it, as for any other path); ``defaults`` as in
    ``Run.config``."""
    run = find_run(path, what)
    if run.step is not None:
        raise RunError(f"{what} {path!r} is a step folder; name its run directory")
    return run.config(what, defaults), run.checkpoints


def checkpoint_steps(run_dir: str) -> list[int]:
    """Step folders of ``run_dir/checkpoints``, ascending (empty without any)."""
    ckpt = os.path.join(run_dir, CHECKPOINTS)
    if not os.path.isdir(ckpt):
        return []
    return sorted(int(d) for d in os.listdir(ckpt) if d.isdigit())


def latest_step(run_dir: str) -> int | None:
    """The newest step folder of ``run_dir`` (None without one)."""
    steps = checkpoint_steps(run_dir)
    return steps[-1] if steps else None


def read_config(run_dir: str, what: str = "run") -> dict:
    """The ``config.json`` dict of a learner workdir; RunError naming ``run_dir`` when the
    directory or config is missing, unreadable or not a JSON object."""
    path = os.path.join(run_dir, CONFIG)
    if not os.path.isdir(run_dir):
        raise RunError(f"{what} {run_dir!r}: no such directory")
    if not os.path.isfile(path):
        raise RunError(f"{what} {run_dir!r}: no {CONFIG} (not a learner workdir)")
    try:
        with open(path) as f:
            config = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise RunError(f"{what} {path!r}: unreadable {CONFIG} ({e})") from e
    if not isinstance(config, dict):
        raise RunError(f"{what} {path!r}: {CONFIG} is not an object")
    return config


def checkpoint_step(run_dir: str, step: int | None, what: str = "run") -> tuple[str, int]:
    """(Orbax manager dir ``run_dir/checkpoints``, the step to restore: ``step`` or the
    latest); RunError naming the directory when there is none / not that step."""
    ckpt = os.path.join(os.path.abspath(run_dir), CHECKPOINTS)
    steps = checkpoint_steps(run_dir)
    if not steps:
        raise RunError(f"{what} {run_dir!r}: no checkpoint in {ckpt!r}")
    if step is None:
        return ckpt, steps[-1]
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or int(step) not in steps:
        raise RunError(f"{what} {run_dir!r}: no checkpoint step {step!r} (has {steps})")
    return ckpt, int(step)
