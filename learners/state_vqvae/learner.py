"""Learner of the state VQVAE (stage one of chess training).

Fed by ANY iterator of batch dicts ``{"obs": int32 [B, 72], "action": int32 [B],
"next_obs": int32 [B, 72]}`` (+ optional ``"mask"`` float32 [B]); see
``learners.state_vqvae.data`` for in-memory sources and ``adapt_batch``.

``StateVQVAELearner`` holds the model, the optimiser (Adam with exponential
learning-rate decay) and jitted pure step functions on ``TrainState``. ``train``
runs the shared resumable loop (``learners.common.training``): it restores the
latest Orbax checkpoint of ``workdir``, asks ``make_iterator(start_step)`` for
data from that step on, checkpoints every ``checkpoint_every`` steps, logs
TensorBoard scalars and validates periodically.
All randomness of a step is ``fold_in(PRNGKey(seed), step)``, so with an
iterator whose batches depend only on the step (``data.random_batches``) a run
interrupted and resumed reproduces an uninterrupted one.

A config with an ``agent_vq`` block trains the factorised model (agent latent
set + action decoder, see ``networks.state_vqvae``): the loss adds the action
cross entropy (times ``action_loss_weight``, default 1) and the agent
quantiser's commitment loss, and ``action_accuracy`` / ``agent_perplexity_i`` /
``agent_usage_i`` / ``agent_restarts_i`` are logged next to the env-set metrics.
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
from learners.common.warm_start import fresh_start_hook, merge_matching
from networks.state_vqvae import (
    StateVQVAE,
    StateVQVAEConfig,
    action_accuracy,
    action_loss,
    reconstruction_loss,
    reconstruction_metrics,
)
from networks.vector_quantizer import VQ_RNG, VQ_STATE, VQConfig
from runstore.runs import find_run_dir

# Fields that ``config.json`` snapshots written before the field existed lack, with
# the value those runs trained with (``configs/state_vqvae.py`` sets them for new runs).
SNAPSHOT_DEFAULTS = {"optim.drops": "", "variant": ""}


def model_config(config: ml_collections.ConfigDict) -> StateVQVAEConfig:
    """Network dataclass from the ``model``, ``vq`` (and ``agent_vq``) blocks of a config.

    ``agent_vq`` absent or None: the non-factorised model.
    """
    agent_vq = config.get("agent_vq")
    return StateVQVAEConfig(
        num_blocks=config.model.num_blocks,
        hidden=config.model.hidden,
        bottleneck=config.model.bottleneck,
        global_pooling=config.model.global_pooling,
        action_encoding=config.model.action_encoding,
        latent_channels=config.model.latent_channels,
        field_head_hidden=config.model.field_head_hidden,
        afterstate=config.model.afterstate,
        vq=VQConfig(**config.vq.to_dict()),
        agent_vq=None if agent_vq is None else VQConfig(**agent_vq.to_dict()),
        agent_num_blocks=None if agent_vq is None else config.model.agent_num_blocks,
    )


def _usage_from_counts(counts: np.ndarray, prefix: str = "") -> dict[str, float]:
    """Per-codebook ``{prefix}perplexity_i`` and ``{prefix}usage_i`` of counts [M, K]."""
    p = counts / np.maximum(counts.sum(-1, keepdims=True), 1e-12)
    ent = -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0), -1)
    out = {}
    for i in range(counts.shape[0]):
        out[f"{prefix}perplexity_{i}"] = float(np.exp(ent[i]))
        out[f"{prefix}usage_{i}"] = float(np.mean(counts[i] > 0))
    return out


def learning_rate_schedule(config: ml_collections.ConfigDict) -> optax.Schedule:
    """``optim.learning_rate`` x ``decay_rate ** (step / decay_steps)`` (staircase or
    not), times every ``optim.drops`` scale whose step has been reached: ``drops``
    is a string ``"STEP:SCALE,STEP:SCALE"`` (e.g. ``"15000:0.2,20000:0.2"``; empty =
    none), so a run can end with a few learning-rate drops and stay reproducible
    from its config."""
    o = config.optim
    decay = optax.exponential_decay(
        init_value=o.learning_rate,
        transition_steps=o.decay_steps,
        decay_rate=o.decay_rate,
        staircase=o.staircase,
    )
    drops = parse_drops(o.drops)
    if not drops:
        return decay
    steps = jnp.asarray([s for s, _ in drops])
    scales = jnp.asarray([f for _, f in drops], jnp.float32)
    return lambda step: decay(step) * jnp.prod(jnp.where(step >= steps, scales, 1.0))


def parse_drops(spec: str) -> list[tuple[int, float]]:
    """``"15000:0.2,20000:0.5"`` -> ``[(15000, 0.2), (20000, 0.5)]``; bad specs raise."""
    drops = []
    for part in filter(None, (p.strip() for p in str(spec or "").split(","))):
        step, sep, scale = part.partition(":")
        try:
            if not sep:
                raise ValueError
            drops.append((int(step), float(scale)))
        except ValueError:
            raise ValueError(f"optim.drops {spec!r}: expected 'STEP:SCALE,...'") from None
        if drops[-1][0] < 0 or drops[-1][1] <= 0:
            raise ValueError(f"optim.drops {spec!r}: steps must be >= 0 and scales > 0")
    return sorted(drops)


def _to_device_batch(batch: Mapping[str, np.ndarray]) -> dict[str, jax.Array]:
    out = {
        "obs": jnp.asarray(batch["obs"], jnp.int32),
        "action": jnp.asarray(batch["action"], jnp.int32),
        "next_obs": jnp.asarray(batch["next_obs"], jnp.int32),
    }
    if "mask" in batch:
        out["mask"] = jnp.asarray(batch["mask"], jnp.float32)
    return out


class StateVQVAELearner(LoopLearner):
    """Model + optimiser + jitted steps; ``train`` is the resumable loop."""

    def __init__(self, config: ml_collections.ConfigDict):
        self.config = config
        self.model_config = model_config(config)
        self.factorised = self.model_config.factorised
        self.network = StateVQVAE(self.model_config)
        self.schedule = learning_rate_schedule(config)
        chain = []
        if config.optim.grad_clip:
            chain.append(optax.clip_by_global_norm(config.optim.grad_clip))
        chain.append(optax.adam(self.schedule))
        self.optimizer = optax.chain(*chain)
        self._base_key = jax.random.PRNGKey(config.seed)
        self.train_step = jax.jit(self._train_step)
        self.eval_step = jax.jit(self._eval_step)

    device_batch = staticmethod(_to_device_batch)  # host batch -> int32 / float32 arrays

    # ---------------------------------------------------------------- state
    def dummy_batch(self) -> dict[str, np.ndarray]:
        """One zero transition (what ``init`` needs)."""
        return {
            "obs": np.zeros((1, 72), np.int32),
            "action": np.zeros((1,), np.int32),
            "next_obs": np.zeros((1, 72), np.int32),
        }

    def init(self, batch: Mapping[str, np.ndarray]) -> TrainState:
        """Fresh state; ``batch`` only fixes shapes."""
        b = _to_device_batch(batch)
        key = jax.random.fold_in(self._base_key, -1 & 0x7FFFFFFF)
        variables = self.network.init(
            {"params": key}, b["obs"], b["action"], b["next_obs"], train=True
        )
        params = variables["params"]
        return TrainState(
            step=jnp.array(0, jnp.int32),
            params=params,
            vq_state=variables[VQ_STATE],
            opt_state=self.optimizer.init(params),
        )

    def warm_start(self, state: TrainState, checkpoint: str) -> tuple[TrainState, list[str]]:
        """Copies every parameter / codebook array of ``checkpoint`` (another state
        VQVAE, e.g. the non-factorised one) whose path and shape match; the rest
        keeps its fresh initialisation. Returns the new state (fresh optimiser
        state, step 0) and the '/'-joined paths of the copied top-level modules."""
        _, source = restore_state(*resolve_checkpoint(checkpoint))
        copied: set[str] = set()
        params = merge_matching(state.params, source.params, copied)
        vq_state = merge_matching(state.vq_state, source.vq_state, copied)
        if not copied:
            raise ValueError(f"init_from {checkpoint!r}: no parameter matches this model")
        new = state.replace(params=params, vq_state=vq_state, opt_state=self.optimizer.init(params))
        return new, sorted(copied)

    # ---------------------------------------------------------------- steps
    def _train_step(self, state: TrainState, batch: dict[str, jax.Array]):
        key = jax.random.fold_in(self._base_key, state.step)
        weights = batch.get("mask")

        def loss_fn(params):
            out, updated = self.network.apply(
                {"params": params, VQ_STATE: state.vq_state},
                batch["obs"],
                batch["action"],
                batch["next_obs"],
                train=True,
                mutable=[VQ_STATE],
                rngs={VQ_RNG: key},
            )
            recon = reconstruction_loss(
                out.square_logits, out.field_logits, batch["next_obs"], weights
            )
            loss = recon + out.vq.commitment_loss
            act = jnp.zeros(())
            if self.factorised:
                act = action_loss(out.action_logits, batch["action"], weights)
                w_act = self.config.action_loss_weight
                loss = loss + w_act * act + out.agent_vq.commitment_loss
            return loss, (out, updated, recon, act)

        (loss, (out, updated, recon, act)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            state.params
        )
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        new_state = TrainState(
            step=state.step + 1,
            params=params,
            vq_state=updated[VQ_STATE],
            opt_state=opt_state,
        )
        metrics = {
            "loss": loss,
            "reconstruction_loss": recon,
            "commitment_loss": out.vq.commitment_loss,
            "grad_norm": optax.global_norm(grads),
            "learning_rate": self.schedule(state.step),
            **reconstruction_metrics(
                out.square_logits, out.field_logits, batch["next_obs"], weights
            ),
            "perplexity": out.vq.perplexity,  # [M]
            "restarts": out.vq.restarts,  # [M]
            "counts": out.vq.counts,  # [M, K]
        }
        if self.factorised:
            metrics.update(
                {
                    "action_loss": act,
                    "action_accuracy": action_accuracy(out.action_logits, batch["action"], weights),
                    "agent_commitment_loss": out.agent_vq.commitment_loss,
                    "agent_perplexity": out.agent_vq.perplexity,  # [M_a]
                    "agent_restarts": out.agent_vq.restarts,  # [M_a]
                    "agent_counts": out.agent_vq.counts,  # [M_a, K_a]
                }
            )
        return new_state, metrics

    def _eval_step(self, state: TrainState, batch: dict[str, jax.Array]):
        out = self.network.apply(
            {"params": state.params, VQ_STATE: state.vq_state},
            batch["obs"],
            batch["action"],
            batch["next_obs"],
            train=False,
        )
        w = batch.get("mask")
        w = jnp.ones(batch["obs"].shape[0]) if w is None else w
        m = reconstruction_metrics(out.square_logits, out.field_logits, batch["next_obs"], w)
        m["reconstruction_loss"] = reconstruction_loss(
            out.square_logits, out.field_logits, batch["next_obs"], w
        )
        m["commitment_loss"] = out.vq.commitment_loss

        def weighted_counts(indices, num_codes):
            return jnp.sum(jax.nn.one_hot(indices, num_codes) * w[:, None, None], 0)

        counts = {"env": weighted_counts(out.vq.indices, self.config.vq.num_codes)}
        if self.factorised:
            m["action_loss"] = action_loss(out.action_logits, batch["action"], w)
            m["action_accuracy"] = action_accuracy(out.action_logits, batch["action"], w)
            m["agent_commitment_loss"] = out.agent_vq.commitment_loss
            counts["agent"] = weighted_counts(
                out.agent_vq.indices, self.model_config.agent_vq.num_codes
            )
        return m, jnp.sum(w), counts

    def evaluate(self, state: TrainState, batches: Iterable[Mapping[str, np.ndarray]]):
        """Weighted means of the eval metrics plus per-codebook perplexity/usage.

        Env codebooks: ``perplexity_i`` / ``usage_i``; agent codebooks (factorised):
        ``agent_perplexity_i`` / ``agent_usage_i``.
        """
        out, counts = weighted_means(self.eval_step, state, batches, _to_device_batch)
        if counts is not None:
            out.update(_usage_from_counts(counts["env"]))
            if "agent" in counts:
                out.update(_usage_from_counts(counts["agent"], "agent_"))
        return out

    # ---------------------------------------------------------------- loop
    def loop_hooks(self, log_fn) -> dict:
        """Log lines, interval sums and scalars of ``train`` (``LoopLearner``)."""
        c = self.config
        usage, agent_usage = interval_usage(c), interval_usage(c)
        m_env, m_agent = c.vq.num_codebooks, self.model_config.num_agent_codebooks

        def codebook_scalars(metrics, sums, window, prefix):
            window.add(sums[f"{prefix}counts"])
            frac = window.fraction_used()
            out = {}
            for i in range(len(frac)):
                out[f"{prefix}perplexity_{i}"] = float(metrics[f"{prefix}perplexity"][i])
                out[f"{prefix}usage_{i}"] = float(frac[i])
                out[f"{prefix}restarts_{i}"] = float(sums[f"{prefix}restarts"][i])
            return out

        def interval_scalars(metrics, sums):
            out = codebook_scalars(metrics, sums, usage, "")
            if self.factorised:
                out.update(codebook_scalars(metrics, sums, agent_usage, "agent_"))
            return out

        def per_codebook(s, name, n, digits):
            return [round(s[f"{name}_{i}"], digits) for i in range(n)]

        def format_log(step, s, elapsed):
            agent_note = ""
            if self.factorised:
                agent_note = (
                    f"act_acc {s['action_accuracy']:.4f} "
                    f"agent_usage {per_codebook(s, 'agent_usage', m_agent, 2)} "
                    f"agent_ppl {per_codebook(s, 'agent_perplexity', m_agent, 1)} "
                )
            return (
                f"step {step} loss {s['loss']:.4f} "
                f"exact {s['exact_match']:.4f} sq_acc {s['square_accuracy']:.5f} "
                f"usage {per_codebook(s, 'usage', m_env, 2)} "
                f"ppl {per_codebook(s, 'perplexity', m_env, 1)} "
                f"{agent_note}{timing_note(s, elapsed)}"
            )

        def format_eval(step, v):
            line = (
                f"valid step {step}: exact {v['exact_match']:.4f} board {v['board_match']:.4f} "
                f"sq_acc {v['square_accuracy']:.5f} "
            )
            line += " ".join(
                f"usage_{i} {v[f'usage_{i}']:.2f} ppl_{i} {v[f'perplexity_{i}']:.1f}"
                for i in range(m_env)
            )
            if self.factorised:
                line += f" act_acc {v['action_accuracy']:.4f} " + " ".join(
                    f"agent_usage_{i} {v[f'agent_usage_{i}']:.2f} "
                    f"agent_ppl_{i} {v[f'agent_perplexity_{i}']:.1f}"
                    for i in range(m_agent)
                )
            return line

        return dict(
            sum_keys=("counts", "restarts", "agent_counts", "agent_restarts"),
            interval_scalars=interval_scalars,
            format_log=format_log,
            format_eval=format_eval,
            on_fresh_start=fresh_start_hook(self.warm_start, c.init_from, log_fn),
            samples_per_step=c.batch_size,
        )


def resolve_checkpoint(path: str) -> tuple[ml_collections.ConfigDict, str]:
    """(config, Orbax manager directory) of a run workdir, a pretrained dir or its
    ``checkpoints`` dir (``runstore.runs.find_run``); RunError, a FileNotFoundError,
    naming ``path`` otherwise. Fields of ``SNAPSHOT_DEFAULTS`` missing from an
    older snapshot are filled in."""
    return find_run_dir(path, "state VQVAE checkpoint", SNAPSHOT_DEFAULTS)


def restore_state(config: ml_collections.ConfigDict, checkpoint_dir: str, step: int | None = None):
    """(learner, TrainState) of ``checkpoint_dir`` (an Orbax manager dir) at ``step``
    (None: the newest readable step)."""
    learner = StateVQVAELearner(config)
    return learner, restore_learner(learner, checkpoint_dir, step)
