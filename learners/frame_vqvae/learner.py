"""Learner of the maze frame VQVAE (stage one of the 3-D maze track).

Fed by ANY iterator of batch dicts ``{"frames": uint8 [B, S, S, 3]}`` (see
``learners.frame_vqvae.data`` for in-memory sources).

``FrameVQVAELearner`` holds the model, Adam (exponential learning-rate decay,
optional global-norm clipping) and jitted pure steps on ``TrainState``. ``train``
is the shared resumable loop (``learners.common.training``): it restores the
latest Orbax checkpoint of ``workdir``, asks ``make_iterator(start_step)`` for
data from that step on, checkpoints every ``checkpoint_every`` steps, logs
scalars (TensorBoard + ``metrics.jsonl``) every ``log_every`` steps and
validates every ``eval_every`` steps. All randomness of a
step is ``fold_in(PRNGKey(seed), step)``, so with batches that depend only on
the step (``data.random_batches``) a resumed run reproduces an uninterrupted one.

Logged ``train/`` scalars: ``loss`` (weighted reconstruction loss + commitment),
``reconstruction_loss`` (the configured kind), ``mse`` and ``psnr`` (per-frame
MSE of the clipped reconstruction on the [0, 1] scale, PSNR with peak 1 in dB,
mean over the batch of the last step), ``commitment_loss``, ``grad_norm``,
``learning_rate``, ``perplexity`` (codes of the last batch), ``usage`` (fraction
of the K codes used over the last ``usage_window`` steps), ``restarts``
(dead-code restarts summed over the log interval; the first step initialises
the codebook by restarting all K codes), ``steps_per_sec``,
``samples_per_sec``, ``data_wait_fraction``. ``valid/``: ``mse``, ``psnr``,
``reconstruction_loss``, ``commitment_loss``, ``perplexity``, ``usage`` over the
whole validation pass, ``num_samples``.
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
from learners.common.training import interval_usage, timing_note
from networks.frame_vqvae import (
    FrameVQVAE,
    FrameVQVAEConfig,
    check_frames,
    frame_mse,
    psnr,
    reconstruction_loss,
)
from networks.vector_quantizer import VQ_RNG, VQ_STATE, VQConfig


def model_config(config: ml_collections.ConfigDict) -> FrameVQVAEConfig:
    """Network dataclass from the ``model`` and ``vq`` blocks of a config."""
    m = config.model
    return FrameVQVAEConfig(
        frame_size=m.frame_size,
        num_downsamples=m.num_downsamples,
        hidden=m.hidden,
        num_res_blocks=m.num_res_blocks,
        res_bottleneck=m.res_bottleneck,
        vq=VQConfig(**config.vq.to_dict()),
    )


def learning_rate_schedule(config: ml_collections.ConfigDict) -> optax.Schedule:
    o = config.optim
    return optax.exponential_decay(
        init_value=o.learning_rate,
        transition_steps=o.decay_steps,
        decay_rate=o.decay_rate,
        staircase=o.staircase,
    )


def _usage(counts: np.ndarray) -> dict[str, float]:
    """``perplexity`` and ``usage`` (fraction of codes used) of counts [1, K]."""
    c = np.asarray(counts, np.float64)[0]
    p = c / max(c.sum(), 1e-12)
    ent = -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0))
    return {"perplexity": float(np.exp(ent)), "usage": float(np.mean(c > 0))}


class FrameVQVAELearner(LoopLearner):
    """Model + optimiser + jitted steps; ``train`` is the resumable loop."""

    def __init__(self, config: ml_collections.ConfigDict):
        self.config = config
        self.model_config = model_config(config)
        self.network = FrameVQVAE(self.model_config)
        self.loss_kind = config.loss.reconstruction
        if self.loss_kind not in ("mse", "l1"):
            raise ValueError(f"loss.reconstruction {self.loss_kind!r} not in ('mse', 'l1')")
        self.schedule = learning_rate_schedule(config)
        chain = []
        if config.optim.grad_clip:
            chain.append(optax.clip_by_global_norm(config.optim.grad_clip))
        chain.append(optax.adam(self.schedule))
        self.optimizer = optax.chain(*chain)
        self._base_key = jax.random.PRNGKey(config.seed)
        self.train_step = jax.jit(self._train_step)
        self.eval_step = jax.jit(self._eval_step)

    def device_batch(self, batch: Mapping[str, np.ndarray], name: str = "batch") -> dict:
        """Checks ``batch["frames"]`` (uint8 [B, S, S, 3]) and moves it (+ mask) to device."""
        if "frames" not in batch:
            raise ValueError(f"{name}: no 'frames' key (keys {sorted(batch)})")
        check_frames(batch["frames"], self.model_config.frame_size, f"{name}['frames']")
        out = {"frames": jnp.asarray(batch["frames"])}
        if "mask" in batch:
            out["mask"] = jnp.asarray(batch["mask"], jnp.float32)
        return out

    # ---------------------------------------------------------------- state
    def dummy_batch(self) -> dict[str, np.ndarray]:
        """One zero frame uint8 [1, S, S, 3] (what ``init`` needs)."""
        s = self.model_config.frame_size
        return {"frames": np.zeros((1, s, s, 3), np.uint8)}

    def init(self, batch: Mapping[str, np.ndarray]) -> TrainState:
        """Fresh state; ``batch`` only fixes shapes."""
        frames = self.device_batch(batch)["frames"]
        key = jax.random.fold_in(self._base_key, -1 & 0x7FFFFFFF)
        variables = self.network.init({"params": key}, frames, train=True)
        params = variables["params"]
        return TrainState(
            step=jnp.array(0, jnp.int32),
            params=params,
            vq_state=variables[VQ_STATE],
            opt_state=self.optimizer.init(params),
        )

    # ---------------------------------------------------------------- steps
    def _train_step(self, state: TrainState, batch: dict[str, jax.Array]):
        key = jax.random.fold_in(self._base_key, state.step)
        frames = batch["frames"]
        weight = self.config.loss.reconstruction_weight

        def loss_fn(params):
            out, updated = self.network.apply(
                {"params": params, VQ_STATE: state.vq_state},
                frames,
                train=True,
                mutable=[VQ_STATE],
                rngs={VQ_RNG: key},
            )
            recon = reconstruction_loss(frames, out.recon, self.loss_kind)
            loss = weight * recon + out.vq.commitment_loss
            return loss, (out, updated, recon)

        (loss, (out, updated, recon)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.params
        )
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        new_state = TrainState(
            step=state.step + 1,
            params=optax.apply_updates(state.params, updates),
            vq_state=updated[VQ_STATE],
            opt_state=opt_state,
        )
        mse = frame_mse(frames, out.recon)
        metrics = {
            "loss": loss,
            "reconstruction_loss": recon,
            "mse": jnp.mean(mse),
            "psnr": jnp.mean(psnr(mse)),
            "commitment_loss": out.vq.commitment_loss,
            "grad_norm": optax.global_norm(grads),
            "learning_rate": self.schedule(state.step),
            "perplexity": out.vq.perplexity[0],
            "restarts": out.vq.restarts[0],
            "counts": out.vq.counts,  # [1, K]
        }
        return new_state, metrics

    def _eval_step(self, state: TrainState, batch: dict[str, jax.Array]):
        frames = batch["frames"]
        out = self.network.apply(
            {"params": state.params, VQ_STATE: state.vq_state}, frames, train=False
        )
        w = batch.get("mask")
        w = jnp.ones(frames.shape[0]) if w is None else w
        n = jnp.maximum(jnp.sum(w), 1.0)
        mse = frame_mse(frames, out.recon)
        sq = jnp.sum((out.z - out.vq.quantized.reshape(out.z.shape)) ** 2, -1)  # [B, h, w]
        m = {
            "mse": jnp.sum(mse * w) / n,
            "psnr": jnp.sum(psnr(mse) * w) / n,
            "reconstruction_loss": reconstruction_loss(frames, out.recon, self.loss_kind, w),
            "commitment_loss": self.model_config.vq.beta * jnp.sum(jnp.mean(sq, (1, 2)) * w) / n,
        }
        onehot = jax.nn.one_hot(out.indices, self.model_config.vq.num_codes)  # [B, h, w, K]
        counts = jnp.sum(onehot * w[:, None, None, None], (0, 1, 2))[None]  # [1, K]
        return m, jnp.sum(w), counts

    def evaluate(self, state: TrainState, batches: Iterable[Mapping[str, np.ndarray]]):
        """Weighted means of the eval metrics over all batches, plus ``perplexity``
        / ``usage`` of the pooled code counts and ``num_samples``."""
        out, counts = weighted_means(
            self.eval_step, state, batches, lambda b: self.device_batch(b, "valid")
        )
        if counts is not None:
            out.update(_usage(counts))
        return out

    # ---------------------------------------------------------------- loop
    def loop_hooks(self, log_fn) -> dict:
        """Log lines, interval sums and scalars of ``train`` (``LoopLearner``)."""
        c = self.config
        usage = interval_usage(c)

        def interval_scalars(metrics, sums):
            usage.add(sums["counts"])
            return {
                "usage": float(usage.fraction_used()[0]),
                "restarts": float(sums["restarts"]),  # replaces the last step's count
            }

        def format_log(step, s, elapsed):
            return (
                f"step {step} loss {s['loss']:.5f} mse {s['mse']:.5f} "
                f"psnr {s['psnr']:.2f} dB ppl {s['perplexity']:.1f} "
                f"usage {s['usage']:.3f} restarts {s['restarts']:.0f} "
                f"{timing_note(s, elapsed)}"
            )

        def format_eval(step, v):
            nan = float("nan")
            return (
                f"valid step {step}: psnr {v.get('psnr', nan):.2f} dB "
                f"mse {v.get('mse', nan):.5f} "
                f"ppl {v.get('perplexity', nan):.1f} "
                f"usage {v.get('usage', nan):.3f} ({v['num_samples']:.0f} frames)"
            )

        return dict(
            sum_keys=("counts", "restarts"),
            interval_scalars=interval_scalars,
            format_log=format_log,
            format_eval=format_eval,
            samples_per_step=c.batch_size,
        )


def restore_state(config: ml_collections.ConfigDict, checkpoint_dir: str, step: int | None = None):
    """(learner, TrainState) of ``checkpoint_dir`` (an Orbax manager dir) at ``step``
    (None: the newest readable step)."""
    learner = FrameVQVAELearner(config)
    return learner, restore_learner(learner, checkpoint_dir, step)
