"""Planning paths: how a window of game steps becomes a sequence of model steps.

A path is a static tuple of step kinds, ``ACTION`` (g) or ``CODE`` (g'), and a
*path batch* holds, for S model steps::

    observation     int32   [B, 72]     the root observation
    actions         int32   [B, S]      action of each ACTION step (0 at CODE steps)
    codes           int32   [B, S, Mc]  codes of each CODE step (0 at ACTION steps)
    policy_mask     float32 [B, S]      1 where the action is a real move to imitate
    value_targets   float32 [B, S]      target of v(h^s), the state before step s
    reward_targets  float32 [B, S]      target of r(h^{s+1}), the reward of step s

built from a window batch of M consecutive steps of one trajectory, as the
batch iterators of ``pipeline.replay`` yield them (extra keys are ignored)::

    observation     int32   [B, M, 72]
    action          int32   [B, M]      (random actions after the game's end)
    policy_mask     float32 [B, M]      0 on the padding after the game's end
    reward          float32 [B, M]
    value_target    float32 [B, M]      (the final result after the end)
    codes           int32   [B, M, Mc]  k_{t+1} = f_enc(s_t, a_t, s_{t+1}) (VQ paths,
                                        added by the code-labelling job)

Paths (Ozair et al. 2021, section 4):
  vq_hybrid             s, a^0, k^1, a^1, k^2, ...   S = 2M (single-player view)
  vq_pure               s, a^0, k^1, k^2, ...        S = M  (codes carry both the
                        agent's and the environment's latent set after step 0)
  muzero_two_player     s, a^0, a^1, a^2, ...        S = M  (two-player view: every
                        ply, values alternate sign as the data stores them)
  muzero_single_player  s, a^0, a^1, ...             S = M  (single-player view; the
                        opponent is implicit in g)

Values: in the single-player view every state carries the final result from the
agent's perspective (discount 1, reward only at the end); the afterstate after
an action shares the value of the state before it. Rewards: the step reward of
agent step m is the target of the transition that completes it (the CODE step of
VQHybrid, the ACTION step of the MuZero paths).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

ACTION = "action"
CODE = "code"
PATHS = ("vq_hybrid", "vq_pure", "muzero_two_player", "muzero_single_player")
DATA_VIEW = {
    "vq_hybrid": "single",
    "vq_pure": "single",
    "muzero_two_player": "two",
    "muzero_single_player": "single",
}


def step_kinds(path: str, num_steps: int) -> tuple[str, ...]:
    """Static step kinds of ``path`` for a window of ``num_steps`` game steps."""
    if path == "vq_hybrid":
        return (ACTION, CODE) * num_steps
    if path == "vq_pure":
        return (ACTION,) + (CODE,) * (num_steps - 1)
    if path in ("muzero_two_player", "muzero_single_player"):
        return (ACTION,) * num_steps
    raise ValueError(f"unknown planning path {path!r}; expected one of {PATHS}")


def uses_codes(path: str) -> bool:
    return path in ("vq_hybrid", "vq_pure")


def path_batch(window: Mapping[str, np.ndarray], path: str, num_codebooks: int) -> dict:
    """Window batch (M game steps) -> path batch (S model steps); see module doc."""
    obs = np.asarray(window["observation"])
    if obs.ndim != 3:
        raise ValueError(f"window 'observation' must be [B, M, 72], got {obs.shape}")
    b, m = obs.shape[:2]
    kinds = step_kinds(path, m)
    s = len(kinds)
    acts = np.asarray(window["action"], np.int32)
    pmask = np.asarray(window["policy_mask"], np.float32)
    rewards = np.asarray(window["reward"], np.float32)
    values = np.asarray(window["value_target"], np.float32)
    mc = max(num_codebooks, 1)
    if uses_codes(path):
        if "codes" not in window:
            raise ValueError(f"path {path!r} needs 'codes' in the window batch (run labelling)")
        codes_in = np.asarray(window["codes"], np.int32).reshape(b, m, -1)
        if codes_in.shape[-1] != num_codebooks:
            raise ValueError(
                f"window codes have {codes_in.shape[-1]} codebooks, the model {num_codebooks}"
            )
    out = {
        "observation": obs[:, 0].astype(np.int32),
        "actions": np.zeros((b, s), np.int32),
        "codes": np.zeros((b, s, mc), np.int32),
        "policy_mask": np.zeros((b, s), np.float32),
        "value_targets": np.zeros((b, s), np.float32),
        "reward_targets": np.zeros((b, s), np.float32),
    }
    if path == "vq_hybrid":
        out["actions"][:, 0::2] = acts
        out["policy_mask"][:, 0::2] = pmask
        out["codes"][:, 1::2] = codes_in
        out["value_targets"][:, 0::2] = values
        out["value_targets"][:, 1::2] = values
        out["reward_targets"][:, 1::2] = rewards
    elif path == "vq_pure":
        out["actions"][:, 0] = acts[:, 0]
        out["policy_mask"][:, 0] = pmask[:, 0]
        out["codes"][:, 1:] = codes_in[:, : m - 1]
        out["value_targets"][:] = values
        out["reward_targets"][:] = rewards
    else:
        out["actions"][:] = acts
        out["policy_mask"][:] = pmask
        out["value_targets"][:] = values
        out["reward_targets"][:] = rewards
    return out
