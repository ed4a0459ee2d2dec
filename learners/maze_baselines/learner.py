"""Learner of the two maze baselines: the deterministic LSTM next-frame
predictor (``model.kind = "lstm"``) and the sequential GECO VAE
(``"geco_vae"``), see ``networks.maze_sequence_models``.

Fed by ANY iterator of window batches ``{"frames": uint8 [B, L+1, S, S, 3],
"actions": int [B, L]}`` (``learners.maze_baselines.data`` reads episode files).

Losses (pixels on the [0, 1] scale, unclipped predictions):

* lstm: teacher-forced next-frame MSE, predictions of frames 1..L from frames
  0..L-1 and actions 0..L-1; ``loss = mse``.
* geco_vae: posterior pass over frames 0..L; ``kl`` = KL(q || p) in nats per
  frame (summed over latent dims, mean over frames and batch); distortion = MSE;
  ``loss = kl + lambda * (distortion - tolerance)`` with the GECO multiplier
  update of ``learners.maze_baselines.geco``.

``train`` is the shared resumable loop of ``learners.common.training`` (Orbax
checkpoints of the full ``TrainState`` incl. the GECO multiplier; step
randomness ``fold_in(PRNGKey(seed), step)``),
so with batches that depend only on the step a resumed run equals an
uninterrupted one. Logged ``train/`` scalars: ``loss``, ``mse`` and ``psnr``
(per-frame MSE of the clipped prediction, PSNR ``10 log10(1 / mse)`` dB averaged
over frames), ``grad_norm``, ``steps_per_sec``, ``data_wait_fraction``; GECO
also ``kl``, ``lambda`` (used in the step), ``constraint``, ``constraint_ma``.
``valid/``: the same on validation windows plus ``rollout_psnr`` / ``rollout_mse``
of one open-loop sample after ``eval.prefix_frames`` observed frames.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from learners.common.evaluation import weighted_means
from learners.common.interface import LoopLearner, restore_learner
from learners.maze_baselines import geco
from learners.maze_baselines.sampling import KINDS, Sampler
from networks import maze_sequence_models as msm
from networks.frame_vqvae import psnr
from runstore.runs import checkpoint_step, read_config


@flax.struct.dataclass
class TrainState:
    """step int32 []; params; opt_state; geco (multiplier; constant for lstm)."""

    step: jax.Array
    params: Any
    opt_state: Any
    geco: geco.GecoState


def model_config(config: ml_collections.ConfigDict) -> msm.SequenceModelConfig:
    m = config.model.to_dict()
    m.pop("kind")
    return msm.SequenceModelConfig(**m)


def geco_spec(config: ml_collections.ConfigDict) -> geco.GecoSpec:
    g = config.geco.to_dict()
    return geco.GecoSpec.from_psnr(g.pop("target_psnr"), **g)


def check_batch(batch: Mapping[str, Any], config: msm.SequenceModelConfig, name: str = "batch"):
    """ValueError naming the input unless frames uint8 [B, L+1, S, S, 3] and actions
    int [B, L] in [0, A), L >= 1."""
    for k in ("frames", "actions"):
        if k not in batch:
            raise ValueError(f"{name}: no {k!r} key (keys {sorted(batch)})")
    f, a = batch["frames"], batch["actions"]
    s = config.frame_size
    fs, fd = tuple(np.shape(f)), getattr(f, "dtype", None)
    if fd != np.uint8 or len(fs) != 5 or fs[2:] != (s, s, 3) or fs[1] < 2:
        raise ValueError(f"{name}['frames']: expected uint8 [B, L+1, {s}, {s}, 3], got {fd} {fs}")
    as_, ad = tuple(np.shape(a)), getattr(a, "dtype", None)
    if ad is None or not np.issubdtype(ad, np.integer) or as_ != (fs[0], fs[1] - 1):
        raise ValueError(f"{name}['actions']: expected int [{fs[0]}, {fs[1] - 1}], got {ad} {as_}")
    a = np.asarray(a)
    if a.min() < 0 or a.max() >= config.num_actions:
        raise ValueError(
            f"{name}['actions']: values must be in [0, {config.num_actions}), got {a.min()}..{a.max()}"
        )


def frame_mse(target_uint8: jax.Array, pred: jax.Array) -> jax.Array:
    """Per-frame MSE [...] of the clipped pred [..., S, S, 3] vs uint8 target."""
    err = jnp.clip(pred, 0.0, 1.0) - target_uint8.astype(jnp.float32) / 255.0
    return jnp.mean(err**2, axis=(-3, -2, -1))


def _weighted_mean(x: jax.Array, w: jax.Array) -> jax.Array:
    """Mean of x [B, ...] with row weights w [B]."""
    per = jnp.mean(x.reshape(x.shape[0], -1), axis=1)
    return jnp.sum(per * w) / jnp.maximum(jnp.sum(w), 1.0)


def lstm_loss(model, params, frames, actions, weights):
    """(loss, metrics) of the teacher-forced next-frame MSE."""
    _, preds = msm.lstm_teacher_forced(model, params, frames[:, :-1], actions)
    target = frames[:, 1:].astype(jnp.float32) / 255.0
    distortion = _weighted_mean((preds - target) ** 2, weights)
    mse = frame_mse(frames[:, 1:], preds)  # [B, L]
    return distortion, {
        "loss": distortion,
        "mse": _weighted_mean(mse, weights),
        "psnr": _weighted_mean(psnr(mse), weights),
    }


def geco_loss(model, params, frames, actions, weights, key, lam, tolerance, normalise=False):
    """(loss, metrics) = KL + lam * (distortion - tolerance), divided by 1 + lam when
    ``normalise``; ``constraint`` is C."""
    u = msm.previous_actions(actions, model.config.num_actions)
    out = msm.geco_observe(model, params, frames, u, key)
    target = frames.astype(jnp.float32) / 255.0
    distortion = _weighted_mean((out.recon - target) ** 2, weights)
    kl = _weighted_mean(
        msm.gaussian_kl(out.post_mean, out.post_std, out.prior_mean, out.prior_std), weights
    )
    constraint = distortion - tolerance
    lam = jax.lax.stop_gradient(lam)
    loss = kl + lam * constraint
    if normalise:
        loss = loss / (1.0 + lam)
    mse = frame_mse(frames, out.recon)
    return loss, {
        "loss": loss,
        "kl": kl,
        "constraint": constraint,
        "mse": _weighted_mean(mse, weights),
        "psnr": _weighted_mean(psnr(mse), weights),
    }


class MazeBaselineLearner(LoopLearner):
    """Model + Adam + jitted steps for ``config.model.kind`` in ("lstm", "geco_vae")."""

    def __init__(self, config: ml_collections.ConfigDict):
        self.config = config
        self.kind = config.model.kind
        if self.kind not in KINDS:
            raise ValueError(f"model.kind {self.kind!r} not in {KINDS}")
        self.model_config = model_config(config)
        cls = msm.LSTMFramePredictor if self.kind == "lstm" else msm.GecoSequenceVAE
        self.network = cls(self.model_config)
        self.geco_spec = geco_spec(config)
        chain = []
        if config.optim.grad_clip:
            chain.append(optax.clip_by_global_norm(config.optim.grad_clip))
        chain.append(optax.adam(config.optim.learning_rate))
        self.optimizer = optax.chain(*chain)
        self._base_key = jax.random.PRNGKey(config.seed)
        self.train_step = jax.jit(self._train_step)
        self.eval_step = jax.jit(self._eval_step)
        self.sampler = Sampler(self.network, self.kind)

    def device_batch(self, batch: Mapping[str, Any], name: str = "batch") -> dict:
        """Checks a window batch and moves it (+ mask) to device (actions int32)."""
        check_batch(batch, self.model_config, name)
        b = np.shape(batch["frames"])[0]
        return {
            "frames": jnp.asarray(batch["frames"]),
            "actions": jnp.asarray(batch["actions"], jnp.int32),
            "mask": jnp.asarray(batch.get("mask", np.ones(b, np.float32)), jnp.float32),
        }

    # ---------------------------------------------------------------- state
    def dummy_batch(self) -> dict[str, np.ndarray]:
        """One zero window of one step: frames uint8 [1, 2, S, S, 3], actions [1, 1]."""
        s = self.model_config.frame_size
        return {
            "frames": np.zeros((1, 2, s, s, 3), np.uint8),
            "actions": np.zeros((1, 1), np.int32),
        }

    def init(self, batch: Mapping[str, Any]) -> TrainState:
        """Fresh state; ``batch`` only fixes shapes."""
        d = self.device_batch(batch)
        key = jax.random.fold_in(self._base_key, -1 & 0x7FFFFFFF)
        onehot = msm.one_hot_actions(d["actions"][:, 0], self.model_config.num_actions)
        params = self.network.init(key, d["frames"][:, 0], onehot)["params"]
        return TrainState(
            step=jnp.array(0, jnp.int32),
            params=params,
            opt_state=self.optimizer.init(params),
            geco=geco.init_state(self.geco_spec),
        )

    # ---------------------------------------------------------------- steps
    def _loss(self, params, batch, key, lam):
        f, a, w = batch["frames"], batch["actions"], batch["mask"]
        if self.kind == "lstm":
            return lstm_loss(self.network, params, f, a, w)
        spec = self.geco_spec
        return geco_loss(self.network, params, f, a, w, key, lam, spec.tolerance, spec.normalise)

    def _train_step(self, state: TrainState, batch: dict[str, jax.Array]):
        key = jax.random.fold_in(self._base_key, state.step)
        grads, metrics = jax.grad(self._loss, has_aux=True)(
            state.params, batch, key, state.geco.lam
        )
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        new_geco = state.geco
        if self.kind == "geco_vae":
            new_geco = geco.update(
                state.geco, metrics["constraint"], state.step == 0, self.geco_spec
            )
            metrics = {**metrics, "lambda": state.geco.lam, "constraint_ma": new_geco.c_ma}
        metrics["grad_norm"] = optax.global_norm(grads)
        new_state = TrainState(
            step=state.step + 1, params=params, opt_state=opt_state, geco=new_geco
        )
        return new_state, metrics

    def _eval_step(self, state: TrainState, batch: dict[str, jax.Array]):
        key = jax.random.fold_in(self._base_key, 0x7FFFFFFE)
        _, metrics = self._loss(state.params, batch, key, state.geco.lam)
        return metrics, jnp.sum(batch["mask"])

    def rollout_metrics(self, state: TrainState, batch: dict[str, jax.Array], prefix: int):
        """(mean per-frame mse, psnr) of one open-loop sample's frames x_{T0}..x_L."""
        f, a, w = batch["frames"], batch["actions"], batch["mask"]
        key = jax.random.fold_in(self._base_key, 0x7FFFFFFD)
        sample = self.sampler(state.params, np.asarray(f[:, :prefix]), np.asarray(a), key, 1)
        pred = sample[:, 0, prefix - 1 :].astype(jnp.float32) / 255.0
        mse = frame_mse(f[:, prefix:], pred)
        return _weighted_mean(mse, w), _weighted_mean(psnr(mse), w)

    def evaluate(self, state: TrainState, batches: Iterable[Mapping[str, Any]]) -> dict:
        """Mask-weighted means of the eval metrics (+ rollout_mse / rollout_psnr
        after ``eval.prefix_frames`` frames when the windows are longer)."""
        prefix = int(self.config.eval.prefix_frames)

        def step(state, d):
            m, w = jax.device_get(self.eval_step(state, d))
            m = dict(m)
            if 1 <= prefix < d["frames"].shape[1]:
                m["rollout_mse"], m["rollout_psnr"] = self.rollout_metrics(state, d, prefix)
            return m, w, None

        out, _ = weighted_means(
            step, state, batches, lambda b: self.device_batch(b, "valid"), "num_windows"
        )
        return out

    # ---------------------------------------------------------------- loop
    def loop_hooks(self, log_fn) -> dict:
        """Log lines of ``train`` (``LoopLearner``: the shared resumable loop)."""

        def format_log(step, s, elapsed):
            extra = ""
            if self.kind == "geco_vae":
                extra = f" kl {s['kl']:.3f} lambda {s['lambda']:.4g}"
            return (
                f"step {step} loss {s['loss']:.5f} mse {s['mse']:.5f} "
                f"psnr {s['psnr']:.2f} dB{extra} steps/s {s['steps_per_sec']:.2f}"
            )

        def format_eval(step, v):
            nan = float("nan")
            return (
                f"valid step {step}: psnr {v.get('psnr', nan):.2f} dB, rollout "
                f"psnr {v.get('rollout_psnr', nan):.2f} dB ({v['num_windows']:.0f} windows)"
            )

        return dict(format_log=format_log, format_eval=format_eval)


