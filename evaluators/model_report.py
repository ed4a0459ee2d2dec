"""Report on a trained transition model: policy, code, value and reward heads by depth.

    python -m evaluators.model_report --checkpoint C --records GLOB --out DIR \
        [--windows N] [--batch_size B] [--seed S]

``C`` is a transition learner workdir or one step folder ``WORKDIR/checkpoints/<step>``
(``actors.agents.model_bundle.ModelBundle.load``). ``GLOB`` matches trajectory
TFRecords of the path's data view (two-player view for ``muzero_two_player``,
single-player otherwise; VQ paths need records labelled with codes). Up to ``N``
windows of ``config.unroll_steps`` steps (one per trajectory, random start) are
unrolled along the planning path with teacher forcing on the observed actions and
codes, exactly as in the loss (``learners.transition.losses.unroll``).

Writes ``DIR/model_report.json`` and plots ``policy_accuracy.png``,
``value_mse.png`` and (VQ paths) ``code_accuracy.png``. Metrics:

* policy pi at every ACTION step (agent step m: model step 2m for vq_hybrid, m for
  the MuZero paths, only m = 0 for vq_pure), over real moves (policy_mask 1):
  ``policy_top1`` / ``policy_top5`` (unrestricted argmax over all 4672 actions),
  ``policy_top1_legal`` / ``policy_top5_legal`` (pi restricted to the legal moves;
  a move outside the legal mask counts as a miss), ``policy_ce`` (unrestricted
  cross entropy). A move is in the top k when fewer than k actions have a strictly
  larger logit (ties count in the move's favour).
* code head tau at every CODE step, over the codes of real transitions (the code
  of agent step m's transition counts when policy_mask[m] is 1): ``code_top1``
  (the joint code, all codebooks right), ``code_ce`` (cross entropy of the joint
  code, as in the loss) and ``code_perplexity`` = exp(mean entropy of tau's joint
  distribution). Indexed by the agent step whose transition the code encodes
  (vq_hybrid: model step 2m + 1; vq_pure: model step m + 1, none for the last).
* value v: ``value_mse`` and ``value_sign_accuracy`` (sign(v) == sign(z) over
  targets z != 0); reward r: ``reward_mse`` of r(h^{s+1}) against the step's
  reward target. Value and reward average over all windows and steps, padding
  after the game's end included, as in the loss.

JSON layout::

    {checkpoint, path, step, records, windows, real_moves, unroll_steps,
     padded_windows, notes,
     root: {policy_*, policy_ce, real_moves, value_mse, value_sign_accuracy},
     overall: {the same metrics pooled over all steps},
     by_agent_step: {lists of length M: policy_*, real_moves, value_*, reward_mse,
                     code_* (VQ paths); null where the path has no such step},
     by_model_step: {kind: [...], lists of length S of every metric}}

``compute_report(bundle, windows)`` is the library entry (window batches as
numpy dicts with a leading batch dimension, keys of ``learners.transition.paths``
plus ``legal_mask`` bool [B, M, 4672] or ``legal_bits`` uint8 [B, M, 584]; without
either the legal-restricted accuracies are null).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
from collections.abc import Iterable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax

from actors.agents.model_bundle import ModelBundle
from learners.transition import losses, paths
from networks.transition_model import joint_code_index
from runstore.checkpoints import write_json

NUM_ACTIONS = 4672
POLICY_KEYS = ("policy_top1", "policy_top5", "policy_top1_legal", "policy_top5_legal", "policy_ce")
CODE_KEYS = ("code_top1", "code_ce", "code_perplexity")
REPORT_FILE = "model_report.json"


def step_tables(path: str, num_steps: int) -> dict[str, list[int | None]]:
    """Model step of each agent step m = 0..M-1, per head (None: no such step).

    ``state``: the state h of agent step m (value, and policy where it is an ACTION
    step); ``reward``: the step whose reward target is agent step m's reward;
    ``code``: the CODE step predicting the code of agent step m's transition.
    """
    kinds = paths.step_kinds(path, num_steps)
    m = range(num_steps)
    if path == "vq_hybrid":
        state, reward, code = [2 * i for i in m], [2 * i + 1 for i in m], [2 * i + 1 for i in m]
    elif path == "vq_pure":
        state, reward = list(m), list(m)
        code = [i + 1 if i + 1 < num_steps else None for i in m]
    else:
        state, reward, code = list(m), list(m), [None] * num_steps
    policy = [s if kinds[s] == paths.ACTION else None for s in state]
    return {"state": state, "policy": policy, "reward": reward, "code": code}


def _agent_step_of(path: str, num_steps: int) -> list[int]:
    """Agent step each model step belongs to (for the masks of real moves)."""
    tables = step_tables(path, num_steps)
    owner = [0] * len(paths.step_kinds(path, num_steps))
    for key in ("state", "code"):
        for m, s in enumerate(tables[key]):
            if s is not None:
                owner[s] = m
    return owner


def _legal_mask(window: Mapping[str, np.ndarray]) -> np.ndarray | None:
    if "legal_mask" in window:
        return np.asarray(window["legal_mask"], bool)
    if "legal_bits" in window:
        bits = np.asarray(window["legal_bits"], np.uint8)
        return np.unpackbits(bits, axis=-1)[..., :NUM_ACTIONS].astype(bool)
    return None


def _pad(x: np.ndarray, size: int) -> np.ndarray:
    x = np.asarray(x)
    if x.shape[0] == size:
        return x
    return np.concatenate([x, np.zeros((size - x.shape[0], *x.shape[1:]), x.dtype)])


def _topk_hits(logits: jax.Array, target: jax.Array, legal: jax.Array | None):
    """(top1, top5) float [B] hits; ``legal`` restricts the competing actions."""
    target_logit = jnp.take_along_axis(logits, target[:, None], axis=-1)
    above = logits > target_logit
    ok = jnp.ones(target.shape, bool)
    if legal is not None:
        above = above & legal
        ok = jnp.take_along_axis(legal, target[:, None], axis=-1)[:, 0]
    rank = jnp.sum(above, axis=-1)
    return (ok & (rank < 1)).astype(jnp.float32), (ok & (rank < 5)).astype(jnp.float32)


def _code_stats(code_logits: jax.Array, codes: jax.Array, spec):
    """(hit, ce, entropy) float [B] of the joint code under tau."""
    if spec.code_head == "joint":
        hit = jnp.argmax(code_logits, -1) == joint_code_index(codes, spec.codebook_size)
        logp = jax.nn.log_softmax(code_logits, -1)
        entropy = -jnp.sum(jnp.exp(logp) * logp, -1)
    else:  # independent codebooks: joint argmax = per-codebook argmaxes, entropies add
        hit = jnp.all(jnp.argmax(code_logits, -1) == codes, -1)
        logp = jax.nn.log_softmax(code_logits, -1)  # [B, Mc, K]
        entropy = -jnp.sum(jnp.exp(logp) * logp, (-2, -1))
    ce = losses._code_ce(code_logits, codes, spec)
    return hit.astype(jnp.float32), ce, entropy


def _batch_sums_fn(bundle: ModelBundle, kinds: tuple[str, ...], with_legal: bool):
    """Jitted (params, batch, legal, owner_mask, weight) -> per-step sums and counts."""
    network, spec = bundle.network, bundle.spec

    def fn(params, batch, legal, real, weight):
        outs = losses.unroll(network, params, batch, kinds)
        sums = {k: [] for k in ("value_se", "value_w", "sign_hit", "sign_w", "reward_se")}
        pol = {k: [] for k in (*POLICY_KEYS, "policy_w")}
        code = {k: [] for k in ("code_top1", "code_ce", "code_entropy", "code_w")}
        a = 0
        for s, kind in enumerate(kinds):
            head = outs[s]
            z = batch["value_targets"][:, s]
            sums["value_se"].append(jnp.sum(jnp.square(head["value"] - z) * weight))
            sums["value_w"].append(jnp.sum(weight))
            nonzero = (jnp.abs(z) > 0) * weight
            same = (jnp.sign(head["value"]) == jnp.sign(z)) * nonzero
            sums["sign_hit"].append(jnp.sum(same))
            sums["sign_w"].append(jnp.sum(nonzero))
            u = batch["reward_targets"][:, s]
            sums["reward_se"].append(jnp.sum(jnp.square(outs[s + 1]["reward"] - u) * weight))
            if kind == paths.ACTION:
                w = batch["policy_mask"][:, s] * weight
                logits = head["policy_logits"]
                target = batch["actions"][:, s]
                top1, top5 = _topk_hits(logits, target, None)
                if with_legal:
                    top1_l, top5_l = _topk_hits(logits, target, legal[:, a])
                else:
                    top1_l = top5_l = jnp.zeros_like(top1)
                ce = optax.softmax_cross_entropy_with_integer_labels(logits, target)
                for key, hit in zip(POLICY_KEYS, (top1, top5, top1_l, top5_l, ce), strict=True):
                    pol[key].append(jnp.sum(hit * w))
                pol["policy_w"].append(jnp.sum(w))
                a += 1
            else:
                w = real[:, s] * weight
                hit, ce, entropy = _code_stats(head["code_logits"], batch["codes"][:, s], spec)
                code["code_top1"].append(jnp.sum(hit * w))
                code["code_ce"].append(jnp.sum(ce * w))
                code["code_entropy"].append(jnp.sum(entropy * w))
                code["code_w"].append(jnp.sum(w))
        out = {k: jnp.stack(v) for k, v in {**sums, **pol, **code}.items() if v}
        return out

    return jax.jit(fn)


def _ratio(num: float, den: float) -> float | None:
    return float(num / den) if den > 0 else None


def compute_report(
    bundle: ModelBundle, windows: Iterable[Mapping[str, np.ndarray]], batch_size: int | None = None
) -> dict:
    """Metrics of ``bundle`` on window batches (see the module docstring).

    With ``batch_size`` every batch is zero-padded to that many windows (padding
    rows carry weight 0), so one compiled function serves a partial last batch.
    """
    path = bundle.path
    spec = bundle.spec
    num_steps = kinds = fn = with_legal = None
    totals: dict[str, np.ndarray] = {}
    num_windows = padded = 0
    real_by_step = None
    for window in windows:
        obs = np.asarray(window["observation"])
        if obs.ndim != 3:
            raise ValueError(f"window 'observation' must be [B, M, 72], got {obs.shape}")
        b, m = obs.shape[:2]
        if num_steps is None:
            num_steps = m
            kinds = paths.step_kinds(path, m)
            owner = _agent_step_of(path, m)
            action_agent = [owner[s] for s, k in enumerate(kinds) if k == paths.ACTION]
            with_legal = _legal_mask(window) is not None
            fn = _batch_sums_fn(bundle, kinds, with_legal)
            real_by_step = np.zeros(m)
        elif m != num_steps:
            raise ValueError(f"window batches of different lengths: {num_steps} and {m}")
        size = b if batch_size is None else batch_size
        if b > size:
            raise ValueError(f"window batch of {b} exceeds batch_size {size}")
        batch = paths.path_batch(window, path, spec.num_codebooks)
        pmask = np.asarray(window["policy_mask"], np.float32)
        real_by_step += pmask.sum(0)
        real = pmask[:, owner]  # [B, S]: is the step's agent step a real move
        legal = _legal_mask(window)
        if with_legal:
            if legal is None:
                raise ValueError("some window batches have a legal mask and some do not")
            legal = legal[:, action_agent]
        else:
            legal = np.zeros((b, 1, 1), bool)
        weight = np.ones(b, np.float32)
        args = [batch, legal, real, weight]
        if size != b:
            args = jax.tree_util.tree_map(functools.partial(_pad, size=size), args)
            padded += size - b
        sums = jax.device_get(fn(bundle.params, *jax.tree_util.tree_map(jnp.asarray, args)))
        for k, v in sums.items():
            totals[k] = totals.get(k, 0.0) + np.asarray(v, np.float64)
        num_windows += b
    if not num_windows:
        raise ValueError("no windows to evaluate (empty iterator or records)")
    return _assemble(path, kinds, totals, num_windows, padded, real_by_step, with_legal)


def _assemble(path, kinds, totals, num_windows, padded, real_by_step, with_legal) -> dict:
    num_steps = len(real_by_step)
    tables = step_tables(path, num_steps)
    by_model: dict[str, list] = {"kind": list(kinds)}
    s_count = len(kinds)
    by_model["value_mse"] = [
        _ratio(totals["value_se"][s], totals["value_w"][s]) for s in range(s_count)
    ]
    by_model["value_sign_accuracy"] = [
        _ratio(totals["sign_hit"][s], totals["sign_w"][s]) for s in range(s_count)
    ]
    by_model["reward_mse"] = [
        _ratio(totals["reward_se"][s], totals["value_w"][s]) for s in range(s_count)
    ]
    action_index = {s: i for i, s in enumerate(s for s, k in enumerate(kinds) if k == paths.ACTION)}
    code_index = {s: i for i, s in enumerate(s for s, k in enumerate(kinds) if k == paths.CODE)}
    legal_keys = ("policy_top1_legal", "policy_top5_legal")

    def policy_at(s, key):
        if s is None or s not in action_index or (key in legal_keys and not with_legal):
            return None
        i = action_index[s]
        return _ratio(totals[key][i], totals["policy_w"][i])

    def code_at(s, key):
        if s is None or s not in code_index:
            return None
        i = code_index[s]
        if key == "code_perplexity":
            mean = _ratio(totals["code_entropy"][i], totals["code_w"][i])
            return None if mean is None else math.exp(mean)
        return _ratio(totals[key][i], totals["code_w"][i])

    for key in POLICY_KEYS:
        by_model[key] = [policy_at(s, key) for s in range(s_count)]
    by_model["policy_real_moves"] = [
        int(totals["policy_w"][action_index[s]]) if s in action_index else None
        for s in range(s_count)
    ]
    uses_codes = paths.uses_codes(path)
    if uses_codes:
        for key in CODE_KEYS:
            by_model[key] = [code_at(s, key) for s in range(s_count)]
        by_model["code_count"] = [
            int(totals["code_w"][code_index[s]]) if s in code_index else None
            for s in range(s_count)
        ]

    by_agent: dict[str, list] = {"real_moves": [int(x) for x in real_by_step]}
    for key in POLICY_KEYS:
        by_agent[key] = [policy_at(s, key) for s in tables["policy"]]
    for key in ("value_mse", "value_sign_accuracy"):
        by_agent[key] = [by_model[key][s] for s in tables["state"]]
    by_agent["reward_mse"] = [by_model["reward_mse"][s] for s in tables["reward"]]
    if uses_codes:
        for key in CODE_KEYS:
            by_agent[key] = [code_at(s, key) for s in tables["code"]]

    root = {key: policy_at(0, key) for key in POLICY_KEYS}
    root["real_moves"] = int(totals["policy_w"][0])
    root["value_mse"] = by_model["value_mse"][0]
    root["value_sign_accuracy"] = by_model["value_sign_accuracy"][0]

    overall = {}
    pw = totals["policy_w"].sum()
    for key in POLICY_KEYS:
        overall[key] = (
            None if key in legal_keys and not with_legal else _ratio(totals[key].sum(), pw)
        )
    overall["value_mse"] = _ratio(totals["value_se"].sum(), totals["value_w"].sum())
    overall["value_sign_accuracy"] = _ratio(totals["sign_hit"].sum(), totals["sign_w"].sum())
    overall["reward_mse"] = _ratio(totals["reward_se"].sum(), totals["value_w"].sum())
    if uses_codes:
        cw = totals["code_w"].sum()
        overall["code_top1"] = _ratio(totals["code_top1"].sum(), cw)
        overall["code_ce"] = _ratio(totals["code_ce"].sum(), cw)
        mean = _ratio(totals["code_entropy"].sum(), cw)
        overall["code_perplexity"] = None if mean is None else math.exp(mean)

    notes = []
    if padded:
        notes.append(f"last batch zero-padded by {padded} windows (weight 0, not counted)")
    if not with_legal:
        notes.append("windows had no legal mask: legal-restricted accuracies are null")
    return {
        "path": path,
        "windows": int(num_windows),
        "real_moves": int(real_by_step.sum()),
        "unroll_steps": num_steps,
        "padded_windows": int(padded),
        "notes": notes,
        "root": root,
        "overall": overall,
        "by_agent_step": by_agent,
        "by_model_step": by_model,
    }


def summary_scalars(report: dict, prefix: str = "model/") -> dict[str, float]:
    """Flat scalars (root and overall metrics) for a dashboard; nulls dropped."""
    out = {}
    for section in ("root", "overall"):
        for key, value in report[section].items():
            if value is not None:
                out[f"{prefix}{section}/{key}"] = float(value)
    return out


def _series(values: list) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], float)


def write_plots(report: dict, out_dir: str) -> list[str]:
    """Writes the report's PNG plots into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    os.makedirs(out_dir, exist_ok=True)
    by = report["by_agent_step"]
    steps = np.arange(len(by["real_moves"]))
    title = f"{report['path']}, step {report.get('step', '?')}, {report['windows']} windows"
    written = []

    def save(fig, name):
        for ax in fig.axes:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        fig.tight_layout()
        path = os.path.join(out_dir, name)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    fig, ax = plt.subplots(figsize=(6, 4))
    for key, style in (
        ("policy_top1", "o-"),
        ("policy_top5", "s-"),
        ("policy_top1_legal", "o--"),
        ("policy_top5_legal", "s--"),
    ):
        y = _series(by[key])
        if np.isfinite(y).any():
            ax.plot(steps, y, style, label=key)
    ax.set_xlabel("agent step m (unroll depth)")
    ax.set_ylabel("accuracy over real moves")
    ax.set_ylim(0, 1)
    ax.set_title(f"policy accuracy\n{title}", fontsize=9)
    ax.legend(fontsize=8)
    save(fig, "policy_accuracy.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, _series(by["value_mse"]), "o-", label="value MSE")
    ax.plot(steps, _series(by["reward_mse"]), "s--", label="reward MSE")
    ax.set_xlabel("agent step m (unroll depth)")
    ax.set_ylabel("mean squared error")
    ax2 = ax.twinx()
    ax2.plot(steps, _series(by["value_sign_accuracy"]), "^:", color="C2", label="value sign acc.")
    ax2.set_ylabel("value sign accuracy")
    ax2.set_ylim(0, 1)
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8)
    ax.set_title(f"value / reward\n{title}", fontsize=9)
    save(fig, "value_mse.png")

    if "code_top1" in by:
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(steps, _series(by["code_top1"]), "o-", label="joint code top-1")
        ax.set_xlabel("agent step m of the encoded transition")
        ax.set_ylabel("accuracy")
        ax.set_ylim(0, 1)
        ax2 = ax.twinx()
        ax2.plot(steps, _series(by["code_perplexity"]), "s--", color="C1", label="tau perplexity")
        ax2.set_ylabel("perplexity of tau")
        lines = ax.get_legend_handles_labels()
        lines2 = ax2.get_legend_handles_labels()
        ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8)
        ax.set_title(f"code head tau\n{title}", fontsize=9)
        save(fig, "code_accuracy.png")
    return written


