"""Learner of the maze state VQVAE (``networks.maze_state_vqvae``) on frame codes.

Fed by ANY iterator of batch dicts ``{"codes": int [B, L, h, w] in [0, K_frame),
"actions": int [B, L] in [0, num_actions]}`` (extra keys such as ``rewards`` /
``values`` are ignored; ``learners.maze_vq.data`` makes them from code
episodes). Adam (exponential decay, optional clipping), jitted pure steps on
``TrainState``, the resumable loop of ``learners.maze_vq.loop``; all randomness
of a step is ``fold_in(PRNGKey(seed), step)``, so a resumed run reproduces an
uninterrupted one.

Loss: mean cross entropy (nats) of the frame codes + commitment. Logged
``train/``: ``loss``, ``code_ce``, ``code_accuracy`` (argmax = frame code, over
all B*L*h*w positions), ``commitment_loss``, ``grad_norm``, ``learning_rate``,
codebook summaries over the M codebooks (``learners.maze_vq.loop``). ``valid/``:
``code_ce``, ``code_accuracy``, ``commitment_loss``, ``perplexity_*`` /
``usage_*`` of the pooled validation counts.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from learners.common.evaluation import weighted_means
from learners.common.interface import LoopLearner, restore_learner
from learners.common.state import VQTrainState as TrainState
from learners.maze_vq.loop import codebook_summary, loop_hooks
from networks.maze_state_vqvae import (
    MazeStateVQVAE,
    MazeStateVQVAEConfig,
    check_actions,
    check_code_sequences,
    code_accuracy,
    code_cross_entropy,
)
from networks.vector_quantizer import VQ_RNG, VQ_STATE, VQConfig, perplexity


def model_config(config: ml_collections.ConfigDict) -> MazeStateVQVAEConfig:
    """Network dataclass from ``data`` and ``state.model`` / ``state.vq`` of a full config."""
    m, d = config.state.model, config.data
    return MazeStateVQVAEConfig(
        grid_size=d.grid_size,
        num_frame_codes=d.num_frame_codes,
        num_actions=d.num_actions,
        vq=VQConfig(**config.state.vq.to_dict()),
        **m.to_dict(),
    )


def make_optimizer(block: ml_collections.ConfigDict):
    """(Adam with exponential decay and optional clipping, its schedule)."""
    o = block.optim
    schedule = optax.exponential_decay(o.learning_rate, o.decay_steps, o.decay_rate, o.staircase)
    chain = [optax.clip_by_global_norm(o.grad_clip)] if o.grad_clip else []
    return optax.chain(*chain, optax.adam(schedule)), schedule


def check_range(x: np.ndarray, high: int, name: str) -> None:
    """ValueError naming ``name`` unless every value is in [0, high)."""
    if x.size and (x.min() < 0 or x.max() >= high):
        raise ValueError(f"{name}: values must be in [0, {high}), got [{x.min()}, {x.max()}]")


class MazeStateLearner(LoopLearner):
    """Model + optimiser + jitted steps; ``train`` is the resumable loop."""

    def __init__(self, config: ml_collections.ConfigDict):
        self.full_config = config
        self.config = config.state
        self.model_config = model_config(config)
        self.network = MazeStateVQVAE(self.model_config)
        self.optimizer, self.schedule = make_optimizer(self.config)
        self._base_key = jax.random.PRNGKey(self.config.seed)
        self.train_step = jax.jit(self._train_step)
        self.eval_step = jax.jit(self._eval_step)
        self.encode = jax.jit(self._encode)
        self.decode_indices = jax.jit(self._decode_indices)

    def device_batch(self, batch: Mapping[str, np.ndarray], name: str = "batch") -> dict:
        """Checks ``codes`` / ``actions`` (shapes, dtypes, ranges); moves them to device."""
        mc = self.model_config
        for k in ("codes", "actions"):
            if k not in batch:
                raise ValueError(f"{name}: no {k!r} key (keys {sorted(batch)})")
        codes, actions = np.asarray(batch["codes"]), np.asarray(batch["actions"])
        check_code_sequences(codes, mc.grid_size, f"{name}['codes']")
        check_actions(actions, codes.shape[:2], f"{name}['actions']")
        check_range(codes, mc.num_frame_codes, f"{name}['codes']")
        check_range(actions, mc.num_actions + 1, f"{name}['actions']")
        return {"codes": jnp.asarray(codes, jnp.int32), "actions": jnp.asarray(actions, jnp.int32)}

    def dummy_batch(self) -> dict[str, np.ndarray]:
        """Zero ``codes`` [1, L, h, w] / ``actions`` [1, L] (what ``init`` needs)."""
        d = self.full_config.data
        return {
            "codes": np.zeros((1, d.seq_len, d.grid_size, d.grid_size), np.int32),
            "actions": np.zeros((1, d.seq_len), np.int32),
        }

    def init(self, batch: Mapping[str, np.ndarray]) -> TrainState:
        """Fresh state; ``batch`` only fixes shapes."""
        b = self.device_batch(batch)
        key = jax.random.fold_in(self._base_key, -1 & 0x7FFFFFFF)
        variables = self.network.init({"params": key}, b["codes"], b["actions"], train=True)
        params = variables["params"]
        return TrainState(
            jnp.array(0, jnp.int32), params, variables[VQ_STATE], self.optimizer.init(params)
        )

    def variables(self, state: TrainState) -> dict:
        return {"params": state.params, VQ_STATE: state.vq_state}

    def _train_step(self, state: TrainState, batch: dict):
        key = jax.random.fold_in(self._base_key, state.step)

        def loss_fn(params):
            out, updated = self.network.apply(
                {"params": params, VQ_STATE: state.vq_state},
                batch["codes"],
                batch["actions"],
                train=True,
                mutable=[VQ_STATE],
                rngs={VQ_RNG: key},
            )
            ce = code_cross_entropy(out.logits, batch["codes"])
            return ce + out.vq.commitment_loss, (out, updated, ce)

        (loss, (out, updated, ce)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        new = TrainState(
            state.step + 1, optax.apply_updates(state.params, updates), updated[VQ_STATE], opt_state
        )
        metrics = {
            "loss": loss,
            "code_ce": ce,
            "code_accuracy": code_accuracy(out.logits, batch["codes"]),
            "commitment_loss": out.vq.commitment_loss,
            "grad_norm": optax.global_norm(grads),
            "learning_rate": self.schedule(state.step),
            "perplexity": out.vq.perplexity,  # [M]
            "restarts": out.vq.restarts,  # [M]
            "counts": out.vq.counts,  # [M, K]
        }
        return new, metrics

    def _eval_step(self, state: TrainState, batch: dict):
        out = self.network.apply(self.variables(state), batch["codes"], batch["actions"])
        n = batch["codes"].shape[0]
        m = {
            "code_ce": code_cross_entropy(out.logits, batch["codes"]),
            "code_accuracy": code_accuracy(out.logits, batch["codes"]),
            "commitment_loss": out.vq.commitment_loss,
        }
        return m, jnp.asarray(n, jnp.float32), out.vq.counts

    def evaluate(self, state: TrainState, batches: Iterable[Mapping[str, np.ndarray]]) -> dict:
        """Sample-weighted means over ``batches`` + codebook summaries of the pooled counts."""
        out, counts = weighted_means(
            self.eval_step, state, batches, lambda b: self.device_batch(b, "valid")
        )
        if counts is not None:
            out.update(codebook_summary(np.asarray(perplexity(counts)), np.mean(counts > 0, -1)))
        return out

    def _encode(self, state: TrainState, codes: jax.Array, actions: jax.Array) -> jax.Array:
        net = self.network
        return net.apply(self.variables(state), codes, actions, method=net.encode)

    def _decode_indices(self, state: TrainState, indices: jax.Array, actions: jax.Array):
        net = self.network
        return net.apply(self.variables(state), indices, actions, method=net.decode_indices)

    @staticmethod
    def describe(s: Mapping[str, float]) -> str:
        keys = ("loss", "code_ce", "code_accuracy", "perplexity_mean", "usage_mean", "restarts")
        return " ".join(f"{k} {s[k]:.4f}" for k in keys if k in s)

    def loop_hooks(self, log_fn) -> dict:
        """The maze learners' loop hooks (``learners.maze_vq.loop``)."""
        return loop_hooks(self)


def restore_state(config: ml_collections.ConfigDict, checkpoint_dir: str, step: int | None = None):
    """(learner, TrainState) of ``checkpoint_dir`` (an Orbax manager dir) at ``step``
    (None: the newest readable step)."""
    learner = MazeStateLearner(config)
    return learner, restore_learner(learner, checkpoint_dir, step)