def restore_state(config: ml_collections.ConfigDict, checkpoint_dir: str, step: int | None = None):
    """(learner, TrainState) of ``checkpoint_dir`` (an Orbax manager dir) at ``step``
    (None: the newest readable step)."""
    learner = MazeBaselineLearner(config)
    return learner, restore_learner(learner, checkpoint_dir, step)


def load_maze_baseline(run_dir: str, step: int | None = None):
    """(learner, TrainState) of a ``python -m learners.maze_baselines`` workdir: its saved
    ``config.json`` and the Orbax checkpoint ``step`` (default the newest readable) of
    ``run_dir/checkpoints``, as ``train`` writes them. ValueError naming ``run_dir``
    for a missing directory, config or checkpoint, or a run of another kind."""
    what = "maze_baselines run"
    run_dir = str(run_dir)
    raw = read_config(run_dir, what)
    model = raw.get("model") if isinstance(raw, dict) else None
    if (
        not isinstance(model, dict)
        or model.get("kind") not in KINDS
        or not {"window_length", "geco", "optim"} <= set(raw)
    ):
        raise ValueError(
            f"{what} {run_dir!r}: config.json is not a maze_baselines config "
            f"(model.kind in {KINDS}, window_length, geco, optim)"
        )
    ckpt, _ = checkpoint_step(run_dir, step, what)  # names what is missing
    return restore_state(ml_collections.ConfigDict(raw), ckpt, step)
