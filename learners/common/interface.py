"""What a learner provides to the shared loop, the shared restore and the evaluators.

A learner (``StateVQVAELearner``, ``TransitionLearner``, ``TrunkLearner``, ...) is
built from its config and has:

* ``config``: the block ``learners.common.training.run_training`` reads;
* ``dummy_batch()``: a host batch of the config's shapes (batch 1) that
  ``init`` accepts; the loop and ``restore_learner`` build the state from it;
* ``init(batch) -> state``: a fresh state (the batch fixes shapes only) with an
  integer ``step``;
* ``device_batch(batch)``: host batch -> what the steps take (checks, dtypes);
* ``train_step(state, device batch) -> (state, metrics)`` (jitted);
* ``eval_step(state or params, device batch)``: the metrics of one batch, and
  ``evaluate(state, batches)``: how they reduce over a validation pass
  (``learners.common.evaluation.weighted_means``).

``LoopLearner.train`` is the loop of such a learner (``train_learner``) with the
learner's ``loop_hooks``: its log lines, interval sums and start hooks.
``restore_learner(learner, checkpoint_dir, step)`` is the one restore of a run
into its learner's state.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any, Protocol

from learners.common.training import train_learner
from runstore.restore import restore_into

Batch = Mapping[str, Any]


class Learner(Protocol):
    config: Any

    def dummy_batch(self) -> Batch: ...

    def init(self, batch: Batch) -> Any: ...

    def device_batch(self, batch: Batch) -> Any: ...

    def train_step(self, state: Any, batch: Any) -> tuple[Any, Mapping[str, Any]]: ...

    def evaluate(self, state: Any, batches: Iterable[Batch]) -> Mapping[str, float]: ...


class LoopLearner:
    """Base of the learners whose ``train`` is the shared loop with ``loop_hooks``."""

    def loop_hooks(self, log_fn: Callable[[str], None] | None) -> dict[str, Any]:
        """Keyword arguments of ``run_training`` for this learner (log lines, sums...)."""
        return {}

    def train(
        self,
        make_iterator: Callable[[int], Iterator[Batch]],
        workdir: str | None,
        num_steps: int | None = None,
        make_valid_batches: Callable[[], Iterable[Batch]] | None = None,
        log_fn: Callable[[str], None] | None = print,
        should_stop: Callable[[], bool] | None = None,
    ):
        """Resumable training up to ``num_steps`` (default ``config.num_steps``).

        Args:
          make_iterator: ``start_step -> iterator of host batches`` from that step on.
          workdir: checkpoints (``workdir/checkpoints``), ``config.json`` and logs;
            None disables all three.
          num_steps: total steps (a resumed run trains only the remaining ones).
          make_valid_batches: returns one pass of validation batches (optional).
          log_fn: where progress lines go (None: silent).
          should_stop: polled after every step (a program node's stop signal):
            True saves and stops, as SIGTERM does.
        """
        hooks = self.loop_hooks(log_fn)
        return train_learner(
            self,
            make_iterator,
            workdir,
            num_steps,
            make_valid_batches,
            log_fn,
            should_stop=should_stop,
            **hooks,
        )


def restore_learner(learner: Learner, checkpoint_dir: str, step: int | None = None):
    """The state of ``checkpoint_dir`` (an Orbax manager dir) at ``step`` (None: the
    newest readable step) in the structure of ``learner.init(learner.dummy_batch())``."""
    state, _ = restore_into(checkpoint_dir, learner.init(learner.dummy_batch()), step)
    return state
