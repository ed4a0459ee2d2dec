"""Restoring a run's checkpoint for a loader: its newest readable step (generic).

``restore_into`` restores a step into the structure of a target state (what a
learner's ``init`` builds); ``restore_fields`` reads some top-level fields as
saved, e.g. ``step`` and ``params`` of an agent's model without the optimiser
state and without building an optimiser. With ``step`` None both take the
newest step that reads, logging each newer unreadable one; a named step that
does not read is an error naming its folder (``Checkpointer.restore_newest``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Sequence
from typing import Any

from runstore.checkpoints import Checkpointer
from runstore.runs import RunError

log = logging.getLogger(__name__)
LogFn = Callable[[str], None] | None


def _reader(checkpoint_dir: str) -> Checkpointer:
    if not os.path.isdir(checkpoint_dir):
        raise RunError(f"no checkpoint in {os.path.abspath(checkpoint_dir)}")
    return Checkpointer(checkpoint_dir, save_every=0, async_save=False)


def restore_into(
    checkpoint_dir: str, target: Any, step: int | None = None, log_fn: LogFn = log.warning
) -> tuple[Any, int]:
    """(state in the structure/dtypes of ``target``, its step) of an Orbax manager dir."""
    ckpt = _reader(checkpoint_dir)
    try:
        return ckpt.restore_newest(lambda s: ckpt.restore(target, s), step, log_fn)
    finally:
        ckpt.close()


def restore_fields(
    checkpoint_dir: str,
    fields: Sequence[str] = ("step", "params"),
    step: int | None = None,
    log_fn: LogFn = log.warning,
) -> tuple[dict, int]:
    """(``{field: subtree}`` as saved, numpy leaves; its step) of an Orbax manager dir;
    the other fields (the optimiser state) are not read."""
    ckpt = _reader(checkpoint_dir)
    try:
        return ckpt.restore_newest(lambda s: ckpt.restore_fields(fields, s), step, log_fn)
    finally:
        ckpt.close()
