"""Orbax checkpointing of one pytree per step (a learner's full training state).

``Checkpointer`` saves any pytree (params, optimiser state, step, RNG, ...)
every ``save_every`` steps under ``directory`` and restores a step into the
structure of a freshly initialised state, so a restarted learner continues with
the same optimiser state and step. ``restore_fields`` reads only some top-level
fields of a step (e.g. ``params`` without ``opt_state``); ``restore_newest``
falls back from an unreadable (truncated, corrupt) newest step to the previous
one and says so.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import jax
import numpy as np
import orbax.checkpoint as ocp

from runstore.runs import RunError

T = TypeVar("T")
log = logging.getLogger(__name__)
UNREADABLE_DIR = "unreadable_checkpoints"  # beside checkpoints/: steps set aside


class UnreadableCheckpointError(RunError):
    """No step that was asked for (or none at all) could be read; names the step folder."""


class _DropTransformsWarning(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "transformations API" not in record.getMessage()


class Checkpointer:
    """Thin wrapper of ``ocp.CheckpointManager`` with one pytree item.

    Args:
      directory: where step folders are written (created if absent).
      save_every: save when ``step % save_every == 0`` (``maybe_save``).
      max_to_keep: how many recent checkpoints survive.
      async_save: write in a background thread (``wait`` before exiting).
    """

    def __init__(
        self, directory: str, save_every: int, max_to_keep: int = 3, async_save: bool = True
    ):
        self.directory = os.path.abspath(directory)
        self.save_every = int(save_every)
        options = ocp.CheckpointManagerOptions(
            max_to_keep=max_to_keep, create=True, enable_async_checkpointing=async_save
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options)

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        """Saved steps, ascending."""
        return sorted(int(s) for s in self._manager.all_steps())

    def step_dir(self, step: int) -> str:
        return os.path.join(self.directory, str(int(step)))

    def save(self, step: int, state: Any, force: bool = True) -> bool:
        """Saves ``state`` as step ``step`` (overwriting nothing)."""
        if step in self._manager.all_steps():
            return False
        return self._manager.save(int(step), args=ocp.args.StandardSave(state), force=force)

    def maybe_save(self, step: int, state: Any) -> bool:
        if self.save_every > 0 and step % self.save_every == 0:
            return self.save(step, state)
        return False

    def _step(self, step: int | None) -> int:
        step = self.latest_step() if step is None else step
        if step is None:
            raise RunError(f"no checkpoint in {self.directory}")
        return int(step)

    def restore(self, target: Any, step: int | None = None) -> Any:
        """Restores ``step`` (default latest) into the structure/dtypes of ``target``."""
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, target)
        return self._manager.restore(self._step(step), args=ocp.args.StandardRestore(abstract))

    def restore_raw(self, step: int | None = None) -> Any:
        """Restores ``step`` (default latest) as saved, without a target structure
        (flax dataclasses come back as nested dicts of numpy arrays)."""
        return self._manager.restore(self._step(step), args=ocp.args.StandardRestore())

    def restore_fields(self, fields: Sequence[str], step: int | None = None) -> dict:
        """``{field: subtree}`` of the top-level ``fields`` of ``step`` (default latest),
        as saved (nested dicts of numpy arrays); the other fields are not read."""
        step = self._step(step)
        reader = ocp.CheckpointManager(
            self.directory,
            item_handlers=ocp.PyTreeCheckpointHandler(),
            options=ocp.CheckpointManagerOptions(create=False, read_only=True),
        )
        quiet = _DropTransformsWarning()
        logging.getLogger("absl").addFilter(quiet)
        try:
            saved = reader.item_metadata(step).tree
            missing = [f for f in fields if f not in saved]
            if missing:
                raise KeyError(f"step {step} has no field(s) {missing} (has {sorted(saved)})")
            item = {f: jax.tree_util.tree_map(lambda _: 0, saved[f]) for f in fields}
            args = jax.tree_util.tree_map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), item)
            return reader.restore(
                step, args=ocp.args.PyTreeRestore(item=item, restore_args=args, transforms={})
            )
        finally:
            logging.getLogger("absl").removeFilter(quiet)
            reader.close()

    def restore_newest(
        self,
        read: Callable[[int], T],
        step: int | None = None,
        log_fn: Callable[[str], None] | None = log.warning,
        set_aside: bool = False,
    ) -> tuple[T, int]:
        """``(read(s), s)`` for ``s`` = ``step`` or, when None, the newest step that reads.

        A newer step that fails to read (truncated or corrupt files) is named in a
        ``log_fn`` line with its error and the step used instead; with
        ``set_aside`` (the run's own learner) its folder is moved to
        ``../unreadable_checkpoints/<step>`` so the learner can save that step
        again. Nothing is set aside unless an older step reads (a target that fits
        no step is an error, not corruption). UnreadableCheckpointError naming the
        step folder when ``step`` fails or no step reads; RunError without steps.
        """
        if step is not None:
            candidates = [int(step)]
        else:
            candidates = self.all_steps()[::-1]
            if not candidates:
                raise RunError(f"no checkpoint in {self.directory}")
        failures: list[tuple[int, Exception]] = []
        for s in candidates:
            try:
                tree = read(s)
            except Exception as e:  # any failure to read; judged below
                failures.append((s, e))
                continue
            for bad, err in failures:
                if log_fn:
                    log_fn(
                        f"checkpoint step {bad} ({self.step_dir(bad)}) is unreadable "
                        f"({type(err).__name__}: {_first_line(err)}); falling back to step {s}"
                    )
                if set_aside:
                    self._set_aside(bad, log_fn)
            return tree, s
        bad, err = failures[0]
        tried = "" if len(failures) == 1 else f" (nor any older step: {[f for f, _ in failures]})"
        raise UnreadableCheckpointError(
            f"checkpoint step {bad} ({self.step_dir(bad)}) is unreadable{tried}: "
            f"{type(err).__name__}: {_first_line(err)}"
        ) from err

    def _set_aside(self, step: int, log_fn: Callable[[str], None] | None) -> None:
        self._manager.wait_until_finished()
        root = os.path.join(os.path.dirname(self.directory), UNREADABLE_DIR)
        os.makedirs(root, exist_ok=True)
        dest, n = os.path.join(root, str(step)), 1
        while os.path.exists(dest):
            dest, n = os.path.join(root, f"{step}.{n}"), n + 1
        shutil.move(self.step_dir(step), dest)
        self._manager.reload()
        if log_fn:
            log_fn(f"moved unreadable checkpoint step {step} to {dest}")

    def wait(self) -> None:
        self._manager.wait_until_finished()

    def close(self) -> None:
        self._manager.wait_until_finished()
        self._manager.close()


def _first_line(err: Exception) -> str:
    text = str(err).strip().splitlines()
    return text[0][:300] if text else ""


def write_json(path: str, obj: Any) -> None:
    """Writes ``obj`` as indented JSON atomically (config snapshots, reports)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True, default=str)
    os.replace(tmp, path)
