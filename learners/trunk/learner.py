"""The trunk learner: policy and value on single positions (model, optimiser, steps).

The trunk is ``TransitionModel.evaluate_position`` (representation, prediction
stack, heads); its parameters keep the transition model's names, so a planning
path can start from them. Batches are position rows (``learners.trunk.positions``):
``observation`` uint8/int32 [B, 72], ``action`` int32 [B], ``value`` float32 [B].

Loss per position: cross-entropy of the policy logits against the move played
(with ``label_smoothing`` of the one-hot over all 4,672 actions) plus
``value_weight`` times the squared error of the value head against the game's
result for the side to move. AdamW with linear warm-up, then cosine decay to
``final_learning_rate_fraction`` of the peak at ``num_steps``; weight decay on
kernels only.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from learners.common.evaluation import weighted_means
from learners.common.state import TrainState
from networks.chess_state import NUM_ACTIONS
from networks.planning_model import TRUNK, model_spec
from networks.transition_model import TransitionModel

METRIC_KEYS = ("loss", "policy_ce", "policy_top1", "policy_top5", "value_mse", "value_sign")


def learning_rate_schedule(config: ml_collections.ConfigDict) -> optax.Schedule:
    o = config.optim
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=o.peak_learning_rate,
        warmup_steps=o.warmup_steps,
        decay_steps=max(config.num_steps, o.warmup_steps + 1),
        end_value=o.peak_learning_rate * o.final_learning_rate_fraction,
    )


def device_batch(batch: Mapping[str, np.ndarray]) -> dict[str, jax.Array]:
    """Host position rows -> the dtypes the steps take."""
    return {
        "observation": jnp.asarray(batch["observation"], jnp.int32),
        "action": jnp.asarray(batch["action"], jnp.int32),
        "value": jnp.asarray(batch["value"], jnp.float32),
    }


class TrunkLearner:
    """Model + optimiser + jitted train / eval steps of the trunk."""

    path = TRUNK  # what an agent's model bundle reports: no dynamics to search with
    device_batch = staticmethod(device_batch)

    def __init__(self, config: ml_collections.ConfigDict):
        if config.model.num_codebooks:
            raise ValueError("the trunk has no code head: set model.num_codebooks = 0")
        self.config = config
        self.spec = model_spec(config)
        self.network = TransitionModel(self.spec)
        self.schedule = learning_rate_schedule(config)
        o = config.optim
        decay_mask = lambda params: jax.tree_util.tree_map(lambda p: p.ndim > 1, params)  # noqa: E731
        self.optimizer = optax.chain(
            optax.clip_by_global_norm(o.grad_clip),
            optax.adamw(self.schedule, weight_decay=o.weight_decay, mask=decay_mask),
        )
        self.train_step = jax.jit(self._train_step)
        self.eval_step = jax.jit(self._metrics)

    def dummy_batch(self) -> dict[str, np.ndarray]:
        """One zero position row (what ``init`` needs)."""
        return {
            "observation": np.zeros((1, 72), np.int32),
            "action": np.zeros(1, np.int32),
            "value": np.zeros(1, np.float32),
        }

    def init(self, batch: Mapping[str, np.ndarray]) -> TrainState:
        """Fresh trunk parameters; ``batch`` only fixes shapes."""
        obs = device_batch(batch)["observation"]
        params = self.network.init(
            jax.random.PRNGKey(self.config.seed), obs, method=TransitionModel.evaluate_position
        )["params"]
        return TrainState(jnp.array(0, jnp.int32), params, self.optimizer.init(params))

    def outputs(self, params, observation: jax.Array) -> dict[str, jax.Array]:
        return self.network.apply(
            {"params": params}, observation, method=TransitionModel.evaluate_position
        )

    def _metrics(self, params, batch) -> dict[str, jax.Array]:
        """Mean loss and metrics over the batch (see the module docstring)."""
        out = self.outputs(params, batch["observation"])
        logits = out["policy_logits"]
        target = batch["action"]
        eps = self.config.loss.label_smoothing
        labels = optax.smooth_labels(jax.nn.one_hot(target, NUM_ACTIONS), eps) if eps else None
        if labels is None:
            ce = optax.softmax_cross_entropy_with_integer_labels(logits, target)
        else:
            ce = optax.softmax_cross_entropy(logits, labels)
        target_logit = jnp.take_along_axis(logits, target[:, None], axis=-1)
        rank = jnp.sum(logits > target_logit, axis=-1)
        value_err = jnp.square(out["value"] - batch["value"])
        sign = jnp.where(
            batch["value"] == 0, jnp.abs(out["value"]) < 0.5, out["value"] * batch["value"] > 0
        )
        policy_ce = jnp.mean(ce)
        value_mse = jnp.mean(value_err)
        return {
            "loss": policy_ce + self.config.loss.value_weight * value_mse,
            "policy_ce": policy_ce,
            "policy_top1": jnp.mean(rank == 0),
            "policy_top5": jnp.mean(rank < 5),
            "value_mse": value_mse,
            "value_sign": jnp.mean(sign),
        }

    def _train_step(self, state: TrainState, batch) -> tuple[TrainState, dict]:
        def loss_fn(params):
            m = self._metrics(params, batch)
            return m["loss"], m

        (_, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics["grad_norm"] = optax.global_norm(grads)
        metrics["learning_rate"] = self.schedule(state.step)
        return TrainState(state.step + 1, params, opt_state), metrics

    def evaluate_rows(self, params, batches: Iterable[Mapping[str, np.ndarray]]) -> dict:
        """Position-weighted means of ``METRIC_KEYS`` over host batches."""

        def step(params, batch):
            return self.eval_step(params, batch), batch["action"].shape[0], None

        means, _ = weighted_means(
            step, params, batches, device_batch, None, "validation batches hold no positions"
        )
        return means

    def evaluate(self, state: TrainState, sets: Mapping[str, Iterable]) -> dict[str, float]:
        """``{set name: batches}`` -> ``{"<set>/<metric>": mean}``."""
        out = {}
        for name, batches in sets.items():
            for k, v in self.evaluate_rows(state.params, batches).items():
                out[f"{name}/{k}"] = v
        return out

    def flops_per_step(self, batch: Mapping[str, np.ndarray]) -> float | None:
        """XLA's FLOP count of one compiled train step on ``batch``'s shapes (None if
        the backend reports none)."""
        state = jax.eval_shape(self.init, batch)
        lowered = jax.jit(self._train_step).lower(state, device_batch(batch))
        analysis = lowered.compile().cost_analysis()
        if isinstance(analysis, list):
            analysis = analysis[0] if analysis else None
        flops = (analysis or {}).get("flops")
        return float(flops) if flops and flops > 0 else None
