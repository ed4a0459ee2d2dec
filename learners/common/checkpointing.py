"""Orbax checkpointing of a learner's full training state (generic).

``Checkpointer`` saves any pytree (params, optimiser state, step, RNG, ...)
every ``save_every`` steps under ``directory`` and restores the latest one into
the structure of a freshly initialised state, so a restarted learner continues
with the same optimiser state and step.
"""

from __future__ import annotations

import json
import os
from typing import Any

import jax
import orbax.checkpoint as ocp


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

    def save(self, step: int, state: Any, force: bool = True) -> bool:
        """Saves ``state`` as step ``step`` (overwriting nothing)."""
        if step in self._manager.all_steps():
            return False
        return self._manager.save(int(step), args=ocp.args.StandardSave(state), force=force)

    def maybe_save(self, step: int, state: Any) -> bool:
        if self.save_every > 0 and step % self.save_every == 0:
            return self.save(step, state)
        return False

    def restore(self, target: Any, step: int | None = None) -> Any:
        """Restores ``step`` (default latest) into the structure/dtypes of ``target``."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, target)
        return self._manager.restore(step, args=ocp.args.StandardRestore(abstract))

    def restore_raw(self, step: int | None = None) -> Any:
        """Restores ``step`` (default latest) as saved, without a target structure
        (flax dataclasses come back as nested dicts of numpy arrays)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint in {self.directory}")
        return self._manager.restore(step, args=ocp.args.StandardRestore())

    def restore_or(self, target: Any) -> tuple[Any, bool]:
        """(latest checkpoint or ``target`` itself, whether one was restored)."""
        if self.latest_step() is None:
            return target, False
        return self.restore(target), True

    def wait(self) -> None:
        self._manager.wait_until_finished()

    def close(self) -> None:
        self._manager.wait_until_finished()
        self._manager.close()


def write_json(path: str, obj: Any) -> None:
    """Writes ``obj`` as indented JSON atomically (config snapshots, reports)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, sort_keys=True, default=str)
    os.replace(tmp, path)
