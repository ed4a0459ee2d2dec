"""Learner of the maze transition prior (``networks.maze_transformer``) on state latents.

Fed by ANY iterator of batch dicts (L steps, M latents per step):

  latents int [B, L, M]  state-VQVAE codes of frames x_s .. x_{s+L-1};
  actions int [B, L]     the action BEFORE each frame (``START = num_actions``);
  rewards float [B, L]   reward of the step into each frame;
  values  float [B, L]   discounted return from each frame (``data.discount``).

(``learners.maze_vq.data`` windows + ``MazeStateLearner.encode`` make them.) The
tokens are ``interleave(actions, latents)`` (length ``L * (1 + M)``); the loss
is the mean next-latent cross entropy (nats, over B*L*M latent tokens) +
``value_weight`` * MSE(value) + ``reward_weight`` * MSE(reward), the heads read
at each step's last latent token. Adam, jitted pure steps, the resumable loop
of ``learners.maze_vq.loop`` (no randomness in a step: resume is exact).

Logged ``train/`` and ``valid/``: ``loss``, ``latent_ce``, ``latent_accuracy``,
``value_mse``, ``reward_mse`` (+ ``grad_norm``, ``learning_rate`` in train).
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
from learners.common.state import TrainState
from learners.maze_vq.loop import loop_hooks
from learners.maze_vq.state_learner import check_range, make_optimizer
from networks.maze_transformer import (
    MazeTransformer,
    MazeTransformerConfig,
    interleave,
    latent_logits,
    step_outputs,
)


def model_config(config: ml_collections.ConfigDict) -> MazeTransformerConfig:
    """Network dataclass from ``data``, ``state.vq`` and ``prior.model`` of a full config."""
    return MazeTransformerConfig(
        num_actions=config.data.num_actions,
        num_codebooks=config.state.vq.num_codebooks,
        num_codes=config.state.vq.num_codes,
        max_steps=config.data.seq_len,
        **config.prior.model.to_dict(),
    )


def prior_losses(out, batch: Mapping[str, jax.Array], config: MazeTransformerConfig) -> dict:
    """Scalar ``latent_ce``, ``latent_accuracy``, ``value_mse``, ``reward_mse`` of outputs."""
    logits = latent_logits(out, config)  # [B, L, M, K]
    logp = jax.nn.log_softmax(logits, -1)
    target = batch["latents"][..., None]
    value, reward = step_outputs(out, config)
    return {
        "latent_ce": -jnp.mean(jnp.take_along_axis(logp, target, -1)),
        "latent_accuracy": jnp.mean(
            (jnp.argmax(logits, -1) == batch["latents"]).astype(jnp.float32)
        ),
        "value_mse": jnp.mean((value - batch["values"]) ** 2),
        "reward_mse": jnp.mean((reward - batch["rewards"]) ** 2),
    }


class MazePriorLearner(LoopLearner):
    """Model + optimiser + jitted steps; ``train`` is the resumable loop."""

    def __init__(self, config: ml_collections.ConfigDict):
        self.full_config = config
        self.config = config.prior
        self.model_config = model_config(config)
        self.network = MazeTransformer(self.model_config)
        self.optimizer, self.schedule = make_optimizer(self.config)
        self.train_step = jax.jit(self._train_step)
        self.eval_step = jax.jit(self._eval_step)

    def device_batch(self, batch: Mapping[str, np.ndarray], name: str = "batch") -> dict:
        """Checks keys, shapes, dtypes and ranges; moves the batch to device."""
        mc = self.model_config
        for k in ("latents", "actions", "rewards", "values"):
            if k not in batch:
                raise ValueError(f"{name}: no {k!r} key (keys {sorted(batch)})")
        latents, actions = np.asarray(batch["latents"]), np.asarray(batch["actions"])
        if (
            latents.ndim != 3
            or latents.shape[2] != mc.num_codebooks
            or latents.dtype.kind not in "iu"
        ):
            raise ValueError(
                f"{name}['latents']: expected int [B, L, {mc.num_codebooks}], "
                f"got {latents.dtype} {latents.shape}"
            )
        if not 0 < latents.shape[1] <= mc.max_steps:
            raise ValueError(f"{name}['latents']: L={latents.shape[1]} not in [1, {mc.max_steps}]")
        for k, dtype_kinds in (("actions", "iu"), ("rewards", "fiu"), ("values", "fiu")):
            x = np.asarray(batch[k])
            if x.shape != latents.shape[:2] or x.dtype.kind not in dtype_kinds:
                raise ValueError(
                    f"{name}[{k!r}]: expected [B, L] = {list(latents.shape[:2])}, "
                    f"got {x.dtype} {x.shape}"
                )
        check_range(latents, mc.num_codes, f"{name}['latents']")
        check_range(actions, mc.num_actions + 1, f"{name}['actions']")
        return {
            "latents": jnp.asarray(latents, jnp.int32),
            "actions": jnp.asarray(actions, jnp.int32),
            "rewards": jnp.asarray(batch["rewards"], jnp.float32),
            "values": jnp.asarray(batch["values"], jnp.float32),
        }

    def dummy_batch(self) -> dict[str, np.ndarray]:
        """One zero window [1, L] of the config's shapes (what ``init`` needs)."""
        L, m = self.full_config.data.seq_len, self.full_config.state.vq.num_codebooks
        z = np.zeros((1, L), np.float32)
        return {
            "latents": np.zeros((1, L, m), np.int32),
            "actions": z.astype(np.int32),
            "rewards": z,
            "values": z,
        }

    def init(self, batch: Mapping[str, np.ndarray]) -> TrainState:
        """Fresh state; ``batch`` only fixes shapes."""
        b = self.device_batch(batch)
        key = jax.random.PRNGKey(self.config.seed)
        params = self.network.init(key, interleave(b["actions"], b["latents"]))["params"]
        return TrainState(jnp.array(0, jnp.int32), params, self.optimizer.init(params))

    def _losses(self, params, batch):
        out = self.network.apply({"params": params}, interleave(batch["actions"], batch["latents"]))
        m = prior_losses(out, batch, self.model_config)
        c = self.config
        m["loss"] = (
            m["latent_ce"] + c.value_weight * m["value_mse"] + c.reward_weight * m["reward_mse"]
        )
        return m["loss"], m

    def _train_step(self, state: TrainState, batch: dict):
        (_, m), grads = jax.value_and_grad(self._losses, has_aux=True)(state.params, batch)
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        new = TrainState(state.step + 1, optax.apply_updates(state.params, updates), opt_state)
        m.update(grad_norm=optax.global_norm(grads), learning_rate=self.schedule(state.step))
        return new, m

    def _eval_step(self, state: TrainState, batch: dict):
        _, m = self._losses(state.params, batch)
        return m, jnp.asarray(batch["latents"].shape[0], jnp.float32), jnp.zeros(())

    def evaluate(self, state: TrainState, batches: Iterable[Mapping[str, np.ndarray]]) -> dict:
        """Sample-weighted means of the losses over ``batches``."""
        return weighted_means(
            self.eval_step, state, batches, lambda b: self.device_batch(b, "valid")
        )[0]

    @staticmethod
    def describe(s: Mapping[str, float]) -> str:
        keys = ("loss", "latent_ce", "latent_accuracy", "value_mse", "reward_mse")
        return " ".join(f"{k} {s[k]:.4f}" for k in keys if k in s)

    def loop_hooks(self, log_fn) -> dict:
        """The maze learners' loop hooks (``learners.maze_vq.loop``)."""
        return loop_hooks(self)


