"""One learner for all four transition-model variants (VQHybrid, VQPure, MuZero x2).

Fed by ANY iterator of window batches (``learners.transition.paths`` documents
the keys; the Reverb-fed iterator of ``pipeline.replay`` in production,
in-memory in tests). ``train`` is the shared resumable loop
(``learners.common.training.run_training``): it restores the newest readable
Orbax checkpoint under ``workdir`` (params, optimiser state, step), asks
``make_iterator(start_step)`` for data from there (once; the iterator is closed
at the end), checkpoints every ``checkpoint_every`` steps, logs TensorBoard
scalars (losses, accuracies, steps/s, data-wait fraction, samples/s, budget
seconds, also in ``budget.json`` per saved step) and validates every
``eval_every`` steps and at the last one. SIGTERM, the caller's
``should_stop`` or the ``max_train_seconds`` budget save and stop.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable, Iterable, Iterator, Mapping

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from learners.common.evaluation import weighted_means
from learners.common.state import TrainState
from learners.common.training import train_learner
from learners.common.warm_start import fresh_start_hook, merge_matching
from learners.transition import losses, paths
from networks.planning_model import model_spec
from networks.transition_model import TransitionModel
from runstore.restore import restore_fields
from runstore.runs import checkpoint_step

log = logging.getLogger(__name__)


# Optimiser options added after runs were saved: what a stored run config without
# them means (configs/transition.py sets every one of them for new runs).
OPTIM_ADDED = dict(
    warmup_steps=0, pretrained_modules="", freeze_pretrained_steps=0, pretrained_lr_scale=1.0
)

# Loss options added after runs were saved (configs/transition.py sets them).
LOSS_ADDED = dict(negative_moves=0, negative_weight=1.0)


def _module_labels(pretrained: tuple[str, ...], params) -> dict:
    """ "pretrained" / "new" for each leaf of ``params``: a leaf is pretrained when its
    module path (``heads/value_out/kernel``) is one of ``pretrained`` or lies below
    one (``heads`` or ``heads/value_out``)."""

    def label(path, _):
        name = "/".join(str(getattr(k, "key", k)) for k in path)
        below = any(name == m or name.startswith(m + "/") for m in pretrained)
        return "pretrained" if below else "new"

    return jax.tree_util.tree_map_with_path(label, params)


def _schedule(peak: float, o: ml_collections.ConfigDict, warmup: int) -> optax.Schedule:
    """Exponential decay from ``peak``, after a linear warm-up from 0 over ``warmup``
    steps (the decay counts from the warm-up's end)."""
    decay = optax.exponential_decay(peak, o.decay_steps, o.decay_rate, staircase=o.staircase)
    if warmup <= 0:
        return decay
    return optax.join_schedules([optax.linear_schedule(0.0, peak, warmup), decay], [warmup])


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
        self.loss_config = ml_collections.ConfigDict({**LOSS_ADDED, **config.loss.to_dict()})
        o = ml_collections.ConfigDict({**OPTIM_ADDED, **config.optim.to_dict()})
        self.schedule = _schedule(o.learning_rate, o, o.warmup_steps)
        adam = optax.adam(self.schedule)
        if o.pretrained_modules:
            # Linear probing, then fine-tuning: the modules a warm start copies
            # (``init_from``) stay frozen for ``freeze_pretrained_steps`` while the new
            # ones learn to read and write their state, then train at
            # ``pretrained_lr_scale`` times the rate after their own warm-up.
            pretrained = tuple(o.pretrained_modules.split(","))
            frozen = int(o.freeze_pretrained_steps)
            slow = optax.join_schedules(
                [
                    optax.constant_schedule(0.0),
                    _schedule(o.learning_rate * o.pretrained_lr_scale, o, o.warmup_steps),
                ],
                [frozen],
            )
            adam = optax.multi_transform(
                {"new": adam, "pretrained": optax.adam(slow)},
                functools.partial(_module_labels, pretrained),
            )
            self.pretrained_schedule = slow
        self.optimizer = optax.chain(optax.clip_by_global_norm(o.grad_clip), adam)
        self.train_step = jax.jit(self._train_step)
        self.eval_step = jax.jit(self._eval_step)

    def to_path_batch(self, window: Mapping[str, np.ndarray]) -> dict[str, jax.Array]:
        """Window batch -> path batch on device (``learners.transition.paths``)."""
        batch = paths.path_batch(window, self.path, self.spec.num_codebooks)
        return {k: jnp.asarray(v) for k, v in batch.items()}

    device_batch = to_path_batch

    def dummy_batch(self) -> dict[str, np.ndarray]:
        """A zero window batch [1, M, ...] of the config's shapes (``init`` / restore)."""
        m = self.config.unroll_steps
        return {
            "observation": np.zeros((1, m, 72), np.int32),
            "action": np.zeros((1, m), np.int32),
            "policy_mask": np.ones((1, m), np.float32),
            "reward": np.zeros((1, m), np.float32),
            "value_target": np.zeros((1, m), np.float32),
            "codes": np.zeros((1, m, max(self.spec.num_codebooks, 1)), np.int32),
        }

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
        manager_dir, _ = checkpoint_step(run_dir, None, "init_from")
        source, _ = restore_fields(manager_dir, ("params",), log_fn=log.warning)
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
            value_weight=self.loss_config.value_weight,
            reward_weight=self.loss_config.reward_weight,
            negatives=int(self.loss_config.negative_moves),
            negative_weight=self.loss_config.negative_weight,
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

    def evaluate(self, state: TrainState, windows: Iterable[Mapping[str, np.ndarray]]) -> dict:
        """Mean metrics over validation window batches (each batch weighs 1)."""

        def step(params, batch):
            return self.eval_step(params, batch), 1.0, None

        means, _ = weighted_means(
            step,
            state.params,
            windows,
            self.to_path_batch,
            None,
            "validation iterator yielded no batches",
        )
        return means

    def train(
        self,
        make_iterator: Callable[[int], Iterator[Mapping[str, np.ndarray]]],
        workdir: str,
        num_steps: int | None = None,
        make_valid: Callable[[], Iterable[Mapping[str, np.ndarray]]] | None = None,
        tensorboard: bool | None = None,
        should_stop: Callable[[], bool] | None = None,
        log_fn: Callable[[str], None] | None = log.info,
    ) -> TrainState:
        """Trains to ``num_steps`` (default config.num_steps), resuming from ``workdir``.

        ``tensorboard`` None: ``config.tensorboard``; ``should_stop``: polled after
        every step (a program node's stop signal); ``log_fn``: where the resume,
        warm-start, budget and stop lines go (no per-step lines).
        """
        cfg = self.config
        return train_learner(
            self,
            make_iterator,
            workdir,
            num_steps,
            make_valid,
            log_fn,
            format_log=None,
            format_eval=None,
            on_fresh_start=fresh_start_hook(self.warm_start, cfg.init_from, log_fn),
            samples_per_step=cfg.batch_size,
            should_stop=should_stop,
            record_budget=True,
            prefetch=cfg.data.prefetch,
            tensorboard=tensorboard,
        )
