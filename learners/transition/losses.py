"""Unroll of the transition model along a planning path, and the paper's loss.

    L = (1/|A|) sum_{s in A} CE(a^s, pi(h^s)) * policy_mask
      + (1/|C|) sum_{s in C} CE(k^s, tau(h^s))
      + alpha/S sum_s (v(h^s) - z^s)^2 + beta/S sum_s (r(h^{s+1}) - u^s)^2
      + gamma (1/N sum_{a' in N} r(h^0, a')^2 + (r(h^0, a^0) - u^0)^2)

with teacher forcing on the observed actions and codes (A and C: the action and
code steps of the path, S all steps). The policy term is averaged over the
unmasked action steps. Gradients into the recurrent state are halved at every
step, as in MuZero.

The last term (``negatives`` = |N| > 0) contrasts the reward of the move played
at the root with that of |N| other moves: the root policy's most probable moves
other than the played one (no gradient through the choice). Chess rewards a move
only when it mates, and a position with a mate in one is nearly always shown with
its mating move played, so without the term the reward head learns "this position
pays" instead of "this move pays". Their target is 0, which is exact except for a
second mating move in the same position. On paths whose reward comes at the code
step (VQHybrid), the other move's afterstate takes its most probable code first.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from learners.transition.paths import ACTION, CODE
from networks.transition_model import (
    TransitionModel,
    TransitionModelSpec,
    joint_code_index,
    split_joint_code,
)


def _scale_gradient(x: jax.Array, scale: float) -> jax.Array:
    return x * scale + jax.lax.stop_gradient(x) * (1.0 - scale)


def _negative_actions(policy_logits: jax.Array, played: jax.Array, count: int) -> jax.Array:
    """int32 [B, count]: the most probable actions of ``policy_logits`` [B, A] other
    than ``played`` [B] (no gradient)."""
    logits = jax.lax.stop_gradient(policy_logits)
    logits = logits.at[jnp.arange(logits.shape[0]), played].set(-jnp.inf)
    return jax.lax.top_k(logits, count)[1].astype(jnp.int32)


def _negative_rewards(module: TransitionModel, state, actions, code_step_reward: bool):
    """float [B, N]: predicted rewards of ``actions`` [B, N] taken in ``state`` [B, ...]."""
    b, n = actions.shape
    tiled = jnp.repeat(state, n, axis=0)
    after = module.action_step(tiled, actions.reshape(-1))
    out = module.predict(after)
    if code_step_reward:
        logits = jax.lax.stop_gradient(out["code_logits"])
        spec = module.spec
        if spec.code_head == "joint":
            code = split_joint_code(jnp.argmax(logits, -1), spec.num_codebooks, spec.codebook_size)
        else:
            code = jnp.argmax(logits, -1)
        out = module.predict(module.code_step(after, code.astype(jnp.int32)))
    return out["reward"].reshape(b, n)


def _reward_index(kinds: tuple[str, ...]) -> int:
    """Index into ``unroll``'s outputs of the state whose reward is the first agent
    step's (after its code on VQHybrid, after its action elsewhere)."""
    hybrid = len(kinds) > 1 and kinds[1] == CODE and kinds.count(ACTION) > 1
    return 2 if hybrid else 1


def unroll(
    network: TransitionModel, params, batch: dict, kinds: tuple[str, ...], negatives: int = 0
) -> list[dict]:
    """Head outputs at h^0 .. h^S (S = len(kinds)); a list of S + 1 dicts. With
    ``negatives`` = N > 0 the first dict also holds ``negative_rewards`` [B, N]: the
    rewards of N other moves at the root (module doc)."""

    def run(module: TransitionModel):
        state = module.represent(batch["observation"])
        outputs = [module.predict(state)]
        if negatives:
            others = _negative_actions(
                outputs[0]["policy_logits"], batch["actions"][:, 0], negatives
            )
            code_step_reward = _reward_index(kinds) == 2
            outputs[0] = dict(
                outputs[0],
                negative_rewards=_negative_rewards(module, state, others, code_step_reward),
            )
        for s, kind in enumerate(kinds):
            state = _scale_gradient(state, 0.5)
            if kind == ACTION:
                state = module.action_step(state, batch["actions"][:, s])
            else:
                state = module.code_step(state, batch["codes"][:, s])
            outputs.append(module.predict(state))
        return outputs

    return network.apply({"params": params}, method=run)