def restore_state(config: ml_collections.ConfigDict, checkpoint_dir: str, step: int | None = None):
    """(learner, TrainState) of ``checkpoint_dir`` (an Orbax manager dir) at ``step``
    (None: the newest readable step)."""
    learner = MazePriorLearner(config)
    return learner, restore_learner(learner, checkpoint_dir, step)


def latent_windows(state_learner, state, windows: Mapping[str, np.ndarray], batch_size: int = 64):
    """Prior inputs of code windows (``data.all_windows``): ``codes`` replaced by the state
    VQVAE's ``latents`` int32 [N, L, M] (fixed-size zero-padded chunks: one compile)."""
    codes, actions = windows["codes"], windows["actions"]
    out = []
    for s in range(0, len(codes), batch_size):
        c, a = codes[s : s + batch_size], actions[s : s + batch_size]
        n = len(c)
        pad = batch_size - n
        if pad:
            c = np.concatenate([c, np.zeros((pad, *c.shape[1:]), c.dtype)])
            a = np.concatenate([a, np.zeros((pad, *a.shape[1:]), a.dtype)])
        out.append(np.asarray(state_learner.encode(state, jnp.asarray(c), jnp.asarray(a)))[:n])
    result = {k: v for k, v in windows.items() if k != "codes"}
    result["latents"] = np.concatenate(out).astype(np.int32)
    return result