def record_windows(
    bundle: ModelBundle,
    records: str,
    num_windows: int,
    batch_size: int,
    seed: int,
    shuffle_buffer: int = 4096,
) -> Iterable[dict]:
    """Numpy window batches of ``config.unroll_steps`` from ``records`` (one pass)."""
    import tensorflow as tf

    from beam_jobs import readers

    tf.config.set_visible_devices([], "GPU")
    tf.random.set_seed(seed)
    config = bundle.model.config
    kwargs = {}
    if paths.uses_codes(bundle.path):
        kwargs["num_codebooks"] = bundle.spec.num_codebooks
    ds = readers.window_dataset(
        records,
        length=config.unroll_steps,
        seed=seed,
        repeat=False,
        shuffle_buffer=shuffle_buffer,
        **kwargs,
    )
    return ds.take(num_windows).batch(batch_size).as_numpy_iterator()


def _glob_or_raise(records: str) -> None:
    import tensorflow as tf

    if not tf.io.gfile.glob(records):
        raise FileNotFoundError(f"--records {records!r} matches no files")


def check_records(records: str, path: str) -> None:
    """Clear errors for a glob matching nothing or records of the wrong data view."""
    from beam_jobs import readers

    _glob_or_raise(records)
    first = next(iter(readers.trajectory_dataset(records).take(1)), None)
    if first is None:
        raise ValueError(f"--records {records!r} holds no trajectories")
    view = first["view"].numpy().decode()
    want = paths.DATA_VIEW[path]
    if view != want:
        raise ValueError(
            f"--records {records!r} are {view!r}-view trajectories; path {path!r} needs {want!r}"
        )


