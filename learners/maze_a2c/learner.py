"""A2C for the first-person maze: pure loss/update functions and a resumable loop.

Batch (from ``actors.maze_collection.MazeCollector.rollout``; T unroll, E envs):
  pixels uint8 [T, E, S, S, 3], actions int32 [T, E], rewards float32 [T, E],
  dones float32 [T, E] (1 where the step ended an episode), bootstrap_pixels
  uint8 [E, S, S, 3].

Returns are n-step with bootstrap: ``G_t = r_t + gamma * (1 - done_t) * G_{t+1}``
with ``G_T = V(bootstrap_pixels)``; an episode end cuts the return (the maze's
time-limit truncation is treated as termination: the agent sees no clock).
Loss = policy gradient ``-mean(log pi(a_t) * stop_grad(G_t - V_t))``
+ ``value_coef * mean((G_t - V_t)^2)`` - ``entropy_coef * mean(entropy)``;
optimiser RMSProp or Adam after global-norm clipping.

``train`` runs the shared resumable loop (``learners.common.training``): it
restores the newest readable Orbax checkpoint of ``workdir/checkpoints`` (step,
params, optimiser state), asks the collector for one rollout per update with
action key ``fold_in(PRNGKey(seed + 1), step)``, checkpoints every
``checkpoint_every`` updates and at the end (and on SIGTERM or a stop request),
and logs loss parts, entropy, mean episode return and env steps/s to
``workdir/metrics.jsonl`` (+ TensorBoard).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax

from envs.maze import NUM_ACTIONS
from learners.common.state import TrainState
from learners.common.training import run_training
from networks.maze_agent import MazeAgentConfig, MazeAgentNet

ApplyFn = Callable[[Any, jax.Array], tuple[jax.Array, jax.Array]]


@dataclasses.dataclass(frozen=True)
class A2CHyper:
    """discount: gamma per env step; value_coef, entropy_coef: loss weights."""

    discount: float
    value_coef: float
    entropy_coef: float

    @classmethod
    def from_config(cls, config: ml_collections.ConfigDict) -> A2CHyper:
        return cls(float(config.discount), float(config.value_coef), float(config.entropy_coef))


class Collector(Protocol):
    num_envs: int
    unroll_length: int

    def rollout(
        self, params: Any, learner_step: int, key: jax.Array
    ) -> tuple[dict[str, np.ndarray], list[float]]: ...


def network_config(config: ml_collections.ConfigDict) -> MazeAgentConfig:
    m = config.model
    return MazeAgentConfig(
        num_actions=NUM_ACTIONS,
        channels=tuple(m.channels),
        kernels=tuple(m.kernels),
        strides=tuple(m.strides),
        mlp_hidden=int(m.mlp_hidden),
    )


def make_apply_fn(network: MazeAgentNet) -> ApplyFn:
    """``(params, pixels uint8 [B,S,S,3]) -> (logits [B,A], value [B])``."""
    return lambda params, pixels: network.apply({"params": params}, pixels)


def make_optimizer(config: ml_collections.ConfigDict) -> optax.GradientTransformation:
    o = config.optim
    if o.name == "rmsprop":
        opt = optax.rmsprop(o.learning_rate, decay=o.rmsprop_decay, eps=o.eps)
    elif o.name == "adam":
        opt = optax.adam(o.learning_rate, eps=o.eps)
    else:
        raise ValueError(f"unknown optimiser {o.name!r}; expected 'rmsprop' or 'adam'")
    if o.max_grad_norm > 0:
        opt = optax.chain(optax.clip_by_global_norm(o.max_grad_norm), opt)
    return opt


def init_state(
    network: MazeAgentNet, optimizer: optax.GradientTransformation, image_size: int, key
) -> TrainState:
    pixels = jnp.zeros((1, image_size, image_size, 3), jnp.uint8)
    params = network.init(key, pixels)["params"]
    return TrainState(
        step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params)
    )


def n_step_returns(rewards: jax.Array, discounts: jax.Array, bootstrap: jax.Array) -> jax.Array:
    """float [T, B] returns ``G_t = rewards_t + discounts_t * G_{t+1}``, ``G_T = bootstrap``.

    rewards, discounts: [T, B] (discount 0 at an episode end cuts the return);
    bootstrap: [B], value of the state after the last step.
    """

    def backward(carry, inputs):
        reward, discount = inputs
        g = reward + discount * carry
        return g, g

    _, returns = jax.lax.scan(backward, bootstrap, (rewards, discounts), reverse=True)
    return returns


def a2c_loss(
    params: Any, apply_fn: ApplyFn, batch: dict[str, jax.Array], hyper: A2CHyper
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """(scalar loss, metrics) of one rollout batch (see module docstring)."""
    T, E = batch["actions"].shape
    pixels = jnp.concatenate(
        [batch["pixels"].reshape(T * E, *batch["pixels"].shape[2:]), batch["bootstrap_pixels"]]
    )
    logits, values = apply_fn(params, pixels)
    bootstrap = jax.lax.stop_gradient(values[T * E :])
    logits = logits[: T * E].reshape(T, E, -1)
    values = values[: T * E].reshape(T, E)
    discounts = hyper.discount * (1.0 - batch["dones"])
    returns = n_step_returns(batch["rewards"], discounts, bootstrap)
    advantages = jax.lax.stop_gradient(returns - values)
    log_probs = jax.nn.log_softmax(logits)
    taken = jnp.take_along_axis(log_probs, batch["actions"][..., None], axis=-1)[..., 0]
    pg_loss = -jnp.mean(taken * advantages)
    value_loss = jnp.mean(jnp.square(returns - values))
    entropy = jnp.mean(-jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1))
    loss = pg_loss + hyper.value_coef * value_loss - hyper.entropy_coef * entropy
    metrics = {
        "loss": loss,
        "pg_loss": pg_loss,
        "value_loss": value_loss,
        "entropy": entropy,
        "mean_value": jnp.mean(values),
        "mean_return_target": jnp.mean(returns),
        "mean_advantage": jnp.mean(advantages),
    }
    return loss, metrics


def make_update_fn(
    apply_fn: ApplyFn, optimizer: optax.GradientTransformation, hyper: A2CHyper
) -> Callable[[TrainState, dict], tuple[TrainState, dict]]:
    """Jitted ``(state, batch) -> (state, metrics)``: one A2C gradient step."""

    @jax.jit
    def update(state: TrainState, batch: dict[str, jax.Array]):
        grads, metrics = jax.grad(a2c_loss, has_aux=True)(state.params, apply_fn, batch, hyper)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics["grad_norm"] = optax.global_norm(grads)
        return TrainState(step=state.step + 1, params=params, opt_state=opt_state), metrics

    return update


def total_updates(config: ml_collections.ConfigDict) -> int:
    """Updates needed for ``total_env_steps`` (each uses num_envs * unroll_length steps)."""
    return math.ceil(config.total_env_steps / (config.num_envs * config.unroll_length))


class _Rollouts:
    """The batch iterator of the A2C loop: the action key ``fold_in(act_key, step)``
    of each update from ``start`` on. It owns the collector (closed with the
    iterator) and the returns of the episodes finished since the last log line."""

    def __init__(self, collector: Collector, act_key: jax.Array, start: int):
        self.collector = collector
        self.returns: list[float] = []
        self.next_step = start
        self._key = act_key

    def __iter__(self):
        return self

    def __next__(self) -> jax.Array:
        key = jax.random.fold_in(self._key, self.next_step)
        self.next_step += 1
        return key

    def close(self) -> None:
        if hasattr(self.collector, "close"):
            self.collector.close()


def train(
    config: ml_collections.ConfigDict,
    make_collector: Callable[[ApplyFn], Collector],
    workdir: str,
    num_updates: int | None = None,
    log_fn: Callable[[str], None] | None = print,
    should_stop: Callable[[], bool] | None = None,
) -> TrainState:
    """Resumable A2C up to ``num_updates`` (default ``total_updates(config)``) in the
    shared loop (``learners.common.training.run_training``: SIGTERM, ``should_stop``
    and ``config.max_train_seconds`` save and stop).

    ``make_collector(apply_fn)`` builds the actors after the checkpoint is found
    (so they can continue episode numbering); it is closed at the end if it has
    ``close``. Each update plays one rollout with the current parameters (no
    prefetching: the data is on-policy). Returns the final state.
    """
    num_updates = total_updates(config) if num_updates is None else int(num_updates)
    network = MazeAgentNet(network_config(config))
    apply_fn = make_apply_fn(network)
    optimizer = make_optimizer(config)
    update = make_update_fn(apply_fn, optimizer, A2CHyper.from_config(config))
    init_key = jax.random.PRNGKey(config.seed)
    act_key = jax.random.PRNGKey(config.seed + 1)
    env_steps_per_update = config.num_envs * config.unroll_length
    live: dict[str, _Rollouts] = {}

    def make_iterator(start: int) -> _Rollouts:
        live["rollouts"] = _Rollouts(make_collector(apply_fn), act_key, start)
        return live["rollouts"]

    def train_step(state: TrainState, key: jax.Array):
        rollouts = live["rollouts"]
        batch, finished = rollouts.collector.rollout(state.params, int(state.step), key)
        rollouts.returns.extend(finished)
        return update(state, batch)

    def interval_scalars(metrics, sums) -> dict[str, float]:
        rollouts = live["rollouts"]
        returns, rollouts.returns = rollouts.returns, []
        return {
            "mean_episode_return": float(np.mean(returns)) if returns else math.nan,
            "episodes": float(len(returns)),
            "env_steps": float(rollouts.next_step * env_steps_per_update),
        }

    def format_log(step: int, s, elapsed: float) -> str:
        return (
            f"update {step}/{num_updates} loss {s['loss']:.4f} "
            f"pg {s['pg_loss']:.4f} value {s['value_loss']:.4f} "
            f"entropy {s['entropy']:.3f} "
            f"return {s['mean_episode_return']:.2f} ({s['episodes']:.0f} episodes) "
            f"env_steps/s {s['env_steps_per_sec']:.1f}"
        )

    return run_training(
        config,
        lambda _: init_state(network, optimizer, config.env.image_size, init_key),
        train_step,
        make_iterator,
        workdir,
        num_updates,
        log_fn=log_fn,
        interval_scalars=interval_scalars,
        format_log=format_log,
        samples_per_step=env_steps_per_update,
        samples_name="env_steps",
        dummy_batch=None,
        should_stop=should_stop,
        prefetch=0,
    )
