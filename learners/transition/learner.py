"""One learner for all four transition-model variants (VQHybrid, VQPure, MuZero x2).

Fed by ANY iterator of window batches (``learners.transition.paths`` documents
the keys; the Reverb-fed iterator of ``pipeline.replay`` in production,
in-memory in tests). ``train`` is resumable: it restores the latest Orbax
checkpoint under ``workdir`` (params, optimiser state, step), asks
``make_iterator(start_step)`` for data from there, checkpoints every
``checkpoint_every`` steps, logs TensorBoard scalars (losses, accuracies,
steps/s, data-wait fraction) and validates every ``eval_every`` steps.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from learners.common.budget import StopOnSigterm, TrainingBudget
from learners.common.checkpointing import Checkpointer, write_json
from learners.common.loop import Prefetcher, StepTimer
from learners.common.runs import checkpoint_step
from learners.common.summary import SummaryWriter
from learners.common.warm_start import merge_matching
from learners.transition import losses, paths
from networks.transition_model import TransitionModel, TransitionModelSpec

log = logging.getLogger(__name__)


@flax.struct.dataclass
class TrainState:
    """step int32 [], params, opt_state: all a resumed run needs."""

    step: jax.Array
    params: Any
    opt_state: Any


def model_spec(config: ml_collections.ConfigDict) -> TransitionModelSpec:
    return TransitionModelSpec(**config.model.to_dict())


class TransitionLearner:
    """Model + optimiser + jitted steps for one planning path."""

    def __init__(self, config: ml_collections.ConfigDict):
        self.config = config
        self.path = config.path
        self.kinds = paths.step_kinds(config.path, config.unroll_steps)
        self.spec = model_spec(config)
        if paths.uses_codes(self.path) and not self.spec.num_codebooks:
            raise ValueError(f"path {self.path!r} needs model.num_codebooks > 0")
        self.network = TransitionModel(self.spec)
        o = config.optim
        self.schedule = optax.exponential_decay(
            o.learning_rate, o.decay_steps, o.decay_rate, staircase=o.staircase
        )
        self.optimizer = optax.chain(
            optax.clip_by_global_norm(o.grad_clip), optax.adam(self.schedule)
        )
        self.train_step = jax.jit(self._train_step)
        self.eval_step = jax.jit(self._eval_step)

    def to_path_batch(self, window: Mapping[str, np.ndarray]) -> dict[str, jax.Array]:
        batch = paths.path_batch(window, self.path, self.spec.num_codebooks)
        return {k: jnp.asarray(v) for k, v in batch.items()}

    def init(self, window: Mapping[str, np.ndarray]) -> TrainState:
        """Fresh parameters; ``window`` only fixes shapes."""
        batch = self.to_path_batch(window)
        codes = batch["codes"][:, 0]
        params = self.network.init(
            jax.random.PRNGKey(self.config.seed),
            batch["observation"],
            batch["actions"][:, 0],
            codes,
        )["params"]
        return TrainState(jnp.array(0, jnp.int32), params, self.optimizer.init(params))

    def warm_start(self, state: TrainState, run_dir: str) -> tuple[TrainState, list[str]]:
        """Copies every parameter of the latest checkpoint of ``run_dir`` (a trunk
        run, ``learners.trunk``, or another transition run) whose path and shape
        match; the rest keeps its fresh initialisation. Returns the new state (fresh
        optimiser state, step 0) and the names of the modules copied from.

        Raises ValueError naming ``run_dir`` when it has no checkpoint or nothing
        matches."""
        manager_dir, step = checkpoint_step(run_dir, None, "init_from")
        raw = Checkpointer(manager_dir, 0, async_save=False)
        try:
            source = raw.restore_raw(step)
        finally:
            raw.close()
        copied: set[str] = set()
        params = merge_matching(state.params, source["params"], copied)
        if not copied:
            raise ValueError(f"init_from {run_dir!r}: no parameter matches this model")
        names = sorted({c.split("]")[0].strip("['") for c in copied})
        return TrainState(state.step, params, self.optimizer.init(params)), names

    def _loss(self, params, batch):
        return losses.loss_and_metrics(
            self.network,
            params,
            batch,
            self.kinds,
            value_weight=self.config.loss.value_weight,
            reward_weight=self.config.loss.reward_weight,
        )

    def _train_step(self, state: TrainState, batch) -> tuple[TrainState, dict]:
        (_, metrics), grads = jax.value_and_grad(self._loss, has_aux=True)(state.params, batch)
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics["grad_norm"] = optax.global_norm(grads)
        metrics["learning_rate"] = self.schedule(state.step)
        return TrainState(state.step + 1, params, opt_state), metrics

    def _eval_step(self, params, batch) -> dict:
        return self._loss(params, batch)[1]

    def evaluate(self, params, windows: Iterable[Mapping[str, np.ndarray]]) -> dict:
        """Mean metrics over validation window batches."""
        totals: dict[str, float] = {}
        n = 0
        for window in windows:
            for k, v in self.eval_step(params, self.to_path_batch(window)).items():
                totals[k] = totals.get(k, 0.0) + float(v)
            n += 1
        if n == 0:
            raise ValueError("validation iterator yielded no batches")
        return {k: v / n for k, v in totals.items()}

    def train(
        self,
        make_iterator: Callable[[int], Iterator[Mapping[str, np.ndarray]]],
        workdir: str,
        num_steps: int | None = None,
        make_valid: Callable[[], Iterable[Mapping[str, np.ndarray]]] | None = None,
        tensorboard: bool = True,
    ) -> TrainState:
        """Trains to ``num_steps`` (default config.num_steps), resuming from ``workdir``."""
        cfg = self.config
        num_steps = cfg.num_steps if num_steps is None else num_steps
        stop = StopOnSigterm()  # before any data thread starts
        checkpointer = Checkpointer(f"{workdir}/checkpoints", cfg.checkpoint_every)
        writer = SummaryWriter(workdir, tensorboard=tensorboard)
        write_json(f"{workdir}/config.json", cfg.to_dict())
        first = make_iterator(0)
        window = next(first)
        state, resumed = checkpointer.restore_or(self.init(window))
        start = int(state.step)
        if not resumed and cfg.get("init_from"):
            state, copied = self.warm_start(state, cfg.init_from)
            log.info("warm start from %s: copied %s", cfg.init_from, ", ".join(copied))
        if resumed:
            log.info("resumed from step %d in %s", start, workdir)
            first = make_iterator(start)
        else:
            first = _chain([window], first)
        data = Prefetcher(first, cfg.data.get("prefetch", 4))
        timer = StepTimer()
        budget = TrainingBudget(workdir, cfg.get("budget_clock", "wall"), start)
        try:
            while int(state.step) < num_steps:
                window = timer.timed_next(data)
                state, metrics = self.train_step(state, self.to_path_batch(window))
                timer.step_done()
                step = int(state.step)
                if step % cfg.log_every == 0:
                    scalars = {k: float(v) for k, v in metrics.items()}
                    scalars.update(timer.summary())
                    scalars["samples_per_sec"] = scalars["steps_per_sec"] * cfg.batch_size
                    scalars["budget_seconds"] = budget.used()
                    writer.scalars(step, scalars, prefix="train/")
                    timer.reset()
                if make_valid is not None and step % cfg.eval_every == 0:
                    t = time.perf_counter()
                    writer.scalars(step, self.evaluate(state.params, make_valid()), "valid/")
                    timer.exclude(time.perf_counter() - t)
                if checkpointer.maybe_save(step, state):
                    budget.record(step)
                if cfg.max_train_seconds and budget.used() > cfg.max_train_seconds:
                    log.info(
                        "%s budget of %.0fs reached at step %d",
                        budget.clock_name,
                        cfg.max_train_seconds,
                        step,
                    )
                    break
                if stop.requested:
                    log.info("SIGTERM: saving step %d and stopping", step)
                    break
            checkpointer.save(int(state.step), state)
            budget.record(int(state.step))
        finally:
            stop.restore()
            data.close()
            checkpointer.close()
            writer.close()
        return state


def _chain(head: list, tail: Iterator) -> Iterator:
    yield from head
    yield from tail