def _code_ce(code_logits: jax.Array, codes: jax.Array, spec: TransitionModelSpec) -> jax.Array:
    """float [B]: cross entropy of the code head against int [B, Mc] codes."""
    if spec.code_head == "joint":
        target = joint_code_index(codes, spec.codebook_size)
        return optax.softmax_cross_entropy_with_integer_labels(code_logits, target)
    ce = optax.softmax_cross_entropy_with_integer_labels(code_logits, codes)  # [B, Mc]
    return jnp.sum(ce, axis=-1)


def loss_and_metrics(
    network: TransitionModel,
    params,
    batch: dict,
    kinds: tuple[str, ...],
    value_weight: float = 1.0,
    reward_weight: float = 1.0,
    negatives: int = 0,
    negative_weight: float = 1.0,
) -> tuple[jax.Array, dict]:
    """Scalar loss and a dict of metrics (accuracies per step kind, by depth)."""
    spec = network.spec
    outs = unroll(network, params, batch, kinds, negatives)
    num_steps = len(kinds)
    pol_terms, pol_weights, pol_correct = [], [], []
    code_terms, code_correct = [], []
    value_terms, reward_terms, value_sign = [], [], []
    metrics = {}
    for s, kind in enumerate(kinds):
        head = outs[s]
        v_target = batch["value_targets"][:, s]
        value_terms.append(jnp.mean(jnp.square(head["value"] - v_target)))
        nonzero = jnp.abs(v_target) > 0
        value_sign.append(
            jnp.sum((jnp.sign(head["value"]) == jnp.sign(v_target)) * nonzero)
            / jnp.maximum(jnp.sum(nonzero), 1)
        )
        reward_terms.append(
            jnp.mean(jnp.square(outs[s + 1]["reward"] - batch["reward_targets"][:, s]))
        )
        if kind == ACTION:
            mask = batch["policy_mask"][:, s]
            ce = optax.softmax_cross_entropy_with_integer_labels(
                head["policy_logits"], batch["actions"][:, s]
            )
            hit = jnp.argmax(head["policy_logits"], -1) == batch["actions"][:, s]
            pol_terms.append(jnp.sum(ce * mask))
            pol_weights.append(jnp.sum(mask))
            pol_correct.append(jnp.sum(hit * mask))
        elif kind == CODE:
            code_terms.append(jnp.mean(_code_ce(head["code_logits"], batch["codes"][:, s], spec)))
            if spec.code_head == "joint":
                pred = jnp.argmax(head["code_logits"], -1)
                hit = pred == joint_code_index(batch["codes"][:, s], spec.codebook_size)
            else:
                hit = jnp.all(jnp.argmax(head["code_logits"], -1) == batch["codes"][:, s], -1)
            code_correct.append(jnp.mean(hit))
    policy_weight = jnp.maximum(sum(pol_weights), 1.0) if pol_weights else 1.0
    policy_loss = sum(pol_terms) / policy_weight if pol_terms else jnp.zeros(())
    code_loss = sum(code_terms) / len(code_terms) if code_terms else jnp.zeros(())
    value_loss = sum(value_terms) / num_steps
    reward_loss = sum(reward_terms) / num_steps
    loss = policy_loss + code_loss + value_weight * value_loss + reward_weight * reward_loss
    if negatives:
        negative_rewards = outs[0]["negative_rewards"]
        played = outs[_reward_index(kinds)]["reward"]
        target = batch["reward_targets"][:, _reward_index(kinds) - 1]
        # The played root move's reward counts here once more, at the same weight as
        # the other moves' (in the mean over every step above it is 1/S of a term).
        negative_loss = jnp.mean(jnp.square(negative_rewards)) + jnp.mean(
            jnp.square(played - target)
        )
        loss = loss + negative_weight * negative_loss
        # How often the played move's reward beats every other move's, where it pays.
        pays = target > 0.5
        beats = played > jnp.max(negative_rewards, axis=-1)
        metrics.update(
            negative_reward_loss=negative_loss,
            paying_move_reward_top=jnp.sum(beats * pays) / jnp.maximum(jnp.sum(pays), 1),
            paying_windows=jnp.mean(pays),
        )
    metrics.update(
        loss=loss,
        policy_loss=policy_loss,
        code_loss=code_loss,
        value_loss=value_loss,
        reward_loss=reward_loss,
        value_sign_accuracy=sum(value_sign) / num_steps,
    )
    if pol_correct:
        metrics["policy_top1"] = sum(pol_correct) / policy_weight
        metrics["root_policy_top1"] = pol_correct[0] / jnp.maximum(pol_weights[0], 1.0)
    if code_correct:
        metrics["code_accuracy"] = sum(code_correct) / len(code_correct)
    return loss, metrics