def dashboard_report(
    checkpoint: str, step: int, records: str, out_dir: str, windows: int = 512, seed: int = 0
) -> dict:
    """The continuous evaluator's hook: ``{"scalars", "images"}`` of one checkpoint."""
    bundle = ModelBundle.load(checkpoint)
    check_records(records, bundle.path)
    report = compute_report(bundle, record_windows(bundle, records, windows, 256, seed), 256)
    report.update(checkpoint=os.path.abspath(checkpoint), step=step, records=records)
    step_dir = os.path.join(out_dir, f"model_report_{step}")
    images = write_plots(report, step_dir)
    write_json(os.path.join(step_dir, REPORT_FILE), report)
    return {"scalars": summary_scalars(report), "images": images}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True, help="learner workdir or checkpoints/<step>")
    p.add_argument("--records", required=True, help="glob of validation trajectory TFRecords")
    p.add_argument("--out", required=True)
    p.add_argument("--windows", type=int, default=4096, help="windows evaluated (at most)")
    p.add_argument("--batch_size", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if not os.path.exists(args.checkpoint):
        raise FileNotFoundError(f"--checkpoint {args.checkpoint!r} does not exist")
    _glob_or_raise(args.records)
    bundle = ModelBundle.load(args.checkpoint)
    check_records(args.records, bundle.path)
    windows = record_windows(bundle, args.records, args.windows, args.batch_size, args.seed)
    report = compute_report(bundle, windows, batch_size=args.batch_size)
    report.update(
        checkpoint=os.path.abspath(args.checkpoint),
        step=bundle.step,
        records=args.records,
        windows_requested=args.windows,
        seed=args.seed,
    )
    if report["windows"] < args.windows:
        report["notes"].append(
            f"records held {report['windows']} trajectories (one window each), "
            f"fewer than the {args.windows} requested"
        )
    report["plots"] = [os.path.basename(f) for f in write_plots(report, args.out)]
    write_json(os.path.join(args.out, REPORT_FILE), report)
    print(json.dumps({"path": report["path"], "step": report["step"], **report["root"]}, indent=1))
    return report


if __name__ == "__main__":
    main()
